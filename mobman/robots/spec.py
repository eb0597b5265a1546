"""What a mobile manipulator is made of, before any model is built: :class:`RobotSpec` (a URDF,
a platform kind, a mount, limits, servo settings), its checks and :func:`spec_from_dict`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from mobman.errors import RobotSpecError


@dataclass(frozen=True)
class ServoParameters:
    """Diagonal velocity-servo parameters of eq. 3, one entry per mobility input.

    The servo of input i applies ``tau_i = H_i (v_ref_i - v_i) - b_i v_i`` through an actuator of
    reflected inertia ``D_i``; with the rigid body's ``Mbar v_dot + Cbar v + Gbar = tau`` this is
    eq. 3 with ``P = H + b``.

    Attributes:
        H: servo gains [N s/m or N m s/rad], known to the controller (Remark 8).
        D: actuator (armature) inertias [kg or kg m^2].
        P: ``H + b``, servo gain plus viscous friction.

    """

    H: np.ndarray
    D: np.ndarray
    P: np.ndarray


@dataclass
class RobotSpec:
    """What is needed to build a :class:`mobman.robots.model.MobileManipulator` (see
    :func:`mobman.load_robot`).

    Attributes:
        urdf: path to a URDF file or the XML text itself.
        platform: ``"unicycle"``, ``"omni"`` or ``"carlike"``.
        end_effector: name of the frame whose position is controlled.
        mount: pose of the URDF's root on the platform, ``{"xyz": [..], "rpy": [..]}`` [m, rad]
            or a 4x4 homogeneous matrix; identity when the URDF already contains the platform.
        locked_joints: joints that take no part in the task, a list of names (locked at 0 or at
            their lower limit when 0 is outside it) or a mapping name -> position.
        platform_body: ``None`` when the URDF contains the platform's body (e.g. TIAGo, the
            paper's robot); otherwise a dict ``{"mass": kg, "size": [lx, ly, lz] m}`` of a box
            platform added below the mount.
        package_dirs: directories where ``package://`` mesh URIs are looked up.
        name: a label for the robot.
        wheelbase: car-like wheelbase [m]; max_steer: steering limit [rad].
        platform_velocity_limits: limits of the platform's mobility inputs [m/s, rad/s].
        servo_bandwidth: ``{"platform": rad/s, "arm": rad/s}``: the servo gains are
            ``H_i = bandwidth_i (Mbar_ii + D_i)`` at the home configuration.
        armature_ratio: ``D_i = armature_ratio * Mbar_ii`` at home.
        friction_ratio: ``P_i = H_i (1 + friction_ratio)``.
        footprint_radius: radius of the disc bounding the platform [m] (for obstacles).
        home: arm joint positions used for the servo defaults and as the default initial arm
            configuration (name -> rad/m); missing joints are at 0 (clipped into limits).
        check_meshes: fail when a referenced mesh file is missing.
        position_limits: tighter (software) joint limits, name -> (lower, upper) [rad or m],
            inside the URDF's.
        wheels: the wheels a physics plant (MuJoCo) puts under the platform, a dict of
            ``radius`` [m], ``track`` [m] (between the driven wheels), ``mass`` [kg per wheel],
            ``caster_x`` [m], ``traction`` [N] (the u servo's force limit), ``yaw_torque``
            [N m], ``steer_torque`` [N m]; missing entries: :mod:`mobman.world.mujoco_scene`'s
            defaults. mobman's own plant and the controller do not use them.

    """

    urdf: str | os.PathLike
    platform: str = "unicycle"
    end_effector: str = ""
    mount: Any = None
    locked_joints: Sequence[str] | Mapping[str, float] = ()
    platform_body: Mapping[str, Any] | None = None
    package_dirs: Sequence[str | os.PathLike] = ()
    name: str = "robot"
    wheelbase: float = 0.5
    max_steer: float = 0.6
    platform_velocity_limits: Sequence[float] | None = None
    servo_bandwidth: Mapping[str, float] = field(
        default_factory=lambda: {"platform": 5.0, "arm": 100.0}
    )
    armature_ratio: float = 0.1
    friction_ratio: float = 0.05
    footprint_radius: float | None = None
    home: Mapping[str, float] = field(default_factory=dict)
    check_meshes: bool = True
    position_limits: Mapping[str, Sequence[float]] = field(default_factory=dict)
    wheels: Mapping[str, float] | None = None


SPEC_KEYS = frozenset(RobotSpec.__dataclass_fields__)


def mount_placement(mount: Any) -> pin.SE3:
    """The pose of the URDF's root on the platform (:attr:`RobotSpec.mount`), checked."""
    if mount is None:
        return pin.SE3.Identity()
    if isinstance(mount, pin.SE3):
        return mount.copy()
    if isinstance(mount, Mapping):
        unknown = set(mount) - {"xyz", "rpy"}
        if unknown:
            raise RobotSpecError(f"mount: unknown keys {sorted(unknown)}; valid: xyz, rpy")
        xyz = finite_vector(mount.get("xyz", (0.0, 0.0, 0.0)), 3, "mount.xyz")
        rpy = finite_vector(mount.get("rpy", (0.0, 0.0, 0.0)), 3, "mount.rpy")
        return pin.SE3(pin.rpy.rpyToMatrix(rpy), xyz)
    arr = np.asarray(mount, dtype=float)
    if arr.shape != (4, 4) or not np.all(np.isfinite(arr)):
        raise RobotSpecError("mount must be {xyz, rpy} or a finite 4x4 homogeneous matrix")
    R = arr[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise RobotSpecError("mount: the 3x3 block is not a rotation matrix")
    return pin.SE3(R, arr[:3, 3])


def finite_vector(value: Any, n: int, name: str) -> np.ndarray:
    """``value`` as n finite floats, or a RobotSpecError naming ``name``."""
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise RobotSpecError(f"{name}: expected {n} numbers, got {value!r}") from exc
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise RobotSpecError(f"{name}: expected {n} finite numbers, got {value!r}")
    return arr


#: the wheel radius a physics plant uses when ``RobotSpec.wheels`` names none [m]
WHEEL_RADIUS_M = 0.08

#: the keys of RobotSpec.wheels
WHEEL_KEYS = ("radius", "track", "mass", "caster_x", "traction", "yaw_torque", "steer_torque")


def check_wheels(wheels: Any) -> None:
    """Check :attr:`RobotSpec.wheels`: known keys, numbers > 0."""
    if wheels is None:
        return
    if not isinstance(wheels, Mapping):
        raise RobotSpecError(f"wheels: expected a table of {', '.join(WHEEL_KEYS)}, got "
                             f"{wheels!r}")
    for k, val in wheels.items():
        if k not in WHEEL_KEYS:
            raise RobotSpecError(f"wheels: unknown key {k!r}; valid: {', '.join(WHEEL_KEYS)}")
        if isinstance(val, bool) or not isinstance(val, (int, float)) or not (
            math.isfinite(val) and val > 0
        ):
            raise RobotSpecError(f"wheels.{k}: must be a number > 0, got {val!r}")


def spec_from_dict(d: Mapping[str, Any], base_dir: Path | None = None) -> RobotSpec:
    """Build a :class:`RobotSpec` from a dict, rejecting unknown keys by name."""
    if not isinstance(d, Mapping):
        raise RobotSpecError(f"a robot spec must be a name or a dict, got {type(d).__name__}")
    unknown = set(d) - SPEC_KEYS
    if unknown:
        raise RobotSpecError(
            f"robot spec: unknown keys {sorted(unknown)}; valid: {', '.join(sorted(SPEC_KEYS))}"
        )
    if "urdf" not in d:
        raise RobotSpecError("robot spec: missing key 'urdf' (a path or the XML text)")
    kw = dict(d)
    urdf = kw["urdf"]
    if isinstance(urdf, (str, os.PathLike)) and base_dir is not None:
        s = str(urdf)
        if not s.lstrip().startswith("<") and not os.path.isabs(s):
            kw["urdf"] = str(base_dir / s)
    return RobotSpec(**kw)
