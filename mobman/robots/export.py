"""The assembled mobile manipulator as one URDF file, built and written with yourdfpy.

:func:`export_urdf` writes what mobman controls: the Pinocchio model of
:class:`mobman.robots.model.MobileManipulator` (platform joints + the arm on its mount, locked
joints removed), joint for joint, so that the end-effector placement of the file at a
configuration equals ``robot.kinematics(q).h`` and ``robot.data.oMf[robot.ee_frame_id]``.

What the file holds:

- the root link ``mobman_origin`` (the world's floor-level origin), then the platform on three
  joints, as mobman models it: ``mobman_base_x`` and ``mobman_base_y`` (prismatic along the
  world's x and y, links ``mobman_base_x_link`` and ``mobman_base_y_link`` with a small mass,
  :data:`SLIDER_MASS_KG`, which MuJoCo requires of moving bodies) and ``mobman_base_yaw``
  (continuous about z) carrying the link ``mobman_platform``: the platform frame, at floor
  level on the yaw axis. A car-like platform adds ``mobman_steer`` (revolute about z, at the
  wheelbase ahead of the platform frame, limited to +-max_steer) and its link
  ``mobman_steer_link``;
- one link per arm joint, named after the URDF link it moves, with the joint's name, type
  (``continuous`` for the URDF's continuous joints), origin, axis and limits (the robot's
  position limits, tightened by the spec's ``position_limits``; the URDF's velocity and effort
  limits; the platform joints get the robot's platform velocity limits). Every link a locked
  or fixed joint attached is kept as a massless link fixed to the link of the joint that moves
  it (the end-effector frame among them), so tools can look frames up by their URDF names;
- inertias: each moving link carries Pinocchio's inertia of its joint's body (the sum of the
  links fused into it), with principal moments raised where needed to satisfy the triangle
  inequality MuJoCo checks (``I1 + I2 >= I3``); :attr:`UrdfExport.warnings` names each link
  changed and by how much;
- collision geometry from :func:`mobman.robots.collision.collision_assets`: boxes, spheres and
  cylinders as URDF primitives; capsules and meshes as convex binary STL files in the folder
  ``<file stem>_meshes/`` beside the file (referenced by a relative path); the same shapes as
  visuals, coloured;
- a ``<mujoco><compiler fusestatic="false" strippath="false"/></mujoco>`` element, so that
  MuJoCo's URDF import keeps the fixed links (the end-effector) as bodies and finds the meshes.

The file loads in yourdfpy, Pinocchio (``pin.buildModelFromUrdf``; continuous joints there are
2-dimensional in q: cos, sin) and MuJoCo (``mujoco.MjModel.from_xml_path``).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pinocchio as pin

from mobman._annotations import resolved_fields
from mobman.errors import RobotSpecError
from mobman.robots.assembly import PLATFORM_JOINTS
from mobman.robots.model import MobileManipulator

__all__ = ["SLIDER_MASS_KG", "UrdfExport", "UrdfRobot", "export_urdf", "urdf_robot"]

#: Mass of each of the two massless platform slider links in the file [kg] (MuJoCo refuses a
#: moving body of zero mass); 1 g, with a 1e-6 kg m^2 isotropic inertia.
SLIDER_MASS_KG = 1.0e-3
_SLIDER_INERTIA = 1.0e-6
#: Smallest principal moment of inertia written [kg m^2].
MIN_INERTIA = 1.0e-9
#: Position bounds at or beyond this are unbounded (continuous joints, the platform's x and y).
_UNBOUNDED = 1.0e8
_ROOT = "mobman_origin"
_PLATFORM_LINK = "mobman_platform"
_COLOURS = {"platform": (0.35, 0.35, 0.4, 1.0), "arm": (0.85, 0.55, 0.2, 1.0)}


@resolved_fields
class UrdfRobot(NamedTuple):
    """What :func:`urdf_robot` returns.

    Attributes:
        robot: the ``yourdfpy.Robot``.
        files: mesh file name (relative to the URDF file) -> binary STL bytes.
        joints: names of the moving joints, in mobman's configuration order (q).
        end_effector: the link of the end-effector frame.
        warnings: what was changed to make the file loadable, naming the link or file.

    """

    robot: Any
    files: dict[str, bytes]
    joints: list[str]
    end_effector: str
    warnings: list[str]


@dataclass(frozen=True)
class UrdfExport:
    """What :func:`export_urdf` wrote.

    Attributes:
        path: the URDF file.
        meshes: the STL files written beside it (in ``<stem>_meshes/``).
        links: names of the file's links, root first.
        joints: names of its moving joints, in mobman's configuration order (q).
        end_effector: the link of the end-effector frame (the spec's ``end_effector``).
        warnings: what was changed to make the file loadable (inertias raised, meshes
            simplified or skipped), naming the link or file.

    """

    path: Path
    meshes: list[Path]
    links: list[str]
    joints: list[str]
    end_effector: str
    warnings: list[str]


def _origin(M: pin.SE3) -> np.ndarray:
    return np.asarray(M.homogeneous, dtype=float).copy()


def _pose(pos: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = quat_wxyz
    T = np.eye(4)
    T[:3, :3] = pin.Quaternion(w, x, y, z).normalized().toRotationMatrix()
    T[:3, 3] = pos
    return T


def _rpy(R: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw of a rotation matrix, refined so that ``rpyToMatrix(rpy)`` gives ``R``
    back to rounding error also near pitch = +-pi/2, where the closed form loses digits.
    """
    rpy = np.asarray(pin.rpy.matrixToRpy(R), dtype=float)
    for _ in range(4):
        err = pin.log3(pin.rpy.rpyToMatrix(rpy).T @ R)
        if np.max(np.abs(err)) < 1e-16:
            break
        J = pin.rpy.computeRpyJacobian(rpy, pin.LOCAL)
        rpy = rpy + np.linalg.lstsq(J, err, rcond=1e-12)[0]
    return rpy


def _writer_class():
    """The URDF class of yourdfpy, writing origins at full precision (:func:`_rpy`)."""
    import yourdfpy
    from lxml import etree

    class _Writer(yourdfpy.URDF):
        def _write_origin(self, xml_parent, origin):  # noqa: ANN001, ANN202
            if origin is None:
                return
            origin = np.asarray(origin, dtype=float)
            etree.SubElement(xml_parent, "origin", attrib={
                "xyz": " ".join(repr(float(x) + 0.0) for x in origin[:3, 3]),  # no -0.0
                "rpy": " ".join(repr(float(x) + 0.0) for x in _rpy(origin[:3, :3])),
            })

    return _Writer


def _axis_and_type(joint: pin.JointModel) -> tuple[str, np.ndarray]:
    name = joint.shortname()
    fixed_axes = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}
    if name.startswith("JointModelR") and name[-1] in fixed_axes and "Unaligned" not in name:
        return "revolute", np.array(fixed_axes[name[-1]])
    if name.startswith("JointModelP") and name[-1] in fixed_axes and "Unaligned" not in name:
        return "prismatic", np.array(fixed_axes[name[-1]])
    if name == "JointModelRevoluteUnaligned":
        return "revolute", np.asarray(joint.axis, dtype=float).copy()
    if name == "JointModelPrismaticUnaligned":
        return "prismatic", np.asarray(joint.axis, dtype=float).copy()
    raise RobotSpecError(f"URDF export: joint type {name} is not supported")


def _inertial(inertia: pin.Inertia, link: str, warnings: list[str]):
    """The ``yourdfpy.Inertial`` of a Pinocchio inertia, made acceptable to MuJoCo."""
    import yourdfpy

    mass = float(inertia.mass)
    I = np.asarray(inertia.inertia, dtype=float)
    I = 0.5 * (I + I.T)
    lam, R = np.linalg.eigh(I)
    fixed = np.maximum(lam, MIN_INERTIA)
    order = np.argsort(fixed)
    a, b, c = fixed[order]
    if a + b < c:
        add = 0.5 * (c - a - b) * (1.0 + 1e-9)
        fixed[order[0]] += add
        fixed[order[1]] += add
    if np.any(np.abs(fixed - lam) > 1e-12 * max(1.0, float(np.max(np.abs(lam))))):
        warnings.append(
            f"link {link!r}: principal moments of inertia {np.round(lam, 9).tolist()} raised to "
            f"{np.round(fixed, 9).tolist()} kg m^2 (MuJoCo needs positive moments with "
            f"I1 + I2 >= I3)"
        )
        I = R @ np.diag(fixed) @ R.T
    origin = np.eye(4)
    origin[:3, 3] = inertia.lever
    return yourdfpy.Inertial(origin=origin, mass=mass, inertia=I)


def _joint_limit(robot: MobileManipulator, jid: int, jtype: str):
    import yourdfpy

    model = robot.model
    j = model.joints[jid]
    name = model.names[jid]
    lower, upper = float(robot.lower[j.idx_q]), float(robot.upper[j.idx_q])
    vlim = robot.velocity_limit
    nv_p = robot.nv_p
    if name in (PLATFORM_JOINTS[0], PLATFORM_JOINTS[1]):
        velocity = float(vlim[0])
    elif name == PLATFORM_JOINTS[2]:
        if robot.platform.kind == "carlike":
            velocity = float(vlim[0] * math.tan(robot.platform.max_steer)
                             / robot.platform.wheelbase)
        else:
            velocity = float(vlim[nv_p - 1])
    elif name == PLATFORM_JOINTS[3]:
        velocity = float(vlim[1])
    else:
        velocity = float(model.velocityLimit[j.idx_v])
    effort = float(model.effortLimit[j.idx_v])
    if not (math.isfinite(effort) and effort > 0):
        effort = None
    if not math.isfinite(velocity) or velocity <= 0:
        velocity = None
    unbounded = lower <= -_UNBOUNDED and upper >= _UNBOUNDED
    if unbounded and jtype == "revolute":
        return "continuous", yourdfpy.Limit(effort=effort, velocity=velocity)
    if unbounded:
        lower, upper = -_UNBOUNDED, _UNBOUNDED
    return jtype, yourdfpy.Limit(effort=effort, velocity=velocity, lower=lower, upper=upper)


def urdf_robot(robot: MobileManipulator, mesh_folder: str = "meshes") -> UrdfRobot:
    """The robot as a ``yourdfpy.Robot`` and the STL files its collision geometry needs.

    Args:
        robot: the mobile manipulator.
        mesh_folder: folder, relative to the URDF file, the mesh filenames point into.

    Returns:
        The yourdfpy robot, the STL files and the names of the links and joints.

    Raises:
        RobotSpecError: a joint type the URDF cannot express.
        URDFError: a collision mesh cannot be read.

    """
    import trimesh
    import yourdfpy

    from mobman.robots.collision import collision_assets

    model = robot.model
    warnings: list[str] = []
    used: set[str] = {_ROOT}
    joint_link: dict[int, str] = {0: _ROOT}
    frames = list(model.frames)
    body_of_joint: dict[int, int] = {}
    for fid, f in enumerate(frames):
        if (f.type == pin.FrameType.BODY and f.parentJoint > 0
                and f.parentJoint not in body_of_joint
                and frames[f.parentFrame].type == pin.FrameType.JOINT
                and f.placement.isIdentity()):
            body_of_joint[f.parentJoint] = fid
    special = {PLATFORM_JOINTS[0]: "mobman_base_x_link", PLATFORM_JOINTS[1]: "mobman_base_y_link",
               PLATFORM_JOINTS[2]: _PLATFORM_LINK, PLATFORM_JOINTS[3]: "mobman_steer_link"}

    def unique(name: str) -> str:
        out, k = name, 1
        while out in used:
            out, k = f"{name}_{k}", k + 1
        used.add(out)
        return out

    links: dict[str, yourdfpy.Link] = {_ROOT: yourdfpy.Link(name=_ROOT)}
    joints: list[yourdfpy.Joint] = []
    q_names: list[str] = []
    consumed: set[int] = set()
    for jid in range(1, model.njoints):
        jname = model.names[jid]
        if jname in special:
            lname = unique(special[jname])
        elif jid in body_of_joint:
            lname = unique(frames[body_of_joint[jid]].name)
            consumed.add(body_of_joint[jid])
        else:
            lname = unique(f"{jname}_link")
        joint_link[jid] = lname
        if jname in (PLATFORM_JOINTS[0], PLATFORM_JOINTS[1]):
            inertial = yourdfpy.Inertial(origin=np.eye(4), mass=SLIDER_MASS_KG,
                                         inertia=np.eye(3) * _SLIDER_INERTIA)
        else:
            inertial = _inertial(model.inertias[jid], lname, warnings)
        links[lname] = yourdfpy.Link(name=lname, inertial=inertial)
        jtype, axis = _axis_and_type(model.joints[jid])
        jtype, limit = _joint_limit(robot, jid, jtype)
        joints.append(yourdfpy.Joint(
            name=jname, type=jtype, parent=joint_link[int(model.parents[jid])], child=lname,
            origin=_origin(model.jointPlacements[jid]), axis=axis, limit=limit,
        ))
        q_names.append(jname)
    # fixed links (locked joints' and fixed joints' links, the end-effector, ...)
    ee_link = None
    fixed_names = {f.name for f in frames if f.type == pin.FrameType.FIXED_JOINT}
    for fid, f in enumerate(frames):
        if f.type != pin.FrameType.BODY or fid in consumed or f.parentJoint == 0:
            continue
        if f.name in used:
            continue  # a link of that name exists already
        lname = unique(f.name)
        links[lname] = yourdfpy.Link(name=lname)
        prev = frames[f.parentFrame]
        jname = prev.name if (prev.type == pin.FrameType.FIXED_JOINT
                              and prev.name in fixed_names) else f"{lname}_fixed"
        fixed_names.discard(jname)
        joints.append(yourdfpy.Joint(
            name=jname, type="fixed", parent=joint_link[f.parentJoint], child=lname,
            origin=_origin(f.placement),
        ))
        if f.name == robot.ee_frame:
            ee_link = lname
    if ee_link is None:
        ee = model.frames[robot.ee_frame_id]
        if robot.ee_frame in links:
            ee_link = robot.ee_frame
        else:  # an operational frame, not a link
            ee_link = unique(robot.ee_frame)
            links[ee_link] = yourdfpy.Link(name=ee_link)
            joints.append(yourdfpy.Joint(
                name=f"{ee_link}_fixed", type="fixed", parent=joint_link[ee.parentJoint],
                child=ee_link, origin=_origin(ee.placement),
            ))
    # collision geometry (and the same shapes as visuals)
    assets = collision_assets(robot)
    warnings.extend(assets.warnings)
    files: dict[str, bytes] = {}
    for g in assets.geoms:
        link = links[joint_link[g.joint]]
        origin = _pose(g.pos, g.quat)
        if g.kind == "box":
            geometry = yourdfpy.Geometry(box=yourdfpy.Box(size=2.0 * np.asarray(g.size)))
        elif g.kind == "sphere":
            geometry = yourdfpy.Geometry(sphere=yourdfpy.Sphere(radius=float(g.size[0])))
        elif g.kind == "cylinder":
            geometry = yourdfpy.Geometry(cylinder=yourdfpy.Cylinder(
                radius=float(g.size[0]), length=2.0 * float(g.size[1])))
        else:
            if g.kind == "capsule":
                mesh = trimesh.creation.capsule(height=2.0 * float(g.size[1]),
                                                radius=float(g.size[0]), count=[16, 16])
                data = mesh.export(file_type="stl")
            else:
                data = assets.meshes[g.mesh]
            fname = f"{mesh_folder}/{g.name}.stl"
            files[fname] = data
            geometry = yourdfpy.Geometry(mesh=yourdfpy.Mesh(filename=fname))
        link.collisions.append(yourdfpy.Collision(name=g.name, origin=origin, geometry=geometry))
        colour = "platform" if g.name.startswith("platform_") else "arm"
        link.visuals.append(yourdfpy.Visual(
            name=g.name, origin=origin, geometry=geometry,
            material=yourdfpy.Material(name=colour,
                                       color=yourdfpy.Color(rgba=np.array(_COLOURS[colour]))),
        ))
    urdf_name = "".join(c if c.isalnum() or c in "_-" else "_" for c in robot.name) or "robot"
    return UrdfRobot(yourdfpy.Robot(name=urdf_name, links=list(links.values()), joints=joints),
                     files, q_names, ee_link, warnings)


def export_urdf(robot: MobileManipulator | str, path: str | os.PathLike) -> UrdfExport:
    """Write the assembled mobile manipulator to ``path`` as one URDF (module docstring).

    Args:
        robot: a :class:`mobman.robots.model.MobileManipulator` or a bundled robot's name
            (``mobman robots`` lists them).
        path: the ``.urdf`` file to write; its STL meshes go to ``<stem>_meshes/`` beside it
            (both replaced when they exist).

    Returns:
        What was written.

    Raises:
        RobotSpecError: an unknown robot name, a joint type the URDF cannot express, or a path
            that is not a ``.urdf`` file in an existing folder.
        URDFError: a collision mesh of the robot cannot be read.

    """
    import yourdfpy
    from lxml import etree

    if isinstance(robot, str):
        from mobman.robots.catalog import load_robot

        robot = load_robot(robot)
    if not isinstance(robot, MobileManipulator):
        raise RobotSpecError(
            f"export_urdf: expected a MobileManipulator or a bundled robot's name, got "
            f"{type(robot).__name__}"
        )
    path = Path(path)
    if path.suffix.lower() != ".urdf":
        raise RobotSpecError(f"export_urdf: {str(path)!r} must end in .urdf")
    if not path.parent.is_dir():
        raise RobotSpecError(f"export_urdf: folder {str(path.parent)!r} does not exist")
    folder = f"{path.stem}_meshes"
    built = urdf_robot(robot, folder)
    doc = _writer_class()(robot=built.robot, build_scene_graph=False, load_meshes=False,
                          filename_handler=yourdfpy.filename_handler_null).write_xml()
    root = doc.getroot()
    mj = etree.SubElement(root, "mujoco")
    etree.SubElement(mj, "compiler", fusestatic="false", strippath="false")
    written: list[Path] = []
    if built.files:
        (path.parent / folder).mkdir(exist_ok=True)
        for rel, data in built.files.items():
            target = path.parent / rel
            target.write_bytes(data)
            written.append(target)
    doc.write(str(path), xml_declaration=True, pretty_print=True, encoding="utf-8")
    return UrdfExport(path=path, meshes=written, links=[link.name for link in built.robot.links],
                      joints=built.joints, end_effector=built.end_effector,
                      warnings=built.warnings)
