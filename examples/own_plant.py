"""mobman's controller driving a plant this script writes itself, in a plain for loop.

The plant: each robot of the paper's experiment 1 as a kinematic unicycle whose velocity servos
follow the reference with a first-order lag (time constant TAU), integrated at 1 kHz; the
controller runs at 100 Hz and sees only the measured q and v. Replace `LaggedUnicycles` by your
robots' drivers (or another simulator) and the loop stays the same.

    python examples/own_plant.py [--duration 30] [--quick]
"""

import argparse
import math
from pathlib import Path

import numpy as np

import mobman

TAU = 0.05  # velocity servo time constant [s]
PLANT_DT = 1e-3  # plant integration step [s]


class LaggedUnicycles:
    """Kinematic unicycles (q: x, y, yaw, arm joints; v: u, omega, arm rates), lagged servos."""

    def __init__(self, q0: list[np.ndarray]) -> None:
        self.q = [q.copy() for q in q0]
        self.v = [np.zeros(len(q) - 1) for q in q0]

    def step(self, v_ref: list[np.ndarray], duration: float) -> None:
        for _ in range(round(duration / PLANT_DT)):
            for q, v, u in zip(self.q, self.v, v_ref, strict=True):
                v += (PLANT_DT / TAU) * (u - v)  # first-order servo
                q[0] += PLANT_DT * v[0] * math.cos(q[2])
                q[1] += PLANT_DT * v[0] * math.sin(q[2])
                q[2] += PLANT_DT * v[1]
                q[3:] += PLANT_DT * v[2:]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=30.0, help="simulated time [s]")
    parser.add_argument("--quick", action="store_true", help="a 4 s run")
    args = parser.parse_args()
    if args.quick:
        args.duration = 4.0
    scenario = Path(__file__).parent / "paper_experiment1.toml"
    team = mobman.TeamController.from_scenario(scenario, {"duration": args.duration})
    plant = LaggedUnicycles(team.initial_configurations())
    angles = team.angle_mask  # which entries of r are angles [rad]
    transient = args.duration / 2
    worst = np.zeros(len(angles))
    for k in range(round(args.duration / team.control_dt) + 1):
        t = k * team.control_dt
        cmd = team.step(t, plant.q, plant.v)  # measure -> command
        plant.step(cmd.v_ref, team.control_dt)  # command -> robots
        if t >= transient:
            worst = np.maximum(worst, np.abs(cmd.r_tilde))
    print(f"{team.n} robots, {args.duration:g} s, servo lag {TAU} s")
    print(f"largest formation error after {transient:g} s: "
          f"{1000 * worst[~angles].max():.1f} mm, {1000 * worst[angles].max():.1f} mrad")
    print("kinematic fallbacks:", {r.model.name: r.kinematic.fallbacks for r in team.robots})


if __name__ == "__main__":
    main()
