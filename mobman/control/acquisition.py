"""Formation acquisition: from a start far from the desired formation, the team first moves
into it, then tracking of the planned trajectory starts.

At the first control step the actual structure variables ``r`` (eq. 4) are compared with the
plan's ``r_d(0)``. When an error exceeds ``position_threshold_m`` (positions and lengths) or
``angle_threshold_rad`` (psi, beta...), the desired formation is moved from ``r`` to ``r_d(0)``
in structure-variable space along a minimum-jerk profile:

    r_d(s) = r + p(s) (r_d(0) - r),   p(s) = 10 s^3 - 15 s^4 + 6 s^5,   s in [0, 1]

Each robot keeps its label's vertex: the prism turns, moves and changes its shape as one body
(``psi`` along its shorter way round), so no two vertices cross and the handedness is kept. The
profile lasts long enough that no entry changes faster than ``speed_m_s`` or ``rate_rad_s``
(the profile's peak rate is 15/8 of its mean). Then ``r_d(0)`` is held until every error is
within ``settle_position_m`` and ``settle_angle_rad`` (or ``settle_timeout_s`` has passed), and
the planned trajectory starts from its time 0 (``tracking_from_s``).

The profile's clock runs at the safety governor's speed factor when there is one (the move
slows and waits like the trajectory). A start within the thresholds is left to the formation
controller (eq. 7): tracking starts at once.
"""

from __future__ import annotations

import numpy as np

from mobman.checks import real_positive
from mobman.control.formation.kinematics import wrap_angle
from mobman.control.planning import PlanSample

__all__ = ["FormationAcquisition"]

#: the minimum-jerk profile's peak rate over its mean rate
PEAK_RATE = 15.0 / 8.0


class FormationAcquisition:
    """Moves the desired formation from the team's start into the plan's start (module doc).

    Args:
        position_threshold_m: a start with a position or length error above this [m] ...
        angle_threshold_rad: ... or an angle error above this [rad] is acquired first.
        speed_m_s: fastest change of a position or length during the move [m/s].
        rate_rad_s: fastest change of an angle during the move [rad/s].
        settle_position_m: position error [m] ...
        settle_angle_rad: ... and angle error [rad] within which tracking starts.
        settle_timeout_s: tracking starts at the latest this long after the move [s].

    """

    def __init__(self, position_threshold_m: float = 1.0, angle_threshold_rad: float = 1.0,
                 speed_m_s: float = 0.3, rate_rad_s: float = 0.3,
                 settle_position_m: float = 0.05, settle_angle_rad: float = 0.05,
                 settle_timeout_s: float = 20.0) -> None:
        self.position_threshold_m = real_positive("position_threshold_m", position_threshold_m)
        self.angle_threshold_rad = real_positive("angle_threshold_rad", angle_threshold_rad)
        self.speed_m_s = real_positive("speed_m_s", speed_m_s)
        self.rate_rad_s = real_positive("rate_rad_s", rate_rad_s)
        self.settle_position_m = real_positive("settle_position_m", settle_position_m)
        self.settle_angle_rad = real_positive("settle_angle_rad", settle_angle_rad)
        self.settle_timeout_s = real_positive("settle_timeout_s", settle_timeout_s)
        self.reset()

    def reset(self) -> None:
        """Before the first step again: nothing decided."""
        self.started = False  #: the first step has decided whether to acquire
        self.active = False  #: the team is being moved into the formation
        #: the time tracking started [s] (None: not yet; the first step's time when no
        #: acquisition was needed)
        self.tracking_from_s: float | None = None
        self._r0 = self._delta = None
        self._T = 0.0
        self._s = 0.0  # the profile's clock [s]
        self._held = 0.0  # time at r_d(0) after the move [s]
        self._t0 = self._t_last = 0.0

    def begin(self, t: float, r: np.ndarray, r_d0: np.ndarray, angles: np.ndarray) -> bool:
        """At the first step: acquire when the start ``r`` is beyond the thresholds from the
        plan's ``r_d0`` (``angles``: the angle entries' mask); returns ``active``.
        """
        self.started = True
        delta = np.asarray(r_d0, dtype=float) - np.asarray(r, dtype=float)
        delta[angles] = wrap_angle(delta[angles])
        pos = float(np.max(np.abs(delta[~angles]), initial=0.0))
        ang = float(np.max(np.abs(delta[angles]), initial=0.0))
        if pos <= self.position_threshold_m and ang <= self.angle_threshold_rad:
            self.tracking_from_s = float(t)
            return False
        self.active = True
        self._t0 = self._t_last = float(t)
        self._r0 = np.array(r, dtype=float)
        self._delta = delta
        self._angles = np.asarray(angles, dtype=bool)
        self._T = PEAK_RATE * max(pos / self.speed_m_s, ang / self.rate_rad_s)
        self._s = 0.0
        self._held = 0.0
        return True

    @property
    def move_s(self) -> float:
        """The move's duration at full speed [s] (0: none)."""
        return self._T

    def sample(self, sigma: float = 1.0, dt: float = 0.0) -> PlanSample:
        """The desired formation now, after advancing the profile's clock by ``sigma * dt``."""
        self._s = min(self._s + sigma * dt, self._T)
        s = self._s / self._T
        p = s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
        dp = 30.0 * s * s * (1.0 - s) ** 2 / self._T * sigma
        r_d = self._r0 + p * self._delta
        r_d[self._angles] = wrap_angle(r_d[self._angles])
        return PlanSample(r_d, dp * self._delta)

    def update(self, t: float, dt: float, r_tilde: np.ndarray) -> None:
        """After a step of the move: end it once the profile is done and the errors
        ``r_tilde`` are small (or the settle timeout has passed); tracking starts at ``t``.
        """
        self._t_last = float(t)
        if not self.active or self._s < self._T:
            return
        self._held += dt
        err = np.abs(r_tilde)
        small = (float(np.max(err[~self._angles], initial=0.0)) <= self.settle_position_m
                 and float(np.max(err[self._angles], initial=0.0)) <= self.settle_angle_rad)
        if small or self._held >= self.settle_timeout_s:
            self.active = False
            self.tracking_from_s = float(t)

    @property
    def acquisition_time_s(self) -> float:
        """How long the team took to move into the formation before tracking started [s]
        (0: none was needed; so far, while it is moving).
        """
        if self._T == 0.0:
            return 0.0
        end = self._t_last if self.tracking_from_s is None else self.tracking_from_s
        return float(end - self._t0)
