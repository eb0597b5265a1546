"""Desired trajectories of the prism's centroid: pose (x, y, psi) and its rate (paper §3, §7).

Heading-based orientation: ``psi = psi_offset + heading_sign * gamma`` with
``gamma = atan2(y_dot, x_dot)`` (angle of the velocity from +X toward +Y) and, analytically,
``psi_dot = heading_sign * (x_dot y_ddot - y_dot x_ddot) / (x_dot^2 + y_dot^2)``.
Since psi is measured from +Y toward +X, ``psi_offset = pi/2, heading_sign = -1`` makes h1 lead
along the direction of motion (the default of the generic trajectories). The paper prints
``psi = pi/2 + gamma`` (:class:`PaperTrajectory` keeps it by default), which coincides with
the direction of motion only where ``gamma = 0``. Below ``min_speed`` the heading is
undefined: gamma is then taken along the acceleration (the direction in which a centroid at
rest starts moving) with ``psi_dot = 0``, or ``rest_heading`` if the acceleration is zero too.
"""

from __future__ import annotations

import abc
import bisect
import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from mobman._annotations import resolved_fields
from mobman.checks import finite, finite_array, positive
from mobman.errors import ScenarioError
from mobman.jit import jit

__all__ = [
    "CentroidSample",
    "CentroidTrajectory",
    "CircleTrajectory",
    "LemniscateTrajectory",
    "LineTrajectory",
    "PaperTrajectory",
    "WaypointSpline",
    "increasing_times",
]


@resolved_fields
class CentroidSample(NamedTuple):
    """Centroid pose and its rate.

    Attributes:
        pose: (x, y, psi) [m, m, rad], shape (3,).
        velocity: (x_dot, y_dot, psi_dot) [m/s, m/s, rad/s], shape (3,).

    """

    pose: np.ndarray
    velocity: np.ndarray


# ---------------------------------------------------------------------------- validation
def _sign(field: str, value: Any) -> float:
    v = finite(field, value)
    if v not in (1.0, -1.0):
        raise ScenarioError(field, f"must be +1 or -1, got {value!r}")
    return v


def increasing_times(field: str, value: Any, minimum: int) -> np.ndarray:
    """``value`` as strictly increasing times [s], at least ``minimum`` of them."""
    t = finite_array(field, value, (None,))
    if t.size < minimum:
        raise ScenarioError(field, f"needs at least {minimum} entries, got {t.size}")
    if np.any(np.diff(t) <= 0.0):
        raise ScenarioError(field, "must be strictly increasing")
    return t


# ---------------------------------------------------------------------------- centroid
class CentroidTrajectory(abc.ABC):
    """Desired pose (x, y, psi) of the prism centroid as a function of time."""

    @abc.abstractmethod
    def sample(self, t: float) -> CentroidSample:
        """Pose [m, m, rad] and velocity [m/s, m/s, rad/s] at time t [s]."""


def _numbers_of(obj: Any) -> np.ndarray:
    """A trajectory's numbers as :func:`pose_rate_impl` reads them (made on first use): the
    kind (0 the paper's, 1 a line), x0 [m], y0 [m], x_dot [m/s], then the paper's amplitude [m]
    and angular frequency [rad/s] or a line's y_dot [m/s], then psi's settings: psi given
    (1.0) or not (0.0), psi [rad], psi_offset [rad], heading_sign, min_speed [m/s],
    rest_heading [rad].
    """
    try:
        return obj._numbers
    except AttributeError:  # the first use (an attribute read: the instance's dict untouched)
        a = np.zeros(12)
        object.__setattr__(obj, "_numbers", a)
        return a


class _Number:
    """A trajectory's number kept in its numbers (:func:`_numbers_of`) at ``index``: reads a
    float, takes a number.
    """

    def __init__(self, index: int) -> None:
        self.index = index

    def __get__(self, obj: Any, owner: Any = None) -> Any:
        if obj is None:
            return self
        return float(_numbers_of(obj)[self.index])

    def __set__(self, obj: Any, value: float) -> None:
        _numbers_of(obj)[self.index] = value


class _Pair:
    """Two consecutive numbers of a trajectory (:func:`_numbers_of`) from ``index`` as a (2,)
    array (a view: written in place, it changes the trajectory).
    """

    def __init__(self, index: int) -> None:
        self.index = index

    def __get__(self, obj: Any, owner: Any = None) -> Any:
        if obj is None:
            return self
        return _numbers_of(obj)[self.index : self.index + 2]

    def __set__(self, obj: Any, value: np.ndarray) -> None:
        _numbers_of(obj)[self.index : self.index + 2] = value


class _Psi:
    """psi [rad] or None (from the heading), kept in a trajectory's numbers as a flag and a
    value.
    """

    def __get__(self, obj: Any, owner: Any = None) -> Any:
        if obj is None:
            return self
        a = _numbers_of(obj)
        return None if a[6] == 0.0 else float(a[7])

    def __set__(self, obj: Any, value: float | None) -> None:
        a = _numbers_of(obj)
        a[6], a[7] = (0.0, 0.0) if value is None else (1.0, value)


class _HeadingPsi:
    """Orientation psi either constant or from the heading of the velocity (module doc)."""

    psi = _Psi()
    psi_offset = _Number(8)
    heading_sign = _Number(9)
    min_speed = _Number(10)
    rest_heading = _Number(11)

    def _init_psi(
        self,
        psi: float | None,
        psi_offset: float,
        heading_sign: float,
        min_speed: float,
        rest_heading: float,
    ) -> None:
        self.psi = None if psi is None else finite("trajectory.psi", psi)
        self.psi_offset = finite("trajectory.psi_offset", psi_offset)
        self.heading_sign = _sign("trajectory.heading_sign", heading_sign)
        self.min_speed = positive("trajectory.min_speed", min_speed)
        self.rest_heading = finite("trajectory.rest_heading", rest_heading)

    def _psi(self, vx: float, vy: float, ax: float, ay: float) -> tuple[float, float]:
        """(psi, psi_dot) from velocity and acceleration of the centroid."""
        if self.psi is not None:
            return self.psi, 0.0
        v2 = vx * vx + vy * vy
        if v2 >= self.min_speed * self.min_speed:
            gamma = math.atan2(vy, vx)
            gamma_dot = (vx * ay - vy * ax) / v2
        else:
            gamma = math.atan2(ay, ax) if ax * ax + ay * ay > 0.0 else self.rest_heading
            gamma_dot = 0.0
        return self.psi_offset + self.heading_sign * gamma, self.heading_sign * gamma_dot


@jit
def pose_rate_impl(terms, t, pose, rate) -> None:
    """The pose and rates of a :class:`PaperTrajectory` (``terms[0]`` 0) or a
    :class:`LineTrajectory` (1) at time ``t`` [s] from their numbers (:func:`_numbers_of`):
    ``(x, y, psi)`` into ``pose[:3]``, their rates into ``rate[:3]`` (psi as
    :meth:`_HeadingPsi._psi`).
    """
    x0, y0, vx = terms[1], terms[2], terms[3]
    if terms[0] == 0.0:  # the paper's: y = y0 + A cos(w t)
        A, w = terms[4], terms[5]
        c, s = math.cos(w * t), math.sin(w * t)
        vy = -A * w * s
        ax, ay = 0.0, -A * w * w * c
        y = y0 + A * c
    else:  # a line
        vy = terms[4]
        ax, ay = 0.0, 0.0
        y = y0 + vy * t
    if terms[6] != 0.0:  # psi given
        psi, wpsi = terms[7], 0.0
    else:  # _HeadingPsi._psi
        v2 = vx * vx + vy * vy
        if v2 >= terms[10] * terms[10]:
            gamma = math.atan2(vy, vx)
            gamma_dot = (vx * ay - vy * ax) / v2
        else:
            gamma = math.atan2(ay, ax) if ax * ax + ay * ay > 0.0 else terms[11]
            gamma_dot = 0.0
        psi, wpsi = terms[8] + terms[9] * gamma, terms[9] * gamma_dot
    pose[0], pose[1], pose[2] = x0 + vx * t, y, psi
    rate[0], rate[1], rate[2] = vx, vy, wpsi


def _pose_rate_sample(traj: Any, t: float) -> CentroidSample:
    """The sample at time ``t`` [s] of a trajectory :func:`pose_rate_impl` computes."""
    pose, rate = np.empty(3), np.empty(3)
    pose_rate_impl(_numbers_of(traj), float(t), pose, rate)
    return CentroidSample(pose, rate)


def _centroid(x: float, y: float, psi: float, vx: float, vy: float, wpsi: float) -> CentroidSample:
    return CentroidSample(np.array([x, y, psi]), np.array([vx, vy, wpsi]))


class PaperTrajectory(CentroidTrajectory, _HeadingPsi):
    """Centroid trajectory of the paper's experiment (§7).

    ``x = x_offset + x_speed t``, ``y = y_offset + y_amplitude cos(y_angular_frequency t)``,
    ``psi = psi_offset + heading_sign * atan2(y_dot, x_dot)`` (printed: pi/2 + gamma).

    Args:
        x_offset: x at t = 0 [m].
        x_speed: x_dot [m/s].
        y_offset: mean of y [m].
        y_amplitude: amplitude of y [m].
        y_angular_frequency: angular frequency of y [rad/s].
        psi_offset: psi when the velocity points along +X [rad].
        heading_sign: +1 as printed in the paper; -1 makes h1 lead along the motion.
        min_speed: below this speed [m/s] the heading guard applies (module doc).

    """

    x_offset = _Number(1)
    y_offset = _Number(2)
    x_speed = _Number(3)
    y_amplitude = _Number(4)
    y_angular_frequency = _Number(5)

    def __init__(
        self,
        x_offset: float = 3.56,
        x_speed: float = 0.2,
        y_offset: float = 3.0,
        y_amplitude: float = 3.0,
        y_angular_frequency: float = 0.1,
        psi_offset: float = math.pi / 2,
        heading_sign: float = 1.0,
        min_speed: float = 1e-9,
    ) -> None:
        _numbers_of(self)[0] = 0.0  # the paper's kind
        self.x_offset = finite("trajectory.x_offset", x_offset)
        self.x_speed = finite("trajectory.x_speed", x_speed)
        self.y_offset = finite("trajectory.y_offset", y_offset)
        self.y_amplitude = finite("trajectory.y_amplitude", y_amplitude)
        self.y_angular_frequency = finite("trajectory.y_angular_frequency", y_angular_frequency)
        self._init_psi(None, psi_offset, heading_sign, min_speed, 0.0)

    def sample(self, t: float) -> CentroidSample:
        """Pose and velocity at time t [s] (:func:`pose_rate_impl`)."""
        return _pose_rate_sample(self, t)


class LineTrajectory(CentroidTrajectory, _HeadingPsi):
    """Straight line at constant velocity: ``(x, y) = start + velocity t``.

    Args:
        start: (x, y) at t = 0 [m].
        velocity: (x_dot, y_dot) [m/s].
        psi: constant orientation [rad]; None for the heading of the velocity (needs a
            non-zero velocity).
        psi_offset: heading-based psi: psi when the velocity points along +X [rad] (module doc).
        heading_sign: heading-based psi: +1 or -1 (module doc).

    """

    start = _Pair(1)  # and y_dot after x_dot: velocity
    velocity = _Pair(3)

    def __init__(
        self,
        start: Sequence[float],
        velocity: Sequence[float],
        psi: float | None = None,
        psi_offset: float = math.pi / 2,
        heading_sign: float = -1.0,
    ) -> None:
        _numbers_of(self)[0] = 1.0  # a line
        self.start = finite_array("trajectory.start", start, (2,))
        self.velocity = finite_array("trajectory.velocity", velocity, (2,))
        self._init_psi(psi, psi_offset, heading_sign, 1e-9, 0.0)
        if psi is None and not np.any(self.velocity):
            raise ScenarioError(
                "trajectory.velocity", "is zero, so the heading is undefined; give psi"
            )

    def sample(self, t: float) -> CentroidSample:
        """Pose and velocity at time t [s] (:func:`pose_rate_impl`)."""
        return _pose_rate_sample(self, t)


class CircleTrajectory(CentroidTrajectory, _HeadingPsi):
    """Circle: ``(x, y) = center + radius (cos(phase + w t), sin(phase + w t))``.

    Args:
        center: (x, y) of the circle [m].
        radius: radius [m], positive.
        angular_speed: w [rad/s] (positive: counter-clockwise), non-zero for heading psi.
        phase: angle at t = 0 [rad].
        psi: constant orientation [rad]; None for the heading of the velocity.
        psi_offset: heading-based psi: psi when the velocity points along +X [rad] (module doc).
        heading_sign: heading-based psi: +1 or -1 (module doc).

    """

    def __init__(
        self,
        center: Sequence[float] = (0.0, 0.0),
        radius: float = 1.0,
        angular_speed: float = 0.1,
        phase: float = 0.0,
        psi: float | None = None,
        psi_offset: float = math.pi / 2,
        heading_sign: float = -1.0,
    ) -> None:
        self.center = finite_array("trajectory.center", center, (2,))
        self.radius = positive("trajectory.radius", radius)
        self.angular_speed = finite("trajectory.angular_speed", angular_speed)
        self.phase = finite("trajectory.phase", phase)
        if psi is None and self.angular_speed == 0.0:
            raise ScenarioError(
                "trajectory.angular_speed", "is zero, so the heading is undefined; give psi"
            )
        self._init_psi(psi, psi_offset, heading_sign, 1e-9, 0.0)

    def sample(self, t: float) -> CentroidSample:
        """Pose and velocity at time t [s]."""
        R, w = self.radius, self.angular_speed
        c, s = math.cos(self.phase + w * t), math.sin(self.phase + w * t)
        vx, vy = -R * w * s, R * w * c
        psi, wpsi = self._psi(vx, vy, -R * w * w * c, -R * w * w * s)
        return _centroid(self.center[0] + R * c, self.center[1] + R * s, psi, vx, vy, wpsi)


class LemniscateTrajectory(CentroidTrajectory, _HeadingPsi):
    """Figure eight: ``x = cx + size sin(w t)``, ``y = cy + (size / 2) sin(2 w t)``.

    ``w = 2 pi / period``; the speed never vanishes, so heading-based psi is smooth.

    Args:
        center: (x, y) of the crossing point [m].
        size: half-width along X [m], positive.
        period: time of one full figure eight [s], positive.
        psi: constant orientation [rad]; None for the heading of the velocity.
        psi_offset: heading-based psi: psi when the velocity points along +X [rad] (module doc).
        heading_sign: heading-based psi: +1 or -1 (module doc).

    """

    def __init__(
        self,
        center: Sequence[float] = (0.0, 0.0),
        size: float = 2.0,
        period: float = 60.0,
        psi: float | None = None,
        psi_offset: float = math.pi / 2,
        heading_sign: float = -1.0,
    ) -> None:
        self.center = finite_array("trajectory.center", center, (2,))
        self.size = positive("trajectory.size", size)
        self.period = positive("trajectory.period", period)
        self._init_psi(psi, psi_offset, heading_sign, 1e-9, 0.0)

    def sample(self, t: float) -> CentroidSample:
        """Pose and velocity at time t [s]."""
        a, w = self.size, 2.0 * math.pi / self.period
        s1, c1 = math.sin(w * t), math.cos(w * t)
        s2, c2 = math.sin(2 * w * t), math.cos(2 * w * t)
        vx, vy = a * w * c1, a * w * c2
        psi, wpsi = self._psi(vx, vy, -a * w * w * s1, -2.0 * a * w * w * s2)
        return _centroid(self.center[0] + a * s1, self.center[1] + 0.5 * a * s2, psi, vx, vy, wpsi)


class WaypointSpline(CentroidTrajectory, _HeadingPsi):
    """C2 cubic spline through time-stamped waypoints (t_i, x_i, y_i).

    Outside [t_0, t_N] the centroid rests at the first / last waypoint (zero velocity) with
    the orientation of that end. With heading-based psi the spline must not stop inside
    (checked on a fine grid); a stop at an end (``bc_type="clamped"``) uses the direction of
    motion next to that end.

    Args:
        times: strictly increasing waypoint times [s], N >= 2.
        points: waypoints (x, y) [m], shape (N, 2).
        psi: orientation at each waypoint [rad], shape (N,) (unwrapped, interpolated by the
            same spline); None for the heading of the velocity.
        bc_type: end conditions of ``scipy.interpolate.CubicSpline``: "natural" (zero
            acceleration), "clamped" (zero velocity) or "not-a-knot".
        psi_offset: heading-based psi: psi when the velocity points along +X [rad] (module doc).
        heading_sign: heading-based psi: +1 or -1 (module doc).
        min_speed: below this speed [m/s] the heading guard applies (module doc).

    """

    def __init__(
        self,
        times: Sequence[float],
        points: Sequence[Sequence[float]],
        psi: Sequence[float] | None = None,
        bc_type: str = "natural",
        psi_offset: float = math.pi / 2,
        heading_sign: float = -1.0,
        min_speed: float = 1e-6,
    ) -> None:
        from scipy.interpolate import CubicSpline

        t = increasing_times("trajectory.times", times, 2)
        pts = finite_array("trajectory.points", points, (t.size, 2))
        if bc_type not in ("natural", "clamped", "not-a-knot"):
            raise ScenarioError(
                "trajectory.bc_type", f"must be natural, clamped or not-a-knot, got {bc_type!r}"
            )
        self._init_psi(None, psi_offset, heading_sign, min_speed, 0.0)
        self.times = t
        self.points = pts
        self.bc_type = bc_type
        xy = CubicSpline(t, pts, bc_type=bc_type)
        self._knots = t.tolist()
        self._coef = np.ascontiguousarray(np.transpose(xy.c, (1, 0, 2)))  # (N-1, 4, 2)
        self._psi_coef: np.ndarray | None = None
        if psi is not None:
            values = np.unwrap(finite_array("trajectory.psi", psi, (t.size,)))
            ps = CubicSpline(t, values, bc_type=bc_type)
            self._psi_coef = np.ascontiguousarray(ps.c.T)  # (N-1, 4)
        else:
            self._check_speed()
            self._gamma_ends = (self._end_heading(0), self._end_heading(1))

    def _segment(self, t: float) -> tuple[int, float]:
        i = min(max(bisect.bisect_right(self._knots, t) - 1, 0), len(self._knots) - 2)
        return i, t - self._knots[i]

    def _eval(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        i, dt = self._segment(t)
        c0, c1, c2, c3 = self._coef[i]
        pos = ((c0 * dt + c1) * dt + c2) * dt + c3
        vel = (3.0 * c0 * dt + 2.0 * c1) * dt + c2
        acc = 6.0 * c0 * dt + 2.0 * c1
        return pos, vel, acc

    def _check_speed(self) -> None:
        t0, tN = self._knots[0], self._knots[-1]
        grid = np.linspace(t0, tN, 64 * (len(self._knots) - 1) + 1)[1:-1]
        for tk in grid.tolist():
            _, v, _ = self._eval(tk)
            if math.hypot(v[0], v[1]) < self.min_speed:
                raise ScenarioError(
                    "trajectory.points",
                    f"the spline stops near t = {tk:.4g} s, so the heading is undefined "
                    "there; give psi values",
                )

    def _end_heading(self, end: int) -> float:
        t_end = self._knots[-1] if end else self._knots[0]
        _, v, a = self._eval(t_end)
        if math.hypot(v[0], v[1]) >= self.min_speed:
            return math.atan2(v[1], v[0])
        # stops at the end: the motion next to it points along +a (start) or -a (end)
        d = -a if end else a
        if math.hypot(d[0], d[1]) == 0.0:
            raise ScenarioError(
                "trajectory.points",
                "the spline has zero velocity and acceleration at an end; give psi values",
            )
        return math.atan2(d[1], d[0])

    def sample(self, t: float) -> CentroidSample:
        """Pose and velocity at time t [s]."""
        t0, tN = self._knots[0], self._knots[-1]
        inside = t0 <= t <= tN
        tc = min(max(t, t0), tN)
        pos, vel, acc = self._eval(tc)
        if self._psi_coef is not None:
            i, dt = self._segment(tc)
            c0, c1, c2, c3 = self._psi_coef[i].tolist()
            psi = ((c0 * dt + c1) * dt + c2) * dt + c3
            wpsi = (3.0 * c0 * dt + 2.0 * c1) * dt + c2
        else:
            vx, vy = float(vel[0]), float(vel[1])
            if inside and vx * vx + vy * vy >= self.min_speed * self.min_speed:
                psi, wpsi = self._psi(vx, vy, float(acc[0]), float(acc[1]))
            else:
                gamma = self._gamma_ends[0 if 2.0 * tc < t0 + tN else 1]
                psi, wpsi = self.psi_offset + self.heading_sign * gamma, 0.0
        if not inside:
            return _centroid(pos[0], pos[1], psi, 0.0, 0.0, 0.0)
        return _centroid(pos[0], pos[1], psi, vel[0], vel[1], wpsi)
