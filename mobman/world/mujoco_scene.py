"""The MuJoCo scene of a run, generated (MJCF) from the same robot models the controller uses.

Every robot becomes a body tree that matches its Pinocchio model joint for joint: the arm's
bodies carry Pinocchio's inertias at Pinocchio's joint placements, so that MuJoCo's mass matrix
and bias forces restricted to planar platform motion equal ``crba`` / ``rnea`` of mobman's model
(``tests/test_mujoco_plant.py``). The platform stands on real wheels:

- **unicycle**: a free-floating chassis on two driven wheels (sphere colliders, friction 1) and
  two frictionless casters; the servos of eq. 3 act on two fixed tendons over the wheel hinges,
  ``u = r (w_l + w_r) / 2`` and ``omega = r (w_r - w_l) / b``, each carrying ``b = P - H`` as
  damping and a velocity actuator of gain H; D is each wheel's rotor inertia (``D_u r^2 / 2``:
  exact for u, ``D_u b^2 / 4`` for omega, as a per-wheel drive has);
- **carlike**: a tricycle: both rear wheels on the u tendon (an open differential), a steered
  front wheel on a hinge at the wheelbase L with its own velocity servo and the steering limits;
- **omni**: the chassis on planar joints (x, y, yaw: frictionless casters on a flat floor) with
  body-frame forward, lateral and yaw servos (armature and damping of the two translations
  isotropic: their mean) -- mecanum rollers are not modelled.

The wheels' masses are taken out of the chassis (their dynamic parameters subtracted from
Pinocchio's platform body), so that the whole robot weighs what the controller's model says.
Arm servos: D as armature, b as damping, a velocity actuator of gain H limited to the URDF's
``effort``. Contacts: the chassis touches robots and obstacles, not the floor (the wheels do);
arms touch everything, the floor included; MuJoCo filters parent-child pairs, and the scene
excludes every other pair of one robot's bodies that touch in the robot's own initial or desired
configurations, and every grandparent pair closer than ``GRANDPARENT_MARGIN_M`` there
(:func:`resting_self_contacts`: e.g. TIAGo's torso column and its first arm link); the pairs
left touch only when the arm folds onto itself. Obstacles are
static boxes and cylinders; the carried object (``[payload] model = "rigid"``) is a free box
held by ``connect`` equality constraints at the end-effectors, switched on at attach time.
"""

from __future__ import annotations

import hashlib
import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from mobman.errors import SimulationError
from mobman.robots.model import PLATFORM_JOINTS, MobileManipulator
from mobman.robots.spec import WHEEL_RADIUS_M
from mobman.robots.stability import wheel_track
from mobman.world.environment import BoxObstacle, CylinderObstacle, Environment

__all__ = ["LASER_HEIGHT_M", "RigidObject", "Scene", "WheelSpec", "build_scene",
           "resting_self_contacts"]

#: height of the platforms' laser plane in MuJoCo [m] (below the lowest obstacles of the
#: examples, above the chassis' lower edges)
LASER_HEIGHT_M = 0.10
#: contact bits: the floor touches the wheels, casters and arms; bodies touch bodies
FLOOR_BIT, BODY_BIT = 1, 2
#: geom groups: collision geoms of bodies (the laser sees them), of wheels (it does not)
GROUP_BODY, GROUP_WHEEL = 0, 2
#: default wheel radius [m], wheel mass [kg], caster radius [m]
WHEEL_RADIUS, WHEEL_MASS, WHEEL_WIDTH, CASTER_RADIUS = WHEEL_RADIUS_M, 0.5, 0.05, 0.03
#: a grandparent pair of one robot's bodies this close in a rest configuration is excluded
#: from contact (:func:`resting_self_contacts`) [m]
GRANDPARENT_MARGIN_M = 0.025
#: default traction limit of the platform's u servo, as an acceleration of the robot [m/s^2]
TRACTION_ACCELERATION = 4.0


@dataclass(frozen=True)
class WheelSpec:
    """The wheels of one platform (defaults from the robot's spec and platform box).

    Attributes:
        radius: wheel radius [m]; track: distance between the driven wheels [m];
        mass: per wheel [kg]; caster_x: casters at +-caster_x on the platform's axis [m].
        traction: force limit of the u servo [N]; yaw_torque: of the omega servo [N m];
        steer_torque: of the steering servo [N m] (car-like).

    """

    radius: float
    track: float
    mass: float
    caster_x: float
    traction: float
    yaw_torque: float
    steer_torque: float


def wheel_spec(robot: MobileManipulator) -> WheelSpec:
    """The wheels of a robot: ``RobotSpec.wheels`` entries, else documented defaults."""
    given = dict(robot.spec.wheels or {})
    unknown = set(given) - set(WheelSpec.__dataclass_fields__)
    if unknown:
        raise SimulationError(f"{robot.name}: unknown wheels keys {sorted(unknown)}; valid: "
                              f"{', '.join(WheelSpec.__dataclass_fields__)}")
    for k, val in given.items():
        if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
            raise SimulationError(f"{robot.name}: wheels.{k} must be a number, got {val!r}")
    radius = float(given.get("radius", WHEEL_RADIUS))
    track = wheel_track(robot)  # the tip-over limits' track (mobman.robots.stability)
    mass = float(given.get("mass", WHEEL_MASS))
    total = float(sum(i.mass for i in robot.model.inertias))
    traction = float(given.get("traction", TRACTION_ACCELERATION * total))
    spec = WheelSpec(
        radius, track, mass, float(given.get("caster_x", 0.6 * robot.footprint_radius)),
        traction, float(given.get("yaw_torque", traction * track / 2)),
        float(given.get("steer_torque", 30.0)),
    )
    for k, val in vars(spec).items():
        if not val > 0:
            raise SimulationError(f"{robot.name}: wheels.{k} must be > 0, got {val!r}")
    return spec


@dataclass(frozen=True)
class RigidObject:
    """The carried object as a rigid box: ``mass`` [kg], ``size`` [m] (full extents)."""

    mass: float
    size: tuple[float, float, float]


@dataclass
class RobotIndex:
    """Where one robot lives in the generated model (names; ids are resolved after compile)."""

    prefix: str
    chassis: str
    platform_joints: list[str]  # free joint, or the omni's x, y, yaw joints
    steer: str | None
    arm_joints: list[str]
    actuators: list[str]  # one per mobility input, in mobman's order
    ee_body: str
    ee_site: str
    payload_body: str
    wheel_geoms: list[str] = field(default_factory=list)


@dataclass
class Scene:
    """A generated MuJoCo scene: the MJCF text, its mesh assets and the name index."""

    xml: str
    assets: dict[str, bytes]
    robots: list[RobotIndex]
    obstacles: list[str]
    object_body: str | None
    warnings: list[str]
    #: per robot, the body pairs excluded from contact (names without the robot's prefix)
    excluded: list[list[tuple[str, str]]] = field(default_factory=list)


def mesh_file(name: str) -> str:
    """The file (relative to the scene file) of a mesh asset, and its key in ``Scene.assets``."""
    return f"meshes/{name}.stl"


def _fmt(values: Sequence[float]) -> str:
    return " ".join(repr(float(v)) for v in values)


def _quat(R: np.ndarray) -> np.ndarray:
    """MuJoCo quaternion (w, x, y, z) of a rotation matrix."""
    q = pin.Quaternion(R)
    return np.array([q.w, q.x, q.y, q.z])


def _inertial(parent: ET.Element, inertia: pin.Inertia) -> None:
    I = inertia.inertia
    ET.SubElement(parent, "inertial", pos=_fmt(inertia.lever), mass=repr(float(inertia.mass)),
                  fullinertia=_fmt([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]))


def _wheel_inertia(w: WheelSpec, center: np.ndarray) -> pin.Inertia:
    """A solid disc of the wheel's mass spinning about the platform's y axis, at ``center``."""
    r, m, h = w.radius, w.mass, WHEEL_WIDTH
    spin, other = m * r * r / 2, m * (3 * r * r + h * h) / 12
    return pin.Inertia(m, center, np.diag([other, spin, other]))


def _minus(a: pin.Inertia, parts: Sequence[pin.Inertia], what: str) -> pin.Inertia:
    """``a`` minus ``parts`` (dynamic parameters are linear), checked physical."""
    pi = a.toDynamicParameters() - sum(p.toDynamicParameters() for p in parts)
    rest = pin.Inertia.FromDynamicParameters(pi)
    eig = np.linalg.eigvalsh(rest.inertia)
    if rest.mass <= 0 or eig.min() <= 0:
        raise SimulationError(f"{what}: the wheels weigh more than the platform body they are "
                              "taken from (lower wheels.mass)")
    return rest


def _joint_axis(joint: pin.JointModel) -> tuple[str, np.ndarray]:
    name = joint.shortname()
    simple = {"JointModelRX": ("hinge", (1, 0, 0)), "JointModelRY": ("hinge", (0, 1, 0)),
              "JointModelRZ": ("hinge", (0, 0, 1)), "JointModelPX": ("slide", (1, 0, 0)),
              "JointModelPY": ("slide", (0, 1, 0)), "JointModelPZ": ("slide", (0, 0, 1))}
    if name in simple:
        kind, axis = simple[name]
        return kind, np.asarray(axis, dtype=float)
    if name in ("JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned"):
        axis = np.asarray(joint.extract().axis, dtype=float)
        return ("hinge" if "Revolute" in name else "slide"), axis
    raise SimulationError(f"MuJoCo scene: joint type {name} is not supported")


class _Builder:
    def __init__(self) -> None:
        self.root = ET.Element("mujoco", model="mobman")
        ET.SubElement(self.root, "compiler", angle="radian", autolimits="true",
                      inertiafromgeom="false")
        self.option = ET.SubElement(self.root, "option", integrator="implicitfast",
                                    cone="pyramidal")
        self.asset = ET.SubElement(self.root, "asset")
        self.world = ET.SubElement(self.root, "worldbody")
        self.tendon = ET.SubElement(self.root, "tendon")
        self.actuator = ET.SubElement(self.root, "actuator")
        self.equality = ET.SubElement(self.root, "equality")
        self.contact = ET.SubElement(self.root, "contact")
        self.assets: dict[str, bytes] = {}
        self.warnings: list[str] = []

    def floor(self, friction: float) -> None:
        ET.SubElement(self.asset, "texture", name="grid", type="2d", builtin="checker",
                      rgb1="0.82 0.82 0.8", rgb2="0.72 0.72 0.7", width="256", height="256")
        ET.SubElement(self.asset, "material", name="grid", texture="grid", texrepeat="2 2",
                      texuniform="true")
        ET.SubElement(self.world, "light", pos="0 0 6", dir="0 0 -1", directional="true")
        ET.SubElement(self.world, "geom", name="floor", type="plane", size="0 0 0.05",
                      material="grid", friction=f"{friction} 0.005 0.0001",
                      contype=str(FLOOR_BIT), conaffinity=str(FLOOR_BIT), group=str(GROUP_BODY))

    def obstacle(self, k: int, ob: object) -> str:
        name = f"obstacle{k}"
        common = {"name": name, "contype": str(BODY_BIT), "conaffinity": str(BODY_BIT),
                  "rgba": "0.75 0.3 0.25 1", "group": str(GROUP_BODY)}
        if isinstance(ob, CylinderObstacle):
            c = ob.center
            ET.SubElement(self.world, "geom", type="cylinder",
                          size=_fmt([ob.radius, ob.height / 2]),
                          pos=_fmt([c[0], c[1], ob.height / 2]), **common)
        elif isinstance(ob, BoxObstacle):
            sx, sy, sz = ob.size
            c = ob.center
            ET.SubElement(self.world, "geom", type="box", size=_fmt([sx / 2, sy / 2, sz / 2]),
                          pos=_fmt([c[0], c[1], sz / 2]),
                          euler=_fmt([0.0, 0.0, ob.yaw]), **common)
        else:  # pragma: no cover - Environment only holds these two
            raise SimulationError(f"MuJoCo scene: unknown obstacle {ob!r}")
        return name

    def robot(self, i: int, robot: MobileManipulator, q0: np.ndarray) -> RobotIndex:
        from mobman.robots.collision import collision_assets

        p = f"r{i}_"
        m = robot.model
        kind = robot.platform.kind
        jyaw = m.getJointId(PLATFORM_JOINTS[2])
        w = wheel_spec(robot)
        servo = robot.servo
        damping = servo.P - servo.H
        x, y, yaw = (float(v) for v in q0[:3])
        if kind == "omni":  # the planar joints carry the pose
            chassis = ET.SubElement(self.world, "body", name=p + "chassis")
        else:  # the free joint starts at the body's pose
            chassis = ET.SubElement(self.world, "body", name=p + "chassis",
                                    pos=_fmt([x, y, 0.0]),
                                    quat=_fmt(_quat(pin.rpy.rpyToMatrix(0.0, 0.0, yaw))))
        index = RobotIndex(p, p + "chassis", [], None, [], [], "", p + "ee", p + "payload")
        wheels: list[tuple[str, np.ndarray]] = []
        if kind == "omni":
            # planar joints from the world; with armature/damping the servos' D and b
            names = (p + "x", p + "y", p + "yaw")
            d_lin = float(np.mean(servo.D[:2]))
            b_lin = float(np.mean(damping[:2]))
            for name, typ, axis, arm, damp in (
                (names[0], "slide", (1, 0, 0), d_lin, b_lin),
                (names[1], "slide", (0, 1, 0), d_lin, b_lin),
                (names[2], "hinge", (0, 0, 1), servo.D[2], damping[2]),
            ):
                ET.SubElement(chassis, "joint", name=name, type=typ, axis=_fmt(axis),
                              armature=repr(float(arm)), damping=repr(float(damp)))
            index.platform_joints = list(names)
        else:
            ET.SubElement(chassis, "freejoint", name=p + "free")
            index.platform_joints = [p + "free"]
            b2 = w.track / 2
            if kind == "unicycle":
                wheels = [("wl", np.array([0.0, b2, w.radius])),
                          ("wr", np.array([0.0, -b2, w.radius]))]
            else:  # carlike: the rear axle at the platform origin
                wheels = [("wl", np.array([0.0, b2, w.radius])),
                          ("wr", np.array([0.0, -b2, w.radius]))]
        # the chassis: Pinocchio's platform body less the wheels
        base = m.inertias[jyaw]
        parts = [_wheel_inertia(w, c) for _, c in wheels]
        _inertial(chassis, _minus(base, parts, f"{robot.name} platform") if parts else base)
        ET.SubElement(chassis, "site", name=p + "base", pos="0 0 0", size="0.02")
        # the u servo's actuator inertia D_u as each driven wheel's rotor inertia (MuJoCo keeps
        # a tendon's armature inside the tree's sparsity only, which drops the coupling of two
        # sibling wheels): rolling straight, 2 a / r^2 = D_u exactly; turning, the reflected
        # inertia is D_u b^2 / 4 (a per-wheel drive's), not eq. 3's D_omega
        rotor = float(servo.D[0]) * w.radius**2 / 2
        for wname, c in wheels:
            body = ET.SubElement(chassis, "body", name=p + wname, pos=_fmt(c))
            ET.SubElement(body, "joint", name=p + wname, type="hinge", axis="0 1 0",
                          armature=repr(rotor))
            _inertial(body, _wheel_inertia(w, np.zeros(3)))
            self._wheel_geom(body, p + wname, w.radius)
            index.wheel_geoms.append(p + wname)
        if kind == "unicycle":  # a car-like platform is a tricycle, an omni rides on joints
            for sx in (w.caster_x, -w.caster_x):
                gname = f"{p}caster{'f' if sx > 0 else 'b'}"
                ET.SubElement(chassis, "geom", name=gname, type="sphere",
                              size=repr(CASTER_RADIUS), pos=_fmt([sx, 0.0, CASTER_RADIUS]),
                              friction="0 0 0", condim="1", priority="2",
                              contype=str(FLOOR_BIT), conaffinity=str(FLOOR_BIT),
                              group=str(GROUP_WHEEL), rgba="0.2 0.2 0.2 1")
                index.wheel_geoms.append(gname)
        # the servos of the platform's mobility inputs
        if kind == "unicycle":
            r, b = w.radius, w.track
            self._tendon(p + "u", [(p + "wl", r / 2), (p + "wr", r / 2)], damping[0])
            self._tendon(p + "omega", [(p + "wl", -r / b), (p + "wr", r / b)], damping[1])
            self._servo(p + "u_servo", "tendon", p + "u", servo.H[0], w.traction)
            self._servo(p + "omega_servo", "tendon", p + "omega", servo.H[1], w.yaw_torque)
            index.actuators += [p + "u_servo", p + "omega_servo"]
        elif kind == "carlike":
            r = w.radius
            self._tendon(p + "u", [(p + "wl", r / 2), (p + "wr", r / 2)], damping[0])
            self._servo(p + "u_servo", "tendon", p + "u", servo.H[0], w.traction)
            index.actuators.append(p + "u_servo")
        else:
            axes = (("1 0 0 0 0 0", w.traction), ("0 1 0 0 0 0", w.traction),
                    ("0 0 0 0 0 1", w.yaw_torque))
            for k, (axis, lim) in enumerate(axes):
                name = f"{p}{('vx', 'vy', 'omega')[k]}_servo"
                ET.SubElement(self.actuator, "velocity", name=name, site=p + "base", gear=axis,
                              kv=repr(float(servo.H[k])), forcerange=_fmt([-lim, lim]))
                index.actuators.append(name)
        # the bodies below the platform: steering (car-like) and the arm, joint for joint
        bodies = {jyaw: chassis}
        geoms = collision_assets(robot)
        self.warnings += geoms.warnings
        rename = {}  # one asset per distinct mesh, however many robots use it
        for name, data in geoms.meshes.items():
            key = "mesh_" + hashlib.sha1(data).hexdigest()[:16]
            rename[name] = key
            if mesh_file(key) not in self.assets:
                self.assets[mesh_file(key)] = data
                ET.SubElement(self.asset, "mesh", name=key, file=mesh_file(key))
        a = robot.nv_p  # mobility index of the first arm joint
        for j in range(jyaw + 1, m.njoints):
            parent = bodies.get(m.parents[j])
            if parent is None:  # pragma: no cover - Pinocchio orders parents first
                raise SimulationError(f"MuJoCo scene: joint {m.names[j]} before its parent")
            pl = m.jointPlacements[j]
            body = ET.SubElement(parent, "body", name=p + m.names[j],
                                 pos=_fmt(pl.translation), quat=_fmt(_quat(pl.rotation)))
            bodies[j] = body
            typ, axis = _joint_axis(m.joints[j])
            jname = p + m.names[j]
            iq = m.joints[j].idx_q
            attrs = {"name": jname, "type": typ, "axis": _fmt(axis)}
            if m.names[j] == PLATFORM_JOINTS[3]:  # the steering of a car-like platform
                k = 1
                attrs["range"] = _fmt([-robot.platform.max_steer, robot.platform.max_steer])
                limit = w.steer_torque
                index.steer = jname
            else:
                k = a + len(index.arm_joints)
                if robot.position_limited[iq]:
                    attrs["range"] = _fmt([m.lowerPositionLimit[iq], m.upperPositionLimit[iq]])
                effort = float(m.effortLimit[iq])
                limit = effort if 0 < effort < 1e30 else None
                index.arm_joints.append(jname)
            ET.SubElement(body, "joint", armature=repr(float(servo.D[k])),
                          damping=repr(float(damping[k])), **attrs)
            self._servo(jname + "_servo", "joint", jname, servo.H[k], limit)
            index.actuators.append(jname + "_servo")  # the steering comes before the arm
            inertia = m.inertias[j]
            if index.steer == jname:
                fw_inertia, inertia = self._front_wheel(body, p, w, inertia, robot.name)
                index.wheel_geoms.append(p + "wf")
            _inertial(body, inertia)
        for g in geoms.geoms:
            parent = bodies.get(g.joint)
            if parent is None:
                continue
            on_platform = g.joint == jyaw
            attrs = {"name": p + g.name, "pos": _fmt(g.pos), "quat": _fmt(g.quat),
                     "contype": str(BODY_BIT),
                     "conaffinity": str(BODY_BIT if on_platform else BODY_BIT | FLOOR_BIT),
                     "group": str(GROUP_BODY), "rgba": _fmt(g.rgba)}
            if g.kind == "mesh":
                ET.SubElement(parent, "geom", type="mesh", mesh=rename[g.mesh], **attrs)
            else:
                ET.SubElement(parent, "geom", type=g.kind, size=_fmt(g.size), **attrs)
        # the end-effector point, and a body for a point payload there
        ee = m.frames[robot.ee_frame_id]
        ee_parent = bodies[ee.parentJoint]
        index.ee_body = p + m.names[ee.parentJoint]
        ET.SubElement(ee_parent, "site", name=p + "ee", pos=_fmt(ee.placement.translation),
                      size="0.02", rgba="1 0.8 0 1")
        pay = ET.SubElement(ee_parent, "body", name=p + "payload",
                            pos=_fmt(ee.placement.translation))
        ET.SubElement(pay, "inertial", pos="0 0 0", mass="0", diaginertia="0 0 0")
        return index

    def _front_wheel(self, steer: ET.Element, p: str, w: WheelSpec, assembly: pin.Inertia,
                     robot: str) -> tuple[pin.Inertia, pin.Inertia]:
        """The car-like's front wheel below its steering: an axisymmetric wheel with its centre
        of mass on its axle, taken out of Pinocchio's steered assembly (the rest stays on the
        steering body, at the assembly's centre of mass: planar motion cannot tell a vertical
        shift, so the planar mass matrix is Pinocchio's). The wheel's mass is halved until the
        rest is a physical body.
        """
        c = np.array([0.0, 0.0, w.radius])
        mass = w.mass
        for _ in range(8):
            wheel = _wheel_inertia(WheelSpec(w.radius, w.track, mass, w.caster_x, w.traction,
                                             w.yaw_torque, w.steer_torque), np.zeros(3))
            rest_I = assembly.inertia - wheel.inertia
            rest_m = assembly.mass - mass
            eig = np.sort(np.linalg.eigvalsh(rest_I))
            if rest_m > 0 and eig[0] > 0 and eig[0] + eig[1] >= eig[2]:
                break
            mass /= 2
        else:
            raise SimulationError(f"{robot}: no front wheel fits in the steered assembly")
        fw = ET.SubElement(steer, "body", name=p + "wf", pos=_fmt(c))
        ET.SubElement(fw, "joint", name=p + "wf", type="hinge", axis="0 1 0")
        _inertial(fw, wheel)
        self._wheel_geom(fw, p + "wf", w.radius)
        return wheel, pin.Inertia(rest_m, assembly.lever, rest_I)

    def _wheel_geom(self, body: ET.Element, name: str, radius: float) -> None:
        # a sphere collider: one contact point, no scrubbing (see the module docstring)
        ET.SubElement(body, "geom", name=name, type="sphere", size=repr(radius),
                      friction="1 0.005 0.0001", priority="1", contype=str(FLOOR_BIT),
                      conaffinity=str(FLOOR_BIT), group=str(GROUP_WHEEL),
                      rgba="0.1 0.1 0.1 1")

    def _tendon(self, name: str, joints: list[tuple[str, float]], damping: float) -> None:
        t = ET.SubElement(self.tendon, "fixed", name=name, damping=repr(float(damping)))
        for joint, coef in joints:
            ET.SubElement(t, "joint", joint=joint, coef=repr(float(coef)))

    def _servo(self, name: str, target: str, on: str, gain: float, limit: float | None) -> None:
        attrs = {"name": name, target: on, "kv": repr(float(gain))}
        if limit is not None:
            attrs["forcerange"] = _fmt([-limit, limit])
        ET.SubElement(self.actuator, "velocity", **attrs)

    def rigid_object(self, obj: RigidObject, robots: list[RobotIndex]) -> str:
        body = ET.SubElement(self.world, "body", name="object", pos="0 0 -5")
        ET.SubElement(body, "freejoint", name="object_free")
        lx, ly, lz = obj.size
        m = obj.mass
        ET.SubElement(body, "inertial", pos="0 0 0", mass=repr(float(m)), diaginertia=_fmt(
            [m * (ly**2 + lz**2) / 12, m * (lx**2 + lz**2) / 12, m * (lx**2 + ly**2) / 12]))
        ET.SubElement(body, "geom", name="object", type="box", size=_fmt([lx / 2, ly / 2, lz / 2]),
                      contype="0", conaffinity="0", rgba="0.9 0.6 0.1 0.6", group="1")
        # parked: welded to the world until attach time; then the connects take over
        ET.SubElement(self.equality, "weld", name="object_park", body1="object", active="true")
        for r in robots:
            ET.SubElement(self.equality, "connect", name=r.prefix + "grasp", body1="object",
                          body2=r.ee_body, anchor="0 0 0", active="false",
                          solref="0.005 1")
        return "object"


def resting_self_contacts(
    robot: MobileManipulator, configurations: Sequence[np.ndarray],
) -> list[tuple[str, str]]:
    """The pairs of the robot's bodies (scene names without the robot's prefix) whose collision
    geometries touch or overlap in any of ``configurations`` (mobman's q), or come within
    ``GRANDPARENT_MARGIN_M`` of each other there when one is the other's grandparent;
    parent-child pairs aside (MuJoCo filters those).

    The robot is compiled alone (no floor, no other robot) and each configuration posed with
    ``mj_forward``: a contact there is the robot's construction (meshes of neighbouring links
    that overlap at rest), not an event of the run. MuJoCo collides the convex hulls of the
    meshes, larger than the links: two links one joint apart whose hulls nearly touch at rest
    touch as soon as the joint between them moves a little (TIAGo's torso column and its first
    arm link, 13 mm apart in its home configuration).
    """
    import mujoco

    b = _Builder()
    idx = b.robot(0, robot, np.zeros(robot.nq))  # the pose does not matter: at the origin
    for parent in (b.tendon, b.actuator, b.equality, b.contact):
        if len(parent) == 0:
            b.root.remove(parent)
    xml = ET.tostring(b.root, encoding="unicode")
    configurations = [np.asarray(q, dtype=float) for q in configurations]
    key = hashlib.sha1("\0".join([xml, *(q.tobytes().hex() for q in configurations)])
                       .encode()).hexdigest()
    if key in _RESTING:
        return list(_RESTING[key])
    try:
        model = mujoco.MjModel.from_xml_string(xml, dict(b.assets))
    except ValueError as exc:
        raise SimulationError(f"MuJoCo could not compile {robot.name}'s bodies: {exc}") from None
    data = mujoco.MjData(model)
    m = robot.model
    jyaw = m.getJointId(PLATFORM_JOINTS[2])
    adr = []  # (MuJoCo qpos address, mobman q index) of every joint below the platform
    for j in range(jyaw + 1, m.njoints):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, idx.prefix + m.names[j])
        adr.append((int(model.jnt_qposadr[jid]), int(m.joints[j].idx_q)))
    parent = model.body_parentid
    candidates = []  # geom pairs of two bodies of the robot that MuJoCo does not filter
    for g1 in range(model.ngeom):
        for g2 in range(g1 + 1, model.ngeom):
            b1, b2 = int(model.geom_bodyid[g1]), int(model.geom_bodyid[g2])
            if b1 == b2 or b1 == 0 or b2 == 0 or parent[b1] == b2 or parent[b2] == b1:
                continue
            if not (model.geom_contype[g1] & model.geom_conaffinity[g2]
                    or model.geom_contype[g2] & model.geom_conaffinity[g1]):
                continue
            grand = parent[parent[b1]] == b2 or parent[parent[b2]] == b1
            candidates.append((g1, g2, b1, b2, GRANDPARENT_MARGIN_M if grand else 0.0))
    pairs: set[tuple[str, str]] = set()
    for q in configurations:
        q = np.asarray(q, dtype=float)
        mujoco.mj_resetData(model, data)
        for qa, iq in adr:
            data.qpos[qa] = q[iq]
        mujoco.mj_forward(model, data)
        for g1, g2, b1, b2, margin in candidates:
            reach = margin + 1e-3
            if mujoco.mj_geomDistance(model, data, g1, g2, reach, None) <= margin:
                pairs.add(tuple(sorted(model.body(b).name.removeprefix(idx.prefix)
                                       for b in (b1, b2))))
    out = sorted(pairs)
    if len(_RESTING) > 64:
        _RESTING.clear()
    _RESTING[key] = tuple(out)
    return out


#: resting_self_contacts' answers by robot bodies and configurations (a robot type's are the
#: same in every run of a process)
_RESTING: dict[str, tuple[tuple[str, str], ...]] = {}


def build_scene(
    robots: Sequence[MobileManipulator], q0: Sequence[np.ndarray], plant_dt: float,
    environment: Environment | None = None, rigid_object: RigidObject | None = None,
    floor_friction: float = 1.0,
    rest_configurations: Sequence[Sequence[np.ndarray]] | None = None,
) -> Scene:
    """The MJCF scene of a run: floor, robots at ``q0``, obstacles, the carried object.

    ``rest_configurations``: per robot, further configurations it rests in (e.g. the arm at
    its desired ``theta_d`` of eq. 18); the body pairs that touch in them or in ``q0`` are
    excluded from contact (:func:`resting_self_contacts`).
    """
    b = _Builder()
    b.option.set("timestep", repr(float(plant_dt)))
    b.floor(floor_friction)
    index = [b.robot(i, r, np.asarray(q, dtype=float))
             for i, (r, q) in enumerate(zip(robots, q0, strict=True))]
    excluded = []
    for i, (r, q) in enumerate(zip(robots, q0, strict=True)):
        extra = list(rest_configurations[i]) if rest_configurations is not None else []
        pairs = resting_self_contacts(r, [q, *extra])
        p = index[i].prefix
        for n1, n2 in pairs:
            ET.SubElement(b.contact, "exclude", body1=p + n1, body2=p + n2)
        excluded.append(pairs)
    obstacles = []
    if environment is not None:
        obstacles = [b.obstacle(k, ob) for k, ob in enumerate(environment.obstacles)]
    obj = b.rigid_object(rigid_object, index) if rigid_object is not None else None
    for parent in (b.tendon, b.actuator, b.equality, b.contact):
        if len(parent) == 0:
            b.root.remove(parent)
    ET.indent(b.root)
    xml = ET.tostring(b.root, encoding="unicode")
    return Scene(xml, dict(b.assets), index, obstacles, obj, b.warnings, excluded)
