"""Tests of mobman.control.planning: trajectories, shapes, and their derivatives."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mobman.control.planning import (
    PAPER_SHAPE,
    CircleTrajectory,
    ConstantShape,
    FormationPlan,
    InterpolatedShape,
    LemniscateTrajectory,
    LineTrajectory,
    PaperTrajectory,
    WaypointSpline,
    make_trajectory,
    paper_plan,
    shape_names,
    shape_vector,
)
from mobman.errors import MobmanError, ScenarioError


def _fd_check(sample_pair, times, h=1e-5, atol=1e-6):
    """Finite differences of the value agree with the returned rate (angles unwrapped)."""
    for t in times:
        v_plus, _ = sample_pair(t + h)
        v_minus, _ = sample_pair(t - h)
        _, rate = sample_pair(t)
        diff = np.asarray(v_plus) - np.asarray(v_minus)
        diff = np.where(
            np.abs(diff) > math.pi, diff - 2 * math.pi * np.round(diff / (2 * math.pi)), diff
        )
        np.testing.assert_allclose(diff / (2 * h), rate, atol=atol, err_msg=f"t = {t}")


WAYPOINTS_T = [0.0, 4.0, 9.0, 15.0, 20.0]
WAYPOINTS_P = [[0.0, 0.0], [2.0, 1.0], [4.0, -1.0], [7.0, 0.5], [9.0, 3.0]]

TRAJECTORIES = {
    "paper": PaperTrajectory(),
    "paper_heading": PaperTrajectory(heading_sign=-1.0),
    "line": LineTrajectory((1.0, 2.0), (0.3, -0.1)),
    "line_psi": LineTrajectory((1.0, 2.0), (0.0, 0.0), psi=0.4),
    "circle": CircleTrajectory((1.0, -1.0), 2.0, 0.3, phase=0.5),
    "circle_cw": CircleTrajectory((1.0, -1.0), 2.0, -0.3, heading_sign=1.0),
    "lemniscate": LemniscateTrajectory((0.5, 0.5), 3.0, 30.0),
    "spline": WaypointSpline(WAYPOINTS_T, WAYPOINTS_P),
    "spline_clamped": WaypointSpline(WAYPOINTS_T, WAYPOINTS_P, bc_type="clamped"),
    "spline_psi": WaypointSpline(WAYPOINTS_T, WAYPOINTS_P, psi=[0.0, 1.0, 3.0, -3.0, 0.5]),
}


@pytest.mark.parametrize("name", list(TRAJECTORIES))
def test_centroid_velocity_matches_finite_differences(name):
    traj = TRAJECTORIES[name]
    times = np.linspace(0.3, 19.7, 23)
    _fd_check(traj.sample, times)
    pose, vel = traj.sample(1.0)
    assert pose.shape == (3,) and vel.shape == (3,)


def test_paper_values_at_t0():
    pose, vel = PaperTrajectory().sample(0.0)
    np.testing.assert_allclose(pose, [3.56, 6.0, math.pi / 2])
    # gamma_dot = (x_dot y_ddot - y_dot x_ddot) / v^2 = 0.2 * (-3 * 0.01) / 0.04
    np.testing.assert_allclose(vel, [0.2, 0.0, -0.15], atol=1e-15)
    pose, vel = PaperTrajectory(heading_sign=-1.0).sample(0.0)
    np.testing.assert_allclose([pose[2], vel[2]], [math.pi / 2, 0.15])


def test_paper_trajectory_formula():
    t = 17.3
    pose, vel = PaperTrajectory().sample(t)
    x_dot, y_dot = 0.2, -0.3 * math.sin(0.1 * t)
    assert pose[0] == pytest.approx(0.2 * t + 3.56)
    assert pose[1] == pytest.approx(3 * math.cos(0.1 * t) + 3)
    assert pose[2] == pytest.approx(math.pi / 2 + math.atan2(y_dot, x_dot))
    assert vel[:2] == pytest.approx([x_dot, y_dot])


def test_heading_minus_one_points_h1_along_motion():
    """psi_offset = pi/2, heading_sign = -1: e(psi) = (sin psi, cos psi) is the unit velocity."""
    for traj in [
        CircleTrajectory((0, 0), 2.0, 0.4),
        LemniscateTrajectory(),
        WaypointSpline(WAYPOINTS_T, WAYPOINTS_P),
    ]:
        for t in [0.5, 3.0, 7.7]:
            pose, vel = traj.sample(t)
            u = vel[:2] / np.linalg.norm(vel[:2])
            np.testing.assert_allclose([math.sin(pose[2]), math.cos(pose[2])], u, atol=1e-12)


def test_circle_geometry():
    traj = CircleTrajectory((1.0, -1.0), 2.0, 0.3)
    for t in [0.0, 2.0, 11.0]:
        pose, vel = traj.sample(t)
        assert math.hypot(pose[0] - 1.0, pose[1] + 1.0) == pytest.approx(2.0)
        assert vel[2] == pytest.approx(-0.3)  # heading_sign = -1, gamma_dot = w


def test_lemniscate_is_periodic():
    traj = LemniscateTrajectory((0.5, 0.5), 3.0, 30.0)
    p0, v0 = traj.sample(1.0)
    p1, v1 = traj.sample(31.0)
    np.testing.assert_allclose(p0, p1, atol=1e-12)
    np.testing.assert_allclose(v0, v1, atol=1e-12)


def test_spline_passes_through_waypoints_and_holds_ends():
    for bc in ["natural", "clamped", "not-a-knot"]:
        traj = WaypointSpline(WAYPOINTS_T, WAYPOINTS_P, bc_type=bc)
        for t, p in zip(WAYPOINTS_T, WAYPOINTS_P, strict=True):
            np.testing.assert_allclose(traj.sample(t).pose[:2], p, atol=1e-12)
        pose, vel = traj.sample(25.0)
        np.testing.assert_allclose(pose[:2], WAYPOINTS_P[-1])
        np.testing.assert_allclose(vel, 0.0)
        pose, vel = traj.sample(-1.0)
        np.testing.assert_allclose(pose[:2], WAYPOINTS_P[0])
        assert np.all(np.isfinite(pose))
    clamped = WaypointSpline(WAYPOINTS_T, WAYPOINTS_P, bc_type="clamped")
    np.testing.assert_allclose(clamped.sample(0.0).velocity, 0.0, atol=1e-15)
    # at rest at the start, psi points where the centroid starts moving
    psi0 = clamped.sample(0.0).pose[2]
    psi_eps = clamped.sample(1e-3).pose[2]
    assert abs(psi0 - psi_eps) < 1e-2
    psi_end = clamped.sample(20.0).pose[2]
    assert abs(wrap(psi_end - clamped.sample(20.0 - 1e-3).pose[2])) < 1e-2


def wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def test_spline_psi_values_interpolated():
    traj = TRAJECTORIES["spline_psi"]
    for t, psi in zip(WAYPOINTS_T, np.unwrap([0.0, 1.0, 3.0, -3.0, 0.5]), strict=True):
        assert traj.sample(t).pose[2] == pytest.approx(psi)


def test_spline_is_c2():
    traj = WaypointSpline(WAYPOINTS_T, WAYPOINTS_P)
    h = 1e-7
    for tk in WAYPOINTS_T[1:-1]:
        a_minus = (traj.sample(tk - h).velocity - traj.sample(tk - 2 * h).velocity) / h
        a_plus = (traj.sample(tk + 2 * h).velocity - traj.sample(tk + h).velocity) / h
        np.testing.assert_allclose(a_minus[:2], a_plus[:2], atol=1e-4)


def test_spline_stopping_inside_needs_psi():
    with pytest.raises(ScenarioError, match="psi"):
        WaypointSpline([0, 1, 2], [[0, 0], [1, 0], [0, 0]], bc_type="clamped")
    WaypointSpline([0, 1, 2], [[0, 0], [1, 0], [0, 0]], psi=[0, 0, 0], bc_type="clamped")


@pytest.mark.parametrize(
    "kind, params, field",
    [
        ("circle", {"radius": -1.0}, "trajectory.radius"),
        ("circle", {"radius": math.nan}, "trajectory.radius"),
        ("circle", {"angular_speed": 0.0}, "trajectory.angular_speed"),
        ("lemniscate", {"period": 0.0}, "trajectory.period"),
        ("line", {"start": (0, 0), "velocity": (0, 0)}, "trajectory.velocity"),
        ("line", {"start": (0, 0, 0), "velocity": (1, 0)}, "trajectory.start"),
        ("spline", {"times": [0, 0], "points": [[0, 0], [1, 1]]}, "trajectory.times"),
        ("spline", {"times": [0, 1], "points": [[0, 0]]}, "trajectory.points"),
        ("paper", {"heading_sign": 0.5}, "trajectory.heading_sign"),
        ("paper", {"radius": 1.0}, "trajectory"),
    ],
)
def test_invalid_parameters(kind, params, field):
    with pytest.raises(ScenarioError) as info:
        make_trajectory(kind, **params)
    assert info.value.field == field
    assert isinstance(info.value, MobmanError)


def test_make_trajectory_registry():
    assert isinstance(make_trajectory("paper"), PaperTrajectory)
    traj = make_trajectory("circle", center=(0, 0), radius=1.5, angular_speed=0.2)
    assert isinstance(traj, CircleTrajectory) and traj.radius == 1.5
    with pytest.raises(ScenarioError) as info:
        make_trajectory("spiral")
    msg = str(info.value)
    for kind in ["paper", "line", "circle", "lemniscate", "spline"]:
        assert kind in msg
    assert info.value.field == "trajectory.kind"


# ----------------------------------------------------------------------------- shapes
def test_shape_from_names():
    assert shape_names(4) == ["p", "q", "beta", "z1", "z2", "z3", "q2", "beta2", "z4"]
    s = ConstantShape.from_names(3, **PAPER_SHAPE)
    values, rates = s.sample(5.0)
    np.testing.assert_allclose(values, [1.75, 1.2, 1.4, 0.4, 0.3, 0.3])
    np.testing.assert_allclose(rates, 0.0)
    assert s.n_robots == 3
    with pytest.raises(ScenarioError, match="q2"):
        shape_vector(4, PAPER_SHAPE)
    with pytest.raises(ScenarioError, match="expected"):
        shape_vector(3, {**PAPER_SHAPE, "gamma": 1.0})


@pytest.mark.parametrize(
    "values, field",
    [
        ([1, 1, 0.0, 0, 0, 0], "shape.beta"),
        ([0, 1, 1, 0, 0, 0], "shape.p"),
        ([1, 1, 1, 0, 0, 0, -1, 1, 0], "shape.q2"),
        ([1, 1, 1, 0, 0], "shape.values"),
    ],
)
def test_invalid_shapes(values, field):
    with pytest.raises(ScenarioError) as info:
        ConstantShape(values)
    assert info.value.field == field


def test_interpolated_shape_smooth_and_bounded():
    keys = [dict(PAPER_SHAPE), {**PAPER_SHAPE, "p": 2.5, "beta": 0.9}, dict(PAPER_SHAPE)]
    s = InterpolatedShape.from_names(3, [0.0, 5.0, 12.0], keys)
    np.testing.assert_allclose(s.sample(5.0).values[:3], [2.5, 1.2, 0.9])
    np.testing.assert_allclose(s.sample(-1.0).values, shape_vector(3, PAPER_SHAPE))
    np.testing.assert_allclose(s.sample(20.0).rates, 0.0)
    _fd_check(s.sample, np.linspace(0.1, 11.9, 31), atol=1e-7)
    ts = np.linspace(0, 12, 601)
    p = np.array([s.sample(t).values[0] for t in ts])
    beta = np.array([s.sample(t).values[2] for t in ts])
    assert p.min() >= 1.75 - 1e-12 and p.max() <= 2.5 + 1e-12
    assert beta.min() >= 0.9 - 1e-12 and beta.max() <= 1.4 + 1e-12
    # rates vanish at the keys (C1 across keys, C2 by the quintic blend)
    np.testing.assert_allclose(s.sample(5.0).rates, 0.0, atol=1e-12)


def test_formation_plan_concatenates():
    plan = paper_plan()
    r_d, r_d_dot = plan.sample(0.0)
    np.testing.assert_allclose(r_d, [3.56, 6.0, math.pi / 2, 1.75, 1.2, 1.4, 0.4, 0.3, 0.3])
    np.testing.assert_allclose(r_d_dot, [0.2, 0.0, -0.15, 0, 0, 0, 0, 0, 0], atol=1e-15)
    assert plan.n_robots == 3
    _fd_check(plan.sample, np.linspace(0.5, 40, 9))
    with pytest.raises(ScenarioError):
        FormationPlan(PaperTrajectory(), "not a shape")


def test_plan_drives_formation_inverse():
    """The planned r_d is a valid formation: f(f^-1(r_d)) = r_d along the paper trajectory."""
    from mobman.control.formation import Formation, wrap_angle

    F = Formation(3)
    plan = paper_plan()
    for t in np.linspace(0, 60, 13):
        r_d, _ = plan.sample(t)
        r = F.forward(F.inverse(r_d))
        np.testing.assert_allclose(wrap_angle(r - r_d), 0.0, atol=1e-9)


@pytest.mark.parametrize("where", ["instance", "class"])
def test_a_patched_trajectory_or_shape_sample_is_not_fused(where, monkeypatch):
    """The plan's compiled sample stands only for the built-in ``sample`` methods: one
    replaced on the trajectory or the shape (on the object or on its class) turns it off, and
    the plan then samples through the replaced method (here a pass-through: the same numbers).
    """
    plan = paper_plan()
    assert plan._kernel_terms() is not None
    ref = [np.concatenate(plan.sample(t)) for t in (0.0, 3.3, 17.0)]
    for obj, cls in ((plan.centroid, PaperTrajectory), (plan.shape, ConstantShape)):
        calls = []
        original = cls.sample

        def passthrough(self, t, original=original, calls=calls):
            calls.append(t)
            return original(self, t)

        if where == "class":
            monkeypatch.setattr(cls, "sample", passthrough)
        else:
            monkeypatch.setattr(obj, "sample", passthrough.__get__(obj), raising=False)
        assert plan._kernel_terms() is None
        got = [np.concatenate(plan.sample(t)) for t in (0.0, 3.3, 17.0)]
        assert calls == [0.0, 3.3, 17.0]
        for a, b in zip(got, ref, strict=True):
            np.testing.assert_array_equal(a, b)
        monkeypatch.undo()
    assert plan._kernel_terms() is not None
