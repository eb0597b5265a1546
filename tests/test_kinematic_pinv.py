"""Kinematic layer, eq. 13: pseudo-inverse law, null space, closed-loop eq. 14."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mobman
from mobman.control.kinematic import KinematicGains, KinematicTask, make_kinematic_controller
from mobman.control.kinematic.pinv import inv3_sym
from mobman.control.kinematic.secondary import SecondaryObjectives

PAPER = mobman.load_robot("paper")
TIAGO = mobman.load_robot("tiago")


def config(r, seed):
    rng = np.random.default_rng(seed)
    q = r.neutral()
    q[:3] = rng.uniform(-2, 2, 3)
    q[r.nq_p:] += rng.uniform(-0.3, 0.3, r.n_arm)
    return np.clip(q, r.lower, r.upper)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10**6))
def test_inv3_sym_is_the_inverse(seed):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(3, 3))
    A = A @ A.T + 0.1 * np.eye(3)
    np.testing.assert_allclose(inv3_sym(A) @ A, np.eye(3), atol=1e-9)


@pytest.mark.parametrize("r", [PAPER, TIAGO], ids=["paper", "tiago"])
@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 10**6))
def test_weighted_pseudo_inverse_matches_closed_form(r, seed):
    rng = np.random.default_rng(seed)
    W = rng.uniform(0.5, 3.0, r.nv)
    ctrl = make_kinematic_controller("pinv", r, KinematicGains.create(r.nv, W=W))
    ks = r.kinematics(config(r, seed))
    Jp = ctrl.pseudo_inverse(ks)
    Winv = np.diag(1 / W)
    ref = Winv @ ks.J.T @ np.linalg.inv(ks.J @ Winv @ ks.J.T)
    np.testing.assert_allclose(Jp, ref, atol=1e-10)
    np.testing.assert_allclose(ks.J @ Jp, np.eye(3), atol=1e-10)


@pytest.mark.parametrize("r", [PAPER, TIAGO], ids=["paper", "tiago"])
@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 10**6))
def test_null_space_term_does_not_move_the_end_effector(r, seed):
    """Any Lambda changes v_c but not J v_c (eq. 13, second term in N(J))."""
    rng = np.random.default_rng(seed)
    ctrl = make_kinematic_controller("pinv", r, KinematicGains.create(r.nv))
    q = config(r, seed)
    ks = r.kinematics(q)
    h_d, hd_dot = ks.h + rng.normal(0, 0.05, 3), rng.normal(0, 0.1, 3)
    v0 = ctrl.compute(ks, q, np.zeros(r.nv), KinematicTask(h_d, hd_dot, np.zeros(r.nv)), 0.01)
    lam = rng.normal(0, 1.0, r.nv)
    v1 = ctrl.compute(ks, q, np.zeros(r.nv), KinematicTask(h_d, hd_dot, lam), 0.01)
    assert np.linalg.norm(v1 - v0) > 1e-3
    np.testing.assert_allclose(ks.J @ v1, ks.J @ v0, atol=1e-12)
    np.testing.assert_allclose(ks.J @ v0, ctrl.primary_velocity(ks, KinematicTask(h_d, hd_dot,
                               lam)), atol=1e-12)


@pytest.mark.parametrize("r", [PAPER, TIAGO], ids=["paper", "tiago"])
def test_closed_loop_error_decreases_eq14(r):
    """Under perfect velocity tracking h~ obeys eq. 14: V = |h~|^2/2 decreases to zero."""
    ctrl = make_kinematic_controller("pinv", r, KinematicGains.create(r.nv, K=2.0, L_K=0.3))
    sec = SecondaryObjectives(r, r.home[r.nq_p:], k_v=1.0)
    q = r.neutral()
    h_d = r.ee_position(q) + np.array([0.25, -0.2, 0.1])
    dt = 0.002
    V = []
    for _ in range(3000):
        ks = r.kinematics(q)
        e = h_d - ks.h
        V.append(0.5 * e @ e)
        v = ctrl.compute(ks, q, np.zeros(r.nv), KinematicTask(h_d, np.zeros(3), sec.compute(q)),
                         dt)
        q = r.integrate(q, v, dt)
    V = np.array(V)
    assert np.all(np.diff(V) <= 1e-12)
    assert V[-1] < 1e-8


def test_joint_pull_moves_arm_to_desired_joints_in_null_space():
    r = PAPER
    ctrl = make_kinematic_controller("pinv", r, KinematicGains.create(r.nv, K=2.0))
    theta_d = np.array([0.0, -0.6065, 1.2346])
    sec = SecondaryObjectives(r, theta_d, k_v=1.0)
    q = r.neutral()
    q[3:] = [0.3, -0.3, 0.9]
    q0 = q.copy()
    h_d = r.ee_position(q)
    dt = 0.01
    for _ in range(2000):
        ks = r.kinematics(q)
        v = ctrl.compute(ks, q, np.zeros(r.nv), KinematicTask(h_d, np.zeros(3), sec.compute(q)),
                         dt)
        q = r.integrate(q, v, dt)
    # the end-effector holds still while the arm moves toward theta_d; the non-holonomic
    # platform limits how far the self-motion can take it from a fixed end-effector point
    assert np.linalg.norm(r.ee_position(q) - h_d) < 1e-4
    assert np.linalg.norm(q[3:] - theta_d) < 0.35 * np.linalg.norm(q0[3:] - theta_d)


def test_gradient_objective_raises_manipulability():
    r = PAPER
    ctrl = make_kinematic_controller("pinv", r, KinematicGains.create(r.nv))
    sec = SecondaryObjectives(r, r.home[3:], objective="gradient", k_w=5.0)
    q = r.neutral()
    q[3:] = [0.0, -1.2, 2.3]  # folded arm, low manipulability
    h_d = r.ee_position(q)
    w0 = r.manipulability(q)
    for _ in range(300):
        ks = r.kinematics(q)
        v = ctrl.compute(ks, q, np.zeros(r.nv), KinematicTask(h_d, np.zeros(3), sec.compute(q)),
                         0.01)
        q = r.integrate(q, v, 0.01)
    assert r.manipulability(q) > w0 * 1.05
    assert np.linalg.norm(r.ee_position(q) - h_d) < 1e-3


def test_singular_configuration_is_guarded():
    r = PAPER
    ctrl = make_kinematic_controller("pinv", r, KinematicGains.create(r.nv, damping=1e-2,
                                                                       w_threshold=0.05))
    q = r.neutral()
    q[3:] = [0.0, np.pi / 2, 0.0]  # arm stretched straight down: J loses rank
    ks = r.kinematics(q)
    assert ks.w < 1e-12 < ctrl.gains.w_threshold  # the damped branch is the one that runs
    v = ctrl.compute(ks, q, np.zeros(r.nv),
                     KinematicTask(ks.h + [0.1, 0.1, 0.1], np.zeros(3), np.zeros(r.nv)), 0.01)
    assert np.all(np.isfinite(v))
    assert np.abs(v).max() < 10
    q[4] += 1e-4  # next to the singularity: still bounded
    ks = r.kinematics(q)
    v = ctrl.compute(ks, q, np.zeros(r.nv),
                     KinematicTask(ks.h + [0.1, 0.1, 0.1], np.zeros(3), np.zeros(r.nv)), 0.01)
    assert np.abs(v).max() < 10
    with pytest.raises(mobman.ScenarioError, match="damping"):
        KinematicGains.create(r.nv, damping=0.0)


def test_unknown_method_lists_valid_ones():
    with pytest.raises(mobman.ScenarioError, match="pinv"):
        make_kinematic_controller("magic", PAPER, KinematicGains.create(PAPER.nv))
    with pytest.raises(mobman.ScenarioError, match=r"\[gains.K\]"):
        KinematicGains.create(5, K=-1.0)


def test_carlike_platform_steers_toward_the_desired_motion():
    """The steering rate is invisible to J (its column is zero): the secondary objective must
    steer, or a car-like robot can never follow a reference that turns."""
    r = mobman.load_robot("kinova-carlike")
    assert np.all(r.kinematics(r.neutral()).J[:, 1] == 0)
    ctrl = make_kinematic_controller("pinv", r, KinematicGains.create(r.nv, K=1.0, L_K=0.3))
    sec = SecondaryObjectives(r, r.home[r.nq_p:], k_v=1.0)
    q = r.neutral()
    h0 = r.ee_position(q)
    dt = 0.01
    for k in range(4000):  # 40 s: the reference heads along +y (90 deg off the platform)
        t = k * dt
        hd_dot = np.array([0.0, 0.1, 0.0])
        h_d = h0 + t * hd_dot
        ks = r.kinematics(q)
        v = ctrl.compute(ks, q, np.zeros(r.nv),
                         KinematicTask(h_d, hd_dot, sec.compute(q, None, hd_dot)), dt)
        q = r.integrate(q, v, dt)
        assert abs(q[3]) <= r.platform.max_steer + 1e-12
    assert np.linalg.norm(r.ee_position(q) - h_d) < 0.01
    assert abs(np.cos(q[2])) < 0.3  # the platform now drives along the motion (either way)
    assert q[1] > 2.5  # and carries the arm, which alone could never reach 4 m


def test_carlike_steering_stops_at_its_limit():
    r = mobman.load_robot("kinova-carlike")
    q = r.neutral()
    v = np.zeros(r.nv)
    v[0], v[1] = 0.3, 1.0  # steer hard for 3 s
    for _ in range(300):
        q = r.integrate(q, v, 0.01)
        assert abs(q[3]) <= r.platform.max_steer + 1e-12
    assert q[3] == pytest.approx(r.platform.max_steer)
    # the turning radius is the one of the stop: heading rate u tan(max_steer) / L
    q2 = r.integrate(q, v, 0.1)
    assert q2[2] - q[2] == pytest.approx(0.3 * np.tan(r.platform.max_steer) / 0.5 * 0.1,
                                         rel=1e-9)
