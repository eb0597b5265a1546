"""Compiled kernels (:mod:`mobman.jit`) against NumPy references written here.

- formation: ``_wrap`` = :func:`wrap_angle` bit for bit; :meth:`FormationController.compute`
  = eq. 7 assembled from the public :class:`Formation` API (and ``np.linalg.solve`` on J_F);
- environment: clearances = brute-force distances (polygon edges for boxes);
- QP: ``_violation_and_gap`` = ``max(lb - v, v - ub, G v - h, 0)`` and the smallest gap.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import mobman
from mobman.control.compensation import CompensationGains, DynamicCompensation
from mobman.control.formation import Formation, FormationController, wrap_angle
from mobman.control.formation.kinematics import wrap_angle_impl as _wrap
from mobman.control.kinematic.qp_problem import QPData
from mobman.control.kinematic.qp_problem import violation_and_gap_impl as _violation_and_gap
from mobman.control.kinematic.secondary import SecondaryObjectives
from mobman.jit import compiled_entry, jit
from mobman.robots.dynamics import _reduce_by_column, regressor_reduce
from mobman.world.environment import BoxObstacle, CylinderObstacle, Environment


def _bits(x: float) -> bytes:
    return struct.pack("<d", float(x))


# ---------------------------------------------------------------------------- formation
EDGE_ANGLES = [0.0, -0.0, math.pi, -math.pi, 2 * math.pi, -2 * math.pi, 3 * math.pi,
               -3 * math.pi, math.nextafter(math.pi, 0.0), math.nextafter(math.pi, 4.0),
               math.nextafter(-math.pi, 0.0), math.nextafter(-math.pi, -4.0), 1e3, -1e3,
               5e-324, -5e-324]


@pytest.mark.parametrize("a", EDGE_ANGLES)
def test_wrap_kernel_edge_values_bit_for_bit(a) -> None:
    assert _bits(_wrap(a)) == _bits(wrap_angle(a))


#: the one input found (scanning +-6 ulps around every odd multiple of pi up to 301 pi) whose
#: wrapped value leaves (-pi, pi]: pi + 1 ulp rounds to exactly -pi
_PI_PLUS_ULP = math.nextafter(math.pi, 4.0)


@pytest.mark.parametrize(
    "a",
    EDGE_ANGLES,
)
def test_wrap_angle_range(a) -> None:
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.remainder(w - a, 2 * math.pi), 0.0, abs_tol=1e-12)


@settings(max_examples=300, deadline=None)
@given(st.floats(-1e3, 1e3))
def test_wrap_kernel_bit_for_bit(a) -> None:
    assert _bits(_wrap(a)) == _bits(wrap_angle(a))


@pytest.mark.parametrize("a", [math.inf, -math.inf, math.nan])
def test_wrap_kernel_non_finite(a) -> None:
    with np.errstate(invalid="ignore"):
        assert math.isnan(_wrap(a)) and math.isnan(wrap_angle(a))


@st.composite
def controller_cases(draw):
    """A formation of n = 3..8 robots (random handedness), r_d, r_d_dot, gains and actual x
    near f^-1(r_d), with the formation's handedness and well away from degeneracy."""
    n = draw(st.integers(3, 8))
    hand = draw(st.lists(st.sampled_from([1, -1]), min_size=n - 2, max_size=n - 2))
    F = Formation(n, hand)
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    r_d = np.empty(3 * n)
    r_d[:9] = [*rng.uniform(-5, 5, 2), rng.uniform(-3.1, 3.1), *rng.uniform(0.5, 3.0, 2),
               rng.uniform(0.4, math.pi - 0.4), *rng.uniform(0.2, 1.5, 3)]
    for i in range(3, n):
        r_d[3 * i : 3 * i + 3] = [rng.uniform(0.5, 3.0), rng.uniform(0.4, math.pi - 0.4),
                                  rng.uniform(0.2, 1.5)]
    x = F.inverse(r_d) + rng.uniform(-0.08, 0.08, 3 * n)
    assume(F.handedness_of(x) == F.handedness)
    r = F.forward(x)  # raises on a degenerate x: a failed example, not a skip
    assume(np.all(r[F._beta_idx] > 0.2) and np.all(r[F._beta_idx] < math.pi - 0.2))
    assume(np.hypot(*(x[:2] - r[:2])) > 0.1)  # psi well defined
    r_d_dot = rng.uniform(-0.3, 0.3, 3 * n)
    k1 = rng.uniform(0.05, 1.0, 3 * n)
    k2 = rng.uniform(0.5, 5.0, 3 * n)
    return F, r_d, r_d_dot, x, k1, k2


@settings(max_examples=60, deadline=None)
@given(controller_cases(), st.sampled_from(["actual", "desired"]))
def test_controller_matches_eq7_from_public_api(case, jacobian_at) -> None:
    F, r_d, r_d_dot, x, k1, k2 = case
    cmd = FormationController(F, k1, k2, jacobian_at).compute(r_d, r_d_dot, x)
    r = F.forward(x)
    e = F.error(r_d, r)
    r_dot_ref = r_d_dot + k1 * np.tanh(k2 * e)
    x_d = F.inverse(r_d)
    J_inv = F.inverse_jacobian(r if jacobian_at == "actual" else r_d)
    x_d_dot = J_inv @ r_dot_ref
    np.testing.assert_allclose(cmd.r, r, rtol=0, atol=1e-13)
    np.testing.assert_allclose(cmd.r_tilde, e, rtol=0, atol=1e-13)
    np.testing.assert_allclose(cmd.r_dot_ref, r_dot_ref, rtol=0, atol=1e-13)
    np.testing.assert_allclose(cmd.x_d, x_d, rtol=0, atol=1e-12)
    scale = np.abs(J_inv).sum(axis=1) @ np.abs(r_dot_ref) / r.size + 1.0
    np.testing.assert_allclose(cmd.x_d_dot, x_d_dot, rtol=0, atol=1e-11 * scale)
    if jacobian_at == "actual":  # J_F(x)^-1 r_dot_ref, by a dense solve on the forward Jacobian
        J = F.jacobian(x)
        ref = np.linalg.solve(J, r_dot_ref)
        tol = 1e-14 * np.linalg.cond(J) * (np.abs(ref).max() + 1.0) * r.size
        np.testing.assert_allclose(cmd.x_d_dot, ref, rtol=0, atol=max(tol, 1e-11))
    # the error's angles are wrapped into (-pi, pi]
    ang = cmd.r_tilde[F.angle_mask]
    assert np.all(ang > -math.pi) and np.all(ang <= math.pi)


# ---------------------------------------------------------------------------- environment
def _segment_distance(p, a, b) -> float:
    ab = b - a
    t = min(max(float((p - a) @ ab / (ab @ ab)), 0.0), 1.0)
    return float(np.linalg.norm(p - (a + t * ab)))


def _box_signed_distance(p, box: BoxObstacle) -> float:
    """Distance to the rotated rectangle's edges, negative inside (explicit rotation)."""
    c = np.array(box.center)
    hx, hy = box.size[0] / 2, box.size[1] / 2
    R = np.array([[math.cos(box.yaw), -math.sin(box.yaw)],
                  [math.sin(box.yaw), math.cos(box.yaw)]])
    corners = [c + R @ np.array(v) for v in ((hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy))]
    d = min(_segment_distance(p, corners[k], corners[(k + 1) % 4]) for k in range(4))
    local = R.T @ (p - c)
    inside = abs(local[0]) <= hx and abs(local[1]) <= hy
    return -d if inside else d


def _reference_clearances(obstacles, xy, radii) -> np.ndarray:
    n = xy.shape[0]
    out = np.full(n, np.inf)
    for i in range(n):
        p = xy[i]
        for o in obstacles:
            if isinstance(o, CylinderObstacle):
                sd = float(np.linalg.norm(p - np.array(o.center))) - o.radius
            else:
                sd = _box_signed_distance(p, o)
            out[i] = min(out[i], sd - radii[i])
        for j in range(n):
            if j != i:
                out[i] = min(out[i], float(np.linalg.norm(p - xy[j])) - radii[i] - radii[j])
    return out


coord = st.floats(-6.0, 6.0)
cylinders = st.builds(CylinderObstacle, st.tuples(coord, coord), st.floats(0.05, 2.0),
                      st.floats(0.1, 3.0))
boxes = st.builds(BoxObstacle, st.tuples(coord, coord),
                  st.tuples(st.floats(0.05, 3.0), st.floats(0.05, 3.0), st.floats(0.1, 3.0)),
                  st.floats(-4.0, 4.0))


@settings(max_examples=80, deadline=None)
@given(
    obstacles=st.lists(st.one_of(cylinders, boxes), max_size=6),
    xy=st.lists(st.tuples(coord, coord), min_size=1, max_size=6),
    radius=st.floats(0.05, 1.0),
    per_robot=st.booleans(),
    height=st.one_of(st.just(math.inf), st.floats(0.2, 2.5)),
)
def test_clearances_match_brute_force(obstacles, xy, radius, per_robot, height) -> None:
    env = Environment(tuple(obstacles), arm_clearance_height=height)
    P = np.array(xy, dtype=float)
    n = P.shape[0]
    radii = radius * np.linspace(1.0, 1.5, n) if per_robot else np.full(n, radius)
    ref_all = _reference_clearances(obstacles, P, radii)
    low = [o for o in obstacles if o.height < height]
    ref_low = _reference_clearances(low, P, radii)
    got = env.clearances(P, radii if per_robot else radius)
    np.testing.assert_allclose(got, ref_all, rtol=0, atol=1e-12)
    np.testing.assert_allclose(env.clearances(P, radii, only_avoided=True), ref_low,
                               rtol=0, atol=1e-12)
    near = env.nearest_clearance(np.ascontiguousarray(P), radii)
    assert near == pytest.approx(ref_all.min(), abs=1e-12) or near == ref_all.min()


def test_clearances_with_nothing_to_hit_are_inf() -> None:
    env = Environment(())
    got = env.clearances(np.array([[1.0, 2.0]]), 0.3)
    assert got.shape == (1,) and got[0] == math.inf
    assert env.nearest_clearance(np.array([[1.0, 2.0]]), np.array([0.3])) == math.inf
    assert env.nearest_clearance(np.empty((0, 2)), np.empty(0)) == math.inf
    # only tall obstacles, counted by default, skipped with only_avoided
    tall = Environment((CylinderObstacle((3.0, 2.0), 0.5, 2.0),), arm_clearance_height=1.0)
    assert tall.clearances(np.array([[0.0, 2.0]]), 0.3)[0] == pytest.approx(3.0 - 0.5 - 0.3)
    assert tall.clearances(np.array([[0.0, 2.0]]), 0.3, only_avoided=True)[0] == math.inf


# ---------------------------------------------------------------------------- QP
def _reference_violation_gap(v, lb, ub, G, h, m):
    viol = max(0.0, float(np.max(lb - v)), float(np.max(v - ub)))
    gap = min(float(np.min(v - lb)), float(np.min(ub - v)))
    if m:
        Gv = G[:m] @ v
        viol = max(viol, float(np.max(Gv - h[:m])))
        gap = min(gap, float(np.min(h[:m] - Gv)))
    return viol, gap


@settings(max_examples=150, deadline=None)
@given(nv=st.integers(1, 12), md=st.integers(0, 6), seed=st.integers(0, 2**32 - 1),
       data=st.data())
def test_violation_and_gap_match_numpy(nv, md, seed, data) -> None:
    rng = np.random.default_rng(seed)
    m = data.draw(st.integers(0, md))
    v = rng.uniform(-2.0, 2.0, nv)
    lb = -rng.uniform(0.0, 2.0, nv)
    ub = rng.uniform(0.0, 2.0, nv)
    lb[rng.random(nv) < 0.2] = -np.inf  # unbounded entries
    ub[rng.random(nv) < 0.2] = np.inf
    G = rng.standard_normal((md, nv))
    h = rng.uniform(-1.0, 3.0, md)
    G[m:] = 0.0  # inactive rows, as QPData keeps them
    h[m:] = np.inf
    viol, gap = _violation_and_gap(v, lb, ub, G, h, m)
    ref_viol, ref_gap = _reference_violation_gap(v, lb, ub, G, h, m)
    assert viol == pytest.approx(ref_viol, rel=1e-14, abs=1e-14)
    assert gap == pytest.approx(ref_gap, rel=1e-14, abs=1e-14)
    assert viol >= 0.0
    assert (viol > 0.0) == (ref_gap < 0.0)
    d = QPData(nv, 0, md)
    d.lb[:], d.ub[:], d.G[:], d.h[:], d.m_active = lb, ub, G, h, m
    assert d.violation(v) == viol and d.slack(v) == gap


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_violation_of_non_finite_v_is_inf(bad) -> None:
    v = np.array([0.0, bad, 0.0])
    lb, ub = np.full(3, -1.0), np.full(3, 1.0)
    G, h = np.ones((2, 3)), np.array([5.0, np.inf])
    viol, gap = _violation_and_gap(v, lb, ub, G, h, 1)
    assert viol == math.inf and gap == -math.inf


# ---------------------------------------------------------------------------- entry points
# The layers' compiled entry points (no type dispatch) give what Numba's dispatch gives: the
# same bits for arguments of the probed types, and the dispatched kernel for any other layout
# or type (a strided view, a NumPy scalar time step, the regressor reduction of any columns).

def _strided(a: np.ndarray) -> np.ndarray:
    """The same numbers as a strided (not C-contiguous) view."""
    out = np.empty(2 * a.shape[0])[::2]
    out[:] = a
    assert not out.flags.c_contiguous
    return out


def _configuration(robot, rng):
    lo = np.where(robot.position_limited, robot.lower, -3.0)
    hi = np.where(robot.position_limited, robot.upper, 3.0)
    return rng.uniform(lo, hi)


@jit
def _axpy(a, x, y) -> float:
    for i in range(x.shape[0]):
        y[i] += a * x[i]
    return y[0]


def test_compiled_entry_is_the_kernel_for_the_probed_types():
    x, y = np.arange(3.0), np.ones(3)
    entry = compiled_entry(_axpy, 2.0, x, y)
    assert entry(2.0, x, y) == 1.0 and np.array_equal(y, [1.0, 3.0, 5.0])
    assert compiled_entry(_axpy, 2.0, x, y) is entry  # compiled once, found again


def test_kinematics_through_the_entry_point_and_the_dispatch_agree():
    """The kinematics pass through its entry point and through the dispatched kernel (a
    strided q or h): the same bits."""
    robot = mobman.load_robot("paper")
    assert robot._kinematics_entry is not None
    rng = np.random.default_rng(4)
    for _ in range(5):
        q = _configuration(robot, rng)
        fast = robot.kinematics(q)
        slow = robot.kinematics(_strided(q))  # not C-contiguous: the dispatched kernel
        assert np.array_equal(fast.h, slow.h) and np.array_equal(fast.J, slow.J)
        assert fast.w == slow.w
        h, J = np.empty(3), np.empty((3, robot.nv))
        into = robot._kinematics_into(q, h, J)
        h2 = _strided(np.zeros(3))
        into2 = robot._kinematics_into(_strided(q), h2, np.empty((3, robot.nv)))
        for ks in (into, into2):
            assert np.array_equal(ks.h, fast.h) and np.array_equal(ks.J, fast.J)
            assert ks.w == fast.w


def test_joint_pull_through_the_entry_point_and_the_dispatch_agree():
    """Eq. 18's joint pull through its entry point and through the dispatched kernel
    (strided gains or q): the same bits."""
    robot = mobman.load_robot("tiago")
    rng = np.random.default_rng(5)
    theta_d = rng.uniform(-0.5, 0.5, robot.n_arm)
    fast = SecondaryObjectives(robot, theta_d, k_v=1.5)
    slow = SecondaryObjectives(robot, _strided(theta_d), k_v=1.5)
    for k in range(4):
        q = _configuration(robot, rng)
        a = fast.compute(q, task_scale=0.5 + 0.1 * k).copy()
        b = slow.compute(_strided(q), task_scale=0.5 + 0.1 * k).copy()
        c = fast.compute(_strided(q), task_scale=0.5 + 0.1 * k).copy()
        assert np.array_equal(a, b) and np.array_equal(a, c)
    assert fast._pull_checked[2] is not None  # the entry point was used
    assert slow._pull_checked[2] is None  # strided gains: the dispatched kernel


@pytest.mark.parametrize("name", ("paper", "tiago"))
def test_compensation_step_through_the_entry_point_and_the_dispatch_agree(name):
    """A NumPy float time step takes the dispatched second kernel, a float the entry point:
    the same commands, estimates and counters step after step."""
    robot = mobman.load_robot(name)
    rng = np.random.default_rng(6)
    chi0 = robot.perturbed_parameters(0.3, rng)
    fast, slow = (DynamicCompensation(robot, "adaptive", chi0, CompensationGains(), 0.01)
                  for _ in range(2))
    lim = np.minimum(robot.velocity_limit, 2.0)
    for _ in range(30):
        q = _configuration(robot, rng)
        v = 0.5 * rng.uniform(-lim, lim)
        v_c = v + rng.normal(0.0, 0.1, robot.nv)
        a = fast.compute(q, v, v_c, 0.011)
        b = slow.compute(q, v, v_c, np.float64(0.011))
        assert np.array_equal(a, b)
        assert np.array_equal(fast.chi_hat, slow.chi_hat)
        assert np.array_equal(fast.envelope_center, slow.envelope_center)
    assert (fast.saturated_steps, fast.guarded_steps, fast.at_bound_steps) == \
        (slow.saturated_steps, slow.guarded_steps, slow.at_bound_steps)


def test_regressor_reduction_of_one_run_of_columns_is_the_column_by_column_one():
    """The row-by-row reduction (chi's columns one run, every bundled robot's) gives the bits
    of the column-by-column one, signed zeros, NaN and infinities included."""
    rng = np.random.default_rng(7)
    for nq, nv, nq_p, nv_p, cols in ((6, 5, 3, 2, np.arange(20, 60)),
                                     (9, 8, 3, 2, np.arange(20, 90)),
                                     (5, 5, 0, 0, np.arange(0, 30))):
        T = rng.standard_normal((nq, nv))
        T[0, 0] = -0.0
        Y1, Y2 = rng.standard_normal((2, nq, cols[-1] + 1))
        Y1[0, cols[0]], Y2[0, cols[0]] = -0.0, 0.0
        Y1[min(1, nq - 1), cols[3]], Y2[min(2, nq - 1), cols[4]] = np.nan, np.inf
        v_c, sigma = rng.standard_normal((2, nv))
        H = rng.uniform(0.5, 2.0, nv)
        ni = cols.shape[0]
        fast, slow = np.full((2, nv, ni + 2 * nv), 7.0)
        regressor_reduce(T, Y1, Y2, cols, nq_p, nv_p, v_c, sigma, H, fast)
        regressor_reduce(T, Y1, Y2, cols, nq_p, nv_p, v_c, sigma, H, slow)
        _reduce_by_column(T, Y1, Y2, cols, nq_p, nv_p, H, slow)  # the inertial columns again
        assert np.array_equal(fast.view(np.int64), slow.view(np.int64))
