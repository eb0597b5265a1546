"""The fallback backend: any installed qpsolvers solver, through ``qpsolvers.solve_problem``."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import qpsolvers
import scipy.sparse as spa

from mobman.control.kinematic.backends.base import QPBackend
from mobman.control.kinematic.qp_problem import QPData


class QpsolversBackend(QPBackend):
    """Any qpsolvers backend, called through ``qpsolvers.solve_problem`` every step.

    The problem is rebuilt every step
    (:meth:`mobman.control.kinematic.qp_problem.QPData.to_qpsolvers`, sparse matrices for
    sparse-only solvers); tight tolerances are passed to the solvers whose defaults are loose
    (osqp, proxqp, scs).
    """

    TIGHT = {
        "osqp": dict(eps_abs=1e-9, eps_rel=1e-9, polishing=True),
        "proxqp": dict(eps_abs=1e-9, eps_rel=0.0, max_iter=300),
        "scs": dict(eps_abs=1e-9, eps_rel=1e-9),
    }

    def __init__(self, data: QPData, options: dict[str, Any], solver: str) -> None:
        super().__init__(data, {**self.TIGHT.get(solver, {}), **options})
        self.name = solver
        self._sparse = (
            solver in qpsolvers.sparse_solvers and solver not in qpsolvers.dense_solvers
        )

    def solve(self) -> tuple[np.ndarray | None, str]:
        """Build the problem and solve it from scratch; return (x or None, status)."""
        prob = self.data.to_qpsolvers()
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
