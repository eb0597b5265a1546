"""Visual geometry of a mobile manipulator (for the viewer), built on demand.

Only the visual geometry is built (never the collision meshes: the viewer does not show them and
the replay file must stay small). The control layers never need it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from mobman.errors import URDFError
from mobman.robots.spec import mount_placement

if TYPE_CHECKING:
    from mobman.robots.model import MobileManipulator


def _platform_geometry(robot: MobileManipulator, base: pin.Model) -> pin.GeometryModel:
    import coal

    geom = pin.GeometryModel()
    body = robot.spec.platform_body
    jyaw = base.getJointId("mobman_base_yaw")
    if body is not None:
        size = np.asarray(body.get("size", (0.6, 0.5, 0.3)), dtype=float)
        obj = pin.GeometryObject(
            "mobman_platform_body", jyaw, pin.SE3(np.eye(3), np.array([0, 0, size[2] / 2])),
            coal.Box(*size),
        )
        obj.meshColor = np.array([0.35, 0.35, 0.4, 1.0])
        geom.addGeometryObject(obj)
    if robot.platform.kind == "carlike":
        js = base.getJointId("mobman_steer")
        wheel = pin.GeometryObject(
            "mobman_front_wheel", js,
            pin.SE3(pin.rpy.rpyToMatrix(np.array([np.pi / 2, 0, 0])), np.array([0, 0, 0.1])),
            coal.Cylinder(0.1, 0.06),
        )
        wheel.meshColor = np.array([0.1, 0.1, 0.1, 1.0])
        geom.addGeometryObject(wheel)
    return geom


def build_visual_model(robot: MobileManipulator) -> pin.GeometryModel:
    """Visual GeometryModel matching ``robot.model`` joint for joint."""
    xml = robot._xml
    arm = pin.buildModelFromXML(xml)
    try:
        arm_geom = pin.buildGeomFromUrdfString(arm, xml, pin.GeometryType.VISUAL)
    except (RuntimeError, ValueError) as exc:
        raise URDFError(str(robot._source), f"visual geometry could not be loaded: {exc}") from exc
    if robot._lock_ids:
        arm, geoms = pin.buildReducedModel(arm, [arm_geom], robot._lock_ids, robot._q_lock)
        arm_geom = geoms[0]
    base, fid = robot._platform_model()
    base_geom = _platform_geometry(robot, base)
    model, geom = pin.appendModel(
        base, arm, base_geom, arm_geom, fid, mount_placement(robot.spec.mount)
    )
    if model.nq != robot.model.nq or list(model.names) != list(robot.model.names):
        raise URDFError(str(robot._source), "visual model does not match the kinematic model")
    return geom
