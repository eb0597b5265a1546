"""Measure the deployed team (docs/deployment.md): formation error after the transient against
the added latency and loss of every Zenoh link, and the real-time factor against the robots
per process.

Usage:

    python -m mobman.deployment.measurements errors [--duration S] [--out DIR]
    python -m mobman.deployment.measurements rtf [--duration S] [--out DIR]
    python -m mobman.deployment.measurements frames

Every run is ``mobman run SCENARIO --set deployment.mode="zenoh" ...`` on loopback; the tables
are printed as Markdown, with the machine's load average before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

#: the source checkout (the runs are ``python -m mobman`` there, on its examples)
ROOT = Path(__file__).resolve().parent.parent.parent
EXPERIMENTS = {"1": ROOT / "examples" / "paper_experiment1.toml",
               "2": ROOT / "examples" / "paper_experiment2.toml"}


def run(scenario: Path, out: Path, sets: list[str], timeout: float = 3600) -> dict:
    """One deployed run; its summary."""
    args = [sys.executable, "-m", "mobman", "run", str(scenario), "--out", str(out),
            "--no-replay", "--no-plots", "--quiet", "--force",
            "--set", 'deployment.mode="zenoh"']
    for s in sets:
        args += ["--set", s]
    subprocess.run(args, cwd=ROOT, timeout=timeout, capture_output=True, check=False)
    return json.loads((out / "summary.json").read_text())


def worst(summary: dict) -> tuple[float, float]:
    """The largest position/length error and the largest angle error after the transient."""
    mat = summary["formation_error"]["max_after_transient"]
    angles = {k: v for k, v in mat.items() if k == "psi" or k.startswith("beta")}
    lengths = {k: v for k, v in mat.items() if k not in angles}
    return max(lengths.values(), default=float("nan")), max(angles.values(),
                                                            default=float("nan"))


def errors(args: argparse.Namespace) -> None:
    """Formation error after the transient against added latency and loss."""
    print(f"load average before: {os.getloadavg()}")
    print("| experiment | latency [ms] | loss [%] | deadline [s] | max position/length "
          "error [mm] | max angle error [mrad] | within 2 cm | completed | late commands |")
    print("|---|---|---|---|---|---|---|---|---|")
    grid = [(lat, 0.0) for lat in (0, 5, 20, 50)] + [(0, 1.0), (0, 10.0)]
    for exp in args.experiments:
        for lat, loss in grid:
            deadline = 0.05 if loss > 0 else 1.0
            out = Path(args.out) / f"exp{exp}-lat{lat}-loss{loss:g}"
            s = run(EXPERIMENTS[exp], out, [
                f"duration={args.duration}", f"analysis.transient_s={args.transient}",
                f"network.latency_s={lat / 1000}", f"network.loss={loss / 100}",
                f"deployment.deadline_s={deadline}"])
            pos, ang = worst(s)
            late = sum(v["late"] for k, v in s["network"]["links"].items()
                       if k.startswith("command"))
            print(f"| {exp} | {lat} | {loss:g} | {deadline} | {1000 * pos:.1f} | "
                  f"{1000 * ang:.1f} | {'yes' if pos <= 0.02 else 'no'} | "
                  f"{s['completed']} | {late} |", flush=True)
    print(f"load average after: {os.getloadavg()}")


def rtf(args: argparse.Namespace) -> None:
    """Real-time factor against robots per process: the ten-robot example, and a generated
    chain of prisms for larger teams (``mobman.experiments.bench_runs.formation_scenario``);
    the CPU time per round of every node, and the real-time factor it allows at most on two
    idle cores (two cores give 2 x 10 ms of CPU per 10 ms control period). A short untimed
    deployment runs first, so that no row pays for the kernels' first compilation.
    """
    from mobman.experiments.bench_runs import formation_scenario
    from mobman.experiments.run_folder import scenario_toml
    from mobman.experiments.scenario_schema import SCHEMA

    # One short deployment first, not timed: the first run of a checkout compiles the
    # compiled kernels in its nodes (they then load from Numba's cache), which would be
    # charged to the first row.
    run(ROOT / "examples" / "ten_robots.toml", Path(args.out) / "warm-up",
        ["duration=0.2", "deployment.robots_per_process=10",
         "deployment.startup_timeout_s=1200"])
    print(f"load average before: {os.getloadavg()}")
    print("| robots | robots per process | processes | real-time factor | round median "
          "[ms] | round p99 [ms] | CPU per round [ms] | plant [ms] | formation [ms] | "
          "robot node [ms] | robot node's step [ms] | CPU bound on 2 idle cores | "
          "thread switches per round | held commands | load |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for n, per_list in ((10, args.per_process), (30, args.per_process_30)):
        if n not in args.robots:
            continue
        if n == 10:
            scenario = ROOT / "examples" / "ten_robots.toml"
        else:
            sc = formation_scenario(n, args.duration)
            scenario = Path(args.out) / f"chain{n}.toml"
            scenario.parent.mkdir(parents=True, exist_ok=True)
            data = {k: v for k, v in sc.data.items() if k in SCHEMA[""]}  # scenario keys only
            scenario.write_text(scenario_toml(data, sc.base_dir))
        for per in per_list:
            out = Path(args.out) / f"n{n}-{per}"
            load0 = os.getloadavg()[0]
            s = run(scenario, out, [f"duration={args.duration}",
                                    f"deployment.robots_per_process={per}",
                                    "deployment.startup_timeout_s=1200"])
            load1 = os.getloadavg()[0]
            net = s["network"]
            cost = net["cost_ms_per_round"]
            robots = [c for k, c in cost["nodes"].items() if k.startswith("robot-")]
            rcpu = sum(c["cpu"] for c in robots) / len(robots)
            rstep = sum(c.get("step", 0.0) for c in robots) / len(robots)
            total = cost["total"]["cpu"]
            period_ms = 1e3 / s["rates_hz"]["control_hz"]
            print(f"| {n} | {per} | {len(net['nodes'])} | {s['real_time_factor']:.2f} | "
                  f"{net['round_ms']['median']:.1f} | {net['round_ms']['p99']:.1f} | "
                  f"{total:.1f} | {cost['nodes']['plant']['cpu']:.2f} | "
                  f"{cost['nodes']['formation']['cpu']:.2f} | {rcpu:.2f} | {rstep:.2f} | "
                  f"{2 * period_ms / total:.2f} | "
                  f"{cost['total'].get('switches', float('nan')):.0f} | "
                  f"{sum(net['held_commands'].values())} | "
                  f"{load0:.1f}-{load1:.1f} |", flush=True)
    print(f"load average after: {os.getloadavg()}")


def frames(args: argparse.Namespace) -> None:
    """Size, encoding and decoding time of the frames of a round (process CPU time, best of
    5 batches: what the load of other processes changes least).
    """
    import math
    import time

    import numpy as np

    from mobman.deployment.messages import DIAGNOSTICS, Message, decode, encode

    def state(n: int) -> Message:
        m = Message("state", 5, 0.05, "plant", {"stop": ""})
        for i in range(n):  # paper robots with their 91-beam lasers
            m.arrays.update({f"q{i}": np.zeros(9), f"v{i}": np.zeros(8),
                             f"ranges{i}": np.zeros(91), f"angles{i}": np.zeros(91),
                             f"laser{i}": np.array([4.0, 0.0, 0.0])})
        m.arrays["clearance"] = np.zeros(n)
        return m

    def command(k: int) -> Message:
        m = Message("command", 5, 0.05, "robot-1", {"status": "ok", "reason": "",
                                                    "quantity": "", "joint": "", "robot": -1,
                                                    "t_trip": math.nan})
        for i in range(k):
            m.arrays.update({f"v_ref{i}": np.zeros(8), f"v_c{i}": np.zeros(8),
                             f"chi_hat{i}": np.zeros(40),
                             f"diag{i}": np.zeros(len(DIAGNOSTICS))})
        return m

    print(f"load average before: {os.getloadavg()}")
    print("| frame | bytes | encode [us] | decode [us] |")
    print("|---|---|---|---|")
    for label, m in (("state, 10 robots", state(10)), ("state, 30 robots", state(30)),
                     ("command, 1 robot", command(1)), ("command, 10 robots", command(10))):
        frame, n = encode(m), 600
        enc = dec = math.inf
        for _ in range(5):
            t0 = time.process_time()
            for _ in range(n):
                encode(m)
            t1 = time.process_time()
            for _ in range(n):
                decode(frame)
            t2 = time.process_time()
            enc, dec = min(enc, (t1 - t0) / n), min(dec, (t2 - t1) / n)
        print(f"| {label} | {len(frame)} | {1e6 * enc:.0f} | {1e6 * dec:.0f} |")
    print(f"load average after: {os.getloadavg()}")


def main(argv: list[str] | None = None) -> int:
    """Parse the arguments and run one of the measurements."""
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("what", choices=("errors", "rtf", "frames"))
    p.add_argument("--duration", type=float, default=None)
    p.add_argument("--transient", type=float, default=15.0)
    p.add_argument("--experiments", nargs="+", default=["1", "2"])
    p.add_argument("--per-process", type=int, nargs="+", default=[1, 2, 5, 10])
    p.add_argument("--robots", type=int, nargs="+", default=[10, 30])
    p.add_argument("--per-process-30", type=int, nargs="+", default=[1, 3, 10, 15, 30])
    p.add_argument("--out", default="/tmp/mobman-deployment-measurements")
    args = p.parse_args(argv)
    if args.what == "frames":
        frames(args)
    elif args.what == "errors":
        args.duration = args.duration or 30.0
        errors(args)
    else:
        args.duration = args.duration or 5.0
        rtf(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
