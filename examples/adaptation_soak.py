"""Long runs of every bundled robot under the bounded adaptive compensation (eq. 20, 25).

Each bundled robot as a team of three on a circle (the platforms placed under the desired
prism), and ``ten_robots.toml``; measurement noise off, at the level of the fault tests
(``noise_q = 0.002``, ``noise_v = 0.01``) and at twice it; without and with a payload step at a
third of the run (half the payload the robots' servos hold within their velocity limits, at
most 1 kg per robot: ``MobileManipulator.holding_capacity``). Prints a Markdown table: did the
run complete, the largest formation error after the transient (a tenth of the run), the
largest measured velocity and servo reference relative to their limits, the estimates' largest
relative drift and the step guard's count.

    python examples/adaptation_soak.py [--duration 300] [--robots paper tiago ...] [--quick]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from mobman.control.formation import Formation
from mobman.experiments.runner import build_simulation, summarize
from mobman.experiments.scenario import Scenario, load_scenario
from mobman.robots.catalog import BUNDLED, load_robot

HERE = Path(__file__).resolve().parent
NOISE = {"off": (0.0, 0.0), "test level": (0.002, 0.01), "twice": (0.004, 0.02)}


def team_of_three(model: str, duration: float, noise: tuple[float, float] = (0.0, 0.0),
                  payload: float = 0.0, attach: float = 0.0, seed: int = 4,
                  sections: dict | None = None) -> Scenario:
    """Three of one bundled robot on a circle (radius 3 m, 0.08 rad/s), each platform placed
    where its home pose puts its end-effector on the desired prism (heading along the circle).
    """
    robot = load_robot(model)
    h0 = robot.kinematics(robot.neutral()).h
    z = float(h0[2])
    r0 = np.array([3.0, 0.0, 0.0, 1.6, 1.6, 1.0, z, z, z])  # the plan at t = 0
    P = Formation(3, 1).inverse(r0).reshape(3, 3)
    yaw = math.pi / 2  # the circle's heading at t = 0
    off = np.array([-h0[1], h0[0]])  # the end-effector's planar offset, rotated by the yaw
    robots = [{"model": model, "label": f"R{k + 1}",
               "initial": {"x": float(P[k, 0] - off[0]), "y": float(P[k, 1] - off[1]),
                           "yaw": yaw}} for k in range(3)]
    d = {"name": f"three_{model}", "duration": float(duration), "seed": seed, "robots": robots,
         "trajectory": {"kind": "circle", "radius": 3.0, "angular_speed": 0.08},
         "shape": {"p": 1.6, "q": 1.6, "beta": 1.0, "z1": z, "z2": z, "z3": z},
         "faults": {"noise_q": noise[0], "noise_v": noise[1]},
         "payload": {"mass": float(payload), "attach_time": float(attach)},
         "analysis": {"transient_s": duration / 10}}
    for key, value in (sections or {}).items():
        d.setdefault(key, {}).update(value)
    return Scenario.from_dict(d, d["name"], HERE)


def payload_per_robot(models: list) -> float:
    """Half the payload every robot's servos hold at home within their limits, at most 1 kg."""
    return min([1.0] + [m.holding_capacity(m.neutral(), share=0.5)[0] for m in models])


def measure(sc: Scenario) -> dict:
    """Run a scenario; the table's row."""
    sim = build_simulation(sc)
    t0 = time.perf_counter()
    res = sim.run()
    s = summarize(sc, sim, res)
    fe = s["formation_error"]["max_after_transient"]
    angles = {k for k in fe if k.startswith(("psi", "beta"))}
    return {
        "completed": res.completed, "stop_reason": res.stop_reason,
        "max_position_m": max((v for k, v in fe.items() if k not in angles), default=math.nan),
        "max_angle_rad": max((v for k, v in fe.items() if k in angles), default=math.nan),
        "velocity_ratio": max(s["safety"]["velocity_limit_ratio_max"].values()),
        "envelope_ratio": max(s["safety"]["v_ref_envelope_ratio_max"].values()),
        "drift": max(a["max_relative_drift"] for a in s["adaptation"].values()),
        "guarded_steps": sum(a["guarded_steps"] for a in s["adaptation"].values()),
        "wall_s": time.perf_counter() - t0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=300.0, help="simulated time [s]")
    ap.add_argument("--robots", nargs="+", default=[*BUNDLED, "ten_robots"],
                    help="bundled robot names and/or ten_robots")
    ap.add_argument("--quick", action="store_true", help="5 s runs, noise at twice the level")
    ap.add_argument("--json", default=None, help="also write the rows to this file")
    args = ap.parse_args()
    duration = 5.0 if args.quick else args.duration
    noises = {"twice": NOISE["twice"]} if args.quick else NOISE
    rows = []
    print("| team | noise | payload [kg] | completed | max position error [mm] | max angle "
          "error [mrad] | measured velocity / limit | v_ref / envelope | estimates' drift | "
          "step guard |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in args.robots:
        for noise, (nq, nv) in noises.items():
            for step in (False, True):
                if name == "ten_robots":
                    sets = [f"duration={duration}", f"faults.noise_q={nq}",
                            f"faults.noise_v={nv}", f"analysis.transient_s={duration / 10}"]
                    path = HERE / "ten_robots.toml"
                    sc = load_scenario(path, sets)
                    mass = 10 * payload_per_robot(build_simulation(sc).team.models) if step \
                        else 0.0
                    if step:
                        sc = load_scenario(path, [*sets, f"payload.mass={mass}",
                                                  f"payload.attach_time={duration / 3}"])
                else:
                    mass = 3 * payload_per_robot([load_robot(name)]) if step else 0.0
                    sc = team_of_three(name, duration, (nq, nv), mass, duration / 3)
                row = {"team": name, "noise": noise, "payload_kg": mass, **measure(sc)}
                rows.append(row)
                print(f"| {name} | {noise} | {mass:.2f} | "
                      f"{'yes' if row['completed'] else 'no: ' + row['stop_reason']} | "
                      f"{1e3 * row['max_position_m']:.1f} | {1e3 * row['max_angle_rad']:.1f} | "
                      f"{row['velocity_ratio']:.2f} | {row['envelope_ratio']:.2f} | "
                      f"{row['drift']:.2f} | {row['guarded_steps']} |", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
