"""mobman: adaptive coordinated cooperative control of multi-mobile manipulators.

The subpackages follow the paper's Fig. 1, downwards: :mod:`mobman.robots` (the models) <-
:mod:`mobman.control` (planning -> formation -> kinematic -> compensation, avoidance; the whole
controller as one object, :class:`TeamController`) <- :mod:`mobman.world` (plants,
environment, lasers, the loop) <- :mod:`mobman.viz` (scene, live view, replay, figures) <-
:mod:`mobman.experiments` (scenarios, runs, sweeps, bench) <- :mod:`mobman.cli`.
"""

from mobman import _legacy
from mobman.control.team import RobotController, RobotDiagnostics, TeamCommand, TeamController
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
from mobman.robots.catalog import BUNDLED, load_robot
from mobman.robots.model import MobileManipulator
from mobman.robots.spec import RobotSpec

_legacy.install()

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
