"""Tests of mobman.control.avoidance: impedance filter, eq. 16-17, Lambda entries per platform."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mobman.control.avoidance import (
    AvoidanceVelocities,
    ImpedanceFilter,
    ObstacleAvoidance,
    platform_avoidance_vector,
)
from mobman.errors import RobotSpecError, ScenarioError, SimulationError
from mobman.robots.platforms import PLATFORM_KINDS
from mobman.world.environment import CylinderObstacle, Environment
from mobman.world.sensing import LaserRangefinder


def step_response(inertia, damping, stiffness, force, t):
    """Closed-form response of I y'' + B y' + K y = F from rest."""
    wn = math.sqrt(stiffness / inertia)
    zeta = damping / (2.0 * math.sqrt(stiffness * inertia))
    static = force / stiffness
    if zeta < 1.0:
        wd = wn * math.sqrt(1.0 - zeta**2)
        envelope = np.exp(-zeta * wn * t)
        return static * (
            1.0 - envelope * (np.cos(wd * t) + zeta / math.sqrt(1.0 - zeta**2) * np.sin(wd * t))
        )
    if zeta > 1.0:
        root = wn * math.sqrt(zeta**2 - 1.0)
        s1, s2 = -zeta * wn + root, -zeta * wn - root
        return static * (1.0 + (s2 * np.exp(s1 * t) - s1 * np.exp(s2 * t)) / (s1 - s2))
    return static * (1.0 - np.exp(-wn * t) * (1.0 + wn * t))


@pytest.mark.parametrize(
    ("inertia", "damping", "stiffness"),
    [(1.0, 0.4, 4.0), (0.5, 6.0, 2.0), (2.0, 4.0, 2.0)],  # under-, over-, critically damped
    ids=["underdamped", "overdamped", "critical"],
)
def test_step_response_matches_closed_form(inertia, damping, stiffness):
    dt, force = 0.05, 1.7
    filt = ImpedanceFilter(inertia, damping, stiffness, dt)
    n = 400
    got = np.array([float(filt.step(force)) for _ in range(n)])
    expected = step_response(inertia, damping, stiffness, force, dt * np.arange(1, n + 1))
    np.testing.assert_allclose(got, expected, rtol=0.0, atol=1e-12 * max(1.0, force / stiffness))


def test_steady_state_and_reset():
    filt = ImpedanceFilter(1.0, 3.0, 5.0, 0.01)
    for _ in range(3000):
        y = filt.step(2.0)
    assert float(y) == pytest.approx(2.0 / 5.0, abs=1e-10)
    assert float(filt.rate) == pytest.approx(0.0, abs=1e-10)
    filt.reset()
    assert float(filt.output) == 0.0 and float(filt.rate) == 0.0
    assert float(filt.step(0.0)) == 0.0


@given(st.floats(0.01, 10), st.floats(0.01, 10), st.floats(0.01, 10), st.floats(1e-4, 1e3))
def test_discretisation_is_stable_for_any_dt(inertia, damping, stiffness, dt):
    filt = ImpedanceFilter(inertia, damping, stiffness, dt)
    eigenvalues = np.linalg.eigvals(filt.transition)
    assert np.all(np.abs(eigenvalues) < 1.0)


def test_large_dt_stays_bounded_and_converges():
    filt = ImpedanceFilter(1.0, 0.1, 100.0, dt=10.0)  # dt >> 1 / natural frequency
    outputs = [float(filt.step(1.0)) for _ in range(200)]
    assert np.all(np.isfinite(outputs))
    assert max(abs(o) for o in outputs) < 2.0 / 100.0 + 1e-12  # below the overshoot bound
    assert outputs[-1] == pytest.approx(0.01, abs=1e-9)


def test_channels_are_independent_filters():
    params = dict(inertia=[1.0, 2.0, 0.5], damping=[0.3, 5.0, 1.0], stiffness=[4.0, 1.0, 2.0])
    multi = ImpedanceFilter(**params, dt=0.02, shape=(3,))
    singles = [
        ImpedanceFilter(params["inertia"][k], params["damping"][k], params["stiffness"][k], 0.02)
        for k in range(3)
    ]
    rng = np.random.default_rng(0)
    for _ in range(50):
        force = rng.normal(size=3)
        got = multi.step(force)
        expected = [float(f.step(force[k])) for k, f in enumerate(singles)]
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-15)


def test_filter_validation():
    for kwargs, field in [
        ({"inertia": 0.0}, "inertia"),
        ({"damping": -1.0}, "damping"),
        ({"stiffness": math.nan}, "stiffness"),
        ({"dt": 0.0}, "dt"),
    ]:
        args = {"inertia": 1.0, "damping": 1.0, "stiffness": 1.0, "dt": 0.1} | kwargs
        with pytest.raises(ScenarioError) as info:
            ImpedanceFilter(**args)
        assert info.value.field == field


# --- eq. 16-17 ------------------------------------------------------------------------


def make(**kwargs):
    args = dict(k_u=0.8, k_omega=1.2, d_o=1.0, impedance=(0.1, 1.0, 2.0), dt=0.01) | kwargs
    return ObstacleAvoidance(**args)


def test_zero_force_beyond_d_o_and_relaxation():
    avoid = make()
    for d in (1.0, 1.5, math.inf):
        assert avoid.forces(d, 0.2) == (0.0, 0.0)
        assert avoid.update(d, 0.2) == (0.0, 0.0)
    for _ in range(50):
        avoid.update(0.4, 0.1)
    assert avoid.update(0.4, 0.1).u_obs > 0.0
    for _ in range(2000):
        u, w = avoid.update(2.0, 0.1)
    assert abs(u) < 1e-9 and abs(w) < 1e-9


def test_forces_match_eq_16_17_and_grow_closer():
    avoid = make()
    d, alpha = 0.3, -0.4  # obstacle on the right (CCW convention)
    f_u, f_w = avoid.forces(d, alpha)
    push = (1.0 - d) * (math.pi / 2 - abs(alpha))
    assert f_u == pytest.approx(0.8 * push)
    assert f_w == pytest.approx(1.2 * push)  # turn left, away from the right-hand obstacle
    distances = np.linspace(0.99, 0.0, 30)
    forces = np.array([avoid.forces(x, 0.3) for x in distances])
    assert np.all(np.diff(forces[:, 0]) > 0) and np.all(np.diff(np.abs(forces[:, 1])) > 0)
    # Filtered values too: after settling, u_obs = F / K grows as d decreases.
    settled = []
    for x in (0.9, 0.6, 0.3):
        avoid.reset()
        for _ in range(1000):
            out = avoid.update(x, 0.3)
        settled.append(out.u_obs)
        assert out.u_obs == pytest.approx(avoid.forces(x, 0.3)[0] / 2.0, rel=1e-9)
    assert settled[0] < settled[1] < settled[2]


def test_turns_away_and_sign_zero():
    avoid = make()
    assert avoid.forces(0.5, 0.3)[1] < 0.0  # obstacle on the left -> clockwise
    assert avoid.forces(0.5, -0.3)[1] > 0.0  # on the right -> counter-clockwise
    assert avoid.forces(0.5, 0.0)[1] > 0.0  # dead ahead: sign(0) = 1, turn left
    assert avoid.forces(0.5, -0.0)[1] > 0.0
    paper = make(alpha_convention="cw")  # eq. 17 verbatim, alpha clockwise positive
    assert paper.forces(0.5, 0.3)[1] > 0.0  # obstacle on the right -> CCW
    assert paper.forces(0.5, 0.0)[1] > 0.0
    assert paper.forces(0.5, 0.3) == pytest.approx(avoid.forces(0.5, -0.3))


def test_obstacles_behind_do_not_push():
    avoid = make()
    assert avoid.forces(0.2, 2.0) == (0.0, 0.0)
    assert avoid.forces(0.2, math.pi / 2) == (0.0, 0.0)
    assert avoid.forces(0.2, 2 * math.pi + 0.1) == pytest.approx(avoid.forces(0.2, 0.1))


def test_vectorised_over_robots_matches_scalar():
    n = 5
    many = make(n_robots=n)
    singles = [make() for _ in range(n)]
    rng = np.random.default_rng(3)
    for _ in range(40):
        d = rng.uniform(0.0, 1.5, n)
        alpha = rng.uniform(-2.0, 2.0, n)
        alpha[0] = 0.0
        out = many.update(d, alpha)
        for k in range(n):
            ref = singles[k].update(d[k], alpha[k])
            assert out.u_obs[k] == pytest.approx(ref.u_obs, abs=1e-15)
            assert out.omega_obs[k] == pytest.approx(ref.omega_obs, abs=1e-15)


def test_invalid_inputs():
    avoid = make()
    with pytest.raises(SimulationError):
        avoid.update(math.nan, 0.0)
    with pytest.raises(SimulationError):
        make(n_robots=2).update(np.array([0.5, 0.5]), np.array([0.0, math.inf]))
    with pytest.raises(ScenarioError, match="alpha_convention"):
        make(alpha_convention="left")
    with pytest.raises(ScenarioError, match="d_o"):
        make(d_o=-1.0)
    with pytest.raises(ScenarioError, match="impedance"):
        make(impedance=(1.0, 1.0))


@pytest.mark.parametrize("side", [1.0, -1.0], ids=["obstacle_left", "obstacle_right"])
def test_unicycle_closed_loop_turns_away_and_keeps_clear(side):
    """A unicycle driving at a cylinder just off its path swerves away, no collision."""
    dt = 0.02
    laser = LaserRangefinder(n_beams=91, max_range=3.0)
    env = Environment((CylinderObstacle((3.0, side * 0.15), 0.3, 0.2),))
    avoid = ObstacleAvoidance(2.0, 8.0, 1.2, impedance=(0.05, 0.6, 1.0), dt=dt)
    x, y, th, u_ref, goal = 0.0, 0.0, 0.0, 0.4, (6.0, 0.0)
    first_turn, min_gap = 0.0, math.inf
    for _ in range(2000):
        if math.hypot(x - goal[0], y - goal[1]) < 0.1:
            break
        d, alpha = laser.scan((x, y, th), env).nearest()
        lam = platform_avoidance_vector("unicycle", avoid.update(d, alpha))
        # Nominal heading control toward the goal (stands in for the primary task).
        w_goal = 1.0 * math.remainder(math.atan2(goal[1] - y, goal[0] - x) - th, 2 * math.pi)
        u, w = max(u_ref + lam[0], 0.05), w_goal + lam[1]
        x, y, th = x + u * math.cos(th) * dt, y + u * math.sin(th) * dt, th + w * dt
        first_turn = first_turn if first_turn or abs(th) < 0.05 else math.copysign(1.0, th)
        min_gap = min(min_gap, env.clearances(np.array([[x, y]]), 0.25)[0])
    assert first_turn == -side  # first swerve away: clockwise for an obstacle on the left
    assert min_gap > 0.1
    assert math.hypot(x - goal[0], y - goal[1]) < 0.1  # and got past it, to the goal


# --- Lambda entries per platform kind ------------------------------------------------


def test_platform_vectors():
    vel = AvoidanceVelocities(0.3, -0.2)
    np.testing.assert_allclose(platform_avoidance_vector("unicycle", vel), [-0.3, -0.2])
    omni = platform_avoidance_vector("omni", vel, lateral_lever_arm=0.5)
    np.testing.assert_allclose(omni, [-0.3, -0.1, -0.2])  # swerves right while turning right
    batch = AvoidanceVelocities(np.array([0.1, 0.2]), np.array([0.3, -0.4]))
    assert platform_avoidance_vector("omni", batch).shape == (2, 3)
    assert platform_avoidance_vector("unicycle", batch).shape == (2, 2)


@pytest.mark.parametrize("speed", [1.0, 0.3, -0.7, 0.0])
@pytest.mark.parametrize("phi", [0.0, 0.25, -0.4])
def test_carlike_steering_adds_the_yaw_rate(speed, phi):
    """Steering to phi* changes the bicycle's yaw rate u tan(phi) / L by omega_obs."""
    wheelbase, k_s, omega_obs = 0.6, 2.0, -0.15
    vel = AvoidanceVelocities(0.3, omega_obs)
    lam = platform_avoidance_vector(
        "carlike", vel, wheelbase=wheelbase, speed=speed, steering_angle=phi, steering_gain=k_s
    )
    assert lam[0] == -0.3
    phi_target = phi + lam[1] / k_s
    u_eff = speed if abs(speed) >= 0.1 else 0.1
    added = u_eff * (math.tan(phi_target) - math.tan(phi)) / wheelbase
    assert added == pytest.approx(omega_obs, rel=1e-12)
    zero = platform_avoidance_vector(
        "carlike", AvoidanceVelocities(0.0, 0.0), wheelbase=wheelbase, steering_angle=phi
    )
    np.testing.assert_allclose(zero, [0.0, 0.0], atol=1e-15)
    clipped = platform_avoidance_vector(
        "carlike",
        AvoidanceVelocities(0.0, -50.0),
        wheelbase=wheelbase,
        max_steer=0.5,
        steering_angle=phi,
        steering_gain=1.0,
    )
    assert phi + clipped[1] == pytest.approx(-0.5)


def test_platform_vector_errors():
    vel = AvoidanceVelocities(0.1, 0.1)
    with pytest.raises(RobotSpecError) as info:
        platform_avoidance_vector("hovercraft", vel)
    for kind in PLATFORM_KINDS:
        assert kind in str(info.value)
    with pytest.raises(RobotSpecError, match="wheelbase"):
        platform_avoidance_vector("carlike", vel)
