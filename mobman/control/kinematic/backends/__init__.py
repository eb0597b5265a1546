"""QP solver backends of :class:`mobman.control.kinematic.qp.QPController`, chosen by name.

``"osqp"``, ``"proxqp"``, ``"daqp"`` (:data:`PERSISTENT_BACKENDS`) keep a persistent solver
object with a fixed sparsity pattern, updated and warm-started every step; any other installed
qpsolvers backend (or ``"qpsolvers:<name>"``) goes through ``qpsolvers.solve_problem``
(:class:`mobman.control.kinematic.backends.generic.QpsolversBackend`). Every backend implements
:class:`mobman.control.kinematic.backends.base.QPBackend`.
"""

from __future__ import annotations

from typing import Any

import qpsolvers

from mobman.control.kinematic.backends.base import QPBackend
from mobman.control.kinematic.backends.daqp import DAQPBackend
from mobman.control.kinematic.backends.generic import QpsolversBackend
from mobman.control.kinematic.backends.osqp import OSQPBackend
from mobman.control.kinematic.backends.proxqp import ProxQPBackend
from mobman.control.kinematic.qp_problem import QPData
from mobman.errors import SolverError, did_you_mean

#: The backends that keep a solver object between steps, by solver name.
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


def make_qp_backend(name: str, data: QPData, options: dict[str, Any]) -> QPBackend:
    """The backend called ``name`` (one of :func:`available_qp_solvers`), bound to ``data``.

    Raises:
        SolverError: unknown or uninstalled solver (lists the installed ones), or settings the
            solver refuses.

    """
    installed = list(qpsolvers.available_solvers)
    if name in PERSISTENT_BACKENDS and name in installed:
        return PERSISTENT_BACKENDS[name](data, options)
    generic = name.split(":", 1)[1] if name.startswith("qpsolvers:") else name
    if generic in installed:
        return QpsolversBackend(data, options, generic)
    raise SolverError(
        f"unknown or uninstalled QP solver {name!r}"
        f"{did_you_mean(name, available_qp_solvers())}; installed: "
        f"{', '.join(available_qp_solvers())}"
    )


__all__ = [
    "PERSISTENT_BACKENDS",
    "DAQPBackend",
    "OSQPBackend",
    "ProxQPBackend",
    "QPBackend",
    "QpsolversBackend",
    "available_qp_solvers",
    "make_qp_backend",
]
