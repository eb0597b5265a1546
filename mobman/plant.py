"""The robots layer (simulated): one robot's *true* dynamics, eq. 3, integrated at the plant rate.

``M(q) v_dot + C(q, v) v + G(q) + d = v_ref`` with the true parameters (and payload). Integration
is semi-implicit, stable at the servo bandwidths used: with ``Mbar_D = Mbar + D`` and
``n = Cbar v + Gbar = T^T rnea(q, T v, T_dot v)``,
``(Mbar_D + dt P) v+ = Mbar_D v + dt (H (v_ref - d) - n)``, then ``q+ = integrate(q, v+, dt)``
(exact for unicycle/omni platforms, RK4 for car-like ones).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .errors import SimulationError
from .robot import MobileManipulator


class RobotPlant:
    """One simulated robot: integrates the true model of eq. 3.

    Args:
        robot: the true robot model (true parameters; a payload via ``with_payload``).
        q0: initial configuration, (nq,).
        v0: initial mobility velocity, (nv,) (default zero).

    """

    def __init__(
        self, robot: MobileManipulator, q0: np.ndarray, v0: np.ndarray | None = None
    ) -> None:
        self.robot = robot
        self.q = robot.check_configuration(q0, "initial configuration").copy()
        self.v = np.zeros(robot.nv) if v0 is None else np.asarray(v0, dtype=float).copy()
        self._zero_q = np.zeros(robot.nq)

    def set_model(self, robot: MobileManipulator) -> None:
        """Swap the true model (e.g. a payload attached); the state is kept."""
        if robot.nq != self.robot.nq or robot.nv != self.robot.nv:
            raise SimulationError("set_model: the new model has other dimensions")
        self.robot = robot

    def step(self, v_ref: np.ndarray, dt: float, d: np.ndarray | None = None) -> None:
        """Advance the plant by ``dt`` [s] under the servo reference ``v_ref`` (held)."""
        r = self.robot
        q, v = self.q, self.v
        T = r.transform(q)
        Td = r.transform_dot(q, v)
        Mq = pin.crba(r.model, r.data, q)
        Mq = np.triu(Mq) + np.triu(Mq, 1).T
        n = T.T @ pin.rnea(r.model, r.data, q, T @ v, Td @ v)
        MD = T.T @ Mq @ T
        s = r.servo
        MD[np.diag_indices_from(MD)] += s.D
        A = MD.copy()
        A[np.diag_indices_from(A)] += dt * s.P
        u = v_ref if d is None else v_ref - d
        rhs = MD @ v + dt * (s.H * u - n)
        self.v = np.linalg.solve(A, rhs)
        self.q = r.integrate(q, self.v, dt)
