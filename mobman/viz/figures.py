"""Figures of a run: the paper's stroboscopic view and error-versus-time curves (section 7).

``plot_run`` reads a run directory (``timeseries.npz`` and, if present, ``scene.json`` and
``summary.json``) and writes the paper's figures as PNG files:

- ``stroboscopic.png``: Fig. 6 / Fig. 10 as a top view at equal X-Y scale: the platforms'
  (solid) and end-effectors' (dashed) paths, the obstacles, and at a few instants the upper
  side of every prism, desired pink, actual yellow, orange where both coincide; below it the
  end-effectors' heights z(t), the third dimension the top view cannot show;
- ``pose_errors.png`` (Fig. 7 / 11), ``shape_errors.png`` (Fig. 8 / 12), ``heights.png``
  (Fig. 9): the formation errors ``r_tilde = r_desired - r`` (eq. 13);
- ``prism{j}_errors.png`` for every further prism ``j >= 1`` when ``n > 3`` (Figs. 13-14);
- ``velocity_errors.png``: ``v_tilde = v_c - v`` of every robot (section 6.3);
- ``parameters.png``: the adaptive estimates ``chi_hat`` (update law, eq. 25) as one relative
  change per robot and the estimated total mass of every robot against its model's (plus the
  payload's share once attached);
- ``clearance.png`` when the run recorded ``min_clearance``: the smallest platform clearance,
  split into robot-robot and robot-obstacle curves when the footprint radii are known.

Every error figure has two columns when the run has a transient (``transient_s``): the whole
run with the transient shaded, and the part after it on its own y scale (millimetres and
milliradians where the errors are that small), so that the errors the summary reports after
the transient can be read.

The lower-level functions take arrays and a Matplotlib ``Axes``, so other code can draw
the same figures without files. Figures are built with ``matplotlib.figure.Figure`` and
rendered by the Agg canvas: no pyplot, no display, no global backend state.
"""

from __future__ import annotations

import io
import math
import re
import textwrap
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Polygon

from mobman._annotations import resolved_fields
from mobman.control.formation import wrap_angle
from mobman.errors import MobmanError, ScenarioError
from mobman.files import UnsafeFileError, check_npz, loads_json, read_regular, write_new
from mobman.robots.platforms import PLATFORM_KINDS, Platform
from mobman.viz.scene import DEFAULT_TOL_M, coincident, prism_triples
from mobman.world.environment import (
    BoxObstacle,
    CylinderObstacle,
    Environment,
    Obstacle,
    obstacle_from_dict,
)
from mobman.world.recorder import memory_budget_bytes
from mobman.world.safety import footprint_gaps

__all__ = [
    "ACTUAL_COLOR",
    "COINCIDE_COLOR",
    "COINCIDE_TOLERANCE_M",
    "DESIRED_COLOR",
    "FIGURE_SIZES_IN",
    "Clearances",
    "Obstacle",
    "RobotSeries",
    "RunData",
    "RunDataError",
    "Snapshots",
    "clearances",
    "default_prisms",
    "load_obstacles",
    "load_run",
    "mass_estimate",
    "plot_error_curves",
    "plot_heights",
    "plot_parameter_estimates",
    "plot_run",
    "plot_stroboscopic",
    "prism_variable_names",
    "stroboscopic_size",
    "triangle_pose",
    "triangles_coincide",
]

DESIRED_COLOR = "#ff69b4"
"""Desired upper side of a prism: pink (paper, Fig. 6)."""
ACTUAL_COLOR = "#ffd700"
"""Actual upper side (end-effectors): yellow."""
COINCIDE_COLOR = "#ff8c00"
"""Desired and actual coincide within :data:`COINCIDE_TOLERANCE_M`: orange."""
COINCIDE_TOLERANCE_M = DEFAULT_TOL_M
"""Largest per-vertex distance [m] at which desired and actual triangles count as equal
(the replay's, :data:`mobman.viz.scene.DEFAULT_TOL_M`)."""

ROBOT_COLORS = ("tab:blue", "tab:green", "tab:purple", "tab:cyan", "tab:brown", "tab:gray",
                "navy", "darkgreen", "indigo", "teal")
"""Path colours; pink, yellow and orange hues are left to the triangles."""
OBSTACLE_COLOR = "0.45"
TRANSIENT_COLOR = "0.85"
PAYLOAD_COLOR = "tab:red"

FIGURE_SIZES_IN: dict[str, tuple[float, float]] = {
    "stroboscopic": (9.0, 9.0),  # width and the tallest height (see stroboscopic_size)
    "pose_errors": (10.0, 5.5),
    "shape_errors": (10.0, 5.5),
    "heights": (10.0, 3.6),
    "prism": (10.0, 9.0),
    "velocity_errors": (10.0, 2.3),  # per robot row
    "parameters": (9.0, 6.5),
    "clearance": (10.0, 3.4),
}
"""Figure sizes [in] (width, height); rows of ``velocity_errors`` are stacked (one per robot);
the stroboscopic view's height follows the aspect ratio of the paths, up to the one given."""

_MAX_PATH_POINTS = 2000
_ANGLE_NAMES = ("psi", "beta")
_STROBE_AXES_WIDTH_IN = 8.2  # width of the top view's data area (figure minus labels)
_STROBE_TOP_IN = (1.4, 5.0)  # smallest and largest height of the top view's data area
_STROBE_HEIGHTS_IN = 1.55  # height of the heights panel's data area
_STROBE_OVERHEAD_IN = 1.75  # titles, tick and axis labels of both panels
_STROBE_ASPECT = (_STROBE_TOP_IN[0] / _STROBE_AXES_WIDTH_IN,
                  _STROBE_TOP_IN[1] / _STROBE_AXES_WIDTH_IN)
_MATCH_TOL_M = 1e-6  # inferred footprint radii must reproduce min_clearance to this
_FILL_ALPHA = 0.65  # prisms' upper sides: the paths and earlier instants show through


class RunDataError(MobmanError):
    """A run file (``timeseries.npz``, ``scene.json`` or ``summary.json``) is missing,
    unreadable or malformed.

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
class RobotSeries:
    """Recorded signals of one robot; every array has N rows (one per sample).

    Attributes:
        name: robot name.
        q: configurations, (N, nq); ``q[:, 0:3]`` are platform x [m], y [m], yaw [rad].
        v: mobility velocities, (N, nv).
        v_c: kinematic command (eq. 13), (N, nv).
        v_ref: reference velocities sent to the servos (eq. 20), (N, nv).
        chi_hat: parameter estimates (eq. 25), (N, l).
        mass_kg: total mass of the robot's model [kg] (``scene.json``), or None.
        footprint_radius_m: radius of the platform's footprint disc [m] (``scene.json``),
            or None.
        velocity_names: a name for every mobility velocity (platform inputs, then arm
            joints; from ``scene.json``), or None.

    """

    name: str
    q: np.ndarray
    v: np.ndarray
    v_c: np.ndarray
    v_ref: np.ndarray
    chi_hat: np.ndarray
    mass_kg: float | None = None
    footprint_radius_m: float | None = None
    velocity_names: tuple[str, ...] | None = None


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
        min_clearance: smallest platform clearance [m] (to the other platforms and to the
            obstacles), (N,), or None.
        transient_s: end of the initial transient [s] (the summary's errors "after the
            transient" are those at ``t >= transient_s``), or None.
        obstacles: obstacles of the scene (empty without ``scene.json``).
        has_scene: whether ``scene.json`` was read (so ``obstacles`` is the whole list).
        payload_mass_kg: mass of the carried object [kg] (``summary.json``; 0 if none).
        payload_attach_s: time the object was attached [s], or None if it never was.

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
    has_scene: bool = False
    payload_mass_kg: float = 0.0
    payload_attach_s: float | None = None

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

    @property
    def footprint_radii(self) -> np.ndarray | None:
        """Footprint radii [m] of every robot from ``scene.json``, (n,), or None."""
        radii = [robot.footprint_radius_m for robot in self.robots]
        return None if any(r is None for r in radii) else np.array(radii, dtype=float)


@resolved_fields
class Snapshots(NamedTuple):
    """What :func:`plot_stroboscopic` drew.

    Attributes:
        indices: sample indices of the snapshots, (n_snapshots,).
        coincide: per snapshot and prism, whether desired and actual coincide (orange).

    """

    indices: np.ndarray
    coincide: np.ndarray


@resolved_fields
class Clearances(NamedTuple):
    """The smallest platform clearances of a run over time, as :func:`clearances` found them.

    Attributes:
        robots: smallest platform-platform gap [m], (N,), or None if not known separately.
        obstacles: smallest platform-obstacle gap [m], (N,), or None (no obstacles, or not
            known separately).
        combined: the recorded ``min_clearance`` [m], (N,): the smaller of the two.
        radii_source: where the footprint radii came from: ``"scene.json"``,
            ``"min_clearance"`` (the one radius that reproduces the recorded series), or
            ``None`` when the split is unknown.

    """

    robots: np.ndarray | None
    obstacles: np.ndarray | None
    combined: np.ndarray
    radii_source: str | None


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


#: the largest JSON file of a run folder read [bytes]
MAX_JSON_BYTES = 64 << 20


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = loads_json(read_regular(path, MAX_JSON_BYTES))
    except UnsafeFileError as exc:
        raise RunDataError(path, path.name, str(exc)) from None
    except (UnicodeDecodeError, ValueError) as exc:
        raise RunDataError(path, path.name, f"not a readable JSON file ({exc})") from exc
    if not isinstance(data, dict):
        raise RunDataError(path, path.name, "expected a JSON object at the top level")
    return data


def _number(value: Any) -> float | None:
    """``value`` as a finite float, or None (bools and non-numbers too)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _scene_robots(scene: dict[str, Any], n: int) -> list[dict[str, Any]]:
    """The ``robots`` entries of scene.json (what they say about each robot; {} if unknown)."""
    entries = scene.get("robots")
    if not isinstance(entries, list) or len(entries) != n:
        return [{} for _ in range(n)]
    return [entry if isinstance(entry, dict) else {} for entry in entries]


def plain_text(text: str) -> str:
    """A user's text (a robot label, a URDF joint name) as matplotlib shows it literally: a
    ``$`` would start mathtext (and a malformed formula would stop the figure).
    """
    return text.replace("$", r"\$")


def _velocity_names(entry: dict[str, Any], nv: int) -> tuple[str, ...] | None:
    """Platform inputs (:attr:`mobman.robots.platforms.Platform.velocity_names`) and arm joints."""
    kind, joints = entry.get("platform"), entry.get("arm_joints")
    if kind not in PLATFORM_KINDS or not isinstance(joints, list):
        return None
    names = [name.split(" ")[0] for name in Platform(kind).velocity_names]
    names += [plain_text(str(joint)) for joint in joints]
    return tuple(names) if len(names) == nv else None


def load_run(run_dir: str | Path) -> RunData:
    """Read ``timeseries.npz`` (and ``scene.json``, ``summary.json`` if present) of a run.

    ``scene.json`` gives the obstacles and, per robot, its model's mass, its platform kind and
    arm joints (velocity names) and, if recorded, ``footprint_radius``; ``summary.json`` gives
    the payload (``faults.payload``). Both are optional.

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
        check_npz(path, memory_budget_bytes())  # no decompression bomb
        npz = np.load(path, allow_pickle=False)
    except UnsafeFileError as exc:
        raise RunDataError(path, "timeseries.npz", str(exc)) from None
    except (OSError, ValueError) as exc:
        raise RunDataError(path, "timeseries.npz", f"not a readable .npz file ({exc})") from exc
    scene_path = run_dir / "scene.json"
    scene = _read_json(scene_path) if scene_path.is_file() else {}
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
        for i, (name, entry) in enumerate(zip(robot_names, _scene_robots(scene, n),
                                              strict=True)):
            q = _float_array(data, f"robot{i}_q", path, (n_samples, None))
            if q.shape[1] < 3:
                raise RunDataError(path, f"robot{i}_q", "needs at least the 3 platform "
                                                        f"coordinates, got {q.shape[1]} columns")
            v = _float_array(data, f"robot{i}_v", path, (n_samples, None))
            nv = v.shape[1]
            v_c = _float_array(data, f"robot{i}_v_c", path, (n_samples, nv))
            v_ref = _float_array(data, f"robot{i}_v_ref", path, (n_samples, nv))
            chi_hat = _float_array(data, f"robot{i}_chi_hat", path, (n_samples, None))
            mass, radius = _number(entry.get("mass_kg")), _number(entry.get("footprint_radius"))
            robots.append(RobotSeries(
                plain_text(name), q, v, v_c, v_ref, chi_hat,
                mass_kg=mass if mass is not None and mass > 0 else None,
                footprint_radius_m=radius if radius is not None and radius >= 0 else None,
                velocity_names=_velocity_names(entry, nv)))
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
    obstacles = _obstacles(scene, scene_path) if scene else ()
    summary_path = run_dir / "summary.json"
    summary = _read_json(summary_path) if summary_path.is_file() else {}
    if transient_s is None:
        value = _number(summary.get("transient_s"))
        transient_s = value if value is not None and value >= 0.0 else None
    payload_mass, payload_attach = _payload(summary)
    return RunData(t, variable_names, r, r_desired, r_tilde, h, h_desired, tuple(robots),
                   min_clearance, transient_s, obstacles, has_scene=bool(scene),
                   payload_mass_kg=payload_mass, payload_attach_s=payload_attach)


def _payload(summary: dict[str, Any]) -> tuple[float, float | None]:
    """(mass [kg], attach time [s] or None) of ``summary.json``'s ``faults.payload``."""
    faults = summary.get("faults")
    payload = faults.get("payload") if isinstance(faults, dict) else None
    if not isinstance(payload, dict):
        return 0.0, None
    mass, attach = _number(payload.get("mass_kg")), _number(payload.get("attach_time_s"))
    if mass is None or mass <= 0.0 or attach is None or payload.get("attached") is False:
        return 0.0, None
    return mass, attach


def load_obstacles(path: str | Path) -> tuple[Obstacle, ...]:
    """Read the obstacles of a ``scene.json`` file.

    The file holds ``{"obstacles": [{"kind": "cylinder", "center": [x, y], "radius": r,
    "height": h}, {"kind": "box", "center": [x, y], "size": [sx, sy, sz], "yaw": rad}]}``
    (lengths in [m]; ``yaw`` optional, default 0; a missing ``obstacles`` key means none),
    each entry read by :func:`mobman.world.environment.obstacle_from_dict`.

    Raises:
        RunDataError: the file is unreadable or an entry is malformed (names the field).

    """
    path = Path(path)
    return _obstacles(_read_json(path), path)


def _obstacles(scene: dict[str, Any], path: Path) -> tuple[Obstacle, ...]:
    entries = scene.get("obstacles", [])
    if not isinstance(entries, list):
        raise RunDataError(path, "obstacles", "expected a list")
    obstacles = []
    for k, entry in enumerate(entries):
        try:
            obstacles.append(obstacle_from_dict(entry, f"obstacles[{k}]"))
        except ScenarioError as error:
            raise RunDataError(path, error.field, error.problem) from None
    return tuple(obstacles)


# --------------------------------------------------------------------------- geometry


def default_prisms(n_robots: int) -> list[tuple[int, int, int]]:
    """Robot index triples (0-based) of the prisms of an n-robot formation (section 5).

    Prism 0 is robots (0, 1, 2); prism j >= 1 is robots (j, j + 1, j + 2)
    (:func:`mobman.viz.scene.prism_triples`).
    """
    if n_robots < 3:
        raise MobmanError(f"a formation needs at least 3 robots, got {n_robots}")
    return prism_triples(n_robots)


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


def triangles_coincide(h_triangle: np.ndarray, h_triangle_desired: np.ndarray,
                       tolerance_m: float = COINCIDE_TOLERANCE_M) -> np.ndarray:
    """Whether every vertex of the actual triangle is within ``tolerance_m`` of the desired.

    The per-vertex test is the replay's (:func:`mobman.viz.scene.coincident`).

    Args:
        h_triangle: actual vertices [m], (..., 3, 3).
        h_triangle_desired: desired vertices [m], same shape.
        tolerance_m: largest per-vertex Euclidean distance [m].

    Returns:
        Boolean array of shape ``h_triangle.shape[:-2]``; non-finite vertices never coincide.

    """
    with np.errstate(invalid="ignore"):
        return np.all(coincident(h_triangle, h_triangle_desired, tolerance_m), axis=-1)


def mass_estimate(chi_hat: np.ndarray, nv: int) -> np.ndarray | None:
    """Total mass [kg] in parameter estimates laid out as
    :meth:`mobman.robots.model.MobileManipulator.parameters`.

    chi is 10 inertial parameters per body (the first of each is its mass) followed by the
    servo parameters D and P (nv each), so the mass is the sum of every 10th entry of the
    first ``l - 2 nv``.

    Args:
        chi_hat: estimates, (N, l).
        nv: number of mobility velocities of the robot.

    Returns:
        (N,) the estimated total mass, or None if ``l`` does not fit that layout.

    """
    chi_hat = np.asarray(chi_hat, dtype=float)
    inertial = chi_hat.shape[-1] - 2 * nv
    if inertial < 10 or inertial % 10:
        return None
    return chi_hat[..., 0:inertial:10].sum(axis=-1)


def clearances(run: RunData) -> Clearances | None:
    """The smallest platform-platform and platform-obstacle gaps of a run over time.

    The gaps are :func:`mobman.world.safety.footprint_gaps` of the recorded platform positions. The
    footprint radii come from ``scene.json`` when it records them; otherwise, when every robot
    has the same radius, that radius is the one that reproduces the recorded
    ``min_clearance`` (within 1 um at every sample); otherwise only the recorded combined
    series is known (``robots`` and ``obstacles`` None), except that without obstacles in
    ``scene.json`` it is the platform-platform one.

    Returns:
        The clearances, or None if the run did not record ``min_clearance``.

    """
    if run.min_clearance is None:
        return None
    combined = run.min_clearance
    radii, source = _footprint_radii(run)
    if radii is None:
        if run.has_scene and not run.obstacles:
            return Clearances(combined, None, combined, None)
        return Clearances(None, None, combined, None)
    pairs, gaps = footprint_gaps([robot.q for robot in run.robots], radii,
                                 Environment(tuple(run.obstacles)))
    robot_cols = [k for k, (_, j) in enumerate(pairs) if isinstance(j, int)]
    obstacle_cols = [k for k, (_, j) in enumerate(pairs) if not isinstance(j, int)]
    robots = gaps[:, robot_cols].min(axis=1)
    obstacles = gaps[:, obstacle_cols].min(axis=1) if obstacle_cols else None
    return Clearances(robots, obstacles, combined, source)


def _footprint_radii(run: RunData) -> tuple[np.ndarray | None, str | None]:
    """Footprint radii [m] of the robots and where they came from (see :func:`clearances`)."""
    if run.footprint_radii is not None:
        return run.footprint_radii, "scene.json"
    if run.min_clearance is None:
        return None, None
    radii = _common_radius(run, Environment(tuple(run.obstacles)))
    return (radii, "min_clearance") if radii is not None else (None, None)


def _common_radius(run: RunData, environment: Environment) -> np.ndarray | None:
    """The footprint radius shared by every robot that reproduces ``min_clearance``, or None.

    With radius 0 the gaps are the centre distances; a common radius r lowers a robot pair's
    by 2 r and a robot-obstacle one by r, so at each sample
    ``r = min((robots_0 - c) / 2, obstacles_0 - c)`` solves ``min(gaps(r)) = c``.
    """
    n = run.n_robots
    pairs, gaps0 = footprint_gaps([robot.q for robot in run.robots], np.zeros(n), environment)
    robot_cols = [k for k, (_, j) in enumerate(pairs) if isinstance(j, int)]
    obstacle_cols = [k for k, (_, j) in enumerate(pairs) if not isinstance(j, int)]
    with np.errstate(invalid="ignore"):
        candidates = 0.5 * (gaps0[:, robot_cols].min(axis=1) - run.min_clearance)
        if obstacle_cols:
            candidates = np.minimum(candidates,
                                    gaps0[:, obstacle_cols].min(axis=1) - run.min_clearance)
    candidates = candidates[np.isfinite(candidates)]
    if candidates.size == 0:
        return None
    radius = float(np.median(candidates))
    if radius < 0.0 or float(np.abs(candidates - radius).max()) > _MATCH_TOL_M:
        return None
    return np.full(n, radius)


# --------------------------------------------------------------------------- helpers


_PREFIXES = ((1.0, ""), (1e3, "m"), (1e6, "\u00b5"))


def _scale_for(values: np.ndarray) -> tuple[float, str]:
    """(factor, SI prefix) that shows ``values`` with 1-3 significant integer digits."""
    finite = np.abs(values[np.isfinite(values)])
    largest = float(finite.max()) if finite.size else 0.0
    if largest >= 0.1 or largest == 0.0:
        return _PREFIXES[0]
    if largest >= 1e-4:
        return _PREFIXES[1]
    return _PREFIXES[2]


def _unit_label(quantity: str, units: str | Sequence[str], prefix: str) -> str:
    units = (units,) if isinstance(units, str) else tuple(units)
    return f"{quantity} [{' or '.join(prefix + u for u in units)}]"


def _after(t: np.ndarray, transient_s: float | None) -> int | None:
    """Index of the first sample at or after the transient, if a zoom panel makes sense."""
    if transient_s is None or transient_s <= 0.0 or len(t) < 3:
        return None
    k = int(np.searchsorted(t, transient_s - 1e-12, side="left"))
    return k if k < len(t) - 1 and k > 0 else None


def _padded_limits(values: np.ndarray) -> tuple[float, float] | None:
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return None
    low, high = float(finite.min()), float(finite.max())
    pad = 0.08 * (high - low) if high > low else max(0.1 * abs(high), 1e-9)
    return low - pad, high + pad


def _mark_transient(ax: Axes, t: np.ndarray, transient_s: float | None) -> None:
    if transient_s is not None and transient_s > 0.0 and len(t) and transient_s > t[0]:
        ax.axvspan(t[0], transient_s, color=TRANSIENT_COLOR, alpha=0.6, lw=0,
                   label=f"transient (t < {transient_s:g} s)")
        ax.axvline(transient_s, color="0.45", lw=0.8, ls=":")


def _mark_payload(ax: Axes, attach_s: float | None, t: np.ndarray,
                  label: str | None = None) -> None:
    if attach_s is not None and len(t) and t[0] < attach_s <= t[-1]:
        ax.axvline(attach_s, color=PAYLOAD_COLOR, lw=1.0, ls="-.", label=label)


def _legend_outside(ax: Axes, handles: Sequence[Any] | None = None, fontsize: float = 8,
                    max_rows: int = 12) -> None:
    if handles is None:
        handles, _ = ax.get_legend_handles_labels()
    if not handles:
        return
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0,
              fontsize=fontsize, ncol=math.ceil(len(handles) / max_rows), framealpha=0.9)


def _time_axis(ax: Axes, t0: float, t1: float) -> None:
    if t1 > t0:
        ax.set_xlim(t0, t1)
    ax.grid(True, lw=0.4, alpha=0.6)


def _robot_color(i: int) -> str:
    return ROBOT_COLORS[i % len(ROBOT_COLORS)]


# --------------------------------------------------------------------------- drawing


def _obstacle_patch(obstacle: Obstacle, **style: Any) -> Any:
    if isinstance(obstacle, CylinderObstacle):
        return Circle(obstacle.center, obstacle.radius, **style)
    if isinstance(obstacle, BoxObstacle):
        sx, sy = 0.5 * obstacle.size[0], 0.5 * obstacle.size[1]
        c, s = math.cos(obstacle.yaw), math.sin(obstacle.yaw)
        local = np.array([[-sx, -sy], [sx, -sy], [sx, sy], [-sx, sy]])
        corners = np.asarray(obstacle.center) + local @ np.array([[c, s], [-s, c]])
        return Polygon(corners, closed=True, **style)
    raise MobmanError(f"unknown obstacle {obstacle!r}; expected a cylinder or a box")


def _obstacle_extent(obstacle: Obstacle) -> np.ndarray:
    if isinstance(obstacle, CylinderObstacle):
        radius = obstacle.radius
    else:
        radius = 0.5 * float(np.hypot(obstacle.size[0], obstacle.size[1]))
    center = np.asarray(obstacle.center)
    return np.array([center - radius, center + radius])


def _snapshot_indices(t: np.ndarray, n_snapshots: int) -> np.ndarray:
    if n_snapshots < 1:
        raise MobmanError(f"n_snapshots must be >= 1, got {n_snapshots}")
    n_samples = len(t)
    return np.unique(np.round(np.linspace(0, n_samples - 1, n_snapshots)).astype(int))


def _xy_bounds(h: np.ndarray, h_desired: np.ndarray, platform_xy: np.ndarray,
               obstacles: Sequence[Obstacle], pad_m: float = 0.0,
               aspect: tuple[float, float] = _STROBE_ASPECT) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper X-Y corners of the top view: everything drawn, a margin, and the
    shorter side widened so that its height / width ratio is within ``aspect``.
    """
    points = [h[..., 0:2].reshape(-1, 2), h_desired[..., 0:2].reshape(-1, 2),
              platform_xy.reshape(-1, 2) - pad_m, platform_xy.reshape(-1, 2) + pad_m]
    points += [_obstacle_extent(o) for o in obstacles]
    points = np.concatenate(points)
    points = points[np.all(np.isfinite(points), axis=1)]
    if len(points) == 0:
        points = np.zeros((1, 2))
    low, high = points.min(axis=0), points.max(axis=0)
    center, span = 0.5 * (low + high), np.maximum(high - low, 0.5)
    span = span + 0.08 * span.max()
    span[1] = max(span[1], aspect[0] * span[0])
    span[0] = max(span[0], span[1] / aspect[1])
    return center - 0.5 * span, center + 0.5 * span


def _time_text(value: float, duration: float) -> str:
    return f"{value:.0f} s" if duration >= 20.0 else f"{value:.1f} s"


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
    footprint_radii: Sequence[float] | None = None,
    legend: bool = True,
) -> Snapshots:
    """Draw the stroboscopic view of Fig. 6 / Fig. 10 as a top view at equal X-Y scale.

    The platforms' paths are solid, the end-effectors' dashed (one colour per robot). At
    ``n_snapshots`` evenly spaced instants the upper side of every prism is drawn: desired
    pink, actual yellow, a single orange triangle where every vertex of the actual one is
    within ``tolerance_m`` of the desired one; a thin line joins each platform to its
    end-effector, the platform's footprint disc is drawn if its radius is given, and the
    instant is written next to the leader prism. Obstacles are grey.

    Args:
        ax: a 2-D axes.
        t: sample times [s], (N,).
        h: end-effector positions [m], (N, n, 3).
        h_desired: desired end-effector positions [m], (N, n, 3).
        platform_xy: platform positions [m], (N, n, 2).
        n_snapshots: number of instants drawn (evenly spaced, first and last included).
        prisms: robot index triples; default :func:`default_prisms`.
        obstacles: obstacles (:mod:`mobman.world.environment`), drawn as grey footprints.
        tolerance_m: per-vertex tolerance [m] for the orange "coincide" colour.
        robot_names: legend names of the robots.
        footprint_radii: platform footprint radii [m], (n,), or None (not drawn).
        legend: put a legend to the right of the axes.

    Returns:
        The snapshot indices and, per snapshot and prism, whether it was drawn orange.

    """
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
    radii = None if footprint_radii is None else np.asarray(footprint_radii, dtype=float)

    for obstacle in obstacles:
        ax.add_patch(_obstacle_patch(obstacle, facecolor=OBSTACLE_COLOR, edgecolor="0.1",
                                     lw=0.8, alpha=0.8, zorder=7))
    stride = max(1, n_samples // _MAX_PATH_POINTS)
    for i in range(n):
        color = _robot_color(i)
        xy, ee = platform_xy[::stride, i], h[::stride, i]
        ax.plot(xy[:, 0], xy[:, 1], color=color, lw=1.1, zorder=2)
        ax.plot(ee[:, 0], ee[:, 1], color=color, lw=0.8, ls=(0, (4, 2)), alpha=0.8, zorder=2)

    indices = _snapshot_indices(t, n_snapshots)
    coincide = np.zeros((len(indices), len(prisms)), dtype=bool)
    duration = float(t[-1] - t[0]) if len(t) else 0.0
    labels: list[tuple[np.ndarray, list[str]]] = []
    low, high = _xy_bounds(h, h_desired, platform_xy, obstacles,
                           0.0 if radii is None else float(np.max(radii)))
    near = 0.04 * float(np.hypot(*(high - low)))
    for s, k in enumerate(indices):
        for i in range(n):
            if np.all(np.isfinite(h[k, i, :2])) and np.all(np.isfinite(platform_xy[k, i])):
                color = _robot_color(i)
                ax.plot([platform_xy[k, i, 0], h[k, i, 0]], [platform_xy[k, i, 1], h[k, i, 1]],
                        color=color, lw=0.7, zorder=4)
                ax.plot(platform_xy[k, i, 0], platform_xy[k, i, 1], "o", color=color, ms=2.5,
                        zorder=4)
                if radii is not None:
                    ax.add_patch(Circle(platform_xy[k, i], radii[i], fill=False, ec=color,
                                        lw=0.5, alpha=0.6, zorder=3))
        for p, prism in enumerate(prisms):
            actual, desired = h[k, list(prism)], h_desired[k, list(prism)]
            coincide[s, p] = bool(triangles_coincide(actual, desired, tolerance_m))
            # (vertices, colour, fill alpha, z order): the actual side covers the desired one
            # nearly opaquely (a translucent yellow over pink would read as orange), and the
            # desired outline is drawn on top of both
            if coincide[s, p]:
                layers = [(actual, COINCIDE_COLOR, _FILL_ALPHA, 5.0)]
            else:
                layers = [(desired, DESIRED_COLOR, _FILL_ALPHA, 5.0),
                          (actual, ACTUAL_COLOR, 0.9, 5.1)]
            for vertices, color, alpha, z in layers:
                if np.all(np.isfinite(vertices[:, :2])):
                    ax.add_patch(Polygon(vertices[:, :2], closed=True, facecolor=color,
                                         edgecolor="none", alpha=alpha, zorder=z))
                    ax.add_patch(Polygon(vertices[:, :2], closed=True, fill=False,
                                         edgecolor=color, lw=1.2, zorder=z + 0.2))
        top = h_desired[k, list(prisms[0])]
        if np.all(np.isfinite(top[:, :2])):
            anchor = np.array([top[:, 0].mean(), top[:, 1].max()])
            text = _time_text(float(t[k]), duration)
            for other in labels:  # instants drawn at the same place share one label
                if np.linalg.norm(other[0] - anchor) < near:
                    other[1].append(text)
                    break
            else:
                labels.append((anchor, [text]))
    for anchor, texts in labels:
        ax.annotate(" / ".join(texts), anchor, xytext=(0, 4), textcoords="offset points",
                    ha="center", va="bottom", fontsize=7, color="0.15", zorder=6,
                    bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none",
                          "alpha": 0.75})

    ax.set_xlim(low[0], high[0])
    ax.set_ylim(low[1], high[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    ax.grid(True, lw=0.4, alpha=0.5)
    if legend:
        _legend_outside(ax, _stroboscopic_handles(names, tolerance_m, bool(len(obstacles)),
                                                  radii is not None))
    return Snapshots(indices, coincide)


def _stroboscopic_handles(names: Sequence[str], tolerance_m: float, obstacles: bool,
                          footprints: bool, heights: bool = False) -> list[Any]:
    handles: list[Any] = [
        Patch(facecolor=DESIRED_COLOR, edgecolor=DESIRED_COLOR, alpha=_FILL_ALPHA,
              label="desired upper side"),
        Patch(facecolor=ACTUAL_COLOR, edgecolor=ACTUAL_COLOR, alpha=_FILL_ALPHA,
              label="actual upper side"),
        Patch(facecolor=COINCIDE_COLOR, edgecolor=COINCIDE_COLOR, alpha=_FILL_ALPHA,
              label=f"desired = actual (within {100 * tolerance_m:.0f} cm)"),
    ]
    if obstacles:
        handles.append(Patch(facecolor=OBSTACLE_COLOR, edgecolor="0.1", alpha=0.8,
                             label="obstacles (footprints)"))
    handles += [Line2D([], [], color="0.3", lw=1.1,
                       label="platform path" + (" (top), z (bottom)" if heights else "")),
                Line2D([], [], color="0.3", lw=0.8, ls=(0, (4, 2)),
                       label="end-effector path" + (" (top), desired z (bottom)" if heights
                                                    else ""))]
    if footprints:
        handles.append(Line2D([], [], color="0.3", lw=0.5, marker="o", ms=6, mfc="none",
                              ls="none", label="platform footprint"))
    handles += [Line2D([], [], color=_robot_color(i), lw=2.5, label=name)
                for i, name in enumerate(names)]
    return handles


def plot_heights(
    ax: Axes,
    t: np.ndarray,
    h: np.ndarray,
    h_desired: np.ndarray,
    snapshot_indices: Sequence[int] = (),
    robot_names: Sequence[str] | None = None,
    transient_s: float | None = None,
    legend: bool = True,
) -> None:
    """Draw every end-effector's height z(t) (solid) and its desired height (dashed).

    Args:
        ax: a 2-D axes.
        t: sample times [s], (N,).
        h: end-effector positions [m], (N, n, 3).
        h_desired: desired end-effector positions [m], (N, n, 3).
        snapshot_indices: samples marked by thin vertical lines (the stroboscopic instants).
        robot_names: legend names of the robots.
        transient_s: if given, the transient is shaded.
        legend: put a legend to the right of the axes.

    """
    t = np.asarray(t, dtype=float)
    n = h.shape[1]
    names = list(robot_names) if robot_names is not None else [f"R{i + 1}" for i in range(n)]
    _mark_transient(ax, t, transient_s)
    for k in snapshot_indices:
        ax.axvline(t[k], color="0.6", lw=0.6, ls=(0, (1, 2)))
    stride = max(1, len(t) // (4 * _MAX_PATH_POINTS))
    for i in range(n):
        color = _robot_color(i)
        ax.plot(t[::stride], h_desired[::stride, i, 2], color=color, lw=0.8, ls=(0, (4, 2)))
        ax.plot(t[::stride], h[::stride, i, 2], color=color, lw=1.2, label=names[i])
    ax.set_xlabel("time [s]")
    ax.set_ylabel("end-effector height z [m]")
    _time_axis(ax, float(t[0]), float(t[-1]))
    if legend:
        _legend_outside(ax)


def plot_error_curves(
    ax: Axes,
    t: np.ndarray,
    values: np.ndarray,
    labels: Sequence[str],
    ylabel: str,
    transient_s: float | None = None,
    title: str | None = None,
    *,
    units: str | Sequence[str] | None = None,
    t_from: float | None = None,
    legend: bool = True,
) -> float:
    """Draw error-versus-time curves (Figs. 7-9, 11-14) with a zero line.

    Args:
        ax: a 2-D axes.
        t: sample times [s], (N,).
        values: (N, k) curves, one per label, in SI units.
        labels: legend labels (Matplotlib mathtext allowed).
        ylabel: y-axis label; with ``units`` the quantity only (the unit is appended, with
            the prefix chosen), without it the whole label.
        transient_s: end of the transient [s]: shaded if the drawn window includes it.
        title: axes title.
        units: SI unit(s) of the curves (``"m"``, ``("m/s", "rad/s")``): the curves are then
            drawn in m-, u- or plain units, whichever gives 1-3 integer digits.
        t_from: draw only ``t >= t_from`` (a zoom after the transient), on a y range of its
            own that bounds those samples.
        legend: put a legend to the right of the axes.

    Returns:
        The factor the curves were multiplied by (1, 1e3 or 1e6).

    """
    t = np.asarray(t, dtype=float)
    values = np.asarray(values, dtype=float).reshape(len(t), -1)
    if values.shape[1] != len(labels):
        raise MobmanError(f"{values.shape[1]} curves but {len(labels)} labels")
    if t_from is not None:
        keep = t >= t_from - 1e-12
        t, values = t[keep], values[keep]
    factor, prefix = _scale_for(values) if units is not None else (1.0, "")
    if t_from is None:
        _mark_transient(ax, t, transient_s)
    ax.axhline(0.0, color="0.5", lw=0.6)
    for k, label in enumerate(labels):
        ax.plot(t, factor * values[:, k], lw=1.1, label=label)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel if units is None else _unit_label(ylabel, units, prefix))
    if len(t):
        _time_axis(ax, float(t[0]) if t_from is None else float(t_from), float(t[-1]))
    if t_from is not None:
        limits = _padded_limits(factor * values)
        if limits is not None:
            ax.set_ylim(*limits)
    if title:
        ax.set_title(title, fontsize=9)
    if legend:
        _legend_outside(ax)
    return factor


def _error_grid(figure: Figure, run: RunData,
                rows: Sequence[tuple[np.ndarray, Sequence[str], str, Any]],
                row_titles: Sequence[str | None] | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """Rows of (values, labels, quantity, units): whole run | after the transient.

    Returns the (rows, columns) axes and the factor each one's curves were drawn with.
    """
    k0 = _after(run.t, run.transient_s)
    n_cols = 1 if k0 is None else 2
    axes = figure.subplots(len(rows), n_cols, squeeze=False, sharex="col")
    factors = np.ones(axes.shape)
    for r, (values, labels, quantity, units) in enumerate(rows):
        full = axes[r, 0]
        full.set_label("full")
        factors[r, 0] = plot_error_curves(full, run.t, values, labels, quantity,
                                          run.transient_s, units=units, legend=False)
        _mark_payload(full, run.payload_attach_s, run.t)
        if n_cols == 2:
            zoom = axes[r, 1]
            zoom.set_label("zoom")
            factors[r, 1] = plot_error_curves(zoom, run.t, values, labels, quantity,
                                              units=units, t_from=run.transient_s,
                                              legend=False)
            _mark_payload(zoom, run.payload_attach_s, run.t)
        handles, labels_ = full.get_legend_handles_labels()
        if r > 0:  # the transient and the payload are named once, in the first row
            handles = [hd for hd, lb in zip(handles, labels_, strict=True)
                       if not lb.startswith("transient")]
        elif run.payload_attach_s is not None and run.t[0] < run.payload_attach_s <= run.t[-1]:
            handles.append(Line2D([], [], color=PAYLOAD_COLOR, lw=1.0, ls="-.",
                                  label=f"payload attached ({run.payload_attach_s:g} s)"))
        _legend_outside(axes[r, -1], handles)
        if row_titles is not None and row_titles[r]:
            full.set_title(row_titles[r], fontsize=9, loc="left", fontweight="bold")
    if n_cols == 2:
        axes[0, 0].set_title("whole run", fontsize=9, loc="right")
        axes[0, 1].set_title(f"after the transient (t \u2265 {run.transient_s:g} s), own scale",
                             fontsize=9)
    for ax in axes[:-1].ravel():
        ax.set_xlabel("")
    return axes, factors


def plot_parameter_estimates(
    ax: Axes,
    t: np.ndarray,
    chi_hat: np.ndarray,
    title: str | None = None,
    transient_s: float | None = None,
    *,
    label: str | None = None,
    color: str | None = None,
) -> np.ndarray | None:
    r"""Draw the relative change of one robot's estimates, ``||chi_hat(t) - chi_hat(0)|| /
    ||chi_hat(0)||`` [%] (update law, eq. 25).

    The true parameters are not recorded, so this is how far adaptation moved the estimates
    from the first recorded ones (the initial, perturbed model), in one curve.

    Args:
        ax: a 2-D axes.
        t: sample times [s], (N,).
        chi_hat: estimates, (N, l) in their SI units.
        title: axes title.
        transient_s: if given, the initial transient is shaded.
        label: legend label of the curve.
        color: colour of the curve.

    Returns:
        The drawn relative change [%], (N,), or None if there are no adapted parameters.

    """
    t = np.asarray(t, dtype=float)
    chi_hat = np.asarray(chi_hat, dtype=float).reshape(len(t), -1)
    if transient_s is not None:
        _mark_transient(ax, t, transient_s)
    change = None
    if chi_hat.shape[1] == 0 or not len(t):
        ax.text(0.5, 0.5, "no adapted parameters", transform=ax.transAxes, ha="center")
    else:
        reference = float(np.linalg.norm(chi_hat[0]))
        if reference > 0.0 and math.isfinite(reference):
            change = 100.0 * np.linalg.norm(chi_hat - chi_hat[0], axis=1) / reference
            ax.plot(t, change, lw=1.3, label=label, color=color)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("relative change [%]")
    if len(t):
        _time_axis(ax, float(t[0]), float(t[-1]))
    if title:
        ax.set_title(title, fontsize=9)
    return change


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


def _new_figure(key: str, rows: int = 1, height: float | None = None) -> Figure:
    width, base = FIGURE_SIZES_IN[key]
    if height is None:
        height = base * rows if key == "velocity_errors" else base
    figure = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def _structure_rows(run: RunData, groups: Sequence[tuple[Sequence[str], str, str]]
                    ) -> list[tuple[np.ndarray, list[str], str, str]]:
    return [(run.r_tilde[:, run.columns(names)], [_tex(name) for name in names], quantity,
             unit) for names, quantity, unit in groups]


def stroboscopic_size(run: RunData) -> tuple[float, float]:
    """Size [in] of the stroboscopic figure: the top view's height follows the paths' aspect
    ratio (equal X-Y scale), between 1.4 and 5 in, plus the heights panel and the legend.
    """
    width, height, _ = _stroboscopic_layout(run, _footprint_radii(run)[0])
    return width, height


def _stroboscopic_layout(run: RunData, radii: np.ndarray | None) -> tuple[float, float, float]:
    """(figure width, figure height, top view height) [in]."""
    width, tallest = FIGURE_SIZES_IN["stroboscopic"]
    low, high = _xy_bounds(run.h, run.h_desired, run.platform_xy, run.obstacles,
                           0.0 if radii is None else float(radii.max()))
    span = high - low
    top = float(np.clip(_STROBE_AXES_WIDTH_IN * span[1] / span[0], *_STROBE_TOP_IN))
    rest = _STROBE_HEIGHTS_IN + _STROBE_OVERHEAD_IN + 0.17 * math.ceil((run.n_robots + 8) / 5)
    height = min(tallest, top + rest)
    return width, height, height - rest


def _snapshot_count(run: RunData, n_snapshots: int) -> int:
    """At most ``n_snapshots`` instants, fewer when the formation would overlap itself: about
    one per formation length travelled by the desired centroid (at least 2).
    """
    if n_snapshots <= 2:
        return n_snapshots
    centroid = run.h_desired[:, :, 0:2].mean(axis=1)
    steps = np.linalg.norm(np.diff(centroid, axis=0), axis=1)
    travelled = float(steps[np.isfinite(steps)].sum())
    spans = [np.ptp(run.h_desired[k, :, 0:2], axis=0) for k in (0, len(run.t) // 2, -1)]
    spans = [float(np.hypot(*span)) for span in spans if np.all(np.isfinite(span))]
    size = max(spans) if spans else 0.0
    if size <= 0.0:
        return n_snapshots
    return int(np.clip(math.floor(travelled / (0.9 * size)) + 1, 2, n_snapshots))


def stroboscopic_figure(run: RunData, n_snapshots: int = 8) -> Figure:
    """Fig. 6 / Fig. 10 of a run: top view at equal scale, and the heights below it."""
    radii, _ = _footprint_radii(run)
    _, height, top_in = _stroboscopic_layout(run, radii)
    figure = _new_figure("stroboscopic", height=height)
    top, bottom = figure.subplots(2, 1, height_ratios=[top_in, _STROBE_HEIGHTS_IN])
    top.set_label("top view")
    bottom.set_label("heights")
    names = [robot.name for robot in run.robots]
    snaps = plot_stroboscopic(top, run.t, run.h, run.h_desired, run.platform_xy,
                              _snapshot_count(run, n_snapshots),
                              obstacles=run.obstacles, robot_names=names,
                              footprint_radii=radii, legend=False)
    top.set_title(f"top view at equal X-Y scale, prisms' upper sides at {len(snaps.indices)} "
                  "instants", fontsize=9)
    plot_heights(bottom, run.t, run.h, run.h_desired, snaps.indices, names, run.transient_s,
                 legend=False)
    bottom.set_title("end-effector heights (dotted: the instants above)", fontsize=9)
    handles = _stroboscopic_handles(names, COINCIDE_TOLERANCE_M, bool(len(run.obstacles)),
                                    radii is not None, heights=True)
    if run.transient_s:
        handles.append(Patch(facecolor=TRANSIENT_COLOR, alpha=0.6,
                             label=f"transient (t < {run.transient_s:g} s)"))
    figure.legend(handles=handles, loc="outside lower center", ncol=5, fontsize=7.5,
                  frameon=False)
    figure.suptitle(f"Cooperative coordinated control of {run.n_robots} mobile manipulators: "
                    "paths, prisms and heights")
    return figure


def pose_errors_figure(run: RunData) -> Figure:
    """Fig. 7 / Fig. 11: position and orientation errors of the (leader) structure."""
    figure = _new_figure("pose_errors")
    _error_grid(figure, run, _structure_rows(run, [(["x", "y"], "position error", "m"),
                                                   (["psi"], "orientation error", "rad")]))
    figure.suptitle("Position and orientation errors of the virtual structure "
                    r"($\tilde r = r_d - r$, leader prism)")
    return figure


def shape_errors_figure(run: RunData) -> Figure:
    """Fig. 8 / Fig. 12: shape errors (distances and angle) of the leader prism."""
    figure = _new_figure("shape_errors")
    _error_grid(figure, run, _structure_rows(run, [(["p", "q"], "distance error", "m"),
                                                   (["beta"], "angle error", "rad")]))
    figure.suptitle(r"Shape errors of the leader prism (side lengths $p$, $q$ and angle $\beta$)")
    return figure


def heights_figure(run: RunData) -> Figure:
    """Fig. 9: height errors of every end-effector."""
    names = [name for name in run.variable_names if re.fullmatch(r"z\d+", name)]
    figure = _new_figure("heights")
    _error_grid(figure, run, _structure_rows(run, [(names, "height error", "m")]))
    figure.suptitle("Height errors of the end-effectors (structure variables z)")
    return figure


def prism_errors_figure(run: RunData, j: int) -> Figure:
    """Figs. 13-14 for prism j >= 1: its triangle's pose errors and its shape errors.

    The first two rows show the pose of the triangle of robots (j, j+1, j+2), computed from
    ``h`` and ``h_desired`` with :func:`triangle_pose` (it is not a variable of ``r``); the
    last two the errors of the three variables the prism adds to ``r``.
    """
    if not 1 <= j <= run.n_robots - 3:
        raise MobmanError(f"prism index must be in [1, {run.n_robots - 3}], got {j}")
    robots = list(default_prisms(run.n_robots)[j])
    pose_error = triangle_pose(run.h_desired[:, robots]) - triangle_pose(run.h[:, robots])
    pose_error[:, 2] = wrap_angle(pose_error[:, 2])
    q_name, beta_name, z_name = prism_variable_names(j)
    figure = _new_figure("prism")
    rows = [
        (pose_error[:, 0:2], [r"$\tilde{x}$ (centroid)", r"$\tilde{y}$ (centroid)"],
         "position error", "m"),
        (pose_error[:, 2:3], [r"$\tilde\psi$"], "orientation error", "rad"),
        (run.r_tilde[:, run.columns([q_name, z_name])], [_tex(q_name), _tex(z_name)],
         "distance / height error", "m"),
        (run.r_tilde[:, run.columns([beta_name])], [_tex(beta_name)], "angle error", "rad"),
    ]
    _error_grid(figure, run, rows, ["triangle pose (from h)", None,
                                    "prism variables (from r)", None])
    names = ", ".join(run.robots[i].name for i in robots)
    figure.suptitle(f"Errors of triangle {j + 1} (robots {names})")
    return figure


def _velocity_labels(robot: RobotSeries) -> list[str]:
    nv = robot.v.shape[1]
    if robot.velocity_names is None:
        return [rf"$\tilde v_{{{k}}}$" for k in range(nv)]
    symbols = {"omega": r"$\omega$"}
    return [rf"$\tilde v$ {symbols.get(name, name)}" for name in robot.velocity_names]


def velocity_errors_figure(run: RunData) -> Figure:
    """Velocity errors ``v_tilde = v_c - v`` of every robot (section 6.3)."""
    figure = _new_figure("velocity_errors", rows=run.n_robots)
    rows = [(robot.v_c - robot.v, _velocity_labels(robot), "error", ("m/s", "rad/s"))
            for robot in run.robots]
    _error_grid(figure, run, rows, [robot.name for robot in run.robots])
    figure.suptitle(r"Velocity errors $\tilde v = v_c - v$ of every robot (platform inputs, "
                    "then arm joints)")
    return figure


def _true_mass(robot: RobotSeries, run: RunData) -> np.ndarray | None:
    if robot.mass_kg is None:
        return None
    mass = np.full(len(run.t), robot.mass_kg)
    if run.payload_attach_s is not None:
        mass[run.t >= run.payload_attach_s - 1e-12] += run.payload_mass_kg / run.n_robots
    return mass


def parameters_figure(run: RunData) -> Figure:
    """Parameter estimates of every robot (eq. 25): relative change and total mass."""
    figure = _new_figure("parameters")
    change_ax, mass_ax = figure.subplots(2, 1, sharex=True)
    change_ax.set_label("relative change")
    mass_ax.set_label("mass")
    _mark_transient(mass_ax, run.t, run.transient_s)
    any_mass = any_true = False
    for i, robot in enumerate(run.robots):
        color = _robot_color(i)
        plot_parameter_estimates(change_ax, run.t, robot.chi_hat, transient_s=(
            run.transient_s if i == 0 else None), label=robot.name, color=color)
        mass = mass_estimate(robot.chi_hat, robot.v.shape[1])
        if mass is not None:
            any_mass = True
            mass_ax.plot(run.t, mass, color=color, lw=1.3, label=robot.name)
        true = _true_mass(robot, run)
        if true is not None and mass is not None:
            any_true = True
            mass_ax.plot(run.t, true, color=color, lw=0.9, ls=(0, (4, 2)))
    payload = None
    if run.payload_attach_s is not None:
        share = run.payload_mass_kg / run.n_robots
        when = (f"attached at {run.payload_attach_s:g} s" if run.payload_attach_s > run.t[0]
                else "carried from the start")
        payload = f"payload {run.payload_mass_kg:g} kg ({share:g} kg per robot), {when}"
        for ax in (change_ax, mass_ax):
            _mark_payload(ax, run.payload_attach_s, run.t)
    change_ax.set_xlabel("")
    change_ax.set_ylabel(r"$\|\hat\chi(t)-\hat\chi(0)\| / \|\hat\chi(0)\|$ [%]")
    change_ax.set_title("(a) how far adaptation moved each robot's estimates from the first "
                        "recorded ones (true parameters not recorded)", fontsize=9, loc="left")
    change_ax.set_ylim(bottom=0.0)
    handles, _ = change_ax.get_legend_handles_labels()
    if payload is not None and run.t[0] < run.payload_attach_s <= run.t[-1]:
        handles.append(Line2D([], [], color=PAYLOAD_COLOR, lw=1.0, ls="-.",
                              label="payload attached"))
    _legend_outside(change_ax, handles)
    mass_ax.set_ylabel("total mass [kg]")
    mass_ax.set_xlabel("time [s]")
    _time_axis(mass_ax, float(run.t[0]), float(run.t[-1]))
    if any_mass:
        mass_ax.set_title("(b) estimated total mass (sum of the bodies' mass entries of "
                          r"$\hat\chi$, solid) and the model's" + (" + payload share" if
                                                                    payload else "")
                          + (" (dashed)" if any_true else " (not recorded)"), fontsize=9,
                          loc="left")
        style = [Line2D([], [], color="0.3", lw=1.3, label=r"estimate $\hat m$")]
        if any_true:
            style.append(Line2D([], [], color="0.3", lw=0.9, ls=(0, (4, 2)),
                                label="model" + (" + payload share" if payload else "")))
        if run.transient_s:
            style.append(Patch(facecolor=TRANSIENT_COLOR, alpha=0.6,
                               label=f"transient (t < {run.transient_s:g} s)"))
        if payload is not None:
            attached = run.t[0] < run.payload_attach_s <= run.t[-1]
            style.append(Line2D([], [], color=PAYLOAD_COLOR, lw=1.0,
                                ls="-." if attached else "none",
                                label=textwrap.fill(payload, 28)))
        _legend_outside(mass_ax, style)
    else:
        mass_ax.text(0.5, 0.5, "the estimates do not have the layout of "
                     "MobileManipulator.parameters(): no mass to show", ha="center",
                     va="center", transform=mass_ax.transAxes, fontsize=9)
    figure.suptitle(r"Adaptive parameter estimates $\hat\chi$ (update law, eq. 25)")
    return figure


def clearance_figure(run: RunData) -> Figure:
    """Smallest platform clearance over time (robots and obstacles), split when known."""
    split = clearances(run)
    if split is None:
        raise MobmanError("the run has no min_clearance")
    if split.robots is not None and split.obstacles is not None:
        values = np.column_stack([split.robots, split.obstacles])
        labels = ["platform - platform", "platform - obstacle"]
        title = "Smallest platform clearance (robots and obstacles), each separately"
    elif split.robots is not None:
        values, labels = split.robots[:, None], ["platform - platform"]
        title = "Smallest platform-platform clearance (no obstacles)"
    else:
        values, labels = split.combined[:, None], ["smallest of both"]
        title = "Smallest platform clearance (robots and obstacles)"
    for k in range(values.shape[1]):
        column = values[:, k]
        if np.isfinite(column).any():
            m = int(np.nanargmin(column))
            labels[k] += f"\n(min {column[m]:.3f} m at {run.t[m]:.1f} s)"
    figure = _new_figure("clearance")
    axes, factors = _error_grid(figure, run, [(values, labels, "footprint gap", "m")])
    for c, ax in enumerate(axes[0]):
        ax.axhline(0.0, color="tab:red", lw=0.8)
        shown = run.t >= (run.transient_s if ax.get_label() == "zoom" else -math.inf) - 1e-12
        for k, color in enumerate(_curve_colors(values.shape[1])):
            column = np.where(shown, values[:, k], np.nan)
            if np.isfinite(column).any():
                m = int(np.nanargmin(column))
                ax.plot(run.t[m], factors[0, c] * column[m], "v", color=color, ms=6)
    if split.radii_source == "scene.json":
        note = "footprint discs of scene.json"
    elif split.radii_source is not None:
        note = "footprint radius: the one that reproduces the recorded min_clearance"
    elif split.robots is None:
        note = "footprint radii not recorded: robots and obstacles not separable"
    else:
        note = "footprint radii not recorded; the scene has no obstacles"
    legend = axes[0, -1].get_legend()
    if legend is not None:
        legend.set_title(textwrap.fill(note + "; red line: contact (0 m)", 34),
                         prop={"size": 7})
        legend._legend_box.align = "left"
    figure.suptitle(title)
    return figure


def _curve_colors(n: int) -> list[str]:
    """The colours Matplotlib's default cycle gives the first n curves of an axes."""
    from matplotlib import rcParams

    cycle = rcParams["axes.prop_cycle"].by_key().get("color", ["C0"])
    return [cycle[k % len(cycle)] for k in range(n)]


def plot_run(run_dir: str | Path, out_dir: str | Path | None = None, *, dpi: float = 100.0,
             n_snapshots: int = 8) -> list[Path]:
    """Write the figures of a run directory as PNG files.

    Args:
        run_dir: directory holding ``timeseries.npz`` (and optionally ``scene.json`` and
            ``summary.json``).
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
        buf = io.BytesIO()
        build().savefig(buf, dpi=dpi, format="png")
        write_new(path, buf.getvalue())  # never through a link planted in the folder
        paths.append(path)
    return paths
