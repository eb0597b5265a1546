"""The OSQP backend: a persistent ``osqp.OSQP`` problem, updated in place and warm-started."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as spa

from mobman.control.kinematic.backends.base import QPBackend
from mobman.control.kinematic.qp_problem import QPData
from mobman.errors import SolverError
from mobman.jit import jit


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
