"""What a platform's velocity servo holds at steady state under the command envelope.

Eq. 3 at steady state on a straight line gives ``v = (H / P) v_ref`` (``P = H + b``, b the
servo's viscous friction), so a reference clipped to the velocity limit (the compensation's
``saturate`` = ``"platform"`` or ``"all"``) tops out at ``H / (H + b)`` of it; unclipped
(``"none"``), at the limit itself. The checks before a run and the formation acquisition both
plan within these speeds, less a headroom the kinematic law needs to correct its errors.
"""

from __future__ import annotations

import math

import numpy as np

from mobman.robots.model import MobileManipulator

__all__ = ["SPEED_HEADROOM", "steady_platform_rate", "steady_platform_speed"]

#: share of the platform speed the servo holds that a planned motion leaves free: the
#: kinematic law needs headroom above the desired motion to correct its errors
SPEED_HEADROOM = 0.10


def _held_ratio(robot: MobileManipulator, saturate: str) -> np.ndarray:
    """``H / (H + b)`` of each platform input (1 when the reference is not clipped)."""
    nv_p = robot.platform.nv
    if saturate == "none":
        return np.ones(nv_p)
    servo = robot.servo
    return np.minimum(np.asarray(servo.H[:nv_p], dtype=float)
                      / np.asarray(servo.P[:nv_p], dtype=float), 1.0)


def steady_platform_speed(robot: MobileManipulator, saturate: str) -> float:
    """The platform speed in the plane [m/s] the velocity servo holds with its reference at the
    velocity limit (module doc): ``H / (H + b)`` of the limit with a clipped reference
    (``saturate`` = ``"platform"`` or ``"all"``), the limit itself with ``"none"``; an omni
    platform's forward and lateral speeds together.
    """
    lim = np.asarray(robot.velocity_limit, dtype=float)
    ratio = _held_ratio(robot, saturate)
    if robot.platform.kind == "omni":
        return float(math.hypot(lim[0] * ratio[0], lim[1] * ratio[1]))
    return float(lim[0] * ratio[0])


def steady_platform_rate(robot: MobileManipulator, saturate: str) -> float:
    """The platform's turning rate [rad/s] the servo holds at steady state, as
    :func:`steady_platform_speed`: its yaw input's (unicycle, omni), or for a car-like
    platform, which turns through its speed, that speed over its smallest turning radius
    (``u tan(max_steer) / wheelbase``).
    """
    kind = robot.platform.kind
    if kind == "carlike":
        return steady_platform_speed(robot, saturate) / robot.platform.min_turning_radius_m
    k = 2 if kind == "omni" else 1
    return float(robot.velocity_limit[k] * _held_ratio(robot, saturate)[k])
