"""The safety governor between planning and formation control: time scaling of the plan.

When null-space avoidance (eq. 16-18) cannot keep a platform clear of an obstacle or a team-mate,
the team slows down instead of colliding: the plan's clock ``s`` advances at a rate in [0, 1],

    rate = clip((c - stop_distance) / (slow_distance - stop_distance), 0, 1),
    s' = rate,  r_d = r_d(s),  r_d_dot = rate * dr_d/ds,

with ``c`` the smallest clearance any platform measures [m]. The desired shape is kept and the
centroid waits; the team resumes when the way clears. While the rate is 1 the plan's clock is
the time itself (``s = t`` exactly), so the governor changes nothing in a run it never slows.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from .errors import ControlError

__all__ = ["GovernorState", "SafetyGovernor"]


class GovernorState(NamedTuple):
    """The governor's output in one step.

    Attributes:
        s: the plan's clock [s]; rate: its rate in [0, 1] (1: on time, 0: stopped).
        clearance: the smallest clearance the robots measured [m] (inf: nothing in sight).
        robot: the index of the robot that measured it (-1: none).
        by: what it measured it to: ``"obstacle"`` (its laser) or a team-mate's index.

    """

    s: float
    rate: float
    clearance: float
    robot: int
    by: str | int


class SafetyGovernor:
    """Slows the plan below ``slow_distance`` [m] of clearance, stops it below
    ``stop_distance`` [m] (``0 <= stop_distance < slow_distance``).
    """

    def __init__(self, slow_distance: float = 0.08, stop_distance: float = 0.03) -> None:
        for name, val in (("slow_distance", slow_distance), ("stop_distance", stop_distance)):
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not (
                math.isfinite(val) and val >= 0
            ):
                raise ControlError(f"{name} must be a distance >= 0 [m], got {val!r}")
        if not stop_distance < slow_distance:
            raise ControlError(f"stop_distance ({stop_distance} m) must be below slow_distance "
                               f"({slow_distance} m)")
        self.slow_distance = float(slow_distance)
        self.stop_distance = float(stop_distance)
        self.reset()

    def reset(self) -> None:
        """The plan's clock back at the time itself."""
        self._lag = 0.0  # time lost to slowing down [s]: s = t - lag
        self.time_slowed_s = 0.0  #: time spent at a rate below 1 [s]
        self.time_stopped_s = 0.0  #: time spent at rate 0 [s]

    def rate(self, clearance: float) -> float:
        """The plan's rate for a clearance [m]: 1 above slow_distance, 0 below stop_distance."""
        if not clearance < self.slow_distance:  # inf and NaN-free inputs: on time
            return 1.0
        if clearance <= self.stop_distance:
            return 0.0
        return (clearance - self.stop_distance) / (self.slow_distance - self.stop_distance)

    def step(self, t: float, dt: float, clearance: float, robot: int = -1,
             by: str | int = "") -> GovernorState:
        """The plan's clock at time ``t`` [s], after a step of ``dt`` [s] at the rate the
        clearance [m] allows (the rate of this step applies to the interval before it).
        """
        rate = self.rate(clearance)
        if rate < 1.0:
            self._lag += (1.0 - rate) * dt
            self.time_slowed_s += dt
            if rate == 0.0:
                self.time_stopped_s += dt
        s = t - self._lag if self._lag else t
        return GovernorState(s, rate, clearance, robot, by)
