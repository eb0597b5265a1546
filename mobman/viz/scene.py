"""The scene shared by the live viewer and the replay file (paper Fig. 6 conventions).

What is drawn, under ``/mobman``:

- ``robots/<name>/joints/<joint>/<geometry>``: every robot's visual meshes (never the
  collision model); the ``joints/<joint>`` nodes move, the geometries sit still inside them.
- ``formation/prism_<j>/{desired,actual,match}``: the upper triangle of prism ``j``, pink
  for the desired one, yellow for the actual one, orange (and the two others hidden) when
  every vertex of the actual triangle is within ``tol`` of its desired one. Prism ``j`` joins
  robots ``(j, j+1, j+2)`` (0-based; ``prism_triples``), so n robots give n - 2 triangles.
- ``formation/edges/<name>/{desired,actual,match}``: the prism's vertical edge from each
  end-effector down to the ground, same colour rule per vertex.
- ``object/prism_<j>``: the carried object, a thin translucent plate just under the
  end-effectors.
- ``obstacles/<k>``: vertical cylinders and boxes standing on z = 0.
- ``trails/<name>/{ee,platform}`` and ``lasers/<name>``: polylines and laser rays.
- ``collisions/...``: red marks of the robots and obstacles in contact
  (:mod:`mobman.viz.collisions`).

The triangles are moved unit right triangles (:func:`mobman.viz.transforms.triangle_halves`);
the meshes come from :mod:`mobman.viz.geometry`, the checked inputs from
:mod:`mobman.viz.inputs`. This module re-exports the names of those modules that it held
before they were split off.

Only numpy is imported here at module level; meshcat is imported inside the functions that
build meshcat objects, so ``import mobman`` never imports it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mobman.errors import ScenarioError, VizError
from mobman.viz.geometry import (
    geometry_object,
    obstacle_object,
    unit_right_triangle,
    unit_vertical_segment,
)
from mobman.viz.inputs import (
    as_trajectories,
    normalize_obstacles,
    path_segment,
    platform_position,
    robot_node_names,
)
from mobman.viz.transforms import (
    TRS,
    matrix_from_trs,
    quaternion_xyzw,
    segments_trs,
    triangle_halves,
    vertical_edges,
)
from mobman.viz.viewer_page import (
    CAMERA_FOV_DEG,
    CAMERA_JS,
    CAMERA_OFFSET,
    CAMERA_TARGET,
    ROOT,
    camera_js,
    require_meshcat,
    viewer_root,
)

COLOR_DESIRED = 0xFF69B4  # hot pink
COLOR_ACTUAL = 0xFFD700  # gold / yellow
COLOR_MATCH = 0xFF8C00  # dark orange
COLOR_OBJECT = 0x4682B4  # steel blue
COLOR_OBSTACLE = 0x8B7D6B
COLOR_LASER = 0xE02020
ROBOT_PALETTE = (0x1F77B4, 0x2CA02C, 0x9467BD, 0x17BECF, 0x8C564B, 0x7F7F7F, 0xBCBD22)
BACKGROUND_TOP = (0.98, 0.98, 0.98)  # meshcat 0.3.2's viewer wants [0, 1]
BACKGROUND_BOTTOM = (0.78, 0.78, 0.80)
DEFAULT_TOL_M = 0.02
_STATES = ("desired", "actual", "match")


def prism_triples(n_robots: int) -> list[tuple[int, int, int]]:
    """Robot indices (0-based) of every prism of a chain formation.

    Prism 0 is the leader prism (R1, R2, R3); every further robot R_k closes a prism with
    the two robots just before it (paper section 5, reading note §2), i.e. prism j
    joins robots (j, j+1, j+2). Fewer than three robots make no prism.
    """
    if n_robots < 0:
        raise VizError(f"n_robots must be >= 0, got {n_robots}")
    return [(j, j + 1, j + 2) for j in range(max(n_robots - 2, 0))]


def coincident(h: np.ndarray, h_desired: np.ndarray, tol: float = DEFAULT_TOL_M) -> np.ndarray:
    """(..., n) True where an end-effector is within ``tol`` [m] of its desired position."""
    return np.linalg.norm(np.asarray(h) - np.asarray(h_desired), axis=-1) <= tol


@dataclass
class Frames:
    """Node motions and visibilities over T frames.

    Attributes:
        trs: node path -> TRS with (T, 3), (T, 4), (T, 3) arrays.
        visible: node path -> (T,) bool.

    """

    trs: dict[str, TRS] = field(default_factory=dict)
    visible: dict[str, np.ndarray] = field(default_factory=dict)


class FormationScene:
    """Everything drawn for a team of mobile manipulators carrying an object.

    Args:
        robots: objects with ``.name``, ``.model`` (pinocchio Model), ``.visual_model``
            (pinocchio GeometryModel) and ``.ee_position(q)``.
        obstacles: dicts ``{"kind": "cylinder", "center": [x, y], "radius": r, "height": h}``
            or ``{"kind": "box", "center": [x, y], "size": [sx, sy, sz], "yaw": rad}`` [m,
            rad], or mobman obstacle objects.
        tol: distance [m] below which an actual vertex counts as on its desired one.
        object_thickness: thickness of the carried plate [m] (0 or None: no plate).
        edge_radius: radius of the drawn vertical prism edges [m].

    """

    def __init__(
        self,
        robots: Sequence[Any],
        obstacles: Sequence[Any] = (),
        *,
        tol: float = DEFAULT_TOL_M,
        object_thickness: float | None = 0.02,
        edge_radius: float = 0.008,
    ) -> None:
        import pinocchio as pin

        require_meshcat()
        self.robots = list(robots)
        if not self.robots:
            raise VizError("at least one robot is needed")
        for i, robot in enumerate(self.robots):
            for attr in ("model", "visual_model"):
                if not hasattr(robot, attr):
                    raise VizError(f"robot {i} has no attribute {attr!r}")
        if not (tol >= 0.0 and np.isfinite(tol)):
            raise VizError(f"tol must be a finite non-negative distance [m], got {tol}")
        self.tol = float(tol)
        self.obstacles = normalize_obstacles(obstacles)
        self.names = robot_node_names(self.robots)
        self.triples = prism_triples(len(self.robots))
        self.object_thickness = object_thickness or None
        self.edge_radius = float(edge_radius)
        self._data = [robot.model.createData() for robot in self.robots]
        self._pin = pin
        # joints that carry visual geometry, per robot
        self.geometry_joints: list[list[int]] = []
        for robot in self.robots:
            joints = sorted({g.parentJoint for g in robot.visual_model.geometryObjects})
            self.geometry_joints.append(joints)

    # paths ----------------------------------------------------------------
    def robot_path(self, i: int) -> str:
        """Scene path of robot ``i``."""
        return f"{ROOT}/robots/{self.names[i]}"

    def joint_path(self, i: int, joint: int) -> str:
        """Scene path of the moving node of joint ``joint`` of robot ``i``."""
        return f"{self.robot_path(i)}/joints/{path_segment(self.robots[i].model.names[joint])}"

    @staticmethod
    def triangle_path(j: int, state: str) -> str:
        """Scene path of prism ``j``'s triangle in ``state`` (desired, actual, match)."""
        return f"{ROOT}/formation/prism_{j}/{state}"

    def edge_path(self, i: int, state: str) -> str:
        """Scene path of robot ``i``'s vertical prism edge in ``state``."""
        return f"{ROOT}/formation/edges/{self.names[i]}/{state}"

    @staticmethod
    def obstacle_path(k: int) -> str:
        """Scene path of obstacle ``k``."""
        return f"{ROOT}/obstacles/{k}"

    def trail_path(self, i: int, which: str) -> str:
        """Scene path of robot ``i``'s ``ee`` or ``platform`` trail."""
        return f"{ROOT}/trails/{self.names[i]}/{which}"

    def laser_path(self, i: int) -> str:
        """Scene path of robot ``i``'s laser rays."""
        return f"{ROOT}/lasers/{self.names[i]}"

    def robot_color(self, i: int) -> int:
        """Colour of robot ``i``'s trails."""
        return ROBOT_PALETTE[i % len(ROBOT_PALETTE)]

    # building -------------------------------------------------------------
    def build(self, vis: Any) -> None:
        """Send every object of the scene to a meshcat ``Visualizer`` (rooted at ``/``)."""
        import meshcat.geometry as mg

        vis["Background"].set_property("top_color", list(BACKGROUND_TOP))
        vis["Background"].set_property("bottom_color", list(BACKGROUND_BOTTOM))
        for i, robot in enumerate(self.robots):
            for gobj in robot.visual_model.geometryObjects:
                built = geometry_object(gobj)
                if built is None:
                    continue
                mesh, T_extra = built
                node = vis[f"{self.joint_path(i, gobj.parentJoint)}/{path_segment(gobj.name)}"]
                node.set_object(mesh)
                node.set_transform(gobj.placement.homogeneous @ T_extra)
        tri = unit_right_triangle()
        seg = unit_vertical_segment(self.edge_radius)
        colors = {"desired": COLOR_DESIRED, "actual": COLOR_ACTUAL, "match": COLOR_MATCH}
        opacity = {"desired": 0.75, "actual": 0.9, "match": 0.95}
        tri_mesh = {s: mg.Mesh(tri, mg.MeshBasicMaterial(color=colors[s], opacity=opacity[s]))
                    for s in _STATES}
        seg_mesh = {s: mg.Mesh(seg, mg.MeshBasicMaterial(color=colors[s])) for s in _STATES}
        for j in range(len(self.triples)):
            for s in _STATES:
                for k in range(2):
                    vis[f"{self.triangle_path(j, s)}/half_{k}"].set_object(tri_mesh[s])
        for i in range(len(self.robots)):
            for s in _STATES:
                vis[self.edge_path(i, s)].set_object(seg_mesh[s])
        if self.object_thickness and self.triples:
            slab = mg.Mesh(unit_right_triangle(self.object_thickness),
                           mg.MeshLambertMaterial(color=COLOR_OBJECT, opacity=0.45))
            for j in range(len(self.triples)):
                for k in range(2):
                    vis[f"{ROOT}/object/prism_{j}/half_{k}"].set_object(slab)
        for k, obs in enumerate(self.obstacles):
            node = vis[self.obstacle_path(k)]
            material = mg.MeshLambertMaterial(color=COLOR_OBSTACLE)
            shape, T = obstacle_object(obs)
            node.set_object(shape, material)
            node.set_transform(T)

    # motion ---------------------------------------------------------------
    def joint_frames(self, qs: Sequence[np.ndarray]) -> Frames:
        """Motions of every geometry-carrying joint node over T frames.

        Args:
            qs: one (T, nq_i) configuration array per robot.

        """
        pin = self._pin
        out = Frames()
        for i, robot in enumerate(self.robots):
            q_traj = np.asarray(qs[i], dtype=float)
            model, data = robot.model, self._data[i]
            if q_traj.ndim != 2 or q_traj.shape[1] != model.nq:
                raise VizError(
                    f"robot {self.names[i]}: configurations must be (T, {model.nq}), "
                    f"got {q_traj.shape}")
            joints = self.geometry_joints[i]
            n_frames = q_traj.shape[0]
            R = np.empty((len(joints), n_frames, 3, 3))
            p = np.empty((len(joints), n_frames, 3))
            for t in range(n_frames):
                pin.forwardKinematics(model, data, q_traj[t])
                for m, joint in enumerate(joints):
                    R[m, t] = data.oMi[joint].rotation
                    p[m, t] = data.oMi[joint].translation
            quats = quaternion_xyzw(R)
            for m, joint in enumerate(joints):
                out.trs[self.joint_path(i, joint)] = TRS(p[m], quats[m], np.ones_like(p[m]))
        return out

    def formation_frames(self, h: np.ndarray, h_desired: np.ndarray | None) -> Frames:
        """Triangles, vertical edges and carried plate over T frames.

        Args:
            h: (T, n, 3) actual end-effector positions [m].
            h_desired: (T, n, 3) desired end-effector positions [m], or None (no desired
                prism drawn, the actual one stays yellow).

        """
        h = np.asarray(h, dtype=float)
        n = len(self.robots)
        if h.ndim != 3 or h.shape[1:] != (n, 3):
            raise VizError(f"h must be (T, {n}, 3) end-effector positions, got {h.shape}")
        if h_desired is None:
            hd = h
            near = np.zeros(h.shape[:2], dtype=bool)
        else:
            hd = np.asarray(h_desired, dtype=float)
            if hd.shape != h.shape:
                raise VizError(f"h_desired must have the shape of h {h.shape}, got {hd.shape}")
            near = coincident(h, hd, self.tol)
        if not (np.all(np.isfinite(h)) and np.all(np.isfinite(hd))):
            raise VizError("end-effector positions must be finite")
        out = Frames()
        show_desired = h_desired is not None
        for j, (a, b, c) in enumerate(self.triples):
            match = near[:, a] & near[:, b] & near[:, c]
            for s, pts, vis in (("desired", hd, ~match & show_desired), ("actual", h, ~match),
                                ("match", h, match)):
                halves = triangle_halves(pts[:, a], pts[:, b], pts[:, c])
                for k in range(2):
                    out.trs[f"{self.triangle_path(j, s)}/half_{k}"] = TRS(
                        halves.position[:, k], halves.quaternion[:, k], halves.scale[:, k])
                out.visible[self.triangle_path(j, s)] = np.broadcast_to(vis, match.shape)
            if self.object_thickness:
                halves = triangle_halves(h[:, a], h[:, b], h[:, c])
                for k in range(2):
                    normal = matrix_from_trs(TRS(halves.position[:, k], halves.quaternion[:, k],
                                                 np.ones_like(halves.scale[:, k])))[:, :3, 2]
                    scale = halves.scale[:, k].copy()
                    scale[:, 2] = self.object_thickness
                    pos = halves.position[:, k] - normal * (self.object_thickness + 0.01)
                    out.trs[f"{ROOT}/object/prism_{j}/half_{k}"] = TRS(
                        pos, halves.quaternion[:, k], scale)
        for i in range(n):
            for s, pts, vis in (("desired", hd, ~near[:, i] & show_desired),
                                ("actual", h, ~near[:, i]), ("match", h, near[:, i])):
                out.trs[self.edge_path(i, s)] = vertical_edges(pts[:, i])
                out.visible[self.edge_path(i, s)] = np.broadcast_to(vis, near[:, i].shape)
        return out

    def ee_positions(self, qs: Sequence[np.ndarray]) -> np.ndarray:
        """(T, n, 3) end-effector positions [m] from ``robot.ee_position``."""
        cols = []
        for i, robot in enumerate(self.robots):
            if not hasattr(robot, "ee_position"):
                raise VizError(f"robot {self.names[i]} has no ee_position(q); pass h")
            q_traj = np.atleast_2d(np.asarray(qs[i], dtype=float))
            cols.append(np.array([robot.ee_position(q) for q in q_traj]))
        return np.stack(cols, axis=1)

    def platform_positions(self, qs: Sequence[np.ndarray]) -> np.ndarray:
        """(T, n, 3) platform positions on the ground [m]."""
        cols = []
        for i, robot in enumerate(self.robots):
            q_traj = np.atleast_2d(np.asarray(qs[i], dtype=float))
            cols.append(np.array([platform_position(robot, q) for q in q_traj]))
        return np.stack(cols, axis=1)

    @staticmethod
    def set_camera(vis: Any, target: np.ndarray, offset: np.ndarray) -> None:
        """Aim the camera at ``target`` [m] from ``target + offset`` [m] (world frame, z up).

        Sets the helper nodes read by :data:`CAMERA_JS` (both viewer pages include it);
        moving ``camera/target`` later makes the camera follow, keeping the user's orbit.
        """
        T = np.eye(4)
        T[:3, 3] = target
        vis[CAMERA_TARGET].set_transform(T)
        T = np.eye(4)
        T[:3, 3] = offset
        vis[CAMERA_OFFSET].set_transform(T)

    def camera_offset(self, h: np.ndarray) -> np.ndarray:
        """Camera position relative to its target [m], sized to the formation (T, n, 3)."""
        h = np.asarray(h, dtype=float).reshape(-1, len(self.robots), 3)
        spread = float(np.max(np.ptp(h, axis=1)[:, :2])) if h.size else 1.0
        dist = max(3.5, 2.0 * spread + 2.0)
        direction = np.array([0.5, -0.8, 0.55])
        return dist * direction / np.linalg.norm(direction)


__all__ = [
    "BACKGROUND_BOTTOM", "BACKGROUND_TOP", "CAMERA_FOV_DEG", "CAMERA_JS", "CAMERA_OFFSET",
    "CAMERA_TARGET", "COLOR_ACTUAL", "COLOR_DESIRED", "COLOR_LASER", "COLOR_MATCH",
    "COLOR_OBJECT", "COLOR_OBSTACLE", "DEFAULT_TOL_M", "ROBOT_PALETTE", "ROOT", "TRS",
    "FormationScene", "Frames", "ScenarioError", "VizError", "as_trajectories", "camera_js",
    "coincident", "geometry_object", "matrix_from_trs", "normalize_obstacles",
    "platform_position", "prism_triples", "quaternion_xyzw", "require_meshcat",
    "robot_node_names", "segments_trs", "triangle_halves", "vertical_edges", "viewer_root",
]
