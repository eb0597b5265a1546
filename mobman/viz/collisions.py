"""Marking collisions in the live view and the replay (project issue 15, item 6).

A robot in contact shows a red translucent disc of its footprint (``footprint_radius``) at
its platform; an obstacle in contact turns red (a red overlay of its shape, a little larger).
The marks sit under ``/mobman/collisions``: ``robots/<name>`` and ``obstacles/<k>``.

A collision is a dict as in summary.json's ``safety.collisions``
(:func:`mobman.world.safety.collision_intervals`, or the contacts a physics plant logged):
``{"between": [label_a, label_b], "t_start": s, "t_end": s, "max_penetration_m": m}``. A label
is a robot's ``.name`` or ``"obstacle <k>"`` (``k``: the obstacle's index in the scene); any
other label (``"floor"``, a name not in the scene) marks nothing. A robot without a
``footprint_radius`` gets no disc.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from mobman.errors import VizError
from mobman.viz.geometry import Y_TO_Z, obstacle_object
from mobman.viz.scene import FormationScene
from mobman.viz.transforms import TRS, quaternion_xyzw
from mobman.viz.viewer_page import ROOT
from mobman.world.environment import Environment, obstacle_from_dict
from mobman.world.safety import footprint_gaps

COLOR_COLLISION = 0xFF0000
COLLISION_OPACITY = 0.5
DISC_HEIGHT_M = 0.03
OBSTACLE_MARGIN_M = 0.01
_DISC_LIFT_M = 0.002  # above the ground grid
_DISC_QUATERNION = quaternion_xyzw(np.array(Y_TO_Z))


def footprint_radii(robots: Sequence[Any]) -> np.ndarray:
    """(n,) ``robot.footprint_radius`` [m], NaN for a robot without a positive finite one."""
    out = np.full(len(robots), np.nan)
    for i, robot in enumerate(robots):
        try:
            radius = float(getattr(robot, "footprint_radius", np.nan))
        except (TypeError, ValueError):
            continue
        if np.isfinite(radius) and radius > 0.0:
            out[i] = radius
    return out


def _checked(collisions: Iterable[Mapping[str, Any]]) -> list[tuple[list[str], float, float]]:
    """``(labels, t_start, t_end)`` of every collision dict, checked."""
    out = []
    for k, c in enumerate(collisions):
        try:
            labels = [str(label) for label in c["between"]]
            t_start, t_end = float(c["t_start"]), float(c["t_end"])
        except (KeyError, TypeError, ValueError) as err:
            raise VizError(f"collisions[{k}] needs between, t_start and t_end: {err!r}") from None
        if not (np.isfinite(t_start) and np.isfinite(t_end)):
            raise VizError(f"collisions[{k}]: t_start and t_end must be finite [s]")
        out.append((labels, t_start, t_end))
    return out


class CollisionMarks:
    """The red marks of some robots and obstacles of a :class:`mobman.viz.scene.FormationScene`.

    Args:
        scene: the scene they mark.
        robots: indices of the robots to mark (None: all); those without a footprint radius
            are left out.
        obstacles: indices of the obstacles to mark (None: all).

    """

    def __init__(
        self,
        scene: FormationScene,
        robots: Iterable[int] | None = None,
        obstacles: Iterable[int] | None = None,
    ) -> None:
        self.scene = scene
        self.radii = footprint_radii(scene.robots)
        every = range(len(scene.robots)) if robots is None else sorted(set(robots))
        self.robots = [i for i in every if np.isfinite(self.radii[i])]
        self.obstacles = (list(range(len(scene.obstacles))) if obstacles is None
                          else sorted(set(obstacles)))
        self._environment = Environment(tuple(obstacle_from_dict(scene.obstacles[k])
                                              for k in self.obstacles))

    @classmethod
    def of(cls, scene: FormationScene, collisions: Iterable[Mapping[str, Any]]) -> CollisionMarks:
        """The marks of the robots and obstacles that ``collisions`` name."""
        robots: set[int] = set()
        obstacles: set[int] = set()
        for labels, _, _ in _checked(collisions):
            for label in labels:
                r, o = cls._lookup(scene, label)
                robots.update(r)
                obstacles.update(o)
        return cls(scene, robots, obstacles)

    @staticmethod
    def _lookup(scene: FormationScene, label: str) -> tuple[list[int], list[int]]:
        """(robot indices, obstacle indices) a ``between`` label names."""
        robots = [i for i, r in enumerate(scene.robots)
                  if str(getattr(r, "name", f"robot{i}")) == label]
        head, _, index = label.partition(" ")
        if not (head == "obstacle" and index.isascii() and index.isdigit()):
            return robots, []
        return robots, [int(index)] if int(index) < len(scene.obstacles) else []

    # paths ----------------------------------------------------------------
    def robot_path(self, i: int) -> str:
        """Scene path of robot ``i``'s disc."""
        return f"{ROOT}/collisions/robots/{self.scene.names[i]}"

    @staticmethod
    def obstacle_path(k: int) -> str:
        """Scene path of obstacle ``k``'s overlay."""
        return f"{ROOT}/collisions/obstacles/{k}"

    def paths(self) -> list[str]:
        """Paths of every mark, robots' first."""
        return ([self.robot_path(i) for i in self.robots]
                + [self.obstacle_path(k) for k in self.obstacles])

    # drawing --------------------------------------------------------------
    def build(self, vis: Any) -> None:
        """Send the marks, hidden, to a meshcat ``Visualizer`` (rooted at ``/``)."""
        import meshcat.geometry as mg

        material = mg.MeshLambertMaterial(color=COLOR_COLLISION, opacity=COLLISION_OPACITY)
        for i in self.robots:
            vis[self.robot_path(i)].set_object(mg.Cylinder(DISC_HEIGHT_M, self.radii[i]),
                                               material)
        for k in self.obstacles:
            shape, T = obstacle_object(self.scene.obstacles[k], OBSTACLE_MARGIN_M)
            node = vis[self.obstacle_path(k)]
            node.set_object(shape, material)
            node.set_transform(T)
        for path in self.paths():
            vis[path].set_property("visible", False)

    def disc_trs(self, platforms: np.ndarray) -> dict[str, TRS]:
        """Motions of the discs onto the platforms, (T, n, 3) positions [m] -> path -> TRS."""
        platforms = np.asarray(platforms, dtype=float)
        out = {}
        for i in self.robots:
            position = platforms[:, i].copy()
            position[:, 2] = _DISC_LIFT_M + 0.5 * DISC_HEIGHT_M
            n = len(position)
            out[self.robot_path(i)] = TRS(position, np.tile(_DISC_QUATERNION, (n, 1)),
                                          np.ones((n, 3)))
        return out

    def visibility(
        self, robots_hit: np.ndarray, obstacles_hit: np.ndarray
    ) -> dict[str, np.ndarray]:
        """Path -> (T,) visible, from (T, n) robots and (T, n_obstacles) obstacles in contact."""
        out = {self.robot_path(i): robots_hit[:, i] for i in self.robots}
        out.update({self.obstacle_path(k): obstacles_hit[:, k] for k in self.obstacles})
        return out

    # who is in contact ----------------------------------------------------
    def during(
        self, collisions: Iterable[Mapping[str, Any]], t: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(T, n) robots and (T, n_obstacles) obstacles in a collision interval at times ``t``.

        Args:
            collisions: collision dicts (module docstring); the intervals include both ends.
            t: (T,) times [s], on the clock of ``t_start`` and ``t_end``.

        """
        t = np.asarray(t, dtype=float)
        robots = np.zeros((len(t), len(self.scene.robots)), dtype=bool)
        obstacles = np.zeros((len(t), len(self.scene.obstacles)), dtype=bool)
        for labels, t_start, t_end in _checked(collisions):
            inside = (t >= t_start) & (t <= t_end)
            for label in labels:
                r, o = self._lookup(self.scene, label)
                robots[:, r] |= inside[:, None]
                obstacles[:, o] |= inside[:, None]
        return robots, obstacles

    def overlapping(self, qs: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """(n,) robots and (n_obstacles,) obstacles whose footprints overlap now.

        The test of summary.json's collisions (:func:`mobman.world.safety.footprint_gaps`):
        discs at the platforms' (x, y) = ``q[:2]``, against each other and the obstacles.

        Args:
            qs: one configuration (nq_i,) or (1, nq_i) per robot of the scene.

        """
        robots = np.zeros(len(self.scene.robots), dtype=bool)
        obstacles = np.zeros(len(self.scene.obstacles), dtype=bool)
        if not self.robots:
            return robots, obstacles
        q = [np.asarray(qs[i], dtype=float).reshape(1, -1) for i in self.robots]
        pairs, gaps = footprint_gaps(q, self.radii[self.robots], self._environment)
        for (a, b), gap in zip(pairs, gaps[0], strict=True):
            if not gap < 0.0:
                continue
            robots[self.robots[a]] = True
            if isinstance(b, int):
                robots[self.robots[b]] = True
            else:
                obstacles[self.obstacles[int(b.split()[-1])]] = True
        return robots, obstacles


__all__ = ["COLLISION_OPACITY", "COLOR_COLLISION", "DISC_HEIGHT_M", "OBSTACLE_MARGIN_M",
           "CollisionMarks", "footprint_radii"]
