"""Obstacles on the ground and platform clearances (paper section 6.2.1, reading note §3).

The paper assumes obstacles "have a maximum height that does not interfere with the
robotic arms": only the platforms avoid them, the arms keep tracking the formation.
:class:`Environment` therefore splits its obstacles by ``arm_clearance_height``:

- *low* obstacles (``height < arm_clearance_height``) are the ones the platform must
  avoid; the laser rangefinder (:mod:`mobman.world.sensing`) sees only these and the other
  platforms;
- *tall* obstacles would interfere with the arms; the paper's avoidance does not handle
  them. They are kept (``Environment.tall_obstacles``) and counted by
  :meth:`Environment.clearances`, so that a simulation can report a collision, but they
  produce no repulsion.

Platforms are moving obstacles for each other: each is a disc of radius
:attr:`PlatformFootprint.radius` around its (x, y).

Everything here is planar (world X-Y plane), in [m] and [rad], pure numpy.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mobman.checks import finite, positive
from mobman.errors import ScenarioError, did_you_mean
from mobman.jit import jit

__all__ = [
    "BoxObstacle",
    "CylinderObstacle",
    "Environment",
    "Obstacle",
    "PlatformFootprint",
    "min_clearance",
    "obstacle_from_dict",
    "OBSTACLE_KINDS",
]


def _finite_float(value: Any, field_name: str) -> float:
    return finite(field_name, value)


def _positive_float(value: Any, field_name: str) -> float:
    return positive(field_name, value)


def _finite_vector(value: Any, length: int, field_name: str) -> tuple[float, ...]:
    if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)):
        raise ScenarioError(field_name, f"must be a list of {length} numbers, got {value!r}")
    items = list(value)
    if len(items) != length:
        raise ScenarioError(field_name, f"must have {length} entries, got {len(items)}")
    return tuple(_finite_float(v, f"{field_name}[{k}]") for k, v in enumerate(items))


@dataclass(frozen=True)
class CylinderObstacle:
    """Vertical cylinder standing on the ground.

    Attributes:
        center: (x, y) of the axis in the world frame [m].
        radius: radius [m], positive.
        height: height above the ground [m], positive.

    """

    center: tuple[float, float]
    radius: float
    height: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _finite_vector(self.center, 2, "center"))
        object.__setattr__(self, "radius", _positive_float(self.radius, "radius"))
        object.__setattr__(self, "height", _positive_float(self.height, "height"))

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form, inverse of :func:`obstacle_from_dict`."""
        return {
            "kind": "cylinder",
            "center": list(self.center),
            "radius": self.radius,
            "height": self.height,
        }


@dataclass(frozen=True)
class BoxObstacle:
    """Box standing on the ground, rotated by ``yaw`` about the vertical axis.

    Attributes:
        center: (x, y) of the box centre in the world frame [m].
        size: full extents (sx, sy, sz) along the box's own axes [m], positive;
            sz is the height.
        yaw: rotation of the box's x axis from the world X axis [rad], counter-clockwise.

    """

    center: tuple[float, float]
    size: tuple[float, float, float]
    yaw: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _finite_vector(self.center, 2, "center"))
        size = _finite_vector(self.size, 3, "size")
        for k, s in enumerate(size):
            if s <= 0.0:
                raise ScenarioError(f"size[{k}]", f"must be positive, got {s!r}")
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "yaw", _finite_float(self.yaw, "yaw"))

    @property
    def height(self) -> float:
        """Height of the box [m] (``size[2]``)."""
        return self.size[2]

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form, inverse of :func:`obstacle_from_dict`."""
        return {
            "kind": "box",
            "center": list(self.center),
            "size": list(self.size),
            "yaw": self.yaw,
        }


Obstacle = CylinderObstacle | BoxObstacle

_OBSTACLE_FIELDS: dict[str, tuple[type, tuple[str, ...], tuple[str, ...]]] = {
    # kind: (class, required keys, optional keys)
    "cylinder": (CylinderObstacle, ("center", "radius", "height"), ()),
    "box": (BoxObstacle, ("center", "size"), ("yaw",)),
}
OBSTACLE_KINDS: tuple[str, ...] = tuple(_OBSTACLE_FIELDS)


def obstacle_from_dict(data: Mapping[str, Any], field_name: str = "obstacle") -> Obstacle:
    """Build an obstacle from its plain-data form.

    Args:
        data: ``{"kind": "cylinder", "center": [x, y], "radius": r, "height": h}`` or
            ``{"kind": "box", "center": [x, y], "size": [sx, sy, sz], "yaw": rad}``
            (``yaw`` optional, default 0).
        field_name: dotted key of ``data`` in its scenario, used in error messages.

    Returns:
        The obstacle.

    Raises:
        ScenarioError: unknown kind (the message lists the valid ones), missing or
            unknown keys, non-finite or non-positive values.

    """
    if not isinstance(data, Mapping):
        raise ScenarioError(field_name, f"must be a table/dict, got {type(data).__name__}")
    kind = data.get("kind")
    if kind not in _OBSTACLE_FIELDS:
        raise ScenarioError(
            f"{field_name}.kind",
            f"unknown obstacle kind {kind!r}{did_you_mean(kind, OBSTACLE_KINDS)}; valid kinds: "
            f"{', '.join(OBSTACLE_KINDS)}",
        )
    cls, required, optional = _OBSTACLE_FIELDS[kind]
    missing = [key for key in required if key not in data]
    if missing:
        raise ScenarioError(f"{field_name}.{missing[0]}", f"missing (a {kind} needs {required})")
    unknown = sorted(set(data) - set(required) - set(optional) - {"kind"})
    if unknown:
        allowed = ", ".join(("kind",) + required + optional)
        raise ScenarioError(f"{field_name}.{unknown[0]}", f"unknown key; allowed: {allowed}")
    kwargs = {key: data[key] for key in required + optional if key in data}
    try:
        return cls(**kwargs)
    except ScenarioError as error:
        raise ScenarioError(f"{field_name}.{error.field}", error.problem) from None


@dataclass(frozen=True)
class PlatformFootprint:
    """Disc footprint of a mobile platform, centred on the platform's (x, y).

    Attributes:
        radius: radius of the disc [m], positive.

    """

    radius: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "radius", _positive_float(self.radius, "radius"))


@dataclass(frozen=True)
class _Shapes:
    """Obstacles packed in arrays for vectorised distance and ray computations."""

    circle_centers: np.ndarray  # (m, 2) [m]
    circle_radii: np.ndarray  # (m,) [m]
    box_centers: np.ndarray  # (k, 2) [m]
    box_half_sizes: np.ndarray  # (k, 2) [m]
    box_cos: np.ndarray  # (k,)
    box_sin: np.ndarray  # (k,)
    box_bounding_radii: np.ndarray  # (k,) half diagonal [m]

    @staticmethod
    def pack(obstacles: Sequence[Obstacle]) -> _Shapes:
        circles = [o for o in obstacles if isinstance(o, CylinderObstacle)]
        boxes = [o for o in obstacles if isinstance(o, BoxObstacle)]
        half = np.array([[b.size[0] / 2, b.size[1] / 2] for b in boxes]).reshape(-1, 2)
        yaw = np.array([b.yaw for b in boxes], dtype=float)
        arrays = [
            np.array([c.center for c in circles], dtype=float).reshape(-1, 2),
            np.array([c.radius for c in circles], dtype=float),
            np.array([b.center for b in boxes], dtype=float).reshape(-1, 2),
            half,
            np.cos(yaw),
            np.sin(yaw),
            np.hypot(half[:, 0], half[:, 1]),
        ]
        for array in arrays:
            array.setflags(write=False)
        return _Shapes(*arrays)

    def signed_distances(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of each point (n, 2) to the union of shapes -> (n,) [m]."""
        out = np.empty(points.shape[0])
        _signed_distances(points, *self.distance_arrays(), out)
        return out

    def distance_arrays(self) -> tuple[np.ndarray, ...]:
        """The arrays :func:`_signed_distances` takes, in its order."""
        return (self.circle_centers, self.circle_radii, self.box_centers, self.box_half_sizes,
                self.box_cos, self.box_sin)


@jit
def _signed_distances(points, cc, cr, bc, bh, bcos, bsin, out) -> None:
    """Signed distance of every point to the nearest circle or box (``inf``: no shape)."""
    for i in range(points.shape[0]):
        px, py = points[i, 0], points[i, 1]
        if math.isnan(px) or math.isnan(py):
            out[i] = np.nan
            continue
        best = np.inf
        for k in range(cr.shape[0]):
            best = min(best, math.hypot(px - cc[k, 0], py - cc[k, 1]) - cr[k])
        for k in range(bcos.shape[0]):
            dx, dy = px - bc[k, 0], py - bc[k, 1]
            # the point in the box frame (rotated by -yaw), folded into the first quadrant
            qx = abs(bcos[k] * dx + bsin[k] * dy) - bh[k, 0]
            qy = abs(-bsin[k] * dx + bcos[k] * dy) - bh[k, 1]
            outside = math.hypot(max(qx, 0.0), max(qy, 0.0))
            best = min(best, outside + min(max(qx, qy), 0.0))
        out[i] = best


@jit
def _clearances(points, radii, cc, cr, bc, bh, bcos, bsin, out) -> None:
    """Signed clearance of every platform disc to the shapes and to the other discs."""
    n = points.shape[0]
    for i in range(n):  # a NaN position makes every clearance NaN (it could be anywhere)
        if math.isnan(points[i, 0]) or math.isnan(points[i, 1]):
            out[:] = np.nan
            return
    _signed_distances(points, cc, cr, bc, bh, bcos, bsin, out)
    for i in range(n):
        out[i] -= radii[i]
    for i in range(n):  # every pair once
        for j in range(i + 1, n):
            d = math.hypot(points[i, 0] - points[j, 0], points[i, 1] - points[j, 1])
            gap = d - radii[i] - radii[j]
            out[i] = min(out[i], gap)
            out[j] = min(out[j], gap)


@jit
def _nearest_clearance(points, radii, cc, cr, bc, bh, bcos, bsin, out) -> float:
    """The smallest of :func:`_clearances`' values, the same bits, without every pair: the
    platforms swept in order of x, a pair farther apart in x than the best gap so far plus
    the two radii (with a relative slack far above the rounding) is not computed, nor any
    farther one. NaN when a position or radius is not finite (``_clearances`` then decides).
    """
    n = points.shape[0]
    r_max = 0.0
    for i in range(n):
        if not (math.isfinite(points[i, 0]) and math.isfinite(points[i, 1])
                and math.isfinite(radii[i])):
            return np.nan
        r_max = max(r_max, radii[i])
    _signed_distances(points, cc, cr, bc, bh, bcos, bsin, out)
    best = np.inf
    for i in range(n):
        best = min(best, out[i] - radii[i])
    if n <= 16:  # every pair: fewer instructions than sorting
        for i in range(n):
            for j in range(i + 1, n):
                d = math.hypot(points[i, 0] - points[j, 0], points[i, 1] - points[j, 1])
                gap = d - radii[i] - radii[j]
                if gap < best:
                    best = gap
        return best
    order = np.argsort(points[:, 0])
    for a in range(n):
        i = order[a]
        xi, ri = points[i, 0], radii[i]
        for b in range(a + 1, n):
            j = order[b]
            dx = points[j, 0] - xi  # >= 0, and growing with b
            if dx - ri - r_max > best + 1e-9 * (abs(best) + dx + ri + r_max):
                break  # this pair and every later one is farther apart than the best gap
            lo, hi = (i, j) if i < j else (j, i)  # the order _clearances subtracts in
            d = math.hypot(points[lo, 0] - points[hi, 0], points[lo, 1] - points[hi, 1])
            gap = d - radii[lo] - radii[hi]
            if gap < best:
                best = gap
    return best


@dataclass(frozen=True)
class Environment:
    """Static obstacles around a team of mobile manipulators.

    Attributes:
        obstacles: every obstacle, in the given order.
        arm_clearance_height: height [m] below which an obstacle cannot touch the arms;
            obstacles strictly lower than this are avoided by the platforms (paper
            section 6.2.1). Default ``inf``: every obstacle is low.

    """

    obstacles: tuple[Obstacle, ...] = ()
    arm_clearance_height: float = math.inf
    _low: _Shapes = field(init=False, repr=False, compare=False)
    _all: _Shapes = field(init=False, repr=False, compare=False)
    _all_arrays: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        obstacles = tuple(self.obstacles)
        for k, obstacle in enumerate(obstacles):
            if not isinstance(obstacle, (CylinderObstacle, BoxObstacle)):
                raise ScenarioError(
                    f"obstacles[{k}]",
                    f"must be a CylinderObstacle or BoxObstacle, got {type(obstacle).__name__}",
                )
        height = self.arm_clearance_height
        if isinstance(height, bool) or not isinstance(height, (int, float, np.floating)):
            raise ScenarioError("arm_clearance_height", f"must be a number, got {height!r}")
        if math.isnan(height) or height <= 0.0:
            raise ScenarioError("arm_clearance_height", f"must be positive, got {height!r}")
        object.__setattr__(self, "obstacles", obstacles)
        object.__setattr__(self, "arm_clearance_height", float(height))
        object.__setattr__(self, "_low", _Shapes.pack(self.avoided_obstacles()))
        object.__setattr__(self, "_all", _Shapes.pack(obstacles))
        object.__setattr__(self, "_all_arrays", self._all.distance_arrays())

    @property
    def avoided_shapes(self) -> _Shapes:
        """Low obstacles packed in read-only arrays (used by the laser's ray casting)."""
        return self._low

    def is_avoided(self, obstacle: Obstacle) -> bool:
        """Tell whether the platform must avoid ``obstacle`` (lower than the arm clearance)."""
        return obstacle.height < self.arm_clearance_height

    @property
    def avoided_flags(self) -> tuple[bool, ...]:
        """One flag per obstacle: True when the platforms avoid it."""
        return tuple(self.is_avoided(o) for o in self.obstacles)

    def avoided_obstacles(self) -> tuple[Obstacle, ...]:
        """Obstacles the platforms must avoid (and the laser sees)."""
        return tuple(o for o in self.obstacles if self.is_avoided(o))

    @property
    def tall_obstacles(self) -> tuple[Obstacle, ...]:
        """Obstacles at least as tall as the arm clearance (not handled by eq. 16-17)."""
        return tuple(o for o in self.obstacles if not self.is_avoided(o))

    def clearances(
        self,
        platform_xy: np.ndarray,
        radii: np.ndarray | float,
        *,
        only_avoided: bool = False,
    ) -> np.ndarray:
        """Minimal signed distance from each platform footprint to everything else.

        Args:
            platform_xy: (n, 2) platform positions in the world frame [m].
            radii: (n,) footprint radii [m] (or one radius for all).
            only_avoided: count only the obstacles the platforms avoid (default: all
                obstacles, tall ones included).

        Returns:
            (n,) distance [m] from each disc to the nearest obstacle or other platform;
            negative when they intersect (penetration depth), ``inf`` when there is
            nothing else.

        """
        points = np.ascontiguousarray(platform_xy, dtype=float).reshape(-1, 2)
        n = points.shape[0]
        try:
            radii_arr = np.ascontiguousarray(
                np.broadcast_to(np.asarray(radii, dtype=float), (n,)))
        except ValueError:
            raise ScenarioError(
                "radii", f"needs one radius or {n}, got shape {np.shape(radii)}"
            ) from None
        shapes = self._low if only_avoided else self._all
        result = np.empty(n)
        _clearances(points, radii_arr, *shapes.distance_arrays(), result)
        return result

    def nearest_clearance(self, platform_xy: np.ndarray, radii: np.ndarray) -> float:
        """Smallest of :meth:`clearances` (all obstacles) [m], ``inf`` if nothing to hit.

        The control loop's path (other inputs go through :meth:`clearances`): ``platform_xy``
        a C-contiguous (n, 2) float array, ``radii`` a float array (n,).
        """
        n = len(platform_xy)
        if not (type(platform_xy) is np.ndarray and platform_xy.dtype == np.float64
                and platform_xy.shape == (n, 2) and platform_xy.flags.c_contiguous
                and type(radii) is np.ndarray and radii.dtype == np.float64
                and radii.shape == (n,)):
            values = self.clearances(platform_xy, radii)  # converts and checks
            return float(values.min()) if values.size else math.inf
        if n == 0:
            return math.inf
        out = np.empty(n)
        best = _nearest_clearance(platform_xy, radii, *self._all_arrays, out)
        if best == best:
            return best
        _clearances(platform_xy, radii, *self._all_arrays, out)  # a non-finite input
        return float(out.min())

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form, inverse of :meth:`from_dict`."""
        data: dict[str, Any] = {"obstacles": [o.to_dict() for o in self.obstacles]}
        if math.isfinite(self.arm_clearance_height):
            data["arm_clearance_height"] = self.arm_clearance_height
        return data

    @staticmethod
    def from_dict(data: Mapping[str, Any], field_name: str = "environment") -> Environment:
        """Build from ``{"obstacles": [...], "arm_clearance_height": h}`` (both optional).

        Raises:
            ScenarioError: on any invalid entry, naming its dotted key.

        """
        if not isinstance(data, Mapping):
            raise ScenarioError(field_name, f"must be a table/dict, got {type(data).__name__}")
        unknown = sorted(set(data) - {"obstacles", "arm_clearance_height"})
        if unknown:
            raise ScenarioError(
                f"{field_name}.{unknown[0]}",
                "unknown key; allowed: obstacles, arm_clearance_height",
            )
        raw: Iterable[Any] = data.get("obstacles", ())
        if isinstance(raw, (str, bytes, Mapping)) or not isinstance(raw, Sequence):
            raise ScenarioError(f"{field_name}.obstacles", "must be a list of obstacles")
        obstacles = tuple(
            obstacle_from_dict(item, f"{field_name}.obstacles[{k}]") for k, item in enumerate(raw)
        )
        height = data.get("arm_clearance_height")
        height = (
            math.inf
            if height is None
            else _positive_float(height, f"{field_name}.arm_clearance_height")
        )
        return Environment(obstacles, arm_clearance_height=height)


def min_clearance(
    environment: Environment,
    platform_xy: np.ndarray,
    radii: np.ndarray | float,
    *,
    only_avoided: bool = False,
) -> float:
    """Smallest of :meth:`Environment.clearances` [m] (``inf`` if nothing to hit)."""
    values = environment.clearances(platform_xy, radii, only_avoided=only_avoided)
    return float(values.min()) if values.size else math.inf
