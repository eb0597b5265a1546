"""What a mobile manipulator is made of, before any model is built: :class:`RobotSpec` (a URDF,
a platform kind, a mount, limits, servo settings), its checks and :func:`spec_from_dict`.
"""

from __future__ import annotations

import math
import numbers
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


#: the physical range of each numeric RobotSpec field and wheel entry: (lowest, highest,
#: lowest allowed?). A servo faster than 1e4 rad/s (1.6 kHz) or a viscous friction ten
#: times the servo gain is no velocity servo mobman's plants can integrate at their rates;
#: lengths are those of a vehicle (wheel track of 1 cm to 20 m).
SPEC_RANGES: dict[str, tuple[float, float, bool]] = {
    "wheelbase": (0.0, 100.0, False),                 # [m]
    "max_steer": (0.0, math.pi / 2, False),           # [rad]
    "platform_velocity_limits": (0.0, 1e3, False),    # [m/s, rad/s]
    "servo_bandwidth": (0.0, 1e4, False),             # [rad/s]
    "armature_ratio": (0.0, 100.0, False),
    "friction_ratio": (0.0, 10.0, True),
    "footprint_radius": (0.0, 100.0, False),          # [m]
    "home": (-1e3, 1e3, True),                        # [rad or m]
    "position_limits": (-1e3, 1e3, True),             # [rad or m]
    "mount": (-100.0, 100.0, True),                   # xyz [m] / rpy [rad]
    "platform_body.mass": (0.0, 1e5, False),          # [kg]
    "platform_body.size": (0.0, 100.0, False),        # [m]
    "wheels.radius": (0.005, 5.0, True),              # [m]
    "wheels.track": (0.01, 20.0, True),               # [m]
    "wheels.mass": (0.0, 1e4, False),                 # [kg]
    "wheels.caster_x": (0.0, 20.0, False),            # [m]
    "wheels.traction": (0.0, 1e6, False),             # [N]
    "wheels.yaw_torque": (0.0, 1e6, False),           # [N m]
    "wheels.steer_torque": (0.0, 1e6, False),         # [N m]
}


def range_text(bounds: tuple[float, float, bool]) -> str:
    """``"> 0 and <= 5"``, ``"in [-1, 1]"``: a range (lowest, highest, lowest allowed?) in words."""
    lo, hi, lo_ok = bounds
    if lo == 0.0:
        return f"{'>=' if lo_ok else '>'} 0" + ("" if math.isinf(hi) else f" and <= {hi:g}")
    return f"in {'[' if lo_ok else '('}{lo:g}, {hi:g}]"


def real_number(value: Any, field: str, bounds: tuple[float, float, bool] | None = None
                ) -> float:
    """``value`` as a float: a real number (not a bool, text, date or complex), finite, within
    ``bounds`` (lowest, highest, lowest allowed?); else a RobotSpecError naming ``field``.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise RobotSpecError(f"{field}: must be a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise RobotSpecError(f"{field}: must be finite, got {value!r}")
    if bounds is not None:
        lo, hi, lo_ok = bounds
        if x > hi or x < lo or (x == lo and not lo_ok):
            raise RobotSpecError(f"{field}: must be {range_text(bounds)}, got {value!r} "
                                 "(robots.spec.SPEC_RANGES)")
    return x


def _real_values(value: Any, field: str, bounds: tuple[float, float, bool] | None) -> None:
    """Every element of a (nested) list / tuple / array a real number within ``bounds``."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "fiu":
            raise RobotSpecError(f"{field}: must hold numbers, got an array of {value.dtype}")
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        for j, x in enumerate(value):
            _real_values(x, f"{field}[{j}]", bounds)
        return
    real_number(value, field, bounds)


def _names_to_numbers(value: Any, field: str, bounds: tuple[float, float, bool]) -> None:
    if not isinstance(value, Mapping):
        raise RobotSpecError(f"{field}: must be a table joint name -> value, got {value!r}")
    for k, x in value.items():
        if not isinstance(k, str):
            raise RobotSpecError(f"{field}: joint names must be text, got {k!r}")
        _real_values(x, f"{field}.{k}", bounds)


def check_spec(spec: RobotSpec) -> None:
    """Every field of ``spec`` of its documented type (bools, text, dates and complex numbers
    refused where numbers are expected, text where a list is) and within
    :data:`SPEC_RANGES`.

    Raises:
        RobotSpecError: naming the field and the value.

    """
    r = SPEC_RANGES
    urdf = spec.urdf
    if not isinstance(urdf, (str, os.PathLike)) or not str(urdf).strip():
        raise RobotSpecError(f"urdf: must be a file path or the URDF's XML text, got {urdf!r}")
    for key in ("platform", "end_effector", "name"):
        value = getattr(spec, key)
        if not isinstance(value, str):
            raise RobotSpecError(f"{key}: must be text, got {value!r}")
    if not spec.name.strip() or len(spec.name) > 200:
        raise RobotSpecError(f"name: must be 1 to 200 characters, got {spec.name!r}")
    if not isinstance(spec.check_meshes, (bool, np.bool_)):
        raise RobotSpecError(f"check_meshes: must be true/false, got {spec.check_meshes!r}")
    dirs = spec.package_dirs
    if isinstance(dirs, (str, bytes, os.PathLike)) or not isinstance(dirs, (list, tuple)):
        raise RobotSpecError(f"package_dirs: must be a list of folders, got {dirs!r} (one "
                             "folder is written as a list of one)")
    for j, d in enumerate(dirs):
        if not isinstance(d, (str, os.PathLike)) or not str(d).strip():
            raise RobotSpecError(f"package_dirs[{j}]: must be a folder path, got {d!r}")
    locked = spec.locked_joints
    if isinstance(locked, Mapping):
        _names_to_numbers(locked, "locked_joints", r["home"])
    elif isinstance(locked, (str, bytes)) or not isinstance(locked, (list, tuple)):
        raise RobotSpecError(f"locked_joints: must be a list of joint names or a table name "
                             f"-> position, got {locked!r}")
    elif not all(isinstance(x, str) for x in locked):
        raise RobotSpecError(f"locked_joints: joint names must be text, got {locked!r}")
    for key in ("wheelbase", "max_steer", "armature_ratio", "friction_ratio"):
        real_number(getattr(spec, key), key, r[key])
    if spec.footprint_radius is not None:
        real_number(spec.footprint_radius, "footprint_radius", r["footprint_radius"])
    if spec.platform_velocity_limits is not None:
        if isinstance(spec.platform_velocity_limits, (str, bytes, Mapping)):
            raise RobotSpecError("platform_velocity_limits: must be a list of numbers, got "
                                 f"{spec.platform_velocity_limits!r}")
        _real_values(spec.platform_velocity_limits, "platform_velocity_limits",
                     r["platform_velocity_limits"])
    bw = spec.servo_bandwidth
    if not isinstance(bw, Mapping):
        raise RobotSpecError(f"servo_bandwidth: must be a table {{platform, arm}} [rad/s], got "
                             f"{bw!r}")
    for k, x in bw.items():
        real_number(x, f"servo_bandwidth.{k}", r["servo_bandwidth"])
    _names_to_numbers(spec.home, "home", r["home"])
    limits = spec.position_limits
    _names_to_numbers(limits, "position_limits", r["position_limits"])
    for k, pair in limits.items():
        if not isinstance(pair, (list, tuple)) or len(pair) != 2 or not pair[0] < pair[1]:
            raise RobotSpecError(f"position_limits.{k}: must be [lower, upper] with lower < "
                                 f"upper, got {pair!r}")
    mount = spec.mount
    if isinstance(mount, Mapping):
        for k, x in mount.items():
            if isinstance(x, (str, bytes)):
                raise RobotSpecError(f"mount.{k}: must be 3 numbers, got {x!r}")
            _real_values(x, f"mount.{k}", r["mount"])
    elif mount is not None and not isinstance(mount, pin.SE3):
        if isinstance(mount, (str, bytes)):
            raise RobotSpecError(f"mount: must be {{xyz, rpy}} or a 4x4 matrix, got {mount!r}")
        _real_values(mount, "mount", None)
    body = spec.platform_body
    if body is not None:
        if not isinstance(body, Mapping):
            raise RobotSpecError(f"platform_body: must be a table {{mass, size}}, got {body!r}")
        unknown = set(body) - {"mass", "size"}
        if unknown:
            raise RobotSpecError(f"platform_body: unknown keys {sorted(unknown)}; valid: mass, "
                                 "size")
        if "mass" in body:
            real_number(body["mass"], "platform_body.mass", r["platform_body.mass"])
        if "size" in body:
            size = body["size"]
            if not isinstance(size, (list, tuple, np.ndarray)) or len(size) != 3:
                raise RobotSpecError(f"platform_body.size: must be 3 lengths [m], got {size!r}")
            _real_values(size, "platform_body.size", r["platform_body.size"])
    check_wheels(spec.wheels)
    for k, x in (spec.wheels or {}).items():
        real_number(x, f"wheels.{k}", r[f"wheels.{k}"])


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
