"""The scenario as a typed, immutable configuration (:class:`ScenarioConfig`).

Built once, by :meth:`ScenarioConfig.from_validated`, from the dict that
:func:`mobman.experiments.scenario_checks.validate` has checked and completed with the defaults:
one frozen dataclass per section, numbers as ``float``, lists as tuples, tables as read-only
mappings. The layers receive these values; nothing downstream checks their types again.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from mobman.robots.model import MobileManipulator
    from mobman.world.environment import Obstacle

__all__ = [
    "AcquisitionConfig", "AnalysisConfig", "AvoidanceConfig", "DeploymentConfig",
    "DisturbanceConfig", "DynamicsConfig", "EnvelopeConfig", "EnvironmentConfig", "FaultsConfig",
    "FormationConfig", "KinematicConfig", "LaserConfig", "NetworkConfig", "PayloadConfig",
    "PlantConfig", "PoseConfig", "QPOptions", "RatesConfig", "RobotConfig", "SafetyConfig",
    "ScenarioConfig", "ShapeConfig", "TaskConfig", "TrajectoryConfig", "freeze", "thaw",
]

#: a gain: one number for every entry, or one number per entry
Gain = float | tuple[float, ...]


def freeze(value: Any) -> Any:
    """``value`` with every dict a read-only mapping and every list a tuple (deeply)."""
    if isinstance(value, Mapping):
        return MappingProxyType({k: freeze(v) for k, v in value.items()})
    if isinstance(value, (list, tuple)):
        return tuple(freeze(v) for v in value)
    return value


def thaw(value: Any) -> Any:
    """The plain-data form of a frozen value: mappings as dicts, tuples as lists (deeply)."""
    if isinstance(value, Mapping):
        return {k: thaw(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [thaw(v) for v in value]
    return value


def _gain(value: Any) -> Gain:
    """A validated number or list of numbers as ``float`` or a tuple of floats."""
    if isinstance(value, (list, tuple)):
        return tuple(float(x) for x in value)
    return float(value)


def _floats(value: Any) -> tuple[float, ...]:
    return tuple(float(x) for x in value)


def _section(cls: type, table: Mapping[str, Any], floats: tuple[str, ...] = (),
             gains: tuple[str, ...] = ()) -> Any:
    """``cls`` from a validated table: the ``floats`` keys as floats, the ``gains`` as gains."""
    kw = {k: _gain(v) if k in gains else float(v) if k in floats else v
          for k, v in table.items()}
    return cls(**kw)


@dataclass(frozen=True)
class RatesConfig:
    """``[rates]``."""

    plant_hz: float  #: plant integration rate [Hz]
    control_hz: float  #: controller rate [Hz] (``plant_hz`` is a multiple of it)


@dataclass(frozen=True)
class PlantConfig:
    """``[plant]``."""

    engine: str  #: ``"pinocchio"`` (eq. 3) or ``"mujoco"``


@dataclass(frozen=True)
class PoseConfig:
    """A platform pose in the world frame."""

    x: float = 0.0  #: [m]
    y: float = 0.0  #: [m]
    yaw: float = 0.0  #: [rad]


@dataclass(frozen=True)
class QPOptions:
    """``[kinematic] qp``: keywords of :class:`mobman.control.kinematic.qp.QPController` (None:
    its default).
    """

    task: str | None = None
    task_weight: float | None = None
    secondary_weight: float | None = None
    regularization: float | None = None
    acceleration_limit: Gain | None = None  #: [units/s^2]
    position_limit_margin: float | None = None  #: [rad or m]
    damper_gain: float | None = None
    damper_distances: tuple[float, ...] | None = None  #: ``(d_safe, d_influence)`` [m]
    solver_options: Mapping[str, Any] | None = None  #: passed to the QP backend
    slack_weight: float | None = None
    max_dampers: int | None = None

    @classmethod
    def from_validated(cls, table: Mapping[str, Any]) -> QPOptions:
        """The options of a validated ``qp`` table."""
        kw = dict(table)
        for k in ("task_weight", "secondary_weight", "regularization", "position_limit_margin",
                  "damper_gain", "slack_weight"):
            if k in kw:
                kw[k] = float(kw[k])
        if "acceleration_limit" in kw:
            kw["acceleration_limit"] = _gain(kw["acceleration_limit"])
        if "damper_distances" in kw:
            kw["damper_distances"] = _floats(kw["damper_distances"])
        if "solver_options" in kw:
            kw["solver_options"] = freeze(kw["solver_options"])
        return cls(**kw)

    def keywords(self) -> dict[str, Any]:
        """The options that are set, as keywords."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if getattr(self, f.name) is not None}


_KINEMATIC_GAINS = ("K", "L_K", "D", "L_D", "W", "k_v")
_KINEMATIC_FLOATS = ("damping", "w_threshold", "k_w")


def _kinematic_values(table: Mapping[str, Any]) -> dict[str, Any]:
    """The typed values of a validated ``[kinematic]`` table (or per-robot override)."""
    out = {k: _gain(v) if k in _KINEMATIC_GAINS else float(v) if k in _KINEMATIC_FLOATS else v
           for k, v in table.items()}
    if "qp" in out:
        out["qp"] = QPOptions.from_validated(out["qp"])
    return out


@dataclass(frozen=True)
class KinematicConfig:
    """``[kinematic]``: the kinematic controller (eq. 13, or its QP) and eq. 15/18."""

    method: str  #: ``"pinv"`` (eq. 13) or ``"qp"``
    solver: str  #: the QP backend
    K: Gain  #: eq. 13 gain
    L_K: Gain  #: eq. 13 saturation
    D: Gain  #: eq. 13 gain
    L_D: Gain  #: eq. 13 saturation
    W: Gain  #: weights of the mobility inputs in J#
    damping: float  #: lambda^2 near singular configurations
    w_threshold: float  #: manipulability below which the damping starts
    k_v: Gain  #: eq. 18 joint pull [1/s]
    secondary: str  #: ``"joints"`` (eq. 18) or ``"gradient"`` (eq. 15)
    k_w: float  #: gain of the manipulability gradient
    qp: QPOptions  #: the QP's options


@dataclass(frozen=True)
class RobotConfig:
    """One ``[[robots]]`` table."""

    model: str | Mapping[str, Any]  #: a bundled name or a robot spec (read-only mapping)
    initial: PoseConfig  #: the platform's initial pose
    label: str | None = None  #: its name in the results (default: ``R<i>-<model>``)
    arm_initial: tuple[float, ...] | None = None  #: arm joints [rad or m] (None: home)
    arm_desired: tuple[float, ...] | None = None  #: theta_d of eq. 18 (None: arm_initial)
    #: per-robot overrides of ``[kinematic]`` keys (typed values)
    kinematic: Mapping[str, Any] = dataclasses.field(
        default_factory=lambda: MappingProxyType({}))

    def initial_configuration(self, robot: MobileManipulator) -> np.ndarray:
        """The robot's initial q: its home, the platform at :attr:`initial`, the arm at
        :attr:`arm_initial` (when it has the robot's number of arm joints).
        """
        q0 = robot.neutral()
        q0[0], q0[1], q0[2] = self.initial.x, self.initial.y, self.initial.yaw
        if self.arm_initial is not None and len(self.arm_initial) == robot.n_arm:
            q0[robot.nq_p :] = self.arm_initial
        return q0

    @classmethod
    def from_validated(cls, table: Mapping[str, Any]) -> RobotConfig:
        """The robot of a validated ``[[robots]]`` table."""
        arm = {k: _floats(table[k]) for k in ("arm_initial", "arm_desired") if k in table}
        return cls(
            model=freeze(table["model"]),
            initial=_section(PoseConfig, table["initial"], ("x", "y", "yaw")),
            label=table.get("label"),
            kinematic=MappingProxyType(_kinematic_values(table.get("kinematic", {}))),
            **arm,
        )


@dataclass(frozen=True)
class FormationConfig:
    """``[formation]``: the formation controller of eq. 7."""

    handedness: int | tuple[int, ...]  #: +1 / -1, or one per prism
    k1: Gain  #: eq. 7 gain, a number or 3n numbers
    k2: Gain  #: eq. 7 saturation, a number or 3n numbers
    jacobian_at: str  #: ``"actual"`` or ``"desired"``


@dataclass(frozen=True)
class TrajectoryConfig:
    """``[trajectory]``: the centroid trajectory (mobman.control.planning)."""

    kind: str  #: paper | line | circle | lemniscate | spline
    #: the keywords of that kind (read-only; lists as tuples), checked by the planning layer
    params: Mapping[str, Any]


@dataclass(frozen=True)
class ShapeConfig:
    """``[shape]``: the desired shape (p, q, beta, z1, z2, z3, then q2, beta2, z4, ...)."""

    #: entry -> a value [m or rad], or one per key time
    values: Mapping[str, float | tuple[float, ...]]
    times: tuple[float, ...] | None = None  #: key times [s] of the list-valued entries


@dataclass(frozen=True)
class DynamicsConfig:
    """``[dynamics]``: the dynamic compensation of eq. 20 and the adaptation of eq. 25."""

    mode: str  #: off | fixed | adaptive
    parameter_error: float  #: relative error of the initial estimates
    K_v: Gain  #: eq. 20 gain [1/s]
    L_v: Gain  #: eq. 20 saturation [units/s^2]
    adaptation_rate: float  #: eq. 25 rate
    leakage: float  #: sigma-modification [1/s]
    leak_to: str  #: ``"zero"`` (eq. 25 as printed) or ``"initial"``
    vc_dot_filter: float  #: time constant of the v_c_dot filter [s]
    floor: float  #: smallest parameter scale of the adaptation gain (relative)
    saturate: str  #: v_ref clipped to the command envelope: all | platform | none
    projection: str  #: ``"box"`` (physical parameters) or ``"none"`` (eq. 25 as printed)
    mass_ratio: tuple[float, ...]  #: (low, high) multiples of every body's mass estimate
    payload_capacity: float  #: [kg] the end-effector may carry beyond its estimate
    size_margin: float  #: factor on every body's radius in the bounds
    dead_zone: Gain  #: [velocity units] no adaptation within this velocity error
    noise_dead_zone: float  #: plus this many standard deviations of the estimated noise
    step_gain: float  #: largest gain of one sampled adaptation step


@dataclass(frozen=True)
class EnvelopeConfig:
    """``[envelope]``: the envelope supervisor (:mod:`mobman.control.envelope`)."""

    enabled: bool
    velocity_ratio: float
    hold_s: float
    velocity_error_ratio: float
    velocity_error_hold_s: float
    joint_limit_margin: float
    at_bound_fraction: float
    at_bound_s: float
    error_m: float
    error_rad: float
    stop_time_s: float
    rest_ratio: float


@dataclass(frozen=True)
class PayloadConfig:
    """``[payload]``: the carried object (true model only)."""

    mass: float  #: [kg], total
    attach_time: float  #: [s]
    model: str  #: ``"point"`` masses or one ``"rigid"`` box
    size: tuple[float, ...]  #: the rigid box's extents [m]


@dataclass(frozen=True)
class DisturbanceConfig:
    """``[disturbance]``: the bounded d(t) of eq. 3."""

    amplitude: float  #: [velocity units]
    frequency: float  #: [Hz]


@dataclass(frozen=True)
class EnvironmentConfig:
    """``[environment]``."""

    arm_clearance_height: float  #: [m] obstacles lower than this are avoided (inf: all)
    #: obstacle specs (read-only), for :func:`mobman.world.environment.obstacle_from_dict`
    obstacles: tuple[Mapping[str, Any], ...]

    def obstacle_models(self) -> tuple[Obstacle, ...]:
        """The obstacles (their errors name ``environment.obstacles.<k>``)."""
        from mobman.world.environment import obstacle_from_dict

        return tuple(obstacle_from_dict(thaw(o), f"environment.obstacles.{k}")
                     for k, o in enumerate(self.obstacles))


@dataclass(frozen=True)
class AvoidanceConfig:
    """``[avoidance]``: eq. 16-17, obstacles (through the lasers) and team-mates."""

    enabled: bool
    k_u: float
    k_omega: float
    d_o: float  #: [m] distance at which avoidance starts
    impedance: tuple[float, ...]  #: I, B, K of Z = I s^2 + B s + K
    teammate_gap: float  #: [m] footprint gap below which a team-mate repels


@dataclass(frozen=True)
class SafetyConfig:
    """``[safety]``: the safety governor between planning and formation control."""

    governor: bool  #: False: the paper's pure scheme
    slow_distance: float  #: [m] clearance below which the trajectory slows down
    stop_distance: float  #: [m] ... at which it stops
    resume_rate: float  #: [1/s] largest rise of the speed factor
    blocked_timeout: float  #: [s] held stopped this long: the run ends, blocked
    filter: bool  #: the safety filter (control barrier functions) on the platforms' commands
    filter_margin: float  #: [m] clearance the filter keeps between footprints
    filter_rate: float  #: [1/s] the barriers' decay rate
    filter_response_s: float  #: [s] time the platforms' velocities take to follow a command


@dataclass(frozen=True)
class LaserConfig:
    """``[laser]``: every robot's laser rangefinder."""

    fov: float  #: [rad]
    n_beams: int
    max_range: float  #: [m]
    noise_std: float  #: [m]
    mount_xy: tuple[float, ...]  #: position on the platform (forward, left) [m]


@dataclass(frozen=True)
class AnalysisConfig:
    """``[analysis]``: how a run is judged."""

    transient_s: float  #: [s]
    position_tolerance: float  #: [m]
    angle_tolerance: float  #: [rad]


@dataclass(frozen=True)
class TaskConfig:
    """``[task]``: when a run counts as having done its task (summary ``task``)."""

    tolerance_m: float  #: [m] largest position error after the transient
    tolerance_rad: float  #: [rad] largest angle error after the transient
    min_trajectory_fraction: float  #: share of the planned trajectory to reach, in (0, 1]
    infeasible: str = "refuse"  #: a task beyond reach found before the run: refuse | warn


@dataclass(frozen=True)
class AcquisitionConfig:
    """``[acquisition]``: the move into the formation from a far start."""

    enabled: bool
    position_threshold_m: float  #: [m]
    angle_threshold_rad: float  #: [rad]
    speed_m_s: float  #: [m/s]
    rate_rad_s: float  #: [rad/s]
    settle_position_m: float  #: [m]
    settle_angle_rad: float  #: [rad]
    settle_timeout_s: float  #: [s]
    servo_speed_share: float  #: share of each platform's steady servo speed, in (0, 1]


@dataclass(frozen=True)
class FaultsConfig:
    """``[faults]``: the fields of :class:`mobman.world.faults.Faults` but its seed."""

    noise_q: float  #: measurement noise std on q [m, rad]
    noise_v: float  #: ... on v
    delay_steps: int  #: control periods of delay of the servo references
    drop_probability: float  #: controller updates lost at random
    saturation: bool  #: clip references to the velocity limits
    unresponsive_at: float  #: [s]
    breakdown_position_m: float  #: [m]
    breakdown_angle_rad: float  #: [rad]
    breakdown_after_s: float  #: [s]
    on_breakdown: str  #: ``"stop"`` or ``"continue"``
    unresponsive_robot: int | None = None  #: a robot (0-based) that stops responding


@dataclass(frozen=True)
class DeploymentConfig:
    """``[deployment]``: where the layers run (:mod:`mobman.deployment`)."""

    mode: str  #: ``"process"`` (one process) or ``"zenoh"`` (a process per node)
    robots_per_process: int  #: robots a robot node hosts
    clock: str  #: ``"simulated"`` (lock-step on the plant's clock) or ``"wall"``
    later_prisms: str  #: where the later prisms' controllers run: ``"formation"``, ``"robot"``
    launch: bool  #: start the nodes' processes (False: started by hand)
    key_prefix: str  #: the prefix of every message key
    deadline_s: float  #: [s wall] wait for the current step's message, then hold the last
    startup_timeout_s: float  #: [s wall] for the nodes to start
    lost_after_s: float  #: [s wall] silence after which a node is lost
    heartbeat_s: float  #: [s wall] heartbeat period
    listen: str  #: the plant node's endpoint ("": loopback, a free port)
    zenoh: Mapping[str, Any]  #: more Zenoh settings (config path -> value)


@dataclass(frozen=True)
class NetworkConfig:
    """``[network]``: faults added at the sending side of every link."""

    latency_s: float  #: [s] added delay
    jitter_s: float  #: [s] uniform extra delay in [0, jitter_s]
    loss: float  #: probability that a message is dropped


@dataclass(frozen=True)
class ScenarioConfig:
    """A whole scenario, typed and immutable."""

    duration: float  #: simulated time [s]
    seed: int  #: seeds the parameter error, the noise and the faults
    rates: RatesConfig
    plant: PlantConfig
    robots: tuple[RobotConfig, ...]  #: in formation order R1..Rn
    formation: FormationConfig
    trajectory: TrajectoryConfig
    shape: ShapeConfig
    kinematic: KinematicConfig  #: the defaults of every robot
    dynamics: DynamicsConfig
    envelope: EnvelopeConfig
    payload: PayloadConfig
    disturbance: DisturbanceConfig
    environment: EnvironmentConfig
    avoidance: AvoidanceConfig
    safety: SafetyConfig
    laser: LaserConfig
    analysis: AnalysisConfig
    faults: FaultsConfig
    task: TaskConfig
    acquisition: AcquisitionConfig
    deployment: DeploymentConfig | None = None
    network: NetworkConfig | None = None
    name: str | None = None
    description: str | None = None

    @classmethod
    def from_validated(cls, d: Mapping[str, Any]) -> ScenarioConfig:
        """The configuration of a dict :func:`mobman.experiments.scenario_checks.validate`
        returned (not checked again).
        """
        trajectory = dict(d["trajectory"])
        kind = trajectory.pop("kind")
        shape = dict(d.get("shape", {}))
        times = shape.pop("times", None)
        return cls(
            name=d.get("name"),
            description=d.get("description"),
            duration=float(d["duration"]),
            seed=d["seed"],
            rates=_section(RatesConfig, d["rates"], ("plant_hz", "control_hz")),
            plant=PlantConfig(**d["plant"]),
            robots=tuple(RobotConfig.from_validated(r) for r in d["robots"]),
            formation=FormationConfig(freeze(d["formation"]["handedness"]),
                                      _gain(d["formation"]["k1"]), _gain(d["formation"]["k2"]),
                                      d["formation"]["jacobian_at"]),
            trajectory=TrajectoryConfig(kind, freeze(trajectory)),
            shape=ShapeConfig(MappingProxyType({k: _gain(v) for k, v in shape.items()}),
                              None if times is None else _floats(times)),
            kinematic=KinematicConfig(**_kinematic_values(d["kinematic"])),
            dynamics=_section(DynamicsConfig, {**d["dynamics"], "mass_ratio": _floats(
                d["dynamics"]["mass_ratio"])}, (
                "parameter_error", "adaptation_rate", "leakage", "vc_dot_filter", "floor",
                "payload_capacity", "size_margin", "noise_dead_zone", "step_gain"),
                ("K_v", "L_v", "dead_zone")),
            envelope=_section(EnvelopeConfig, d["envelope"], tuple(
                k for k in d["envelope"] if k != "enabled")),
            payload=_section(PayloadConfig, {**d["payload"], "size": _floats(
                d["payload"]["size"])}, ("mass", "attach_time")),
            disturbance=_section(DisturbanceConfig, d["disturbance"], ("amplitude", "frequency")),
            environment=EnvironmentConfig(float(d["environment"]["arm_clearance_height"]),
                                          freeze(d["environment"]["obstacles"])),
            avoidance=_section(AvoidanceConfig, {**d["avoidance"], "impedance": _floats(
                d["avoidance"]["impedance"])}, ("k_u", "k_omega", "d_o", "teammate_gap")),
            safety=_section(SafetyConfig, d["safety"], (
                "slow_distance", "stop_distance", "resume_rate", "blocked_timeout",
                "filter_margin", "filter_rate", "filter_response_s")),
            laser=_section(LaserConfig, {**d["laser"], "mount_xy": _floats(
                d["laser"]["mount_xy"])}, ("fov", "max_range", "noise_std")),
            analysis=_section(AnalysisConfig, d["analysis"], (
                "transient_s", "position_tolerance", "angle_tolerance")),
            faults=_section(FaultsConfig, d["faults"], (
                "noise_q", "noise_v", "drop_probability", "unresponsive_at",
                "breakdown_position_m", "breakdown_angle_rad", "breakdown_after_s")),
            task=_section(TaskConfig, d["task"], (
                "tolerance_m", "tolerance_rad", "min_trajectory_fraction")),
            acquisition=_section(AcquisitionConfig, d["acquisition"], tuple(
                k for k in d["acquisition"] if k != "enabled")),
            deployment=_section(DeploymentConfig, {**d["deployment"], "zenoh": freeze(
                d["deployment"]["zenoh"])}, ("deadline_s", "startup_timeout_s", "lost_after_s",
                                             "heartbeat_s")),
            network=_section(NetworkConfig, d["network"], ("latency_s", "jitter_s", "loss")),
        )

    def kinematic_for(self, i: int) -> KinematicConfig:
        """Robot ``i``'s kinematic configuration: ``[kinematic]`` with its overrides."""
        return dataclasses.replace(self.kinematic, **self.robots[i].kinematic)
