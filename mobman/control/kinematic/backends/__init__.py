"""QP solver backends of :class:`mobman.control.kinematic.qp.QPController`, chosen by name.

``"osqp"``, ``"proxqp"``, ``"daqp"`` (:data:`PERSISTENT_BACKENDS`) keep a persistent solver
object with a fixed sparsity pattern, updated and warm-started every step; any other installed
qpsolvers backend (or ``"qpsolvers:<name>"``) goes through ``qpsolvers.solve_problem``
(:class:`mobman.control.kinematic.backends.generic.QpsolversBackend`). Every backend implements
:class:`mobman.control.kinematic.backends.base.QPBackend`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import qpsolvers

from mobman.control.kinematic.backends.base import QPBackend
from mobman.control.kinematic.backends.daqp import DAQPBackend
from mobman.control.kinematic.backends.generic import QpsolversBackend
from mobman.control.kinematic.backends.osqp import OSQPBackend
from mobman.control.kinematic.backends.proxqp import ProxQPBackend
from mobman.control.kinematic.qp_problem import QPData
from mobman.errors import MobmanError, SolverError, did_you_mean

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


#: the largest magnitude of a solver setting (tolerances, iteration counts, time limits)
MAX_SOLVER_NUMBER = 1e12


def check_solver_options(options: Any) -> None:
    """The QP solver's settings: a table of scalars (true/false, text, or finite numbers in
    [0, 1e12]; iteration counts, ``*iter*``, integers >= 1). Tolerances, counts and time
    limits are never negative, and a NaN tolerance would fail every solve silently.

    Raises:
        SolverError: naming the setting.

    """
    if not isinstance(options, Mapping):
        raise SolverError(f"solver options must be a table, got {options!r}")
    for key, value in options.items():
        if not isinstance(key, str):
            raise SolverError(f"solver option names must be text, got {key!r}")
        if isinstance(value, (bool, str)):
            continue
        if not isinstance(value, (int, float)):
            raise SolverError(f"solver option {key!r} must be true/false, text or a number, "
                              f"got {value!r}")
        if "iter" in key.lower() and not (isinstance(value, int) and value >= 1):
            raise SolverError(f"solver option {key!r} (an iteration count) must be an "
                              f"integer >= 1, got {value!r}")
        if not (math.isfinite(value) and 0 <= value <= MAX_SOLVER_NUMBER):
            raise SolverError(f"solver option {key!r} must be a finite number in [0, "
                              f"{MAX_SOLVER_NUMBER:g}], got {value!r}")


def make_qp_backend(name: str, data: QPData, options: dict[str, Any]) -> QPBackend:
    """The backend called ``name`` (one of :func:`available_qp_solvers`), bound to ``data``.

    Raises:
        SolverError: unknown or uninstalled solver (lists the installed ones), or settings the
            solver refuses.

    """
    check_solver_options(options)
    installed = list(qpsolvers.available_solvers)
    generic = name.split(":", 1)[1] if name.startswith("qpsolvers:") else name
    if (name in PERSISTENT_BACKENDS and name in installed) or generic in installed:
        try:
            if name in PERSISTENT_BACKENDS and name in installed:
                return PERSISTENT_BACKENDS[name](data, options)
            return QpsolversBackend(data, options, generic)
        except MobmanError:
            raise
        except Exception as exc:  # the solver's own refusal of a setting
            raise SolverError(f"the QP solver {name} refused the settings {options!r}: "
                              f"{type(exc).__name__}: {' '.join(str(exc).split())[:200]}"
                              ) from exc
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
