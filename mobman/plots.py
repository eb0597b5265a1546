"""Figures of a run: the paper's stroboscopic view and error-versus-time curves (section 7).

``plot_run`` reads a run directory (``timeseries.npz`` and, if present, ``scene.json``) and
writes the paper's figures as PNG files:

- ``stroboscopic.png``: Fig. 6 / Fig. 10, an X-Y-Z view of the desired (pink) and actual
  (yellow) upper side of every prism at a few instants, orange where both coincide, with
  the platforms' paths and the obstacles;
- ``pose_errors.png`` (Fig. 7 / 11), ``shape_errors.png`` (Fig. 8 / 12), ``heights.png``
  (Fig. 9): the formation errors ``r_tilde = r_desired - r`` (eq. 13);
- ``prism{j}_errors.png`` for every further prism ``j >= 1`` when ``n > 3`` (Figs. 13-14);
- ``velocity_errors.png``: ``v_tilde = v_c - v`` of every robot (section 6.3);
- ``parameters.png``: the adaptive estimates ``chi_hat`` (update law, eq. 25);
- ``clearance.png`` when the run recorded ``min_clearance``.

The lower-level functions take arrays and a Matplotlib ``Axes``, so other code can draw
the same figures without files. Figures are built with ``matplotlib.figure.Figure`` and
rendered by the Agg canvas: no pyplot, no display, no global backend state.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from mobman.errors import MobmanError

__all__ = [
    "ACTUAL_COLOR",
    "COINCIDE_COLOR",
    "COINCIDE_TOLERANCE_M",
    "DESIRED_COLOR",
    "FIGURE_SIZES_IN",
    "Obstacle",
    "RobotSeries",
    "RunData",
    "RunDataError",
    "Snapshots",
    "default_prisms",
    "load_obstacles",
    "load_run",
    "plot_error_curves",
    "plot_parameter_estimates",
    "plot_run",
    "plot_stroboscopic",
    "prism_variable_names",
    "triangle_pose",
    "triangles_coincide",
]

DESIRED_COLOR = "#ff69b4"
"""Desired upper side of a prism: pink (paper, Fig. 6)."""
ACTUAL_COLOR = "#ffd700"
"""Actual upper side (end-effectors): yellow."""
COINCIDE_COLOR = "#ff8c00"
"""Desired and actual coincide within :data:`COINCIDE_TOLERANCE_M`: orange."""
COINCIDE_TOLERANCE_M = 0.02
"""Largest per-vertex distance [m] at which desired and actual triangles count as equal."""

ROBOT_COLORS = ("tab:blue", "tab:green", "tab:purple", "tab:cyan", "tab:brown", "tab:gray",
                "navy", "darkgreen", "indigo", "teal")
"""Path colours; pink, yellow and orange hues are left to the triangles."""
OBSTACLE_COLOR = "0.45"
TRANSIENT_COLOR = "0.85"

FIGURE_SIZES_IN: dict[str, tuple[float, float]] = {
    "stroboscopic": (9.0, 7.0),
    "pose_errors": (8.0, 5.5),
    "shape_errors": (8.0, 5.5),
    "heights": (8.0, 3.5),
    "prism": (11.0, 5.5),
    "velocity_errors": (8.0, 2.4),  # per robot row
    "parameters": (8.0, 2.4),  # per robot row
    "clearance": (8.0, 3.0),
}
"""Figure sizes [in] (width, height); rows of per-robot figures are stacked."""

_MAX_PATH_POINTS = 2000
_ANGLE_NAMES = ("psi", "beta")


class RunDataError(MobmanError):
    """A run file (``timeseries.npz`` or ``scene.json``) is missing, unreadable or malformed.

    Attributes:
        path: the offending file.
        key: the key (array name or dotted JSON field) at fault.
        problem: what is wrong, in words.

    """

    def __init__(self, path: str | Path, key: str, problem: str) -> None:
        self.path = str(path)
        self.key = key
        self.problem = problem
        super().__init__(f"{self.path}: [{key}] {problem}")


@dataclass(frozen=True)
class Obstacle:
    """An obstacle standing on the ground (z = 0).

    Attributes:
        kind: ``"cylinder"`` or ``"box"``.
        center_xy: centre of the footprint [m], shape (2,).
        height_m: height [m].
        radius_m: cylinder radius [m] (0 for a box).
        size_xy_m: box side lengths along its own axes [m], shape (2,) (zeros for a cylinder).
        yaw_rad: box rotation about the world Z axis [rad].

    """

    kind: str
    center_xy: np.ndarray
    height_m: float
    radius_m: float = 0.0
    size_xy_m: np.ndarray | None = None
    yaw_rad: float = 0.0


@dataclass(frozen=True)
class RobotSeries:
    """Recorded signals of one robot; every array has N rows (one per sample).

    Attributes:
        name: robot name.
        q: configurations, (N, nq); ``q[:, 0:3]`` are platform x [m], y [m], yaw [rad].
        v: mobility velocities, (N, nv).
        v_c: kinematic command (eq. 13), (N, nv).
        v_ref: reference velocities sent to the servos (eq. 20), (N, nv).
        chi_hat: parameter estimates (eq. 25), (N, l).

    """

    name: str
    q: np.ndarray
    v: np.ndarray
    v_c: np.ndarray
    v_ref: np.ndarray
    chi_hat: np.ndarray


@dataclass(frozen=True)
class RunData:
    """A run's time series, as read by :func:`load_run`.

    Attributes:
        t: sample times [s], (N,).
        variable_names: names of the 3n structure variables.
        r: structure variables, (N, 3n); angles [rad], the rest [m].
        r_desired: desired structure variables, (N, 3n).
        r_tilde: ``r_desired - r`` with wrapped angles, (N, 3n).
        h: end-effector positions [m], (N, n, 3).
        h_desired: desired end-effector positions [m], (N, n, 3).
        robots: per-robot signals, n entries.
        min_clearance: smallest platform-obstacle distance [m], (N,), or None.
        transient_s: duration of the initial transient [s], or None.
        obstacles: obstacles of the scene (empty without ``scene.json``).

    """

    t: np.ndarray
    variable_names: tuple[str, ...]
    r: np.ndarray
    r_desired: np.ndarray
    r_tilde: np.ndarray
    h: np.ndarray
    h_desired: np.ndarray
    robots: tuple[RobotSeries, ...]
    min_clearance: np.ndarray | None = None
    transient_s: float | None = None
    obstacles: tuple[Obstacle, ...] = ()

    @property
    def n_robots(self) -> int:
        """Number of robots n."""
        return len(self.robots)

    def columns(self, names: Sequence[str]) -> list[int]:
        """Column indices of the named structure variables in ``r``."""
        index = {name: i for i, name in enumerate(self.variable_names)}
        missing = [name for name in names if name not in index]
        if missing:
            raise MobmanError(
                f"no structure variable named {missing}; available: {list(self.variable_names)}"
            )
        return [index[name] for name in names]

    @property
    def platform_xy(self) -> np.ndarray:
        """Platform positions [m], (N, n, 2)."""
        return np.stack([robot.q[:, 0:2] for robot in self.robots], axis=1)


class Snapshots(NamedTuple):
    """What :func:`plot_stroboscopic` drew.

    Attributes:
        indices: sample indices of the snapshots, (n_snapshots,).
        coincide: per snapshot and prism, whether desired and actual coincide (orange).

    """

    indices: np.ndarray
    coincide: np.ndarray


# --------------------------------------------------------------------------- loading


def _npz_array(data: Any, key: str, path: Path) -> np.ndarray:
    if key not in data.files:
        raise RunDataError(path, key, "missing key")
    try:
        return np.asarray(data[key])
    except ValueError as exc:  # object arrays need pickle, which is refused
        raise RunDataError(path, key, f"unreadable array ({exc})") from exc


def _float_array(data: Any, key: str, path: Path, shape: tuple[int | None, ...]) -> np.ndarray:
    array = _npz_array(data, key, path)
    if array.dtype.kind not in "biuf":
        raise RunDataError(path, key, f"expected a numeric array, got dtype {array.dtype}")
    if array.ndim != len(shape) or any(
        want is not None and got != want for got, want in zip(array.shape, shape, strict=True)
    ):
        want_text = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise RunDataError(path, key, f"expected shape {want_text}, got {array.shape}")
    return array.astype(float, copy=False)


def _string_array(data: Any, key: str, path: Path, length: int | None) -> tuple[str, ...]:
    array = _npz_array(data, key, path)
    if array.ndim != 1 or array.dtype.kind not in "US":
        raise RunDataError(path, key, f"expected a 1-D string array, got {array.dtype} "
                                      f"of shape {array.shape}")
    if length is not None and array.shape[0] != length:
        raise RunDataError(path, key, f"expected {length} names, got {array.shape[0]}")
    return tuple(str(s.decode() if isinstance(s, bytes) else s) for s in array)


def load_run(run_dir: str | Path) -> RunData:
    """Read ``timeseries.npz`` (and ``scene.json`` if present) of a run directory.

    Args:
        run_dir: directory holding ``timeseries.npz``.

    Returns:
        The validated time series.

    Raises:
        RunDataError: a file is missing or unreadable, or a key is missing or malformed;
            the message names the file and the key.

    """
    run_dir = Path(run_dir)
    path = run_dir / "timeseries.npz"
    if not path.is_file():
        raise RunDataError(path, "timeseries.npz", "file not found")
    try:
        npz = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise RunDataError(path, "timeseries.npz", f"not a readable .npz file ({exc})") from exc
    with npz as data:
        t = _float_array(data, "t", path, (None,))
        n_samples = t.shape[0]
        if n_samples < 1:
            raise RunDataError(path, "t", "no samples")
        robot_names = _string_array(data, "robot_names", path, None)
        n = len(robot_names)
        if n < 3:
            raise RunDataError(path, "robot_names", f"need at least 3 robots, got {n}")
        variable_names = _string_array(data, "variable_names", path, 3 * n)
        r = _float_array(data, "r", path, (n_samples, 3 * n))
        r_desired = _float_array(data, "r_desired", path, (n_samples, 3 * n))
        r_tilde = _float_array(data, "r_tilde", path, (n_samples, 3 * n))
        h = _float_array(data, "h", path, (n_samples, n, 3))
        h_desired = _float_array(data, "h_desired", path, (n_samples, n, 3))
        robots = []
        for i, name in enumerate(robot_names):
            q = _float_array(data, f"robot{i}_q", path, (n_samples, None))
            if q.shape[1] < 3:
                raise RunDataError(path, f"robot{i}_q", "needs at least the 3 platform "
                                                        f"coordinates, got {q.shape[1]} columns")
            v = _float_array(data, f"robot{i}_v", path, (n_samples, None))
            nv = v.shape[1]
            v_c = _float_array(data, f"robot{i}_v_c", path, (n_samples, nv))
            v_ref = _float_array(data, f"robot{i}_v_ref", path, (n_samples, nv))
            chi_hat = _float_array(data, f"robot{i}_chi_hat", path, (n_samples, None))
            robots.append(RobotSeries(name, q, v, v_c, v_ref, chi_hat))
        min_clearance = None
        if "min_clearance" in data.files:
            min_clearance = _float_array(data, "min_clearance", path, (n_samples,))
        transient_s = None
        if "transient_s" in data.files:
            value = _float_array(data, "transient_s", path, ())
            transient_s = float(value)
            if not math.isfinite(transient_s) or transient_s < 0.0:
                raise RunDataError(path, "transient_s", f"must be finite and >= 0, "
                                                        f"got {transient_s}")
    scene = run_dir / "scene.json"
    obstacles = load_obstacles(scene) if scene.is_file() else ()
    return RunData(t, variable_names, r, r_desired, r_tilde, h, h_desired, tuple(robots),
                   min_clearance, transient_s, obstacles)


def _positive(value: Any, path: Path, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise RunDataError(path, key, f"expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise RunDataError(path, key, f"must be finite and > 0, got {value}")
    return value


def _vector(value: Any, length: int, path: Path, key: str) -> np.ndarray:
    if not isinstance(value, list) or len(value) != length or not all(
        isinstance(x, int | float) and not isinstance(x, bool) for x in value
    ):
        raise RunDataError(path, key, f"expected a list of {length} numbers, got {value!r}")
    array = np.array(value, dtype=float)
    if not np.all(np.isfinite(array)):
        raise RunDataError(path, key, f"must be finite, got {value!r}")
    return array


def load_obstacles(path: str | Path) -> tuple[Obstacle, ...]:
    """Read the obstacles of a ``scene.json`` file.

    The file holds ``{"obstacles": [{"kind": "cylinder", "center": [x, y], "radius": r,
    "height": h}, {"kind": "box", "center": [x, y], "size": [sx, sy, sz], "yaw": rad}]}``
    (lengths in [m]; ``yaw`` optional, default 0; a missing ``obstacles`` key means none).

    Raises:
        RunDataError: the file is unreadable or an entry is malformed (names the field).

    """
    path = Path(path)
    try:
        scene = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RunDataError(path, "scene.json", f"not a readable JSON file ({exc})") from exc
    if not isinstance(scene, dict):
        raise RunDataError(path, "scene.json", "expected a JSON object at the top level")
    entries = scene.get("obstacles", [])
    if not isinstance(entries, list):
        raise RunDataError(path, "obstacles", "expected a list")
    obstacles = []
    for k, entry in enumerate(entries):
        key = f"obstacles[{k}]"
        if not isinstance(entry, dict):
            raise RunDataError(path, key, "expected an object")
        kind = entry.get("kind")
        if "center" not in entry:
            raise RunDataError(path, f"{key}.center", "missing key")
        center = _vector(entry["center"], 2, path, f"{key}.center")
        if kind == "cylinder":
            for field in ("radius", "height"):
                if field not in entry:
                    raise RunDataError(path, f"{key}.{field}", "missing key")
            obstacles.append(Obstacle(
                "cylinder", center,
                height_m=_positive(entry["height"], path, f"{key}.height"),
                radius_m=_positive(entry["radius"], path, f"{key}.radius"),
                size_xy_m=np.zeros(2)))
        elif kind == "box":
            if "size" not in entry:
                raise RunDataError(path, f"{key}.size", "missing key")
            size = _vector(entry["size"], 3, path, f"{key}.size")
            if np.any(size <= 0.0):
                raise RunDataError(path, f"{key}.size", f"must be > 0, got {entry['size']!r}")
            yaw = entry.get("yaw", 0.0)
            if isinstance(yaw, bool) or not isinstance(yaw, int | float) or not math.isfinite(
                    yaw):
                raise RunDataError(path, f"{key}.yaw", f"expected a finite number, got {yaw!r}")
            obstacles.append(Obstacle("box", center, height_m=float(size[2]),
                                      size_xy_m=size[:2].copy(), yaw_rad=float(yaw)))
        else:
            raise RunDataError(path, f"{key}.kind",
                               f"expected 'cylinder' or 'box', got {kind!r}")
    return tuple(obstacles)


# --------------------------------------------------------------------------- geometry


def default_prisms(n_robots: int) -> list[tuple[int, int, int]]:
    """Robot index triples (0-based) of the prisms of an n-robot formation (section 5).

    Prism 0 is robots (0, 1, 2); prism j >= 1 is robots (j, j + 1, j + 2).
    """
    if n_robots < 3:
        raise MobmanError(f"a formation needs at least 3 robots, got {n_robots}")
    return [(j, j + 1, j + 2) for j in range(n_robots - 2)]


def prism_variable_names(j: int) -> list[str]:
    """Names of the structure variables a prism adds to ``r``.

    Prism 0 (the leader) owns the nine variables of section 4; prism j >= 1 adds robot
    R_{j+3} (1-based) with ``q{j+1}``, ``beta{j+1}`` and ``z{j+3}``.
    """
    if j < 0:
        raise MobmanError(f"prism index must be >= 0, got {j}")
    if j == 0:
        return ["x", "y", "psi", "p", "q", "beta", "z1", "z2", "z3"]
    return [f"q{j + 1}", f"beta{j + 1}", f"z{j + 3}"]


def triangle_pose(h_triangle: np.ndarray) -> np.ndarray:
    """Planar pose of a triangle (h_a, h_b, h_c): centroid and orientation (section 4).

    ``psi = atan2(x_a - x_F, y_a - y_F)`` is measured from the world +Y axis toward +X.

    Args:
        h_triangle: vertex positions [m], (N, 3, 3) (or (N, 3, 2)).

    Returns:
        (N, 3) array of x_F [m], y_F [m], psi_F [rad].

    """
    centroid = h_triangle[:, :, 0:2].mean(axis=1)
    d = h_triangle[:, 0, 0:2] - centroid
    return np.column_stack([centroid, np.arctan2(d[:, 0], d[:, 1])])


def _wrap(angle_rad: np.ndarray) -> np.ndarray:
    return (angle_rad + np.pi) % (2.0 * np.pi) - np.pi


def triangles_coincide(h_triangle: np.ndarray, h_triangle_desired: np.ndarray,
                       tolerance_m: float = COINCIDE_TOLERANCE_M) -> np.ndarray:
    """Whether every vertex of the actual triangle is within ``tolerance_m`` of the desired.

    Args:
        h_triangle: actual vertices [m], (..., 3, 3).
        h_triangle_desired: desired vertices [m], same shape.
        tolerance_m: largest per-vertex Euclidean distance [m].

    Returns:
        Boolean array of shape ``h_triangle.shape[:-2]``; non-finite vertices never coincide.

    """
    distance = np.linalg.norm(np.asarray(h_triangle) - np.asarray(h_triangle_desired), axis=-1)
    with np.errstate(invalid="ignore"):
        return np.all(distance <= tolerance_m, axis=-1)


# --------------------------------------------------------------------------- drawing


def _cylinder_faces(obstacle: Obstacle, n_sides: int = 24) -> list[np.ndarray]:
    angles = np.linspace(0.0, 2.0 * np.pi, n_sides + 1)
    ring = obstacle.center_xy + obstacle.radius_m * np.column_stack([np.cos(angles),
                                                                     np.sin(angles)])
    height = obstacle.height_m
    faces = [np.array([[*ring[k], 0.0], [*ring[k + 1], 0.0], [*ring[k + 1], height],
                       [*ring[k], height]]) for k in range(n_sides)]
    faces.append(np.column_stack([ring, np.full(len(ring), height)]))
    return faces


def _box_faces(obstacle: Obstacle) -> list[np.ndarray]:
    sx, sy = 0.5 * np.asarray(obstacle.size_xy_m)
    c, s = math.cos(obstacle.yaw_rad), math.sin(obstacle.yaw_rad)
    local = np.array([[-sx, -sy], [sx, -sy], [sx, sy], [-sx, sy]])
    xy = obstacle.center_xy + local @ np.array([[c, s], [-s, c]])
    bottom = np.column_stack([xy, np.zeros(4)])
    top = np.column_stack([xy, np.full(4, obstacle.height_m)])
    faces = [bottom, top]
    for k in range(4):
        m = (k + 1) % 4
        faces.append(np.array([bottom[k], bottom[m], top[m], top[k]]))
    return faces


def _obstacle_faces(obstacle: Obstacle) -> list[np.ndarray]:
    if obstacle.kind == "cylinder":
        return _cylinder_faces(obstacle)
    if obstacle.kind == "box":
        return _box_faces(obstacle)
    raise MobmanError(f"unknown obstacle kind {obstacle.kind!r}; expected 'cylinder' or 'box'")


def _obstacle_xy_extent(obstacle: Obstacle) -> np.ndarray:
    if obstacle.kind == "cylinder":
        radius = obstacle.radius_m
    else:
        radius = 0.5 * float(np.hypot(*obstacle.size_xy_m))
    return np.array([obstacle.center_xy - radius, obstacle.center_xy + radius])


def _snapshot_indices(t: np.ndarray, n_snapshots: int) -> np.ndarray:
    if n_snapshots < 1:
        raise MobmanError(f"n_snapshots must be >= 1, got {n_snapshots}")
    n_samples = len(t)
    return np.unique(np.round(np.linspace(0, n_samples - 1, n_snapshots)).astype(int))


def plot_stroboscopic(
    ax: Axes,
    t: np.ndarray,
    h: np.ndarray,
    h_desired: np.ndarray,
    platform_xy: np.ndarray,
    n_snapshots: int = 8,
    prisms: Sequence[Sequence[int]] | None = None,
    obstacles: Sequence[Obstacle] = (),
    tolerance_m: float = COINCIDE_TOLERANCE_M,
    robot_names: Sequence[str] | None = None,
) -> Snapshots:
    """Draw the stroboscopic X-Y-Z view of Fig. 6 / Fig. 10 on a 3-D axes.

    At ``n_snapshots`` evenly spaced instants the upper side of every prism is drawn:
    desired pink, actual yellow, a single orange triangle where every vertex of the actual
    one is within ``tolerance_m`` of the desired one. The platforms' paths run on the
    ground, the end-effectors' paths above them, and a thin mast joins each platform to its
    end-effector at each snapshot.

    Args:
        ax: a 3-D axes (``fig.add_subplot(projection="3d")``).
        t: sample times [s], (N,).
        h: end-effector positions [m], (N, n, 3).
        h_desired: desired end-effector positions [m], (N, n, 3).
        platform_xy: platform positions [m], (N, n, 2).
        n_snapshots: number of instants drawn (evenly spaced, first and last included).
        prisms: robot index triples; default :func:`default_prisms`.
        obstacles: obstacles drawn as grey solids.
        tolerance_m: per-vertex tolerance [m] for the orange "coincide" colour.
        robot_names: legend names of the robots' paths.

    Returns:
        The snapshot indices and, per snapshot and prism, whether it was drawn orange.

    """
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    t = np.asarray(t, dtype=float)
    h = np.asarray(h, dtype=float)
    h_desired = np.asarray(h_desired, dtype=float)
    platform_xy = np.asarray(platform_xy, dtype=float)
    n_samples, n = h.shape[0], h.shape[1]
    if h.shape != (len(t), n, 3) or h_desired.shape != h.shape:
        raise MobmanError(f"h and h_desired must be (N, n, 3) with N = len(t) = {len(t)}, "
                          f"got {h.shape} and {h_desired.shape}")
    if platform_xy.shape != (n_samples, n, 2):
        raise MobmanError(f"platform_xy must be {(n_samples, n, 2)}, got {platform_xy.shape}")
    prisms = default_prisms(n) if prisms is None else [tuple(p) for p in prisms]
    for prism in prisms:
        if len(prism) != 3 or not all(0 <= i < n for i in prism):
            raise MobmanError(f"a prism is 3 robot indices in [0, {n}), got {prism}")
    names = list(robot_names) if robot_names is not None else [f"R{i + 1}" for i in range(n)]

    stride = max(1, n_samples // _MAX_PATH_POINTS)
    for i in range(n):
        color = ROBOT_COLORS[i % len(ROBOT_COLORS)]
        xy = platform_xy[::stride, i]
        ax.plot(xy[:, 0], xy[:, 1], np.zeros(len(xy)), color=color, lw=1.2)
        ee = h[::stride, i]
        ax.plot(ee[:, 0], ee[:, 1], ee[:, 2], color=color, lw=0.7, ls="--")

    for obstacle in obstacles:
        # one collection per vertex count: matplotlib pads a ragged list of faces with
        # uninitialised memory, which its autoscaling then reads (3.11: random inf limits)
        faces = _obstacle_faces(obstacle)
        for n_verts in sorted({len(f) for f in faces}):
            same = np.array([f for f in faces if len(f) == n_verts])
            ax.add_collection3d(Poly3DCollection(same, facecolor=OBSTACLE_COLOR,
                                                 edgecolor="0.3", linewidth=0.3, alpha=0.5))

    indices = _snapshot_indices(t, n_snapshots)
    coincide = np.zeros((len(indices), len(prisms)), dtype=bool)
    for s, k in enumerate(indices):
        for i in range(n):
            if np.all(np.isfinite(h[k, i])) and np.all(np.isfinite(platform_xy[k, i])):
                color = ROBOT_COLORS[i % len(ROBOT_COLORS)]
                ax.plot([platform_xy[k, i, 0], h[k, i, 0]], [platform_xy[k, i, 1], h[k, i, 1]],
                        [0.0, h[k, i, 2]], color=color, lw=0.8)
                ax.scatter([platform_xy[k, i, 0]], [platform_xy[k, i, 1]], [0.0], color=color,
                           s=8, depthshade=False)
        for p, prism in enumerate(prisms):
            actual, desired = h[k, list(prism)], h_desired[k, list(prism)]
            coincide[s, p] = bool(triangles_coincide(actual, desired, tolerance_m))
            if coincide[s, p]:
                layers = [(actual, COINCIDE_COLOR, 0.9)]
            else:
                layers = [(desired, DESIRED_COLOR, 0.75), (actual, ACTUAL_COLOR, 0.75)]
            for vertices, color, alpha in layers:
                if np.all(np.isfinite(vertices)):
                    ax.add_collection3d(Poly3DCollection(
                        [vertices], facecolor=color, edgecolor=color, linewidth=1.2,
                        alpha=alpha))
        top = h_desired[k, prisms[0][0]]
        if np.all(np.isfinite(top)):
            ax.text(top[0], top[1], top[2] + 0.05, f"{t[k]:.0f} s", fontsize=6, color="0.25")

    _set_3d_limits(ax, h, h_desired, platform_xy, obstacles)
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    ax.set_zlabel("Z [m]")
    handles = [Patch(facecolor=DESIRED_COLOR, label="desired structure"),
               Patch(facecolor=ACTUAL_COLOR, label="actual structure"),
               Patch(facecolor=COINCIDE_COLOR,
                     label=f"desired = actual (within {100 * tolerance_m:.0f} cm)")]
    handles += [Line2D([], [], color=ROBOT_COLORS[i % len(ROBOT_COLORS)], label=f"{names[i]} "
                       "platform") for i in range(n)]
    handles.append(Line2D([], [], color="0.3", ls="--", lw=0.7, label="end-effector paths"))
    if len(obstacles):
        handles.append(Patch(facecolor=OBSTACLE_COLOR, alpha=0.5, label="obstacles"))
    ax.legend(handles=handles, loc="upper left", fontsize=7, framealpha=0.85)
    return Snapshots(indices, coincide)


def _set_3d_limits(ax: Any, h: np.ndarray, h_desired: np.ndarray, platform_xy: np.ndarray,
                   obstacles: Sequence[Obstacle]) -> None:
    xy = [h[..., 0:2].reshape(-1, 2), h_desired[..., 0:2].reshape(-1, 2),
          platform_xy.reshape(-1, 2)]
    xy += [_obstacle_xy_extent(o) for o in obstacles]
    points = np.concatenate(xy)
    points = points[np.all(np.isfinite(points), axis=1)]
    if len(points) == 0:
        points = np.zeros((1, 2))
    low, high = points.min(axis=0), points.max(axis=0)
    z = np.concatenate([h[..., 2].ravel(), h_desired[..., 2].ravel(),
                        [o.height_m for o in obstacles]])
    z = z[np.isfinite(z)]
    z_top = max(float(z.max()) if len(z) else 0.0, 0.1) * 1.15
    span = np.maximum(high - low, 0.5)
    margin = 0.05 * span.max()
    center = 0.5 * (low + high)
    ax.set_xlim(center[0] - 0.5 * span[0] - margin, center[0] + 0.5 * span[0] + margin)
    ax.set_ylim(center[1] - 0.5 * span[1] - margin, center[1] + 0.5 * span[1] + margin)
    ax.set_zlim(0.0, z_top)
    dx, dy = span + 2 * margin
    ax.set_box_aspect((dx, dy, max(z_top, 0.3 * max(dx, dy))))


def plot_error_curves(
    ax: Axes,
    t: np.ndarray,
    values: np.ndarray,
    labels: Sequence[str],
    ylabel: str,
    transient_s: float | None = None,
    title: str | None = None,
) -> None:
    """Draw error-versus-time curves (Figs. 7-9, 11-14) with a zero line.

    Args:
        ax: a 2-D axes.
        t: sample times [s], (N,).
        values: (N, k) curves, one per label.
        labels: legend labels (Matplotlib mathtext allowed).
        ylabel: y-axis label, with units.
        transient_s: if given, the interval [t0, t0 + transient_s] is shaded.
        title: axes title.

    """
    t = np.asarray(t, dtype=float)
    values = np.asarray(values, dtype=float).reshape(len(t), -1)
    if values.shape[1] != len(labels):
        raise MobmanError(f"{values.shape[1]} curves but {len(labels)} labels")
    if transient_s is not None and transient_s > 0.0 and len(t):
        ax.axvspan(t[0], t[0] + transient_s, color=TRANSIENT_COLOR, alpha=0.6, lw=0,
                   label="transient")
    ax.axhline(0.0, color="0.5", lw=0.6)
    for k, label in enumerate(labels):
        ax.plot(t, values[:, k], lw=1.2, label=label)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    if len(t) > 1 and t[-1] > t[0]:
        ax.set_xlim(t[0], t[-1])
    ax.grid(True, lw=0.4, alpha=0.6)
    if title:
        ax.set_title(title, fontsize=10)
    if len(labels) <= 12:
        ax.legend(loc="upper right", fontsize=9, ncol=min(len(labels) + 1, 4))


def plot_parameter_estimates(
    ax: Axes,
    t: np.ndarray,
    chi_hat: np.ndarray,
    title: str | None = None,
    transient_s: float | None = None,
) -> None:
    """Draw the adaptive parameter estimates chi_hat(t) of one robot (eq. 25).

    The estimates mix masses, first moments, inertias and servo parameters of very
    different magnitudes, so the y axis is symmetric-logarithmic.

    Args:
        ax: a 2-D axes.
        t: sample times [s], (N,).
        chi_hat: estimates, (N, l) in their SI units.
        title: axes title.
        transient_s: if given, the initial transient is shaded.

    """
    t = np.asarray(t, dtype=float)
    chi_hat = np.asarray(chi_hat, dtype=float).reshape(len(t), -1)
    n_params = chi_hat.shape[1]
    if transient_s is not None and transient_s > 0.0 and len(t):
        ax.axvspan(t[0], t[0] + transient_s, color=TRANSIENT_COLOR, alpha=0.6, lw=0)
    if n_params == 0:
        ax.text(0.5, 0.5, "no adapted parameters", transform=ax.transAxes, ha="center")
    else:
        lw = 1.2 if n_params <= 10 else 0.6
        for k in range(n_params):
            label = rf"$\hat\chi_{{{k}}}$" if n_params <= 10 else None
            ax.plot(t, chi_hat[:, k], lw=lw, label=label)
        finite = np.abs(chi_hat[np.isfinite(chi_hat)])
        largest = float(finite.max()) if finite.size else 0.0
        if largest > 0.0:
            ax.set_yscale("symlog", linthresh=max(1e-3 * largest, 1e-12))
        if n_params <= 10:
            ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8,
                      ncol=1 + n_params // 6)
        else:
            ax.text(0.99, 0.02, f"{n_params} parameters", transform=ax.transAxes, ha="right",
                    va="bottom", fontsize=8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("estimate [SI]")
    if len(t) > 1 and t[-1] > t[0]:
        ax.set_xlim(t[0], t[-1])
    ax.grid(True, lw=0.4, alpha=0.6)
    if title:
        ax.set_title(title, fontsize=10)


def _tex(name: str, prefix: str = r"\tilde") -> str:
    r"""Mathtext label of a structure variable, e.g. ``'beta2'`` -> ``$\tilde\beta_{F,2}$``."""
    match = re.fullmatch(r"([a-z]+)(\d*)", name)
    if match is None:
        return name
    base, index = match.groups()
    symbol = f"\\{base}" if base in _ANGLE_NAMES else base
    if not index:
        sub = "F"
    elif base == "z":
        sub = f"{index}F"
    else:
        sub = f"F,{index}"
    return f"${prefix}{{{symbol}}}_{{{sub}}}$"


# --------------------------------------------------------------------------- figures


def _new_figure(key: str, rows: int = 1) -> Figure:
    width, height = FIGURE_SIZES_IN[key]
    figure = Figure(figsize=(width, height * rows if key in ("velocity_errors", "parameters")
                             else height), layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def _error_figure(run: RunData, groups: Sequence[tuple[Sequence[str], str]], title: str,
                  key: str) -> Figure:
    figure = _new_figure(key)
    axes = figure.subplots(len(groups), 1, sharex=True, squeeze=False)[:, 0]
    for ax, (names, ylabel) in zip(axes, groups, strict=True):
        plot_error_curves(ax, run.t, run.r_tilde[:, run.columns(names)],
                          [_tex(name) for name in names], ylabel, run.transient_s)
    for ax in axes[:-1]:
        ax.set_xlabel("")
    figure.suptitle(title)
    return figure


def stroboscopic_figure(run: RunData, n_snapshots: int = 8) -> Figure:
    """Fig. 6 / Fig. 10 of a run."""
    figure = _new_figure("stroboscopic")
    ax = figure.add_subplot(projection="3d")
    plot_stroboscopic(ax, run.t, run.h, run.h_desired, run.platform_xy, n_snapshots,
                      obstacles=run.obstacles, robot_names=[r.name for r in run.robots])
    ax.view_init(elev=28.0, azim=-62.0)
    figure.suptitle(f"Cooperative coordinated control of {run.n_robots} mobile manipulators")
    return figure


def pose_errors_figure(run: RunData) -> Figure:
    """Fig. 7 / Fig. 11: position and orientation errors of the (leader) structure."""
    return _error_figure(run, [(["x", "y"], "position error [m]"),
                               (["psi"], "orientation error [rad]")],
                         "Position and orientation errors of the virtual structure",
                         "pose_errors")


def shape_errors_figure(run: RunData) -> Figure:
    """Fig. 8 / Fig. 12: shape errors (distances and angle) of the leader prism."""
    return _error_figure(run, [(["p", "q"], "distance error [m]"),
                               (["beta"], "angle error [rad]")],
                         "Structure shape errors", "shape_errors")


def heights_figure(run: RunData) -> Figure:
    """Fig. 9: height errors of every end-effector."""
    names = [name for name in run.variable_names if re.fullmatch(r"z\d+", name)]
    return _error_figure(run, [(names, "height error [m]")],
                         "Structure shape errors (heights)", "heights")


def prism_errors_figure(run: RunData, j: int) -> Figure:
    """Figs. 13-14 for prism j >= 1: its triangle's pose errors and its shape errors.

    The left column shows the pose of the triangle of robots (j, j+1, j+2), computed from
    ``h`` and ``h_desired`` with :func:`triangle_pose` (it is not a variable of ``r``); the
    right column shows the errors of the three variables the prism adds to ``r``.
    """
    if not 1 <= j <= run.n_robots - 3:
        raise MobmanError(f"prism index must be in [1, {run.n_robots - 3}], got {j}")
    robots = list(default_prisms(run.n_robots)[j])
    pose_error = triangle_pose(run.h_desired[:, robots]) - triangle_pose(run.h[:, robots])
    pose_error[:, 2] = _wrap(pose_error[:, 2])
    q_name, beta_name, z_name = prism_variable_names(j)
    figure = _new_figure("prism")
    axes = figure.subplots(2, 2, sharex=True)
    plot_error_curves(axes[0, 0], run.t, pose_error[:, 0:2],
                      [r"$\tilde{x}$ (centroid)", r"$\tilde{y}$ (centroid)"],
                      "position error [m]", run.transient_s, "triangle pose (from h)")
    plot_error_curves(axes[1, 0], run.t, pose_error[:, 2:3], [r"$\tilde\psi$"],
                      "orientation error [rad]", run.transient_s)
    plot_error_curves(axes[0, 1], run.t, run.r_tilde[:, run.columns([q_name, z_name])],
                      [_tex(q_name), _tex(z_name)], "distance / height error [m]",
                      run.transient_s, "prism variables (from r)")
    plot_error_curves(axes[1, 1], run.t, run.r_tilde[:, run.columns([beta_name])],
                      [_tex(beta_name)], "angle error [rad]", run.transient_s)
    for ax in axes[0]:
        ax.set_xlabel("")
    names = ", ".join(run.robots[i].name for i in robots)
    figure.suptitle(f"Errors of triangle {j + 1} (robots {names})")
    return figure


def velocity_errors_figure(run: RunData) -> Figure:
    """Velocity errors ``v_tilde = v_c - v`` of every robot (section 6.3)."""
    figure = _new_figure("velocity_errors", rows=run.n_robots)
    axes = figure.subplots(run.n_robots, 1, sharex=True, squeeze=False)[:, 0]
    for ax, robot in zip(axes, run.robots, strict=True):
        labels = [rf"$\tilde v_{{{k}}}$" for k in range(robot.v.shape[1])]
        plot_error_curves(ax, run.t, robot.v_c - robot.v, labels, "[m/s] / [rad/s]",
                          run.transient_s, robot.name)
    for ax in axes[:-1]:
        ax.set_xlabel("")
    figure.suptitle(r"Velocity errors $\tilde v = v_c - v$")
    return figure


def parameters_figure(run: RunData) -> Figure:
    """Parameter estimates chi_hat(t) of every robot (eq. 25)."""
    figure = _new_figure("parameters", rows=run.n_robots)
    axes = figure.subplots(run.n_robots, 1, sharex=True, squeeze=False)[:, 0]
    for ax, robot in zip(axes, run.robots, strict=True):
        plot_parameter_estimates(ax, run.t, robot.chi_hat, robot.name, run.transient_s)
    for ax in axes[:-1]:
        ax.set_xlabel("")
    figure.suptitle(r"Parameter estimates $\hat\chi$")
    return figure


def clearance_figure(run: RunData) -> Figure:
    """Smallest platform-obstacle distance over time."""
    if run.min_clearance is None:
        raise MobmanError("the run has no min_clearance")
    figure = _new_figure("clearance")
    ax = figure.subplots()
    plot_error_curves(ax, run.t, run.min_clearance[:, None], ["min clearance"],
                      "distance [m]", run.transient_s)
    figure.suptitle("Smallest platform-obstacle clearance")
    return figure


def plot_run(run_dir: str | Path, out_dir: str | Path | None = None, *, dpi: float = 100.0,
             n_snapshots: int = 8) -> list[Path]:
    """Write the figures of a run directory as PNG files.

    Args:
        run_dir: directory holding ``timeseries.npz`` (and optionally ``scene.json``).
        out_dir: where the PNGs go (created if needed); default ``run_dir``.
        dpi: resolution [dots per inch]; a figure of size (w, h) [in] is
            ``round(w * dpi) x round(h * dpi)`` pixels (see :data:`FIGURE_SIZES_IN`).
        n_snapshots: instants drawn in the stroboscopic view.

    Returns:
        Paths of the written files: ``stroboscopic.png``, ``pose_errors.png``,
        ``shape_errors.png``, ``heights.png``, ``velocity_errors.png``, ``parameters.png``,
        ``prism{j}_errors.png`` for j = 1 .. n - 3, and ``clearance.png`` if the run
        recorded ``min_clearance``.

    Raises:
        RunDataError: the run files are missing or malformed.

    """
    if not dpi > 0:
        raise MobmanError(f"dpi must be > 0, got {dpi}")
    run = load_run(run_dir)
    out = Path(run_dir if out_dir is None else out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures: list[tuple[str, Any]] = [
        ("stroboscopic", lambda: stroboscopic_figure(run, n_snapshots)),
        ("pose_errors", lambda: pose_errors_figure(run)),
        ("shape_errors", lambda: shape_errors_figure(run)),
        ("heights", lambda: heights_figure(run)),
        ("velocity_errors", lambda: velocity_errors_figure(run)),
        ("parameters", lambda: parameters_figure(run)),
    ]
    for j in range(1, run.n_robots - 2):
        figures.append((f"prism{j}_errors", lambda j=j: prism_errors_figure(run, j)))
    if run.min_clearance is not None:
        figures.append(("clearance", lambda: clearance_figure(run)))
    paths = []
    for name, build in figures:
        path = out / f"{name}.png"
        build().savefig(path, dpi=dpi)
        paths.append(path)
    return paths
