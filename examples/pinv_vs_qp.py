"""The kinematic layer two ways: the paper's pseudo-inverse law (eq. 13) against its QP variant
(joint and velocity limits as constraints), where joint limits matter: ``joint_limits.toml``
carries the object low, with shoulders limited to +-0.9 rad.

    python examples/pinv_vs_qp.py [--duration 30] [--quick]

Prints, per method, the RMS formation error, the largest error after the transient, the
largest joint-limit violation and the time the kinematic layer took per step, then the stop
reason of a run that stopped early. Both keep the shoulders inside their limits: the QP with
its position-limit rows, eq. 13 by saturation in the null space (a joint whose command would
take it past its limit is fixed at a bound and the task re-solved with the other inputs,
:mod:`mobman.control.kinematic.joint_limits`); the arm being redundant with its platform, both
reach the same heights with the elbow instead.
"""

import argparse
import tempfile
from pathlib import Path

from mobman.experiments.runner import run_scenario
from mobman.experiments.scenario import load_scenario

SCENARIO = Path(__file__).parent / "joint_limits.toml"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=30.0, help="simulated time [s]")
    parser.add_argument("--quick", action="store_true", help="4 s runs (a smoke test)")
    args = parser.parse_args()
    duration = 4.0 if args.quick else args.duration
    print("| method | RMS position error [m] | max error after transient [m] "
          "| joint-limit violation [rad] | kinematic layer [us/step] |")
    print("|---|---|---|---|---|")
    stopped = []
    with tempfile.TemporaryDirectory() as tmp:
        for method in ("pinv", "qp"):
            overrides = [f"duration={duration}", f"analysis.transient_s={duration / 2}",
                         f"kinematic.method={method}"]
            sc = load_scenario(SCENARIO, overrides)
            s = run_scenario(sc, Path(tmp) / method, replay=False, plots=False)
            rms = s["formation_error"]["rms"]
            after = s["formation_error"]["max_after_transient"]
            lengths = [k for k in rms if k not in ("psi",) and not k.startswith("beta")]
            rms_pos = (sum(rms[k] ** 2 for k in lengths) / len(lengths)) ** 0.5
            # a run that stopped before the end of its transient has no error after it
            worst = max((after[k] for k in lengths if k in after), default=float("nan"))
            violation = s["joint_limit_violation_max"]
            if isinstance(violation, dict):
                violation = max(violation.values(), default=0.0)
            us = s["controller_time_per_step_us"]["kinematic"]
            print(f"| {method} | {rms_pos:.4f} | {worst:.4f} | {violation:.4f} | {us:.1f} |")
            if not s["completed"]:
                stopped.append(f"{method}: {s['stop_reason']}")
    for line in stopped:  # e.g. the envelope supervisor stopping a joint past its limit
        print(line)


if __name__ == "__main__":
    main()
