"""Tests of the MuJoCo plant (mobman.world.mujoco_plant, mobman.world.mujoco_scene) against
mobman's own.

- the rigid-body terms: MuJoCo's mass matrix and bias forces restricted to planar platform
  motion against Pinocchio's ``crba`` / ``rnea`` for every bundled robot;
- open-loop drives of a unicycle, a car-like and an omni platform on both plants;
- experiment 1 closed on MuJoCo; the rigid object (forces at rest, the closed loop);
- contacts with an obstacle and between robots; the laser; the written scene.

Numbers quoted in comments were measured with MuJoCo 4.0.1 / Pinocchio 4.1.0.
"""

from __future__ import annotations

import json
import math

import mujoco
import numpy as np
import pinocchio as pin
import pytest
from conftest import EXAMPLES, experiment1_dict

import mobman
from mobman.experiments.runner import build_simulation, run_scenario
from mobman.experiments.scenario import Scenario, load_scenario
from mobman.world.environment import BoxObstacle, CylinderObstacle, Environment
from mobman.world.mujoco_plant import MujocoPlant
from mobman.world.mujoco_scene import LASER_HEIGHT_M
from mobman.world.pinocchio_plant import PinocchioPlant
from mobman.world.sensing import LaserRangefinder

ROBOTS = ["paper", "tiago", "ur5-unicycle", "panda-omni", "kinova-carlike", "z1-omni"]
DT_PLANT, DT_CONTROL = 0.001, 0.01
G = 9.81
#: arm hold of the open-loop drives: v_arm = -K_ARM (theta - theta_0), the same law on both
#: plants (with zero arm rates the arms sag under gravity, see test_unicycle_arm_rates_zero)
K_ARM = 5.0


def _jid(m: mujoco.MjModel, name: str) -> int:
    return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)


def _bid(m: mujoco.MjModel, name: str) -> int:
    return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)


def _full_m(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    return M


def _chassis_pose(plant: MujocoPlant, i: int = 0) -> tuple[np.ndarray, float]:
    """The chassis' true world position and yaw, from MuJoCo's body pose."""
    b = plant._robots[i]["body"]
    w, _, _, z = plant.data.xquat[b]
    return plant.data.xpos[b].copy(), 2.0 * math.atan2(z, w)


# ---------------------------------------------------------------------------- 1. M and b
def _random_state(robot, rng) -> tuple[np.ndarray, np.ndarray]:
    """A random configuration (arm and steering within their limits) and joint velocity."""
    q = robot.neutral()
    q[:2] = rng.uniform(-3.0, 3.0, 2)
    q[2] = rng.uniform(-math.pi, math.pi)
    lo, hi = robot.lower.copy(), robot.upper.copy()
    free = ~robot.position_limited
    lo[free], hi[free] = -math.pi, math.pi
    q[3:] = rng.uniform(lo[3:], hi[3:])
    return q, rng.uniform(-1.0, 1.0, robot.nq)


def _set_state(plant: MujocoPlant, robot, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """MuJoCo's qpos / qvel from Pinocchio's (q, q_dot), chassis level; returns S (qvel = S
    q_dot): free joint linear velocity in the world frame, angular in the body frame; wheel
    hinges at rest; steering and arm one to one.
    """
    m, d = plant.model, plant.data
    r, idx = plant._robots[0], plant.scene.robots[0]
    S = np.zeros((m.nv, robot.nq))
    d.qpos[:] = m.qpos0
    qa, va = r["qa"], r["va"]
    if r["omni"]:
        d.qpos[qa : qa + 3] = q[:3]
        S[va, 0] = S[va + 1, 1] = S[va + 2, 2] = 1.0
    else:
        d.qpos[qa : qa + 7] = (q[0], q[1], 0.0, math.cos(q[2] / 2), 0.0, 0.0, math.sin(q[2] / 2))
        S[va, 0] = S[va + 1, 1] = S[va + 5, 2] = 1.0
    for k, name in enumerate(([idx.steer] if idx.steer else []) + idx.arm_joints):
        j = _jid(m, name)
        d.qpos[m.jnt_qposadr[j]] = q[3 + k]
        S[m.jnt_dofadr[j], 3 + k] = 1.0
    d.qvel[:] = S @ qd
    d.qacc[:] = 0.0
    return S


def _rigid_body_errors_for(robot) -> float:
    """The largest relative error of MuJoCo's planar mass matrix against crba for ``robot``."""
    plant = MujocoPlant([robot], [robot.neutral()], DT_PLANT)
    m, d = plant.model, plant.data
    rng = np.random.default_rng(0)
    q, qd = _random_state(robot, rng)
    S = _set_state(plant, robot, q, qd)
    mujoco.mj_forward(m, d)
    M_mj = S.T @ _full_m(m, d) @ S - np.diag(S.T @ m.dof_armature)
    M_pin = pin.crba(robot.model, robot.model.createData(), q)
    M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T
    return float(np.abs(M_mj - M_pin).max() / np.abs(M_pin).max())


def _rigid_body_errors(name: str) -> dict:
    """Relative errors of S^T M S - armature vs crba and of S^T qfrc_bias vs rnea at three
    random configurations, and the tendon armature's share of S^T M S.
    """
    robot = mobman.load_robot(name)
    plant = MujocoPlant([robot], [robot.neutral()], DT_PLANT)
    m, d = plant.model, plant.data
    pm, pd = robot.model, robot.model.createData()
    rng = np.random.default_rng(sum(map(ord, name)))
    out = {"M": [], "b": [], "tendon": [], "armature": None,
           "mass": float(m.body_mass[m.body_rootid == plant._robots[0]["body"]].sum())}
    for _ in range(3):
        q, qd = _random_state(robot, rng)
        S = _set_state(plant, robot, q, qd)
        mujoco.mj_forward(m, d)
        M = _full_m(m, d)
        armature = S.T @ m.dof_armature
        M_mj = S.T @ M @ S - np.diag(armature)
        b_mj = S.T @ d.qfrc_bias
        # the wheels' rotor inertia (the u servo's D) lives on the wheel hinges only
        wheels = [int(m.jnt_dofadr[_jid(m, plant.scene.robots[0].prefix + w)])
                  for w in ("wl", "wr", "wf") if _jid(m, plant.scene.robots[0].prefix + w) >= 0]
        out["tendon"].append(float(np.abs(S[wheels]).max()) if wheels else 0.0)
        M_pin = pin.crba(pm, pd, q)
        M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T
        b_pin = pin.rnea(pm, pd, q, qd, np.zeros(robot.nq))
        out["M"].append(float(np.abs(M_mj - M_pin).max() / np.abs(M_pin).max()))
        out["b"].append(float(np.abs(b_mj - b_pin).max() / np.abs(b_pin).max()))
        out["armature"] = armature
    out["robot"] = robot
    return out


@pytest.mark.parametrize("name", ROBOTS)
def test_mass_matrix_and_bias_match_pinocchio(name):
    # measured max relative errors (M, b): paper 1.9e-16, 7.9e-16; tiago 1.5e-16, 1.6e-16;
    # ur5-unicycle 2.9e-16, 6.6e-16; panda-omni 3.9e-16, 1.2e-15; kinova-carlike 4.1e-16,
    # 5.3e-16; z1-omni 3.4e-16, 5.6e-15 (the wheels taken out of the chassis exactly)
    e = _rigid_body_errors(name)
    robot = e["robot"]
    assert max(e["M"]) <= 1e-9, e["M"]
    assert max(e["b"]) <= 1e-9, e["b"]
    # the whole robot weighs what the controller's model says
    assert e["mass"] == pytest.approx(sum(i.mass for i in robot.model.inertias), rel=1e-12)
    # the wheels' rotor inertia cannot enter S^T M S: the wheel velocities are 0 in S
    assert max(e["tendon"]) == 0.0
    # the armature taken out is mobman's D: arm joints and steering one to one, the omni's
    # slides their mean, nothing on the free joint
    D = robot.servo.D
    expected = np.zeros(robot.nq)
    if robot.platform.kind == "omni":
        expected[:3] = (np.mean(D[:2]), np.mean(D[:2]), D[2])
    elif robot.platform.kind == "carlike":
        expected[3] = D[1]
    expected[robot.nq_p :] = D[robot.nv_p :]
    np.testing.assert_allclose(e["armature"], expected, rtol=1e-12, atol=0.0)


@pytest.mark.parametrize("name", ["paper", "kinova-carlike"])
def test_platform_servo_armature_under_rolling(name):
    """The u servo's D as the driven wheels' rotor inertia: under rolling, the reflected inertia
    of u is D_u exactly; of omega (unicycle) D_u b^2 / 4, a per-wheel drive's; no coupling.
    """
    robot = mobman.load_robot(name)
    plant = MujocoPlant([robot], [robot.neutral()], DT_PLANT)
    m, d = plant.model, plant.data
    mujoco.mj_forward(m, d)
    assert not np.any(m.tendon_armature)
    wheels = [int(m.jnt_dofadr[_jid(m, plant.scene.robots[0].prefix + w)]) for w in ("wl", "wr")]
    J = np.zeros((m.ntendon, m.nv))
    mujoco.mju_sparse2dense(J, d.ten_J, m.ten_J_rownnz, m.ten_J_rowadr, m.ten_J_colind)
    W = np.linalg.pinv(J[:, wheels])  # rolling wheel rates of unit tendon (mobility) velocities
    np.testing.assert_allclose(J[:, wheels] @ W, np.eye(m.ntendon), atol=1e-12)
    reflected = W.T @ np.diag(m.dof_armature[wheels]) @ W
    D = robot.servo.D
    assert reflected[0, 0] == pytest.approx(D[0], rel=1e-12)
    if m.ntendon == 2:
        from mobman.world.mujoco_scene import wheel_spec

        b = wheel_spec(robot).track
        assert reflected[1, 1] == pytest.approx(D[0] * b**2 / 4, rel=1e-12)
        assert abs(reflected[0, 1]) < 1e-12 * D[0]


# ---------------------------------------------------------------------------- 2. open loop
def _drive(robot, cmd, duration: float, q0=None, patch=None) -> dict:
    """The same platform command ``cmd(t)`` (arm held by K_ARM) on both plants, 10 ms periods."""
    q0 = robot.neutral() if q0 is None else q0
    plants = [PinocchioPlant([robot], [q0], DT_PLANT), MujocoPlant([robot], [q0], DT_PLANT)]
    if patch is not None:
        patch(plants[1])
    n = int(round(duration / DT_CONTROL))
    poses = np.zeros((2, n + 1, robot.nq))
    vels = np.zeros((2, n + 1, robot.nv))
    yaw_rate = np.zeros(n + 1)  # MuJoCo's chassis yaw rate (world frame)
    for k in range(n + 1):
        for j, p in enumerate(plants):
            (q,), (v,) = p.measure()
            poses[j, k], vels[j, k] = q, v
        res = np.zeros(6)
        mj = plants[1]
        mujoco.mj_objectVelocity(mj.model, mj.data, mujoco.mjtObj.mjOBJ_BODY,
                                 mj._robots[0]["body"], res, 0)
        yaw_rate[k] = res[2]
        if k == n:
            break
        t = k * DT_CONTROL
        for j, p in enumerate(plants):
            v = np.zeros(robot.nv)
            v[: robot.nv_p] = cmd(t)
            v[robot.nv_p :] = -K_ARM * (poses[j, k, robot.nq_p :] - q0[robot.nq_p :])
            p.step([v], t, DT_CONTROL)
    dpos = np.hypot(*(poses[0, :, :2] - poses[1, :, :2]).T)
    dyaw = np.abs(poses[0, :, 2] - poses[1, :, 2])
    return {"q": poses, "v": vels, "yaw_rate": yaw_rate, "dpos": dpos, "dyaw": dyaw,
            "t": np.arange(n + 1) * DT_CONTROL, "plant": plants[1]}


def test_unicycle_open_loop_matches_reference_plant():
    robot = mobman.load_robot("paper")
    r = _drive(robot, lambda t: (0.2, 0.1), 15.0)
    # a 1.4 rad arc of 2.86 m: measured max 7.23 mm / 2.57 mrad (6.49 / 2.71 with the paper
    # URDF before its current mend), growing steadily
    arc = np.sum(np.hypot(*np.diff(r["q"][0, :, :2], axis=0).T))
    assert arc > 2.8
    assert r["dpos"].max() < 0.015
    assert r["dyaw"].max() < 0.0055
    assert r["plant"].contacts() == []


def test_unicycle_arm_rates_zero_until_the_arm_lands():
    # with zero arm rates the paper robot's arm sags under gravity (pure velocity servos): on
    # MuJoCo it comes to rest on its own platform at 2.78 s (contacts paper-paper, 0.2 mm) while
    # on Pinocchio's plant it swings on through. Before the arm lands the two plants agree to
    # the displayed millimetre (arm and platform)
    robot = mobman.load_robot("paper")
    q0 = robot.neutral()
    plants = [PinocchioPlant([robot], [q0], DT_PLANT), MujocoPlant([robot], [q0], DT_PLANT)]
    for k in range(250):
        for p in plants:
            p.step([np.array([0.2, 0.1, 0.0, 0.0, 0.0])], k * DT_CONTROL, DT_CONTROL)
    assert not plants[1].contacts()  # not landed yet
    (qa,), _ = plants[0].measure()
    (qb,), _ = plants[1].measure()
    assert np.linalg.norm(qa[3:] - q0[3:]) > 0.3  # the arm sagged (the same in both)
    np.testing.assert_allclose(qb[3:], qa[3:], atol=2e-3)
    assert np.hypot(*(qa[:2] - qb[:2])) < 0.005
    assert abs(qa[2] - qb[2]) < 0.0024


def _steer(t: float) -> tuple[float, float]:
    """u = 0.2 m/s; steering at 0.2 rad/s for 1.1 s (phi reaches 0.196 rad), then held."""
    return 0.2, (0.2 if t < 1.1 - 1e-9 else 0.0)


def _check_carlike(r: dict, robot) -> None:
    phi = r["q"][:, -1, 3]
    assert 0.18 < phi[0] < 0.21
    assert abs(phi[1] - phi[0]) < 0.002
    assert r["dpos"].max() < 0.012
    assert r["dyaw"].max() < 0.007
    steady = r["t"] >= 4.0
    u, ph = r["v"][1, steady, 0], r["q"][1, steady, 3]
    np.testing.assert_allclose(r["yaw_rate"][steady], u * np.tan(ph) / robot.platform.wheelbase,
                               rtol=0.0, atol=5e-5)


def test_carlike_open_loop_matches_reference_plant():
    robot = mobman.load_robot("kinova-carlike")
    _check_carlike(_drive(robot, _steer, 10.0), robot)


def test_omni_open_loop_matches_reference_plant():
    robot = mobman.load_robot("panda-omni")
    r = _drive(robot, lambda t: (0.1, 0.1, 0.2), 10.0)
    # measured 3.70 mm / 0.05 mrad after 10 s (4.70 mm after 15 s): the slides' armature acts
    # on world-frame accelerations, mobman's D on body-frame ones (a D omega x v difference)
    np.testing.assert_allclose(r["q"][1, -1, robot.nq_p :], r["q"][0, -1, robot.nq_p :],
                               atol=1e-3)
    assert r["dpos"].max() < 0.005
    assert r["dyaw"].max() < 0.005


@pytest.mark.parametrize("name", ["paper", "kinova-carlike", "panda-omni"])
def test_initial_pose_is_the_chassis_pose(name):
    robot = mobman.load_robot(name)
    q0 = robot.neutral()
    q0[:3] = (1.0, 2.0, 0.5)
    plant = MujocoPlant([robot], [q0], DT_PLANT)
    (q,), _ = plant.measure()
    np.testing.assert_allclose(q[:3], q0[:3], atol=1e-12)
    xpos, yaw = _chassis_pose(plant)
    np.testing.assert_allclose(xpos[:2], q0[:2], atol=1e-9)
    assert yaw == pytest.approx(q0[2], abs=1e-9)


# ---------------------------------------------------------------------------- 3. experiment 1
def test_experiment1_on_mujoco():
    sc = load_scenario(EXAMPLES / "paper_experiment1.toml", ["plant.engine=mujoco"])
    sim = build_simulation(sc)
    res = sim.run()
    assert res.completed, res.stop_reason
    after = res.t >= sc.data["analysis"]["transient_s"] - 1e-12
    assert sc.data["analysis"]["transient_s"] == 15.0 and after.sum() > 4000
    err = np.abs(res.r_tilde[after]).max(axis=0)
    angles = sim.formation.formation.angle_mask
    # measured: 10.66 mm (p) / 10.01 mrad (beta); mobman's plant 10.29 mm / 9.98 mrad (before
    # the paper URDF's current mend 9.43 / 9.39 and 9.25 / 9.41)
    assert err[~angles].max() < 0.02
    assert err[angles].max() < 0.02
    # no contact between robots or with the floor (measured: none at all)
    assert sim.plant.contacts() == []
    assert res.info["contacts"] == []


# ---------------------------------------------------------------------------- 4. rigid object
MASS = 3.0
T_ATTACH = 20.0


@pytest.fixture(scope="module")
def at_rest():
    """Experiment 1's team holding a constant centroid pose on MuJoCo (at rest by 20 s), the
    3 kg rigid object attached at 20 s, then 1 s more.
    """
    d = experiment1_dict(
        duration=T_ATTACH + 1.0, plant={"engine": "mujoco"},
        payload={"model": "rigid", "mass": MASS, "attach_time": T_ATTACH},
        trajectory={"kind": "line", "start": [3.56, 6.0], "velocity": [0.0, 0.0],
                    "psi": math.pi / 2},
    )
    sim = build_simulation(Scenario.from_dict(d, "rigid-at-rest", EXAMPLES))
    res = sim.run()
    return sim, res


def test_rigid_object_at_rest_carries_its_weight(at_rest):
    sim, res = at_rest
    assert res.completed, res.stop_reason
    before = res.t < T_ATTACH - 1e-9
    # at rest before the attach: measured |v| <= 1.3e-4
    for v in res.v:
        assert np.abs(v[before][-10:]).max() < 1e-3
    F = sim.plant.end_effector_forces()
    assert F.shape == (3, 3) and np.all(np.isfinite(F))
    total = F.sum(axis=0)
    # measured |sum| = (0.045, 0.006, 29.457) N for m g = 29.43 N (0.09 %)
    assert abs(total[2]) == pytest.approx(MASS * G, rel=0.01)
    assert np.hypot(total[0], total[1]) < 0.01 * MASS * G
    # the object hangs where it was put: its weight is shared (each 9.74 .. 9.95 N)
    assert np.all(np.abs(F[:, 2]) > 0.2 * MASS * G)
    assert sim.plant.contacts() == []


def test_end_effector_forces_push_the_object_up(at_rest):
    sim, _ = at_rest
    plant = sim.plant
    total = plant.end_effector_forces().sum(axis=0)
    va = plant._object["va"]
    np.testing.assert_allclose(total, plant.data.qfrc_constraint[va : va + 3], atol=1e-9)
    assert total[2] == pytest.approx(MASS * G, rel=0.01)


def test_rigid_object_closed_loop(tmp_path):
    d = experiment1_dict(duration=25.0, plant={"engine": "mujoco"},
                         payload={"model": "rigid", "mass": MASS, "attach_time": T_ATTACH})
    sc = Scenario.from_dict(d, "rigid-closed-loop", EXAMPLES)
    summary = run_scenario(sc, tmp_path, plots=False, replay=False)
    assert summary["completed"], summary["stop_reason"]
    assert summary["plant"] == "mujoco"
    ts = np.load(tmp_path / "timeseries.npz")
    t, f = ts["t"], ts["internal_force"]
    assert f.shape == t.shape
    assert np.all(np.isnan(f[t < T_ATTACH - 1e-9]))
    assert np.all(np.isfinite(f[t >= T_ATTACH - 1e-9]))
    # measured: 16.7 N just after the attach (t = 20 s; the object taken with the hands'
    # motion), 10.6 N at the end of the run (the hands' formation errors squeezing the object)
    fi = summary["internal_force_n"]
    assert set(fi) == {"max", "rms"}
    assert 0.0 < fi["rms"] <= fi["max"] < 120.0
    assert fi["max"] == pytest.approx(np.nanmax(f), rel=1e-12)
    assert np.nanmax(f[t >= T_ATTACH + 0.05]) < 30.0
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["internal_force_n"] == pytest.approx(fi)
    # 8. the run folder holds the simulated scene, which loads as the plant's model
    model = mujoco.MjModel.from_xml_path(str(tmp_path / "scene.xml"))
    plant_model = build_simulation(sc).plant.model
    for k in ("nq", "nv", "nu", "ngeom", "neq", "nbody"):
        assert getattr(model, k) == getattr(plant_model, k), k


# ---------------------------------------------------------------------------- 5./6. contacts
def _front_extent(plant: MujocoPlant, i: int = 0) -> float:
    """How far the chassis' body geoms (box corners) reach forward of its origin [m]."""
    m = plant.model
    front = 0.0
    for g in np.flatnonzero(m.geom_bodyid == plant._robots[i]["body"]):
        if m.geom_type[g] != mujoco.mjtGeom.mjGEOM_BOX:
            continue
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, m.geom_quat[g])
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        x = m.geom_pos[g][0] + (corners * m.geom_size[g]) @ R.reshape(3, 3)[0]
        front = max(front, float(x.max()))
    return front


def test_robot_driven_into_an_obstacle_is_stopped_and_reported():
    robot = mobman.load_robot("paper")
    c, R = 1.0, 0.15
    env = Environment([CylinderObstacle((c, 0.0), R, 0.2)])
    q0 = robot.neutral()
    plant = MujocoPlant([robot], [q0], DT_PLANT, environment=env)
    front = _front_extent(plant)
    assert front == pytest.approx(0.22)  # the paper robot's platform box
    xs = []
    for k in range(800):
        (q,), _ = plant.measure()
        v = np.zeros(robot.nv)
        v[0] = 0.3
        v[2:] = -K_ARM * (q[3:] - q0[3:])
        plant.step([v], k * DT_CONTROL, DT_CONTROL)
        xs.append(plant.measure()[0][0][0])
    touch = c - R - front
    # measured: x at most 0.63193 (touch at 0.63), contact from 2.41 s to the end, 1.98 mm deep
    assert max(xs) < touch + 0.005
    assert xs[-1] > touch - 0.005  # it went as far as the obstacle let it
    events = plant.contacts()
    assert [e["between"] for e in events] == [[robot.name, "obstacle 0"]]
    e = events[0]
    assert 2.0 < e["t_start"] < 3.0 and e["t_end"] == pytest.approx(8.0)
    assert 0.0 < e["max_penetration_m"] < 0.02


def test_two_robots_driven_into_each_other():
    a, b = mobman.load_robot("paper"), mobman.load_robot("paper")
    a.name, b.name = "A", "B"
    qa, qb = a.neutral(), b.neutral()
    qb[:3] = (1.2, 0.0, math.pi)
    plant = MujocoPlant([a, b], [qa, qb], DT_PLANT)
    q0 = [qa, qb]
    for k in range(300):
        qs, _ = plant.measure()
        vs = []
        for i, r in enumerate((a, b)):
            v = np.zeros(r.nv)
            v[0] = 0.3
            v[2:] = -K_ARM * (qs[i][3:] - q0[i][3:])
            vs.append(v)
        plant.step(vs, k * DT_CONTROL, DT_CONTROL)
    # measured: the forearms (held forward) meet at 0.76 s and stay in contact to the end (3 s),
    # 2.99 mm deep; the platforms end 0.64 m apart
    events = [e for e in plant.contacts() if e["between"] == ["A", "B"]]
    assert events, plant.contacts()
    assert 0.5 < events[0]["t_start"] < 1.5
    assert 0.0 < max(e["max_penetration_m"] for e in events) < 0.02
    qs, _ = plant.measure()
    assert qs[1][0] - qs[0][0] > 2 * 0.22  # stopped before the platforms overlap


def _reference_contact_log(plant: MujocoPlant, ref: mujoco.MjData, t0: float, nstep: int,
                           log: dict) -> None:
    """Steps ``ref`` (a copy of the plant's data, with the plant's ctrl) ``nstep`` ticks and
    logs every tick's contacts of a robot with an obstacle as intervals into ``log``: the
    contact log's reference, tick by tick in Python."""
    m = plant.model
    owner, role = plant._geom_robot, plant._geom_role
    ref.ctrl[:] = plant.data.ctrl
    for j in range(nstep):
        mujoco.mj_step(m, ref)
        t = t0 + DT_CONTROL * (j + 1) / nstep
        now = {}
        for k in range(ref.ncon):
            g1, g2 = (int(g) for g in ref.contact.geom[k])
            if owner[g1] >= 0 and role[g2] == 1 or owner[g2] >= 0 and role[g1] == 1:
                key = "obstacle"
                now[key] = max(now.get(key, 0.0), max(-float(ref.contact.dist[k]), 0.0))
        for key, pen in now.items():
            ev = log["open"].setdefault(key, {"t_start": t, "t_end": t, "pen": 0.0})
            ev["t_end"], ev["pen"] = t, max(ev["pen"], pen)
        for key in [k for k in log["open"] if k not in now]:
            log["closed"].append(log["open"].pop(key))


def test_no_contact_between_control_steps_is_missed():
    """A robot driven into an obstacle and backed off: the plant's contact log, whose compiled
    scan looks at every MuJoCo step, equals a tick-by-tick reference log of the same trajectory
    (a second copy of the data with the same ctrl): every interval, to the tick."""
    robot = mobman.load_robot("paper")
    env = Environment([CylinderObstacle((1.0, 0.0), 0.15, 0.2)])
    q0 = robot.neutral()
    plant = MujocoPlant([robot], [q0], DT_PLANT, environment=env)
    m = plant.model
    ref = mujoco.MjData(m)
    mujoco.mj_copyData(ref, m, plant.data)
    log: dict = {"open": {}, "closed": []}
    nstep = round(DT_CONTROL / DT_PLANT)
    touched = None
    for k in range(300):
        (q,), _ = plant.measure()
        v = np.zeros(robot.nv)
        v[0] = 0.3 if touched is None or k < touched + 30 else -0.3
        v[2:] = -K_ARM * (q[3:] - q0[3:])
        plant.step([v], k * DT_CONTROL, DT_CONTROL)
        _reference_contact_log(plant, ref, k * DT_CONTROL, nstep, log)
        if touched is None and plant._open:
            touched = k
    np.testing.assert_array_equal(ref.qpos, plant.data.qpos)  # the same trajectory
    expected = log["closed"] + list(log["open"].values())
    got = plant.contacts()
    assert touched is not None and len(got) == len(expected) >= 1
    for e, r in zip(got, expected, strict=True):
        assert e["between"] == [robot.name, "obstacle 0"]
        assert (e["t_start"], e["t_end"]) == (r["t_start"], r["t_end"])
        assert e["max_penetration_m"] == r["pen"]
    # at the plant's resolution: the contact began between two control steps (2.405 s)
    starts = [round(e["t_start"] / DT_PLANT) % nstep for e in got]
    assert any(s != 0 for s in starts), got
    assert got[-1]["t_end"] < 299 * DT_CONTROL  # backed off: the interval closed


# ---------------------------------------------------------------------------- 7. the laser
def test_laser_matches_the_analytic_laser():
    robot = mobman.load_robot("paper")
    q0 = robot.neutral()
    q0[:3] = (0.5, -0.3, 0.4)
    h = LASER_HEIGHT_M + 0.4
    env = Environment([CylinderObstacle((2.2, 0.6), 0.3, h),
                       BoxObstacle((0.3, 1.8), (0.6, 0.4, h), 0.3)])

    def laser():
        return LaserRangefinder(fov=math.pi, n_beams=91, max_range=4.0)

    a = MujocoPlant([robot], [q0], DT_PLANT, environment=env, lasers=[laser()]).scan(0)
    b = PinocchioPlant([robot], [q0], DT_PLANT, environment=env, lasers=[laser()]).scan(0)
    np.testing.assert_array_equal(a.angles, b.angles)
    assert a.max_range == b.max_range == 4.0
    hit = b.ranges < b.max_range
    # measured: 17 beams hit, the same on both, max difference 2.2e-15 m
    assert hit.sum() >= 10
    np.testing.assert_array_equal(a.ranges < a.max_range, hit)
    np.testing.assert_allclose(a.ranges[hit], b.ranges[hit], rtol=0.0, atol=1e-6)
    # nothing off the robot itself: the side beams pass its wheels (and the URDF's wheel
    # cylinders, which the laser plane cuts)
    assert a.angles[0] == pytest.approx(-math.pi / 2) and a.angles[-1] == pytest.approx(math.pi / 2)
    np.testing.assert_array_equal(a.ranges[~hit], a.max_range)


def test_laser_sees_nothing_of_its_own_robot():
    robot = mobman.load_robot("paper")
    laser = LaserRangefinder(fov=2 * math.pi, n_beams=360, max_range=4.0)
    plant = MujocoPlant([robot], [robot.neutral()], DT_PLANT, lasers=[laser])
    np.testing.assert_array_equal(plant.scan(0).ranges, 4.0)


# ---------------------------------------------------------------------------- 8. the scene
@pytest.mark.parametrize("name", ["ur5-unicycle", "paper"])
def test_write_scene_loads_as_the_simulated_model(tmp_path, name):
    robot = mobman.load_robot(name)
    plant = MujocoPlant([robot], [robot.neutral()], DT_PLANT)
    path = plant.write_scene(tmp_path)
    assert path == tmp_path / "scene.xml" and path.is_file()
    if name == "ur5-unicycle":
        meshes = sorted(p.name for p in (tmp_path / "meshes").iterdir())
        assert meshes == sorted(k.split("/", 1)[1] for k in plant.scene.assets)
        assert len(meshes) >= 6  # the UR5's links are meshes
    else:
        assert not plant.scene.assets  # primitives only
    model = mujoco.MjModel.from_xml_path(str(path))
    for k in ("nq", "nv", "nu", "ngeom", "nmesh", "nbody", "ntendon"):
        assert getattr(model, k) == getattr(plant.model, k), k
    np.testing.assert_array_equal(model.body_mass, plant.model.body_mass)
    # the initial state as the keyframe "initial"
    assert model.nkey == 1
    np.testing.assert_array_equal(model.key_qpos[0], plant.data.qpos)


def test_a_users_urdf_robot_loads_and_drives(tmp_path):
    """A robot from a user's own URDF file (an arm with a mesh of its own, on a box platform
    mobman adds) becomes a MuJoCo robot like the bundled ones.
    """
    import trimesh

    trimesh.creation.box(extents=(0.06, 0.06, 0.3)).export(tmp_path / "link.stl")
    inertial = ('<inertial><origin xyz="0 0 0.15"/><mass value="1.0"/><inertia ixx="0.008" '
                'iyy="0.008" izz="0.0006" ixy="0" ixz="0" iyz="0"/></inertial>')
    (tmp_path / "arm.urdf").write_text(
        '<robot name="arm"><link name="base">' + inertial + '</link>'
        '<link name="l1">' + inertial + '<collision><origin xyz="0 0 0.15"/><geometry>'
        '<mesh filename="link.stl"/></geometry></collision></link><link name="tool"/>'
        '<joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>'
        '<origin xyz="0 0 0.1"/><axis xyz="0 1 0"/>'
        '<limit lower="-2" upper="2" effort="40" velocity="2"/></joint>'
        '<joint name="tool_joint" type="fixed"><parent link="l1"/><child link="tool"/>'
        '<origin xyz="0 0 0.3"/></joint></robot>')
    robot = mobman.load_robot({"urdf": str(tmp_path / "arm.urdf"), "platform": "omni",
                               "end_effector": "tool", "mount": {"xyz": [0, 0, 0.3]},
                               "platform_body": {"mass": 20.0, "size": [0.5, 0.4, 0.3]},
                               "name": "mine"})
    plant = MujocoPlant([robot], [robot.neutral()], DT_PLANT)
    assert plant.scene.assets  # the user's mesh, as a convex hull
    for k in range(50):
        plant.step([np.array([0.2, 0.0, 0.0, 0.0])], k * DT_CONTROL, DT_CONTROL)
    (q,), (v,) = plant.measure()
    assert 0.05 < q[0] < 0.11 and abs(q[1]) < 1e-3  # driven forward by its servos
    e = _rigid_body_errors_for(robot)
    assert e < 1e-9
