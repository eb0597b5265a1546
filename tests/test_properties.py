"""Property tests (issue 8) over random shapes, robots and configurations (hypothesis).

- formation (paper §4): ``f(f^-1(r)) = r`` and the handedness for n = 3..6 and random
  handedness per prism; ``J_F^-1 r_dot`` (eq. 5) equals the central difference of ``f^-1``;
  ``J_F(x) J_F^-1(r) = I`` (eq. 4-5);
- every bundled robot: ``J(q) v`` (eq. 1) equals the central difference of ``h`` along
  ``integrate(q, +-v, eps)``;
- the pinv controller (eq. 13): ``J v_c`` equals the primary velocity when undamped; the
  output is finite for any finite input, singular Jacobians included;
- the dynamic compensation (eq. 20) with exact parameters: ``v_ref = M sigma + C v_c + G``,
  closed form of sigma included, and finite.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from mobman.control.compensation import CompensationGains, DynamicCompensation
from mobman.control.formation import Formation, wrap_angle
from mobman.control.kinematic import KinematicGains, KinematicTask
from mobman.control.kinematic.pinv import PseudoInverseController
from mobman.robots.catalog import BUNDLED, load_robot
from mobman.robots.model import KinematicState

SETTINGS = settings(max_examples=15, deadline=None)
SEEDS = st.integers(0, 2**32 - 1)
ROBOTS = st.sampled_from(sorted(BUNDLED))


@cache
def robot(name: str):
    return load_robot(name)


def random_configuration(r, rng: np.random.Generator) -> np.ndarray:
    q = r.neutral()
    q[0], q[1] = rng.uniform(-5.0, 5.0, 2)
    q[2] = rng.uniform(-math.pi, math.pi)
    lo, hi = r.lower.copy(), r.upper.copy()
    free = ~r.position_limited
    lo[free], hi[free] = -math.pi, math.pi
    q[3:] = rng.uniform(lo[3:], hi[3:])
    return q


# ---------------------------------------------------------------------------- formation
@st.composite
def formation_and_r(draw):
    n = draw(st.integers(3, 6))
    hand = draw(st.lists(st.sampled_from([1, -1]), min_size=n - 2, max_size=n - 2))
    F = Formation(n, hand)
    rng = np.random.default_rng(draw(SEEDS))
    r = np.empty(3 * n)
    r[0:2] = rng.uniform(-10, 10, 2)
    r[2] = rng.uniform(-math.pi, math.pi)
    r[3:5] = rng.uniform(0.3, 3.0, 2)
    r[5] = rng.uniform(0.15, math.pi - 0.15)
    r[6:9] = rng.uniform(0.0, 1.5, 3)
    for i in range(3, n):
        r[3 * i] = rng.uniform(0.3, 3.0)
        r[3 * i + 1] = rng.uniform(0.15, math.pi - 0.15)
        r[3 * i + 2] = rng.uniform(0.0, 1.5)
    return F, r, rng


@SETTINGS
@given(formation_and_r())
def test_formation_round_trip(case):
    F, r, _ = case
    x = F.inverse(r)
    r2 = F.forward(x)
    e = r2 - r
    e[F.angle_mask] = wrap_angle(e[F.angle_mask])
    assert np.abs(e).max() < 1e-9
    assert F.handedness_of(x) == F.handedness
    assert np.allclose(F.inverse(r2), x, atol=1e-9)


@SETTINGS
@given(formation_and_r())
def test_formation_inverse_velocity_is_derivative_of_inverse(case):
    F, r, rng = case
    r_dot = rng.normal(size=r.size)
    eps = 1e-6
    fd = (F.inverse(r + eps * r_dot) - F.inverse(r - eps * r_dot)) / (2 * eps)
    an = F.inverse_velocity(r, r_dot)
    assert np.allclose(an, fd, atol=1e-5 * (1 + np.abs(fd).max()))
    assert np.allclose(F.inverse_jacobian(r) @ r_dot, an, atol=1e-9 * (1 + np.abs(an).max()))


@SETTINGS
@given(formation_and_r())
def test_formation_jacobians_are_inverse(case):
    F, r, _ = case
    x = F.inverse(r)
    P = F.jacobian(x) @ F.inverse_jacobian(r)
    assert np.allclose(P, np.eye(F.n_vars), atol=1e-8)


# ---------------------------------------------------------------------------- robots
@SETTINGS
@given(ROBOTS, SEEDS)
def test_robot_jacobian_matches_finite_differences(name, seed):
    r = robot(name)
    rng = np.random.default_rng(seed)
    q = random_configuration(r, rng)
    v = rng.normal(size=r.nv)
    ks = r.kinematics(q)
    eps = 1e-5
    fd = (r.ee_position(r.integrate(q, v, eps)) - r.ee_position(r.integrate(q, -v, eps))) / (
        2 * eps)
    assert np.allclose(ks.J @ v, fd, atol=1e-6 * (1 + np.abs(fd).max())), name
    assert np.allclose(ks.h, r.ee_position(q), atol=1e-12)
    w = math.sqrt(max(np.linalg.det(ks.J @ ks.J.T), 0.0))
    assert math.isclose(ks.w, w, rel_tol=1e-6, abs_tol=1e-9)


# ---------------------------------------------------------------------------- pinv (eq. 13)
def _task(rng, ks, nv, scale=1.0):
    return KinematicTask(ks.h + scale * rng.normal(size=3), scale * rng.normal(size=3),
                         scale * rng.normal(size=nv))


@SETTINGS
@given(ROBOTS, SEEDS)
def test_pinv_tracks_primary_velocity_when_undamped(name, seed):
    r = robot(name)
    rng = np.random.default_rng(seed)
    q = random_configuration(r, rng)
    ks = r.kinematics(q)
    gains = KinematicGains.create(r.nv, W=rng.uniform(0.5, 2.0, r.nv))
    assume(ks.w >= gains.w_threshold)
    ctrl = PseudoInverseController(r, gains, keep_joint_limits=False)
    task = _task(rng, ks, r.nv)
    v_c = ctrl.compute(ks, q, np.zeros(r.nv), task, 0.01)
    primary = ctrl.primary_velocity(ks, task)
    assert np.allclose(ks.J @ v_c, primary, atol=1e-8 * (1 + np.abs(v_c).max()))


@SETTINGS
@given(st.integers(3, 10), st.integers(0, 3), SEEDS, st.sampled_from([1.0, 1e3, 1e6]))
def test_pinv_finite_for_any_finite_input(nv, rank, seed, scale):
    """Rank-deficient (singular) Jacobians, large tasks: v_c stays finite (damped pinv)."""
    r = robot("paper")
    rng = np.random.default_rng(seed)
    J = rng.normal(size=(3, rank)) @ rng.normal(size=(rank, nv)) if rank else np.zeros((3, nv))
    w = math.sqrt(max(np.linalg.det(J @ J.T), 0.0))
    ks = KinematicState(rng.normal(size=3), J, w)
    gains = KinematicGains.create(nv)
    ctrl = PseudoInverseController(r, gains)
    v_c = ctrl.compute(ks, np.zeros(r.nq), np.zeros(nv), _task(rng, ks, nv, scale), 0.01)
    assert v_c.shape == (nv,) and np.all(np.isfinite(v_c))


# ---------------------------------------------------------------------------- eq. 20
@SETTINGS
@given(ROBOTS, SEEDS, st.sampled_from(["fixed", "adaptive"]))
def test_compensation_with_exact_parameters_equals_model(name, seed, mode):
    r = robot(name)
    rng = np.random.default_rng(seed)
    q = random_configuration(r, rng)
    v = rng.normal(scale=0.3, size=r.nv)
    vc1 = rng.normal(scale=0.3, size=r.nv)
    vc2 = vc1 + rng.normal(scale=0.01, size=r.nv)
    dt = 0.01
    gains = CompensationGains(K_v=10.0, L_v=5.0, vc_dot_filter=0.02)
    comp = DynamicCompensation(r, mode, r.parameters(), gains, dt, saturate="none")  # the law
    dyn = r.dynamics(q, v)

    def model_terms(vc, vc_dot):
        sigma = vc_dot + 5.0 * np.tanh(10.0 * (vc - v) / 5.0)
        return dyn.M @ sigma + dyn.C @ vc + dyn.G

    v_ref1 = comp.compute(q, v, vc1)
    scale = 1 + np.abs(v_ref1).max()
    assert np.all(np.isfinite(v_ref1))
    assert np.allclose(v_ref1, model_terms(vc1, np.zeros(r.nv)), atol=1e-8 * scale)
    if mode == "fixed":
        alpha = dt / (0.02 + dt)
        v_ref2 = comp.compute(q, v, vc2)
        assert np.allclose(v_ref2, model_terms(vc2, alpha * (vc2 - vc1) / dt),
                           atol=1e-8 * scale)
    else:
        assert np.all(np.isfinite(comp.chi_hat))
