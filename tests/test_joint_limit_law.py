"""Eq. 13 keeps the joints inside their position limits (saturation in the null space,
mobman.control.kinematic.joint_limits).

Properties (hypothesis, every bundled robot): at random configurations near, at and beyond the
limits, with random tasks and weights, no command takes a position-limited joint past its
velocity bound ``(limit - q) / tau`` (so, with tau at least the step, past its limit in one
step); a command within every bound is the plain eq. 13's, bitwise; when the free inputs keep
the manipulability threshold, the task is still met exactly (the platform takes over); the team
step's fused kernel gives the same command. Closed loop: a task that pulls TIAGo's arm to its
limit (its end-effector driven sideways, the arm weighted to do it) and a null-space pull beyond
a limit: the joint stays inside, the platform makes up the task.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mobman.control.kinematic import KinematicGains, KinematicTask
from mobman.control.kinematic.joint_limits import DEFAULT_TIME_S, limited_coordinates
from mobman.control.kinematic.pinv import PseudoInverseController
from mobman.control.kinematic.secondary import SecondaryObjectives
from mobman.robots.catalog import BUNDLED, load_robot
from tests.test_properties import random_configuration

SETTINGS = settings(max_examples=40, deadline=None)
SEEDS = st.integers(0, 2**32 - 1)
ROBOTS = st.sampled_from(sorted(BUNDLED))
DT = 0.01


@cache
def robot(name: str):
    return load_robot(name)


def _configuration(r, rng, where: str) -> np.ndarray:
    """A random q whose limited joints are inside (``"inside"``), within 0.05 of a limit,
    exactly at one or up to 0.05 beyond (``"near"``)."""
    q = random_configuration(r, rng)
    if where == "near":
        lim, _ = limited_coordinates(r)
        for iq in lim[0]:
            side = rng.integers(3)
            d = rng.choice([0.0, rng.uniform(-0.05, 0.05)])
            if side == 0:
                q[iq] = r.lower[iq] + d
            elif side == 1:
                q[iq] = r.upper[iq] - d
    return q


def _gains(r, rng):
    return KinematicGains.create(r.nv, K=rng.uniform(0.5, 3.0), W=rng.uniform(0.2, 5.0, r.nv))


def _task(r, ks, rng, scale):
    return KinematicTask(ks.h + scale * rng.normal(size=3), scale * rng.normal(size=3),
                         scale * rng.normal(size=r.nv))


def _bounds(r, q, tau):
    lim, b = limited_coordinates(r)
    qv = q[lim[0]]
    lo, hi = (b[0] - qv) / tau, (b[1] - qv) / tau
    hi = np.maximum(hi, -b[2])
    lo = np.minimum(lo, b[2])
    return lim, lo, hi


@SETTINGS
@given(ROBOTS, SEEDS, st.sampled_from(["inside", "near"]),
       st.sampled_from([0.1, 1.0, 10.0]))
def test_no_command_takes_a_joint_past_its_limit(name, seed, where, scale):
    r = robot(name)
    rng = np.random.default_rng(seed)
    q = _configuration(r, rng, where)
    ks = r.kinematics(q)
    gains = _gains(r, rng)
    task = _task(r, ks, rng, scale)
    tau = float(rng.choice([DT, DEFAULT_TIME_S]))
    ctrl = PseudoInverseController(r, gains, joint_limit_time_s=tau)
    v = ctrl.compute(ks, q, np.zeros(r.nv), task, DT)
    plain = PseudoInverseController(r, gains, keep_joint_limits=False).compute(
        ks, q, np.zeros(r.nv), task, DT)
    assert np.all(np.isfinite(v))
    lim, lo, hi = _bounds(r, q, tau)
    x = v[lim[1]]
    tol = 1e-12 * (1.0 + np.abs(x))
    assert np.all(x <= hi + tol) and np.all(x >= lo - tol), (x, lo, hi)
    # one step: a joint inside stays inside, one outside comes no further out
    q1 = q[lim[0]] + DT * x
    lower, upper = r.lower[lim[0]], r.upper[lim[0]]
    inside = (q[lim[0]] >= lower) & (q[lim[0]] <= upper)
    assert np.all(q1[inside] <= upper[inside] + 1e-12)
    assert np.all(q1[inside] >= lower[inside] - 1e-12)
    assert np.all(np.maximum(q1 - upper, lower - q1)[~inside]
                  <= np.maximum(q[lim[0]] - upper, lower - q[lim[0]])[~inside] + 1e-12)
    px = plain[lim[1]]
    if np.all((px <= hi) & (px >= lo)):  # within every bound: the plain law, bitwise
        np.testing.assert_array_equal(v, plain)
    else:  # a saturated joint is at its bound
        at = np.isclose(x, hi, rtol=1e-12, atol=1e-12) | np.isclose(x, lo, rtol=1e-12,
                                                                     atol=1e-12)
        assert at.any()


@SETTINGS
@given(ROBOTS, SEEDS)
def test_far_from_the_limits_the_command_is_eq13_bitwise(name, seed):
    """Joints in the middle of their ranges, moderate tasks: the same bits as the plain law."""
    r = robot(name)
    rng = np.random.default_rng(seed)
    q = r.neutral()
    lim, b = limited_coordinates(r)
    mid, half = 0.5 * (b[0] + b[1]), 0.5 * (b[1] - b[0])
    q[lim[0]] = mid + rng.uniform(-0.3, 0.3, lim.shape[1]) * half
    ks = r.kinematics(q)
    gains = KinematicGains.create(r.nv)
    task = _task(r, ks, rng, 0.02)
    plain = PseudoInverseController(r, gains, keep_joint_limits=False).compute(
        ks, q, np.zeros(r.nv), task, DT)
    _, lo, hi = _bounds(r, q, DEFAULT_TIME_S)
    assert np.all((plain[lim[1]] < hi) & (plain[lim[1]] > lo))  # the premise: inside
    v = PseudoInverseController(r, gains).compute(ks, q, np.zeros(r.nv), task, DT)
    np.testing.assert_array_equal(v, plain)


@SETTINGS
@given(ROBOTS, SEEDS)
def test_with_joints_saturated_the_free_inputs_still_meet_the_task(name, seed):
    """Saturating joints leaves the task to the others: ``J v = p`` whenever the free inputs
    keep the manipulability threshold (no damping), whatever was fixed."""
    r = robot(name)
    rng = np.random.default_rng(seed)
    q = _configuration(r, rng, "near")
    ks = r.kinematics(q)
    gains = _gains(r, rng)
    task = _task(r, ks, rng, 1.0)
    ctrl = PseudoInverseController(r, gains)
    v = ctrl.compute(ks, q, np.zeros(r.nv), task, DT)
    lim, lo, hi = _bounds(r, q, DEFAULT_TIME_S)
    x = v[lim[1]]
    fixed = lim[1][np.isclose(x, hi, rtol=0, atol=1e-12) | np.isclose(x, lo, rtol=0,
                                                                     atol=1e-12)]
    free = np.setdiff1d(np.arange(r.nv), fixed)
    Jr = ks.J[:, free]
    w_free = math.sqrt(max(np.linalg.det(Jr @ Jr.T), 0.0))
    if w_free >= gains.w_threshold * 1.001 and ks.w >= gains.w_threshold:
        p = ctrl.primary_velocity(ks, task)
        np.testing.assert_allclose(ks.J @ v, p, atol=1e-8 * (1.0 + np.abs(v).max()))


@pytest.mark.parametrize("name", sorted(BUNDLED))
def test_the_team_step_s_fused_kernel_keeps_the_limits_too(name):
    """The joint pull and eq. 13 in one kernel (the team step's path) give the command of the
    layers one by one, saturation included."""
    r = robot(name)
    rng = np.random.default_rng(7)
    theta_d = r.neutral()[r.nq_p:] if r.n_arm else np.zeros(0)
    sec = SecondaryObjectives(r, theta_d, k_v=2.0, k_steer=0.0)  # a joint pull only: fused
    ctrl = PseudoInverseController(r, KinematicGains.create(r.nv))
    active = 0
    for _ in range(30):
        q = _configuration(r, rng, "near")
        ks = r.kinematics(q)
        h_d, h_d_dot = ks.h + rng.normal(scale=0.5, size=3), rng.normal(scale=0.5, size=3)
        assert sec._joint_pull_only(q)
        lam = sec.compute(q, None, h_d_dot[:2], 1.0, ks.h)
        plain = ctrl.compute(ks, q, np.zeros(r.nv), KinematicTask(h_d, h_d_dot, lam), DT)
        fused = ctrl._compute_with_pull(ks, q, sec.k_v, sec.theta_d, np.zeros(0), 1.0,
                                        np.empty(r.nv), h_d, h_d_dot, DT)
        np.testing.assert_allclose(fused, plain, rtol=1e-12, atol=1e-12)
        _, lo, hi = _bounds(r, q, DEFAULT_TIME_S)
        free_plain = PseudoInverseController(r, ctrl.gains, keep_joint_limits=False).compute(
            ks, q, np.zeros(r.nv), KinematicTask(h_d, h_d_dot, lam), DT)
        lim, _ = limited_coordinates(r)
        active += int(np.any((free_plain[lim[1]] > hi) | (free_plain[lim[1]] < lo)))
    assert active > 0 or limited_coordinates(r)[0].shape[1] == 0


def _closed_loop(r, ctrl, q, h_d_of, lam_of, T=20.0):
    """Kinematic closed loop q <- integrate(q, v_c, dt); returns the limited joints' worst
    excursion past a limit [rad or m], the largest task error [m] after 2 s, and q."""
    lim, b = limited_coordinates(r)
    worst, err = -math.inf, 0.0
    for k in range(int(T / DT)):
        t = k * DT
        ks = r.kinematics(q)
        h_d, h_d_dot = h_d_of(t)
        v = ctrl.compute(ks, q, np.zeros(r.nv), KinematicTask(h_d, h_d_dot, lam_of(q)), DT)
        if t > 2.0:
            err = max(err, float(np.linalg.norm(h_d - ks.h)))
        q = r.integrate(q, v, DT)
        qv = q[lim[0]]
        worst = max(worst, float(np.max(np.maximum(qv - b[1], b[0] - qv))))
    return worst, err, q


@pytest.mark.parametrize("keep", [False, True])
def test_an_arm_pulled_to_its_limit_stays_inside_and_the_platform_makes_up_the_task(keep):
    """TIAGo (a unicycle) with its arm weighted to do the task (the platform's inputs 50x
    dearer): its end-effector driven sideways at 0.1 m/s for 20 s. The plain law runs the arm
    past its limits; with the limits kept every joint stays inside and the platform (turning,
    then driving) takes the task over, its error as small."""
    r = robot("tiago")
    W = np.ones(r.nv)
    W[:r.nv_p] = 50.0
    gains = KinematicGains.create(r.nv, K=2.0, W=W)
    ctrl = PseudoInverseController(r, gains, keep_joint_limits=keep)
    q0 = r.neutral()
    h0 = r.kinematics(q0).h
    side = np.array([-math.sin(q0[2]), math.cos(q0[2]), 0.0])

    def h_d_of(t):
        return h0 + 0.1 * t * side, 0.1 * side

    worst, err, q = _closed_loop(r, ctrl, q0.copy(), h_d_of, lambda q: np.zeros(r.nv))
    if not keep:
        assert worst > 0.1  # the premise: the plain law leaves the limits (measured 0.23 rad)
    else:
        assert worst <= 1e-9, worst
        assert err < 0.005, err  # measured 0.2 mm, as the plain law
        assert np.linalg.norm(q[:2] - q0[:2]) > 1.0  # the platform moved across


@pytest.mark.parametrize("name, j", [("panda-omni", 0), ("tiago", 1), ("paper", 0),
                                     ("z1-omni", 0)])
def test_a_null_space_pull_beyond_a_limit_stops_at_it(name, j):
    """Eq. 18 pulls an arm joint (TIAGo's arm_1_joint, the others' first) toward 0.5 beyond
    its upper limit while the end-effector holds still: the plain law takes it there; with the
    limits kept it settles at its limit, never past it, and the end-effector stays on its point
    as well."""
    r = robot(name)
    lim, b = limited_coordinates(r)
    iq, upper = int(lim[0][j]), float(b[1][j])
    theta_d = r.neutral()[r.nq_p:].copy()
    theta_d[iq - r.nq_p] = upper + 0.5
    sec = SecondaryObjectives(r, theta_d, k_v=2.0)
    q0 = r.neutral()
    h0 = r.kinematics(q0).h
    runs = {}
    for keep in (False, True):
        ctrl = PseudoInverseController(r, KinematicGains.create(r.nv, L_D=2.0),
                                       keep_joint_limits=keep)
        runs[keep] = _closed_loop(r, ctrl, q0.copy(), lambda t: (h0, np.zeros(3)),
                                  lambda q: sec.compute(q), T=10.0)
    assert runs[False][0] > 0.2  # the premise: the plain law goes past the limit
    worst, err, q = runs[True]
    assert worst <= 1e-9
    assert q[iq] == pytest.approx(upper, abs=1e-3)  # at its limit
    assert err <= runs[False][1] + 1e-3 and err < 5e-3  # measured 0.1-2.6 mm, as the plain law


def test_a_time_constant_below_the_control_period_is_the_period_on_both_paths():
    """tau shorter than the control period would let one step carry a joint past its limit;
    the layer alone and the team step's fused kernel both use the period instead."""
    r = robot("tiago")
    rng = np.random.default_rng(3)
    sec = SecondaryObjectives(r, r.neutral()[r.nq_p:], k_v=2.0, k_steer=0.0)
    short = PseudoInverseController(r, KinematicGains.create(r.nv), joint_limit_time_s=DT / 10)
    period = PseudoInverseController(r, KinematicGains.create(r.nv), joint_limit_time_s=DT)
    fixed = 0
    for _ in range(30):
        q = _configuration(r, rng, "near")
        ks = r.kinematics(q)
        h_d, h_d_dot = ks.h + rng.normal(scale=0.5, size=3), rng.normal(scale=0.5, size=3)
        lam = sec.compute(q, None, h_d_dot[:2], 1.0, ks.h).copy()
        task = KinematicTask(h_d, h_d_dot, lam)
        want = period.compute(ks, q, np.zeros(r.nv), task, DT)
        np.testing.assert_array_equal(short.compute(ks, q, np.zeros(r.nv), task, DT), want)
        fused = short._compute_with_pull(ks, q, sec.k_v, sec.theta_d, np.zeros(0), 1.0,
                                         np.empty(r.nv), h_d, h_d_dot, DT)
        np.testing.assert_allclose(fused, want, rtol=1e-12, atol=1e-12)
        lim, lo, hi = _bounds(r, q, DT)
        w = want[lim[1]]
        fixed += int(np.any((w <= lo + 1e-12) | (w >= hi - 1e-12)))
    assert fixed > 0  # the bounds were met, not only far away
