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

Deforming triangles are drawn with rigid motions only (what a viewer animation can
interpolate): a triangle is split along the altitude onto its longest side into two right
triangles, each a rotated and axis-scaled copy of the unit right triangle
``(0,0,0), (1,0,0), (0,1,0)``.

Only numpy is imported here at module level; meshcat is imported inside the functions that
build meshcat objects, so ``import mobman`` never imports it.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from mobman._annotations import resolved_fields
from mobman.errors import ScenarioError, VizError

ROOT = "/mobman"
COLOR_DESIRED = 0xFF69B4  # hot pink
COLOR_ACTUAL = 0xFFD700  # gold / yellow
COLOR_MATCH = 0xFF8C00  # dark orange
COLOR_OBJECT = 0x4682B4  # steel blue
COLOR_OBSTACLE = 0x8B7D6B
COLOR_LASER = 0xE02020
ROBOT_PALETTE = (0x1F77B4, 0x2CA02C, 0x9467BD, 0x17BECF, 0x8C564B, 0x7F7F7F, 0xBCBD22)
BACKGROUND_TOP = (0.98, 0.98, 0.98)  # meshcat 0.3.2's viewer wants [0, 1]
BACKGROUND_BOTTOM = (0.78, 0.78, 0.80)
CAMERA_FOV_DEG = 45.0
DEFAULT_TOL_M = 0.02
CAMERA_TARGET = f"{ROOT}/camera/target"
CAMERA_OFFSET = f"{ROOT}/camera/offset"
_TINY = 1e-9
_STATES = ("desired", "actual", "match")


# meshcat rotates its scene root by -90 deg about x (three.js is y-up) and cancels that
# in /Cameras/default/rotated, so the camera and its orbit target live in three.js world
# coordinates. This script (put in both viewer pages) keeps the orbit target on the node
# CAMERA_TARGET, the camera starting at CAMERA_OFFSET from it, and the user's orbit as is.
CAMERA_JS = """
function mobmanFollowCamera(viewer, THREE) {
  var cam = viewer.camera;
  cam.fov = %(fov)s;
  cam.updateProjectionMatrix();
  var target = viewer.scene_tree.find(%(target)s).object;
  var offset = viewer.scene_tree.find(%(offset)s).object;
  var p = new THREE.Vector3(), o = new THREE.Vector3(), last = null;
  function step() {
    requestAnimationFrame(step);
    if (offset.position.lengthSq() === 0) return;
    target.getWorldPosition(p);
    if (last === null) {
      offset.getWorldPosition(o);
      viewer.controls.target.copy(p);
      cam.position.copy(p).add(o);
      last = p.clone();
    } else if (!p.equals(last)) {
      var d = p.clone().sub(last);
      viewer.controls.target.add(d);
      cam.position.add(d);
      last.copy(p);
    } else {
      return;
    }
    viewer.render();  // now, not next frame (controls.update runs inside)
  }
  step();
}
"""


def camera_js() -> str:
    """Return :data:`CAMERA_JS` filled in; it defines ``mobmanFollowCamera(viewer, THREE)``."""
    import json

    def segments(path: str) -> str:
        return json.dumps(path.strip("/").split("/"))

    return CAMERA_JS % {"fov": CAMERA_FOV_DEG, "target": segments(CAMERA_TARGET),
                        "offset": segments(CAMERA_OFFSET)}


@resolved_fields
class TRS(NamedTuple):
    """Per-frame rigid motion and axis scaling of scene nodes.

    Attributes:
        position: (..., 3) translation [m].
        quaternion: (..., 4) rotation, (x, y, z, w) order as three.js wants it.
        scale: (..., 3) scale along the node's own axes [-].

    """

    position: np.ndarray
    quaternion: np.ndarray
    scale: np.ndarray


def require_meshcat() -> None:
    """Import meshcat once, hiding the DeprecationWarning its ZMQ server module emits.

    Raises:
        VizError: meshcat is not installed.
    """
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning, module="meshcat")
        warnings.filterwarnings("ignore", message=".*zmq.eventloop.ioloop is deprecated.*")
        try:
            import meshcat  # noqa: F401
        except ImportError as err:
            raise VizError("the visualisation needs meshcat (pip install meshcat)") from err


def viewer_root() -> str:
    """Directory of meshcat's built viewer (``index.html``, ``main.min.js``).

    Found without importing ``meshcat.servers.zmqserver`` (which pulls in ZMQ's event loop).
    """
    import importlib.util
    import os

    spec = importlib.util.find_spec("meshcat")
    if spec is None or not spec.submodule_search_locations:
        raise VizError("the meshcat package is not installed (pip install meshcat)")
    root = os.path.join(list(spec.submodule_search_locations)[0], "viewer", "dist")
    if not os.path.isfile(os.path.join(root, "main.min.js")):
        raise VizError(f"meshcat's viewer files are missing from {root}")
    return root


def prism_triples(n_robots: int) -> list[tuple[int, int, int]]:
    """Robot indices (0-based) of every prism of a chain formation.

    Prism 0 is the leader prism (R1, R2, R3); every further robot R_k closes a prism with
    the two robots just before it (paper section 5, README reading note §2), i.e. prism j
    joins robots (j, j+1, j+2). Fewer than three robots make no prism.
    """
    if n_robots < 0:
        raise VizError(f"n_robots must be >= 0, got {n_robots}")
    return [(j, j + 1, j + 2) for j in range(max(n_robots - 2, 0))]


def coincident(h: np.ndarray, h_desired: np.ndarray, tol: float = DEFAULT_TOL_M) -> np.ndarray:
    """(..., n) True where an end-effector is within ``tol`` [m] of its desired position."""
    return np.linalg.norm(np.asarray(h) - np.asarray(h_desired), axis=-1) <= tol


def quaternion_xyzw(R: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions (x, y, z, w) of (..., 3, 3) rotation matrices (Shepperd)."""
    R = np.asarray(R, dtype=float)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    trace = m00 + m11 + m22
    cand = np.stack([trace, m00, m11, m22], axis=-1)
    k = np.argmax(cand, axis=-1)
    q = np.empty(R.shape[:-2] + (4,))
    # k == 0: w largest
    s = np.sqrt(np.maximum(1.0 + trace, _TINY)) * 2.0
    qw = np.stack(
        [(R[..., 2, 1] - R[..., 1, 2]) / s, (R[..., 0, 2] - R[..., 2, 0]) / s,
         (R[..., 1, 0] - R[..., 0, 1]) / s, 0.25 * s], axis=-1)
    s = np.sqrt(np.maximum(1.0 + m00 - m11 - m22, _TINY)) * 2.0
    qx = np.stack(
        [0.25 * s, (R[..., 0, 1] + R[..., 1, 0]) / s, (R[..., 0, 2] + R[..., 2, 0]) / s,
         (R[..., 2, 1] - R[..., 1, 2]) / s], axis=-1)
    s = np.sqrt(np.maximum(1.0 - m00 + m11 - m22, _TINY)) * 2.0
    qy = np.stack(
        [(R[..., 0, 1] + R[..., 1, 0]) / s, 0.25 * s, (R[..., 1, 2] + R[..., 2, 1]) / s,
         (R[..., 0, 2] - R[..., 2, 0]) / s], axis=-1)
    s = np.sqrt(np.maximum(1.0 - m00 - m11 + m22, _TINY)) * 2.0
    qz = np.stack(
        [(R[..., 0, 2] + R[..., 2, 0]) / s, (R[..., 1, 2] + R[..., 2, 1]) / s, 0.25 * s,
         (R[..., 1, 0] - R[..., 0, 1]) / s], axis=-1)
    for idx, cand_q in enumerate((qw, qx, qy, qz)):
        sel = k == idx
        q[sel] = cand_q[sel]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q


def matrix_from_trs(trs: TRS) -> np.ndarray:
    """(..., 4, 4) homogeneous matrices ``[R diag(s), p; 0 1]`` of a :class:`TRS`."""
    x, y, z, w = np.moveaxis(np.asarray(trs.quaternion, dtype=float), -1, 0)
    R = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R * np.asarray(trs.scale)[..., None, :]
    T[..., :3, 3] = trs.position
    T[..., 3, 3] = 1.0
    return T


def triangle_halves(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray) -> TRS:
    """Two right triangles whose union is the triangle (p0, p1, p2), as unit-triangle motions.

    The altitude from the vertex opposite the longest side falls inside that side, at the
    foot f; half ``k`` maps the unit right triangle (right angle at the origin) onto one of
    the two right triangles at f. Both halves share the normal, chosen with n_z >= 0.
    Degenerate triangles get a vanishing scale instead of NaN.

    Args:
        p0: (..., 3) first vertex [m].
        p1: (..., 3) second vertex [m].
        p2: (..., 3) third vertex [m].

    Returns:
        TRS with arrays of shape (..., 2, 3), (..., 2, 4), (..., 2, 3).

    """
    P = np.stack(np.broadcast_arrays(*(np.asarray(p, dtype=float) for p in (p0, p1, p2))), -2)
    lead = P.shape[:-2]
    # side k is opposite vertex k; put the longest side between a and b, apex c.
    side = np.stack([np.linalg.norm(P[..., (k + 2) % 3, :] - P[..., (k + 1) % 3, :], axis=-1)
                     for k in range(3)], -1)
    apex = np.argmax(side, axis=-1)
    take = lambda idx: np.take_along_axis(P, idx[..., None, None], axis=-2)[..., 0, :]  # noqa: E731
    a, b, c = take((apex + 1) % 3), take((apex + 2) % 3), take(apex)
    ab = b - a
    length = np.linalg.norm(ab, axis=-1, keepdims=True)
    u = ab / np.maximum(length, _TINY)
    d = np.sum((c - a) * u, axis=-1, keepdims=True)
    f = a + d * u
    fc = c - f
    height = np.linalg.norm(fc, axis=-1, keepdims=True)
    w = fc / np.maximum(height, _TINY)
    n = np.cross(u, w)
    flip = n[..., 2:3] < 0.0  # reverse the base direction so that the normal points up
    u = np.where(flip, -u, u)
    n = np.where(flip, -n, n)
    leg_a = np.where(flip, length - d, d)  # |f - a'| where a' is the new base start
    leg_b = np.where(flip, d, length - d)
    degenerate = (length[..., 0] < _TINY) | (height[..., 0] < _TINY)
    # half 0: x -> w (altitude), y -> -u (towards a'); half 1: x -> u, y -> w.
    R0 = np.stack([w, -u, n], axis=-1)
    R1 = np.stack([u, w, n], axis=-1)
    R = np.stack([R0, R1], axis=-3)
    scale = np.stack([
        np.concatenate([height, leg_a, np.ones_like(height)], -1),
        np.concatenate([leg_b, height, np.ones_like(height)], -1),
    ], axis=-2)
    eye = np.broadcast_to(np.eye(3), R.shape)
    R = np.where(degenerate[..., None, None, None], eye, R)
    scale = np.where(degenerate[..., None, None], _TINY, np.maximum(scale, _TINY))
    position = np.broadcast_to(f[..., None, :], lead + (2, 3)).copy()
    return TRS(position, quaternion_xyzw(R), scale)


def vertical_edges(points: np.ndarray) -> TRS:
    """Motions of a unit vertical segment (z from 0 to 1) onto ground-to-point edges.

    Args:
        points: (..., 3) upper end points [m]; the lower ends are their ground projections.

    """
    points = np.asarray(points, dtype=float)
    position = points.copy()
    position[..., 2] = 0.0
    scale = np.ones_like(points)
    scale[..., 2] = np.maximum(np.abs(points[..., 2]), _TINY)
    quat = np.zeros(points.shape[:-1] + (4,))
    quat[..., 3] = 1.0
    flip = points[..., 2] < 0.0  # below ground: rotate by pi about x
    quat[flip] = (1.0, 0.0, 0.0, 0.0)
    return TRS(position, quat, scale)


def segments_trs(start: np.ndarray, end: np.ndarray) -> TRS:
    """Motions of the unit segment (0,0,0)-(1,0,0) onto segments start -> end (..., 3) [m]."""
    start = np.asarray(start, dtype=float)
    vec = np.asarray(end, dtype=float) - start
    length = np.linalg.norm(vec, axis=-1, keepdims=True)
    x = vec / np.maximum(length, _TINY)
    helper = np.where(np.abs(x[..., 2:3]) < 0.9, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    y = np.cross(helper, x)
    y /= np.maximum(np.linalg.norm(y, axis=-1, keepdims=True), _TINY)
    z = np.cross(x, y)
    R = np.stack([x, y, z], axis=-1)
    scale = np.concatenate([np.maximum(length, _TINY), np.ones_like(length),
                            np.ones_like(length)], -1)
    return TRS(start.copy(), quaternion_xyzw(R), scale)


# ----------------------------------------------------------------------------- inputs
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


def _segment(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.\-]", "_", name) or "_"


def robot_node_names(robots: Sequence[Any]) -> list[str]:
    """Make unique path segments for the robots (their ``.name``, de-duplicated with ``_<i>``)."""
    names: list[str] = []
    for i, robot in enumerate(robots):
        base = _segment(str(getattr(robot, "name", f"robot{i}")))
        name = base
        if name in names:
            name = f"{base}_{i}"
        names.append(name)
    return names


def platform_position(robot: Any, q: np.ndarray) -> np.ndarray:
    """(x, y, 0) of the platform [m]: ``robot.platform_pose`` if it has one, else q[:2]."""
    pose = robot.platform_pose(q) if hasattr(robot, "platform_pose") else q[:2]
    return np.array([pose[0], pose[1], 0.0])


# ----------------------------------------------------------------------------- meshes
def _color_int(rgb: Sequence[float]) -> int:
    r, g, b = (int(round(255 * min(max(float(c), 0.0), 1.0))) for c in rgb[:3])
    return (r << 16) | (g << 8) | b


_MESH_CACHE: dict[tuple, Any] = {}


def _bvh_arrays(geom: Any) -> tuple[np.ndarray, np.ndarray]:
    vertices = np.asarray(geom.vertices(), dtype=np.float32)
    n_tris = geom.num_tris
    faces = np.empty((n_tris, 3), dtype=np.uint32)
    for i in range(n_tris):
        t = geom.tri_indices(i)
        faces[i] = (t[0], t[1], t[2])
    return vertices, faces


def geometry_object(gobj: Any) -> tuple[Any, np.ndarray] | None:
    """Convert a pinocchio visual ``GeometryObject`` to a meshcat ``Mesh`` and a transform.

    Meshes already loaded by pinocchio (BVH models, scale applied) become compact binary
    triangle meshes; primitives become three.js primitives; other mesh files are read as
    STL/OBJ/DAE with ``meshScale``. Objects are cached by mesh file and colour, so that the
    same mesh shared by several robots is the same object (and is embedded once in a replay).

    Returns:
        ``(mesh, T)`` with T the 4x4 transform to apply inside the geometry's placement, or
        None for an unsupported geometry.

    """
    import meshcat.geometry as mg

    geom = gobj.geometry
    kind = type(geom).__name__
    rgba = np.asarray(gobj.meshColor, dtype=float)
    mesh_path = str(getattr(gobj, "meshPath", "") or "")
    key = (kind, mesh_path if mesh_path else id(geom), tuple(np.round(rgba, 4)),
           tuple(np.round(np.asarray(gobj.meshScale, dtype=float), 6)))
    if mesh_path and key in _MESH_CACHE:
        return _MESH_CACHE[key]
    material = mg.MeshPhongMaterial(color=_color_int(rgba), opacity=float(rgba[3]))
    T = np.eye(4)
    if kind == "Box":
        shape = mg.Box(2.0 * np.asarray(geom.halfSide, dtype=float))
    elif kind == "Sphere":
        shape = mg.Sphere(float(geom.radius))
    elif kind in ("Cylinder", "Capsule", "Cone"):
        length = 2.0 * float(geom.halfLength)
        radius = float(geom.radius)
        if kind == "Capsule":
            length += 2.0 * radius
        if kind == "Cone":
            shape = mg.Cylinder(length, radiusTop=0.0, radiusBottom=radius)
        else:
            shape = mg.Cylinder(length, radius)
        T[:3, :3] = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]  # three.js y -> z
    elif hasattr(geom, "num_tris") and hasattr(geom, "vertices"):
        vertices, faces = _bvh_arrays(geom)
        if faces.size == 0:
            return None
        shape = _compact_mesh(vertices, faces)
    elif mesh_path.lower().endswith((".stl", ".obj", ".dae")):
        loader = {".stl": mg.StlMeshGeometry, ".obj": mg.ObjMeshGeometry,
                  ".dae": mg.DaeMeshGeometry}[mesh_path.lower()[-4:]]
        shape = loader.from_file(mesh_path)
        T[:3, :3] = np.diag(np.asarray(gobj.meshScale, dtype=float))
    else:
        return None
    result = (mg.Mesh(shape, material), T)
    if mesh_path:
        _MESH_CACHE[key] = result
    return result


def _compact_mesh(vertices: np.ndarray, faces: np.ndarray) -> Any:
    """Make a meshcat triangle mesh with float32 vertices and uint16 indices when they fit."""
    import meshcat.geometry as mg
    import umsgpack

    geometry = mg.TriangularMeshGeometry(vertices, faces)
    if len(vertices) >= 65536:
        return geometry
    index = np.ascontiguousarray(faces, dtype=np.uint16).ravel()

    def lower(object_data: Any) -> dict[str, Any]:
        data = mg.TriangularMeshGeometry.lower(geometry, object_data)
        data["data"]["index"] = {"itemSize": 1, "type": "Uint16Array", "normalized": False,
                                 "array": umsgpack.Ext(0x14, index.tobytes())}
        return data

    geometry.lower = lower
    return geometry


def _unit_right_triangle(thickness: float | None = None) -> Any:
    import meshcat.geometry as mg

    if thickness is None:
        return mg.TriangularMeshGeometry([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    v = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1]]
    f = [[0, 2, 1], [3, 4, 5], [0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4], [2, 0, 3],
         [2, 3, 5]]
    return mg.TriangularMeshGeometry(v, f)


def _unit_vertical_segment(radius: float) -> Any:
    import meshcat.geometry as mg

    v, f = [], []
    k = 8
    for i in range(k):
        a = 2 * np.pi * i / k
        v += [[radius * np.cos(a), radius * np.sin(a), 0.0],
              [radius * np.cos(a), radius * np.sin(a), 1.0]]
        j = (i + 1) % k
        f += [[2 * i, 2 * j, 2 * j + 1], [2 * i, 2 * j + 1, 2 * i + 1]]
    return mg.TriangularMeshGeometry(v, f)


# ----------------------------------------------------------------------------- scene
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
        return f"{self.robot_path(i)}/joints/{_segment(self.robots[i].model.names[joint])}"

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
                node = vis[f"{self.joint_path(i, gobj.parentJoint)}/{_segment(gobj.name)}"]
                node.set_object(mesh)
                node.set_transform(gobj.placement.homogeneous @ T_extra)
        tri = _unit_right_triangle()
        seg = _unit_vertical_segment(self.edge_radius)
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
            slab = mg.Mesh(_unit_right_triangle(self.object_thickness),
                           mg.MeshLambertMaterial(color=COLOR_OBJECT, opacity=0.45))
            for j in range(len(self.triples)):
                for k in range(2):
                    vis[f"{ROOT}/object/prism_{j}/half_{k}"].set_object(slab)
        for k, obs in enumerate(self.obstacles):
            node = vis[self.obstacle_path(k)]
            material = mg.MeshLambertMaterial(color=COLOR_OBSTACLE)
            T = np.eye(4)
            if obs["kind"] == "cylinder":
                node.set_object(mg.Cylinder(obs["height"], obs["radius"]), material)
                T[:3, :3] = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]
                T[:3, 3] = (*obs["center"], 0.5 * obs["height"])
            else:
                node.set_object(mg.Box(obs["size"]), material)
                c, s = np.cos(obs["yaw"]), np.sin(obs["yaw"])
                T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
                T[:3, 3] = (*obs["center"], 0.5 * obs["size"][2])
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
