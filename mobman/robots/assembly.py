"""A mobile manipulator assembled from its :class:`mobman.robots.spec.RobotSpec`: the Pinocchio
model (platform joints + arm), its limits, home configuration, servo defaults and footprint.

The platform is three 1-DoF joints (prismatic x, prismatic y, revolute yaw: :data:`PLATFORM_JOINTS`)
plus a revolute steering joint for car-like platforms; the arm's URDF (``continuous`` joints made
1-DoF, locked joints removed) is appended under the yaw body at the spec's mount (Remark 1,
reading note §4). :class:`mobman.robots.model.MobileManipulator` builds itself with these.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pinocchio as pin

from mobman.errors import FrameNotFoundError, RobotSpecError, URDFError
from mobman.robots.platforms import Platform
from mobman.robots.spec import (
    WHEEL_RADIUS_M,
    RobotSpec,
    ServoParameters,
    finite_vector,
    mount_placement,
)

__all__ = [
    "PLATFORM_JOINTS",
    "UNBOUNDED",
    "assemble",
    "default_servo",
    "footprint_radius",
    "home_configuration",
    "lock_joints",
    "normalise_xml",
    "platform_model",
    "position_limits",
    "velocity_limits",
]

#: Names of the joints mobman adds for the platform.
PLATFORM_JOINTS = ("mobman_base_x", "mobman_base_y", "mobman_base_yaw", "mobman_steer")
#: Position bound used for unbounded (continuous or platform) joints [rad or m].
UNBOUNDED = 1.0e9


def normalise_xml(xml: str) -> str:
    """Prepare a validated URDF for Pinocchio.

    - ``continuous`` joints become revolute joints with huge limits (1-DoF in q, reading note
      §4);
    - a fixed joint named like a link is renamed ``<name>_joint`` (Pinocchio's appendModel
      cannot tell two frames of one name apart).
    """
    import xml.etree.ElementTree as ET

    import defusedxml.ElementTree as DET  # noqa: N814

    root = DET.fromstring(xml)
    changed = False
    link_names = {link.get("name") for link in root.iter("link")}
    for joint in root.iter("joint"):
        if joint.get("type") == "continuous":
            joint.set("type", "revolute")
            limit = joint.find("limit")
            if limit is None:
                limit = ET.SubElement(joint, "limit")
            limit.set("lower", str(-UNBOUNDED))
            limit.set("upper", str(UNBOUNDED))
            changed = True
        if joint.get("type") == "fixed" and joint.get("name") in link_names:
            joint.set("name", joint.get("name") + "_joint")
            changed = True
    return ET.tostring(root, encoding="unicode") if changed else xml


def honour_mimics(
    arm: pin.Model, locked: Sequence[str] | Mapping[str, float],
    mimics: Mapping[str, Any], source: str,
) -> Sequence[str] | Mapping[str, float]:
    """The locked joints with every URDF ``<mimic>`` relation kept: a mimicking joint is
    locked at ``multiplier * q_mimicked + offset`` with the joint it mimics locked too.
    mobman's models do not couple moving joints, so a mimic whose joints are not both locked
    is refused (an independent, actuated copy would break the relation silently).

    Args:
        arm: the URDF's model.
        locked: the spec's ``locked_joints``.
        mimics: joint name -> its :class:`mobman.robots.urdf_joints.MimicInfo`.
        source: the URDF (named in errors).

    Raises:
        URDFError: a mimic relation that cannot be kept, naming both joints.

    """
    if not mimics:
        return locked
    values: dict[str, float | None] = (
        {k: float(v) for k, v in locked.items()} if isinstance(locked, Mapping)
        else dict.fromkeys(locked))
    out: dict[str, float] = {}

    def value(name: str) -> float:
        given = values.get(name)
        if given is not None:
            return given
        j = arm.joints[arm.getJointId(name)]
        lo, hi = arm.lowerPositionLimit[j.idx_q], arm.upperPositionLimit[j.idx_q]
        return 0.0 if lo <= 0.0 <= hi else float(lo)

    for name in values:
        if name not in mimics and arm.existJointName(name):
            out[name] = value(name)
    for name, mimic in mimics.items():
        relation = (f"joint {name!r} mimics {mimic.joint!r} (q = {mimic.multiplier:g} q_"
                    f"{mimic.joint} + {mimic.offset:g})")
        if name not in values or mimic.joint not in values:
            raise URDFError(source, f"{relation}: mobman does not couple moving joints; lock "
                            f"both in locked_joints (the relation is then kept), or remove the "
                            "<mimic>")
        target = mimic.multiplier * value(mimic.joint) + mimic.offset
        given = values.get(name)
        if given is not None and abs(given - target) > 1e-9:
            raise URDFError(source, f"{relation}: locked at {given!r}, the relation gives "
                            f"{target!r}")
        out[name] = target
    for name in values:
        if not arm.existJointName(name):
            out[name] = values[name]  # lock_joints names the unknown joint
    return out


def lock_joints(
    arm: pin.Model, locked: Sequence[str] | Mapping[str, float]
) -> tuple[pin.Model, list[int], np.ndarray]:
    """The arm without its locked joints (the spec's ``locked_joints``).

    Returns:
        The reduced model (``arm`` itself when nothing is locked), the ids of the locked joints
        in ``arm`` and the configuration of ``arm`` they are locked at (what
        ``pin.buildReducedModel`` takes, e.g. to reduce a geometry model the same way).

    """
    items = locked.items() if isinstance(locked, Mapping) else [(n, None) for n in locked]
    q_ref = pin.neutral(arm)
    ids = []
    for name, value in items:
        if not arm.existJointName(name):
            raise FrameNotFoundError("joint to lock", name, list(arm.names)[1:])
        jid = arm.getJointId(name)
        j = arm.joints[jid]
        if j.nq != 1:
            raise RobotSpecError(f"locked joint {name!r}: only 1-DoF joints are supported")
        lo, hi = arm.lowerPositionLimit[j.idx_q], arm.upperPositionLimit[j.idx_q]
        if value is None:
            val = 0.0 if lo <= 0.0 <= hi else lo
        else:
            val = float(value)
            if not (math.isfinite(val) and lo <= val <= hi):
                raise RobotSpecError(
                    f"locked joint {name!r}: value {value!r} outside [{lo}, {hi}]"
                )
        q_ref[j.idx_q] = val
        ids.append(jid)
    if not ids:
        return arm, [], q_ref
    return pin.buildReducedModel(arm, ids, q_ref), ids, q_ref


def _box_inertia(mass: float, size: np.ndarray) -> pin.Inertia:
    lx, ly, lz = size
    I = np.diag(
        [mass * (ly**2 + lz**2) / 12, mass * (lx**2 + lz**2) / 12, mass * (lx**2 + ly**2) / 12]
    )
    return pin.Inertia(mass, np.array([0.0, 0.0, lz / 2]), I)


def platform_model(spec: RobotSpec, platform: Platform) -> tuple[pin.Model, int]:
    """The platform's joints (and its box body, if the spec gives one) and the id of the
    ``mobman_platform`` frame the arm is mounted on.
    """
    base = pin.Model()
    base.name = "mobman_platform"
    jx = base.addJoint(0, pin.JointModelPX(), pin.SE3.Identity(), PLATFORM_JOINTS[0])
    jy = base.addJoint(jx, pin.JointModelPY(), pin.SE3.Identity(), PLATFORM_JOINTS[1])
    jyaw = base.addJoint(jy, pin.JointModelRZ(), pin.SE3.Identity(), PLATFORM_JOINTS[2])
    for j in (jx, jy, jyaw):
        base.addJointFrame(j)
    body = spec.platform_body
    if body is not None:
        unknown = set(body) - {"mass", "size"}
        if unknown:
            raise RobotSpecError(f"platform_body: unknown keys {sorted(unknown)}")
        mass = float(body.get("mass", 25.0))
        size = finite_vector(body.get("size", (0.6, 0.5, 0.3)), 3, "platform_body.size")
        if not (math.isfinite(mass) and mass > 0 and np.all(size > 0)):
            raise RobotSpecError("platform_body: mass and size must be positive")
        base.appendBodyToJoint(jyaw, _box_inertia(mass, size), pin.SE3.Identity())
    fid = base.addFrame(
        pin.Frame("mobman_platform", jyaw, base.getFrameId(PLATFORM_JOINTS[2]),
                  pin.SE3.Identity(), pin.FrameType.OP_FRAME)
    )
    if platform.kind == "carlike":
        L = platform.wheelbase
        js = base.addJoint(
            jyaw, pin.JointModelRZ(), pin.SE3(np.eye(3), np.array([L, 0.0, 0.0])),
            PLATFORM_JOINTS[3],
        )
        base.addJointFrame(js)
        # the steered front-wheel assembly: 2 kg disc of radius 0.1 m about its vertical axis
        base.appendBodyToJoint(
            js, pin.Inertia(2.0, np.zeros(3), np.diag([0.006, 0.006, 0.01])),
            pin.SE3.Identity(),
        )
        base.lowerPositionLimit[3] = -platform.max_steer
        base.upperPositionLimit[3] = platform.max_steer
    for i in range(3):
        base.lowerPositionLimit[i] = -UNBOUNDED
        base.upperPositionLimit[i] = UNBOUNDED
    return base, fid


def assemble(spec: RobotSpec, platform: Platform, arm: pin.Model) -> pin.Model:
    """The whole robot: the platform's joints, then ``arm`` appended at the spec's mount."""
    base, fid = platform_model(spec, platform)
    mount = mount_placement(spec.mount)
    # appendModel also moves what the arm's universe carries (links fixed to the URDF
    # root, e.g. the paper robot's platform body) onto the platform's yaw body.
    full = pin.appendModel(base, arm, fid, mount)
    full.name = arm.name
    return full


# ---------------------------------------------------------------------------- settings
def position_limits(
    model: pin.Model, spec: RobotSpec, arm_joint_names: list[str]
) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper position limits, (nq,): the URDF's, tightened by ``position_limits``."""
    lower = model.lowerPositionLimit.copy()
    upper = model.upperPositionLimit.copy()
    for jname, bounds in dict(spec.position_limits).items():
        if not model.existJointName(jname):
            raise FrameNotFoundError("joint (position_limits)", jname, arm_joint_names)
        lo_hi = finite_vector(bounds, 2, f"position_limits.{jname}")
        iq = model.joints[model.getJointId(jname)].idx_q
        if not (lower[iq] <= lo_hi[0] < lo_hi[1] <= upper[iq]):
            raise RobotSpecError(
                f"position_limits.{jname}: {list(lo_hi)} must be an interval inside the "
                f"URDF's [{lower[iq]}, {upper[iq]}]"
            )
        lower[iq], upper[iq] = lo_hi
    return lower, upper


def velocity_limits(model: pin.Model, spec: RobotSpec, platform: Platform) -> np.ndarray:
    """Velocity limits of the mobility inputs, (nv,): the platform's (the spec's or a default
    per kind), then the arm joints' from the URDF; all must be positive.
    """
    nq_p, nv_p = platform.nq, platform.nv
    limit = np.empty(nv_p + model.nq - nq_p)
    limit[nv_p:] = model.velocityLimit[nq_p:]
    vlim = spec.platform_velocity_limits
    if vlim is None:
        vlim = {"unicycle": (1.0, 2.0), "omni": (1.0, 1.0, 2.0), "carlike": (1.0, 1.0)}[
            platform.kind
        ]
    limit[:nv_p] = finite_vector(vlim, nv_p, "platform_velocity_limits")
    if np.any(limit <= 0):
        raise RobotSpecError(f"velocity limits must be positive: {limit}")
    return limit


def home_configuration(
    model: pin.Model, spec: RobotSpec, lower: np.ndarray, upper: np.ndarray,
    arm_joint_names: list[str],
) -> np.ndarray:
    """The spec's ``home`` as a configuration at the origin, (nq,), clipped into the limits."""
    q = np.zeros(model.nq)
    names = list(model.names)
    for name, val in dict(spec.home).items():
        if name not in names:
            raise FrameNotFoundError("joint (home)", name, arm_joint_names)
        q[model.joints[model.getJointId(name)].idx_q] = float(val)
    return np.clip(q, lower, upper)


def default_servo(spec: RobotSpec, Mbar: np.ndarray, nv_p: int) -> ServoParameters:
    """The servo parameters of eq. 3 from the spec's bandwidths and ratios and Mbar at home.

    ``D_i = armature_ratio Mbar_ii``, ``H_i = bandwidth_i (Mbar_ii + D_i)``,
    ``P_i = H_i (1 + friction_ratio)`` (Mbar_ii at least 1e-4).
    """
    bw = dict(spec.servo_bandwidth)
    unknown = set(bw) - {"platform", "arm"}
    if unknown:
        raise RobotSpecError(f"servo_bandwidth: unknown keys {sorted(unknown)}")
    bw_p = float(bw.get("platform", 5.0))
    bw_a = float(bw.get("arm", 100.0))
    ar, fr = float(spec.armature_ratio), float(spec.friction_ratio)
    if not all(math.isfinite(x) and x > 0 for x in (bw_p, bw_a)):
        raise RobotSpecError("servo_bandwidth values must be positive [rad/s]")
    if not (math.isfinite(ar) and ar > 0 and math.isfinite(fr) and fr >= 0):
        raise RobotSpecError("armature_ratio must be > 0 and friction_ratio >= 0")
    diag = np.maximum(np.diag(Mbar).copy(), 1e-4)
    D = ar * diag
    bwv = np.full(Mbar.shape[0], bw_a)
    bwv[:nv_p] = bw_p
    H = bwv * (diag + D)
    return ServoParameters(H=H, D=D, P=H * (1.0 + fr))


def footprint_radius(spec: RobotSpec) -> float:
    """Radius of the disc bounding the platform [m]: the spec's, else half the diagonal of the
    platform box (0.35 m without one), and for a car-like platform at least out to its front
    wheel (``wheelbase + wheel radius``: the steered wheel stands ahead of the rear axle, the
    platform's origin).
    """
    r = spec.footprint_radius
    if r is not None:
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not (
                math.isfinite(r) and r > 0):
            raise RobotSpecError(f"footprint_radius must be a radius > 0 [m], got {r!r}")
        return float(r)
    body = spec.platform_body
    r = 0.35
    if body is not None:
        size = np.asarray(body.get("size", (0.6, 0.5, 0.3)), dtype=float)
        r = float(0.5 * math.hypot(size[0], size[1]))
    if spec.platform == "carlike":
        wheel = (spec.wheels or {}).get("radius", WHEEL_RADIUS_M)
        r = max(r, float(spec.wheelbase) + float(wheel))
    return r
