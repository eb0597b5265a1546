"""QP kinematic controller (mobman/kinematic/qp.py): eq. 13 with explicit limits."""

from __future__ import annotations

import numpy as np
import pytest
import qpsolvers

from mobman.control.kinematic import make_kinematic_controller
from mobman.control.kinematic.base import KinematicGains, KinematicTask, PlatformConstraint
from mobman.control.kinematic.pinv import PseudoInverseController
from mobman.control.kinematic.qp import VIOLATION_TOLERANCE, QPController, available_qp_solvers
from mobman.errors import SolverError
from mobman.robots.catalog import load_robot

INSTALLED = [s for s in ("osqp", "proxqp", "daqp") if s in qpsolvers.available_solvers]
#: persistent backends by their plain name, plus the same solvers through qpsolvers
SOLVERS = INSTALLED + [f"qpsolvers:{s}" for s in INSTALLED]
DT = 0.01  # control period [s]
# qpsolvers' own OSQP wrapper triggers this osqp warning
pytestmark = pytest.mark.filterwarnings(
    "ignore:The default value of raise_error:PendingDeprecationWarning"
)
_ROBOTS: dict = {}


def robot(name: str):
    if name not in _ROBOTS:
        _ROBOTS[name] = load_robot(name)
    return _ROBOTS[name]


def gains_for(r, W=None, K=1.0):
    return KinematicGains.create(r.nv, K=K, W=1.0 if W is None else W)


def random_inside(r, rng, margin=0.3):
    """A configuration at least ``margin`` inside every position limit."""
    lo = np.where(r.position_limited, r.lower + margin, -np.pi)
    hi = np.where(r.position_limited, r.upper - margin, np.pi)
    q = rng.uniform(lo, np.maximum(hi, lo))
    q[:2] = rng.uniform(-3, 3, 2)
    return q


def small_task(r, ks, rng):
    return KinematicTask(
        ks.h + 0.02 * rng.standard_normal(3),
        0.02 * rng.standard_normal(3),
        0.05 * rng.standard_normal(r.nv),
    )


def check_bounds(ctrl, q, v_prev, v, dt=DT, tol=VIOLATION_TOLERANCE):
    """Velocity, position-over-the-step and acceleration limits hold at v."""
    r = ctrl.robot
    assert np.all(np.abs(v) <= r.velocity_limit + tol)
    q_next = r.integrate(q, v, dt)
    lim = r.position_limited
    assert np.all(q_next[lim] <= np.maximum(r.upper[lim], q[lim]) + tol * dt)
    assert np.all(q_next[lim] >= np.minimum(r.lower[lim], q[lim]) - tol * dt)
    if ctrl.acceleration_limit is not None:
        assert np.all(np.abs(v - v_prev) <= ctrl.acceleration_limit * dt + tol)


# ---------------------------------------------------------------------------- equivalence
@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("name", ["paper", "tiago"])
def test_unconstrained_qp_equals_pinv(name, solver):
    """With no active constraint the QP returns eq. 13's v (same gains and weights)."""
    r = robot(name)
    rng = np.random.default_rng(3)
    g = gains_for(r, W=rng.uniform(0.5, 2.0, r.nv))
    pinv = PseudoInverseController(r, g)
    qp = QPController(r, g, solver=solver)
    v_prev = np.zeros(r.nv)
    for _ in range(8):
        q = random_inside(r, rng)
        ks = r.kinematics(q)
        task = small_task(r, ks, rng)
        expected = pinv.compute(ks, q, v_prev, task, DT)
        # shrink the task until eq. 13 is well inside every bound (no active constraint)
        while np.any(np.abs(expected) > 0.9 * r.velocity_limit):
            task = KinematicTask(ks.h + 0.5 * (task.h_d - ks.h), 0.5 * task.h_d_dot,
                                 0.5 * task.Lambda)
            expected = pinv.compute(ks, q, v_prev, task, DT)
        got = qp.compute(ks, q, v_prev, task, DT)
        assert qp.last_status == "solved"
        np.testing.assert_allclose(got, expected, atol=1e-6)
    assert qp.fallbacks == 0


@pytest.mark.parametrize("solver", INSTALLED)
def test_equivalence_holds_with_singularity_damping(solver):
    """Near a singularity (w < w_threshold) the slack weight reproduces eq. 13's damping."""
    r = robot("paper")
    g = KinematicGains.create(r.nv, damping=1e-2, w_threshold=0.5)
    q = r.neutral()
    ks = r.kinematics(q)
    assert ks.w < g.w_threshold  # damping active
    task = KinematicTask(ks.h + 0.01, np.full(3, 0.01), np.full(r.nv, 0.02))
    expected = PseudoInverseController(r, g).compute(ks, q, np.zeros(r.nv), task, DT)
    got = QPController(r, g, solver=solver).compute(ks, q, np.zeros(r.nv), task, DT)
    np.testing.assert_allclose(got, expected, atol=1e-6)


def test_cost_variant_is_damped_pinv():
    """task="cost" is eq. 13 damped by lambda^2 = c / task_weight; exact as the weight grows."""
    r = robot("paper")
    g = gains_for(r)
    rng = np.random.default_rng(5)
    q = random_inside(r, rng)
    ks = r.kinematics(q)
    task = small_task(r, ks, rng)
    solver = "daqp" if "daqp" in INSTALLED else INSTALLED[0]
    qp = QPController(r, g, solver=solver, task="cost", task_weight=1e3, regularization=0.0)
    got = qp.compute(ks, q, np.zeros(r.nv), task, DT)
    xr, s2 = qp.primary_velocity(ks, task), qp.secondary_velocity(task)
    J = ks.J
    closed = s2 + J.T @ np.linalg.solve(J @ J.T + 1e-3 * np.eye(3), xr - J @ s2)
    np.testing.assert_allclose(got, closed, atol=1e-7)
    exact = PseudoInverseController(r, g).compute(ks, q, np.zeros(r.nv), task, DT)
    stiff = QPController(r, g, solver=solver, task="cost", task_weight=1e9)
    np.testing.assert_allclose(stiff.compute(ks, q, np.zeros(r.nv), task, DT), exact, atol=1e-5)


# ---------------------------------------------------------------------------- build_qp
@pytest.mark.parametrize("task_kind", ["equality", "cost"])
def test_build_qp_matrices(task_kind):
    """Shapes, symmetric P, and the equality-constrained minimiser equals the closed form."""
    r = robot("paper")
    rng = np.random.default_rng(7)
    W = rng.uniform(0.5, 2.0, r.nv)
    g = gains_for(r, W=W)
    ctrl = QPController(r, g, solver=INSTALLED[0], task=task_kind, task_weight=50.0,
                        secondary_weight=2.0, regularization=0.0)
    q = random_inside(r, rng)
    ks = r.kinematics(q)
    task = small_task(r, ks, rng)
    cons = (PlatformConstraint(0.3, np.r_[1.0, 0.5, np.zeros(r.nv - 2)]),
            PlatformConstraint(5.0, np.r_[0.0, 1.0, np.zeros(r.nv - 2)]))  # beyond d_influence
    prob = ctrl.build_qp(ks, q, np.zeros(r.nv), task, DT, cons)
    n = r.nv + (3 if task_kind == "equality" else 0)
    assert prob.P.shape == (n, n)
    np.testing.assert_array_equal(prob.P, prob.P.T)
    assert np.all(np.linalg.eigvalsh(prob.P) > 0)
    assert prob.q.shape == (n,) and prob.lb.shape == (n,) and prob.ub.shape == (n,)
    assert prob.G.shape == (1, n) and prob.h.shape == (1,)  # only the live damper
    np.testing.assert_allclose(prob.G[0, : r.nv], -cons[0].grad)
    np.testing.assert_allclose(prob.h, [ctrl.damper_gain * (0.3 - 0.1) / (0.6 - 0.1)])
    np.testing.assert_allclose(prob.ub[: r.nv], r.velocity_limit)
    xr, s2 = ctrl.primary_velocity(ks, task), ctrl.secondary_velocity(task)
    J = ks.J
    if task_kind == "equality":
        assert prob.A.shape == (3, n) and prob.b.shape == (3,)
        np.testing.assert_allclose(prob.A[:, : r.nv], J)
        np.testing.assert_allclose(prob.b, xr)
        assert np.all(np.isinf(prob.lb[r.nv :]))
        # KKT of min 0.5 x'Px + q'x s.t. A x = b
        kkt = np.block([[prob.P, prob.A.T], [prob.A, np.zeros((3, 3))]])
        x = np.linalg.solve(kkt, np.r_[-prob.q, prob.b])[:n]
        lam2 = 2.0 / ctrl.slack_weight
    else:
        assert prob.A is None
        x = np.linalg.solve(prob.P, -prob.q)
        lam2 = 2.0 / 50.0
    Winv = 1.0 / W
    closed = s2 + Winv * (J.T @ np.linalg.solve((J * Winv) @ J.T + lam2 * np.eye(3),
                                               xr - J @ s2))
    np.testing.assert_allclose(x[: r.nv], closed, atol=1e-9)


# ---------------------------------------------------------------------------- constraints
@pytest.mark.parametrize("solver", SOLVERS)
def test_joint_near_limit_driven_toward_it(solver):
    """A joint 1 mm from its upper limit, pushed by the task, stops at the limit."""
    r = robot("paper")
    g = gains_for(r, K=3.0)
    k = r.nv_p + 1  # second arm joint
    q = r.neutral()
    q[r.nq_p + 1] = r.upper[r.nq_p + 1] - 1e-3
    ks = r.kinematics(q)
    pinv = PseudoInverseController(r, g, keep_joint_limits=False)
    zero = np.zeros(r.nv)
    J = ks.J
    task = KinematicTask(ks.h + 0.3 * J[:, k] / np.linalg.norm(J[:, k]), zero[:3], zero)
    assert pinv.compute(ks, q, zero, task, DT)[k] > 1e-3 / DT  # plain eq. 13 would overshoot
    ctrl = QPController(r, g, solver=solver)
    v = ctrl.compute(ks, q, zero, task, DT)
    assert ctrl.fallbacks == 0 and ctrl.last_status.startswith("solved")
    assert v[k] <= 1e-3 / DT + VIOLATION_TOLERANCE
    assert v[k] > 0.5 * 1e-3 / DT  # the bound is active, not over-conservative
    check_bounds(ctrl, q, zero, v)


@pytest.mark.parametrize("solver", SOLVERS)
def test_velocity_limits_with_huge_demand(solver):
    """A demanded end-effector speed of 50 m/s gives |v_i| <= v_max_i."""
    r = robot("paper")
    g = gains_for(r)
    q = r.neutral() + 0.1
    ks = r.kinematics(q)
    task = KinematicTask(ks.h, np.array([50.0, -30.0, 20.0]), np.zeros(r.nv))
    ctrl = QPController(r, g, solver=solver)
    v = ctrl.compute(ks, q, np.zeros(r.nv), task, DT)
    assert ctrl.fallbacks == 0
    assert np.max(np.abs(v) - r.velocity_limit) > -1e-3  # some limit is active
    check_bounds(ctrl, q, np.zeros(r.nv), v)


@pytest.mark.parametrize("solver", SOLVERS)
def test_acceleration_limits(solver):
    """|v - v_prev| <= a_max dt when the task asks for a jump."""
    r = robot("paper")
    g = gains_for(r)
    a_max = np.full(r.nv, 2.0)
    q = r.neutral() + 0.1
    ks = r.kinematics(q)
    v_prev = np.linspace(-0.1, 0.1, r.nv)
    task = KinematicTask(ks.h + 0.2, np.array([0.5, -0.3, 0.2]), np.zeros(r.nv))
    ctrl = QPController(r, g, solver=solver, acceleration_limit=a_max)
    v = ctrl.compute(ks, q, v_prev, task, DT)
    assert ctrl.fallbacks == 0
    assert np.max(np.abs(v - v_prev)) > 0.9 * 2.0 * DT  # active
    check_bounds(ctrl, q, v_prev, v)


@pytest.mark.parametrize("solver", SOLVERS)
def test_damper_with_close_obstacle(solver):
    """An obstacle inside d_safe ahead: d_dot = grad @ v >= -xi (d - d_s)/(d_i - d_s) > 0."""
    r = robot("paper")
    g = gains_for(r)
    q = r.neutral()
    ks = r.kinematics(q)
    grad = np.zeros(r.nv)
    grad[0] = -1.0  # driving forward (u > 0) closes the distance
    d = 0.05
    task = KinematicTask(ks.h + np.array([0.3, 0.0, 0.0]), np.array([0.3, 0.0, 0.0]),
                         np.zeros(r.nv))
    pinv_v = PseudoInverseController(r, g).compute(ks, q, np.zeros(r.nv), task, DT)
    assert grad @ pinv_v < 0  # eq. 13 drives into the obstacle
    ctrl = QPController(r, g, solver=solver, damper_gain=0.5, damper_distances=(0.1, 0.6))
    v = ctrl.compute(ks, q, np.zeros(r.nv), task, DT, (PlatformConstraint(d, grad),))
    assert ctrl.fallbacks == 0
    required = 0.5 * (0.1 - d) / (0.6 - 0.1)
    assert grad @ v >= required - VIOLATION_TOLERANCE
    check_bounds(ctrl, q, np.zeros(r.nv), v)


# ---------------------------------------------------------------------------- infeasible
@pytest.mark.parametrize("solver", SOLVERS)
def test_contradictory_bounds_take_the_fallback(solver):
    """q beyond its limit, an acceleration limit too small to come back: fallback, no NaN."""
    r = robot("paper")
    g = gains_for(r)
    q = r.neutral()
    q[r.nq_p] = r.upper[r.nq_p] + 0.1
    ks = r.kinematics(q)
    ctrl = QPController(r, g, solver=solver, acceleration_limit=0.1)
    task = KinematicTask(ks.h, np.zeros(3), np.zeros(r.nv))
    v_prev = np.zeros(r.nv)
    v = ctrl.compute(ks, q, v_prev, task, DT)
    assert ctrl.fallbacks == 1
    assert ctrl.last_status.startswith("fallback")
    assert np.all(np.isfinite(v))
    assert np.all(np.abs(v) <= r.velocity_limit)
    assert np.all(np.abs(v - v_prev) <= 0.1 * DT + 1e-12)  # the compatible limits still hold
    ctrl.compute(ks, q, v_prev, task, DT)
    assert ctrl.fallbacks == 2


@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_dampers_take_the_fallback(solver):
    """Two dampers demanding opposite motions (a QP the solver must declare infeasible)."""
    r = robot("paper")
    g = gains_for(r)
    q = r.neutral()
    ks = r.kinematics(q)
    e0 = np.zeros(r.nv)
    e0[0] = 1.0
    cons = (PlatformConstraint(0.0, e0), PlatformConstraint(0.0, -e0))
    ctrl = QPController(r, g, solver=solver)
    task = small_task(r, ks, np.random.default_rng(0))
    v = ctrl.compute(ks, q, np.zeros(r.nv), task, DT, cons)
    assert ctrl.fallbacks == 1 and ctrl.last_status.startswith("fallback")
    assert np.all(np.isfinite(v)) and np.all(np.abs(v) <= r.velocity_limit)
    # the next, feasible step is solved again
    ctrl.compute(ks, q, np.zeros(r.nv), task, DT)
    assert ctrl.last_status == "solved" and ctrl.fallbacks == 1


def test_backend_failure_or_violation_never_crashes(monkeypatch):
    """A raising backend takes the fallback; a slightly infeasible answer is clipped."""
    r = robot("paper")
    g = gains_for(r)
    q = r.neutral() + 0.1
    ks = r.kinematics(q)
    task = KinematicTask(ks.h, np.array([50.0, 0.0, 0.0]), np.zeros(r.nv))
    ctrl = QPController(r, g, solver=INSTALLED[0])

    def boom():
        raise RuntimeError("solver exploded")

    monkeypatch.setattr(ctrl._backend, "solve", boom)
    v = ctrl.compute(ks, q, np.zeros(r.nv), task, DT)
    assert ctrl.fallbacks == 1 and "exploded" in ctrl.last_status
    assert np.all(np.isfinite(v)) and np.all(np.abs(v) <= r.velocity_limit)
    # a solution 1e-3 outside the velocity box: clipped, counted as solved
    outside = np.r_[r.velocity_limit + 1e-3, np.zeros(3)]
    monkeypatch.setattr(ctrl._backend, "solve", lambda: (outside, "solved"))
    v = ctrl.compute(ks, q, np.zeros(r.nv), task, DT)
    assert ctrl.last_status == "solved (clipped)" and ctrl.fallbacks == 1
    np.testing.assert_allclose(v, r.velocity_limit)
    # NaN from the solver: fallback
    monkeypatch.setattr(ctrl._backend, "solve", lambda: (np.full(r.nv + 3, np.nan), "solved"))
    v = ctrl.compute(ks, q, np.zeros(r.nv), task, DT)
    assert ctrl.fallbacks == 2 and np.all(np.isfinite(v))


# ---------------------------------------------------------------------------- registry
def test_unknown_solver_lists_installed():
    r = robot("paper")
    with pytest.raises(SolverError) as err:
        QPController(r, gains_for(r), solver="no-such-solver")
    for s in INSTALLED:
        assert s in str(err.value)
    assert set(INSTALLED) <= set(available_qp_solvers())


def test_registry_builds_qp_by_name():
    r = robot("paper")
    ctrl = make_kinematic_controller("qp", r, gains_for(r), solver=INSTALLED[-1])
    assert isinstance(ctrl, QPController) and ctrl.name == "qp"


# ---------------------------------------------------------------------------- closed loop
@pytest.mark.parametrize("solver", INSTALLED)
def test_closed_loop_reaches_target_within_limits(solver):
    """The end-effector error falls below 1 mm; no limit is ever violated."""
    r = robot("paper")
    g = gains_for(r, K=2.0)
    a_max = np.full(r.nv, 3.0)
    ctrl = QPController(r, g, solver=solver, acceleration_limit=a_max,
                        position_limit_margin=0.02)
    q = r.neutral() + np.r_[0.0, 0.0, 0.3, 0.2, -0.4, 0.6]
    target = r.ee_position(q) + np.array([0.4, -0.3, 0.15])
    v = np.zeros(r.nv)
    errors = []
    for _ in range(500):
        ks = r.kinematics(q)
        errors.append(np.linalg.norm(target - ks.h))
        if errors[-1] < 1e-4:
            break
        task = KinematicTask(target, np.zeros(3), np.zeros(r.nv))
        v_new = ctrl.compute(ks, q, v, task, DT)
        check_bounds(ctrl, q, v, v_new)
        q = r.integrate(q, v_new, DT)
        lim = r.position_limited
        assert np.all(q[lim] <= r.upper[lim] + 1e-9) and np.all(q[lim] >= r.lower[lim] - 1e-9)
        v = v_new
    assert errors[-1] < 1e-3
    e = np.array(errors)
    assert np.all(e[50::50] < e[:-50:50][: len(e[50::50])])  # decreasing, sampled every 0.5 s
    assert ctrl.fallbacks == 0


@pytest.mark.skipif("daqp" not in INSTALLED, reason="DAQP is not installed")
@pytest.mark.parametrize("name, task, max_dampers", [
    ("ur5-unicycle", "equality", 4), ("kinova-carlike", "equality", 4),
    ("panda-omni", "equality", 4), ("ur5-unicycle", "cost", 0), ("panda-omni", "cost", 2),
])
def test_daqp_c_interface_gives_the_python_interfaces_commands(name, task, max_dampers):
    """DAQP called through its C interface (where the release's layouts are known) and
    through ``daqp.Model`` on the same sequence of steps, warm starts included: the same
    commands and statuses, with acceleration limits, dampers that come and go, damping near
    singularities (a changing cost) and a task beyond reach; in the cost variant without
    dampers (no constraint rows) both solve it."""
    from mobman.control.kinematic.backends.daqp_c import direct_interface

    if direct_interface() is None:
        pytest.skip("this DAQP release is used through daqp.Model only")
    r = robot(name)
    g = KinematicGains.create(r.nv, K=1.0, w_threshold=0.2)
    kw = dict(solver="daqp", acceleration_limit=2.0, task=task, max_dampers=max_dampers)
    direct, model = QPController(r, g, **kw), QPController(r, g, **kw)
    assert direct._backend._direct is not None
    assert direct._backend.fused is not None  # the whole step in one kernel call
    model._backend._direct = None  # the daqp.Model path
    # the C interface called call by call (a solve replaced on the object by a pass-through:
    # the step is not fused)
    percall = QPController(r, g, **kw)
    solve = percall._backend.solve
    percall._backend.solve = lambda: solve()
    assert percall._backend.fused is None and model._backend.fused is None
    rng = np.random.default_rng(11)
    v = np.zeros(r.nv)
    statuses = set()
    for k in range(120):
        q = random_inside(r, rng, margin=0.05)
        ks = r.kinematics(q)
        task = small_task(r, ks, rng)
        if k % 10 == 3:  # out of reach: the slack works
            task = KinematicTask(ks.h + np.array([5.0, 0.0, 0.0]), task.h_d_dot, task.Lambda)
        cons = tuple(PlatformConstraint(float(rng.uniform(0.05, 0.8)),
                                        rng.standard_normal(r.nv)) for _ in range(k % 4))
        out_d = direct.compute(ks, q, v, task, DT, cons)
        out_m = model.compute(ks, q, v, task, DT, cons)
        out_p = percall.compute(ks, q, v, task, DT, cons)
        np.testing.assert_array_equal(out_d, out_m)
        np.testing.assert_array_equal(out_d, out_p)
        statuses.add(direct.last_status)
        assert direct.last_status == model.last_status == percall.last_status
        assert direct.last_violation == percall.last_violation
        v = out_d
    assert direct.fallbacks == model.fallbacks == percall.fallbacks
    assert "solved" in statuses, statuses
