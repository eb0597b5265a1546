"""The ProxQP backend: a persistent ``proxsuite.proxqp.dense.QP`` with box constraints."""

from __future__ import annotations

from typing import Any

import numpy as np

from mobman.control.kinematic.backends.base import QPBackend
from mobman.control.kinematic.qp_problem import QPData
from mobman.errors import SolverError
from mobman.jit import jit

#: Stand-in for an infinite bound in solvers that want finite numbers.
BIG = 1e20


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
