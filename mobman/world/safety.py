"""What a run did near its limits, measured after it (summary.json ``safety``).

- **Collisions**: intervals during which two platforms' footprint discs, or a platform's disc and
  an obstacle, overlap (on the Pinocchio plant, whose bodies pass through each other), or the
  physical contacts a physics plant logged (MuJoCo: robots, obstacles, an arm on the floor).
- **Clearances**: the smallest platform-platform and platform-obstacle gaps [m].
- **Limits**: per robot, the largest ``|v_j| / limit_j`` of the measured velocities and of the
  servo references.
- **The floor**: the time any end-effector spent below z = 0 [s].
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from mobman.world.environment import BoxObstacle, CylinderObstacle, Environment

__all__ = ["collision_intervals", "footprint_gaps", "safety_summary"]


def _obstacle_gaps(xy: np.ndarray, radii: np.ndarray, obstacle: Any) -> np.ndarray:
    """(N, n) signed gap [m] between every platform disc and one obstacle's footprint."""
    if isinstance(obstacle, CylinderObstacle):
        c = np.asarray(obstacle.center)
        return np.linalg.norm(xy - c, axis=-1) - obstacle.radius - radii
    if isinstance(obstacle, BoxObstacle):
        c = np.asarray(obstacle.center)
        co, si = math.cos(obstacle.yaw), math.sin(obstacle.yaw)
        d = xy - c
        local = np.stack((co * d[..., 0] + si * d[..., 1], -si * d[..., 0] + co * d[..., 1]),
                         axis=-1)
        half = np.asarray(obstacle.size[:2]) / 2
        e = np.abs(local) - half
        outside = np.linalg.norm(np.maximum(e, 0.0), axis=-1)
        inside = np.minimum(np.max(e, axis=-1), 0.0)
        return outside + inside - radii
    raise TypeError(f"unknown obstacle {obstacle!r}")  # pragma: no cover


def footprint_gaps(
    q: Sequence[np.ndarray], radii: np.ndarray, environment: Environment | None
) -> tuple[list[tuple[int, int | str]], np.ndarray]:
    """Every pair's gap over time: ``(pairs, gaps)`` with ``pairs[k] = (i, j)`` (robots) or
    ``(i, "obstacle m")``, gaps (N, n_pairs) [m], negative when they overlap.
    """
    xy = np.stack([qi[:, :2] for qi in q], axis=1)  # (N, n, 2)
    n = xy.shape[1]
    pairs: list[tuple[int, int | str]] = []
    cols = []
    for i in range(n):
        for j in range(i + 1, n):
            pairs.append((i, j))
            cols.append(np.linalg.norm(xy[:, i] - xy[:, j], axis=-1) - radii[i] - radii[j])
    if environment is not None:
        for m, ob in enumerate(environment.obstacles):
            g = _obstacle_gaps(xy, radii, ob)
            for i in range(n):
                pairs.append((i, f"obstacle {m}"))
                cols.append(g[:, i])
    gaps = np.stack(cols, axis=1) if cols else np.zeros((xy.shape[0], 0))
    return pairs, gaps


def collision_intervals(
    t: np.ndarray, gaps: np.ndarray, pairs: Sequence[tuple], names: Sequence[str]
) -> list[dict[str, Any]]:
    """The intervals of each pair with a negative gap: ``{between, t_start, t_end,
    max_penetration_m}``, in order of start.
    """
    out = []
    for k, (i, j) in enumerate(pairs):
        bad = gaps[:, k] < 0
        if not bad.any():
            continue
        idx = np.flatnonzero(bad)
        starts = idx[np.r_[True, np.diff(idx) > 1]]
        ends = idx[np.r_[np.diff(idx) > 1, True]]
        for a, b in zip(starts, ends, strict=True):
            out.append({"between": [names[i], names[j] if isinstance(j, int) else j],
                        "t_start": float(t[a]), "t_end": float(t[b]),
                        "max_penetration_m": float(-gaps[a : b + 1, k].min())})
    return sorted(out, key=lambda e: (e["t_start"], e["between"]))


def _ratio_max(values: np.ndarray, limit: np.ndarray) -> float | None:
    if len(values) == 0:
        return None
    r = np.abs(values) / limit
    r = r[np.isfinite(r).all(axis=1)]
    return float(r.max()) if r.size else None


def safety_summary(
    res: Any, models: Sequence[Any], environment: Environment | None,
    contacts: list[dict] | None = None, self_contacts: list[dict] | None = None,
) -> dict[str, Any]:
    """The ``safety`` table of summary.json for a run's :class:`mobman.world.recorder.Results`."""
    names = [m.name for m in models]
    radii = np.array([m.footprint_radius for m in models])
    pairs, gaps = footprint_gaps(res.q, radii, environment)
    robot_cols = [k for k, (_, j) in enumerate(pairs) if isinstance(j, int)]
    obstacle_cols = [k for k, (_, j) in enumerate(pairs) if not isinstance(j, int)]

    def smallest(cols: list[int]) -> float | None:
        if not cols or len(res.t) == 0:
            return None
        g = gaps[:, cols]
        g = g[np.isfinite(g)]
        return float(g.min()) if g.size else None

    collisions = (list(contacts) if contacts is not None
                  else collision_intervals(res.t, gaps, pairs, names))
    ee_z = res.h[:, :, 2] if len(res.t) else np.zeros((0, len(models)))
    below = np.any(ee_z < 0.0, axis=1)
    dt = float(np.median(np.diff(res.t))) if len(res.t) > 1 else 0.0
    return {
        "collisions": collisions,
        "collision_source": "contacts" if contacts is not None else "footprints",
        # a robot's bodies against each other (a physics plant's; not collisions): the pairs
        # that touch at rest are excluded in the scene, these touched in the run
        "self_contacts": list(self_contacts) if self_contacts is not None else [],
        "min_clearance_m": {"robots": smallest(robot_cols),
                            "obstacles": smallest(obstacle_cols)},
        "velocity_limit_ratio_max": {
            m.name: _ratio_max(res.v[i], m.velocity_limit) for i, m in enumerate(models)},
        "v_ref_limit_ratio_max": {
            m.name: _ratio_max(res.v_ref[i], m.velocity_limit) for i, m in enumerate(models)},
        # control steps whose v_ref the compensation clipped to the limits, per robot
        "v_ref_saturated_steps": res.info.get("v_ref_saturated_steps"),
        # max |v_ref - c| / limit, c the gravity-holding reference (<= 1: within the envelope)
        "v_ref_envelope_ratio_max": res.info.get("v_ref_envelope_ratio_max"),
        "ee_below_floor_s": float(below.sum() * dt),
        # the safety governor's slowed and stopped times [s] (None: no governor)
        "governor": res.info.get("governor"),
        # the safety filter: how long it changed commands, by how much (None: no filter)
        "filter": res.info.get("safety_filter"),
        # the car-like platforms' tip-over envelope: how long it bounded their commands, and
        # the largest measured centripetal acceleration over its bound (None: no car-like one)
        "tip_over": res.info.get("tip_over"),
    }
