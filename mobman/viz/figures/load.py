"""Reading a run folder for the figures (``mobman plot``): ``timeseries.npz`` and, if present,
``scene.json`` and ``summary.json``, every file treated as untrusted (size limits, no pickle,
no link followed, every array's dtype and shape checked).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mobman.errors import MobmanError, ScenarioError
from mobman.files import UnsafeFileError, check_npz, loads_json, read_regular
from mobman.robots.platforms import PLATFORM_KINDS, Platform
from mobman.world.environment import Obstacle, obstacle_from_dict
from mobman.world.recorder import memory_budget_bytes

__all__ = [
    "MAX_JSON_BYTES",
    "RobotSeries",
    "RunData",
    "RunDataError",
    "load_obstacles",
    "load_run",
    "plain_text",
]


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
    out = array.astype(float, copy=False)
    huge = np.abs(out) > MAX_PLOTTED
    if huge.any():  # beyond what an axis can span (its limits would overflow): not drawn
        out = np.where(huge, np.nan, out)
    return out


#: the largest magnitude drawn: a value beyond it (finite, but a diverged run's) is left out
#: of the figures, whose axis limits and tick spacing would otherwise overflow
MAX_PLOTTED = 1e100
#: the most obstacles and robots a run folder's scene.json may list (a run's own bounds)
MAX_SCENE_OBSTACLES = 10_000
MAX_SCENE_ROBOTS = 1000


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
        if n > MAX_SCENE_ROBOTS:
            raise RunDataError(path, "robot_names", f"{n} robots: more than the "
                               f"{MAX_SCENE_ROBOTS} a run has")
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
    if len(entries) > MAX_SCENE_OBSTACLES:
        raise RunDataError(path, "obstacles", f"{len(entries)} entries: more than the "
                           f"{MAX_SCENE_OBSTACLES} a run has")
    obstacles = []
    for k, entry in enumerate(entries):
        try:
            obstacles.append(obstacle_from_dict(entry, f"obstacles[{k}]"))
        except ScenarioError as error:
            raise RunDataError(path, error.field, error.problem) from None
    return tuple(obstacles)
