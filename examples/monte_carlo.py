"""Monte-Carlo campaign of the paper's claim, printed as a Markdown table.

Runs ``monte_carlo.toml`` (dynamics mode x parameter error x seeds, experiment 1) with
:func:`mobman.experiments.sweep.run_sweep`, then prints, per mode and parameter error, mean +- std
over
the seeds of:

- RMS position error [m]: the RMS over time and over the formation variables in metres
  (x, y, p, q, z1, z2, z3);
- RMS angle error [rad]: the same over psi and beta;
- max position / angle error after the transient (max over the variables and over
  t >= transient_s);
- velocity error RMS: ``v_tilde = v_c - v`` (section 6.3), mean over the robots.

Usage::

    python examples/monte_carlo.py --out runs/monte_carlo            # 45 runs, ~70 s on 2 cores
    python examples/monte_carlo.py --out runs/monte_carlo --table-only  # table of a campaign
    python examples/monte_carlo.py --out /tmp/mc --quick            # 4 s runs, smoke test

An interrupted campaign is resumed by running the same command again.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
from pathlib import Path

from mobman.experiments.scenario import read_toml
from mobman.experiments.sweep import read_results, run_sweep

SWEEP_FILE = Path(__file__).with_name("monte_carlo.toml")
QUICK_DURATION_S = 4.0
QUICK_TRANSIENT_S = 2.0
MODES = ("off", "fixed", "adaptive")


def _is_angle(var: str) -> bool:
    return var == "psi" or var.startswith("beta")


def _run_metrics(row: dict) -> dict[str, float]:
    """Group metrics of one results.csv row (see the module docstring)."""
    rms = {k.removeprefix("rms_"): v for k, v in row.items()
           if k.startswith("rms_") and isinstance(v, (int, float))}
    mat = {k.removeprefix("max_after_transient_"): v for k, v in row.items()
           if k.startswith("max_after_transient_") and isinstance(v, (int, float))}

    def rms_of(group: list[float]) -> float:
        return math.sqrt(sum(x * x for x in group) / len(group)) if group else math.nan

    return {
        "rms_pos": rms_of([v for k, v in rms.items() if not _is_angle(k)]),
        "rms_ang": rms_of([v for k, v in rms.items() if _is_angle(k)]),
        "max_pos": max((v for k, v in mat.items() if not _is_angle(k)), default=math.nan),
        "max_ang": max((v for k, v in mat.items() if _is_angle(k)), default=math.nan),
        "vel": float(row.get("velocity_error_rms_mean") or math.nan),
    }


def _mean_std(xs: list[float]) -> str:
    xs = [x for x in xs if math.isfinite(x)]
    if not xs:
        return "-"
    std = statistics.stdev(xs) if len(xs) > 1 else 0.0
    return f"{statistics.fmean(xs):.4f} ± {std:.4f}"


def markdown_table(rows: list[dict]) -> str:
    """The Markdown table: one line per (mode, parameter error), mean ± std over seeds."""
    groups: dict[tuple[str, float], list[dict[str, float]]] = {}
    failed: dict[tuple[str, float], int] = {}
    for row in rows:
        key = (row["dynamics.mode"], row["dynamics.parameter_error"])
        if row["status"] == "ok":
            groups.setdefault(key, []).append(_run_metrics(row))
        else:
            failed[key] = failed.get(key, 0) + 1
    order = sorted(set(groups) | set(failed),
                   key=lambda k: (k[1], MODES.index(k[0]) if k[0] in MODES else 99, k[0]))
    lines = [
        "| parameter error | dynamics | runs | RMS position error [m] | RMS angle error [rad] "
        "| max position error after transient [m] | max angle error after transient [rad] "
        "| velocity error RMS |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for key in order:
        ms = groups.get(key, [])
        runs = f"{len(ms)}" + (f" (+{failed[key]} failed)" if key in failed else "")
        cells = [_mean_std([m[c] for m in ms])
                 for c in ("rms_pos", "rms_ang", "max_pos", "max_ang", "vel")]
        lines.append(f"| {100 * key[1]:.0f}% | {key[0]} | {runs} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def quick_sweep() -> dict:
    """The sweep with short runs and two seeds at 30% (smoke test, about a minute)."""
    sweep = read_toml(SWEEP_FILE)
    sweep["base"] = str((SWEEP_FILE.parent / sweep["base"]).resolve())
    sweep["set"].update({"duration": QUICK_DURATION_S,
                         "analysis.transient_s": QUICK_TRANSIENT_S})
    sweep["axes"]["dynamics.parameter_error"] = [0.3]
    sweep["axes"]["seed"] = [1, 2]
    return sweep


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/monte_carlo"),
                        help="campaign folder (reused to resume)")
    parser.add_argument("--workers", type=int, default=None, help="local worker processes")
    parser.add_argument("--dask", default=None, help="'local' or a Dask scheduler address")
    parser.add_argument("--quick", action="store_true",
                        help=f"{QUICK_DURATION_S:g} s runs, 2 seeds, 30%% error only")
    parser.add_argument("--table-only", action="store_true",
                        help="print the table of the results.csv in --out, run nothing")
    args = parser.parse_args(argv)
    if args.table_only:
        csv_path = args.out / "results.csv"
        if not csv_path.is_file():
            print(f"no {csv_path}; run the campaign first", file=sys.stderr)
            return 2
    else:
        sweep = quick_sweep() if args.quick else SWEEP_FILE
        result = run_sweep(sweep, args.out, workers=args.workers, dask=args.dask)
        print(f"{len(result.records)} runs: {result.n_ok} ok, {result.n_failed} failed, "
              f"{result.n_skipped} already done; {result.wall_time_s:.0f} s; "
              f"plots in {args.out / 'plots'}", file=sys.stderr)
        csv_path = result.results_csv
    print(markdown_table(read_results(csv_path)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
