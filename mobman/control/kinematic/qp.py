"""A QP variant of the kinematic controller (paper §6.2, eq. 13 with explicit limits).

Per robot and control step the mobility velocity ``v`` (nv) solves

``min  c ||W^1/2 (v - s2)||^2 + rho ||s||^2   s.t.  J v + s = xdot_ref``   (``task="equality"``)

or ``min task_weight ||J v - xdot_ref||^2 + c ||W^1/2 (v - s2)||^2`` (``task="cost"``), with
``xdot_ref = h_d_dot + L_K tanh(L_K^-1 K h~)`` and ``s2 = L_D tanh(L_D^-1 D Lambda)`` the two
vectors of eq. 13 and ``c = secondary_weight + regularization``, subject to

- actuator velocity limits ``|v_i| <= v_max_i``;
- position limits as velocity bounds over the step, ``(lower - q)/dt <= v <= (upper - q)/dt``
  for every position-limited coordinate moved 1:1 by an input (the arm joints, the car-like
  steering angle), clamped into the velocity limits so the box stays feasible when q is
  already outside;
- acceleration limits ``|v - v_prev| <= a_max dt``;
- velocity dampers for the platform-obstacle distances
  (:class:`mobman.control.kinematic.base.PlatformConstraint`):
  ``-grad @ v <= xi (d - d_s) / (d_i - d_s)`` whenever ``d < d_i``.

Equivalence with eq. 13: the minimiser of the equality variant is
``s2 + W^-1 J^T (J W^-1 J^T + (c / rho) I)^-1 (xdot_ref - J s2)``, i.e. eq. 13 with damping
``lambda^2 = c / rho``. The slack weight is therefore ``rho = c / lambda^2`` where eq. 13 damps
(``w < w_threshold``) and ``slack_weight`` (1e9, lambda^2 ~ 1e-9) elsewhere: with no active
constraint the QP returns the pinv law's v to solver tolerance. The cost variant is the same
with a fixed ``rho = task_weight`` (approximate: lambda^2 = c / task_weight).

The QP's data and its kernels are in :mod:`mobman.control.kinematic.qp_problem`. Backends (by
name, see :func:`mobman.control.kinematic.backends.available_qp_solvers`): ``"osqp"``,
``"proxqp"``, ``"daqp"`` keep a persistent solver object with a fixed sparsity pattern, updated
and warm-started every step; any other installed qpsolvers backend (or ``"qpsolvers:<name>"``)
goes through ``qpsolvers.solve_problem`` on the problem of :meth:`QPController.build_qp`
(:mod:`mobman.control.kinematic.backends`).

Soft retry: when a solve at the full slack weight fails (an infeasible task makes huge
multipliers, which proxqp cannot converge on), it is retried with ``rho = 1e4 c``, kept while
the solution touches a constraint.

Fallback: when the bounds contradict each other, the solver fails, or the returned v violates
the constraints by more than 1e-6 even after clipping into the box, the command is the eq. 13
velocity scaled down uniformly into the velocity limits, then clipped into the box of the
constraints that are compatible with each other (velocity > acceleration > position limits;
the dampers are dropped). ``fallbacks`` counts such steps, ``last_status`` tells why.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import qpsolvers

from mobman.checks import F64, kernel_vector
from mobman.control.kinematic.backends import (
    PERSISTENT_BACKENDS,
    DAQPBackend,
    OSQPBackend,
    ProxQPBackend,
    QPBackend,
    QpsolversBackend,
    available_qp_solvers,
    make_qp_backend,
)
from mobman.control.kinematic.backends.daqp import (
    FUSED_ACCEL,
    FUSED_DAMPERS_SHIFT,
    FUSED_EQUALITY,
    FUSED_P_CHANGED,
    fill_and_solve,
)
from mobman.control.kinematic.backends.proxqp import BIG
from mobman.control.kinematic.base import (
    KinematicController,
    KinematicGains,
    KinematicTask,
    PlatformConstraint,
    kernel_task,
)
from mobman.control.kinematic.pinv import PseudoInverseController
from mobman.control.kinematic.qp_problem import (
    FEASIBLE,
    P_CHANGED,
    QPData,
    fill_step,
    position_limits,
    take_solution,
)
from mobman.errors import ScenarioError, SolverError
from mobman.robots.model import KinematicState, MobileManipulator

_SHAPE3 = (3,)
_empty = np.empty

#: Largest constraint violation accepted at a returned solution.
VIOLATION_TOLERANCE = 1e-6
#: Slack weight (relative to c) of the retry when a solve at the full slack weight fails.
SOFT_SLACK_RATIO = 1e4


class QPController(KinematicController):
    """Eq. 13 as a QP with velocity, position, acceleration limits and velocity dampers.

    Attributes:
        fallbacks: number of steps that took the fallback (see the module docstring).
        last_status: ``"solved"``, ``"solved (clipped)"`` or ``"fallback: <reason>"``.
        last_violation: constraint violation of the last returned command.

    """

    name = "qp"

    def __init__(
        self,
        robot: MobileManipulator,
        gains: KinematicGains,
        solver: str = "osqp",
        task: str = "equality",
        task_weight: float = 1e3,
        secondary_weight: float = 1.0,
        regularization: float = 1e-6,
        acceleration_limit: float | Sequence[float] | np.ndarray | None = None,
        position_limit_margin: float = 0.0,
        damper_gain: float = 0.5,
        damper_distances: tuple[float, float] = (0.1, 0.6),
        solver_options: dict[str, Any] | None = None,
        slack_weight: float = 1e9,
        max_dampers: int = 4,
    ) -> None:
        """Set up the QP for one robot.

        Args:
            robot: the robot model (limits, dimensions).
            gains: eq. 13 gains; W weights the secondary term, damping/w_threshold set rho.
            solver: backend name, one of :func:`available_qp_solvers`.
            task: ``"equality"`` (J v + s = xdot_ref, exact eq. 13 when unconstrained) or
                ``"cost"`` (task_weight ||J v - xdot_ref||^2).
            task_weight: weight of the task in the cost variant.
            secondary_weight: weight of ``||W^1/2 (v - s2)||^2``.
            regularization: added to secondary_weight (keeps P positive definite when that
                is 0; same metric and target, so the equality minimiser does not move).
            acceleration_limit: ``a_max`` [units/s^2], scalar or (nv,), or None.
            position_limit_margin: distance kept from the position limits [rad or m].
            damper_gain: xi [m/s], the approach speed allowed at ``d_influence``.
            damper_distances: ``(d_safe, d_influence)`` [m], ``0 <= d_safe < d_influence``.
            solver_options: passed to the backend (e.g. OSQP settings).
            slack_weight: rho of the equality variant away from singularities.
            max_dampers: damper rows kept (the closest obstacles first).

        Raises:
            SolverError: unknown solver name (lists the installed ones).
            ScenarioError: an invalid weight, limit or distance (names the field).

        """
        super().__init__(robot, gains)
        nv = robot.nv
        self.nv = nv
        if task not in ("equality", "cost"):
            raise ScenarioError("task", f"must be 'equality' or 'cost', got {task!r}")
        self.task = task

        def nonneg(val: float, name: str, positive: bool = False) -> float:
            try:
                x = float(val)
            except (TypeError, ValueError):
                raise ScenarioError(
                    f"{name}", f"expected a number, got {val!r}"
                ) from None
            if not math.isfinite(x) or x < 0 or (positive and x == 0):
                raise ScenarioError(
                    f"{name}", f"must be {'> 0' if positive else '>= 0'}, got {val!r}"
                )
            return x

        self.task_weight = nonneg(task_weight, "task_weight", True)
        self.secondary_weight = nonneg(secondary_weight, "secondary_weight")
        self.regularization = nonneg(regularization, "regularization")
        self.slack_weight = nonneg(slack_weight, "slack_weight", True)
        self._c = self.secondary_weight + self.regularization
        if self._c <= 0:
            raise ScenarioError(
                "regularization", "must be > 0 when secondary_weight is 0"
            )
        self.damper_gain = nonneg(damper_gain, "damper_gain")
        try:
            d_s, d_i = (float(x) for x in damper_distances)
        except (TypeError, ValueError):
            raise ScenarioError(
                "damper_distances", f"expected (d_safe, d_influence), got "
                f"{damper_distances!r}"
            ) from None
        if not (math.isfinite(d_s) and math.isfinite(d_i) and 0 <= d_s < d_i):
            raise ScenarioError(
                "damper_distances", f"need 0 <= d_safe < d_influence, got "
                f"{damper_distances!r}"
            )
        self.d_safe, self.d_influence = d_s, d_i
        self._damper_scale = self.damper_gain / (d_i - d_s)
        margin = nonneg(position_limit_margin, "position_limit_margin")
        if int(max_dampers) != max_dampers or max_dampers < 0:
            raise ScenarioError("max_dampers", f"must be >= 0, got {max_dampers!r}")
        self.max_dampers = int(max_dampers)

        # position-limited coordinates driven 1:1 by one input (arm joints, car-like steering)
        lim, lim_b = position_limits(robot, margin)  # [q, v] indices, bounds
        # the QP's data and the step's inputs in one buffer (views below), so that the
        # step's kernel call passes few arrays
        d = self._data = QPData(nv, 3 if task == "equality" else 0, self.max_dampers, lim)
        self._lim = lim
        self._lim_b = d.lim_b
        self._lim_b[:] = lim_b
        self._lim_v = self._lim[1]
        self._pos = d.pos  # this step's position bounds on v
        self._pos_lb, self._pos_ub = self._pos
        # views of the packed rows: 2 c W (the secondary block of P), velocity limits,
        # acceleration limits
        self._vec = d.vec
        self.acceleration_limit = acceleration_limit
        self._vec[1] = robot.velocity_limit
        self._Wc2, self._vmax, _ = self._vec
        self._Wc2[:] = 2.0 * self._c * gains.W
        self._r = d.r
        self._s2 = d.s2
        self._shapes = ((robot.nq,), (nv,))  # of q and of v
        self._shape_J = (3, nv)
        self._scalars = d.scalars  # rho cap, rho in use, c
        self._scalars[2] = self._c

        self._pinv = PseudoInverseController(robot, gains)
        d.gains[:] = self._pinv.packed_gains
        self._rho = -1.0
        self._rho_cap = self.slack_weight
        self._rho_soft = SOFT_SLACK_RATIO * self._c
        self._init_P()
        self.solver = solver
        self.solver_options = dict(solver_options or {})
        self._backend = make_qp_backend(self.solver, self._data, self.solver_options)
        self.last_status = "not run"
        self.last_violation = 0.0

    # ------------------------------------------------------------------ set-up
    @property
    def _rho(self) -> float:
        """The slack weight in P (-1: none yet)."""
        return float(self._scalars[1])

    @_rho.setter
    def _rho(self, value: float) -> None:
        self._scalars[1] = value

    @property
    def _rho_cap(self) -> float:
        """The largest slack weight of this step (the full one, or the soft retry's)."""
        return float(self._scalars[0])

    @_rho_cap.setter
    def _rho_cap(self, value: float) -> None:
        self._scalars[0] = value

    @property
    def acceleration_limit(self) -> np.ndarray | None:
        """``a_max`` [units/s^2], (nv,), or None; assigning validates (used from the next step)."""
        return self._accel_limit

    @acceleration_limit.setter
    def acceleration_limit(self, value: float | Sequence[float] | np.ndarray | None) -> None:
        nv = self.robot.nv
        if value is None:
            self._accel_limit = None
            self._fused_flags = FUSED_EQUALITY if self.task == "equality" else 0
            return
        try:
            a = np.broadcast_to(np.asarray(value, dtype=float), (nv,)).copy()
        except (TypeError, ValueError):
            raise ScenarioError(
                "acceleration_limit",
                f"expected a number or {nv} numbers, got {value!r}",
            ) from None
        if not np.all(a > 0) or not np.all(np.isfinite(a)):  # also rejects NaN
            raise ScenarioError(
                "acceleration_limit", f"must be finite and > 0, got {value!r}"
            )
        self._vec[2] = a
        self._accel_limit = self._vec[2]  # a view: edits in place are used too
        # the fused step's flags (the variant is fixed when built)
        self._fused_flags = FUSED_ACCEL | (FUSED_EQUALITY if self.task == "equality" else 0)

    def _gains_changed(self) -> None:
        g = self.gains
        if g.nv != self.robot.nv:
            raise ScenarioError("kinematic", f"gains for {g.nv} inputs, {self.robot.name} has "
                                f"{self.robot.nv}")
        if hasattr(self, "_data"):  # gains replaced after construction
            self._Wc2[:] = 2.0 * self._c * g.W
            self._pinv.gains = g
            self._data.gains[:] = self._pinv.packed_gains
            self._init_P()
            self._rho = -1.0

    def _init_P(self) -> None:
        d = self._data
        nv = self.nv
        d.P[:] = 0.0
        d.P[range(nv), range(nv)] = self._Wc2
        d.P_changed = True

    def reset(self) -> None:
        """Forget the warm starts (a fresh backend); ``fallbacks`` is kept."""
        self._init_P()
        self._rho = -1.0
        self._rho_cap = self.slack_weight
        self._backend = make_qp_backend(self.solver, self._data, self.solver_options)

    # ------------------------------------------------------------------ building
    def _fill(
        self, ks: KinematicState, q: np.ndarray, v: np.ndarray, task: KinematicTask,
        dt: float, constraints: Sequence[PlatformConstraint],
    ) -> bool:
        """Write this step's QP into the preallocated :class:`QPData`.

        Returns:
            False when the box bounds contradict each other (the QP is infeasible).

        """
        J, h, h_d, h_d_dot, Lam, q, v = self._checked(ks, q, v, task, dt)
        d = self._data
        # the slack weight (eq. 12's damping at w), the task and the box in one kernel
        status = fill_step(J, h, h_d, h_d_dot, Lam, q, v, ks.w, dt, self.task == "equality",
                           self._accel_limit is not None, 2.0 * self.task_weight, d.buffer,
                           d.layout)
        if status & P_CHANGED:
            d.P_changed = True
        if constraints or d.m_active:
            d.set_dampers(constraints, self.d_safe, self.d_influence, self._damper_scale)
        return (status & FEASIBLE) != 0

    def _checked(self, ks: KinematicState, q: np.ndarray, v: np.ndarray, task: KinematicTask,
                 dt: float) -> tuple[np.ndarray, ...]:
        """``(J, h, h_d, h_d_dot, Lambda, q, v)`` of a step as the kernels take them (a no-op
        for correct arrays), after the control period's check.
        """
        if not dt > 0:
            raise SolverError(f"control period dt must be > 0 s, got {dt!r}")
        J, h, h_d, h_d_dot, Lam = ks.J, ks.h, task.h_d, task.h_d_dot, task.Lambda
        nd = np.ndarray
        shape_q, shape_v = self._shapes
        # kernel_task's checks, written out (the call's own cost is a sizeable share here)
        if not (type(J) is nd and J.dtype is F64 and J.shape == self._shape_J
                and type(h) is nd and h.dtype is F64 and h.shape == _SHAPE3
                and type(h_d) is nd and h_d.dtype is F64 and h_d.shape == _SHAPE3
                and type(h_d_dot) is nd and h_d_dot.dtype is F64 and h_d_dot.shape == _SHAPE3
                and type(Lam) is nd and Lam.dtype is F64 and Lam.shape == shape_v):
            J, h, h_d, h_d_dot, Lam = kernel_task(ks, task, self.nv, "QP")
        if not (type(q) is nd and q.dtype is F64 and q.shape == shape_q):
            q = kernel_vector(q, self.robot.nq, "QP: q", SolverError)
        if not (type(v) is nd and v.dtype is F64 and v.shape == shape_v):
            v = kernel_vector(v, self.nv, "QP: v", SolverError)
        return J, h, h_d, h_d_dot, Lam, q, v

    def build_qp(
        self, ks: KinematicState, q: np.ndarray, v: np.ndarray, task: KinematicTask,
        dt: float, constraints: Sequence[PlatformConstraint] = (),
    ) -> qpsolvers.Problem:
        """The step's QP ``min 0.5 x^T P x + q^T x  s.t.  G x <= h, A x = b, lb <= x <= ub``.

        ``x = [v (nv), s (3)]`` for the equality variant (the slack is unbounded, its bounds
        are +-inf), ``x = v`` for the cost variant. Only live dampers appear in G.
        """
        self._fill(ks, q, v, task, dt, tuple(constraints))
        return self._data.to_qpsolvers()

    # ------------------------------------------------------------------ solving
    def compute(
        self, ks: KinematicState, q: np.ndarray, v: np.ndarray, task: KinematicTask,
        dt: float, constraints: tuple[PlatformConstraint, ...] = (),
    ) -> np.ndarray:
        """Solve this step's QP for the mobility velocity command v_c, (nv,).

        Never raises on a failed or infeasible QP: takes the fallback instead (module
        docstring), increments ``fallbacks`` and records ``last_status``.
        """
        d = self._data
        nv = self.nv
        backend = self._backend
        fused = backend.fused if type(backend) is DAQPBackend else None
        if fused is not None:  # the step in one kernel call on DAQP's C workspace
            J, h, h_d, h_d_dot, Lam, q, v = self._checked(ks, q, v, task, dt)
            if constraints or d.m_active:
                d.set_dampers(constraints, self.d_safe, self.d_influence, self._damper_scale)
            out = _empty(nv)
            flags = self._fused_flags | (d.m_active << FUSED_DAMPERS_SHIFT)
            if d.P_changed:
                flags |= FUSED_P_CHANGED
            status, flag, viol, gap = fill_and_solve(
                J, h, h_d, h_d_dot, Lam, q, v, ks.w, dt, flags, 2.0 * self.task_weight,
                d.buffer, d.layout, *fused, out)
            if not status & FEASIBLE:
                if status & P_CHANGED:
                    d.P_changed = True
                return self._fallback(ks, q, v, task, dt, "fallback: contradictory bounds")
            d.P_changed = False
            if flag >= 1:
                return self._accept(ks, q, v, task, dt, out, viol, gap, "solved")
            x, status = None, f"daqp: exit flag {flag}"
        else:
            if not self._fill(ks, q, v, task, dt, constraints):
                return self._fallback(ks, q, v, task, dt, "fallback: contradictory bounds")
            x, status = self._solve()
        if x is None and self.task == "equality" and self._rho > self._rho_soft:
            # A huge slack weight with an infeasible task makes huge multipliers, which some
            # backends cannot converge on: retry with a softer task, and keep it while the
            # solution touches a constraint (the exact eq. 13 is then not attainable anyway).
            self._set_rho(self._rho_soft)
            x, status = self._solve()
            if x is not None:
                self._rho_cap = self._rho_soft
                status += " (soft task)"
        if x is None:
            return self._fallback(ks, q, v, task, dt, f"fallback: {status}")
        out = _empty(nv)
        viol, gap = take_solution(x, out, d.buffer, d.layout, d.m_active)
        return self._accept(ks, q, v, task, dt, out, viol, gap, status)

    def _accept(self, ks: KinematicState, q: np.ndarray, v: np.ndarray, task: KinematicTask,
                dt: float, out: np.ndarray, viol: float, gap: float, status: str) -> np.ndarray:
        """The solver's command ``out`` (its violation ``viol`` and gap ``gap``) returned,
        clipped into the box, or the fallback (module doc).
        """
        d = self._data
        if not math.isfinite(viol):
            return self._fallback(ks, q, v, task, dt, "fallback: non-finite solution")
        if viol > VIOLATION_TOLERANCE:
            np.clip(out, d.lb, d.ub, out=out)
            viol, gap = d.violation_and_gap(out)
            if viol > VIOLATION_TOLERANCE:
                return self._fallback(ks, q, v, task, dt, f"fallback: violation {viol:.1e}")
            status = "solved (clipped)"
        if self._rho_cap < self.slack_weight and gap > 1e-9:
            self._rho_cap = self.slack_weight  # no constraint active: back to the exact task
        self.last_status = status
        self.last_violation = viol
        return out

    def _solve(self) -> tuple[np.ndarray | None, str]:
        try:
            x, status = self._backend.solve()
        except Exception as exc:  # noqa: BLE001 - any backend failure must not stop the loop
            x, status = None, f"{self._backend.name}: {type(exc).__name__}: {exc}"
        self._data.P_changed = False
        return x, status

    def _set_rho(self, rho: float) -> None:
        d = self._data
        nv = self.nv
        self._rho = rho
        d.P[nv, nv] = d.P[nv + 1, nv + 1] = d.P[nv + 2, nv + 2] = 2.0 * rho
        d.P_changed = True

    def _fallback(
        self, ks: KinematicState, q: np.ndarray, v: np.ndarray, task: KinematicTask,
        dt: float, why: str,
    ) -> np.ndarray:
        """Eq. 13, scaled uniformly into the velocity limits, clipped into compatible bounds."""
        self.fallbacks += 1
        self.last_status = why
        out = self._pinv.compute(ks, q, v, task, dt)
        if not np.all(np.isfinite(out)):
            out = np.zeros(self.nv)
        ratio = float(np.max(np.abs(out) / self._vmax))
        if ratio > 1.0:
            out /= ratio
        lb, ub = -self._vmax, self._vmax.copy()
        if self.acceleration_limit is not None and np.all(np.isfinite(v)):
            step = self.acceleration_limit * dt
            alb, aub = np.maximum(lb, v - step), np.minimum(ub, v + step)
            if np.all(alb <= aub):
                lb, ub = alb, aub
        if self._lim_v.size:
            plb, pub = lb.copy(), ub.copy()
            plb[self._lim_v] = np.maximum(plb[self._lim_v], self._pos_lb)
            pub[self._lim_v] = np.minimum(pub[self._lim_v], self._pos_ub)
            if np.all(plb <= pub):
                lb, ub = plb, pub
        np.clip(out, lb, ub, out=out)
        self.last_violation = self._data.violation(out)
        return out


__all__ = [
    "BIG",
    "PERSISTENT_BACKENDS",
    "SOFT_SLACK_RATIO",
    "VIOLATION_TOLERANCE",
    "DAQPBackend",
    "OSQPBackend",
    "ProxQPBackend",
    "QPBackend",
    "QPController",
    "QPData",
    "QpsolversBackend",
    "available_qp_solvers",
]
