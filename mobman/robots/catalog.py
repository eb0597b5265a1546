"""Bundled robots and :func:`load_robot`.

Bundled names: ``paper`` (the paper's robot, ``urdf/paper_mm.urdf``), ``tiago`` (PAL TIAGo from
example-robot-data on its differential drive), ``ur5-unicycle``, ``panda-omni``,
``kinova-carlike`` and ``z1-omni`` (example-robot-data arms on a box platform).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from mobman.errors import RobotSpecError, did_you_mean
from mobman.robots.model import MobileManipulator
from mobman.robots.spec import RobotSpec, spec_from_dict


def _urdf_dir() -> Path:
    """The project's own URDF folder: ``urdf/`` of the source tree, or the installed copy
    (``mobman/data/urdf``, a link to it in the source tree, files in a wheel).
    """
    package = Path(__file__).resolve().parent.parent
    for candidate in (package.parent / "urdf", package / "data" / "urdf"):
        if (candidate / "paper_mm.urdf").is_file():
            return candidate
    return package / "data" / "urdf"


#: The project's own URDF folder.
URDF_DIR = _urdf_dir()


def _erd_dir() -> Path:
    from mobman.robots.urdf_check import example_robot_data_package_dir

    return Path(example_robot_data_package_dir())


def _erd_robots() -> Path:
    return _erd_dir() / "example-robot-data" / "robots"


def _paper() -> RobotSpec:
    return RobotSpec(
        urdf=str(URDF_DIR / "paper_mm.urdf"),
        platform="unicycle",
        end_effector="end_effector",
        locked_joints=("left_wheel_joint", "right_wheel_joint"),
        name="paper",
        platform_velocity_limits=(1.0, 2.0),
        footprint_radius=0.30,
        home={"arm_joint_1": 0.0, "arm_joint_2": -0.6065, "arm_joint_3": 1.2346},
        wheels={"radius": 0.0975, "track": 0.43, "mass": 0.5},  # the URDF's drive wheels
    )


def _tiago() -> RobotSpec:
    d = _erd_dir()
    locked = [
        "head_1_joint", "head_2_joint", "wheel_left_joint", "wheel_right_joint",
    ]
    return RobotSpec(
        urdf=str(_erd_robots() / "tiago_description/robots/tiago_no_hand.urdf"),
        platform="unicycle",
        end_effector="arm_tool_link",
        locked_joints=locked,
        package_dirs=[str(d)],
        name="tiago",
        platform_velocity_limits=(1.0, 1.5),
        wheels={"radius": 0.0985, "track": 0.4044, "mass": 1.0},  # the URDF's drive wheels
        footprint_radius=0.30,
        home={"torso_lift_joint": 0.15, "arm_1_joint": 0.2, "arm_2_joint": -0.3,
              "arm_3_joint": -1.5, "arm_4_joint": 1.8, "arm_5_joint": -1.5,
              "arm_6_joint": 0.5, "arm_7_joint": 0.0},
    )


def _ur5_unicycle() -> RobotSpec:
    d = _erd_dir()
    return RobotSpec(
        urdf=str(_erd_robots() / "ur_description/urdf/ur5_robot.urdf"),
        platform="unicycle",
        end_effector="tool0",
        mount={"xyz": [0.15, 0.0, 0.35], "rpy": [0.0, 0.0, 0.0]},
        platform_body={"mass": 30.0, "size": [0.6, 0.5, 0.35]},
        package_dirs=[str(d)],
        name="ur5-unicycle",
        home={"shoulder_lift_joint": -1.2, "elbow_joint": 1.6, "wrist_1_joint": -1.9,
              "wrist_2_joint": -1.57},
    )


def _panda_omni() -> RobotSpec:
    d = _erd_dir()
    return RobotSpec(
        urdf=str(_erd_robots() / "panda_description/urdf/panda.urdf"),
        platform="omni",
        end_effector="panda_hand_tcp",
        mount={"xyz": [0.1, 0.0, 0.3], "rpy": [0.0, 0.0, 0.0]},
        locked_joints=("panda_finger_joint1", "panda_finger_joint2"),
        platform_body={"mass": 35.0, "size": [0.6, 0.6, 0.3]},
        package_dirs=[str(d)],
        name="panda-omni",
        home={"panda_joint2": -0.3, "panda_joint4": -2.2, "panda_joint6": 1.9,
              "panda_joint7": 0.785},
    )


def _kinova_carlike() -> RobotSpec:
    d = _erd_dir()
    return RobotSpec(
        urdf=str(_erd_robots() / "kinova_description/robots/kinova.urdf"),
        platform="carlike",
        end_effector="j2s6s200_end_effector",
        mount={"xyz": [0.2, 0.0, 0.3], "rpy": [0.0, 0.0, 0.0]},
        platform_body={"mass": 25.0, "size": [0.7, 0.45, 0.3]},
        package_dirs=[str(d)],
        name="kinova-carlike",
        wheelbase=0.5,
        home={"j2s6s200_joint_2": 2.9, "j2s6s200_joint_3": 1.3, "j2s6s200_joint_4": -2.07,
              "j2s6s200_joint_5": 1.4},
    )


def _z1_omni() -> RobotSpec:
    d = _erd_dir()
    return RobotSpec(
        urdf=str(_erd_robots() / "z1_description/urdf/z1.urdf"),
        platform="omni",
        end_effector="gripperMover",
        mount={"xyz": [0.1, 0.0, 0.3], "rpy": [0.0, 0.0, 0.0]},
        locked_joints=("jointGripper",),
        platform_body={"mass": 20.0, "size": [0.5, 0.45, 0.3]},
        package_dirs=[str(d)],
        name="z1-omni",
        home={"joint2": 1.2, "joint3": -1.2},
    )


BUNDLED: dict[str, Callable[[], RobotSpec]] = {
    "paper": _paper,
    "tiago": _tiago,
    "ur5-unicycle": _ur5_unicycle,
    "panda-omni": _panda_omni,
    "kinova-carlike": _kinova_carlike,
    "z1-omni": _z1_omni,
}


def bundled_spec(name: str) -> RobotSpec:
    """The :class:`mobman.robots.spec.RobotSpec` of a bundled robot."""
    try:
        return BUNDLED[name]()
    except KeyError:
        raise RobotSpecError(
            f"unknown robot {name!r}{did_you_mean(name, BUNDLED)}; bundled robots: "
            f"{', '.join(BUNDLED)}"
        ) from None


def load_robot(
    spec: str | Mapping[str, Any] | RobotSpec, base_dir: str | os.PathLike | None = None,
    **overrides: Any,
) -> MobileManipulator:
    """Build a :class:`mobman.robots.model.MobileManipulator`.

    Args:
        spec: a bundled name (see :data:`BUNDLED`), a dict with the keys ``urdf`` (path or XML
            text), ``platform`` (``"unicycle"``, ``"omni"``, ``"carlike"``), ``mount``
            (optional), ``end_effector``, ``locked_joints`` (optional), ... (see
            :class:`mobman.robots.spec.RobotSpec`), or a RobotSpec. A dict may also name a bundled
            robot with ``{"robot": "paper", ...overrides}``.
        base_dir: directory relative URDF paths are resolved against.
        overrides: RobotSpec fields replacing those of ``spec``.

    """
    if isinstance(spec, str):
        rs = bundled_spec(spec)
    elif isinstance(spec, RobotSpec):
        rs = spec
    elif isinstance(spec, Mapping):
        d = dict(spec)
        if "robot" in d:
            name = d.pop("robot")
            rs = bundled_spec(name)
            for k, v in d.items():
                if not hasattr(rs, k):
                    raise RobotSpecError(f"robot spec: unknown key {k!r}"
                                         f"{did_you_mean(k, vars(rs))}")
                if k == "urdf" and isinstance(v, (str, os.PathLike)) and base_dir is not None \
                        and not str(v).lstrip().startswith("<") and not os.path.isabs(v):
                    v = str(Path(base_dir) / v)  # relative to the scenario, not the shell
                setattr(rs, k, v)
        else:
            rs = spec_from_dict(d, Path(base_dir) if base_dir else None)
    else:
        raise RobotSpecError(
            f"load_robot: expected a name, a dict or a RobotSpec, got {type(spec).__name__}"
        )
    for k, v in overrides.items():
        if not hasattr(rs, k):
            raise RobotSpecError(f"load_robot: unknown override {k!r}")
        setattr(rs, k, v)
    return MobileManipulator(rs)
