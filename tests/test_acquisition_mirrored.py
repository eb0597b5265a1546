"""Formation acquisition from a start in the mirror arrangement, and from turned and moved
starts: the team turns over (or turns) into its formation without contact, within the velocity
limits, each robot keeping its vertex, then tracks its trajectory.

Teams written for the tests: 3-6 heterogeneous bundled robots (unicycles, omni platforms and a
car-like one) on a strip of prisms that moves along x; they start in their formation mirrored,
turned by 90-180 degrees and moved.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import mobman
from mobman.control.acquisition import turn_legs, unfold_spacing, unfold_waypoints
from mobman.control.formation import Formation, strip_handedness
from mobman.control.planning import shape_names
from mobman.experiments.build import build_simulation
from mobman.experiments.runner import summarize
from mobman.experiments.scenario import Scenario
from mobman.world.safety import footprint_gaps
from tests.conftest import EXAMPLES


def _scenario(names, *, mirror=False, turn_deg=0.0, shift=(0.0, 0.0), duration=60.0,
              spacing=1.6, method="pinv", engine="pinocchio", transient=10.0, mirrored=()):
    """A strip of prisms (each end-effector at its robot's home height) moving along x at
    0.1 m/s; the platforms start on it, mirrored about its long axis, turned by ``turn_deg``
    about its centroid and moved by ``shift``. The robots of ``mirrored`` (0-based, >= 3)
    start with their end-effectors at the mirror image of their vertex in the line through
    the vertices of their two anchor robots (the robots before them), their platforms
    turned with it."""
    models = [mobman.load_robot(nm) for nm in names]
    n = len(models)
    hand = strip_handedness(n)
    h0 = [m.kinematics(m.neutral()).h for m in models]
    P = np.array([[spacing * k, 0.0 if k % 2 else 0.9 * spacing, h[2]]
                  for k, h in enumerate(h0)])
    r = Formation(n, hand).forward(P)
    start = np.array([[P[k, 0] - h[0], P[k, 1] - h[1], 0.0] for k, h in enumerate(h0)])
    for k in mirrored:  # the end-effector's mirror image in its anchors' line, exactly
        a, b = P[k - 2, :2], P[k - 1, :2]
        e = (b - a) / np.linalg.norm(b - a)
        foot = a + e * ((P[k, :2] - a) @ e)
        yaw = 2.0 * math.atan2(e[1], e[0])
        c_, s_ = math.cos(yaw), math.sin(yaw)
        ee = 2.0 * foot - P[k, :2]
        start[k] = (ee[0] - (c_ * h0[k][0] - s_ * h0[k][1]),
                    ee[1] - (s_ * h0[k][0] + c_ * h0[k][1]), yaw)
    c = P[:, :2].mean(axis=0)
    if mirror:
        start[:, 1] = 2 * c[1] - start[:, 1]
        start[:, 2] = -start[:, 2]
    a = math.radians(turn_deg)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    start[:, :2] = c + (start[:, :2] - c) @ rot.T + np.asarray(shift)
    start[:, 2] += a
    data = {
        "name": "acquisition", "duration": duration, "seed": 1,
        "robots": [{"model": nm, "label": f"R{k + 1}",
                    "initial": {"x": float(x), "y": float(y), "yaw": float(th)}}
                   for k, (nm, (x, y, th)) in enumerate(zip(names, start, strict=True))],
        "formation": {"handedness": list(hand)},
        "trajectory": {"kind": "line", "start": [float(r[0]), float(r[1])],
                       "velocity": [0.1, 0.0], "psi": float(r[2])},
        "shape": {nm: float(r[3 + j]) for j, nm in enumerate(shape_names(n))},
        "kinematic": {"method": method},
        "plant": {"engine": engine},
        "analysis": {"transient_s": transient},
    }
    return Scenario.from_dict(data, "<acquisition test>", EXAMPLES)


def _run(sc):
    sim = build_simulation(sc)
    res = sim.run()
    summary = summarize(sc, sim, res)
    return sim, res, summary


def _check_acquired_and_tracked(sim, res, s, mirrored: bool):
    team = sim.team
    n = team.n
    models = team.models
    assert res.completed, res.stop_reason
    assert s["safety"]["collisions"] == [], s["safety"]["collisions"]
    radii = np.array([m.footprint_radius for m in models])
    _, gaps = footprint_gaps(res.q, radii, sim.environment)
    assert gaps.min() > 0.0
    acq = team.acquisition
    assert s["acquisition_time_s"] > 0.0 and not acq.active
    if mirrored:  # start, grown, turned over; then the car-like robots' turns
        carlike = [m.platform.kind == "carlike" for m in models]
        assert len(acq.waypoints) == 3 or (len(acq.waypoints) > 3 and any(carlike))
    # within the limits: every servo reference inside its envelope, and no measured velocity
    # far beyond its limit (the servo overshoots a reference at the limit a little)
    sa = s["safety"]
    assert max(sa["v_ref_envelope_ratio_max"].values()) <= 1.0 + 1e-9, sa
    assert max(sa["velocity_limit_ratio_max"].values()) < 1.5, sa
    # every robot at its own vertex: the formation's handedness from tracking on
    F = Formation(n, team.formation.formation.handedness)
    after = res.t >= s["acquisition_time_s"]
    for k in np.flatnonzero(after)[::200]:
        assert F.handedness_of(res.h[k]) == F.handedness
    task = s["task"]
    assert task["max_error_after_transient"]["position_m"] < 0.05, task
    assert task["max_error_after_transient"]["angle_rad"] < 0.05, task
    return gaps.min()


def test_a_mirrored_team_of_three_turns_over_then_tracks():
    sc = _scenario(["paper", "panda-omni", "tiago"], mirror=True, duration=58.0, transient=8.0)
    sim, res, s = _run(sc)
    gap = _check_acquired_and_tracked(sim, res, s, mirrored=True)
    print(f"3 robots mirrored: acquired in {s['acquisition_time_s']:.1f} s, smallest gap "
          f"{gap:.3f} m, error after the transient {s['task']['max_error_after_transient']}, "
          f"largest measured velocity / limit "
          f"{max(s['safety']['velocity_limit_ratio_max'].values()):.2f}")


def test_the_unfolding_s_paths_are_parallel_and_keep_their_spacing():
    """The waypoints: growing keeps the shape, turning over mirrors it at a line touching the
    team, along which every pair keeps at least its spacing."""
    from mobman.control.acquisition import unfold_spacing, unfold_waypoints

    rng = np.random.default_rng(3)
    for n in range(3, 8):
        P = np.column_stack([rng.uniform(-2, 2, (n, 2)), rng.uniform(0.5, 1.0, n)])
        spacing = unfold_spacing(rng.uniform(0.3, 0.6, n), rng.uniform(0.2, 0.8, n), 0.1)
        grown, turned = unfold_waypoints(P, spacing, (10.0, 0.0))
        c = P[:, :2].mean(axis=0)
        k = np.linalg.norm(grown[:, :2] - c, axis=1) / np.linalg.norm(P[:, :2] - c, axis=1)
        np.testing.assert_allclose(k, k[0])  # a homothety about the centroid
        np.testing.assert_array_equal(turned[:, 2], P[:, 2])  # heights kept
        moves = turned[:, :2] - grown[:, :2]
        lengths = np.linalg.norm(moves, axis=1)
        u = moves[np.argmax(lengths)] / lengths.max()
        np.testing.assert_allclose(np.abs(moves @ np.array([-u[1], u[0]])), 0, atol=1e-9)
        along = grown[:, :2] @ np.array([-u[1], u[0]])
        iu = np.triu_indices(n, 1)
        assert np.all(np.abs(along[:, None] - along[None, :])[iu] >= spacing[iu] - 1e-9)
        # the hinge: the robot that does not move touches the line; all move to one side
        assert lengths.min() < 1e-9 and np.all(moves @ u >= -1e-9)
        # mirrored: every prism's handedness flips
        h0 = Formation(n, (1,) * (n - 2)).handedness_of(grown)
        h1 = Formation(n, (1,) * (n - 2)).handedness_of(turned)
        assert all(a == -b for a, b in zip(h0, h1, strict=True))
        # of the two lines touching the team, the one that turns it toward the plan's start
        m = u if lengths.max() > 0 else np.zeros(2)
        d = grown[:, :2] @ m
        other = grown[:, :2] + np.outer(2.0 * ((d.min() if moves @ m @ np.ones(n) > 0 else
                                                d.max()) - d), m)
        assert np.linalg.norm(turned[:, :2].mean(axis=0) - (10, 0)) <= np.linalg.norm(
            other.mean(axis=0) - (10, 0)) + 1e-9


@pytest.mark.slow
@pytest.mark.parametrize("names, method, engine", [
    (["paper", "z1-omni", "ur5-unicycle", "paper"], "pinv", "pinocchio"),
    (["tiago", "paper", "panda-omni", "kinova-carlike", "paper"], "qp", "pinocchio"),
    (["paper", "panda-omni", "tiago"], "pinv", "mujoco"),
    (["paper", "z1-omni", "tiago"], "qp", "mujoco"),
])
def test_mirrored_teams_turn_over_then_track(names, method, engine):
    sc = _scenario(names, mirror=True, duration=110.0, method=method, engine=engine)
    sim, res, s = _run(sc)
    gap = _check_acquired_and_tracked(sim, res, s, mirrored=True)
    print(f"{len(names)} robots mirrored ({method}, {engine}): acquired in "
          f"{s['acquisition_time_s']:.1f} s, smallest gap {gap:.3f} m, error after the "
          f"transient {s['task']['max_error_after_transient']}")


def _partly_mirrored(names, mirrored, **kw):
    sc = _scenario(names, mirrored=mirrored, **kw)
    n = len(names)
    hand = strip_handedness(n)
    sim = build_simulation(sc)
    x0 = np.concatenate([m.ee_position(q) for m, q in
                         zip(sim.team.models, sim.team.initial_configurations(), strict=True)])
    start = Formation(n).handedness_of(x0)
    assert start != hand and any(a == b for a, b in zip(start, hand, strict=True))
    res = sim.run()
    s = summarize(sc, sim, res)
    gap = _check_acquired_and_tracked(sim, res, s, mirrored=True)
    print(f"{n} robots, {mirrored} mirrored (start {start}, formation {hand}), "
          f"{kw.get('engine', 'pinocchio')}: acquired in {s['acquisition_time_s']:.1f} s, "
          f"smallest gap {gap:.3f} m, error after the transient "
          f"{s['task']['max_error_after_transient']}")
    return sim, s


@pytest.mark.parametrize("n", [4, 6])
def test_partly_mirrored_waypoints_move_robots_across_without_meeting(n):
    """Every subset of mirrored prisms: after growing, the robots move only normal to the hinge
    (each pair keeps its distance along it, at least its spacing), and the moved team has the
    formation's handedness."""
    rng = np.random.default_rng(n)
    hand = strip_handedness(n)
    P = np.array([[1.6 * k, 0.0 if k % 2 else 1.44, 0.8] for k in range(n)])
    spacing = unfold_spacing(np.full(n, 0.35), np.full(n, 0.4), 0.1)
    iu = np.triu_indices(n, 1)
    tried = 0
    for _ in range(6):
        Q = P.copy()
        for k in range(3, n):  # some later robots on the wrong side of their anchors' line
            if rng.random() < 0.5:
                a, b = Q[k - 2, :2], Q[k - 1, :2]
                e = (b - a) / np.linalg.norm(b - a)
                Q[k, :2] = 2.0 * (a + e * ((Q[k, :2] - a) @ e)) - Q[k, :2]
        start = Formation(n).handedness_of(Q.ravel())
        if start == hand or all(a == -b for a, b in zip(start, hand, strict=True)):
            continue
        tried += 1
        grown, moved = unfold_waypoints(Q, spacing, (20.0, 0.0), hand)
        assert Formation(n).handedness_of(moved.ravel()) == hand
        np.testing.assert_allclose(moved[:, 2], Q[:, 2])
        step = moved[:, :2] - grown[:, :2]
        lengths = np.linalg.norm(step, axis=1)
        assert np.any(lengths > 0.0)
        u = np.array([-step[np.argmax(lengths), 1], step[np.argmax(lengths), 0]])
        u /= np.linalg.norm(u)
        np.testing.assert_allclose(step @ u, 0.0, atol=1e-9)  # all across, none along
        along = grown[:, :2] @ u
        sep = np.abs(along[:, None] - along[None, :])[iu]
        assert np.all(sep >= spacing[iu] - 1e-9)
        # growing about the centroid keeps the shape (the start's handedness)
        assert Formation(n).handedness_of(grown.ravel()) == start
    assert tried >= 2


@pytest.mark.slow
@pytest.mark.parametrize("names, mirrored, method, engine", [
    (["paper", "z1-omni", "ur5-unicycle", "paper"], (3,), "pinv", "pinocchio"),
    (["tiago", "paper", "panda-omni", "kinova-carlike", "paper", "z1-omni"], (4,), "pinv",
     "pinocchio"),
    (["tiago", "paper", "panda-omni", "kinova-carlike", "paper", "z1-omni"], (5,), "qp",
     "pinocchio"),
    (["paper", "z1-omni", "ur5-unicycle", "paper"], (3,), "pinv", "mujoco"),
    (["paper", "panda-omni", "tiago", "paper", "z1-omni", "paper"], (4,), "pinv", "mujoco"),
])
def test_partly_mirrored_teams_are_acquired_then_track(names, mirrored, method, engine):
    _partly_mirrored(names, mirrored, duration=110.0, method=method, engine=engine)


@pytest.mark.slow
@pytest.mark.parametrize("mirrored, method, engine", [
    ((3,), "pinv", "pinocchio"),
    ((3,), "qp", "pinocchio"),
    ((3,), "pinv", "mujoco"),
    ((3, 5), "qp", "pinocchio"),
    ((3, 5), "pinv", "pinocchio"),  # TIAGo's arm_1_joint kept inside its limits while growing
])
def test_a_carlike_robot_that_moves_across_turns_toward_its_vertex(mirrored, method, engine):
    """The car-like robot on the wrong side of its anchors' line: it moves across along its
    heading, then turns on its arc (waypoints after the move across) until it faces its
    end-effector's point at the plan's start, and the team is acquired without contact."""
    names = ["tiago", "paper", "panda-omni", "kinova-carlike", "paper", "z1-omni"]
    sim, s = _partly_mirrored(names, mirrored, duration=150.0, method=method, engine=engine)
    w = sim.team.acquisition.waypoints
    assert len(w) > 3
    moving = [k for k in range(len(names)) if np.any(w[3][k] != w[2][k])]
    assert moving == [3]  # the others wait while it turns


def test_a_carlike_robot_turns_toward_its_target_on_its_radius():
    """The turn's waypoints lie on one circle of the given radius, tangent to the move across
    at its end, and its last tangent points at the target; the other robots stay."""
    hand = strip_handedness(6)
    moved = np.array([[1.6 * k, 0.0 if k % 2 else 1.44, 0.8] for k in range(6)])
    grown = moved.copy()
    grown[3, 1] += 1.0  # robot 3 moved across toward -y, to (4.8, 0)
    target = moved[:, :2].copy()
    target[3] = (7.0, -2.0)
    radii = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0])
    legs = turn_legs(grown, moved, target, radii, np.full((6, 6), 0.5), hand)
    assert len(legs) >= 2
    pts = np.array([w[3, :2] for w in legs])
    c = np.array([5.8, 0.0])  # left of the way down (-y) at (4.8, 0), radius 1
    np.testing.assert_allclose(np.linalg.norm(pts - c, axis=1), 1.0, atol=1e-12)
    for w in legs:
        np.testing.assert_array_equal(np.delete(w, 3, axis=0), np.delete(moved, 3, axis=0))
        assert Formation(6).handedness_of(w.ravel()) == hand
    p = pts[-1]
    tangent = np.array([-(p - c)[1], (p - c)[0]])  # counter-clockwise
    to_target = target[3] - p
    assert abs(tangent[0] * to_target[1] - tangent[1] * to_target[0]) < 1e-9
    assert tangent @ to_target > 0.0
    # too close to a team-mate: no turn
    assert turn_legs(grown, moved, target, radii, np.full((6, 6), 3.0), hand) == []



@pytest.mark.slow
@pytest.mark.parametrize("names, turn, shift, method", [
    (["paper", "z1-omni", "tiago"], 120.0, (1.5, -1.0), "pinv"),
    (["paper", "panda-omni", "tiago", "paper"], 90.0, (0.0, 0.0), "pinv"),
    (["paper", "ur5-unicycle", "z1-omni", "paper", "tiago"], 180.0, (2.0, 1.0), "qp"),
    (["tiago", "paper", "panda-omni", "kinova-carlike", "paper", "z1-omni"], 150.0,
     (-1.5, 2.0), "pinv"),
])
def test_turned_and_moved_teams_are_acquired_then_tracked(names, turn, shift, method):
    sc = _scenario(names, turn_deg=turn, shift=shift, duration=80.0, method=method)
    sim, res, s = _run(sc)
    gap = _check_acquired_and_tracked(sim, res, s, mirrored=False)
    print(f"{len(names)} robots turned by {turn} deg, moved by {shift} ({method}): acquired "
          f"in {s['acquisition_time_s']:.1f} s, smallest gap {gap:.3f} m, error after the "
          f"transient {s['task']['max_error_after_transient']}")


def test_the_smallest_turning_radius_is_the_bicycle_models():
    """A car-like platform turns its rear axle on wheelbase / tan(max_steer) at full lock (the
    radius its turn after moving across is built on); the others turn in place."""
    from mobman.robots.platforms import Platform

    car = Platform("carlike", wheelbase=0.4, max_steer=0.5)
    assert car.min_turning_radius_m == pytest.approx(0.4 / math.tan(0.5), rel=1e-15)
    # the path the integrator drives at full lock: the rear axle's distance from the centre
    q = car.integrate(np.array([0.0, 0.0, 0.0, 0.5]), np.array([0.2, 0.0]), 1.0)
    centre = np.array([0.0, car.min_turning_radius_m])
    assert np.linalg.norm(q[:2] - centre) == pytest.approx(car.min_turning_radius_m, rel=1e-6)
    assert Platform("unicycle").min_turning_radius_m == 0.0
    assert Platform("omni").min_turning_radius_m == 0.0
