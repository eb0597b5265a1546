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

Timing: ``t`` is in seconds. The adaptation, the ``v_c`` difference and filter and the
impedance filter integrate over the actual time since the previous step (the first step uses
``control_dt``); a step within round-off (1e-9 relative) of ``control_dt`` uses ``control_dt``
itself. A gap longer than :attr:`TeamController.max_time_gap` (by default
:data:`MAX_GAP_PERIODS` control periods) is refused: integrating the estimates over it would
zero or blow them up, and it is the mark of a clock in the wrong unit (milliseconds) or of a
loop that stalled; after a pause, :meth:`TeamController.reset` starts again from a first step.
"""

from __future__ import annotations

import math
import numbers
import operator
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from mobman._annotations import resolved_fields
from mobman.checks import F64, as_float64, own_method
from mobman.control.acquisition import FormationAcquisition, unfold_spacing
from mobman.control.avoidance import PlatformAvoidance
from mobman.control.avoidance.scan import as_scan
from mobman.control.avoidance.teammates import nearest_teammates_impl
from mobman.control.compensation import DynamicCompensation
from mobman.control.compensation.law import (
    _AT_BOUND,
    _GUARDED_STEPS,
    _OFFSETS,
    _SATURATED_STEPS,
    _STATS,
    GUARDED,
    NONFINITE,
    RATIO_NONFINITE,
    SATURATED,
    begin_steps,
)
from mobman.control.compensation.steady import steady_platform_rate, steady_platform_speed
from mobman.control.envelope import EnvelopeSettings, EnvelopeState, EnvelopeSupervisor
from mobman.control.formation import FormationController
from mobman.control.formation.controller import FormationCommand, compute_impl
from mobman.control.governor import GovernorState, SafetyGovernor
from mobman.control.kinematic.base import KinematicController, KinematicTask
from mobman.control.kinematic.pinv import PseudoInverseController
from mobman.control.kinematic.secondary import SecondaryObjectives
from mobman.control.planning import FormationPlan, PlanSample
from mobman.control.safety_filter import DEFAULT_MARGIN_M, FilterState, SafetyFilter
from mobman.control.tip_over import TipOverEnvelope
from mobman.control.trajectories import pose_rate_impl
from mobman.errors import ControlError, FormationError, SimulationError
from mobman.jit import jit
from mobman.robots.model import MobileManipulator

__all__ = ["MAX_GAP_PERIODS", "RobotController", "RobotDiagnostics", "TeamCommand",
           "TeamController", "freeze_for_stop", "kinematic_command", "planned_platform_poses",
           "platform_poses_on_formation"]

#: relative distance from control_dt within which a step is taken as exactly control_dt
DT_ROUNDOFF = 1e-9
#: default largest time between two steps, in control periods (:attr:`TeamController.max_time_gap`)
MAX_GAP_PERIODS = 5.0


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
        v_ref_limit_ratio: ``max_j |v_ref_j - c_j| / velocity_limit_j``, c the
            gravity-holding reference of the command envelope
            (:mod:`mobman.control.compensation`; zero for the platform): > 1, the command
            would drive the robot beyond its velocity limits.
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
        t: the step's time [s] (float).
        dt: the time integrated over since the previous step [s] (float).
        v_ref: per robot, the servo reference (eq. 20), (nv,) [m/s, rad/s]: what the velocity
            servos take.
        v_c: per robot, the kinematic command (eq. 13) as the safety filter passed it, (nv,)
            [m/s, rad/s].
        x: actual end-effector positions, (3n,) [m].
        x_d: desired end-effector positions (eq. 7), (3n,) [m].
        x_d_dot: the end-effectors' velocity references (eq. 7), (3n,) [m/s].
        r: actual structure variables (eq. 5), (3n,) [m, rad].
        r_d: desired structure variables (planning), (3n,) [m, rad].
        r_d_dot: their rates, (3n,) [m/s, rad/s].
        r_tilde: the structure error r_d - r (angles wrapped), (3n,) [m, rad].
        robots: per robot, :class:`RobotDiagnostics`.
        governor: the safety governor's :class:`mobman.control.governor.GovernorState` this
            step, or None (no governor).
        envelope: the envelope supervisor's :class:`mobman.control.envelope.EnvelopeState`
            after this step: ``"ok"``, ``"stopping"`` (the commands are the controlled stop's)
            or ``"stopped"`` (the team is at rest: end the run).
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
    envelope: EnvelopeState | None = None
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
        envelope: the envelope supervisor's settings
            (:class:`mobman.control.envelope.EnvelopeSettings`; None: the defaults, on).
        safety_filter: the control barrier functions between the kinematic layer and the
            compensation (:class:`mobman.control.safety_filter.SafetyFilter`), or None.
        acquisition: the move into the formation from a far start before tracking
            (:class:`mobman.control.acquisition.FormationAcquisition`; a start in the mirror
            arrangement is turned over first; the trajectory then starts late by its
            ``acquisition_time_s``), or None. Its moves last long enough that no robot's
            platform needs more than its ``servo_speed_share`` of the speed and turning rate
            its servo holds (:mod:`mobman.control.compensation.steady`, from each robot's
            model and its compensation's ``saturate``; ``servo_speed_share=None``: only its
            ``speed_m_s`` and ``rate_rad_s`` bound them).

    Every robot with avoidance also avoids its nearest team-mate, whose footprint the
    controller knows from the measured configurations (no laser needed).

    Build one from a scenario with :meth:`from_scenario`.

    Attributes:
        plan: the planning layer (:class:`mobman.control.planning.FormationPlan`): r_d(t) and
            its rate, t in s.
        formation: the formation controller (:class:`mobman.control.formation.FormationController`,
            eq. 7); its ``formation`` (:class:`mobman.control.formation.Formation`) holds the
            maps between x and r.
        robots: one :class:`RobotController` per robot (list), in formation order R1..Rn.
        governor: the :class:`mobman.control.governor.SafetyGovernor`, or None.
        n: the number of robots (int).
        control_dt: the nominal control period [s] (float): the first step's dt.
        max_time_gap: the longest time between two steps accepted [s] (float, settable).
        layer_time_s: wall-clock time spent in each robot layer since the controller was built
            or reset, ``{"kinematic": s, "dynamic_compensation": s}`` (dict of float) [s].
        steps: steps since the controller was built or reset (int).

    Servo parameters (H, D, P of eq. 3) and velocity limits: the compensation (eq. 20) uses the
    robot model's ``servo`` (:class:`mobman.robots.spec.ServoParameters`, one entry per mobility
    input) and clips to its ``velocity_limit`` [m/s, rad/s], both copied when the compensation
    is built. mobman derives them from the robot spec (``servo_bandwidth``,
    ``armature_ratio``, ``friction_ratio``, ``platform_velocity_limits``, the URDF's limits);
    for a real robot's exact H, D, P, call ``team.robots[i].model.set_servo(...)`` and build
    ``team.robots[i].compensation`` again
    (:class:`mobman.control.compensation.DynamicCompensation`) before the first step.
    """

    def __init__(
        self, plan: FormationPlan, formation: FormationController,
        robots: Sequence[RobotController], control_dt: float,
        governor: SafetyGovernor | None = None,
        envelope: EnvelopeSettings | None = None, safety_filter: SafetyFilter | None = None,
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
        if envelope is None:
            envelope = EnvelopeSettings()
        if not isinstance(envelope, EnvelopeSettings):
            raise ControlError(f"envelope: expected EnvelopeSettings or None, got "
                               f"{type(envelope).__name__}")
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
        self._P = self._x.reshape(self.n, 3)  # x as eq. 7's kernel reads it
        self._signs = np.empty(self.n - 2, dtype=np.int64)  # eq. 7's handedness scratch
        # the kinematics pass's buffers: h of robot i is a view of x, J one (3, nv) per robot
        self._h = [self._x[3 * i : 3 * i + 3] for i in range(self.n)]
        self._J = [np.empty((3, rc.model.nv)) for rc in robots]
        self._kss: list[Any] = [None] * self.n
        # eq. 7's references for the kinematic layers: x_d and x_d_dot (3n,), robot i's rows
        refs = self._refs = np.empty((2, self.n, 3))
        self._x_d_rows, self._x_d_dot_rows = list(refs[0]), list(refs[1])
        self._limits = [rc.model.velocity_limit for rc in robots]
        self._dims = [(rc.model.nq, rc.model.nv) for rc in robots]
        self._sizes = np.array(self._dims, dtype=np.int64).T.copy()  # (2, n): nq, nv
        self._nv_shapes = [(d[1],) for d in self._dims]
        self._shapes = ([(d[0],) for d in self._dims], self._nv_shapes)  # of q and v
        self._qv_shapes = list(zip(*self._shapes, strict=True))  # per robot: q's and v's
        self._no_scans = (None,) * self.n
        n = self.n
        self._avoiding = [i for i, rc in enumerate(robots) if rc.avoidance is not None]
        self._avoids = bool(self._avoiding)
        self._radii = np.array([rc.model.footprint_radius for rc in robots], dtype=float)
        self._acq_reach = np.zeros(n)  # the arms' reach at the first step (the acquisition)
        # the platform poses (x, y, yaw) the input check writes, and every robot's nearest
        # team-mate (index, gap [m], bearing [rad]) the same kernel finds when one avoids
        self._poses = np.empty((n, 3))
        self._mates = np.empty((3, n))
        self._clearance = np.full(n, math.inf)
        models = [rc.model for rc in robots]
        #: the envelope supervisor (:class:`mobman.control.envelope.EnvelopeSupervisor`)
        self.envelope = EnvelopeSupervisor(
            envelope, self._limits,
            [np.where(m.position_limited, m.lower, -np.inf) for m in models],
            [np.where(m.position_limited, m.upper, np.inf) for m in models],
            [input_names(m) for m in models], [configuration_names(m) for m in models],
            [m.n_params for m in models], [m.name for m in models],
            formation.formation.angle_mask, [(m.nq_p, m.nv_p) for m in models],
        )
        # with every robot of one size, the team's rows are one block each: flat views
        env = self.envelope
        same = len(set(self._dims)) == 1
        self._flat_q = env.Q.reshape(-1) if same else None
        self._flat_v = env.V.reshape(-1) if same else None
        self._flat_vc = env.VC.reshape(-1) if same else None
        #: the car-like platforms' tip-over bounds on every command
        #: (:class:`mobman.control.tip_over.TipOverEnvelope`)
        self.tip_over = TipOverEnvelope(models)
        self._modes_before_stop: list[str] | None = None
        self._t_prev: float | None = None
        self._filter_held: tuple[int, ...] = ()  # robots the safety filter held last step
        self.layer_time_s = {"kinematic": 0.0, "dynamic_compensation": 0.0}
        if safety_filter is not None:
            self.layer_time_s["safety_filter"] = 0.0
        self.steps = 0  #: steps since the controller was built or reset
        self._adopt_compensations()

    def _adopt_compensations(self) -> None:
        """Every robot's built-in compensation keeps its step buffer in a span of one team
        block (:meth:`mobman.control.compensation.DynamicCompensation._adopt`: its numbers
        unchanged, the layer still usable alone), so that the step runs their first kernels in
        one call (:func:`mobman.control.compensation.law.begin_steps`) and reads their
        counters and envelope ratios in one pass; a layer of another class is left as it is
        (called on its own). The step calls this again when a robot's compensation was
        replaced.
        """
        n = self.n
        comps = [rc.compensation for rc in self.robots]
        adopted = [type(c) is DynamicCompensation for c in comps]
        sizes = [c._ws_buffer.shape[0] if a else 0 for c, a in zip(comps, adopted, strict=True)]
        ends = np.cumsum(sizes, dtype=np.int64)
        spans = np.empty((n, 2), dtype=np.int64)
        spans[:, 1] = ends
        spans[:, 0] = ends - np.asarray(sizes, dtype=np.int64)
        block = np.zeros(max(int(ends[-1]), 1))
        alphas = np.ones(n)
        counters = np.zeros((n, 3), dtype=np.int64)  # guarded, saturated steps, at a bound
        ratio = np.zeros(n, dtype=np.int64)  # where each robot's envelope ratio is
        for i, comp in enumerate(comps):
            if adopted[i]:
                start = int(spans[i, 0])
                comp._adopt(block[start : int(spans[i, 1])])
                alphas[i] = comp._alpha
                counters[i] = start + np.array([_GUARDED_STEPS, _SATURATED_STEPS, _AT_BOUND])
                ratio[i] = start + int(comp._layout[_OFFSETS + _STATS]) + 2
        self._comps, self._comp_adopted = comps, adopted
        self._comp_block, self._comp_ints = block, block.view(np.int64)
        self._comp_spans, self._comp_alphas = spans, alphas
        self._comp_counters, self._comp_ratio = counters.reshape(-1), ratio
        self._comp_active = np.zeros(n, dtype=np.bool_)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_scenario(
        cls, source: str | os.PathLike | Mapping[str, Any] | Any,
        overrides: Mapping[str, Any] | None = None
    ) -> TeamController:
        """The controller a scenario describes.

        Only the controller is built, so a file or dict may leave out what a simulation
        needs: without ``duration`` the plan's feasibility is checked over the first
        :data:`mobman.experiments.build.CONTROLLER_HORIZON_S` seconds; a robot without
        ``initial`` is placed on the desired formation at t = 0
        (:meth:`desired_platform_poses`, with its ``arm_initial`` or home arm), which is then
        its ``q0`` (:meth:`initial_configurations`).

        Args:
            source: a scenario file path, a scenario as a dict (the TOML's tables; relative
                paths from the current folder), or a
                :class:`mobman.experiments.scenario.Scenario`.
            overrides: dotted keys and values applied before validation, like ``--set``
                (``{"dynamics.mode": "fixed", "robots.0.label": "A"}``).

        Raises:
            ScenarioError: the scenario is invalid or infeasible (the message names the field).
            ControlError: ``source`` is not a path, a dict or a Scenario.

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

    @property
    def angle_mask(self) -> np.ndarray:
        """Which entries of r (3n,) are angles [rad] (psi and every beta), the others lengths
        or coordinates [m]: a bool array (a copy); angle errors are wrapped to (-pi, pi].
        """
        return self.formation.formation.angle_mask.copy()

    @property
    def variable_names(self) -> list[str]:
        """The names of the entries of r (3n,): ``x, y, psi, p, q, beta, z1, z2, z3, ...``."""
        return list(self.formation.formation.variable_names)

    def desired_platform_poses(
        self, t: float = 0.0, arm: Sequence[np.ndarray | None] | None = None
    ) -> np.ndarray:
        """Platform poses that put the end-effectors on the desired formation at time ``t``.

        Every platform faces the direction the formation's centroid moves in at ``t`` (the
        heading of the planned x, y rate; psi of r_d(t) when the centroid is at rest); robot i
        stands where its end-effector, with its arm at ``arm[i]`` (default: the robot's home),
        is at the desired x, y (eq. 5 inverted). The end-effector height is the arm's, not the
        desired z.

        Args:
            t: the time [s] of the plan r_d(t) (the safety governor's slowing is not applied).
            arm: per robot, the arm joint positions [rad or m] (n_arm,), or None (home).

        Returns:
            (n, 3): x [m], y [m], yaw [rad] of every platform, in formation order. With the
            arms and a zero steering angle they are full configurations; see
            :func:`platform_poses_on_formation`.

        Raises:
            ControlError: ``t`` not a finite time, or ``arm`` of the wrong length or shape.
            FormationError: r_d(t) is not a valid formation.

        """
        if isinstance(t, bool) or not isinstance(t, (numbers.Real, np.ndarray)) or not \
                math.isfinite(float(t)):
            raise ControlError(f"t must be a finite time in s, got {t!r}")
        return planned_platform_poses(self.plan, self.models, self.formation.formation,
                                      float(t), arm)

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
            rc.compensation.at_bound_steps = 0
            rc.compensation.nonfinite_steps = 0
            if rc.avoidance is not None:
                rc.avoidance.reset()
        if self.governor is not None:
            self.governor.reset()
        self.envelope.reset()
        if self._modes_before_stop is not None:  # the controlled stop froze the adaptation
            for rc, mode in zip(self.robots, self._modes_before_stop, strict=True):
                rc.compensation.mode = mode
            self._modes_before_stop = None
        if self.safety_filter is not None:
            self.safety_filter.reset()
        self.tip_over.reset()
        if self.acquisition is not None:
            self.acquisition.reset()

    # ------------------------------------------------------------------ the step
    @property
    def max_time_gap(self) -> float:
        """The longest time between two steps :meth:`step` accepts [s] (float).

        By default :data:`MAX_GAP_PERIODS` times ``control_dt``; set it to a number of seconds
        (``math.inf``: no limit) or to None for the default again.
        """
        gap = getattr(self, "_max_time_gap", None)
        return MAX_GAP_PERIODS * self.control_dt if gap is None else gap

    @max_time_gap.setter
    def max_time_gap(self, value: float | None) -> None:
        if value is not None:
            ok = (isinstance(value, numbers.Real) and not isinstance(value, bool)
                  and not math.isnan(value) and value >= self.control_dt)
            if not ok:
                raise ControlError(f"max_time_gap must be a time in s >= control_dt = "
                                   f"{self.control_dt!r} s (or None: the default), got {value!r}")
            value = float(value)
        self._max_time_gap = value

    def _time_step(self, t: float) -> float:
        if type(t) is not float:
            if isinstance(t, np.ndarray) and t.ndim == 0 and t.dtype.kind in "iuf":
                t = float(t)  # a 0-d array, like the NumPy scalar it holds
            elif isinstance(t, bool) or not isinstance(t, numbers.Real):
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
        gap = self.max_time_gap
        if dt > gap:
            raise ControlError(
                f"t = {t!r} s is {dt:.6g} s after the previous step (t = {prev!r} s), more "
                f"than max_time_gap = {gap:.6g} s ({gap / self.control_dt:.3g} control periods "
                f"of {self.control_dt:.6g} s): t must be in seconds; after a pause call "
                f"reset() first, or raise max_time_gap"
            )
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
        nd = np.ndarray
        # the common case; both have n entries (checked), so no strict zip
        for a, shape in zip(out, self._shapes[which], strict=False):
            if not (type(a) is nd and a.dtype is F64 and a.shape == shape):
                break
        else:
            return out
        dims = self._dims
        for i, a in enumerate(out):
            n = dims[i][which]
            if not (type(a) is nd and a.dtype is F64 and a.shape == (n,)):
                if out is values:
                    out = list(values)  # never write into the caller's list
                if type(a) is nd and a.shape == (n,) and a.dtype == F64:
                    # float64 under another dtype object (an unpickled array): a view with
                    # NumPy's own, which the layers' fast checks recognise
                    a = out[i] = a.view(F64)
                else:
                    a = out[i] = self._convert(a, n, name, i)
        return out

    def _states(self, q: Any, v: Any) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """:meth:`_state` of ``q`` and ``v``: the common case (two lists of float64 arrays of
        the robots' sizes) in one pass, else each checked (and converted) on its own.
        """
        n = self.n
        if type(q) is list and type(v) is list and len(q) == n and len(v) == n:
            nd = np.ndarray
            # both have n entries (checked), so no strict zip
            for a, b, (sq, sv) in zip(q, v, self._qv_shapes, strict=False):
                if not (type(a) is nd and type(b) is nd and a.dtype is F64 and b.dtype is F64
                        and a.shape == sq and b.shape == sv):
                    break
            else:
                return q, v
        return self._state(q, "q", 0), self._state(v, "v", 1)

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
        if a is None:
            raise ControlError(f"{what}: is None; expected an array of {n} numbers ({layout})")
        arr = as_float64(a, n, f"{what}:", ControlError, numbers_only=True)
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
            t: the time of the measurement [s] (a real number: float, int, NumPy scalar or
                0-d array); it must increase from step to step, by at most
                :attr:`max_time_gap`.
            q: per robot, the measured configuration (nq,) in mobman's coordinates.
            v: per robot, the measured mobility velocity (nv,).
            scans: None, or per robot a laser reading (a
                :class:`mobman.control.avoidance.scan.Scan` or ``(ranges, angles[,
                max_range])`` in the platform frame) or None (no new reading: the last one is
                held). Used by robots with avoidance.

        Returns:
            The :class:`TeamCommand`; send ``v_ref[i]`` to robot i's velocity servos.

        Raises:
            ControlError: a non-finite or non-increasing ``t``, or one more than
                :attr:`max_time_gap` after the previous step; ``q``, ``v`` or ``scans`` of
                the wrong length, shape or type, or non-finite (the message names the robot
                and the argument).
            FormationError: the measured end-effectors form a degenerate prism (coincident
                or collinear points) or one of the mirrored handedness, so eq. 7 is undefined.
            SimulationError: a layer produced a non-finite command with the envelope
                supervisor disabled (enabled, it stops the team instead).

        The envelope supervisor (:mod:`mobman.control.envelope`) checks every step; once it
        trips, the commands are those of its controlled stop (``envelope.status`` says so),
        and :meth:`request_stop` starts the same stop from the caller's side.

        Once the inputs are checked the step's time is taken: if a layer then raises, some
        robots' layers may have advanced (the compensation's first half runs for the whole
        team before its second half runs robot by robot), and the next call needs a later
        ``t``; :meth:`reset` starts again from a clean state.

        """
        dt = self._time_step(t)
        t = float(t)
        qs, vs = self._states(q, v)
        envelope = self.envelope
        # the team's state in one (n, nq_max) and one (n, nv_max) array
        if self._flat_q is not None:  # every robot's row is full: one copy each
            _concat(qs, out=self._flat_q)
            _concat(vs, out=self._flat_v)
        else:
            q_rows, v_rows = envelope.q_rows, envelope.v_rows
            for i in range(self.n):
                q_rows[i][:] = qs[i]
                v_rows[i][:] = vs[i]
        bad = _check_rows(envelope.Q, envelope.V, self._sizes, self._poses, self._radii,
                          self._mates, self._avoids)
        if bad >= 0:
            self._not_finite(qs, vs, bad)
        readings = self._scans(scans)
        robots, x = self.robots, self._x
        kss, hs, Js = self._kss, self._h, self._J
        # the kinematics pass: h into x, J into its buffer, on the team's rows of q (the same
        # numbers as the caller's arrays, C-contiguous whatever their layout)
        q_rows = envelope.q_rows
        for i, rc in enumerate(robots):
            kss[i] = rc.model._kinematics_pass(q_rows[i], hs[i], Js[i])
        clearance = self._observe(qs, readings)
        plan, gov, cmd = self.formation_reference(t, dt, x, clearance, None, qs)
        sigma = 1.0 if gov is None else gov.sigma
        # every robot's end-effector reference: a row of the team's block (views made once),
        # which formation_reference filled
        x_d, x_d_dot = self._x_d_rows, self._x_d_dot_rows
        # from here on the layers' states advance: a failure below consumes this t
        self._t_prev = t
        self.steps += 1
        if envelope.tripped:
            return self._stopping(t, dt, qs, vs, clearance, x, cmd, plan, gov)
        clock = time.perf_counter
        t0 = clock()
        # one pass: every robot's kinematic layer, and whether every command is a float64
        # (nv,) array, which then goes into the team's rows (the safety filter and the
        # envelope read them; else the compensation checks them)
        fallbacks, v_cs, ok = [], [], []
        append_fb, append_vc, append_ok = fallbacks.append, v_cs.append, ok.append
        nd, comp_shapes = np.ndarray, self._nv_shapes
        in_rows = True
        # and which robots' compensations take the team's path (their first kernels in one
        # call, below): the built-in layer (not patched) in its span of the team's block, on
        # the nominal period, in a mode with a model and with a valid leak_to
        comps, adopted, block = self._comps, self._comp_adopted, self._comp_block
        for i, rc in enumerate(robots):
            append_fb(rc.kinematic.fallbacks)
            v_c = _kinematic_command(rc, kss[i], qs[i], vs[i], x_d[i], x_d_dot[i], sigma, dt,
                                     q_rows[i])
            append_vc(v_c)
            if in_rows and not (type(v_c) is nd and v_c.dtype is F64
                                and v_c.shape == comp_shapes[i]):
                in_rows = False
            comp = rc.compensation
            if comp is not comps[i] or (adopted[i] and comp._ws_buffer.base is not block):
                self._adopt_compensations()  # a replaced layer (or a copied team)
                comps, adopted, block = self._comps, self._comp_adopted, self._comp_block
            append_ok(adopted[i] and dt == comp.dt and comp._mode != "off"
                      and comp.gains.leak_to in _LEAK_TO
                      and own_method(comp, comp.compute, _DC_COMPUTE))
        t_kin = clock() - t0
        v_kin = v_cs
        if in_rows:
            if self._flat_q is not None:
                _concat(v_cs, out=self._flat_vc)
            else:
                for row, v_c in zip(envelope.vc_rows, v_cs, strict=False):
                    row[:] = v_c
        # ---- the safety filter: every platform's command, the whole team at once
        filt = None
        tip = self.tip_over
        carlike = tip.robots  # the tip-over bounds change nothing without car-like robots
        if self.safety_filter is not None:
            t0 = clock()
            if carlike:
                tip.update(qs, vs, dt)
            if in_rows:
                v_cs, filt = self.safety_filter.filter_team(envelope.Q, envelope.V,
                                                            envelope.VC, v_cs, tip.braking,
                                                            dt, tip.speed_range)
            else:
                v_cs, filt = self.safety_filter.filter(qs, v_cs, vs, braking=tip.braking,
                                                      dt=dt, speed=tip.speed_range)
            self.layer_time_s["safety_filter"] += clock() - t0
            self._filter_held = filt.robots
        # ---- end of the safety filter; the car-like platforms' tip-over bounds on the result
        if carlike:
            v_cs = tip.apply(qs, vs, v_cs, dt)
        t0 = clock()
        # the dynamic compensation of every robot: the commands in the team's rows (those
        # kept from the kinematic layer are there already), the team's path for the robots
        # found above whose command is a float64 (nv,) array; the others called one by one
        vc_rows = envelope.vc_rows
        late = []  # robots whose row is written after their compensation
        kept = list(map(_is, v_cs, v_kin)) if in_rows else None
        if kept is None or False in kept:
            for i, v_c in enumerate(v_cs):
                if kept is not None and kept[i]:
                    continue
                if type(v_c) is nd and v_c.dtype is F64 and v_c.shape == comp_shapes[i]:
                    vc_rows[i][:] = v_c  # changed by a filter, or not in a row yet
                else:
                    ok[i] = False
                    late.append(i)
        if True in ok:
            active = self._comp_active
            active[:] = ok
            begin_steps(envelope.Q, envelope.V, envelope.VC, block, self._comp_spans, active,
                        dt, self._comp_alphas)
        v_refs, statuses, own = [], [], None
        append_ref, append_status = v_refs.append, statuses.append
        for i, rc in enumerate(robots):
            if ok[i]:  # the built-in layer (not patched), its first kernel run above
                v_ref = _empty(comp_shapes[i])
                status = comps[i]._finish_begun(qs[i], dt, v_ref)
                if status & RATIO_NONFINITE:
                    raise SimulationError(
                        f"non-finite servo reference v_ref of {rc.model.name} at t = {t:.3f} s"
                    )
            else:  # a command the safety filter rebuilt, another period or another layer
                comp = rc.compensation
                gs0, ss0, nf0 = comp.guarded_steps, comp.saturated_steps, comp.nonfinite_steps
                v_ref = comp.compute(qs[i], vs[i], v_cs[i], dt)
                ratio = float(comp._stats[2]) if adopted[i] else comp.envelope_ratio
                if not math.isfinite(ratio):
                    raise SimulationError(
                        f"non-finite servo reference v_ref of {rc.model.name} at t = {t:.3f} s"
                    )
                status = (GUARDED * (comp.guarded_steps != gs0)
                          | SATURATED * (comp.saturated_steps != ss0)
                          | NONFINITE * (comp.nonfinite_steps != nf0))
                if not adopted[i]:  # its counters and ratio, which the team's block lacks
                    if own is None:
                        own = {}
                    own[i] = (comp.guarded_steps, comp.saturated_steps, comp.at_bound, ratio)
            append_ref(v_ref)
            append_status(status)
        for i in late:
            vc_rows[i][:] = v_cs[i]
        # the diagnostics: every robot's counters and envelope ratio read in one pass
        counts = self._comp_ints[self._comp_counters].tolist()
        ratios = block[self._comp_ratio].tolist()
        if own is not None:
            for i, (gs, ss, ab, ratio) in own.items():
                counts[3 * i : 3 * i + 3] = gs, ss, ab
                ratios[i] = ratio
        clear = clearance.tolist()
        diags = []
        append_diag = diags.append
        for i, rc in enumerate(robots):
            status, k = statuses[i], 3 * i
            av = rc.avoidance
            fb = rc.kinematic.fallbacks
            append_diag(_named(RobotDiagnostics, (
                fb != fallbacks[i], fb, (status & GUARDED) != 0, counts[k], ratios[i],
                None if av is None else av.nearest, clear[i], (status & SATURATED) != 0,
                counts[k + 1])))
        t_comp = clock() - t0
        # the estimates at a bound, the non-finite flags (a non-finite v_c: the envelope's check)
        envelope.flags[:] = counts[2::3] + [(st & NONFINITE) != 0 for st in statuses]
        lt = self.layer_time_s
        lt["kinematic"] += t_kin
        lt["dynamic_compensation"] += t_comp
        envelope.check_filled(t, dt, self.n, cmd.r_tilde)
        return _named(TeamCommand, (t, dt, v_refs, v_cs, x.copy(), cmd.x_d, cmd.x_d_dot, cmd.r,
                                    plan.r_d, plan.r_d_dot, cmd.r_tilde, diags, gov,
                                    envelope.state, filt))

    def request_stop(self, reason: str) -> None:
        """Bring the team to a controlled stop from the next :meth:`step` on (the envelope
        supervisor's, :mod:`mobman.control.envelope`): e.g. a lost robot or a user's button.
        :meth:`reset` clears it.
        """
        self.envelope.request_stop(str(reason), math.nan if self._t_prev is None
                                   else self._t_prev)

    def _stopping(self, t: float, dt: float, qs: list[np.ndarray], vs: list[np.ndarray],
                  clearance: np.ndarray, x: np.ndarray, cmd: Any, plan: Any,
                  gov: GovernorState | None) -> TeamCommand:
        """A step of the envelope supervisor's controlled stop: every robot's kinematic
        command ramps to zero, through its compensation with the initial estimates, frozen.
        """
        envelope = self.envelope
        if self._modes_before_stop is None:
            self._modes_before_stop = [rc.compensation.mode for rc in self.robots]
            for rc in self.robots:
                comp = rc.compensation
                comp.chi_hat[:] = comp.chi_hat0  # the initial estimates (their drift is kept)
                if comp.mode == "adaptive":
                    comp.mode = "fixed"
        v_cs = envelope.stop_commands(dt, qs, vs)
        filt = None
        if self.safety_filter is not None:  # the stop's commands pass the filter too
            self.tip_over.update(qs, vs, dt)
            v_cs, filt = self.safety_filter.filter(qs, v_cs, vs, braking=self.tip_over.braking,
                                                  dt=dt, speed=self.tip_over.speed_range)
        v_cs = self.tip_over.apply(qs, vs, v_cs, dt)
        v_refs, diags = [], []
        for i, rc in enumerate(self.robots):
            comp, kin = rc.compensation, rc.kinematic
            ss0 = comp.saturated_steps
            v_ref = comp.compute(qs[i], vs[i], v_cs[i], dt)
            ratio = comp.envelope_ratio
            v_refs.append(v_ref)
            av = rc.avoidance
            diags.append(RobotDiagnostics(
                False, kin.fallbacks, False, comp.guarded_steps, ratio,
                None if av is None else av.nearest, float(clearance[i]),
                comp.saturated_steps != ss0, comp.saturated_steps,
            ))
        envelope.update_rest(t, dt, vs)
        return TeamCommand(t, dt, v_refs, v_cs, x.copy(), cmd.x_d, cmd.x_d_dot, cmd.r,
                           plan.r_d, plan.r_d_dot, cmd.r_tilde, diags, gov, envelope.state,
                           filt)

    def formation_reference(self, t: float, dt: float, x: np.ndarray, clearance: np.ndarray,
                            filter_held: Sequence[int] | None = None,
                            qs: list[np.ndarray] | None = None) -> tuple[Any, Any, Any]:
        """The layers above the robots for one step, as :meth:`step` runs them: the formation
        acquisition (at the first step, with the measured configurations ``qs``, the
        unfolding of a start in the mirror arrangement), the safety governor (from the
        platforms' ``clearance`` [m], those of the robots in ``filter_held``, which the safety
        filter held back in the previous step, taken at most the stop distance; None: those
        :meth:`step` recorded), planning and eq. 7 at the end-effector positions ``x`` (3n,)
        [m]. A node that runs only these layers (a deployment's formation node) calls it;
        returns ``(plan sample, governor state or None, formation command)``.
        """
        if filter_held is not None:
            self._filter_held = tuple(filter_held)
        # ---- formation acquisition: decided at the first step, the move before tracking
        acq = self.acquisition
        acquiring, advance = False, dt
        if acq is not None:
            if not acq.started:
                self._begin_acquisition(t, x, qs, qs)
                advance = 0.0
            acquiring = acq.active
        lag = 0.0 if acq is None else acq.acquisition_time_s  # the trajectory starts after it
        unfolding = acquiring and acq.unfolding
        gov = plan = None
        if self.governor is None:
            if not acquiring:
                plan, cmd = self._planned_formation(t - lag, 1.0, x)
                return plan, gov, cmd
            if not unfolding:
                plan = acq.sample(1.0, advance)
        else:
            gov = self.governor.update(t, dt, self._held_by_filter(clearance),
                                       self._filter_held)
            if not acquiring:  # d/dt r_d(tau(t)) = r_d'(tau) sigma
                plan, cmd = self._planned_formation(max(gov.tau - lag, 0.0) if lag else gov.tau,
                                                    gov.sigma, x)
                return plan, gov, cmd
            if not unfolding:
                plan = acq.sample(gov.sigma, advance)
        sigma = 1.0 if gov is None else gov.sigma
        if unfolding:  # turning a mirrored start over, in end-effector space
            fc = self.formation
            plan, cmd = acq.unfold_command(sigma, advance, x, float(fc.k1[0]),
                                           float(fc.k2[0]), fc.formation.handedness,
                                           fc.formation.angle_mask)
            if acq.unfolded:  # turned over: the move in structure variables from here
                self._begin_acquisition(t, x, None, qs)
        else:
            cmd = self.formation.compute(plan.r_d, plan.r_d_dot, x)
            if acquiring:
                acq.update(t, dt, cmd.r_tilde)
        self._refs[0] = cmd.x_d.reshape(self.n, 3)
        self._refs[1] = cmd.x_d_dot.reshape(self.n, 3)
        return plan, gov, cmd

    def _planned_formation(self, t: float, scale: float, x: np.ndarray) -> tuple[Any, Any]:
        """Planning at time ``t`` [s], its rates times ``scale`` (the governor's sigma), and
        eq. 7 at the end-effector positions ``x``: ``(plan sample, formation command)``. For
        a built-in plan whose trajectory is a line or the paper's with a constant shape, and
        the built-in formation controller (neither patched), one kernel writes both into one
        block; otherwise the layers are called one by one (the same numbers).
        """
        plan, fc = self.plan, self.formation
        terms = None
        if type(plan) is FormationPlan and type(fc) is FormationController and x is self._x \
                and own_method(plan, plan.sample, _PLAN_SAMPLE) \
                and own_method(fc, fc.compute, _EQ7_COMPUTE):  # neither patched
            terms = plan._kernel_terms()
        if terms is None:
            sample = plan.sample(t)
            if scale != 1.0:
                sample.r_d_dot[:] *= scale
            cmd = fc.compute(sample.r_d, sample.r_d_dot, x)
            self._refs[0] = cmd.x_d.reshape(self.n, 3)
            self._refs[1] = cmd.x_d_dot.reshape(self.n, 3)
            return sample, cmd
        F = fc.formation
        out = np.empty((7, F.n_vars))  # r_d, r_d_dot, then eq. 7's five rows
        P, signs = self._P, self._signs
        code = _plan_and_formation(terms[0], terms[1], float(t), float(scale), P, fc.k1,
                                   fc.k2, F._kernel_ints, fc.jacobian_at == "actual",
                                   fc.check_handedness, F.min_length, F.angle_margin, signs,
                                   out, self._refs)
        if code != 0:
            fc._raise(code, out[0], P, signs)
        return (_named(PlanSample, (out[0], out[1])),
                _named(FormationCommand, (out[2], out[3], out[4], out[5], out[6])))

    def _begin_acquisition(self, t: float, x: np.ndarray,
                           qs: list[np.ndarray] | None = None,
                           now: list[np.ndarray] | None = None) -> None:
        """At the first step (``qs`` given): move into the formation first if the start is far
        from it, turning a start in the mirror arrangement over first; after the turn: the
        move in structure variables. ``now``: the measured configurations (the platforms'
        headings), or None.
        """
        formation = self.formation.formation
        acq = self.acquisition
        if qs is not None:  # the arms' horizontal reach at the start [m]
            self._acq_reach = np.array([math.hypot(x[3 * i] - q[0], x[3 * i + 1] - q[1])
                                        for i, q in enumerate(qs)])
        reach = self._acq_reach
        # what each robot's servo holds under its command envelope: the moves keep within
        # acq.servo_speed_share of it
        speeds = np.array([steady_platform_speed(rc.model, rc.compensation.saturate)
                           for rc in self.robots])
        try:
            r = formation.forward(x)
        except FormationError:  # a flat start: the formation controller reports it
            acq.started = True
            return
        r_d0 = self.plan.sample(t if qs is not None else acq.started_at_s).r_d
        hand = formation.handedness_of(x)
        if qs is not None and any(a != b for a, b in zip(hand, formation.handedness,
                                                         strict=True)):
            margin = (DEFAULT_MARGIN_M if self.safety_filter is None
                      else self.safety_filter.margin)
            spacing = unfold_spacing(self._radii, reach, margin + acq.settle_position_m)
            targets = formation.inverse(r_d0).reshape(self.n, 3)
            radii = np.array([2.0 * m.platform.min_turning_radius_m for m in self.models])
            acq.begin_unfold(t, x.reshape(self.n, 3), spacing, r_d0[:2],
                             tuple(formation.handedness), targets, radii, speeds)
            return
        rates = np.array([steady_platform_rate(rc.model, rc.compensation.saturate)
                          for rc in self.robots])
        headings = None if now is None else np.array([float(q[2]) for q in now])
        sideways = np.array([m.platform.kind != "omni" for m in self.models])
        acq.begin(t, r, r_d0, formation.angle_mask, formation.inverse, speeds, rates, reach,
                  headings, sideways)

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
        # the step's check of its inputs found every robot's nearest team-mate
        index, gap, angle = self._mates.tolist()
        robots = self.robots
        for i in self._avoiding:  # (index, gap, angle) as a Teammate, without its constructor
            clearance[i] = robots[i].avoidance.observe(readings[i],
                                                       (int(index[i]), gap[i], angle[i]))
        return clearance


def kinematic_command(rc: RobotController, ks: Any, q: np.ndarray, v: np.ndarray,
                      x_d: np.ndarray, x_d_dot: np.ndarray, sigma: float,
                      dt: float) -> np.ndarray:
    """One robot's kinematic layer as :meth:`TeamController.step` runs it, for a node that
    runs one robot's layers: its avoidance (eq. 16-17, from what ``avoidance.observe`` gave it;
    braking only, no turning, while the governor holds the team, ``sigma = 0``), the secondary
    objectives (eq. 18) and eq. 13 or the QP at its kinematics ``ks``, toward the end-effector
    reference ``x_d`` (3,) [m], ``x_d_dot`` (3,) [m/s]; returns the command v_c (nv,).
    """
    return _kinematic_command(rc, ks, q, v, x_d, x_d_dot, sigma, dt, None)


def _kinematic_command(rc: RobotController, ks: Any, q: np.ndarray, v: np.ndarray,
                       x_d: np.ndarray, x_d_dot: np.ndarray, sigma: float, dt: float,
                       q_row: np.ndarray | None) -> np.ndarray:
    """:func:`kinematic_command`; with ``q_row`` (q as a row of the team's block) from
    :meth:`TeamController.step`, whose ``ks``, ``x_d`` and ``x_d_dot`` are rows of its blocks
    too: the fused kernel through its compiled entry point.
    """
    av, kin, sec = rc.avoidance, rc.kinematic, rc.secondary
    if av is not None:  # what avoidance.observe gave it
        lam_p, cons = av.update(None, q, v, dt, constraints=kin.uses_constraints)
        if lam_p is not None and sigma == 0.0:
            lam_p[1:] = 0.0  # stopped: braking only, no turning in place
    else:
        lam_p, cons = None, ()
    if (type(kin) is PseudoInverseController and type(sec) is SecondaryObjectives
            and own_method(kin, kin.compute, _PINV_COMPUTE)
            and own_method(sec, sec.compute, _SEC_COMPUTE)
            and (sec._pull_ready() if q_row is not None else sec._joint_pull_only(q))):
        # the built-in layers (not patched): one kernel (the team step checked q)
        if lam_p is None:
            lam_p = _NO_PLATFORM
        if q_row is not None and sec._pull_checked[2] is not None and type(sigma) is float \
                and (lam_p is _NO_PLATFORM or (type(lam_p) is np.ndarray and lam_p.dtype is F64
                                               and lam_p.ndim == 1
                                               and lam_p.flags.c_contiguous)):
            return kin._compute_with_pull_rows(ks, q_row, sec.k_v, sec.theta_d, lam_p, sigma,
                                               sec._Lambda, x_d, x_d_dot, dt)
        return kin._compute_with_pull(ks, q, sec.k_v, sec.theta_d, lam_p, float(sigma),
                                      sec._Lambda, x_d, x_d_dot, dt)
    Lambda = sec.compute(q, lam_p, x_d_dot[:2], sigma, ks.h)
    return kin.compute(ks, q, v, KinematicTask(x_d, x_d_dot, Lambda), dt, cons)


#: a named tuple from a tuple of its fields, without the constructor's Python frame
_named = tuple.__new__

#: NumPy's concatenate without its array-function dispatch (a Python call of its own)
_concat = getattr(np.concatenate, "_implementation", np.concatenate)

#: the layers' own methods, which the step's fused paths stand for: planning and eq. 7 (one
#: kernel), eq. 18 and eq. 13 (one kernel), the compensation's step without its checks
_PLAN_SAMPLE, _EQ7_COMPUTE = FormationPlan.sample, FormationController.compute
_PINV_COMPUTE, _SEC_COMPUTE = PseudoInverseController.compute, SecondaryObjectives.compute
_DC_COMPUTE = DynamicCompensation.compute


#: the compensation's valid ``gains.leak_to`` (another raises in the layer's own step)
_LEAK_TO = ("zero", "initial")

#: NumPy's empty (looked up once)
_empty = np.empty

#: ``a is b`` as a function (the identity of two lists' entries in one map)
_is = operator.is_

#: the platform entries of Lambda when avoidance gives none (zero)
_NO_PLATFORM = np.zeros(0)


def freeze_for_stop(robots: Sequence[RobotController]) -> list[str]:
    """The compensation of the envelope supervisor's controlled stop, as
    :meth:`TeamController.step` sets it once the supervisor trips: the initial estimates (the
    drift statistics kept), the adaptation frozen; returns the modes before.
    """
    modes = [rc.compensation.mode for rc in robots]
    for rc in robots:
        comp = rc.compensation
        comp.chi_hat[:] = comp.chi_hat0
        if comp.mode == "adaptive":
            comp.mode = "fixed"
    return modes


_PLATFORM_INPUTS = {"unicycle": ["u", "omega"], "omni": ["v_forward", "v_lateral", "omega"],
                    "carlike": ["u", "steering_rate"]}


def input_names(model: MobileManipulator) -> list[str]:
    """A name for every entry of a robot's mobility vector v (platform inputs, arm joints)."""
    return _PLATFORM_INPUTS[model.platform.kind] + list(model.arm_joint_names)


def configuration_names(model: MobileManipulator) -> list[str]:
    """A name for every entry of a robot's configuration q."""
    steer = ["steer"] if model.platform.kind == "carlike" else []
    return ["x", "y", "yaw"] + steer + list(model.arm_joint_names)


def planned_platform_poses(
    plan: FormationPlan, models: Sequence[MobileManipulator], formation: Any, t: float,
    arm: Sequence[np.ndarray | None] | None = None,
) -> np.ndarray:
    """:meth:`TeamController.desired_platform_poses` for a plan, robots and formation."""
    sample = plan.sample(t)
    vx, vy = float(sample.r_d_dot[0]), float(sample.r_d_dot[1])
    heading = math.atan2(vy, vx) if math.hypot(vx, vy) > 1e-9 else None
    return platform_poses_on_formation(models, formation, sample.r_d, arm, heading)


def platform_poses_on_formation(
    models: Sequence[MobileManipulator], formation: Any, r: np.ndarray,
    arm: Sequence[np.ndarray | None] | None = None, heading: float | None = None,
) -> np.ndarray:
    """Platform poses (n, 3) placing the end-effectors of ``models`` on the formation ``r``.

    Args:
        models: the robots, in formation order.
        formation: the :class:`mobman.control.formation.Formation` of r.
        r: structure variables (3n,), eq. 5.
        arm: per robot, arm joint positions (n_arm,) or None (the robot's home); None: all home.
        heading: the platforms' yaw [rad]; None: r's psi.

    Returns:
        Per robot ``(x [m], y [m], yaw [rad])``: x, y put the end-effector (at the arm
        configuration, zero steering) over the formation's point.

    Raises:
        ControlError: ``arm`` of the wrong length or shape.
        FormationError: ``r`` is not a valid formation.

    """
    models = list(models)
    n = len(models)
    if arm is None:
        arm = [None] * n
    if isinstance(arm, (str, bytes)) or len(arm) != n:
        raise ControlError(f"arm must have one entry per robot ({n} robots), got {arm!r}")
    points = formation.inverse(r).reshape(n, 3)
    psi = float(r[formation.variable_names.index("psi")]) if heading is None else float(heading)
    c, s = math.cos(psi), math.sin(psi)
    out = np.empty((n, 3))
    for i, model in enumerate(models):
        q = model.home.copy()
        q[: model.nq_p] = 0.0
        if arm[i] is not None:
            a = as_float64(arm[i], model.n_arm, f"arm[{i}] ({model.name}):", ControlError)
            if a.shape != (model.n_arm,):
                raise ControlError(f"arm[{i}] ({model.name}): must have {model.n_arm} entries "
                                   f"({model.arm_joint_names}), got shape {a.shape}")
            q[model.nq_p :] = a
        h = model.ee_position(q)  # in the platform frame (platform at the origin, yaw 0)
        out[i, 0] = points[i, 0] - (c * h[0] - s * h[1])
        out[i, 1] = points[i, 1] - (s * h[0] + c * h[1])
        out[i, 2] = psi
    return out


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
def _check_rows(Q: np.ndarray, V: np.ndarray, sizes: np.ndarray, poses: np.ndarray,
                radii: np.ndarray, mates: np.ndarray, avoids: bool) -> int:
    """The first robot i whose row of Q (its ``sizes[0, i]`` entries) or V (``sizes[1, i]``)
    holds a non-finite entry, or -1; every platform's x, y and yaw (the first entries of its
    row of Q) into the rows of ``poses`` (n, 3); with ``avoids`` and every row finite, every
    robot's nearest team-mate (:func:`mobman.control.avoidance.teammates.nearest_teammates`
    with the footprint ``radii``) into ``mates`` (3, n): its index, the gap [m], its bearing
    [rad].
    """
    for i in range(Q.shape[0]):
        poses[i, 0] = Q[i, 0]
        poses[i, 1] = Q[i, 1]
        poses[i, 2] = Q[i, 2]
    for i in range(Q.shape[0]):
        for j in range(sizes[0, i]):
            if not math.isfinite(Q[i, j]):
                return i
        for j in range(sizes[1, i]):
            if not math.isfinite(V[i, j]):
                return i
    if avoids:
        nearest_teammates_impl(poses[:, :2], poses[:, 2], radii, mates[0], mates[1], mates[2])
    return -1


@jit
def _plan_and_formation(rows, terms, t, scale, P, k1, k2, ints, jac_actual, check_hand, lmin,
                        margin, signs, out, refs) -> int:
    """:meth:`mobman.control.planning.FormationPlan.sample` at ``t`` [s] (the shape's ``rows``
    and the trajectory's ``terms``, :meth:`~mobman.control.planning.FormationPlan._kernel_terms`)
    into ``out[0]`` (r_d) and ``out[1]`` (r_d_dot, times ``scale``), then eq. 7
    (:func:`mobman.control.formation.controller.compute_impl`) into ``out[2:]``; returns eq.
    7's status; with it ``_OK``, x_d and x_d_dot into the rows of ``refs`` (2, n, 3) too.
    """
    r_d, r_d_dot = out[0], out[1]
    r_d[:] = rows[0]
    r_d_dot[:] = rows[1]
    pose_rate_impl(terms, t, r_d, r_d_dot)
    if scale != 1.0:
        for i in range(r_d_dot.shape[0]):
            r_d_dot[i] *= scale
    code = compute_impl(P, r_d, r_d_dot, k1, k2, ints, jac_actual, check_hand, lmin, margin,
                        signs, out[2:])
    if code == 0:
        n = refs.shape[1]
        for i in range(n):
            for c in range(3):
                refs[0, i, c] = out[5, 3 * i + c]
                refs[1, i, c] = out[6, 3 * i + c]
    return code
