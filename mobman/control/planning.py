"""Off-line planning layer: desired centroid trajectory and desired shape (paper §3, §7).

A :class:`FormationPlan` combines a :class:`CentroidTrajectory` (the pose ``(x, y, psi)`` of
the prism's centroid and its rates) and a :class:`ShapeSchedule` (the 3n - 3 remaining
structure variables ``p, q, beta, z1, z2, z3, q2, beta2, z4, ...`` and their rates) into the
references ``r_d, r_d_dot`` of the formation controller (eq. 7). Conventions of r are those
of :mod:`mobman.control.formation`.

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
import inspect
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from mobman._annotations import resolved_fields
from mobman.checks import finite, finite_array, positive
from mobman.control.formation import structure_variable_names
from mobman.errors import ScenarioError, did_you_mean

#: Desired shape of the paper's first experiment (§7) [m, m, rad, m, m, m].
PAPER_SHAPE: dict[str, float] = {
    "p": 1.75,
    "q": 1.2,
    "beta": 1.4,
    "z1": 0.4,
    "z2": 0.3,
    "z3": 0.3,
}


@resolved_fields
class CentroidSample(NamedTuple):
    """Centroid pose and its rate.

    Attributes:
        pose: (x, y, psi) [m, m, rad], shape (3,).
        velocity: (x_dot, y_dot, psi_dot) [m/s, m/s, rad/s], shape (3,).

    """

    pose: np.ndarray
    velocity: np.ndarray


@resolved_fields
class ShapeSample(NamedTuple):
    """Shape entries of r (everything after x, y, psi) and their rates, shape (3n - 3,)."""

    values: np.ndarray
    rates: np.ndarray


@resolved_fields
class PlanSample(NamedTuple):
    """Desired structure variables r_d and rates r_d_dot, shape (3n,)."""

    r_d: np.ndarray
    r_d_dot: np.ndarray


# ---------------------------------------------------------------------------- validation
_finite = finite
_positive = positive
_array = finite_array


def _sign(field: str, value: Any) -> float:
    v = _finite(field, value)
    if v not in (1.0, -1.0):
        raise ScenarioError(field, f"must be +1 or -1, got {value!r}")
    return v


def _times(field: str, value: Any, minimum: int) -> np.ndarray:
    t = _array(field, value, (None,))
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


class _HeadingPsi:
    """Orientation psi either constant or from the heading of the velocity (module doc)."""

    def _init_psi(
        self,
        psi: float | None,
        psi_offset: float,
        heading_sign: float,
        min_speed: float,
        rest_heading: float,
    ) -> None:
        self.psi = None if psi is None else _finite("trajectory.psi", psi)
        self.psi_offset = _finite("trajectory.psi_offset", psi_offset)
        self.heading_sign = _sign("trajectory.heading_sign", heading_sign)
        self.min_speed = _positive("trajectory.min_speed", min_speed)
        self.rest_heading = _finite("trajectory.rest_heading", rest_heading)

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
        self.x_offset = _finite("trajectory.x_offset", x_offset)
        self.x_speed = _finite("trajectory.x_speed", x_speed)
        self.y_offset = _finite("trajectory.y_offset", y_offset)
        self.y_amplitude = _finite("trajectory.y_amplitude", y_amplitude)
        self.y_angular_frequency = _finite("trajectory.y_angular_frequency", y_angular_frequency)
        self._init_psi(None, psi_offset, heading_sign, min_speed, 0.0)

    def sample(self, t: float) -> CentroidSample:
        """Pose and velocity at time t [s]."""
        w, A = self.y_angular_frequency, self.y_amplitude
        c, s = math.cos(w * t), math.sin(w * t)
        vy = -A * w * s
        psi, wpsi = self._psi(self.x_speed, vy, 0.0, -A * w * w * c)
        return _centroid(
            self.x_offset + self.x_speed * t, self.y_offset + A * c, psi, self.x_speed, vy, wpsi
        )


class LineTrajectory(CentroidTrajectory, _HeadingPsi):
    """Straight line at constant velocity: ``(x, y) = start + velocity t``.

    Args:
        start: (x, y) at t = 0 [m].
        velocity: (x_dot, y_dot) [m/s].
        psi: constant orientation [rad]; None for the heading of the velocity (needs a
            non-zero velocity).
        psi_offset, heading_sign: heading-based psi (module doc).

    """

    def __init__(
        self,
        start: Sequence[float],
        velocity: Sequence[float],
        psi: float | None = None,
        psi_offset: float = math.pi / 2,
        heading_sign: float = -1.0,
    ) -> None:
        self.start = _array("trajectory.start", start, (2,))
        self.velocity = _array("trajectory.velocity", velocity, (2,))
        self._init_psi(psi, psi_offset, heading_sign, 1e-9, 0.0)
        if psi is None and not np.any(self.velocity):
            raise ScenarioError(
                "trajectory.velocity", "is zero, so the heading is undefined; give psi"
            )

    def sample(self, t: float) -> CentroidSample:
        """Pose and velocity at time t [s]."""
        vx, vy = self.velocity.tolist()
        psi, wpsi = self._psi(vx, vy, 0.0, 0.0)
        return _centroid(self.start[0] + vx * t, self.start[1] + vy * t, psi, vx, vy, wpsi)


class CircleTrajectory(CentroidTrajectory, _HeadingPsi):
    """Circle: ``(x, y) = center + radius (cos(phase + w t), sin(phase + w t))``.

    Args:
        center: (x, y) of the circle [m].
        radius: radius [m], positive.
        angular_speed: w [rad/s] (positive: counter-clockwise), non-zero for heading psi.
        phase: angle at t = 0 [rad].
        psi: constant orientation [rad]; None for the heading of the velocity.
        psi_offset, heading_sign: heading-based psi (module doc).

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
        self.center = _array("trajectory.center", center, (2,))
        self.radius = _positive("trajectory.radius", radius)
        self.angular_speed = _finite("trajectory.angular_speed", angular_speed)
        self.phase = _finite("trajectory.phase", phase)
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
        psi_offset, heading_sign: heading-based psi (module doc).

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
        self.center = _array("trajectory.center", center, (2,))
        self.size = _positive("trajectory.size", size)
        self.period = _positive("trajectory.period", period)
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
        psi_offset, heading_sign, min_speed: heading-based psi (module doc).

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

        t = _times("trajectory.times", times, 2)
        pts = _array("trajectory.points", points, (t.size, 2))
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
            values = np.unwrap(_array("trajectory.psi", psi, (t.size,)))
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


TRAJECTORY_KINDS: dict[str, Callable[..., CentroidTrajectory]] = {
    "paper": PaperTrajectory,
    "line": LineTrajectory,
    "circle": CircleTrajectory,
    "lemniscate": LemniscateTrajectory,
    "spline": WaypointSpline,
}


def make_trajectory(kind: str, **params: Any) -> CentroidTrajectory:
    """Build a centroid trajectory by name.

    Args:
        kind: one of ``TRAJECTORY_KINDS``: 'paper', 'line', 'circle', 'lemniscate', 'spline'.
        **params: keyword arguments of that class.

    Raises:
        ScenarioError: unknown kind (lists the valid ones), unknown or missing parameter
            (lists the accepted ones), invalid value.

    """
    if kind not in TRAJECTORY_KINDS:
        raise ScenarioError(
            "trajectory.kind", f"unknown kind {kind!r}{did_you_mean(kind, TRAJECTORY_KINDS)}; "
            f"valid: {', '.join(TRAJECTORY_KINDS)}"
        )
    cls = TRAJECTORY_KINDS[kind]
    sig = inspect.signature(cls)
    unknown = [k for k in params if k not in sig.parameters]
    if unknown:
        raise ScenarioError(
            "trajectory", f"unknown parameter {unknown[0]!r} of a {kind} trajectory"
            f"{did_you_mean(unknown[0], sig.parameters)}; accepted: "
            f"{', '.join(sig.parameters)}"
        )
    try:
        sig.bind(**params)
    except TypeError as exc:
        raise ScenarioError(
            "trajectory", f"{kind}: {exc}; accepted: {', '.join(sig.parameters)}"
        ) from None
    return cls(**params)


# ---------------------------------------------------------------------------- shape
def shape_names(n_robots: int) -> list[str]:
    """Names of the shape entries of an n-robot formation (r without x, y, psi)."""
    if isinstance(n_robots, bool) or not isinstance(n_robots, (int, np.integer)) or n_robots < 3:
        raise ScenarioError("shape.n_robots", f"must be an integer >= 3, got {n_robots!r}")
    return structure_variable_names(int(n_robots))[3:]


def shape_vector(n_robots: int, values: Mapping[str, float]) -> np.ndarray:
    """Shape vector (3n - 3,) from named values such as p, q, beta, z1, z2, z3, q2, beta2, z4.

    Raises:
        ScenarioError: a name is missing or unknown (lists the expected names).

    """
    names = shape_names(n_robots)
    unknown = sorted(set(values) - set(names))
    if unknown:
        raise ScenarioError(
            f"shape.{unknown[0]}", f"unknown shape variable; expected: {', '.join(names)}"
        )
    missing = [nm for nm in names if nm not in values]
    if missing:
        raise ScenarioError(f"shape.{missing[0]}", f"missing (need: {', '.join(names)})")
    return np.array([_finite(f"shape.{nm}", values[nm]) for nm in names])


def _check_shape_values(field: str, values: np.ndarray) -> None:
    names = shape_names(values.size // 3 + 1)
    for nm, v in zip(names, values.tolist(), strict=True):
        if not math.isfinite(v):
            raise ScenarioError(f"{field}.{nm}", f"must be finite, got {v!r}")
        if nm.startswith("beta"):
            if not 0.0 < v < math.pi:
                raise ScenarioError(f"{field}.{nm}", f"must lie in (0, pi) rad, got {v!r}")
        elif nm.startswith(("p", "q")) and v <= 0.0:
            raise ScenarioError(f"{field}.{nm}", f"must be a positive distance, got {v!r}")


def _shape_length(field: str, size: int) -> None:
    if size < 6 or size % 3 != 0:
        raise ScenarioError(field, f"needs 3n - 3 entries (n >= 3 robots), got {size}")


class ShapeSchedule(abc.ABC):
    """Desired shape (p, q, beta, z1, z2, z3, q2, beta2, z4, ...) as a function of time."""

    n_robots: int

    @abc.abstractmethod
    def sample(self, t: float) -> ShapeSample:
        """Shape entries and their rates at time t [s], shape (3n - 3,)."""


class ConstantShape(ShapeSchedule):
    """Constant desired shape.

    Args:
        values: shape entries (3n - 3,), order of :func:`shape_names`.

    """

    def __init__(self, values: Sequence[float] | np.ndarray) -> None:
        v = _array("shape.values", values, (None,))
        _shape_length("shape.values", v.size)
        _check_shape_values("shape", v)
        self.n_robots = v.size // 3 + 1
        self._values = v
        self._rates = np.zeros_like(v)

    @classmethod
    def from_names(cls, n_robots: int, **values: float) -> ConstantShape:
        """Build from named values, e.g. ``from_names(3, **PAPER_SHAPE)``."""
        return cls(shape_vector(n_robots, values))

    def sample(self, t: float) -> ShapeSample:
        """Shape entries and zero rates (copies)."""
        return ShapeSample(self._values.copy(), self._rates.copy())


class InterpolatedShape(ShapeSchedule):
    """Time-varying shape through keyframes, C2: quintic rest-to-rest blends between keys.

    Between ``times[i]`` and ``times[i+1]`` every entry follows
    ``v_i + (v_{i+1} - v_i) (10 tau^3 - 15 tau^4 + 6 tau^5)``; rates and accelerations vanish
    at the keys, values never overshoot (distances stay positive, angles in (0, pi)); the
    first / last key is held outside the time range.

    Args:
        times: strictly increasing key times [s], N >= 1.
        values: key shapes, shape (N, 3n - 3).

    """

    def __init__(self, times: Sequence[float], values: Sequence[Sequence[float]]) -> None:
        t = _times("shape.times", times, 1)
        v = _array("shape.values", values, (t.size, None))
        _shape_length("shape.values", v.shape[1])
        for i, row in enumerate(v):
            _check_shape_values(f"shape.values[{i}]", row)
        self.n_robots = v.shape[1] // 3 + 1
        self.times = t
        self.values = v
        self._knots = t.tolist()

    @classmethod
    def from_names(
        cls, n_robots: int, times: Sequence[float], keys: Sequence[Mapping[str, float]]
    ) -> InterpolatedShape:
        """Build from one mapping of named values per key time."""
        return cls(times, [shape_vector(n_robots, k) for k in keys])

    def sample(self, t: float) -> ShapeSample:
        """Shape entries and their rates at time t [s]."""
        k = self._knots
        if t <= k[0] or len(k) == 1:
            return ShapeSample(self.values[0].copy(), np.zeros(self.values.shape[1]))
        if t >= k[-1]:
            return ShapeSample(self.values[-1].copy(), np.zeros(self.values.shape[1]))
        i = bisect.bisect_right(k, t) - 1
        T = k[i + 1] - k[i]
        tau = (t - k[i]) / T
        blend = tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
        blend_dot = 30.0 * tau * tau * (1.0 - tau) * (1.0 - tau) / T
        d = self.values[i + 1] - self.values[i]
        return ShapeSample(self.values[i] + blend * d, blend_dot * d)


# ---------------------------------------------------------------------------- plan
class FormationPlan:
    """Desired formation r_d(t) = [centroid pose, shape] and its rate (paper §3).

    Args:
        centroid: desired centroid trajectory.
        shape: desired shape schedule.

    """

    def __init__(self, centroid: CentroidTrajectory, shape: ShapeSchedule) -> None:
        if not isinstance(centroid, CentroidTrajectory):
            raise ScenarioError("trajectory", f"must be a CentroidTrajectory, got {centroid!r}")
        if not isinstance(shape, ShapeSchedule):
            raise ScenarioError("shape", f"must be a ShapeSchedule, got {shape!r}")
        self.centroid = centroid
        self.shape = shape
        self.n_robots = shape.n_robots

    def sample(self, t: float) -> PlanSample:
        """r_d and r_d_dot at time t [s], shape (3n,)."""
        c = self.centroid.sample(t)
        s = self.shape.sample(t)
        return PlanSample(np.concatenate((c.pose, s.values)), np.concatenate((c.velocity, s.rates)))


def paper_plan() -> FormationPlan:
    """Return the desired formation of the paper's first experiment (§7): 3 robots."""
    return FormationPlan(PaperTrajectory(), ConstantShape.from_names(3, **PAPER_SHAPE))
