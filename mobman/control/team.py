"""The paper's whole controller (Fig. 1) as one object that drives any plant.

:class:`TeamController` holds the planning layer, the formation controller (eq. 7) and, per
robot, a :class:`RobotController`: the secondary objectives (eq. 18) with the platform's
obstacle avoidance from its own laser (eq. 16-17), the kinematic controller (eq. 13 or its QP
variant) and the adaptive dynamic compensation (eq. 20, 25). One call of
:meth:`TeamController.step` maps the measured state of every robot to the servo references
``v_ref`` the robots' velocity servos take; the loop around it (a simulator, real robots) is the
caller's.

Coordinates (mobman's, for every robot): ``q = (x [m], y [m], yaw [rad], [steer [rad]], arm
joints...)``; ``v`` is the mobility vector: ``(u [m/s], omega [rad/s], arm rates...)`` for a
unicycle, ``(v_forward, v_lateral [m/s], omega [rad/s], ...)`` for an omnidirectional platform,
``(u [m/s], steering rate [rad/s], ...)`` for a car-like one.

Timing: the adaptation, the ``v_c`` difference and filter and the impedance filter integrate
over the actual time since the previous step (the first step uses ``control_dt``); a step
within round-off (1e-9 relative) of ``control_dt`` uses ``control_dt`` itself.
"""

from __future__ import annotations

import math
import numbers
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from mobman._annotations import resolved_fields
from mobman.checks import F64, as_float64
from mobman.control.acquisition import FormationAcquisition
from mobman.control.avoidance import PlatformAvoidance
from mobman.control.compensation import DynamicCompensation
from mobman.control.formation import FormationController
from mobman.control.governor import GovernorState, SafetyGovernor
from mobman.control.kinematic.base import KinematicController, KinematicTask
from mobman.control.kinematic.secondary import SecondaryObjectives
from mobman.control.planning import FormationPlan
from mobman.control.safety_filter import FilterState, SafetyFilter
from mobman.control.scan import as_scan
from mobman.control.teammates import nearest_teammates
from mobman.errors import ControlError, FormationError, SimulationError
from mobman.jit import jit
from mobman.robots.model import MobileManipulator

__all__ = ["RobotController", "RobotDiagnostics", "TeamCommand", "TeamController"]

#: relative distance from control_dt within which a step is taken as exactly control_dt
DT_ROUNDOFF = 1e-9


@dataclass
class RobotController:
    """One robot's layers below formation control (Fig. 1).

    Attributes:
        model: the controller's model of the robot (nominal parameters; its ``name`` labels
            the robot in messages and results).
        kinematic: the kinematic controller (eq. 13 or the QP variant).
        secondary: the builder of the null-space vector Lambda (eq. 18).
        compensation: the adaptive dynamic compensation (eq. 20, 25).
        avoidance: the platform's obstacle avoidance from its laser (eq. 16-17), or None.
        q0: the initial configuration (e.g. a scenario's), or None.

    """

    model: MobileManipulator
    kinematic: KinematicController
    secondary: SecondaryObjectives
    compensation: DynamicCompensation
    avoidance: PlatformAvoidance | None = None
    q0: np.ndarray | None = None


@resolved_fields
class RobotDiagnostics(NamedTuple):
    """What one robot's layers did in one step.

    Attributes:
        fallback: the kinematic layer took its documented fallback in this step.
        fallbacks: fallback steps since the controller was built or reset.
        guarded: the adaptation step was scaled down by its discrete-time guard (eq. 25).
        guarded_steps: guarded steps since the controller was built or reset.
        v_ref_limit_ratio: ``max_j |v_ref_j| / velocity_limit_j`` (> 1: the command exceeds
            the robot's velocity limits).
        nearest_obstacle: the laser's nearest return ``(d [m], alpha [rad])`` used in this
            step, or None (no avoidance, no scan yet).
        clearance: the platform's smallest clearance this step [m], to the laser's nearest
            return or the nearest team-mate (inf: no avoidance or nothing seen).
        saturated: v_ref was clipped to the velocity limits in this step (the compensation's
            actuator limits).
        saturated_steps: saturated steps since the controller was built or reset.

    """

    fallback: bool
    fallbacks: int
    guarded: bool
    guarded_steps: int
    v_ref_limit_ratio: float
    nearest_obstacle: tuple[float, float] | None
    clearance: float
    saturated: bool
    saturated_steps: int


@resolved_fields
class TeamCommand(NamedTuple):
    """The output of one :meth:`TeamController.step`.

    Attributes:
        t: the step's time [s]; dt: the time integrated over since the previous step [s].
        v_ref: per robot, the servo reference (eq. 20), (nv,): what the velocity servos take.
        v_c: per robot, the kinematic command (eq. 13) as the safety filter passed it, (nv,).
        x: actual end-effector positions [m], (3n,); x_d, x_d_dot: desired ones and their
            velocity references (eq. 7) [m, m/s], (3n,).
        r, r_d, r_d_dot, r_tilde: actual, desired (planning) and error of the structure
            variables (eq. 5-7), (3n,) each.
        robots: per robot, :class:`RobotDiagnostics`.
        governor: the safety governor's :class:`mobman.control.governor.GovernorState` this
            step, or None (no governor).
        safety_filter: the safety filter's
            :class:`mobman.control.safety_filter.FilterState` this step, or None (no filter).

    """

    t: float
    dt: float
    v_ref: list[np.ndarray]
    v_c: list[np.ndarray]
    x: np.ndarray
    x_d: np.ndarray
    x_d_dot: np.ndarray
    r: np.ndarray
    r_d: np.ndarray
    r_d_dot: np.ndarray
    r_tilde: np.ndarray
    robots: list[RobotDiagnostics]
    governor: GovernorState | None = None
    safety_filter: FilterState | None = None


class TeamController:
    """Planning -> formation control (eq. 7) -> per robot eq. 18, eq. 13 / QP, eq. 20/25.

    Args:
        plan: the planning layer (desired structure variables r_d(t) and their rates).
        formation: the formation controller (eq. 7) for ``len(robots)`` robots.
        robots: one :class:`RobotController` per robot, in formation order R1..Rn (n >= 3).
        control_dt: the nominal control period [s] (the first step's dt).
        governor: the safety governor between planning and formation control
            (:class:`mobman.control.governor.SafetyGovernor`), or None: the paper's scheme.
        safety_filter: the control barrier functions between the kinematic layer and the
            compensation (:class:`mobman.control.safety_filter.SafetyFilter`), or None.
        acquisition: the move into the formation from a far start before tracking
            (:class:`mobman.control.acquisition.FormationAcquisition`; the trajectory then
            starts late by its ``acquisition_time_s``), or None.

    Every robot with avoidance also avoids its nearest team-mate, whose footprint the
    controller knows from the measured configurations (no laser needed).

    Build one from a scenario with :meth:`from_scenario`.
    """

    def __init__(
        self, plan: FormationPlan, formation: FormationController,
        robots: Sequence[RobotController], control_dt: float,
        governor: SafetyGovernor | None = None, safety_filter: SafetyFilter | None = None,
        acquisition: FormationAcquisition | None = None,
    ) -> None:
        robots = list(robots)
        if len(robots) < 3:
            raise ControlError(f"a formation needs n >= 3 robots, got {len(robots)}")
        for i, rc in enumerate(robots):
            if not isinstance(rc, RobotController):
                raise ControlError(f"robots[{i}]: expected a RobotController, got "
                                   f"{type(rc).__name__}")
        if formation.formation.n_robots != len(robots):
            raise ControlError(f"the formation is for {formation.formation.n_robots} robots, "
                               f"{len(robots)} robot controllers given")
        if not (isinstance(control_dt, (int, float)) and not isinstance(control_dt, bool)
                and math.isfinite(control_dt) and control_dt > 0):
            raise ControlError(f"control_dt must be > 0 [s], got {control_dt!r}")
        if governor is not None and not isinstance(governor, SafetyGovernor):
            raise ControlError(f"governor: expected a SafetyGovernor or None, got "
                               f"{type(governor).__name__}")
        if safety_filter is not None and not (isinstance(safety_filter, SafetyFilter)
                                              and safety_filter.n == len(robots)):
            raise ControlError(f"safety_filter: expected a SafetyFilter for {len(robots)} "
                               f"robots or None, got {safety_filter!r}")
        self.plan = plan
        self.formation = formation
        self.robots = robots
        self.governor = governor
        self.safety_filter = safety_filter
        if acquisition is not None and not isinstance(acquisition, FormationAcquisition):
            raise ControlError(f"acquisition: expected a FormationAcquisition or None, got "
                               f"{type(acquisition).__name__}")
        self.acquisition = acquisition
        self.n = len(robots)
        self.control_dt = float(control_dt)
        self._x = np.empty(3 * self.n)
        self._limits = [rc.model.velocity_limit for rc in robots]
        self._dims = [(rc.model.nq, rc.model.nv) for rc in robots]
        self._no_scans = (None,) * self.n
        n = self.n
        self._avoiding = [i for i, rc in enumerate(robots) if rc.avoidance is not None]
        self._radii = np.array([rc.model.footprint_radius for rc in robots], dtype=float)
        self._xy = np.empty((n, 2))
        self._yaw = np.empty(n)
        self._mate_index = np.empty(n, dtype=np.int64)
        self._mate_gap = np.empty(n)
        self._mate_angle = np.empty(n)
        self._clearance = np.full(n, math.inf)
        self._t_prev: float | None = None
        self._filter_held: tuple[int, ...] = ()  # robots the safety filter held last step
        self.layer_time_s = {"kinematic": 0.0, "dynamic_compensation": 0.0}
        if safety_filter is not None:
            self.layer_time_s["safety_filter"] = 0.0
        self.steps = 0  #: steps since the controller was built or reset

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_scenario(
        cls, source: str | os.PathLike | Any, overrides: Mapping[str, Any] | None = None
    ) -> TeamController:
        """The controller a scenario describes.

        Args:
            source: a scenario file path or a :class:`mobman.experiments.scenario.Scenario`.
            overrides: dotted keys and values applied before validation, like ``--set``
                (``{"dynamics.mode": "fixed", "robots.0.label": "A"}``).

        """
        # The one call-time crossing from control to the experiments: building a team needs
        # the scenario reader; importing mobman.control loads neither.
        from mobman.experiments.runner import team_from_scenario

        return team_from_scenario(source, overrides)

    # ------------------------------------------------------------------ accessors
    @property
    def models(self) -> list[MobileManipulator]:
        """The robots' models (the controller's, nominal parameters), in formation order."""
        return [rc.model for rc in self.robots]

    @property
    def labels(self) -> list[str]:
        """The robots' labels (their models' names)."""
        return [rc.model.name for rc in self.robots]

    def initial_configurations(self) -> list[np.ndarray]:
        """The initial configuration of every robot (copies), e.g. the scenario's.

        Raises:
            ControlError: a robot controller was built without ``q0``.

        """
        out = []
        for rc in self.robots:
            if rc.q0 is None:
                raise ControlError(f"{rc.model.name}: no initial configuration (q0) was given")
            out.append(np.array(rc.q0, dtype=float))
        return out

    def reset(self) -> None:
        """Back to the state after construction: the next step is a first step again, the
        estimates are the initial ones, the filters and warm starts are cleared, the counters
        zeroed.
        """
        self._t_prev = None
        self._filter_held = ()
        self.steps = 0
        for k in self.layer_time_s:
            self.layer_time_s[k] = 0.0
        for rc in self.robots:
            rc.kinematic.reset()
            rc.kinematic.fallbacks = 0
            rc.compensation.reset()
            rc.compensation.guarded_steps = 0
            rc.compensation.saturated_steps = 0
            if rc.avoidance is not None:
                rc.avoidance.reset()
        if self.governor is not None:
            self.governor.reset()
        if self.safety_filter is not None:
            self.safety_filter.reset()
        if self.acquisition is not None:
            self.acquisition.reset()

    # ------------------------------------------------------------------ the step
    def _time_step(self, t: float) -> float:
        if type(t) is not float:
            if isinstance(t, bool) or not isinstance(t, numbers.Real):
                raise ControlError(f"t must be a time in s (a real number), got {t!r}")
            t = float(t)
        if not math.isfinite(t):
            raise ControlError(f"t must be finite, got {t!r}")
        prev = self._t_prev
        if prev is None:
            return self.control_dt
        dt = t - prev
        if not dt > 0.0:
            raise ControlError(f"t must increase from step to step: t = {t!r} s after "
                               f"t = {prev!r} s")
        if abs(dt - self.control_dt) <= DT_ROUNDOFF * self.control_dt:
            return self.control_dt
        return dt

    def _state(self, values: Any, name: str, which: int) -> list[np.ndarray]:
        """The per-robot vectors of ``q`` (which = 0) or ``v`` (1), checked."""
        kind = type(values)
        if kind is not list and kind is not tuple and not (
            (isinstance(values, np.ndarray) and values.ndim == 2)
            or (isinstance(values, Sequence) and not isinstance(values, (str, bytes)))
        ):
            raise ControlError(f"{name} must be a list with one array per robot "
                               f"({self.n} robots), got {kind.__name__}")
        if len(values) != self.n:
            raise ControlError(f"{name} must have one array per robot: {self.n} robots, got "
                               f"{len(values)}")
        out = values if kind is list else list(values)
        dims, nd = self._dims, np.ndarray
        for i, a in enumerate(out):
            n = dims[i][which]
            if not (type(a) is nd and a.dtype is F64 and a.shape == (n,)):
                if out is values:
                    out = list(values)  # never write into the caller's list
                a = out[i] = self._convert(a, n, name, i)
        return out

    def _not_finite(self, qs: list[np.ndarray], vs: list[np.ndarray], i: int) -> None:
        for name, a in (("q", qs[i]), ("v", vs[i])):
            bad = np.flatnonzero(~np.isfinite(a))
            if bad.size:
                k = int(bad[0])
                raise ControlError(f"{name}[{i}] ({self.robots[i].model.name}): entry {k} is "
                                   f"{float(a[k])!r}; the state must be finite")

    def _convert(self, a: Any, n: int, name: str, i: int) -> np.ndarray:
        model = self.robots[i].model
        what = f"{name}[{i}] ({model.name})"
        layout = _layout(model, name)
        arr = as_float64(a, n, f"{what}:", ControlError)
        if arr.shape != (n,):
            raise ControlError(f"{what}: must have {n} entries ({layout}), got shape "
                               f"{arr.shape}")
        return arr

    def _scans(self, scans: Any) -> list:
        if scans is None:
            return self._no_scans
        if isinstance(scans, (str, bytes, Mapping)) or not isinstance(scans, Sequence):
            raise ControlError(f"scans must be None or a list with one entry per robot, got "
                               f"{type(scans).__name__}")
        if len(scans) != self.n:
            raise ControlError(f"scans must have one entry per robot (None: no new scan): "
                               f"{self.n} robots, got {len(scans)}")
        return [None if s is None else as_scan(s, f"scans[{i}] ({self.robots[i].model.name})")
                for i, s in enumerate(scans)]

    def step(
        self, t: float, q: Sequence[np.ndarray], v: Sequence[np.ndarray],
        scans: Sequence[Any] | None = None,
    ) -> TeamCommand:
        """One control step of the whole team.

        Args:
            t: the time of the measurement [s]; it must increase from step to step.
            q: per robot, the measured configuration (nq,) in mobman's coordinates.
            v: per robot, the measured mobility velocity (nv,).
            scans: None, or per robot a laser reading (a :class:`mobman.control.scan.Scan` or
                ``(ranges, angles[, max_range])`` in the platform frame) or None (no new
                reading: the last one is held). Used by robots with avoidance.

        Returns:
            The :class:`TeamCommand`; send ``v_ref[i]`` to robot i's velocity servos.

        Raises:
            ControlError: a non-finite or non-increasing ``t``; ``q``, ``v`` or ``scans`` of
                the wrong length, shape or type, or non-finite (the message names the robot
                and the argument).
            SimulationError: a layer produced a non-finite command.

        Once the inputs are checked the step's time is taken: if a layer then raises, the
        robots before it have advanced, and the next call needs a later ``t``.

        """
        dt = self._time_step(t)
        t = float(t)
        qs = self._state(q, "q", 0)
        vs = self._state(v, "v", 1)
        for i in range(self.n):
            if not _finite2(qs[i], vs[i]):
                self._not_finite(qs, vs, i)
        readings = self._scans(scans)
        robots, x = self.robots, self._x
        kss = []
        for i, rc in enumerate(robots):
            ks = rc.model.kinematics(qs[i])
            kss.append(ks)
            x[3 * i : 3 * i + 3] = ks.h
        clearance = self._observe(qs, readings)
        # ---- formation acquisition: decided at the first step, the move before tracking
        acq = self.acquisition
        acquiring, advance = False, dt
        if acq is not None:
            if not acq.started:
                self._begin_acquisition(t, x)
                advance = 0.0
            acquiring = acq.active
        lag = 0.0 if acq is None else acq.acquisition_time_s  # the trajectory starts after it
        # ---- end of formation acquisition
        gov = None
        if self.governor is None:
            plan = acq.sample(1.0, advance) if acquiring else self.plan.sample(t - lag)
        else:
            gov = self.governor.update(t, dt, self._held_by_filter(clearance))
            if acquiring:
                plan = acq.sample(gov.sigma, advance)
            else:
                plan = self.plan.sample(max(gov.tau - lag, 0.0) if lag else gov.tau)
                if gov.sigma != 1.0:  # d/dt r_d(tau(t)) = r_d'(tau) sigma
                    plan.r_d_dot[:] *= gov.sigma
        sigma = 1.0 if gov is None else gov.sigma
        cmd = self.formation.compute(plan.r_d, plan.r_d_dot, x)
        if acquiring:
            acq.update(t, dt, cmd.r_tilde)
        x_d = cmd.x_d.reshape(self.n, 3)
        x_d_dot = cmd.x_d_dot.reshape(self.n, 3)
        # from here on the layers' states advance: a failure below consumes this t
        self._t_prev = t
        self.steps += 1
        clock = time.perf_counter
        t_kin = t_comp = 0.0
        v_refs, v_cs, diags, fallbacks = [], [], [], []
        for i, rc in enumerate(robots):  # the kinematic layer of every robot
            qi, vi = qs[i], vs[i]
            av = rc.avoidance
            if av is not None:
                lam_p, cons = av.update(None, qi, vi, dt)  # what _observe gave it
                if lam_p is not None and sigma == 0.0:
                    lam_p[1:] = 0.0  # stopped: braking only, no turning in place
            else:
                lam_p, cons = None, ()
            Lambda = rc.secondary.compute(qi, lam_p, x_d_dot[i, :2], sigma)
            task = KinematicTask(x_d[i], x_d_dot[i], Lambda)
            kin = rc.kinematic
            fallbacks.append(kin.fallbacks)
            t0 = clock()
            v_cs.append(kin.compute(kss[i], qi, vi, task, dt, cons))
            t_kin += clock() - t0
        # ---- the safety filter: every platform's command, the whole team at once
        filt = None
        if self.safety_filter is not None:
            t0 = clock()
            v_cs, filt = self.safety_filter.filter(qs, v_cs, vs)
            self.layer_time_s["safety_filter"] += clock() - t0
            self._filter_held = filt.robots
        # ---- end of the safety filter
        for i, rc in enumerate(robots):  # the dynamic compensation of every robot
            qi, vi, v_c = qs[i], vs[i], v_cs[i]
            av, kin, comp = rc.avoidance, rc.kinematic, rc.compensation
            fb0, gs0, ss0 = fallbacks[i], comp.guarded_steps, comp.saturated_steps
            t1 = clock()
            v_ref = comp.compute(qi, vi, v_c, dt)
            t_comp += clock() - t1
            ratio = _limit_ratio(v_ref, self._limits[i])
            if not math.isfinite(ratio):
                raise SimulationError(
                    f"non-finite servo reference v_ref of {rc.model.name} at t = {t:.3f} s"
                )
            v_refs.append(v_ref)
            diags.append(RobotDiagnostics(
                kin.fallbacks != fb0, kin.fallbacks, comp.guarded_steps != gs0,
                comp.guarded_steps, ratio, None if av is None else av.nearest,
                float(clearance[i]), comp.saturated_steps != ss0, comp.saturated_steps,
            ))
        lt = self.layer_time_s
        lt["kinematic"] += t_kin
        lt["dynamic_compensation"] += t_comp
        return TeamCommand(t, dt, v_refs, v_cs, x.copy(), cmd.x_d, cmd.x_d_dot, cmd.r,
                           plan.r_d, plan.r_d_dot, cmd.r_tilde, diags, gov, filt)

    def _begin_acquisition(self, t: float, x: np.ndarray) -> None:
        """At the first step: move into the formation first if the start is far from it."""
        formation = self.formation.formation
        try:
            r = formation.forward(x)
        except FormationError:  # a flat start: the formation controller reports it
            self.acquisition.started = True
            return
        self.acquisition.begin(t, r, self.plan.sample(t).r_d, formation.angle_mask)

    def _held_by_filter(self, clearance: np.ndarray) -> np.ndarray:
        """The clearances the governor sees: those of the robots the safety filter held back in
        the previous step at most the stop distance (the trajectory waits while the filter
        holds a platform, instead of pulling the formation apart).
        """
        held = self._filter_held
        if not held:
            return clearance
        c = clearance.copy()
        for i in held:
            c[i] = min(c[i], self.governor.stop_distance)
        return c

    def _observe(self, qs: list[np.ndarray], readings: Sequence[Any]) -> np.ndarray:
        """Give every robot with avoidance its scan and nearest team-mate.

        Returns the clearances [m] (inf for a robot without avoidance).
        """
        clearance = self._clearance
        if not self._avoiding:
            return clearance
        xy, yaw = self._xy, self._yaw
        for i, q in enumerate(qs):
            xy[i, 0] = q[0]
            xy[i, 1] = q[1]
            yaw[i] = q[2]
        index, gap, angle = self._mate_index, self._mate_gap, self._mate_angle
        nearest_teammates(xy, yaw, self._radii, index, gap, angle)
        robots = self.robots
        for i in self._avoiding:  # (index, gap, angle) as a Teammate, without its constructor
            mate = (int(index[i]), float(gap[i]), float(angle[i]))
            clearance[i] = robots[i].avoidance.observe(readings[i], mate)
        return clearance


def _layout(model: MobileManipulator, name: str) -> str:
    """The entries of q or v for a robot, in words (for error messages)."""
    arm = f"{model.n_arm} arm joint{'s' if model.n_arm != 1 else ''}"
    kind = model.platform.kind
    if name == "q":
        return "x, y, yaw, " + ("steer, " if kind == "carlike" else "") + arm
    platform = {"unicycle": "u, omega", "omni": "v_forward, v_lateral, omega",
                "carlike": "u, steering rate"}.get(kind, "platform inputs")
    return f"{platform}, {arm} rates"


@jit
def _finite2(a: np.ndarray, b: np.ndarray) -> bool:
    """True if every entry of the 1-D arrays a and b is finite."""
    for i in range(a.shape[0]):
        if not math.isfinite(a[i]):
            return False
    for i in range(b.shape[0]):
        if not math.isfinite(b[i]):
            return False
    return True


@jit
def _limit_ratio(v: np.ndarray, limit: np.ndarray) -> float:
    """``max_j |v_j| / limit_j`` (NaN if any v_j is not finite)."""
    worst = 0.0
    for j in range(v.shape[0]):
        if not math.isfinite(v[j]):
            return math.nan
        r = abs(v[j]) / limit[j]
        if r > worst:
            worst = r
    return worst
