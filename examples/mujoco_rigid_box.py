"""A heterogeneous team carrying a rigid box on MuJoCo: the paper's robot (unicycle), a UR5 on
a unicycle and a Z1 on an omnidirectional platform hold one box at their three end-effectors
(at different heights), from t = 2 s on, while the formation moves along a line.

    python examples/mujoco_rigid_box.py [--quick]

MuJoCo simulates the wheels, the contacts and the box (``[plant] engine = "mujoco"``,
``[payload] model = "rigid"``); the controller knows nothing of the box. Prints the formation
error and the internal force the hands exert on the box (what squeezes it).
"""

import argparse
import tempfile
from pathlib import Path

from mobman.experiments.runner import run_scenario
from mobman.experiments.scenario import Scenario

ROBOTS = [("paper", 0.49, -0.06), ("ur5-unicycle", -0.86, 0.57), ("z1-omni", -1.24, -0.70)]


def scenario(duration: float) -> Scenario:
    data = {
        "name": "mujoco_rigid_box", "duration": duration, "seed": 3,
        "plant": {"engine": "mujoco"},
        "robots": [{"model": m, "label": f"R{i + 1}-{m}", "initial": {"x": x, "y": y, "yaw": 0.0}}
                   for i, (m, x, y) in enumerate(ROBOTS)],
        "trajectory": {"kind": "line", "start": [0.0, 0.0], "velocity": [0.1, 0.0]},
        "shape": {"p": 1.2042, "q": 1.9698, "beta": 1.1449, "z1": 0.34, "z2": 0.59, "z3": 0.79},
        "payload": {"model": "rigid", "mass": 1.5, "attach_time": 2.0, "size": [0.6, 0.6, 0.04]},
        "analysis": {"transient_s": min(duration / 2, 10.0)},
    }
    return Scenario.from_dict(data, "mujoco_rigid_box")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a 4 s run")
    args = parser.parse_args()
    duration = 4.0 if args.quick else 20.0
    with tempfile.TemporaryDirectory() as tmp:
        s = run_scenario(scenario(duration), Path(tmp) / "run", replay=False, plots=False)
    worst = s["formation_error"]["max_after_transient"]
    force = s["internal_force_n"]
    print(f"plant {s['plant']}: completed={s['completed']} ({s['stop_reason'] or 'ok'})")
    print(f"largest error after {s['transient_s']:g} s: "
          f"{1000 * max(v for k, v in worst.items() if k not in ('psi', 'beta')):.1f} mm")
    print(f"internal force on the box: RMS {force['rms']:.1f} N, max {force['max']:.1f} N")
    print(f"contacts: {len(s['contacts'])}")


if __name__ == "__main__":
    main()
