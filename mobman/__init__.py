"""mobman: adaptive coordinated cooperative control of multi-mobile manipulators.

The subpackages follow the paper's Fig. 1, downwards: :mod:`mobman.robots` (the models) <-
:mod:`mobman.control` (planning -> formation -> kinematic -> compensation, avoidance; the whole
controller as one object, :class:`TeamController`) <- :mod:`mobman.world` (plants,
environment, lasers, the loop) <- :mod:`mobman.viz` (scene, live view, replay, figures) <-
:mod:`mobman.experiments` (scenarios, runs, sweeps, bench) <- :mod:`mobman.cli`.
"""

from __future__ import annotations

import importlib
from typing import Any

from mobman import _legacy
from mobman.errors import (
    ControlError,
    FormationError,
    FrameNotFoundError,
    MobmanError,
    RobotSpecError,
    ScenarioError,
    SimulationError,
    SolverError,
    URDFError,
)

_legacy.install()

#: The names exported from the layers, imported on first access (``import mobman`` stays
#: light: Pinocchio, Numba and the layers load when one of them is used).
_LAZY = {
    "BUNDLED": "mobman.robots.catalog",
    "load_robot": "mobman.robots.catalog",
    "MobileManipulator": "mobman.robots.model",
    "RobotSpec": "mobman.robots.spec",
    "RobotController": "mobman.control.team",
    "RobotDiagnostics": "mobman.control.team",
    "TeamCommand": "mobman.control.team",
    "TeamController": "mobman.control.team",
}
#: The subpackages, imported on first access as attributes (``mobman.control``).
_SUBPACKAGES = ("control", "deployment", "experiments", "robots", "viz", "world", "cli", "jit",
                "checks", "files", "boundary", "errors")


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    if name in _SUBPACKAGES:
        return importlib.import_module(f"mobman.{name}")
    raise AttributeError(f"module 'mobman' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY) | set(_SUBPACKAGES))


__version__ = "0.1.0"

__all__ = [
    "BUNDLED",
    "ControlError",
    "FormationError",
    "FrameNotFoundError",
    "MobileManipulator",
    "MobmanError",
    "RobotController",
    "RobotDiagnostics",
    "RobotSpec",
    "RobotSpecError",
    "ScenarioError",
    "SimulationError",
    "SolverError",
    "TeamCommand",
    "TeamController",
    "URDFError",
    "load_robot",
]
