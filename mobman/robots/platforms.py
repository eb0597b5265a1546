"""Wheeled platforms: the non-holonomic transformation T(q) of eq. 1 (Remark 1).

Every platform is modelled in Pinocchio with ordinary 1-DoF joints (prismatic x, prismatic y,
revolute yaw, and a revolute steering joint for car-like platforms) so that the configuration
velocity ``q_dot`` is the joint-velocity vector and Pinocchio's Coriolis matrix has the
symmetry the regressor relies on (reading note §4). The mobility vector ``v`` (paper
§2.1) is mapped by ``q_dot = T(q) v``; this module holds the platform block of ``T``, its time
derivative and an exact (or RK4) integrator of ``q_dot = T(q) v`` for constant ``v`` over a
step.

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

from mobman.errors import RobotSpecError
from mobman.jit import jit

PLATFORM_KINDS = ("unicycle", "omni", "carlike")
#: Integer code of each kind, as the compiled kernels take it.
KIND_CODE = {kind: i for i, kind in enumerate(PLATFORM_KINDS)}
UNICYCLE, OMNI, CARLIKE = 0, 1, 2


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

    @property
    def min_turning_radius_m(self) -> float:
        """The smallest radius the rear axle turns on [m]: ``wheelbase / tan(max_steer)`` for a
        car-like platform, 0 for the others (they turn in place).
        """
        if self.kind != "carlike":
            return 0.0
        return self.wheelbase / math.tan(self.max_steer)

    @property
    def code(self) -> int:
        """The kind as the kernels' integer code (:data:`KIND_CODE`)."""
        return KIND_CODE[self.kind]

    def transform_into(self, q_p: np.ndarray, out: np.ndarray) -> None:
        """Write the platform block of T(q) (eq. 1, Remark 1) into ``out`` (nq x nv)."""
        q_p = self._q(q_p)
        self._out(out)
        transform_platform(KIND_CODE[self.kind], q_p, self.wheelbase, out)

    def transform(self, q_p: np.ndarray) -> np.ndarray:
        """Return the platform block of T(q): ``q_p_dot = T_p(q_p) v_p``."""
        out = np.zeros((self.nq, self.nv))
        self.transform_into(q_p, out)
        return out

    def transform_dot_into(self, q_p: np.ndarray, v_p: np.ndarray, out: np.ndarray) -> None:
        """Write dT_p/dt along ``q_p_dot = T_p v_p`` into ``out`` (zeros where constant)."""
        q_p, v_p = self._q(q_p), self._v(v_p)
        self._out(out)
        transform_dot_platform(KIND_CODE[self.kind], q_p, v_p, self.wheelbase, out)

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
        out = np.empty(self.nq)
        integrate_platform(
            KIND_CODE[self.kind], self._q(q_p), self._v(v_p), float(dt), self.wheelbase,
            self.max_steer, out,
        )
        return out

    def _q(self, q_p: np.ndarray) -> np.ndarray:
        """q_p as a float array of at least nq entries (the kernels read the first nq)."""
        return self._at_least(q_p, self.nq, "q_p")

    def _v(self, v_p: np.ndarray) -> np.ndarray:
        """v_p as a float array of at least nv entries."""
        return self._at_least(v_p, self.nv, "v_p")

    def _at_least(self, x: np.ndarray, n: int, name: str) -> np.ndarray:
        a = np.ascontiguousarray(x, dtype=np.float64)
        if a.ndim != 1 or a.shape[0] < n:
            raise RobotSpecError(f"{self.kind} platform: {name} needs {n} entries, got shape "
                                 f"{a.shape}")
        return a

    def _out(self, out: np.ndarray) -> None:
        if not (isinstance(out, np.ndarray) and out.dtype == np.float64 and out.ndim == 2
                and out.shape[0] >= self.nq and out.shape[1] >= self.nv
                and out.flags.writeable):
            raise RobotSpecError(f"{self.kind} platform: out must be a writeable float array of "
                                 f"at least ({self.nq}, {self.nv})")

    def steering_blocked(self, q_p: np.ndarray, v_p: np.ndarray) -> bool:
        """True when a car-like platform's steering is at its stop and driven further."""
        if self.kind != "carlike":
            return False
        return abs(q_p[3]) >= self.max_steer - 1e-12 and q_p[3] * v_p[1] > 0


# ---------------------------------------------------------------------------- kernels
@jit
def transform_platform(code: int, q: np.ndarray, L: float, out: np.ndarray) -> None:
    """Platform block of T(q) into ``out`` (only its non-zero entries are written)."""
    c = math.cos(q[2])
    s = math.sin(q[2])
    if code == UNICYCLE:
        out[0, 0] = c
        out[1, 0] = s
        out[2, 1] = 1.0
    elif code == OMNI:
        out[0, 0] = c
        out[0, 1] = -s
        out[1, 0] = s
        out[1, 1] = c
        out[2, 2] = 1.0
    else:
        out[0, 0] = c
        out[1, 0] = s
        out[2, 0] = math.tan(q[3]) / L
        out[3, 1] = 1.0


@jit
def transform_dot_platform(
    code: int, q: np.ndarray, v: np.ndarray, L: float, out: np.ndarray
) -> None:
    """Platform block of dT/dt along ``q_dot = T v`` into ``out`` (non-zero entries only)."""
    c = math.cos(q[2])
    s = math.sin(q[2])
    if code == UNICYCLE:
        w = v[1]
        out[0, 0] = -s * w
        out[1, 0] = c * w
    elif code == OMNI:
        w = v[2]
        out[0, 0] = -s * w
        out[0, 1] = -c * w
        out[1, 0] = c * w
        out[1, 1] = -s * w
    else:
        cphi = math.cos(q[3])
        w = v[0] * math.tan(q[3]) / L
        out[0, 0] = -s * w
        out[1, 0] = c * w
        out[2, 0] = v[1] / (L * cphi * cphi)


@jit
def integrate_platform(
    code: int, q: np.ndarray, v: np.ndarray, dt: float, L: float, max_steer: float,
    out: np.ndarray,
) -> None:
    """Platform part of ``q`` after ``dt`` [s] at constant ``v`` into ``out[:nq_p]``.

    Unicycle/omni: the exact arc, ``int_0^dt R(theta + w t) [v_x, v_y] dt`` (series in
    ``w dt`` below 1e-6); car-like: RK4, steering stopped at ``+-max_steer``.
    ``out`` may be ``q`` itself.
    """
    if code == CARLIKE:
        _integrate_carlike(q, v[0], v[1], dt, L, max_steer, out)
        return
    th = q[2]
    if code == UNICYCLE:
        vx, vy, w = v[0], 0.0, v[1]
    else:
        vx, vy, w = v[0], v[1], v[2]
    dth = w * dt
    if abs(dth) > 1e-6:
        a = (math.sin(th + dth) - math.sin(th)) / w
        b = (math.cos(th) - math.cos(th + dth)) / w
    else:  # series in dth, accurate to O(dth^3)
        a = dt * (math.cos(th) * (1 - dth * dth / 6) - math.sin(th) * dth / 2)
        b = dt * (math.sin(th) * (1 - dth * dth / 6) + math.cos(th) * dth / 2)
    out[0] = q[0] + vx * a - vy * b
    out[1] = q[1] + vx * b + vy * a
    out[2] = th + dth


@jit
def integrate_configuration(
    code: int, q: np.ndarray, v: np.ndarray, dt: float, L: float, max_steer: float,
    nq_p: int, nv_p: int, out: np.ndarray,
) -> None:
    """Whole configuration after ``dt`` [s] at constant ``v`` (``q_dot = T(q) v``) into ``out``:
    the platform by :func:`integrate_platform`, the arm joints by ``q + dt v`` (exact, T = I
    there). ``out`` may be ``q`` itself.
    """
    for i in range(q.shape[0] - nq_p):
        out[nq_p + i] = q[nq_p + i] + dt * v[nv_p + i]
    integrate_platform(code, q, v, dt, L, max_steer, out)


@jit
def _integrate_carlike(
    q: np.ndarray, u: float, phi_dot: float, dt: float, L: float, lim: float, out: np.ndarray
) -> None:
    """RK4 for the bicycle; the steering angle stops at +-lim (a mechanical stop)."""
    x, y, th = q[0], q[1], q[2]
    phi = min(max(q[3], -lim), lim)
    # time until the steering reaches its stop (inf: not within this step)
    if phi_dot > 0:
        t_hit = (lim - phi) / phi_dot
    elif phi_dot < 0:
        t_hit = (-lim - phi) / phi_dot
    else:
        t_hit = math.inf
    if t_hit >= dt:
        x, y, th, phi = _rk4_carlike(x, y, th, phi, u, phi_dot, dt, L)
    else:
        if t_hit > 0:
            x, y, th, phi = _rk4_carlike(x, y, th, phi, u, phi_dot, t_hit, L)
        phi = math.copysign(lim, phi_dot)
        x, y, th, phi = _rk4_carlike(x, y, th, phi, u, 0.0, dt - max(t_hit, 0.0), L)
    out[0], out[1], out[2], out[3] = x, y, th, phi


@jit
def _rk4_carlike(x, y, th, phi, u, phi_dot, dt, L):
    """Four RK4 sub-steps of ``(u cos th, u sin th, u tan(phi) / L, phi_dot)``."""
    h = dt / 4
    for _ in range(4):
        k1x, k1y, k1t = u * math.cos(th), u * math.sin(th), u * math.tan(phi) / L
        t2, p2 = th + 0.5 * h * k1t, phi + 0.5 * h * phi_dot
        k2x, k2y, k2t = u * math.cos(t2), u * math.sin(t2), u * math.tan(p2) / L
        t3 = th + 0.5 * h * k2t
        k3x, k3y, k3t = u * math.cos(t3), u * math.sin(t3), u * math.tan(p2) / L
        t4, p4 = th + h * k3t, phi + h * phi_dot
        k4x, k4y, k4t = u * math.cos(t4), u * math.sin(t4), u * math.tan(p4) / L
        x = x + (h / 6.0) * (k1x + 2 * k2x + 2 * k3x + k4x)
        y = y + (h / 6.0) * (k1y + 2 * k2y + 2 * k3y + k4y)
        th = th + (h / 6.0) * (k1t + 2 * k2t + 2 * k3t + k4t)
        phi = phi + (h / 6.0) * (phi_dot + 2 * phi_dot + 2 * phi_dot + phi_dot)
    return x, y, th, phi
