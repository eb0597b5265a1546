"""Formation acquisition from starts written to break it: random heterogeneous teams of 3-8
bundled robots (unicycles, omni platforms, car-like ones) on a strip of prisms, starting with
every prism or a random subset mirrored, turned and moved, or 5-10 m away, with either
kinematic law, on the reduced plant and on MuJoCo; and four teams written for the bound of
the moves by what each platform's servo holds (ten robots, mostly car-like robots, robots with
slow platforms or with platforms that turn slowly). Each is acquired without contact, within
the limits (velocities, joint positions), keeps its vertices, and then tracks its trajectory.

The first twelve cases were drawn at random (team, start, law, plant) and are written out
here; each prints its docs/safety.md table row
(``python -m pytest -m slow -s tests/test_acquisition_hostile.py``).
"""

from __future__ import annotations

import numpy as np
import pytest

from mobman.experiments.build import build_simulation
from mobman.experiments.runner import summarize
from tests.test_acquisition_mirrored import _check_acquired_and_tracked, _scenario

CAR, PANDA, PAPER, TIAGO, UR5, Z1 = ("kinova-carlike", "panda-omni", "paper", "tiago",
                                     "ur5-unicycle", "z1-omni")
#: the paper's robot with a slow platform: 0.3 m/s (its servo holds 0.286 m/s), 1 rad/s
SLOW = {"robot": "paper", "name": "paper-slow", "platform_velocity_limits": [0.3, 1.0]}
#: the paper's robot with a platform that turns slowly: 1 m/s, 0.25 rad/s (0.238 rad/s held)
STIFF = {"robot": "paper", "name": "paper-slow-turn", "platform_velocity_limits": [1.0, 0.25]}

#: (robots, start keywords of _scenario, kinematic law, plant)
CASES = [
    ([Z1, CAR, TIAGO, CAR, PANDA, PAPER, CAR],
     {"turn_deg": 131.6, "shift": (1.16, 1.64)}, "qp", "mujoco"),
    ([Z1, UR5, PAPER, CAR], {"turn_deg": 152.2, "shift": (2.19, -7.65)}, "qp", "pinocchio"),
    ([CAR, TIAGO, TIAGO, PANDA, UR5], {"mirrored": (4,)}, "pinv", "pinocchio"),
    ([PANDA, CAR, PANDA, UR5, PANDA, TIAGO], {"turn_deg": -75.9, "shift": (-7.39, -5.63)},
     "qp", "pinocchio"),
    ([Z1, PAPER, UR5, PANDA, PANDA, PANDA, CAR], {"turn_deg": 150.5, "shift": (0.94, -0.35)},
     "pinv", "pinocchio"),
    ([TIAGO, Z1, Z1, UR5], {"mirror": True}, "pinv", "pinocchio"),
    ([Z1, PAPER, CAR, PANDA, CAR, UR5],
     {"mirrored": (4, 5), "turn_deg": -64.2, "shift": (-2.67, 0.82)}, "pinv", "pinocchio"),
    ([TIAGO, Z1, PAPER], {"turn_deg": -152.4, "shift": (8.66, -0.48)}, "qp", "pinocchio"),
    ([TIAGO, PANDA, Z1, PAPER, UR5, PANDA], {"mirrored": (4, 5)}, "qp", "pinocchio"),
    ([CAR, UR5, PANDA, UR5, TIAGO], {"mirrored": (4,)}, "qp", "pinocchio"),
    # the move in structure variables after the unfolding turns these grown chains by
    # 1.5-2.9 rad: at rate_rad_s alone their far end-effectors would run at 1.5-1.9 m/s, beyond
    # what the platforms' servos hold; the move lasts long enough to stay within their share
    ([PAPER, CAR, PANDA, PAPER, PAPER],
     {"mirrored": (4,), "turn_deg": -165.1, "shift": (-2.92, 0.49), "spacing": 1.63},
     "qp", "pinocchio"),
    ([UR5, Z1, UR5, PANDA, Z1, TIAGO, TIAGO, UR5],
     {"mirror": True, "turn_deg": 74.0, "shift": (1.25, 2.13), "spacing": 1.29},
     "qp", "pinocchio"),
    # written for the servo bound: ten robots of every kind on MuJoCo, turned and moved; a
    # team of mostly car-like robots turned by 180 degrees; robots with slow platforms (their
    # servos hold less than speed_m_s) in a team partly mirrored, far and turned at once
    ([PAPER, Z1, CAR, TIAGO, PANDA, UR5, PAPER, Z1, CAR, TIAGO],
     {"turn_deg": 135.0, "shift": (2.0, -1.0)}, "qp", "mujoco"),
    ([CAR, CAR, PAPER, CAR, CAR], {"turn_deg": 180.0, "shift": (0.0, 0.0)}, "pinv",
     "pinocchio"),
    ([SLOW, TIAGO, PANDA, SLOW, Z1, SLOW],
     {"mirrored": (5,), "turn_deg": 160.0, "shift": (-6.0, 2.5)}, "qp", "pinocchio"),
    ([STIFF, PANDA, TIAGO, STIFF], {"turn_deg": -150.0, "shift": (1.0, 1.0)}, "pinv",
     "pinocchio"),
]


def _name(model) -> str:
    return model if isinstance(model, str) else model["name"]


def _start(kw) -> str:
    parts = []
    if kw.get("mirror"):
        parts.append("mirrored")
    if "mirrored" in kw:
        parts.append("robot" + ("s " if len(kw["mirrored"]) > 1 else " ")
                     + " and ".join(str(k + 1) for k in kw["mirrored"]) + " mirrored")
    if "turn_deg" in kw:
        parts.append(f"turned {kw['turn_deg']:.0f} degrees, moved "
                     f"({kw['shift'][0]:.2f}, {kw['shift'][1]:.2f}) m")
    if "spacing" in kw:
        parts.append(f"prisms {kw['spacing']:.2f} m apart")
    return ", ".join(parts)


def _id(i: int, case) -> str:
    names, start, method, engine = getattr(case, "values", case)
    kind = ("mirrored" if start.get("mirror") else
            "partly-mirrored" if "mirrored" in start else
            "far" if abs(complex(*start["shift"])) >= 5.0 else "turned")
    return f"h{i + 1:02d}-{len(names)}-{kind}-{method}-{engine}"


@pytest.mark.slow
@pytest.mark.parametrize("names, start, method, engine", CASES,
                         ids=[_id(i, c) for i, c in enumerate(CASES)])
def test_random_hostile_starts_are_acquired_then_tracked(names, start, method, engine):
    sc = _scenario(names, duration=240.0, method=method, engine=engine, **start)
    sim = build_simulation(sc)
    res = sim.run()
    s = summarize(sc, sim, res)
    mirrored = bool(start.get("mirror") or start.get("mirrored"))
    gap = _check_acquired_and_tracked(sim, res, s, mirrored=mirrored)
    for m, q in zip(sim.team.models, res.q, strict=True):  # inside the limits, up to the
        lim = m.position_limited                           # servos' lag
        over = np.maximum(q - m.upper, 0.0) + np.maximum(m.lower - q, 0.0)
        assert float(np.max(over[:, lim], initial=0.0)) < 0.02, m.name
    err = s["task"]["max_error_after_transient"]
    law = {"pinv": "pseudo-inverse", "qp": "QP"}[method]
    plant = {"pinocchio": "reduced", "mujoco": "MuJoCo"}[engine]
    print(f"\n| {', '.join(_name(nm) for nm in names)} | {_start(start)} | {law} | {plant} | "
          f"{s['acquisition_time_s']:.1f} | {gap:.3f} | {err['position_m']:.4f} m, "
          f"{err['angle_rad']:.4f} rad |")


#: ten_robots' platforms, every one moved by (1.0, 3.5) m and turned to 1.2 rad
TEN_TURNED = [(0.49, -0.06), (-0.86, 0.57), (-1.24, -0.70), (-2.34, 0.86), (-2.67, -0.53),
              (-4.05, 0.92), (-4.85, -0.91), (-5.76, 0.72), (-6.97, -0.90), (-7.69, 0.78)]


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="the platforms keep the headings they arrived with: "
                   "they crowd, and the governor crawls")
def test_ten_robots_moved_and_turned_do_their_task_after_the_acquisition():
    """ten_robots from a start 3.6 m away with every platform turned to 1.2 rad: acquired in
    24.7 s without contact and tracked within 2 cm, but the unicycle and car-like platforms
    reach their vertices with their start's headings, not those the line needs; their
    footprints come within 0.054 m and the governor slows the trajectory for 28.7 s (79 % of
    it reached, exit 6; ten_robots from its own start: 0.395 m, never slowed)."""
    from mobman.experiments.scenario import load_scenario

    sets = [f"robots.{i}.initial={{x={x + 1.0:.2f}, y={y + 3.5:.2f}, yaw=1.2}}"
            for i, (x, y) in enumerate(TEN_TURNED)] + ["duration=150"]
    sc = load_scenario("examples/ten_robots.toml", sets)
    sim = build_simulation(sc)
    res = sim.run()
    s = summarize(sc, sim, res)
    assert s["acquisition_time_s"] > 0.0 and not s["safety"]["collisions"]
    assert s["task"]["max_error_after_transient"]["position_m"] < 0.05
    assert s["task"]["completed"], s["task"]["reason"]
