"""meshcat objects: robots' visual geometry from Pinocchio, obstacles, and the unit shapes the
scene moves onto triangles and edges.

meshcat is imported inside the functions, never at module level.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

#: three.js cylinders run along y; this turns them to run along z (world up)
Y_TO_Z = ((1.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0))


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
        T[:3, :3] = Y_TO_Z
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


def unit_right_triangle(thickness: float | None = None) -> Any:
    """The triangle (0,0,0), (1,0,0), (0,1,0); with a ``thickness``, a prism of it up to z = 1.

    The prism's height is 1 whatever ``thickness`` is: the scene scales it to the thickness.
    """
    import meshcat.geometry as mg

    if thickness is None:
        return mg.TriangularMeshGeometry([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    v = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1]]
    f = [[0, 2, 1], [3, 4, 5], [0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4], [2, 0, 3],
         [2, 3, 5]]
    return mg.TriangularMeshGeometry(v, f)


def unit_vertical_segment(radius: float) -> Any:
    """An open octagonal tube of ``radius`` [m] from z = 0 to z = 1."""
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


def obstacle_object(obstacle: Mapping[str, Any], margin: float = 0.0) -> tuple[Any, np.ndarray]:
    """The meshcat shape of a checked obstacle dict standing on z = 0, and its 4x4 placement.

    Args:
        obstacle: as :func:`mobman.viz.inputs.normalize_obstacles` returns it.
        margin: grow the shape by this much on every side [m] (overlays drawn over it).

    """
    import meshcat.geometry as mg

    T = np.eye(4)
    if obstacle["kind"] == "cylinder":
        height = obstacle["height"] + 2.0 * margin
        shape = mg.Cylinder(height, obstacle["radius"] + margin)
        T[:3, :3] = Y_TO_Z
        T[:3, 3] = (*obstacle["center"], 0.5 * obstacle["height"])
    else:
        shape = mg.Box(np.asarray(obstacle["size"]) + 2.0 * margin)
        c, s = np.cos(obstacle["yaw"]), np.sin(obstacle["yaw"])
        T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
        T[:3, 3] = (*obstacle["center"], 0.5 * obstacle["size"][2])
    return shape, T


__all__ = ["Y_TO_Z", "geometry_object", "obstacle_object", "unit_right_triangle",
           "unit_vertical_segment"]
