"""What a mobile manipulator is made of, as plain data (``mobman robots show NAME``)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin

from mobman.robots.model import MobileManipulator
from mobman.robots.spec import mount_placement

__all__ = ["describe", "describe_text"]


def _floats(a: Any) -> list[float]:
    return [float(x) + 0.0 for x in np.asarray(a, dtype=float).ravel()]  # no -0.0


def describe(robot: MobileManipulator) -> dict[str, Any]:
    """The robot's parts and settings as JSON-ready data.

    Keys: ``name``; ``urdf`` (the file, or ``"<xml text>"``); ``nq``, ``nv``;
    ``platform`` (``kind``, ``body``: the added box ``{"mass": kg, "size": [m, m, m]}`` or
    ``None`` when the URDF has the platform's body, ``wheelbase`` [m] and ``max_steer`` [rad]
    for car-like, ``joints``: mobman's platform joint names); ``mount`` (``xyz`` [m], ``rpy``
    [rad] of the URDF's root on the platform frame, which is at floor level on the yaw axis);
    ``end_effector``; ``locked_joints`` (name -> position it is locked at [rad or m]);
    ``joints`` (configuration order, each ``name``, ``lower``, ``upper`` [rad or m],
    ``None`` when unbounded); ``velocity_limits`` (the mobility inputs, nv, [m/s or rad/s]);
    ``inputs`` (their names); ``servo`` (``H``, ``D``, ``P`` of eq. 3, nv each);
    ``home`` (joint name -> position); ``footprint_radius`` [m]; ``mass`` [kg].
    """
    spec = robot.spec
    model = robot.model
    M = mount_placement(spec.mount)
    arm = pin.buildModelFromXML(robot._xml)
    locked = {}
    for jid in robot._lock_ids:
        locked[arm.names[jid]] = float(robot._q_lock[arm.joints[jid].idx_q])
    joints = []
    for jid in range(1, model.njoints):
        iq = model.joints[jid].idx_q
        bounded = bool(robot.position_limited[iq])
        joints.append({"name": model.names[jid],
                       "lower": float(robot.lower[iq]) if bounded else None,
                       "upper": float(robot.upper[iq]) if bounded else None})
    kind = robot.platform.kind
    platform: dict[str, Any] = {
        "kind": kind,
        "body": None if spec.platform_body is None else {
            k: (_floats(v) if k == "size" else float(v)) for k, v in spec.platform_body.items()},
        "joints": [model.names[j] for j in range(1, robot.nq_p + 1)],
    }
    if kind == "carlike":
        platform["wheelbase"] = float(robot.platform.wheelbase)
        platform["max_steer"] = float(robot.platform.max_steer)
    inputs = {"unicycle": ["u", "omega"], "omni": ["v_forward", "v_lateral", "omega"],
              "carlike": ["u", "steering_rate"]}[kind] + robot.arm_joint_names
    urdf = spec.urdf
    urdf_text = "<xml text>" if str(urdf).lstrip().startswith("<") else str(urdf)
    return {
        "name": robot.name,
        "urdf": urdf_text,
        "nq": int(robot.nq),
        "nv": int(robot.nv),
        "platform": platform,
        "mount": {"xyz": _floats(M.translation), "rpy": _floats(pin.rpy.matrixToRpy(M.rotation))},
        "end_effector": robot.ee_frame,
        "locked_joints": locked,
        "joints": joints,
        "inputs": inputs,
        "velocity_limits": _floats(robot.velocity_limit),
        "servo": {"H": _floats(robot.servo.H), "D": _floats(robot.servo.D),
                  "P": _floats(robot.servo.P)},
        "home": {name: float(robot.home[model.joints[model.getJointId(name)].idx_q])
                 for name in robot.arm_joint_names},
        "footprint_radius": float(robot.footprint_radius),
        "mass": float(sum(i.mass for i in model.inertias)),
    }


def describe_text(info: dict[str, Any]) -> str:
    """:func:`describe`'s data as the text ``mobman robots show`` prints."""
    p = info["platform"]

    def nums(xs: list[float]) -> str:
        return "[" + ", ".join(f"{x:.6g}" for x in xs) + "]"

    lines = [
        f"robot          {info['name']} (nq={info['nq']}, nv={info['nv']}, "
        f"mass {info['mass']:.3f} kg)",
        f"urdf           {info['urdf']}",
        f"platform       {p['kind']}, joints {', '.join(p['joints'])}",
    ]
    if p["body"] is None:
        lines.append("platform box   none (the URDF has the platform's body)")
    else:
        lines.append(f"platform box   {p['body'].get('mass', 25.0):g} kg, size "
                     f"{nums(p['body'].get('size', [0.6, 0.5, 0.3]))} m, from floor level up")
    if "wheelbase" in p:
        lines.append(f"steering       wheelbase {p['wheelbase']:g} m, max_steer "
                     f"{p['max_steer']:g} rad")
    lines += [
        f"mount          xyz {nums(info['mount']['xyz'])} m, rpy {nums(info['mount']['rpy'])} "
        "rad (on the platform frame: floor level, on the yaw axis)",
        f"end-effector   {info['end_effector']}",
        "locked joints  " + (", ".join(f"{k} = {v:g}" for k, v in info["locked_joints"].items())
                             or "none"),
        f"footprint      radius {info['footprint_radius']:g} m",
        "joints (q order, position limits [rad or m]):",
    ]
    for j in info["joints"]:
        lim = "unbounded" if j["lower"] is None else f"[{j['lower']:.6g}, {j['upper']:.6g}]"
        home = info["home"].get(j["name"])
        lines.append((f"  {j['name']:<28}{lim:<26}"
                      + ("" if home is None else f"home {home:.6g}")).rstrip())
    lines.append("inputs (v order): velocity limits [m/s or rad/s], servo H, D, P (eq. 3):")
    s = info["servo"]
    for k, name in enumerate(info["inputs"]):
        lines.append(f"  {name:<28}{info['velocity_limits'][k]:<10.6g}H {s['H'][k]:<12.6g}"
                     f"D {s['D'][k]:<12.6g}P {s['P'][k]:.6g}")
    return "\n".join(lines)
