"""Wheeled platforms: the non-holonomic transformation T(q) of eq. 1 (Remark 1).

Every platform is modelled in Pinocchio with ordinary 1-DoF joints (prismatic x, prismatic y,
revolute yaw, and a revolute steering joint for car-like platforms) so that the configuration
velocity ``q_dot`` is the joint-velocity vector and Pinocchio's Coriolis matrix has the
symmetry the regressor relies on (NOTES §4). The mobility vector ``v`` (paper §2.1) is mapped by
``q_dot = T(q) v``; this module holds the platform block of ``T``, its time derivative and an
exact (or RK4) integrator of ``q_dot = T(q) v`` for constant ``v`` over a step.

Platform configuration ``q_p`` and mobility ``v_p``:

- ``unicycle`` (differential drive): ``q_p = (x, y, theta)`` [m, m, rad],
  ``v_p = (u, omega)`` [m/s, rad/s].
- ``omni`` (omnidirectional): ``q_p = (x, y, theta)``, ``v_p = (v_forward, v_lateral, omega)``
  in the platform frame [m/s, m/s, rad/s].
- ``carlike`` (kinematic bicycle, reference point at the rear axle):
  ``q_p = (x, y, theta, phi)`` with the steering angle phi [rad], ``v_p = (u, phi_dot)``;
  ``theta_dot = u tan(phi) / wheelbase``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import RobotSpecError

PLATFORM_KINDS = ("unicycle", "omni", "carlike")


@dataclass(frozen=True)
class Platform:
    """A wheeled platform kind with its kinematic parameters.

    Attributes:
        kind: ``"unicycle"``, ``"omni"`` or ``"carlike"``.
        wheelbase: distance rear axle to front axle [m] (car-like only).
        max_steer: steering angle limit [rad] (car-like only).

    """

    kind: str
    wheelbase: float = 0.5
    max_steer: float = 0.6

    def __post_init__(self) -> None:
        if self.kind not in PLATFORM_KINDS:
            raise RobotSpecError(
                f"platform: unknown kind {self.kind!r}; valid kinds: {', '.join(PLATFORM_KINDS)}"
            )
        if not (math.isfinite(self.wheelbase) and self.wheelbase > 0):
            raise RobotSpecError(f"platform.wheelbase must be > 0 m, got {self.wheelbase!r}")
        if not (math.isfinite(self.max_steer) and 0 < self.max_steer < math.pi / 2):
            raise RobotSpecError(
                f"platform.max_steer must be in (0, pi/2) rad, got {self.max_steer!r}"
            )

    @property
    def nq(self) -> int:
        """Number of platform configuration coordinates."""
        return 4 if self.kind == "carlike" else 3

    @property
    def nv(self) -> int:
        """Number of platform mobility inputs (delta_np)."""
        return 3 if self.kind == "omni" else 2

    @property
    def velocity_names(self) -> tuple[str, ...]:
        """Names of the mobility inputs, with units."""
        return {
            "unicycle": ("u [m/s]", "omega [rad/s]"),
            "omni": ("v_forward [m/s]", "v_lateral [m/s]", "omega [rad/s]"),
            "carlike": ("u [m/s]", "steer_rate [rad/s]"),
        }[self.kind]

    def transform_into(self, q_p: np.ndarray, out: np.ndarray) -> None:
        """Write the platform block of T(q) (eq. 1, Remark 1) into ``out`` (nq x nv)."""
        c = math.cos(q_p[2])
        s = math.sin(q_p[2])
        if self.kind == "unicycle":
            out[0, 0] = c
            out[1, 0] = s
            out[2, 1] = 1.0
        elif self.kind == "omni":
            out[0, 0] = c
            out[0, 1] = -s
            out[1, 0] = s
            out[1, 1] = c
            out[2, 2] = 1.0
        else:
            out[0, 0] = c
            out[1, 0] = s
            out[2, 0] = math.tan(q_p[3]) / self.wheelbase
            out[3, 1] = 1.0

    def transform(self, q_p: np.ndarray) -> np.ndarray:
        """Return the platform block of T(q): ``q_p_dot = T_p(q_p) v_p``."""
        out = np.zeros((self.nq, self.nv))
        self.transform_into(q_p, out)
        return out

    def transform_dot_into(self, q_p: np.ndarray, v_p: np.ndarray, out: np.ndarray) -> None:
        """Write dT_p/dt along ``q_p_dot = T_p v_p`` into ``out`` (zeros where constant)."""
        c = math.cos(q_p[2])
        s = math.sin(q_p[2])
        if self.kind == "unicycle":
            w = v_p[1]
            out[0, 0] = -s * w
            out[1, 0] = c * w
        elif self.kind == "omni":
            w = v_p[2]
            out[0, 0] = -s * w
            out[0, 1] = -c * w
            out[1, 0] = c * w
            out[1, 1] = -s * w
        else:
            L = self.wheelbase
            cphi = math.cos(q_p[3])
            w = v_p[0] * math.tan(q_p[3]) / L
            out[0, 0] = -s * w
            out[1, 0] = c * w
            out[2, 0] = v_p[1] / (L * cphi * cphi)

    def transform_dot(self, q_p: np.ndarray, v_p: np.ndarray) -> np.ndarray:
        """Return dT_p/dt along the motion ``q_p_dot = T_p(q_p) v_p``."""
        out = np.zeros((self.nq, self.nv))
        self.transform_dot_into(q_p, v_p, out)
        return out

    def integrate(self, q_p: np.ndarray, v_p: np.ndarray, dt: float) -> np.ndarray:
        """Integrate ``q_p_dot = T_p(q_p) v_p`` over ``dt`` [s] for constant ``v_p``.

        Exact for the unicycle and the omnidirectional platform (motion on a circular arc), RK4
        with 4 sub-steps for the car-like platform, whose steering angle stops at
        ``+-max_steer``. The unicycle never moves sideways: the displacement is along the chord
        of its arc.
        """
        x, y, th = float(q_p[0]), float(q_p[1]), float(q_p[2])
        if self.kind == "carlike":
            return self._integrate_carlike(np.asarray(q_p, dtype=float), v_p, dt)
        if self.kind == "unicycle":
            vx_b, vy_b, w = float(v_p[0]), 0.0, float(v_p[1])
        else:
            vx_b, vy_b, w = float(v_p[0]), float(v_p[1]), float(v_p[2])
        dth = w * dt
        # integral of R(th + w t) [vx_b, vy_b] over [0, dt]
        if abs(dth) > 1e-6:
            a = (math.sin(th + dth) - math.sin(th)) / w
            b = (math.cos(th) - math.cos(th + dth)) / w
        else:
            # series in dth, accurate to O(dth^3)
            a = dt * (math.cos(th) * (1 - dth * dth / 6) - math.sin(th) * dth / 2)
            b = dt * (math.sin(th) * (1 - dth * dth / 6) + math.cos(th) * dth / 2)
        out = np.empty(3)
        out[0] = x + vx_b * a - vy_b * b
        out[1] = y + vx_b * b + vy_b * a
        out[2] = th + dth
        return out

    def _integrate_carlike(self, q_p: np.ndarray, v_p: np.ndarray, dt: float) -> np.ndarray:
        """RK4 for the bicycle; the steering angle stops at +-max_steer (a mechanical stop)."""
        u, phi_dot = float(v_p[0]), float(v_p[1])
        lim = self.max_steer
        q = q_p.copy()
        q[3] = min(max(q[3], -lim), lim)
        # time until the steering reaches its stop (inf: not within this step)
        if phi_dot > 0:
            t_hit = (lim - q[3]) / phi_dot
        elif phi_dot < 0:
            t_hit = (-lim - q[3]) / phi_dot
        else:
            t_hit = math.inf
        if t_hit >= dt:
            return self._rk4_carlike(q, u, phi_dot, dt)
        if t_hit > 0:
            q = self._rk4_carlike(q, u, phi_dot, t_hit)
        q[3] = math.copysign(lim, phi_dot)
        return self._rk4_carlike(q, u, 0.0, dt - max(t_hit, 0.0))

    def steering_blocked(self, q_p: np.ndarray, v_p: np.ndarray) -> bool:
        """True when a car-like platform's steering is at its stop and driven further."""
        if self.kind != "carlike":
            return False
        return abs(q_p[3]) >= self.max_steer - 1e-12 and q_p[3] * v_p[1] > 0

    def _rk4_carlike(self, q: np.ndarray, u: float, phi_dot: float, dt: float) -> np.ndarray:
        L = self.wheelbase

        def f(x: np.ndarray) -> np.ndarray:
            return np.array(
                [u * math.cos(x[2]), u * math.sin(x[2]), u * math.tan(x[3]) / L, phi_dot]
            )

        n_sub = 4
        h = dt / n_sub
        for _ in range(n_sub):
            k1 = f(q)
            k2 = f(q + 0.5 * h * k1)
            k3 = f(q + 0.5 * h * k2)
            k4 = f(q + h * k3)
            q = q + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        return q
