"""What the scene is given, checked and put in one form: obstacles, robot names (as scene
path segments), platform positions and configuration trajectories.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mobman.errors import ScenarioError, VizError


def normalize_obstacles(obstacles: Sequence[Any]) -> list[dict[str, Any]]:
    """Obstacles as plain dicts (``to_dict()`` of mobman obstacles is accepted), checked.

    Raises:
        ScenarioError: unknown kind, missing key, non-finite or non-positive size.

    """
    out = []
    for k, obs in enumerate(obstacles):
        where = f"obstacles[{k}]"
        if hasattr(obs, "to_dict"):
            obs = obs.to_dict()
        if not isinstance(obs, Mapping):
            raise ScenarioError(where, f"expected a mapping, got {type(obs).__name__}")
        kind = obs.get("kind")
        try:
            center = np.asarray(obs["center"], dtype=float)
            if center.shape != (2,) or not np.all(np.isfinite(center)):
                raise ScenarioError(f"{where}.center", "must be two finite numbers [m]")
            if kind == "cylinder":
                radius, height = float(obs["radius"]), float(obs["height"])
                if not (radius > 0 and height > 0 and np.isfinite(radius + height)):
                    raise ScenarioError(where, "radius and height must be positive [m]")
                out.append({"kind": kind, "center": center, "radius": radius,
                            "height": height})
            elif kind == "box":
                size = np.asarray(obs["size"], dtype=float)
                yaw = float(obs.get("yaw", 0.0))
                if size.shape != (3,) or not np.all(size > 0) or not np.all(np.isfinite(size)):
                    raise ScenarioError(f"{where}.size", "must be three positive numbers [m]")
                if not np.isfinite(yaw):
                    raise ScenarioError(f"{where}.yaw", "must be finite [rad]")
                out.append({"kind": kind, "center": center, "size": size, "yaw": yaw})
            else:
                raise ScenarioError(f"{where}.kind", f"unknown kind {kind!r}; use cylinder, box")
        except KeyError as err:
            raise ScenarioError(where, f"missing key {err.args[0]!r}") from None
        except (TypeError, ValueError) as err:
            raise ScenarioError(where, f"bad value: {err}") from None
    return out


def path_segment(name: str) -> str:
    """``name`` as one scene path segment: characters other than ``A-Za-z0-9_.-`` become ``_``."""
    return re.sub(r"[^A-Za-z0-9_.\-]", "_", name) or "_"


def robot_node_names(robots: Sequence[Any]) -> list[str]:
    """Make unique path segments for the robots (their ``.name``, de-duplicated with ``_<i>``)."""
    names: list[str] = []
    for i, robot in enumerate(robots):
        base = path_segment(str(getattr(robot, "name", f"robot{i}")))
        name = base
        if name in names:
            name = f"{base}_{i}"
        names.append(name)
    return names


def platform_position(robot: Any, q: np.ndarray) -> np.ndarray:
    """(x, y, 0) of the platform [m]: ``robot.platform_pose`` if it has one, else q[:2]."""
    pose = robot.platform_pose(q) if hasattr(robot, "platform_pose") else q[:2]
    return np.array([pose[0], pose[1], 0.0])



def as_trajectories(
    qs: Any, n_robots: int, n_frames: int | None = None
) -> list[np.ndarray]:
    """Per-robot (T, nq_i) arrays from a list of per-robot arrays or a (T, n, nq) array."""
    if isinstance(qs, np.ndarray) and qs.ndim == 3:
        if qs.shape[1] == n_robots and (n_frames is None or qs.shape[0] == n_frames):
            return [qs[:, i] for i in range(n_robots)]
        if qs.shape[0] == n_robots:
            return [qs[i] for i in range(n_robots)]
    out = [np.asarray(q, dtype=float) for q in qs]
    if len(out) != n_robots:
        raise VizError(f"expected {n_robots} configuration trajectories, got {len(out)}")
    return out


__all__ = ["as_trajectories", "normalize_obstacles", "path_segment", "platform_position",
           "robot_node_names"]
