"""Your own MuJoCo loop around mobman's controller, from exported URDFs: each robot of
experiment 1 is written with ``mobman.robots.export.export_urdf`` (what
``mobman robots export paper paper.urdf`` does), three copies are put in one MuJoCo scene with
``mujoco.MjSpec``, and a plain loop closes measure -> ``team.step`` -> servos -> ``mj_step``.

    python examples/mujoco_own_loop.py [--duration 30] [--quick]

The servos are written here, as on a real robot: each input i gets ``tau_i = H_i (v_ref_i -
v_i)`` with the controller's own servo gains H (``team.robots[i].model.servo``: what the
dynamic compensation assumes; give yours with ``model.set_servo``). The unicycle's wheels are a
stiff lateral servo on the platform's x, y joints. The controller runs at 100 Hz, MuJoCo at
1 kHz.
"""

import argparse
import math
import tempfile
from pathlib import Path

import mujoco
import numpy as np

import mobman
from mobman.robots.export import export_urdf

SCENARIO = Path(__file__).parent / "paper_experiment1.toml"
PHYSICS_DT = 1e-3  # [s]
LATERAL_GAIN = 20.0  # the wheels' side grip, as a multiple of the forward servo gain


def build_scene(team: mobman.TeamController, folder: Path) -> tuple[mujoco.MjModel, list]:
    """One MuJoCo model holding every robot, and per robot its joints' qpos/dof addresses."""
    world = mujoco.MjSpec()
    world.option.timestep = PHYSICS_DT
    for i, model in enumerate(team.models):
        urdf = export_urdf(model, folder / f"robot{i}.urdf")
        child = mujoco.MjSpec.from_file(str(urdf.path))
        world.worldbody.add_frame().attach_body(child.worldbody.first_body(), f"r{i}_", "")
    m = world.compile()
    joints = []
    for i, model in enumerate(team.models):
        names = [model.model.names[j] for j in range(1, model.model.njoints)]  # q order
        ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"r{i}_{n}") for n in names]
        joints.append((np.array([m.jnt_qposadr[j] for j in ids]),
                       np.array([m.jnt_dofadr[j] for j in ids])))
    return m, joints


def measure(d: mujoco.MjData, joints) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """mobman's q (x, y, yaw, arm) and v (u, omega, arm rates) of every robot."""
    qs, vs = [], []
    for qa, da in joints:
        q = d.qpos[qa].copy()
        qd = d.qvel[da]
        c, s = math.cos(q[2]), math.sin(q[2])
        qs.append(q)
        vs.append(np.concatenate([[c * qd[0] + s * qd[1], qd[2]], qd[3:]]))
    return qs, vs


def servo(d: mujoco.MjData, joints, team, v_ref: list[np.ndarray]) -> None:
    """Velocity servos tau = H (v_ref - v) on every input; the wheels hold the side slip."""
    qs, vs = measure(d, joints)
    for (_, da), model, q, v, ref in zip(joints, team.models, qs, vs, v_ref, strict=True):
        H = model.servo.H
        c, s = math.cos(q[2]), math.sin(q[2])
        qd = d.qvel[da]
        forward = H[0] * (ref[0] - v[0])
        side = -LATERAL_GAIN * H[0] * (-s * qd[0] + c * qd[1])
        tau = np.empty(len(da))
        tau[0] = c * forward - s * side
        tau[1] = s * forward + c * side
        tau[2] = H[1] * (ref[1] - v[1])
        tau[3:] = H[2:] * (ref[2:] - v[2:])
        d.qfrc_applied[da] = tau


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=30.0, help="simulated time [s]")
    parser.add_argument("--quick", action="store_true", help="a 4 s run")
    args = parser.parse_args()
    duration = 4.0 if args.quick else args.duration
    team = mobman.TeamController.from_scenario(SCENARIO)
    with tempfile.TemporaryDirectory() as tmp:
        m, joints = build_scene(team, Path(tmp))
    d = mujoco.MjData(m)
    for (qa, _), q0 in zip(joints, team.initial_configurations(), strict=True):
        d.qpos[qa] = q0
    mujoco.mj_forward(m, d)
    per_control = round(team.control_dt / PHYSICS_DT)
    angles = team.angle_mask
    errors = []
    for k in range(round(duration / team.control_dt) + 1):
        qs, vs = measure(d, joints)
        cmd = team.step(k * team.control_dt, qs, vs)
        errors.append(np.abs(cmd.r_tilde))
        for _ in range(per_control):
            servo(d, joints, team, cmd.v_ref)
            mujoco.mj_step(m, d)
    errors = np.array(errors)
    half = len(errors) // 2
    print(f"MuJoCo scene: {m.nbody} bodies, {m.njnt} joints, {m.ngeom} geoms")
    print(f"formation error at the start: {1000 * errors[0][~angles].max():.1f} mm; "
          f"largest in the second half: {1000 * errors[half:, ~angles].max():.1f} mm, "
          f"{1000 * errors[half:, angles].max():.1f} mrad")


if __name__ == "__main__":
    main()
