"""Tests of mobman.robots.collision: collision geoms and convex STL meshes (MuJoCo, URDF export)."""

from __future__ import annotations

import io
import os
import struct

import mujoco
import numpy as np
import pinocchio as pin
import pytest
import trimesh
from scipy.spatial import ConvexHull, cKDTree

import mobman
from mobman import mujoco_assets as ma
from mobman.errors import URDFError
from mobman.robots.catalog import BUNDLED
from mobman.robots.collision import CollisionAssets, collision_assets

KINDS = {"box": 3, "sphere": 1, "cylinder": 2, "capsule": 2, "mesh": 0}
NAMES = list(BUNDLED)

# ------------------------------------------------------------------------- helpers

_ROBOTS: dict = {}


def bundled(name: str):
    """(robot, assets, Pinocchio's collision GeometryModel with the real meshes), cached."""
    if name not in _ROBOTS:
        robot = mobman.load_robot(name)
        _ROBOTS[name] = (robot, collision_assets(robot), ma._geometry_model(robot, robot._xml))
    return _ROBOTS[name]


def expected_name(robot, obj) -> str:
    yaw = robot.model.getJointId("mobman_base_yaw")
    prefix = "platform_" if obj.parentJoint == yaw else "arm_"
    return prefix + ("mobman_body" if obj.name == "mobman_platform_body" else obj.name)


def stl_vertices(data: bytes) -> np.ndarray:
    mesh = trimesh.load(io.BytesIO(data), file_type="stl", process=False)
    return np.asarray(mesh.vertices)


def geom_pose(g) -> pin.SE3:
    w, x, y, z = g.quat
    return pin.SE3(pin.Quaternion(w, x, y, z).toRotationMatrix(), np.asarray(g.pos))


def mjcf(assets: CollisionAssets) -> str:
    """One static body per geom, at the geom's pose in its joint frame."""
    meshes = "".join(f'<mesh name="{k}" file="{k}.stl"/>' for k in assets.meshes)
    bodies = []
    for g in assets.geoms:
        pos = " ".join(repr(float(v)) for v in g.pos)
        quat = " ".join(repr(float(v)) for v in g.quat)
        shape = f'mesh="{g.mesh}"' if g.kind == "mesh" else (
            'size="' + " ".join(repr(s) for s in g.size) + '"'
        )
        rgba = " ".join(repr(c) for c in g.rgba)
        bodies.append(
            f'<body name="{g.name}" pos="{pos}" quat="{quat}">'
            f'<geom name="{g.name}" type="{g.kind}" {shape} rgba="{rgba}"/></body>'
        )
    return f"<mujoco><asset>{meshes}</asset><worldbody>{''.join(bodies)}</worldbody></mujoco>"


def mj_assets(assets: CollisionAssets) -> dict[str, bytes]:
    return {f"{k}.stl": v for k, v in assets.meshes.items()}


INERTIAL = (
    '<inertial><mass value="1"/>'
    '<inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>'
)


def tiny_robot(tmp_path, meshes, check_meshes=False):
    """A one-joint arm on an omni box platform whose link 'a' has these collision meshes.

    ``meshes``: (filename relative to the URDF, scale or None) pairs.
    """
    cols = "".join(
        f'<collision><origin xyz="0.1 0 0.2" rpy="0.3 0 0"/><geometry>'
        f'<mesh filename="{f}"{" scale=" + repr(s) if s else ""}/></geometry></collision>'
        for f, s in meshes
    )
    xml = (
        '<robot name="tiny"><link name="base"/>'
        f'<link name="a">{INERTIAL}<collision><geometry><sphere radius="0.05"/></geometry>'
        f"</collision>{cols}</link>"
        '<joint name="j" type="revolute"><parent link="base"/><child link="a"/>'
        '<limit lower="-1" upper="1" effort="10" velocity="2"/></joint></robot>'
    )
    path = tmp_path / "tiny.urdf"
    path.write_text(xml)
    return mobman.load_robot({
        "urdf": str(path), "platform": "omni", "end_effector": "a", "name": "tiny",
        "mount": {"xyz": [0, 0, 0.3]}, "platform_body": {"mass": 10, "size": [0.4, 0.4, 0.2]},
        "check_meshes": check_meshes,
    })


def write_mesh(path, mesh) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(mesh.export(file_type=path.suffix[1:].lower()))


# ------------------------------------------------------------------ bundled robots


@pytest.mark.parametrize("name", NAMES)
def test_geoms_are_on_robot_joints(name):
    robot, assets, _ = bundled(name)
    model = robot.model
    yaw = model.getJointId("mobman_base_yaw")
    assert assets.geoms
    assert len({g.name for g in assets.geoms}) == len(assets.geoms)
    for g in assets.geoms:
        assert yaw <= g.joint < model.njoints
        assert g.name.startswith("platform_" if g.joint == yaw else "arm_")
        assert len(g.size) == KINDS[g.kind] and all(s > 0 for s in g.size)
        assert g.pos.shape == (3,) and abs(np.linalg.norm(g.quat) - 1) < 1e-12
        assert (g.mesh in assets.meshes) if g.kind == "mesh" else g.mesh is None
        assert g.name.replace("_", "").isalnum()
    assert set(assets.meshes) == {g.mesh for g in assets.geoms if g.mesh}
    for key, data in assets.meshes.items():
        assert key.startswith(name.replace("-", "_") + "_") and key.replace("_", "").isalnum()
        assert len(data) == 84 + 50 * struct.unpack_from("<I", data, 80)[0]  # binary STL
    if robot.spec.platform_body is not None:
        box = assets.geoms[0]
        assert (box.name, box.joint, box.kind) == ("platform_mobman_body", yaw, "box")
        size = robot.spec.platform_body["size"]
        np.testing.assert_allclose(box.size, np.asarray(size) / 2)
        np.testing.assert_allclose(box.pos, [0, 0, size[2] / 2])
    # no wheel is added for a car-like platform
    if robot.platform.kind == "carlike":
        steer = model.getJointId("mobman_steer")
        assert all(g.joint != steer for g in assets.geoms)


@pytest.mark.parametrize("name", NAMES)
def test_meshes_load_in_mujoco_at_the_geom_pose(name):
    _, assets, _ = bundled(name)
    m = mujoco.MjModel.from_xml_string(mjcf(assets), mj_assets(assets))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    assert m.ngeom == len(assets.geoms) and m.nmesh == len(assets.meshes)
    for g in assets.geoms:
        if g.kind != "mesh":
            continue
        mid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_MESH, g.mesh)
        assert m.mesh_facenum[mid] <= 2000
        # MuJoCo re-centres the mesh, but the geom's pose is the mesh file's frame
        gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g.name)
        start, n = m.mesh_vertadr[mid], m.mesh_vertnum[mid]
        world = d.geom_xpos[gid] + m.mesh_vert[start:start + n] @ d.geom_xmat[gid].reshape(3, 3).T
        M = geom_pose(g)
        ours = stl_vertices(assets.meshes[g.mesh]) @ M.rotation.T + M.translation
        assert cKDTree(ours).query(world)[0].max() < 1e-6
        assert cKDTree(world).query(ours)[0].max() < 1e-6


@pytest.mark.parametrize("name", NAMES)
def test_hulls_contain_pinocchios_meshes(name):
    import coal

    robot, assets, gmodel = bundled(name)
    by_name = {g.name: g for g in assets.geoms}
    for obj in gmodel.geometryObjects:
        if not isinstance(obj.geometry, coal.BVHModelBase):
            continue
        g = by_name[expected_name(robot, obj)]
        original = np.asarray(obj.geometry.vertices())  # what Pinocchio collides with
        extreme = original[ConvexHull(original).vertices]
        asset = ConvexHull(stl_vertices(assets.meshes[g.mesh]))
        outside = extreme @ asset.equations[:, :3].T + asset.equations[:, 3]
        assert outside.max() < 1e-6, (obj.name, outside.max())
        assert asset.volume >= ConvexHull(original).volume * (1 - 1e-6)
        assert len(asset.simplices) <= 2000


@pytest.mark.parametrize("name", NAMES)
def test_world_placements_equal_pinocchios(name):
    robot, assets, gmodel = bundled(name)
    model = robot.model
    assert [g.name for g in assets.geoms] == [
        expected_name(robot, o) for o in gmodel.geometryObjects
    ]
    rng = np.random.default_rng(7)
    lo = np.maximum(model.lowerPositionLimit, -3.0)
    hi = np.minimum(model.upperPositionLimit, 3.0)
    q = rng.uniform(lo, hi)
    data, gdata = model.createData(), gmodel.createData()
    pin.forwardKinematics(model, data, q)
    pin.updateGeometryPlacements(model, data, gmodel, gdata)
    for i, (g, obj) in enumerate(zip(assets.geoms, gmodel.geometryObjects, strict=True)):
        assert g.joint == obj.parentJoint
        oMg = data.oMi[g.joint] * geom_pose(g)
        np.testing.assert_allclose(oMg.translation, gdata.oMg[i].translation, atol=1e-12)
        np.testing.assert_allclose(oMg.rotation, gdata.oMg[i].rotation, atol=1e-12)


def test_paper_robot_is_primitives_only():
    _, assets, _ = bundled("paper")
    assert assets.meshes == {} and assets.warnings == []
    assert {g.kind for g in assets.geoms} <= {"box", "cylinder", "sphere", "capsule"}


def test_bundled_warnings_are_simplifications_only():
    for name in NAMES:
        _, assets, _ = bundled(name)
        for w in assets.warnings:
            assert "replaced by a bounding polytope" in w, w
    assert not bundled("panda-omni")[1].warnings
    assert len(bundled("z1-omni")[1].warnings) == 2


def test_cache_converts_each_mesh_once():
    robot = bundled("ur5-unicycle")[0]
    a = collision_assets(robot)
    b = collision_assets(mobman.load_robot("ur5-unicycle"))
    assert a.meshes.keys() == b.meshes.keys()
    assert all(a.meshes[k] is b.meshes[k] for k in a.meshes)


# ------------------------------------------------------------------ small robots


def test_mesh_pose_scale_and_cache_invalidation(tmp_path):
    box = trimesh.creation.box(extents=(0.1, 0.2, 0.3))
    write_mesh(tmp_path / "meshes" / "box.stl", box)
    robot = tiny_robot(tmp_path, [("meshes/box.stl", None), ("meshes/box.stl", "2 -1 1")])
    assets = collision_assets(robot)
    assert assets.warnings == []
    sphere, one, two = assets.geoms[1:]
    assert sphere.kind == "sphere" and sphere.size == (0.05,)
    assert one.name == "arm_a_1" and two.name == "arm_a_2"
    np.testing.assert_allclose(one.pos, [0.1, 0, 0.2])
    np.testing.assert_allclose(geom_pose(one).rotation, pin.rpy.rpyToMatrix(0.3, 0, 0))
    ext = [np.ptp(stl_vertices(assets.meshes[g.mesh]), axis=0) for g in (one, two)]
    np.testing.assert_allclose(ext[0], [0.1, 0.2, 0.3], atol=1e-7)
    np.testing.assert_allclose(ext[1], [0.2, 0.2, 0.3], atol=1e-7)
    # a changed file is converted again
    path = tmp_path / "meshes" / "box.stl"
    write_mesh(path, trimesh.creation.box(extents=(0.4, 0.2, 0.3)))
    os.utime(path, ns=(1, 1))
    again = collision_assets(robot)
    ext = np.ptp(stl_vertices(again.meshes[again.geoms[2].mesh]), axis=0)
    np.testing.assert_allclose(ext, [0.4, 0.2, 0.3], atol=1e-7)


def test_dae_mesh_is_converted(tmp_path):
    write_mesh(tmp_path / "m" / "c.dae", trimesh.creation.cylinder(radius=0.05, height=0.2))
    assets = collision_assets(tiny_robot(tmp_path, [("m/c.dae", None)]))
    g = assets.geoms[-1]
    assert g.kind == "mesh" and g.mesh == "tiny_arm_a_1"
    np.testing.assert_allclose(np.ptp(stl_vertices(assets.meshes[g.mesh]), axis=0),
                               [0.1, 0.1, 0.2], atol=1e-6)


def test_big_hull_is_bounded(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.1)  # 5120 faces
    write_mesh(tmp_path / "meshes" / "s.stl", sphere)
    robot = tiny_robot(tmp_path, [("meshes/s.stl", None)])
    for max_faces, how in ((300, "bounding polytope"), (12, "")):
        assets = collision_assets(robot, max_faces=max_faces)
        (w,) = assets.warnings
        assert "s.stl" in w and "5120 faces" in w and how in w
        hull = ConvexHull(stl_vertices(assets.meshes[assets.geoms[-1].mesh]))
        assert len(hull.simplices) <= max_faces
        assert (sphere.vertices @ hull.equations[:, :3].T + hull.equations[:, 3]).max() < 1e-7
    with pytest.raises(ValueError, match="max_faces"):
        collision_assets(robot, max_faces=11)


def test_missing_mesh_is_a_urdf_error(tmp_path):
    with pytest.raises(URDFError, match="missing.stl"):
        tiny_robot(tmp_path, [("meshes/missing.stl", None)], check_meshes=True)
    robot = tiny_robot(tmp_path, [("meshes/missing.stl", None)])
    with pytest.raises(URDFError, match=r"missing\.stl: cannot open") as err:
        collision_assets(robot)
    assert err.value.source.endswith("tiny.urdf")


@pytest.mark.parametrize("content", [
    os.urandom(300),
    b"\0" * 80 + struct.pack("<I", 100) + b"\0" * 50,  # truncated binary STL
    b"solid x\n facet normal 0 0 1\n outer loop\n vertex 0 0\n",
    b"not an stl at all",
])
def test_corrupt_stl_is_a_urdf_error(tmp_path, content):
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "bad.stl").write_bytes(content)
    robot = tiny_robot(tmp_path, [("meshes/bad.stl", None)], check_meshes=True)
    with pytest.raises(URDFError, match=r"bad\.stl"):
        collision_assets(robot)


def test_dae_swapped_for_a_dtd_after_the_check_is_refused(tmp_path):
    path = tmp_path / "m" / "c.dae"
    write_mesh(path, trimesh.creation.box())
    robot = tiny_robot(tmp_path, [("m/c.dae", None)], check_meshes=True)
    text = path.read_text()
    head, rest = text.split("?>", 1) if text.startswith("<?xml") else ("", text)
    path.write_text(
        (head + "?>" if head else "")
        + '<!DOCTYPE c [<!ENTITY s SYSTEM "/etc/passwd">]>' + rest
    )
    with pytest.raises(URDFError, match="no DTD"):
        collision_assets(robot)


def test_empty_and_flat_meshes_are_skipped_with_a_warning(tmp_path):
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "empty.stl").write_text("solid e\nendsolid e\n")
    flat = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], [[0, 1, 2], [1, 3, 2]])
    write_mesh(tmp_path / "meshes" / "flat.stl", flat)
    write_mesh(tmp_path / "meshes" / "box.stl", trimesh.creation.box())
    robot = tiny_robot(tmp_path, [("meshes/empty.stl", None), ("meshes/flat.stl", None),
                                  ("meshes/box.stl", None)])
    assets = collision_assets(robot)
    assert [g.name for g in assets.geoms] == ["platform_mobman_body", "arm_a_0", "arm_a_3"]
    assert len(assets.warnings) == 2
    assert "empty.stl" in assets.warnings[0] and "no triangles" in assets.warnings[0]
    assert "flat.stl" in assets.warnings[1] and "zero volume" in assets.warnings[1]
    mujoco.MjModel.from_xml_string(mjcf(assets), mj_assets(assets))
