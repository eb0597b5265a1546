"""mobman: adaptive coordinated cooperative control of multi-mobile manipulators.

Layers (paper Fig. 1), one module each: :mod:`mobman.planning` -> :mod:`mobman.formation`
-> :mod:`mobman.kinematic` (eq. 13, pseudo-inverse or QP) -> :mod:`mobman.dynamic_compensation`
(eq. 20, 25) -> :mod:`mobman.simulation` (the robots, eq. 3) -> :mod:`mobman.environment`
(obstacles, :mod:`mobman.sensing`, :mod:`mobman.avoidance`). Robot models: :mod:`mobman.robot`.
"""

from .catalog import BUNDLED, load_robot
from .errors import (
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

__version__ = "0.1.0"

__all__ = [
    "BUNDLED",
    "FormationError",
    "FrameNotFoundError",
    "MobileManipulator",
    "MobmanError",
    "RobotSpec",
    "RobotSpecError",
    "ScenarioError",
    "SimulationError",
    "SolverError",
    "URDFError",
    "load_robot",
]
