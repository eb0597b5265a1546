"""The avoidance layer (paper eq. 16-18): the platform's obstacle avoidance from its laser and
from its team-mates, in the null space of the end-effector task.

Its modules: :mod:`mobman.control.avoidance.platform` (the repulsion of eq. 16-17, Lambda's
platform entries, :class:`PlatformAvoidance`, one robot's layer as the team controller runs
it), :mod:`mobman.control.avoidance.impedance` (the impedance filter Z^-1, exact zero-order
hold), :mod:`mobman.control.avoidance.teammates` (the other platforms as obstacles, from the
measured configurations) and :mod:`mobman.control.avoidance.scan` (a laser scan as the control
layers read it); their main names are importable from here.
"""

from __future__ import annotations

from mobman.control.avoidance.impedance import ImpedanceFilter
from mobman.control.avoidance.platform import (
    AvoidanceVelocities,
    ObstacleAvoidance,
    PlatformAvoidance,
    platform_avoidance_vector,
)
from mobman.control.avoidance.scan import NearestObstacle, Scan, as_scan
from mobman.control.avoidance.teammates import Teammate, nearest_teammates

__all__ = [
    "AvoidanceVelocities",
    "ImpedanceFilter",
    "NearestObstacle",
    "ObstacleAvoidance",
    "PlatformAvoidance",
    "Scan",
    "Teammate",
    "as_scan",
    "nearest_teammates",
    "platform_avoidance_vector",
]
