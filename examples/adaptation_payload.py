"""Adaptation under a payload step: experiment 1 twice as fast, a 6 kg object attached at
t = 15 s, with the dynamic compensation fixed at 30%-wrong parameters and adaptive (eq. 25).

    python examples/adaptation_payload.py [--quick]

Prints the velocity error ``v_c - v`` (section 6.3, RMS over the robots' inputs) before the
object is attached, just after it and at the end, per mode: the adaptive law takes the new mass
in and brings the error back down; the fixed compensation keeps the offset.
"""

import argparse
import tempfile
from pathlib import Path

import numpy as np

from mobman.experiments.runner import run_scenario
from mobman.experiments.scenario import load_scenario
from mobman.viz.figures import load_run

SCENARIO = Path(__file__).parent / "paper_experiment1_hard.toml"


def velocity_error_rms(run, t0: float, t1: float) -> float:
    """RMS of v_c - v over every robot's inputs for t0 <= t < t1."""
    sel = (run.t >= t0) & (run.t < t1)
    errors = [(r.v_c[sel] - r.v[sel]).ravel() for r in run.robots]
    return float(np.sqrt(np.mean(np.concatenate(errors) ** 2)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="6 s runs, the object at 3 s")
    args = parser.parse_args()
    duration, attach = (6.0, 3.0) if args.quick else (40.0, 15.0)
    print(f"payload 6 kg attached at {attach:g} s; velocity error RMS [m/s, rad/s]")
    print("| dynamics | before | first 2 s after | last 5 s |")
    print("|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for mode in ("fixed", "adaptive"):
            sc = load_scenario(SCENARIO, [f"duration={duration}", f"payload.attach_time={attach}",
                                          f"dynamics.mode={mode}",
                                          f"analysis.transient_s={attach}"])
            out = Path(tmp) / mode
            run_scenario(sc, out, replay=False, plots=False)
            run = load_run(out)
            before = velocity_error_rms(run, attach / 2, attach)
            after = velocity_error_rms(run, attach, attach + 2.0)
            end = velocity_error_rms(run, max(attach, duration - 5.0), duration + 1.0)
            print(f"| {mode} | {before:.4f} | {after:.4f} | {end:.4f} |")


if __name__ == "__main__":
    main()
