"""The DAQP backend: a persistent ``daqp.Model`` (dual active set), warm-started."""

from __future__ import annotations

from typing import Any

import numpy as np

from mobman.control.kinematic.backends.base import QPBackend
from mobman.control.kinematic.qp_problem import QPData
from mobman.errors import SolverError
from mobman.jit import jit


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
