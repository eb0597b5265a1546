"""Measure the paper's claim: dynamic compensation off / fixed (30% wrong) / adaptive.

Runs experiment 1 and its harder variant (faster, payload attached mid-run) in each mode and
prints a Markdown table of RMS formation errors and velocity errors. For a run with a payload
step the last two columns are the largest errors once the payload's own transient is over too
(from ``attach_time + analysis.transient_s`` on; nan for a run that ends before); without one
they repeat the errors after the transient.

    python examples/compare_dynamics.py [--out runs/compare] [--duration S] [--quick]
        [--set KEY=VALUE ...]

(``--set plant.engine=mujoco`` measures the same table on the MuJoCo plant.)
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from mobman.experiments.runner import run_scenario
from mobman.experiments.scenario import load_scenario
from mobman.viz.figures import load_run

HERE = Path(__file__).resolve().parent
SCENARIOS = ("paper_experiment1.toml", "paper_experiment1_hard.toml")
MODES = ("off", "fixed", "adaptive")
POSITION = ("x", "y", "p", "q", "z1", "z2", "z3")
ANGLE = ("psi", "beta")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="runs/compare")
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--quick", action="store_true", help="3 s runs (a smoke test)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="scenario override applied to every run (as mobman run --set)")
    args = ap.parse_args()
    if args.quick:
        args.duration = 3.0
    rows = []
    for name in SCENARIOS:
        for mode in MODES:
            sets = [*args.set, f"dynamics.mode={mode}"]
            if args.duration:
                sets.append(f"duration={args.duration}")
            sc = load_scenario(HERE / name, sets)
            out = Path(args.out) / f"{Path(name).stem}-{mode}"
            s = run_scenario(sc, out, replay=False, plots=False)
            rms = s["formation_error"]["rms"]
            mat = s["formation_error"]["max_after_transient"]
            rat = s["formation_error"]["rms_after_transient"]
            run = load_run(out)
            start = float(sc.get("analysis.transient_s"))
            if float(sc.get("payload.mass")) > 0:
                start += float(sc.get("payload.attach_time"))
            after = np.abs(run.r_tilde[run.t >= start])
            late = dict(zip(run.variable_names, after.max(axis=0) if len(after) else
                            np.full(len(run.variable_names), np.nan), strict=True))
            rows.append({
                "scenario": Path(name).stem, "mode": mode,
                "rms_pos_mm": 1e3 * float(np.sqrt(np.mean([rms[k] ** 2 for k in POSITION]))),
                "rms_ang_mrad": 1e3 * float(np.sqrt(np.mean([rms[k] ** 2 for k in ANGLE]))),
                "max_pos_after_mm": 1e3 * max(mat[k] for k in POSITION),
                "max_ang_after_mrad": 1e3 * max(mat[k] for k in ANGLE),
                "rms_pos_after_mm": 1e3 * float(np.sqrt(np.mean([rat[k] ** 2 for k in POSITION]))),
                "rms_ang_after_mrad": 1e3 * float(np.sqrt(np.mean([rat[k] ** 2 for k in ANGLE]))),
                "vel_rms": float(np.mean(list(s["velocity_error_rms"].values()))),
                "max_pos_late_mm": 1e3 * max(late[k] for k in POSITION),
                "max_ang_late_mrad": 1e3 * max(late[k] for k in ANGLE),
            })
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "compare.json").write_text(json.dumps(rows, indent=2))
    print("| scenario | dynamics | RMS position error [mm] | RMS angle error [mrad] | "
          "max position error after transient [mm] | max angle error after transient [mrad] | "
          "RMS position error after transient [mm] | RMS angle error after transient [mrad] | "
          "RMS velocity error (mean over robots) | max position error after the payload's "
          "transient [mm] | max angle error after the payload's transient [mrad] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['scenario']} | {r['mode']} | {r['rms_pos_mm']:.1f} | {r['rms_ang_mrad']:.1f} "
              f"| {r['max_pos_after_mm']:.1f} | {r['max_ang_after_mrad']:.1f} | "
              f"{r['rms_pos_after_mm']:.1f} | {r['rms_ang_after_mrad']:.1f} | "
              f"{r['vel_rms']:.4f} | {r['max_pos_late_mm']:.1f} | "
              f"{r['max_ang_late_mrad']:.1f} |")


if __name__ == "__main__":
    main()
