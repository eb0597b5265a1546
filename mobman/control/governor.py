"""The safety governor: between planning and formation control, it slows the desired trajectory
down, and stops it, when a platform comes too close to an obstacle or a team-mate.

Time scaling: the formation follows ``r_d(tau)`` with ``tau_dot = sigma``, so its rate is
``r_d'(tau) sigma`` (the shape is kept, the centroid waits). With ``c`` the smallest platform
clearance of the team [m] (laser returns and team-mates, :meth:`PlatformAvoidance.observe
<mobman.control.avoidance.PlatformAvoidance.observe>`),

    sigma* = clip((c - stop_distance) / (slow_distance - stop_distance), 0, 1)

``sigma`` follows ``sigma*`` at once when it falls and at most ``resume_rate`` [1/s] when it
rises (no jump of the formation's velocity reference on the way back). While ``sigma = 0`` the
team is stopped; it resumes when the way clears. A team held below ``STALLED_SIGMA`` of its
planned speed (stopped, or creeping at the stop distance while the avoidance holds a platform
off an obstacle) for longer than ``blocked_timeout`` is *blocked*: :attr:`GovernorState.blocked`
says so, naming the robot whose clearance holds it (the loop around the controller decides what
to do: mobman's simulation ends the run with a ``stop_reason``).

While the trajectory is slowed, the secondary objectives that only serve the task (the arm's
pull toward good manipulability, a car-like platform's steering toward the motion) are scaled
by ``sigma`` too; a slowed platform still turns away from what it avoids (eq. 17), a stopped
one only brakes (eq. 16, which backs it off what is in front of it): turning in place with the
end-effector held makes a platform sweep an arc around it, into whatever stands beside or
behind.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from mobman._annotations import resolved_fields
from mobman.checks import real_positive
from mobman.errors import ScenarioError

__all__ = ["STALLED_SIGMA", "GovernorState", "SafetyGovernor"]

#: the speed factor below which the team counts as stopped for the blocked timeout
STALLED_SIGMA = 0.1


@resolved_fields
class GovernorState(NamedTuple):
    """What the governor did in one step.

    Attributes:
        sigma: the trajectory's speed factor in [0, 1] (1: the planned speed, 0: stopped).
        tau: the planning time reached [s] (the time the desired trajectory is sampled at).
        clearance: the smallest platform clearance of the team this step [m] (inf: nothing
            seen); while the team is held below ``STALLED_SIGMA``, the clearance that holds
            it: the one of the last step that asked for less than ``STALLED_SIGMA`` (a step in
            which the way cleared for a moment does not make it the cause).
        robot: the index of the robot with that clearance (-1: none).
        stopped_s: how long the team has been held below ``STALLED_SIGMA`` without a break
            [s].
        blocked: True once ``stopped_s`` exceeds the blocked timeout.
        filter_held: that robot's clearance was the one the safety filter held it at (it held
            the robot back in the previous step; :meth:`SafetyGovernor.update` ``held``).

    """

    sigma: float
    tau: float
    clearance: float
    robot: int
    stopped_s: float
    blocked: bool
    filter_held: bool = False


#: the team sizes up to which :meth:`SafetyGovernor.update` finds the smallest clearance among
#: Python floats (fewer instructions than NumPy's argmin on a few entries)
_FEW = 8
#: a named tuple from a tuple of its fields, without the constructor's Python frame
_named = tuple.__new__


class SafetyGovernor:
    """Time scaling of the desired trajectory from the platforms' clearances (module doc).

    Args:
        slow_distance: clearance below which the trajectory slows down [m] (> stop_distance).
        stop_distance: clearance at and below which it stops [m] (>= 0).
        resume_rate: largest rise of sigma [1/s] (> 0): 1 / resume_rate s from stopped to the
            planned speed.
        blocked_timeout: time stopped after which the team is blocked [s] (> 0).

    """

    def __init__(self, slow_distance: float = 0.08, stop_distance: float = 0.03,
                 resume_rate: float = 0.5, blocked_timeout: float = 10.0) -> None:
        self.slow_distance = real_positive("slow_distance", slow_distance)
        self.stop_distance = real_positive("stop_distance", stop_distance, allow_zero=True)
        if not self.slow_distance > self.stop_distance:
            raise ScenarioError("slow_distance", f"must be > stop_distance "
                                f"({self.stop_distance} m), got {self.slow_distance} m")
        self.resume_rate = real_positive("resume_rate", resume_rate)
        self.blocked_timeout = real_positive("blocked_timeout", blocked_timeout)
        self.reset()

    def reset(self) -> None:
        """Back to the start: planned speed, ``tau = 0``, not stopped, counters zeroed."""
        self.sigma = 1.0
        self.tau: float | None = None
        self.lost_s = 0.0  #: planning time lost to slowing and stopping [s]
        self.stopped_s = 0.0
        self.slowed_time_s = 0.0  #: total time with 0 < sigma < 1 [s]
        self.stopped_time_s = 0.0  #: total time with sigma = 0 [s]
        #: while held below ``STALLED_SIGMA``: (robot, clearance [m], held by the filter) of
        #: the last step whose clearance asked for less than that
        self._hold: tuple[int, float, bool] | None = None

    def update(self, t: float, dt: float, clearances: np.ndarray,
               held: tuple[int, ...] = ()) -> GovernorState:
        """One control step: the new sigma and planning time from the team's clearances.

        Args:
            t: the step's time [s] (the first call starts ``tau`` there).
            dt: the time since the previous step [s].
            clearances: (n,) each robot's smallest clearance this step [m] (inf: none).
            held: the robots whose clearance is the one the safety filter held them at.

        """
        if clearances.shape[0] <= _FEW:  # a few robots: the smallest among Python floats
            values = clearances.tolist()
            c = min(values)
            k = values.index(c)  # the first smallest, as argmin
            if math.isnan(sum(values)):  # a NaN (argmin's smallest) or inf - inf: argmin
                k = int(clearances.argmin())
                c = values[k]
            if type(c) is not float:  # an array of another dtype
                c = float(c)
        else:
            k = int(clearances.argmin())
            c = float(clearances[k])
        prev = self.sigma
        if self.tau is not None:
            # the previous step's speed over the elapsed interval: tau = t - time lost, exactly
            # t while the team has never been slowed
            self.lost_s += (1.0 - prev) * dt
        tau = self.tau = float(t) - self.lost_s
        stop = self.stop_distance
        seen = c < math.inf
        if seen:  # clip((c - stop) / span, 0, 1) as min(max(., 0), 1), without the calls
            target = (c - stop) / (self.slow_distance - stop)
            target = 0.0 if 0.0 > target else target
            target = 1.0 if 1.0 < target else target
        else:
            target = 1.0
        if target <= prev:
            sigma = target
        else:  # min(target, rise) without the call
            rise = prev + self.resume_rate * dt
            sigma = rise if rise < target else target
        if sigma <= 0.0:
            self.stopped_time_s += dt
        elif sigma < 1.0:
            self.slowed_time_s += dt
        stalled = sigma < STALLED_SIGMA
        stopped = self.stopped_s = self.stopped_s + dt if stalled else 0.0
        self.sigma = sigma
        robot = k if seen else -1
        if not stalled:
            hold = self._hold = None
        elif target < STALLED_SIGMA or self._hold is None:
            hold = self._hold = (robot, c, robot in held)
        else:
            hold = self._hold
        if hold is not None:  # what holds the team, not this step's nearest
            robot, c, by_filter = hold
        else:
            by_filter = robot in held
        return _named(GovernorState, (sigma, tau, c, robot, stopped,
                                      stopped > self.blocked_timeout, by_filter))
