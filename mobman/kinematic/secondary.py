"""Secondary objectives of the kinematic layer: the null-space vector Lambda (eq. 18).

``Lambda = [platform avoidance (eq. 16-17), k_v (theta_d - theta) per arm joint]``: the arm is
pulled toward joint values of good manipulability (paper §6.2.1), or, with
``objective="gradient"``, up the gradient of the manipulability measure w (eq. 15) from the
robot model. The platform entries come from :mod:`mobman.avoidance` (zero without obstacles).
"""

from __future__ import annotations

import numpy as np

from ..errors import ScenarioError
from ..robot import MobileManipulator

OBJECTIVES = ("joints", "gradient")


class SecondaryObjectives:
    """Builds Lambda (eq. 18) for one robot.

    Args:
        robot: the robot model.
        theta_d: desired arm joint positions [rad or m], (n_arm,).
        k_v: joint-pull gains [1/s], scalar or (n_arm,).
        objective: ``"joints"`` (eq. 18) or ``"gradient"`` (k_w * dw/dtheta).
        k_w: gain of the manipulability gradient.

    """

    def __init__(
        self, robot: MobileManipulator, theta_d: np.ndarray, k_v: float | np.ndarray = 1.0,
        objective: str = "joints", k_w: float = 1.0,
    ) -> None:
        if objective not in OBJECTIVES:
            raise ScenarioError(
                "kinematic.secondary", f"unknown objective {objective!r}; valid: {OBJECTIVES}"
            )
        theta_d = np.asarray(theta_d, dtype=float)
        if theta_d.shape != (robot.n_arm,) or not np.all(np.isfinite(theta_d)):
            raise ScenarioError(
                "robots.arm_desired", f"needs {robot.n_arm} finite joint values for {robot.name}"
            )
        k = np.broadcast_to(np.asarray(k_v, dtype=float), (robot.n_arm,)).copy()
        if np.any(~np.isfinite(k)) or np.any(k < 0):
            raise ScenarioError("kinematic.k_v", f"must be >= 0, got {k_v!r}")
        self.robot = robot
        self.theta_d = theta_d
        self.k_v = k
        self.objective = objective
        self.k_w = float(k_w)
        self._Lambda = np.zeros(robot.nv)

    def compute(self, q: np.ndarray, platform: np.ndarray | None = None) -> np.ndarray:
        """Lambda (eq. 18) at configuration q; ``platform`` holds the avoidance entries."""
        r = self.robot
        L = self._Lambda
        if platform is None:
            L[: r.nv_p] = 0.0
        else:
            L[: r.nv_p] = platform
        if self.objective == "joints":
            L[r.nv_p :] = self.k_v * (self.theta_d - q[r.nq_p :])
        else:
            L[r.nv_p :] = self.k_w * r.manipulability_gradient(q)[r.nq_p :]
        return L
