"""mobman: adaptive coordinated cooperative control of multi-mobile manipulators.

Layers (paper Fig. 1), one module each: :mod:`mobman.planning` -> :mod:`mobman.formation`
-> :mod:`mobman.kinematic` (eq. 13, pseudo-inverse or QP) -> :mod:`mobman.dynamic_compensation`
(eq. 20, 25) -> the robots (:mod:`mobman.plant`, :mod:`mobman.pinocchio_plant`, eq. 3) ->
:mod:`mobman.environment` (obstacles, :mod:`mobman.sensing`, :mod:`mobman.avoidance`). The
whole controller as one object: :class:`TeamController` (:mod:`mobman.team_controller`); the
loop around it: :mod:`mobman.simulation`. Robot models: :mod:`mobman.robot`.
"""

from .catalog import BUNDLED, load_robot
from .errors import (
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
from .robot import MobileManipulator, RobotSpec
from .team_controller import RobotController, RobotDiagnostics, TeamCommand, TeamController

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
