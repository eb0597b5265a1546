"""Obstacles and the laser: experiment 2, four robots passing three low obstacles, each platform
avoiding them from its own laser scan (eq. 16-17) in the null space of its arm (eq. 18).

    python examples/obstacles_laser.py [--quick]

First one scan by hand (what the controller receives: ranges and beam angles in the platform
frame), then the closed loop; prints the smallest clearances and the safety governor's work.
"""

import argparse
import math
import tempfile
from pathlib import Path

import numpy as np

from mobman.experiments.runner import run_scenario
from mobman.experiments.scenario import load_scenario
from mobman.world.environment import Environment, obstacle_from_dict
from mobman.world.sensing import LaserRangefinder

SCENARIO = Path(__file__).parent / "paper_experiment2.toml"


def one_scan() -> None:
    """A 180-degree laser at (2.9, 0.3) facing +x sees the cylinder at (3.5, 0.3)."""
    env = Environment([obstacle_from_dict({"kind": "cylinder", "center": [3.5, 0.3],
                                           "radius": 0.15, "height": 0.2})])
    laser = LaserRangefinder(fov=math.pi, n_beams=181, max_range=4.0)
    scan = laser.scan(np.array([2.9, 0.3, 0.0]), env)
    d, alpha = scan.nearest()
    print(f"one scan: {int(scan.hits.sum())} of {scan.ranges.size} beams hit; nearest return "
          f"{d:.3f} m at {math.degrees(alpha):+.1f} deg (expected 0.450 m at +0.0 deg)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a 6 s run (the first obstacle)")
    args = parser.parse_args()
    one_scan()
    overrides = ["duration=6", "analysis.transient_s=3"] if args.quick else []
    sc = load_scenario(SCENARIO, overrides)
    with tempfile.TemporaryDirectory() as tmp:
        s = run_scenario(sc, Path(tmp) / "run", replay=False, plots=False)
    safety = s["safety"]
    clear = safety["min_clearance_m"]
    print(f"{s['n_robots']} robots, {s['sim_time_s']:g} s: completed={s['completed']}")
    print(f"smallest footprint gap: to a team-mate {clear['robots']:.3f} m, to an obstacle "
          f"{clear['obstacles']:.3f} m; collisions: {len(safety['collisions'])}")
    print("governor:", {k: v for k, v in safety.get("governor", {}).items()
                        if not isinstance(v, (list, dict))})


if __name__ == "__main__":
    main()
