"""The URDF export: each bundled robot's file loads in yourdfpy, Pinocchio and MuJoCo, and its
end-effector placement equals mobman's at random configurations (1e-9)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest
import yourdfpy

from mobman import MobmanError
from mobman.robots.catalog import BUNDLED, load_robot
from mobman.robots.export import SLIDER_MASS_KG, _inertial, export_urdf

TOL = 1e-9


def random_configuration(robot, rng: np.random.Generator) -> np.ndarray:
    lo = np.maximum(robot.lower, -3.0)
    hi = np.minimum(robot.upper, 3.0)
    return rng.uniform(lo, hi)


@pytest.fixture(scope="module", params=sorted(BUNDLED))
def exported(request, tmp_path_factory):
    robot = load_robot(request.param)
    out = tmp_path_factory.mktemp(request.param) / f"{request.param}.urdf"
    return robot, export_urdf(robot, out)


def test_the_file_and_its_meshes_are_written(exported):
    robot, e = exported
    assert e.path.is_file()
    assert all(m.is_file() and m.suffix == ".stl" and m.parent.name == f"{e.path.stem}_meshes"
               for m in e.meshes)
    assert e.joints == [robot.model.names[j] for j in range(1, robot.model.njoints)]
    xml = e.path.read_text()
    assert ".dae" not in xml and "fusestatic" in xml


def test_yourdfpy_loads_it_and_places_the_end_effector_as_mobman(exported):
    robot, e = exported
    u = yourdfpy.URDF.load(str(e.path), build_collision_scene_graph=True,
                           load_collision_meshes=True)
    assert not u.errors
    assert u.base_link == "mobman_origin"
    assert set(u.actuated_joint_names) == set(e.joints)
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = random_configuration(robot, rng)
        u.update_cfg({name: q[robot.model.joints[robot.model.getJointId(name)].idx_q]
                      for name in e.joints})
        T = u.get_transform(e.end_effector, "mobman_origin")
        h = robot.kinematics(q).h
        M = robot.data.oMf[robot.ee_frame_id]
        np.testing.assert_allclose(T[:3, 3], h, atol=TOL)
        np.testing.assert_allclose(T[:3, :3], M.rotation, atol=TOL)


def pinocchio_q(model: pin.Model, robot, q: np.ndarray) -> np.ndarray:
    """mobman's q in the configuration space of Pinocchio's model of the file (continuous
    joints take cos, sin)."""
    out = pin.neutral(model)
    for name in robot.model.names[1:]:
        j = model.joints[model.getJointId(name)]
        val = q[robot.model.joints[robot.model.getJointId(name)].idx_q]
        if j.nq == 2:
            out[j.idx_q:j.idx_q + 2] = np.cos(val), np.sin(val)
        else:
            out[j.idx_q] = val
    return out


def test_pinocchio_loads_it_with_the_same_end_effector_placement_and_inertias(exported):
    robot, e = exported
    model = pin.buildModelFromUrdf(str(e.path))
    geom = pin.buildGeomFromUrdf(model, str(e.path), pin.GeometryType.COLLISION,
                                 package_dirs=[str(e.path.parent)])
    assert geom.ngeoms > 0
    assert model.nv == robot.model.nv
    data = model.createData()
    fid = model.getFrameId(e.end_effector)
    rng = np.random.default_rng(2)
    for _ in range(10):
        q = random_configuration(robot, rng)
        pin.framesForwardKinematics(model, data, pinocchio_q(model, robot, q))
        h = robot.kinematics(q).h
        M = robot.data.oMf[robot.ee_frame_id]
        np.testing.assert_allclose(data.oMf[fid].translation, h, atol=TOL)
        np.testing.assert_allclose(data.oMf[fid].rotation, M.rotation, atol=TOL)
    # the arm's masses are mobman's; the platform sliders add SLIDER_MASS_KG each
    total = sum(i.mass for i in model.inertias)
    expected = sum(i.mass for i in robot.model.inertias) + 2 * SLIDER_MASS_KG
    assert total == pytest.approx(expected, rel=1e-12)


def test_mujoco_loads_it_and_places_the_end_effector_as_mobman(exported):
    robot, e = exported
    m = mujoco.MjModel.from_xml_path(str(e.path))
    d = mujoco.MjData(m)
    assert m.njnt == len(e.joints)
    assert m.ngeom > 0
    body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, e.end_effector)
    assert body >= 0
    rng = np.random.default_rng(3)
    for _ in range(10):
        q = random_configuration(robot, rng)
        for name in e.joints:
            jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
            d.qpos[m.jnt_qposadr[jid]] = q[robot.model.joints[robot.model.getJointId(name)].idx_q]
        mujoco.mj_kinematics(m, d)
        h = robot.kinematics(q).h
        M = robot.data.oMf[robot.ee_frame_id]
        np.testing.assert_allclose(d.xpos[body], h, atol=TOL)
        np.testing.assert_allclose(d.xmat[body].reshape(3, 3), M.rotation, atol=TOL)
    # one step of physics stays finite (the inertias are accepted and usable)
    mujoco.mj_step(m, d)
    assert np.all(np.isfinite(d.qacc))


def test_inertias_violating_the_triangle_inequality_are_raised_and_reported():
    # a rod-like body given a too small third moment (I1 + I2 < I3), as some URDFs have
    R = pin.rpy.rpyToMatrix(0.3, -0.2, 1.1)
    inertia = pin.Inertia(2.0, np.array([0.1, 0.0, 0.2]),
                          R @ np.diag([1e-3, 2e-3, 5e-3]) @ R.T)
    warnings: list[str] = []
    out = _inertial(inertia, "rod", warnings)
    lam = np.sort(np.linalg.eigvalsh(out.inertia))
    assert lam[0] + lam[1] >= lam[2]
    np.testing.assert_allclose(lam[2], 5e-3, rtol=1e-12)  # the largest moment is kept
    np.testing.assert_allclose(out.origin[:3, 3], [0.1, 0.0, 0.2])
    assert out.mass == 2.0
    assert len(warnings) == 1 and warnings[0].startswith("link 'rod': principal moments")
    # an acceptable inertia is written as it is, without a warning
    ok = pin.Inertia(1.0, np.zeros(3), np.diag([1e-2, 2e-2, 2.5e-2]))
    assert np.array_equal(_inertial(ok, "box", warnings).inertia, ok.inertia)
    assert len(warnings) == 1


def test_every_moving_link_of_every_export_is_acceptable_to_mujoco(exported):
    robot, e = exported
    model = pin.buildModelFromUrdf(str(e.path))
    for inertia in model.inertias[1:]:
        lam = np.sort(np.linalg.eigvalsh(inertia.inertia))
        assert inertia.mass > 0 and lam[0] > 0 and lam[0] + lam[1] >= lam[2] * (1 - 1e-12)


def test_bad_arguments_are_refused_naming_them(tmp_path):
    with pytest.raises(MobmanError, match="unknown robot 'papr'"):
        export_urdf("papr", tmp_path / "x.urdf")
    with pytest.raises(MobmanError, match=r"must end in \.urdf"):
        export_urdf("paper", tmp_path / "x.xml")
    with pytest.raises(MobmanError, match="does not exist"):
        export_urdf("paper", tmp_path / "nowhere" / "x.urdf")
    with pytest.raises(MobmanError, match="expected a MobileManipulator"):
        export_urdf(42, tmp_path / "x.urdf")  # type: ignore[arg-type]


def run_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mobman", *args], capture_output=True,
                          text=True, timeout=300, cwd=cwd)


@pytest.mark.slow  # every robot through the CLI: the library call is tested robot by robot
def test_cli_robots_show_and_export(tmp_path):
    p = run_cli("robots", "show", "paper")
    assert p.returncode == 0, p.stderr
    for word in ("urdf", "mount", "platform", "end-effector", "locked joints", "home",
                 "servo", "footprint", "velocity limits"):
        assert word in p.stdout, word
    p = run_cli("robots", "show", "panda-omni", "--json")
    assert p.returncode == 0, p.stderr
    info = json.loads(p.stdout)
    assert info["platform"]["kind"] == "omni"
    assert info["platform"]["body"] == {"mass": 35.0, "size": [0.6, 0.6, 0.3]}
    assert info["locked_joints"] == {"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0}
    assert len(info["servo"]["H"]) == info["nv"]
    p = run_cli("robots", "export", "z1-omni", str(tmp_path / "z1.urdf"))
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "z1.urdf").is_file() and "z1.urdf" in p.stdout
    p = run_cli("robots", "show", "papr")
    assert p.returncode == 2 and "unknown robot 'papr'" in p.stderr
    p = run_cli("robots", "export", "paper", str(tmp_path / "x.txt"))
    assert p.returncode == 2 and "must end in .urdf" in p.stderr
    p = run_cli("robots", "--json")
    assert p.returncode == 0 and {r["name"] for r in json.loads(p.stdout)} == set(BUNDLED)
