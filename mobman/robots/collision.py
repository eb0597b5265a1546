"""Collision geometry of a mobile manipulator as geoms and STL meshes: what the MuJoCo scene
(:mod:`mobman.world.mujoco_scene`) and the URDF export (:mod:`mobman.robots.export`) are built
from.

:func:`collision_assets` turns the URDF's ``<collision>`` elements (plus mobman's box platform
body, when the spec adds one) into :class:`CollisionGeom` records, each attached to a Pinocchio
joint of ``robot.model``: a scene builder that makes one MuJoCo body per joint puts every geom on
the body of ``geom.joint`` at ``geom.pos`` / ``geom.quat``. The joints and placements are
Pinocchio's own (``buildGeomFromUrdfString``, ``buildReducedModel``, ``appendModel``, as for the
visual model in :mod:`mobman.robots.visual`), so the geoms follow the locked joints and the mount.

Meshes: MuJoCo reads STL/OBJ (not COLLADA) and collides with each mesh's convex hull, so every
collision mesh is loaded with trimesh, scaled, replaced by its convex hull, and exported as binary
STL (vertices in float32). A hull with more than ``max_faces`` triangles is replaced by a bounding
polytope (the intersection of support half-spaces along the hull's largest facets' normals, its
principal axes and evenly spread directions), which still contains the mesh: a warning gives the
volume added. Empty or flat meshes are skipped with a warning. Conversions are cached per
(file, mtime, size, scale, max_faces), so building many robots of one kind converts each mesh
once.

Only mesh paths that :func:`mobman.robots.urdf_check.read_urdf` resolved (the absolute paths of
``robot._xml``) are read, and Pinocchio never opens a collision mesh here (it sees a placeholder
box in its place). Unreadable or corrupt meshes raise :class:`mobman.errors.URDFError`.

Naming: geoms on the platform's yaw joint (``mobman_base_yaw``: the platform box, links fixed to
the URDF root, locked wheels) are called ``platform_<name>``, the others ``arm_<name>``, where
``<name>`` is Pinocchio's ``<link>_<index>`` (the box: ``platform_mobman_body``); names are unique
within one robot (a scene with several robots must prefix them). Mesh assets are named
``<robot name>_<geom name>``: write ``<mesh name="N" file="N.stl"/>`` (MuJoCo picks the format
from the file's extension) and give ``{"N.stl": bytes}`` to ``MjModel.from_xml_string``. For
car-like platforms no wheel is added (the scene builder adds its own).
"""

from __future__ import annotations

import io
import os
import re
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple
from xml.etree import ElementTree as ET

import numpy as np
import pinocchio as pin

from mobman.errors import URDFError
from mobman.robots.urdf_check import ALLOWED_MESH_EXTENSIONS, MAX_DAE_BYTES, _read_bounded

if TYPE_CHECKING:
    from mobman.robots.model import MobileManipulator

__all__ = ["CollisionAssets", "CollisionGeom", "collision_assets"]

PLATFORM_PREFIX = "platform_"
"""Name prefix of the geoms on the platform's yaw joint."""
ARM_PREFIX = "arm_"
"""Name prefix of the geoms on the arm's joints."""
PLATFORM_RGBA = (0.35, 0.35, 0.4, 1.0)
ARM_RGBA = (0.85, 0.55, 0.2, 1.0)
MAX_MESH_BYTES = MAX_DAE_BYTES
"""Largest mesh file read [bytes]."""

_YAW_JOINT = "mobman_base_yaw"
_PLATFORM_BOX = "mobman_body"
# half-extents of the placeholder box that stands for a mesh in Pinocchio's geometry model
_PLACEHOLDER = (0.0123456789, 0.0234567891, 0.0345678912)
_PLACEHOLDER_SIZE = " ".join(repr(2 * h) for h in _PLACEHOLDER)
_NAME_RE = re.compile(r"[^A-Za-z0-9_]")
_FLATNESS = 1e-9  # a hull of volume <= _FLATNESS * diagonal^3 is degenerate


@dataclass(frozen=True)
class CollisionGeom:
    """One collision geom, in the frame of a Pinocchio joint of ``robot.model``.

    Attributes:
        joint: joint id in ``robot.model`` the geom moves with (never 0, nor the platform's
            x / y joints).
        name: unique name within the robot (``platform_...`` on the yaw joint, ``arm_...``).
        link: the URDF link it belongs to (``mobman_platform`` for the added box).
        kind: ``"box"``, ``"sphere"``, ``"cylinder"``, ``"capsule"`` or ``"mesh"``.
        size: MuJoCo's size for the kind: box half-extents; sphere radius; cylinder and capsule
            radius, half-length (along z); ``()`` for a mesh [m].
        pos: position in the joint frame [m], (3,), read-only.
        quat: orientation in the joint frame, MuJoCo's (w, x, y, z) with w >= 0, (4,), read-only.
        mesh: key of :attr:`CollisionAssets.meshes` for kind ``"mesh"``, else ``None``.
        rgba: a colour.

    """

    joint: int
    name: str
    link: str
    kind: str
    size: tuple[float, ...]
    pos: np.ndarray
    quat: np.ndarray
    mesh: str | None
    rgba: tuple[float, float, float, float]


@dataclass(frozen=True)
class CollisionAssets:
    """What :func:`collision_assets` returns.

    Attributes:
        geoms: the geoms, in Pinocchio's geometry-model order (platform box first).
        meshes: asset name -> binary STL bytes of a convex mesh (at most ``max_faces``
            triangles); the file (or ``from_xml_string`` asset) is ``<name>.stl``.
        warnings: what was simplified or skipped, naming the files.

    """

    geoms: list[CollisionGeom]
    meshes: dict[str, bytes]
    warnings: list[str]


class _MeshRef(NamedTuple):
    path: str
    scale: tuple[float, float, float]
    where: str


@dataclass(frozen=True)
class _Converted:
    """A converted mesh (``stl`` is None when it was skipped)."""

    stl: bytes | None
    faces_in: int
    faces_hull: int
    faces_out: int
    warnings: tuple[str, ...]


_CACHE: dict[tuple, _Converted] = {}
_CACHE_LOCK = threading.Lock()
_CACHE_MAX = 1024


def collision_assets(robot: MobileManipulator, max_faces: int = 2000) -> CollisionAssets:
    """Collision geoms and STL mesh assets of ``robot`` for a MuJoCo scene (module docstring).

    Args:
        robot: the robot; geoms refer to joints of ``robot.model``.
        max_faces: most triangles of a mesh asset (>= 12).

    Raises:
        URDFError: a collision mesh cannot be read or is corrupt, or the geometry does not
            match the robot's model.

    """
    if isinstance(max_faces, bool) or not isinstance(max_faces, int) or max_faces < 12:
        raise ValueError(f"max_faces must be an integer >= 12, got {max_faces!r}")
    source = str(robot._source)
    xml, refs = _placeholder_xml(robot)
    gmodel = _geometry_model(robot, xml)
    model = robot.model
    yaw = model.getJointId(_YAW_JOINT)
    robot_tag = _sanitise(robot.name)
    geoms: list[CollisionGeom] = []
    meshes: dict[str, bytes] = {}
    warnings: list[str] = []
    used: set[str] = set()
    found: set[tuple[str, int]] = set()
    for obj in gmodel.geometryObjects:
        jid = int(obj.parentJoint)
        if jid < yaw:
            raise URDFError(source, f"collision geometry {obj.name!r} is not on the robot")
        on_platform = jid == yaw
        prefix = PLATFORM_PREFIX if on_platform else ARM_PREFIX
        if obj.name == "mobman_platform_body":
            link, ref = "mobman_platform", None
            name = _unique(prefix + _PLATFORM_BOX, used)
        else:
            link, _, index = obj.name.rpartition("_")
            ref = refs.get((link, int(index))) if index.isdigit() else None
            if ref is not None:
                found.add((link, int(index)))
            name = _unique(prefix + _sanitise(obj.name), used)
        kind, size = _shape(obj.geometry, ref is not None, source, obj.name)
        mesh_name = None
        if ref is not None:
            conv = _convert(ref, max_faces, source)
            warnings.extend(conv.warnings)
            if conv.stl is None:
                continue
            mesh_name = f"{robot_tag}_{name}"
            meshes[mesh_name] = conv.stl
        M = obj.placement
        q = pin.Quaternion(M.rotation).normalized()
        quat = np.array([q.w, q.x, q.y, q.z])
        if quat[0] < 0:
            quat = -quat
        pos = M.translation.copy()
        pos.flags.writeable = quat.flags.writeable = False
        geoms.append(CollisionGeom(
            joint=jid, name=name, link=link, kind=kind, size=size, pos=pos, quat=quat,
            mesh=mesh_name,
            rgba=PLATFORM_RGBA if on_platform else ARM_RGBA,
        ))
    if found != set(refs):
        missing = sorted(refs[k].where for k in set(refs) - found)
        raise URDFError(source, f"collision meshes missing from Pinocchio's model: {missing}")
    return CollisionAssets(geoms, meshes, warnings)


# ---------------------------------------------------------------------------- Pinocchio


def _placeholder_xml(robot: MobileManipulator) -> tuple[str, dict[tuple[str, int], _MeshRef]]:
    """``robot._xml`` with every collision mesh replaced by a placeholder box, and the meshes.

    The map key is (link, index of the ``<collision>`` in the link), Pinocchio's object name
    ``<link>_<index>``.
    """
    from defusedxml.ElementTree import fromstring

    root = fromstring(robot._xml, forbid_dtd=True, forbid_entities=True, forbid_external=True)
    refs: dict[tuple[str, int], _MeshRef] = {}
    for link in root.findall("link"):
        lname = link.get("name", "")
        for i, col in enumerate(link.findall("collision")):
            geometry = col.find("geometry")
            mesh = geometry.find("mesh") if geometry is not None else None
            if mesh is None:
                continue
            scale = tuple(float(s) for s in (mesh.get("scale") or "1 1 1").split())
            refs[(lname, i)] = _MeshRef(
                mesh.get("filename", ""), scale, f"link {lname!r} <collision> #{i}"
            )
            geometry.remove(mesh)
            ET.SubElement(geometry, "box", size=_PLACEHOLDER_SIZE)
    return ET.tostring(root, encoding="unicode"), refs


def _geometry_model(robot: MobileManipulator, xml: str) -> pin.GeometryModel:
    """Collision GeometryModel of ``xml`` matching ``robot.model`` joint for joint."""
    import coal

    from mobman.robots.spec import mount_placement

    source = str(robot._source)
    try:
        arm = pin.buildModelFromXML(xml)
        arm_geom = pin.buildGeomFromUrdfString(arm, xml, pin.GeometryType.COLLISION)
    except (RuntimeError, ValueError) as exc:
        raise URDFError(source, f"collision geometry could not be loaded: {exc}") from exc
    if robot._lock_ids:
        arm, geoms = pin.buildReducedModel(arm, [arm_geom], robot._lock_ids, robot._q_lock)
        arm_geom = geoms[0]
    base, fid = robot._platform_model()
    base_geom = pin.GeometryModel()
    body = robot.spec.platform_body
    if body is not None:
        size = np.asarray(body.get("size", (0.6, 0.5, 0.3)), dtype=float)
        base_geom.addGeometryObject(pin.GeometryObject(
            "mobman_platform_body", base.getJointId(_YAW_JOINT),
            pin.SE3(np.eye(3), np.array([0.0, 0.0, size[2] / 2])), coal.Box(*size),
        ))
    model, geom = pin.appendModel(
        base, arm, base_geom, arm_geom, fid, mount_placement(robot.spec.mount)
    )
    if model.nq != robot.model.nq or list(model.names) != list(robot.model.names):
        raise URDFError(source, "collision model does not match the kinematic model")
    return geom


def _shape(geometry, is_mesh: bool, source: str, name: str) -> tuple[str, tuple[float, ...]]:
    import coal

    if is_mesh:
        if not (isinstance(geometry, coal.Box)
                and np.allclose(geometry.halfSide, _PLACEHOLDER, rtol=0, atol=1e-12)):
            raise URDFError(source, f"collision geometry {name!r}: mesh placeholder not found")
        return "mesh", ()
    if isinstance(geometry, coal.Box):
        return "box", tuple(float(h) for h in geometry.halfSide)
    if isinstance(geometry, coal.Sphere):
        return "sphere", (float(geometry.radius),)
    if isinstance(geometry, coal.Capsule):
        return "capsule", (float(geometry.radius), float(geometry.halfLength))
    if isinstance(geometry, coal.Cylinder):
        return "cylinder", (float(geometry.radius), float(geometry.halfLength))
    raise URDFError(
        source, f"collision geometry {name!r}: unsupported shape {type(geometry).__name__}"
    )


def _sanitise(name: str) -> str:
    return _NAME_RE.sub("_", name)


def _unique(name: str, used: set[str]) -> str:
    out, k = name, 1
    while out in used:
        k += 1
        out = f"{name}_{k}"
    used.add(out)
    return out


# ---------------------------------------------------------------------------- meshes


def _convert(ref: _MeshRef, max_faces: int, source: str) -> _Converted:
    """Convex (bounded) STL of one mesh file, from the cache when the file did not change."""
    path = ref.path
    shown = f"{ref.where} mesh {path}"
    if (not os.path.isabs(path) or os.path.realpath(path) != path
            or not path.lower().endswith(ALLOWED_MESH_EXTENSIONS)):
        raise URDFError(source, f"{shown}: not a mesh path resolved by the URDF checker")
    try:
        st = os.stat(path)
    except OSError as exc:
        raise URDFError(source, f"{shown}: cannot open: {exc.strerror or exc}") from exc
    key = (path, st.st_mtime_ns, st.st_size, ref.scale, max_faces)
    hit = _CACHE.get(key)
    if hit is not None:
        return hit
    data = _read_bounded(path, MAX_MESH_BYTES, source, shown)
    conv = _hull_stl(_vertices(data, path, shown, source), ref.scale, max_faces, shown)
    with _CACHE_LOCK:
        if len(_CACHE) >= _CACHE_MAX:
            _CACHE.clear()
        _CACHE[key] = conv
    return conv


def _vertices(data: bytes, path: str, shown: str, source: str) -> tuple[np.ndarray, int]:
    """The vertices used by triangles (unscaled) and the triangle count, loaded by trimesh."""
    import trimesh

    ext = os.path.splitext(path)[1].lower()
    if ext == ".dae":
        body = data[3:] if data.startswith(b"\xef\xbb\xbf") else data
        if not body.lstrip().startswith(b"<") or b"<!DOCTYPE" in body or b"<!ENTITY" in body:
            raise URDFError(source, f"{shown}: not a plain COLLADA XML file (no DTD allowed)")
    try:
        mesh = trimesh.load(io.BytesIO(data), file_type=ext[1:], force="mesh", process=False)
        faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
        vertices = np.asarray(mesh.vertices, dtype=float).reshape(-1, 3)
        points = vertices[np.unique(faces)] if len(faces) else np.empty((0, 3))
    except Exception as exc:  # trimesh and its loaders raise anything
        raise URDFError(
            source, f"{shown}: cannot be read as a {ext[1:]} mesh: {type(exc).__name__}: {exc}"
        ) from exc
    if ext == ".stl" and not len(faces) and not _empty_ascii_stl(data):
        raise URDFError(source, f"{shown}: corrupt STL (neither binary nor ASCII STL)")
    if not np.all(np.isfinite(points)):
        raise URDFError(source, f"{shown}: non-finite vertex coordinates")
    return points, len(faces)


def _empty_ascii_stl(data: bytes) -> bool:
    """Whether ``data`` is an ASCII STL without facets (``solid x`` ... ``endsolid x``)."""
    tokens = data.lower().split()
    return (bool(tokens) and tokens[0] == b"solid" and b"endsolid" in tokens[-2:]
            and b"facet" not in tokens)


def _hull_stl(
    loaded: tuple[np.ndarray, int], scale: tuple[float, ...], max_faces: int, shown: str
) -> _Converted:
    import trimesh

    points, n_faces = loaded
    if not len(points):
        return _Converted(None, 0, 0, 0, (f"{shown}: no triangles, skipped",))
    points = points * np.asarray(scale, dtype=float)
    diag = float(np.linalg.norm(points.max(0) - points.min(0)))
    try:
        with np.errstate(invalid="ignore", divide="ignore"):
            hull = trimesh.convex.convex_hull(points)
            volume = float(hull.volume)
    except Exception:  # qhull refuses flat or degenerate input
        hull, volume = None, 0.0
    if hull is None or len(points) < 4 or not volume > _FLATNESS * diag**3:
        return _Converted(
            None, n_faces, 0, 0, (f"{shown}: zero volume (flat or degenerate), skipped",)
        )
    faces_hull = len(hull.faces)
    warnings: tuple[str, ...] = ()
    if faces_hull > max_faces:
        hull, how = _bounded(hull, max_faces)
        warnings = (
            f"{shown}: convex hull has {faces_hull} faces > max_faces={max_faces}: replaced by "
            f"{how} of {len(hull.faces)} faces containing it (volume "
            f"+{100 * (hull.volume / volume - 1):.2f} %)",
        )
    stl = trimesh.exchange.stl.export_stl(hull)
    return _Converted(stl, n_faces, faces_hull, len(hull.faces), warnings)


def _bounded(hull, max_faces: int):
    """A convex polytope of at most ``max_faces`` triangles containing ``hull``.

    K half-spaces make a polytope of at most ``2K - 4`` vertices, ``4K - 12`` triangles; their
    normals are the hull's principal axes (so it is bounded), the normals of its largest facets
    and a Fibonacci sphere; each plane touches the hull. Falls back to the box along the
    principal axes.
    """
    import trimesh
    from scipy.spatial import HalfspaceIntersection

    vertices = np.asarray(hull.vertices)
    centre = vertices.mean(axis=0)
    axes = np.linalg.eigh(np.cov((vertices - centre).T))[1].T
    try:
        k = (max_faces + 12) // 4
        normals = np.asarray(hull.face_normals)
        areas = np.asarray(hull.area_faces)
        if len(hull.facets):
            single = np.ones(len(normals), dtype=bool)
            single[np.concatenate(hull.facets)] = False
            normals = np.vstack([np.asarray(hull.facets_normal), normals[single]])
            areas = np.concatenate([np.asarray(hull.facets_area), areas[single]])
        largest = normals[np.argsort(-areas)[: (k - 6) // 2]]
        directions = np.vstack([axes, -axes, largest, _fibonacci(k - 6 - len(largest))])
        support = (vertices @ directions.T).max(axis=0)
        hs = HalfspaceIntersection(np.c_[directions, -support], centre)
        out = trimesh.convex.convex_hull(hs.intersections)
        if 0 < len(out.faces) <= max_faces and out.volume >= hull.volume * (1 - 1e-9):
            return out, "a bounding polytope"
    except Exception:  # qhull failures fall back to the box
        pass
    local = vertices @ axes.T
    lo, hi = local.min(axis=0), local.max(axis=0)
    corners = np.array([[(lo, hi)[b >> i & 1][i] for i in range(3)] for b in range(8)])
    return trimesh.convex.convex_hull(corners @ axes), "its oriented bounding box"


def _fibonacci(n: int) -> np.ndarray:
    """``n`` nearly evenly spread unit vectors."""
    if n <= 0:
        return np.empty((0, 3))
    i = np.arange(n) + 0.5
    polar = np.arccos(1 - 2 * i / n)
    azimuth = np.pi * (1 + 5**0.5) * i
    return np.c_[np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar), np.cos(polar)]
