"""Impedance-based obstacle avoidance of the platform (paper eq. 16-18, reading note §3).

A fictitious repulsion force, built from the laser's nearest distance ``d`` and its
incidence angle ``alpha``, drives a virtual mass-spring-damper ``Z = I s^2 + B s + K``;
its output is the platform velocity correction that enters the null-space vector
Lambda of the kinematic controller (eq. 13, 18):

    u_obs     = Z^-1( k_u     (d_o - d)            [pi/2 - |alpha|] )      (16)
    omega_obs = Z^-1( k_omega (d_o - d) sign(alpha) [pi/2 - |alpha|] )      (17)

Conventions (read them before wiring the signs into eq. 18):

- ``u_obs >= 0`` is a *braking* speed [m/s]: eq. 18 puts ``-u_obs`` in Lambda, so an
  obstacle ahead slows the platform down.
- ``omega_obs`` is a yaw-rate correction [rad/s], counter-clockwise positive, that turns
  the platform *away* from the obstacle; it enters Lambda with a plus sign, as in eq. 18.
- ``alpha`` is CCW positive by default (``alpha_convention="ccw"``, an obstacle on the
  left has ``alpha > 0``, as :meth:`mobman.control.avoidance.scan.Scan.nearest` reports
  it). With that convention eq. 17 taken literally would turn the platform *toward* the obstacle, so
  the paper's incidence angle must be clockwise positive; we evaluate eq. 17 with
  ``alpha_paper = -alpha``. ``alpha_convention="cw"`` takes alpha as clockwise positive
  and applies eq. 17 verbatim. Either way, sign(0) = 1 (paper): an obstacle dead ahead
  makes the platform turn left (counter-clockwise) and pass it on its right.
- The force is zero for ``d >= d_o`` (no effect beyond d_o; the filter then relaxes back
  to zero). The bracket ``[pi/2 - |alpha|]`` is clipped at zero, so obstacles behind the
  platform (``|alpha| > pi/2``, seen only with a field of view wider than the paper's
  180 degrees) do not push; within +-pi/2 this is exactly eq. 16-17.

The filter (:class:`mobman.control.avoidance.impedance.ImpedanceFilter`) is discretised with
the exact zero-order-hold (ZOH) solution of the second-order system (matrix exponential
computed once at construction for the nominal period, on demand for another one), which is
unconditionally stable for any positive I, B, K and any step dt.

:class:`PlatformAvoidance` is the avoidance layer of one robot as the team controller runs it: a
laser scan in, the platform entries of Lambda (eq. 18) and the QP's distance constraint out. It
needs no map: a real robot has a laser, not a list of obstacles.
"""

from __future__ import annotations

import math
from typing import Any, Literal, NamedTuple

import numpy as np

from mobman._annotations import resolved_fields
from mobman.checks import positive, real_positive
from mobman.control.avoidance.impedance import ImpedanceFilter
from mobman.control.kinematic.base import PlatformConstraint
from mobman.errors import RobotSpecError, ScenarioError, SimulationError
from mobman.robots.platforms import PLATFORM_KINDS

__all__ = [
    "AvoidanceVelocities",
    "ImpedanceFilter",
    "ObstacleAvoidance",
    "PlatformAvoidance",
    "platform_avoidance_vector",
]

_HALF_PI = 0.5 * math.pi


def _positive(value: float, name: str) -> float:
    return positive(name, value)


@resolved_fields
class AvoidanceVelocities(NamedTuple):
    """Output of eq. 16-17 (floats for one robot, (n,) arrays for n robots).

    Attributes:
        u_obs: braking speed [m/s]; eq. 18 uses ``-u_obs``.
        omega_obs: yaw-rate correction [rad/s], CCW positive, turns away from the obstacle.

    """

    u_obs: float | np.ndarray
    omega_obs: float | np.ndarray


class ObstacleAvoidance:
    """Repulsion velocities of eq. 16-17 through the impedance filter Z^-1.

    Args:
        k_u: gain k_uobs of eq. 16 (> 0).
        k_omega: gain k_omegaobs of eq. 17 (> 0).
        d_o: distance at which avoidance starts [m] (> 0).
        impedance: (I, B, K) of Z = I s^2 + B s + K, all > 0 (one filter per channel).
        dt: control period [s].
        n_robots: None for one robot (scalar inputs/outputs), or the number of robots
            handled at once ((n,) inputs/outputs).
        alpha_convention: ``"ccw"`` (default; alpha CCW positive, obstacle on the left
            > 0) or ``"cw"`` (the paper's literal reading of eq. 17); see module doc.

    """

    def __init__(
        self,
        k_u: float,
        k_omega: float,
        d_o: float,
        impedance: tuple[float, float, float],
        dt: float,
        n_robots: int | None = None,
        alpha_convention: Literal["ccw", "cw"] = "ccw",
    ) -> None:
        self.k_u = _positive(k_u, "k_u")
        self.k_omega = _positive(k_omega, "k_omega")
        self.d_o = _positive(d_o, "d_o")
        if alpha_convention not in ("ccw", "cw"):
            raise ScenarioError(
                "alpha_convention", f"must be 'ccw' or 'cw', got {alpha_convention!r}"
            )
        self.alpha_convention = alpha_convention
        self._alpha_to_paper = -1.0 if alpha_convention == "ccw" else 1.0
        if len(impedance) != 3:
            raise ScenarioError("impedance", "must be (inertia, damping, stiffness)")
        if n_robots is not None and (isinstance(n_robots, bool) or int(n_robots) < 1):
            raise ScenarioError("n_robots", f"must be None or >= 1, got {n_robots!r}")
        self.n_robots = None if n_robots is None else int(n_robots)
        shape = (2,) if n_robots is None else (2, self.n_robots)
        inertia, damping, stiffness = impedance
        self.filter = ImpedanceFilter(inertia, damping, stiffness, dt, shape=shape)
        self._force = np.zeros(shape)

    def reset(self) -> None:
        """Zero the impedance filter state."""
        self.filter.reset()

    def forces(
        self, d: float | np.ndarray, alpha: float | np.ndarray, full_circle: bool = False,
    ) -> tuple[float | np.ndarray, float | np.ndarray]:
        """Repulsion forces (inputs of Z^-1 in eq. 16 and 17), before filtering.

        Args:
            d: nearest distance [m] (``inf`` when nothing is seen), >= 0.
            alpha: incidence angle [rad] in ``alpha_convention``.
            full_circle: one robot only: the bracket ``[pi/2 - |alpha|]`` of eq. 16 unclipped,
                so that an obstacle behind (``|alpha| > pi/2``) pushes the platform forward, away
                from it (and turns it not: F_omega = 0 behind); the paper's laser sees only
                ahead.

        Returns:
            (F_u, F_omega); F_omega is CCW positive and turns away from the obstacle.

        Raises:
            SimulationError: d is NaN or alpha is not finite.

        """
        if self.n_robots is None:
            d = float(d)
            alpha = float(alpha)
            if math.isnan(d) or not math.isfinite(alpha):
                raise SimulationError(f"non-finite laser reading d={d!r}, alpha={alpha!r}")
            if d >= self.d_o:
                return 0.0, 0.0
            alpha = math.remainder(alpha, 2.0 * math.pi)
            bracket = _HALF_PI - abs(alpha)
            if bracket <= 0.0:
                # behind: nothing (the paper), or a push forward and no turn (full circle)
                return (self.k_u * (self.d_o - d) * bracket, 0.0) if full_circle else (0.0, 0.0)
            push = (self.d_o - d) * bracket
            # sign(alpha_paper) with sign(0) = 1; alpha_paper = -alpha for "ccw" (module doc)
            turn = 1.0 if self._alpha_to_paper * alpha >= 0.0 else -1.0
            return self.k_u * push, self.k_omega * turn * push
        d = np.broadcast_to(np.asarray(d, dtype=float), (self.n_robots,))
        alpha = np.broadcast_to(np.asarray(alpha, dtype=float), (self.n_robots,))
        if np.isnan(d).any() or not np.isfinite(alpha).all():
            raise SimulationError("non-finite laser reading in d or alpha")
        alpha = np.remainder(alpha + math.pi, 2.0 * math.pi) - math.pi
        bracket = np.maximum(_HALF_PI - np.abs(alpha), 0.0)
        push = np.where(d < self.d_o, self.d_o - np.minimum(d, self.d_o), 0.0) * bracket
        turn = np.where(self._alpha_to_paper * alpha >= 0.0, 1.0, -1.0)
        return self.k_u * push, self.k_omega * turn * push

    def update(
        self, d: float | np.ndarray, alpha: float | np.ndarray, dt: float | None = None
    ) -> AvoidanceVelocities:
        """One control period of eq. 16-17: filtered (u_obs, omega_obs).

        Args:
            d: nearest distance [m] from the laser (``inf`` or >= d_o: no force).
            alpha: its incidence angle [rad] in ``alpha_convention``.
            dt: the time since the previous update [s] (None: the nominal control period).

        Returns:
            The velocity corrections (see :class:`AvoidanceVelocities` for signs).

        """
        f_u, f_omega = self.forces(d, alpha)
        return self.filtered(f_u, f_omega, dt)

    def filtered(
        self, f_u: float | np.ndarray, f_omega: float | np.ndarray, dt: float | None = None
    ) -> AvoidanceVelocities:
        """One period of the impedance filter Z^-1 on given forces (e.g. summed over several
        obstacles): the filtered (u_obs, omega_obs).
        """
        force = self._force
        force[0] = f_u
        force[1] = f_omega
        y = self.filter.step(force, dt)
        if self.n_robots is None:
            return AvoidanceVelocities(float(y[0]), float(y[1]))
        return AvoidanceVelocities(y[0], y[1])


def platform_avoidance_vector(
    kind: str,
    velocities: AvoidanceVelocities,
    *,
    lateral_lever_arm: float = 0.5,
    wheelbase: float | None = None,
    speed: float | np.ndarray = 0.0,
    steering_angle: float | np.ndarray = 0.0,
    steering_gain: float = 2.0,
    min_speed: float = 0.1,
    max_steer: float | None = None,
) -> np.ndarray:
    """Platform entries of the null-space vector Lambda (eq. 18) for each platform kind.

    Kinds and mobility vectors are those of :mod:`mobman.robots.platforms`:

    - ``"unicycle"``, v = (u, omega): ``[-u_obs, omega_obs]`` (eq. 18 as in the paper).
    - ``"omni"``, v = (v_forward, v_lateral, omega): ``[-u_obs, l omega_obs, omega_obs]``:
      besides braking and turning, the platform translates sideways at the speed that a
      point ``l = lateral_lever_arm`` ahead of it has when it turns at omega_obs, i.e. it
      swerves away directly (same side, same sign(0) = 1 tie-break, zero beyond d_o).
    - ``"carlike"``, v = (u, phi_dot): ``[-u_obs, k_s (phi* - phi)]``. The bicycle's yaw
      rate is ``u tan(phi) / L``; ``phi* = atan(tan(phi) + L omega_obs / u_eff)`` is the
      steering angle that adds omega_obs to it (``u_eff = sign(u) max(|u|, u_min)``,
      sign(0) = 1, so that the car steers sensibly at rest and when reversing), clipped
      to ``max_steer``; the steering rate tracks it with gain ``steering_gain`` k_s [1/s].

    Args:
        kind: one of :data:`mobman.robots.platforms.PLATFORM_KINDS`.
        velocities: output of :meth:`ObstacleAvoidance.update`.
        lateral_lever_arm: l [m] (omni only), >= 0.
        wheelbase: L [m] (carlike only, required).
        speed: current forward speed u [m/s] (carlike only).
        steering_angle: current steering angle phi [rad] (carlike only).
        steering_gain: k_s [1/s] (carlike only).
        min_speed: u_min [m/s] > 0 (carlike only), avoids dividing by zero at rest.
        max_steer: steering limit [rad] for phi* (carlike only), None: no clipping.

    Returns:
        (k,) vector, or (n, k) for (n,) velocities; k = 2 or 3.

    Raises:
        RobotSpecError: unknown kind (lists the valid ones) or invalid parameter.

    """
    u_obs = np.asarray(velocities[0], dtype=float)
    omega_obs = np.asarray(velocities[1], dtype=float)
    if kind == "unicycle":
        return np.stack((-u_obs, omega_obs), axis=-1)
    if kind == "omni":
        if not (math.isfinite(lateral_lever_arm) and lateral_lever_arm >= 0.0):
            raise RobotSpecError(f"lateral_lever_arm must be >= 0, got {lateral_lever_arm!r}")
        return np.stack((-u_obs, lateral_lever_arm * omega_obs, omega_obs), axis=-1)
    if kind == "carlike":
        if wheelbase is None or not (math.isfinite(wheelbase) and wheelbase > 0.0):
            raise RobotSpecError(f"carlike platforms need a positive wheelbase, got {wheelbase!r}")
        if not (math.isfinite(min_speed) and min_speed > 0.0):
            raise RobotSpecError(f"min_speed must be positive, got {min_speed!r}")
        u = np.asarray(speed, dtype=float)
        phi = np.asarray(steering_angle, dtype=float)
        u_eff = np.where(u >= 0.0, 1.0, -1.0) * np.maximum(np.abs(u), min_speed)
        target = np.arctan(np.tan(phi) + wheelbase * omega_obs / u_eff)
        if max_steer is not None:
            target = np.clip(target, -max_steer, max_steer)
        return np.stack((-u_obs, steering_gain * (target - phi)), axis=-1)
    raise RobotSpecError(
        f"unknown platform kind {kind!r}; valid kinds: {', '.join(PLATFORM_KINDS)}"
    )


#: Default gap between two footprints [m] below which a team-mate repels (eq. 16-17): below
#: the 0.25 m at which experiment 1's platforms pass each other, so the paper's runs are unchanged.
TEAMMATE_GAP_M = 0.15


class PlatformAvoidance:
    """One robot's platform obstacle avoidance (paper §6.2.1, eq. 16-18): its own laser and the
    team-mates' platforms.

    Every control step, the nearest laser return ``(d, alpha)`` of the robot's scan gives

    - the QP's distance constraint (:class:`mobman.control.kinematic.base.PlatformConstraint`): the
      clearance ``d - footprint_radius`` [m] and its rate per unit of the mobility inputs,
      ``-cos(alpha)`` per m/s of forward speed (and ``-sin(alpha)`` per m/s of lateral speed on
      an omnidirectional platform), for a return within the laser's range;
    - through ``repulsion`` (eq. 16-17, the impedance filter), the platform entries of the
      null-space vector Lambda (eq. 18, :func:`platform_avoidance_vector`).

    The nearest team-mate (:class:`mobman.control.avoidance.teammates.Teammate`, from the measured
    configurations) is an obstacle too, laser or not: its footprint gap g gives a second
    distance constraint, and when ``g < teammate_gap`` and the laser does not see it (no scan,
    or its bearing outside the scan's beams: behind the paper's 180 degree laser), it adds the
    force of a return at ``d = d_o g / teammate_gap`` to the laser's (eq. 16-17 continued round
    the platform, :meth:`ObstacleAvoidance.forces` with ``full_circle``): zero at
    ``teammate_gap``, a laser return's largest push at contact; a team-mate behind pushes the
    platform forward, so that braking for what is ahead does not back it into a team-mate.

    A step without a new scan holds the last one (a laser usually runs slower than the
    controller); before the first scan only team-mates are avoided.

    Args:
        robot: the controller's robot model (platform kind, footprint radius, wheelbase).
        repulsion: the eq. 16-17 filter of this robot, or None (the QP constraints only).
        teammate_gap: footprint gap below which a team-mate repels [m] (>= 0; 0: team-mates
            only constrain the QP).

    """

    def __init__(self, robot: Any, repulsion: ObstacleAvoidance | None = None,
                 teammate_gap: float = TEAMMATE_GAP_M) -> None:
        if repulsion is not None and not isinstance(repulsion, ObstacleAvoidance):
            raise ScenarioError("avoidance", f"repulsion must be an ObstacleAvoidance or None, "
                                f"got {type(repulsion).__name__}")
        if repulsion is not None and repulsion.n_robots is not None:
            raise ScenarioError("avoidance", "repulsion must be a one-robot ObstacleAvoidance "
                                "(n_robots=None)")
        self.robot = robot
        self.repulsion = repulsion
        self.teammate_gap = real_positive("teammate_gap", teammate_gap, allow_zero=True)
        pf = robot.platform
        self._kind = pf.kind
        self._omni = pf.kind == "omni"
        self._carlike = pf.kind == "carlike"
        self._radius = float(robot.footprint_radius)
        self._nv = robot.nv
        self._last: tuple[float, float, float] | None = None  # d, alpha, max_range
        self._mate: tuple[float, float] | None = None  # this step's team-mate gap, angle
        #: what the last :meth:`observe`'s clearance is to: ``"laser"`` (a laser return),
        #: ``("teammate", j)`` (team-mate j's footprint) or None (nothing seen)
        self.clearance_source: str | tuple[str, int] | None = None
        self._span: tuple[float, float] | None = None  # bearings the last scan covers [rad]
        self._span_of: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the last scan and team-mate and zero the impedance filter."""
        self._last = None
        self._mate = None
        self._span = self._span_of = None
        self.clearance_source = None
        if self.repulsion is not None:
            self.repulsion.reset()

    @property
    def nearest(self) -> tuple[float, float] | None:
        """The last nearest laser return ``(d [m], alpha [rad])`` used (None before a scan)."""
        return None if self._last is None else (self._last[0], self._last[1])

    def observe(self, scan: Any, teammate: Any = None) -> float:
        """Take this step's readings; return the platform's clearance [m]: the smaller of the
        laser's ``d - footprint_radius`` (a return within range) and the team-mate's gap, inf
        when there is neither.

        Args:
            scan: this step's :class:`mobman.control.avoidance.scan.Scan` (already checked), or
                None to hold the last one.
            teammate: this step's nearest :class:`mobman.control.avoidance.teammates.Teammate`
                (or an ``(index, gap, angle)`` tuple), or None.

        """
        if scan is not None:
            d, alpha = scan.nearest()
            self._last = (d, alpha, scan.max_range)
            if self._span is None or self._span_of is not scan.angles:
                a = scan.angles  # the beams' bearings (one laser: computed once)
                self._span = (float(a.min()), float(a.max()))
                self._span_of = a
        clearance, source = math.inf, None
        last = self._last
        if last is not None and last[0] < last[2]:  # a return within range
            clearance, source = last[0] - self._radius, "laser"
        if teammate is None:
            self._mate = None
        else:  # (gap, angle) as floats; float() and int() are called only on other types
            gap, angle = teammate[1], teammate[2]
            if type(gap) is not float:
                gap = float(gap)
            self._mate = (gap, angle if type(angle) is float else float(angle))
            if gap < clearance:
                index = teammate[0]
                clearance, source = gap, ("teammate", index if type(index) is int
                                          else int(index))
        self.clearance_source = source
        return clearance

    def update(
        self, scan: Any, q: np.ndarray, v: np.ndarray, dt: float | None = None,
        teammate: Any = None, constraints: bool = True,
    ) -> tuple[np.ndarray | None, tuple]:
        """The platform entries of Lambda (None without a filter or anything to avoid) and the
        QP's distance constraints (a tuple of zero to two ``PlatformConstraint``).

        Args:
            scan: this step's :class:`mobman.control.avoidance.scan.Scan` (already checked), or
                None to hold the last one (what :meth:`observe` took, if it was called this
                step).
            q: measured configuration, (nq,).
            v: measured mobility velocity, (nv,).
            dt: time since the previous control step [s] (None: the filter's nominal period).
            teammate: the nearest :class:`mobman.control.avoidance.teammates.Teammate`, or None
                (with ``scan=None``: keep what :meth:`observe` took).
            constraints: build the distance constraints (False: the tuple is empty, for a
                kinematic layer that does not use them, eq. 13).

        """
        if scan is not None or teammate is not None:
            self.observe(scan, teammate)
        last, mate = self._last, self._mate
        if last is None and mate is None:
            return None, ()
        cons: tuple = ()
        rep = self.repulsion
        f_u = f_omega = 0.0
        if last is not None:
            d, alpha, max_range = last
            if constraints and math.isfinite(d) and d < max_range:
                cons = (PlatformConstraint(d - self._radius, self._grad(alpha)),)
            if rep is not None:
                f_u, f_omega = rep.forces(d if math.isfinite(d) else np.inf, alpha)
        if mate is not None:
            gap, angle = mate
            if constraints:
                cons = cons + (PlatformConstraint(gap, self._grad(angle)),)
            if rep is not None and gap < self.teammate_gap and not self._laser_sees(angle):
                m_u, m_omega = rep.forces(max(rep.d_o * gap / self.teammate_gap, 0.0), angle,
                                          full_circle=True)
                f_u += m_u
                f_omega += m_omega
        if rep is None or (f_u == 0.0 and f_omega == 0.0 and rep.filter.at_rest):
            return None, cons  # nothing to push and nothing left to relax: Lambda's entries are 0
        vel = rep.filtered(f_u, f_omega, dt)
        pf = self.robot.platform
        lam = platform_avoidance_vector(
            self._kind, vel, wheelbase=pf.wheelbase, speed=v[0],
            steering_angle=q[3] if self._carlike else 0.0,
            max_steer=pf.max_steer if self._carlike else None,
        )
        return lam, cons

    def _laser_sees(self, angle: float) -> bool:
        """Whether the last scan's beams span the bearing ``angle`` [rad]."""
        span = self._span
        return span is not None and span[0] <= angle <= span[1]

    def _grad(self, alpha: float) -> np.ndarray:
        """Rate of the distance to a point at bearing alpha per unit of the mobility inputs."""
        grad = np.zeros(self._nv)
        grad[0] = -math.cos(alpha)
        if self._omni:
            grad[1] = -math.sin(alpha)
        return grad
