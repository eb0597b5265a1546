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

Backends (by name, see :func:`available_qp_solvers`): ``"osqp"``, ``"proxqp"``, ``"daqp"`` keep
a persistent solver object with a fixed sparsity pattern, updated and warm-started every step;
any other installed qpsolvers backend (or ``"qpsolvers:<name>"``) goes through
``qpsolvers.solve_problem`` on the problem of :meth:`QPController.build_qp`.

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
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import qpsolvers
import scipy.sparse as spa

from mobman.checks import F64, kernel_vector
from mobman.control.kinematic.base import (
    KinematicController,
    KinematicGains,
    KinematicTask,
    PlatformConstraint,
    primary_velocity,
    secondary_velocity,
)
from mobman.control.kinematic.pinv import PseudoInverseController
from mobman.errors import ScenarioError, SolverError, did_you_mean
from mobman.jit import jit
from mobman.robots.model import KinematicState, MobileManipulator

#: Largest constraint violation accepted at a returned solution.
VIOLATION_TOLERANCE = 1e-6
#: Slack weight (relative to c) of the retry when a solve at the full slack weight fails.
SOFT_SLACK_RATIO = 1e4
#: Stand-in for an infinite bound in solvers that want finite numbers.
BIG = 1e20


class QPData:
    """Preallocated QP data of one robot, refilled in place every step.

    Variables ``x = [v (nv), s (n_eq)]``. Cost ``0.5 x^T P x + q^T x``; equality rows
    ``Aeq x = beq`` (n_eq = 3 for the equality variant, 0 otherwise); box ``lb <= v <= ub``;
    damper rows ``G v <= h`` of which the first ``m_active`` are live (the others are zero rows
    with ``h = inf``).
    """

    def __init__(self, nv: int, n_eq: int, max_dampers: int) -> None:
        self.nv = nv
        self.n_eq = n_eq
        self.n = nv + n_eq
        self.md = max_dampers
        self.P = np.zeros((self.n, self.n))
        self.q = np.zeros(self.n)
        self.Aeq = np.zeros((n_eq, self.n))
        self.Aeq[:, nv:] = np.eye(n_eq)
        self.beq = np.zeros(n_eq)
        self.box = np.zeros((2, nv))  # lb, ub (views below)
        self.lb, self.ub = self.box
        self.G = np.zeros((max_dampers, nv))
        self.h = np.full(max_dampers, np.inf)
        self.m_active = 0
        self.P_changed = True

    def violation(self, v: np.ndarray) -> float:
        """Largest violation of the box and damper constraints at v (equalities have slack)."""
        return _violation_and_gap(v, self.lb, self.ub, self.G, self.h, self.m_active)[0]

    def slack(self, v: np.ndarray) -> float:
        """Smallest distance of v to a box bound or a live damper (> 0: none is active)."""
        return _violation_and_gap(v, self.lb, self.ub, self.G, self.h, self.m_active)[1]


# ---------------------------------------------------------------------------- backends
class QPBackend:
    """A QP solver bound to the fixed structure of one :class:`QPData`."""

    name = "base"

    def __init__(self, data: QPData, options: dict[str, Any]) -> None:
        self.data = data
        self.options = options

    def solve(self) -> tuple[np.ndarray | None, str]:
        """Solve the current data; return (x or None, status text)."""
        raise NotImplementedError


class OSQPBackend(QPBackend):
    """Persistent ``osqp.OSQP`` problem, updated in place and warm-started (osqp >= 1.0).

    Constraint rows: equality rows (l = u), the box on v, the damper rows. The sparsity
    pattern is fixed at setup (dense J, G columns, diagonal or dense-upper P).
    """

    name = "osqp"
    DEFAULTS = dict(
        eps_abs=1e-9, eps_rel=1e-9, polishing=True, polish_refine_iter=5, max_iter=4000,
        warm_starting=True, verbose=False, check_termination=10,
    )
    INF = 1e30  # OSQP_INFTY

    def __init__(self, data: QPData, options: dict[str, Any]) -> None:
        import osqp

        super().__init__(data, options)
        self._osqp = osqp
        self._status_solved = int(osqp.SolverStatus.OSQP_SOLVED)
        self._status_inaccurate = int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
        nv, ne, md, n = data.nv, data.n_eq, data.md, data.n
        self._dense_P = ne == 0  # cost variant: P has the dense J^T J block
        # P: upper triangle, column-major
        if self._dense_P:
            cols, rows = np.tril_indices(nv)  # (col, row) pairs with row <= col, col-major
            self._P_rows, self._P_cols = rows, cols
            P = spa.csc_matrix((np.ones(rows.size), (rows, cols)), shape=(n, n))
        else:
            self._P_rows = self._P_cols = np.arange(n)
            P = spa.csc_matrix((np.ones(n), (np.arange(n), np.arange(n))), shape=(n, n))
        P.sort_indices()
        # A: per v-column [eq rows (ne), box row, damper rows (md)], then one 1 per slack column
        self.m = ne + nv + md
        stride = ne + 1 + md
        indptr = np.concatenate([np.arange(nv + 1) * stride, nv * stride + 1 + np.arange(ne)])
        idx = []
        for j in range(nv):
            idx += list(range(ne)) + [ne + j] + list(range(ne + nv, ne + nv + md))
        idx += list(range(ne))
        self._Ax = np.ones(nv * stride + ne)
        self._Ax_v = self._Ax[: nv * stride].reshape(nv, stride)  # view: one row per column
        A = spa.csc_matrix((self._Ax, np.array(idx), indptr), shape=(self.m, n))
        self._l = np.zeros(self.m)
        self._u = np.zeros(self.m)
        self._l[ne + nv :] = -self.INF
        self._u[ne + nv :] = self.INF
        self._prob = osqp.OSQP()
        settings = {**self.DEFAULTS, **options}
        try:
            self._prob.setup(P, np.zeros(n), A, self._l, self._u, **settings)
        except ValueError as exc:
            raise SolverError(f"osqp: {exc}") from exc
        # The extension object behind osqp.OSQP: its update/solve skip ~30 us of Python
        # bookkeeping per step (derivative cache, info namespace) of the public wrappers.
        ext = getattr(self._prob, "_solver", None)
        self._ext = ext if hasattr(ext, "update_data_vec") and hasattr(ext, "solution") else None
        self._first = True

    def solve(self) -> tuple[np.ndarray | None, str]:
        """Copy the data into the solver, solve warm-started; return (x or None, status)."""
        d = self.data
        Px = d.P[self._P_rows, self._P_cols] if (d.P_changed or self._first) else None
        self._first = False
        l, u = self._l, self._u
        _pack_osqp(d.lb, d.ub, d.beq, d.h, d.Aeq, d.G, self.INF, self._Ax_v, l, u)
        ext = self._ext
        if ext is None:  # pragma: no cover - osqp without the extension attribute
            kw = {"Ax": self._Ax} if Px is None else {"Ax": self._Ax, "Px": Px}
            self._prob.update(q=d.q, l=l, u=u, **kw)
            res = self._prob.solve(raise_error=False)
            status, x = res.info.status_val, res.x
        else:
            ext.update_data_vec(q=d.q, l=l, u=u)
            ext.update_data_mat(P_x=Px, P_i=None, A_x=self._Ax, A_i=None)
            ext.solve()
            status, x = ext.info.status_val, ext.solution.x
        if status == self._status_solved:
            return x, "solved"
        name = self._osqp.SolverStatus(status).name
        if status == self._status_inaccurate:
            return x, f"solved (osqp: {name})"  # the caller checks the violation
        return None, f"osqp: {name}"


class ProxQPBackend(QPBackend):
    """Persistent ``proxsuite.proxqp.dense.QP`` with box constraints, warm-started."""

    name = "proxqp"
    DEFAULTS = dict(eps_abs=1e-10, eps_rel=0.0, max_iter=300)

    def __init__(self, data: QPData, options: dict[str, Any]) -> None:
        from proxsuite import proxqp

        super().__init__(data, options)
        self._proxqp = proxqp
        ne, md, n = data.n_eq, data.md, data.n
        self._qp = proxqp.dense.QP(n, ne, md, True)
        for k, val in {**self.DEFAULTS, **options}.items():
            if not hasattr(self._qp.settings, k):
                raise SolverError(f"proxqp: unknown setting {k!r}")
            setattr(self._qp.settings, k, val)
        self._qp.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        self._lbox = np.full(n, -BIG)
        self._ubox = np.full(n, BIG)
        self._C = np.zeros((md, n))
        self._l = np.full(md, -BIG)
        self._u = np.full(md, BIG)
        self._qp.init(
            np.eye(n), np.zeros(n), data.Aeq, data.beq, self._C, self._l, self._u,
            self._lbox, self._ubox,
        )
        self._solved = proxqp.QPSolverOutput.PROXQP_SOLVED

    def solve(self) -> tuple[np.ndarray | None, str]:
        """Copy the data into the solver, solve warm-started; return (x or None, status)."""
        d = self.data
        _pack_proxqp(d.lb, d.ub, d.G, d.h, BIG, self._lbox, self._ubox, self._C, self._u)
        self._qp.update(
            d.P, d.q, d.Aeq, d.beq, self._C, self._l, self._u, self._lbox, self._ubox,
        )
        self._qp.solve()
        status = self._qp.results.info.status
        if status != self._solved:
            return None, f"proxqp: {status.name}"
        return self._qp.results.x, "solved"


class DAQPBackend(QPBackend):
    """Persistent ``daqp.Model`` (dual active set): simple bounds on v, then the rows.

    The model keeps its working set between solves (warm start).
    """

    name = "daqp"
    DEFAULTS = dict(primal_tol=1e-9)
    INF = 1e30

    def __init__(self, data: QPData, options: dict[str, Any]) -> None:
        import daqp

        super().__init__(data, options)
        nv, ne, md, n = data.nv, data.n_eq, data.md, data.n
        self._A = np.zeros((ne + md, n))
        self._A[:ne] = data.Aeq
        self._bu = np.zeros(nv + ne + md)
        self._bl = np.zeros(nv + ne + md)
        self._bl[nv + ne :] = -self.INF
        self._bu[nv + ne :] = self.INF
        self._sense = np.zeros(nv + ne + md, dtype=np.int32)
        self._sense[nv : nv + ne] = 5  # equality
        self._model = daqp.Model()
        H = np.eye(n)
        self._bu[:nv] = 1.0
        self._bl[:nv] = -1.0
        flag = self._model.setup(H, np.zeros(n), self._A, self._bu, self._bl, self._sense)
        flag = flag[0] if isinstance(flag, tuple) else flag
        if flag < 0:  # pragma: no cover - a well-formed setup
            raise SolverError(f"daqp: setup failed with exit flag {flag}")
        settings = {**self.DEFAULTS, **options}
        unknown = set(settings) - set(self._model.settings)
        if unknown:
            raise SolverError(f"daqp: unknown settings {sorted(unknown)}")
        self._model.settings = settings

    def solve(self) -> tuple[np.ndarray | None, str]:
        """Copy the data into the solver, solve warm-started; return (x or None, status)."""
        d = self.data
        bu, bl = self._bu, self._bl
        _pack_daqp(d.lb, d.ub, d.beq, d.h, d.Aeq, d.G, self.INF, bu, bl, self._A)
        H = d.P if d.P_changed else None  # refactorised only when the cost changed
        self._model.update(H=H, f=d.q, A=self._A, bupper=bu, blower=bl)
        x, _, flag, _ = self._model.solve()
        if flag < 1:
            return None, f"daqp: exit flag {flag}"
        return x, "solved"


class QpsolversBackend(QPBackend):
    """Any qpsolvers backend, called through ``qpsolvers.solve_problem`` every step.

    The problem is rebuilt every step (sparse matrices for sparse-only solvers); tight
    tolerances are passed to the solvers whose defaults are loose (osqp, proxqp, scs).
    """

    TIGHT = {
        "osqp": dict(eps_abs=1e-9, eps_rel=1e-9, polishing=True),
        "proxqp": dict(eps_abs=1e-9, eps_rel=0.0, max_iter=300),
        "scs": dict(eps_abs=1e-9, eps_rel=1e-9),
    }

    def __init__(self, data: QPData, options: dict[str, Any], solver: str,
                 build: Callable[[], qpsolvers.Problem]) -> None:
        super().__init__(data, {**self.TIGHT.get(solver, {}), **options})
        self.name = solver
        self._build = build
        self._sparse = (
            solver in qpsolvers.sparse_solvers and solver not in qpsolvers.dense_solvers
        )

    def solve(self) -> tuple[np.ndarray | None, str]:
        """Build the problem and solve it from scratch; return (x or None, status)."""
        prob = self._build()
        if self._sparse:
            prob.P = spa.csc_matrix(prob.P)
            if prob.G is not None:
                prob.G = spa.csc_matrix(prob.G)
            if prob.A is not None:
                prob.A = spa.csc_matrix(prob.A)
        with warnings.catch_warnings():  # the status is reported through last_status
            warnings.simplefilter("ignore")
            sol = qpsolvers.solve_problem(prob, solver=self.name, **self.options)
        if not sol.found or sol.x is None:
            return None, f"{self.name}: no solution found"
        return sol.x, "solved"


PERSISTENT_BACKENDS: dict[str, type[QPBackend]] = {
    "osqp": OSQPBackend,
    "proxqp": ProxQPBackend,
    "daqp": DAQPBackend,
}


def available_qp_solvers() -> list[str]:
    """Names accepted by ``QPController(solver=...)`` in this environment.

    The persistent backends whose package is installed, every other installed qpsolvers
    backend by its name, and ``"qpsolvers:<name>"`` for any installed qpsolvers backend.
    """
    installed = list(qpsolvers.available_solvers)
    names = [s for s in PERSISTENT_BACKENDS if s in installed]
    names += [s for s in installed if s not in PERSISTENT_BACKENDS]
    names += [f"qpsolvers:{s}" for s in installed]
    return names


# ---------------------------------------------------------------------------- controller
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
        self._vec = np.zeros((3, nv))  # 2 c W, velocity limits, acceleration limits
        self.acceleration_limit = acceleration_limit
        margin = nonneg(position_limit_margin, "position_limit_margin")
        if int(max_dampers) != max_dampers or max_dampers < 0:
            raise ScenarioError("max_dampers", f"must be >= 0, got {max_dampers!r}")
        self.max_dampers = int(max_dampers)

        # position-limited coordinates driven 1:1 by one input (arm joints, car-like steering)
        pairs = [(robot.nq_p + k, robot.nv_p + k) for k in range(robot.n_arm)]
        if robot.platform.kind == "carlike":
            pairs.append((3, 1))
        pairs = [(iq, iv) for iq, iv in pairs if robot.position_limited[iq]]
        # packed (views below), so that the kernel call passes few arrays
        self._lim = np.array([[p[0] for p in pairs], [p[1] for p in pairs]],
                             dtype=np.int64).reshape(2, len(pairs))  # q index, v index
        self._lim_q, self._lim_v = self._lim
        lo, hi = robot.lower[self._lim_q], robot.upper[self._lim_q]
        m_eff = np.minimum(margin, 0.5 * (hi - lo))
        self._lim_b = np.array([lo + m_eff, hi - m_eff]).reshape(2, len(pairs))
        self._pos = np.empty((2, len(pairs)))  # this step's position bounds on v
        self._pos_lb, self._pos_ub = self._pos
        # views of the packed rows: 2 c W (the secondary block of P), velocity limits
        self._vec[1] = robot.velocity_limit
        self._Wc2, self._vmax, _ = self._vec
        self._Wc2[:] = 2.0 * self._c * gains.W
        self._r = np.empty(3)
        self._s2 = np.empty(nv)

        self._pinv = PseudoInverseController(robot, gains)
        self._data = QPData(nv, 3 if task == "equality" else 0, self.max_dampers)
        self._rho = -1.0
        self._rho_cap = self.slack_weight
        self._rho_soft = SOFT_SLACK_RATIO * self._c
        self._init_P()
        self.solver = solver
        self.solver_options = dict(solver_options or {})
        self._backend = self._make_backend()
        self.last_status = "not run"
        self.last_violation = 0.0

    # ------------------------------------------------------------------ set-up
    @property
    def acceleration_limit(self) -> np.ndarray | None:
        """``a_max`` [units/s^2], (nv,), or None; assigning validates (used from the next step)."""
        return self._accel_limit

    @acceleration_limit.setter
    def acceleration_limit(self, value: float | Sequence[float] | np.ndarray | None) -> None:
        nv = self.robot.nv
        if value is None:
            self._accel_limit = None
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

    def _gains_changed(self) -> None:
        g = self.gains
        if g.nv != self.robot.nv:
            raise ScenarioError("kinematic", f"gains for {g.nv} inputs, {self.robot.name} has "
                                f"{self.robot.nv}")
        if hasattr(self, "_data"):  # gains replaced after construction
            self._Wc2[:] = 2.0 * self._c * g.W
            self._pinv.gains = g
            self._init_P()
            self._rho = -1.0

    def _init_P(self) -> None:
        d = self._data
        nv = self.nv
        d.P[:] = 0.0
        d.P[range(nv), range(nv)] = self._Wc2
        d.P_changed = True

    def _make_backend(self) -> QPBackend:
        name = self.solver
        installed = list(qpsolvers.available_solvers)
        if name in PERSISTENT_BACKENDS and name in installed:
            return PERSISTENT_BACKENDS[name](self._data, self.solver_options)
        generic = name.split(":", 1)[1] if name.startswith("qpsolvers:") else name
        if generic in installed:
            return QpsolversBackend(self._data, self.solver_options, generic, self._problem)
        raise SolverError(
            f"unknown or uninstalled QP solver {name!r}"
            f"{did_you_mean(name, available_qp_solvers())}; installed: "
            f"{', '.join(available_qp_solvers())}"
        )

    def reset(self) -> None:
        """Forget the warm starts (a fresh backend); ``fallbacks`` is kept."""
        self._init_P()
        self._rho = -1.0
        self._rho_cap = self.slack_weight
        self._backend = self._make_backend()

    # ------------------------------------------------------------------ building
    def _fill(
        self, ks: KinematicState, q: np.ndarray, v: np.ndarray, task: KinematicTask,
        dt: float, constraints: Sequence[PlatformConstraint],
    ) -> bool:
        """Write this step's QP into the preallocated :class:`QPData`.

        Returns:
            False when the box bounds contradict each other (the QP is infeasible).

        """
        if not dt > 0:
            raise SolverError(f"control period dt must be > 0 s, got {dt!r}")
        d = self._data
        g = self.gains
        nv = self.nv
        J, h, h_d, h_d_dot, Lam = ks.J, ks.h, task.h_d, task.h_d_dot, task.Lambda
        nd, nq = np.ndarray, self.robot.nq
        if not (type(J) is nd and J.dtype is F64 and J.shape == (3, nv)
                and type(h) is nd and h.dtype is F64 and h.shape == (3,)
                and type(h_d) is nd and h_d.dtype is F64 and h_d.shape == (3,)
                and type(h_d_dot) is nd and h_d_dot.dtype is F64 and h_d_dot.shape == (3,)
                and type(Lam) is nd and Lam.dtype is F64 and Lam.shape == (nv,)
                and type(q) is nd and q.dtype is F64 and q.shape == (nq,)
                and type(v) is nd and v.dtype is F64 and v.shape == (nv,)):
            J = np.ascontiguousarray(J, dtype=np.float64)
            if J.shape != (3, nv):
                raise SolverError(f"QP: J must be (3, {nv}), got {J.shape}")
            h = kernel_vector(h, 3, "QP: h", SolverError)
            h_d = kernel_vector(h_d, 3, "QP: h_d", SolverError)
            h_d_dot = kernel_vector(h_d_dot, 3, "QP: h_d_dot", SolverError)
            Lam = kernel_vector(Lam, nv, "QP: Lambda", SolverError)
            q = kernel_vector(q, nq, "QP: q", SolverError)
            v = kernel_vector(v, nv, "QP: v", SolverError)
        equality = self.task == "equality"
        if equality:
            lam2 = 0.0
            if ks.w < g.w_threshold:
                lam2 = g.damping * (1.0 - (ks.w / g.w_threshold) ** 2)
            rho = self._rho_cap if lam2 <= 0 else min(self._rho_cap, self._c / lam2)
            if rho != self._rho:
                self._set_rho(rho)
        else:
            d.P_changed = True
        feasible = _fill_task_and_box(
            J, h, h_d, h_d_dot, Lam, g.K, g.L_K, g.D, g.L_D, self._vec,
            equality, 2.0 * self.task_weight, self._lim, self._lim_b, q, v, dt,
            self.acceleration_limit is not None, d.P, d.q, d.Aeq, d.beq, d.box, self._pos,
            self._r, self._s2,
        )
        # dampers
        m_old = d.m_active
        m = 0
        if constraints:
            live = [c for c in constraints if c.distance < self.d_influence]
            if len(live) > d.md:
                live.sort(key=lambda c: c.distance)
                live = live[: d.md]
            for c in live:
                grad = c.grad
                if len(grad) != nv:
                    raise SolverError(
                        f"PlatformConstraint.grad has {len(grad)} entries, expected nv={nv}"
                    )
                np.negative(grad, out=d.G[m])
                d.h[m] = self._damper_scale * (c.distance - self.d_safe)
                m += 1
        if m < m_old:
            d.G[m:m_old] = 0.0
            d.h[m:m_old] = np.inf
        d.m_active = m
        return feasible

    def _problem(self) -> qpsolvers.Problem:
        """The current :class:`QPData` as a (freshly allocated) qpsolvers problem."""
        d = self._data
        nv, n, ne, m = d.nv, d.n, d.n_eq, d.m_active
        P = d.P.copy()
        lb = np.full(n, -np.inf)
        ub = np.full(n, np.inf)
        lb[:nv] = d.lb
        ub[:nv] = d.ub
        G = h = None
        if m:
            G = np.zeros((m, n))
            G[:, :nv] = d.G[:m]
            h = d.h[:m].copy()
        A = b = None
        if ne:
            A, b = d.Aeq.copy(), d.beq.copy()
        return qpsolvers.Problem(P, d.q.copy(), G, h, A, b, lb, ub)

    def build_qp(
        self, ks: KinematicState, q: np.ndarray, v: np.ndarray, task: KinematicTask,
        dt: float, constraints: Sequence[PlatformConstraint] = (),
    ) -> qpsolvers.Problem:
        """The step's QP ``min 0.5 x^T P x + q^T x  s.t.  G x <= h, A x = b, lb <= x <= ub``.

        ``x = [v (nv), s (3)]`` for the equality variant (the slack is unbounded, its bounds
        are +-inf), ``x = v`` for the cost variant. Only live dampers appear in G.
        """
        self._fill(ks, q, v, task, dt, tuple(constraints))
        return self._problem()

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
        out = x[:nv].copy()
        viol, gap = _violation_and_gap(out, d.lb, d.ub, d.G, d.h, d.m_active)
        if not math.isfinite(viol):
            return self._fallback(ks, q, v, task, dt, "fallback: non-finite solution")
        if viol > VIOLATION_TOLERANCE:
            np.clip(out, d.lb, d.ub, out=out)
            viol, gap = _violation_and_gap(out, d.lb, d.ub, d.G, d.h, d.m_active)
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


# ---------------------------------------------------------------------------- kernels
@jit
def _fill_task_and_box(J, h, h_d, h_d_dot, Lam, K, L_K, D, L_D, vec, equality, tw2, lim, lim_b,
                       q, v, dt, has_accel, P, qv, Aeq, beq, box, pos, r, s2) -> bool:
    """The task and box of :meth:`QPController._fill` into the QP data.

    ``vec`` = [2 c W, velocity limits, acceleration limits]; ``lim`` = the (q, v) indices of
    the position-limited coordinates, ``lim_b`` their bounds; ``box`` = [lb, ub] and
    ``pos`` = this step's position bounds on v (outputs). Equality variant:
    ``q_v = -2 c W s2``, ``Aeq[:, :nv] = J``, ``beq = r``; cost variant:
    ``P = tw2 J^T J + 2 c W``, ``q = -(tw2 J^T r + 2 c W s2)``. Box: velocity limits, position
    limits over the step clamped into the velocity limits, acceleration limits. Returns
    whether ``lb <= ub`` everywhere.
    """
    Wc2, vmax, accel = vec[0], vec[1], vec[2]
    lb, ub = box[0], box[1]
    lim_q, lim_v, lim_lo, lim_hi = lim[0], lim[1], lim_b[0], lim_b[1]
    pos_lb, pos_ub = pos[0], pos[1]
    nv = J.shape[1]
    primary_velocity(h, h_d, h_d_dot, K, L_K, r)
    secondary_velocity(Lam, D, L_D, s2)
    if equality:
        for a in range(nv):
            qv[a] = -(Wc2[a] * s2[a])
            for i in range(3):
                Aeq[i, a] = J[i, a]
        for i in range(3):
            beq[i] = r[i]
    else:
        for a in range(nv):
            for b in range(nv):
                acc = 0.0
                for i in range(3):
                    acc += J[i, a] * J[i, b]
                P[a, b] = acc * tw2
            P[a, a] += Wc2[a]
            rj = 0.0
            for i in range(3):
                rj += r[i] * J[i, a]
            qv[a] = -(tw2 * rj + Wc2[a] * s2[a])
    for a in range(nv):
        lb[a] = -vmax[a]
        ub[a] = vmax[a]
    inv_dt = 1.0 / dt
    for k in range(lim_q.shape[0]):
        iq, iv = lim_q[k], lim_v[k]
        if not math.isfinite(q[iq]):
            return False  # no bound can be set: the caller falls back
        vm = vmax[iv]
        lo = (lim_lo[k] - q[iq]) * inv_dt
        hi = (lim_hi[k] - q[iq]) * inv_dt
        # clamped into the velocity limits: the box stays non-empty when q is outside
        pos_lb[k] = min(max(lo, -vm), vm)
        pos_ub[k] = min(max(hi, -vm), vm)
        lb[iv] = pos_lb[k]
        ub[iv] = pos_ub[k]
    if has_accel:
        for a in range(nv):
            if not math.isfinite(v[a]):
                return False
            step = accel[a] * dt
            lb[a] = max(lb[a], v[a] - step)
            ub[a] = min(ub[a], v[a] + step)
    for a in range(nv):
        if not lb[a] <= ub[a]:
            return False
    return True


@jit
def _violation_and_gap(v, lb, ub, G, h, m) -> tuple[float, float]:
    """Largest violation of the box and the first m damper rows at v (>= 0; inf if v is not
    finite), and the smallest distance to any of them (> 0: none is active).
    """
    viol = 0.0
    gap = np.inf
    for a in range(v.shape[0]):
        if not math.isfinite(v[a]):
            return np.inf, -np.inf
        viol = max(viol, lb[a] - v[a], v[a] - ub[a])
        gap = min(gap, v[a] - lb[a], ub[a] - v[a])
    for k in range(m):
        acc = 0.0
        for a in range(v.shape[0]):
            acc += G[k, a] * v[a]
        viol = max(viol, acc - h[k])
        gap = min(gap, h[k] - acc)
    return viol, gap


@jit
def _pack_osqp(lb, ub, beq, h, Aeq, G, inf, Ax_v, l, u) -> None:
    """OSQP's rows [equalities, box, dampers]: A's values per v-column and l <= A x <= u."""
    ne, nv, md = beq.shape[0], lb.shape[0], h.shape[0]
    for j in range(nv):
        for i in range(ne):
            Ax_v[j, i] = Aeq[i, j]
        for k in range(md):
            Ax_v[j, ne + 1 + k] = G[k, j]
    for i in range(ne):
        l[i] = beq[i]
        u[i] = beq[i]
    for j in range(nv):
        l[ne + j] = lb[j]
        u[ne + j] = ub[j]
    for k in range(md):
        u[ne + nv + k] = min(h[k], inf)


@jit
def _pack_proxqp(lb, ub, G, h, big, lbox, ubox, C, u) -> None:
    """ProxQP's box on v and damper rows ``C x <= u``."""
    nv = lb.shape[0]
    for j in range(nv):
        lbox[j] = lb[j]
        ubox[j] = ub[j]
    for k in range(h.shape[0]):
        for j in range(nv):
            C[k, j] = G[k, j]
        u[k] = min(h[k], big)


@jit
def _pack_daqp(lb, ub, beq, h, Aeq, G, inf, bu, bl, A) -> None:
    """DAQP's simple bounds on v, then the equality and damper rows of A."""
    nv, ne, md = lb.shape[0], beq.shape[0], h.shape[0]
    for j in range(nv):
        bu[j] = ub[j]
        bl[j] = lb[j]
    for i in range(ne):
        bu[nv + i] = beq[i]
        bl[nv + i] = beq[i]
        for j in range(A.shape[1]):
            A[i, j] = Aeq[i, j]
    for k in range(md):
        bu[nv + ne + k] = min(h[k], inf)
        for j in range(nv):
            A[ne + k, j] = G[k, j]
