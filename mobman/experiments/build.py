"""Build a validated scenario's closed loop: every layer of Fig. 1, the plant, the simulation.

Errors name the scenario field (and the ``--set`` item) that caused them; the built layers pass
:func:`mobman.experiments.validation.check_scenario_feasibility` before a controller is returned.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import os
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from mobman.control.acquisition import FormationAcquisition
from mobman.control.avoidance import ObstacleAvoidance, PlatformAvoidance
from mobman.control.compensation import CompensationGains, DynamicCompensation
from mobman.control.envelope import EnvelopeSettings
from mobman.control.formation import Formation, FormationController
from mobman.control.governor import SafetyGovernor
from mobman.control.kinematic import KinematicGains, make_kinematic_controller
from mobman.control.kinematic.secondary import SecondaryObjectives
from mobman.control.planning import (
    ConstantShape,
    FormationPlan,
    InterpolatedShape,
    make_trajectory,
    shape_names,
)
from mobman.control.safety_filter import SafetyFilter
from mobman.control.team import RobotController, TeamController, planned_platform_poses
from mobman.errors import ControlError, MobmanError, ScenarioError, SimulationError, SolverError
from mobman.experiments.config import thaw
from mobman.experiments.scenario import (
    Scenario,
    apply_override_values,
    attribute,
    read_toml,
)
from mobman.experiments.validation import check_scenario_feasibility, check_speed_margins
from mobman.robots.catalog import load_robot
from mobman.world.environment import BoxObstacle, CylinderObstacle, Environment, Obstacle
from mobman.world.pinocchio_plant import Disturbance, PinocchioPlant
from mobman.world.plant import Plant
from mobman.world.sensing import LaserRangefinder
from mobman.world.simulation import Faults, Payload, Simulation

__all__ = ["CONTROLLER_HORIZON_S", "build_plan", "build_plant", "build_simulation", "build_team",
           "team_from_scenario"]


def _robot_model(spec: Any, base_dir: Path, field: str):
    try:
        return load_robot(spec, base_dir=base_dir)
    except MobmanError as exc:
        raise ScenarioError(field, str(exc)) from exc


def build_plan(sc: Scenario) -> FormationPlan:
    """The planning layer from ``[trajectory]`` and ``[shape]``."""
    cfg = sc.config
    centroid = make_trajectory(cfg.trajectory.kind, **cfg.trajectory.params)
    n = sc.n_robots
    names = shape_names(n)
    shape = cfg.shape.values
    times = cfg.shape.times
    unknown = set(shape) - set(names)
    if unknown:
        raise ScenarioError(
            "shape", f"unknown entries {sorted(unknown)} for {n} robots; valid: {names}"
        )
    missing = [k for k in names if k not in shape]
    if missing:
        raise ScenarioError("shape", f"missing entries {missing} for {n} robots")
    if any(isinstance(v, tuple) for v in shape.values()):
        if not times:
            raise ScenarioError("shape.times", "needed when a shape entry is a list")
        keys = [
            [shape[k][j] if isinstance(shape[k], tuple) else shape[k] for k in names]
            for j in range(len(times))
        ]
        sched = InterpolatedShape(np.asarray(times, float), np.asarray(keys, float))
    else:
        sched = ConstantShape.from_names(n, **{k: shape[k] for k in names})
    return FormationPlan(centroid, sched)


@contextlib.contextmanager
def _fields(names: dict[str, str], section: str) -> Iterator[None]:
    """Re-raise a layer's ScenarioError (which names the layer's argument) with the scenario
    field: ``names[argument]``, else ``section.<argument without its "gains." prefix>``.
    """
    try:
        yield
    except ScenarioError as exc:
        arg = exc.field
        field = names.get(arg) or f"{section}.{arg.removeprefix('gains.')}"
        raise ScenarioError(field, exc.problem, exc.source) from exc


class _Parts(NamedTuple):
    """What a scenario builds: the controller, and what the plant needs."""

    team: TeamController
    true_models: list
    lasers: list
    environment: Environment
    warnings: list = []  #: what the feasibility checks accepted with a warning


def _build(sc: Scenario) -> _Parts:
    """Every layer of Fig. 1 from a validated scenario; errors name the file (and the
    ``--set`` item that caused them).
    """
    try:
        return _build_layers(sc)
    except ScenarioError as exc:
        raise attribute(exc, sc.source, sc.overrides) from None


def _build_layers(sc: Scenario) -> _Parts:
    """Every layer of Fig. 1 from a validated scenario (one pass, one random stream)."""
    cfg = sc.config
    n = sc.n_robots
    rng = np.random.default_rng(cfg.seed)
    control_dt = 1.0 / cfg.rates.control_hz
    obstacles = cfg.environment.obstacle_models()
    environment = Environment(obstacles,
                              arm_clearance_height=cfg.environment.arm_clearance_height)
    # avoidance acts on the team-mates always (their positions are known), on obstacles through
    # the lasers, which exist where there are obstacles to see
    use_avoidance = cfg.avoidance.enabled
    use_lasers = use_avoidance and bool(obstacles)
    robots: list[RobotController] = []
    lasers: list[LaserRangefinder | None] = []
    for i in range(n):
        rc, laser = _robot_layers(sc, i, rng, control_dt, use_avoidance, use_lasers)
        robots.append(rc)
        lasers.append(laser)
    # the plant reads the true parameters (the models' own); the controller only chi_hat
    true_models = [rc.model for rc in robots]
    fd = cfg.formation
    try:
        formation = Formation(n, fd.handedness)
    except (MobmanError, TypeError, ValueError) as exc:
        raise ScenarioError("formation.handedness", str(exc)) from exc
    try:
        fc = FormationController(formation, fd.k1, fd.k2, jacobian_at=fd.jacobian_at)
    except (MobmanError, TypeError, ValueError) as exc:
        raise ScenarioError("formation", str(exc)) from exc
    plan = build_plan(sc)
    check_scenario_feasibility(sc, true_models, plan, formation)
    speed_warnings = check_speed_margins(sc, true_models, plan, formation)
    sa = cfg.safety
    governor = None
    if sa.governor:
        with _fields({}, "safety"):
            governor = SafetyGovernor(sa.slow_distance, sa.stop_distance, sa.resume_rate,
                                      sa.blocked_timeout)
    with _fields({}, "envelope"):
        envelope = EnvelopeSettings(**dataclasses.asdict(cfg.envelope))
    safety_filter = None
    if sa.filter:
        with _fields({}, "safety"):
            safety_filter = SafetyFilter([rc.model for rc in robots], sa.filter_margin,
                                         sa.filter_rate, *obstacle_map(obstacles),
                                         response_s=sa.filter_response_s)
    acquisition = None
    ac = cfg.acquisition
    if ac.enabled:
        with _fields({}, "acquisition"):
            acquisition = FormationAcquisition(
                ac.position_threshold_m, ac.angle_threshold_rad, ac.speed_m_s, ac.rate_rad_s,
                ac.settle_position_m, ac.settle_angle_rad, ac.settle_timeout_s,
                ac.servo_speed_share)
    team = TeamController(plan, fc, robots, control_dt, governor, envelope=envelope,
                          safety_filter=safety_filter, acquisition=acquisition)
    return _Parts(team, true_models, lasers, environment, speed_warnings)


def obstacle_map(obstacles: Sequence[Obstacle]) -> tuple[np.ndarray, np.ndarray]:
    """The safety filter's map of ``obstacles``: cylinder rows ``(x, y, radius)`` and box rows
    ``(x, y, yaw, size_x, size_y)`` [m, rad].
    """
    circles = [(*o.center, o.radius) for o in obstacles if isinstance(o, CylinderObstacle)]
    boxes = [(*o.center, o.yaw, *o.size[:2]) for o in obstacles if isinstance(o, BoxObstacle)]
    return (np.array(circles, dtype=float).reshape(-1, 3),
            np.array(boxes, dtype=float).reshape(-1, 5))


def _robot_layers(sc: Scenario, i: int, rng: np.random.Generator, control_dt: float,
                  use_avoidance: bool, use_lasers: bool,
                  ) -> tuple[RobotController, LaserRangefinder | None]:
    """Robot ``i``'s layers (eq. 13/QP, eq. 18, eq. 20/25, avoidance) and its laser; draws
    from ``rng`` the parameter error, then the laser's seed.
    """
    cfg = sc.config
    rob = cfg.robots[i]
    dyn = cfg.dynamics
    f = f"robots.{i}"
    model = _robot_model(thaw(rob.model), sc.base_dir, f + ".model")
    if rob.label is not None:
        model.name = rob.label
    else:
        model.name = f"R{i + 1}-{model.name}"
    if rob.arm_initial is not None and len(rob.arm_initial) != model.n_arm:
        raise ScenarioError(
            f + ".arm_initial", f"{model.name} has {model.n_arm} arm joints: "
            f"{model.arm_joint_names}"
        )
    q0 = rob.initial_configuration(model)
    lim = model.position_limited
    bad = lim & ((q0 < model.lower - 1e-9) | (q0 > model.upper + 1e-9))
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        name = model.model.names[k + 1]
        raise ScenarioError(
            f + ".arm_initial", f"joint {name} = {q0[k]:.4f} is outside its limits "
            f"[{model.lower[k]:.4f}, {model.upper[k]:.4f}]"
        )
    theta_d = np.asarray(q0[model.nq_p :] if rob.arm_desired is None else rob.arm_desired,
                         float)
    if theta_d.shape != (model.n_arm,):
        raise ScenarioError(f + ".arm_desired", f"needs {model.n_arm} values")
    kd = cfg.kinematic_for(i)
    where = f"{f}.kinematic" if rob.kinematic else "kinematic"
    gains = KinematicGains.create(
        model.nv, K=kd.K, L_K=kd.L_K, D=kd.D, L_D=kd.L_D, W=kd.W, damping=kd.damping,
        w_threshold=kd.w_threshold, field_prefix=where,
    )
    options = {"solver": kd.solver, **kd.qp.keywords()} if kd.method == "qp" else {}
    try:
        kin = make_kinematic_controller(kd.method, model, gains, **options)
    except ScenarioError as exc:  # the layer names its argument; the scenario, its field
        sub = "method" if exc.field == "method" else f"qp.{exc.field}"
        raise ScenarioError(f"{where}.{sub}", exc.problem) from exc
    except SolverError as exc:
        raise ScenarioError(f"{where}.solver", str(exc)) from exc
    with _fields({"theta_d": f"{f}.arm_desired", "objective": f"{where}.secondary"}, where):
        sec = SecondaryObjectives(model, theta_d, k_v=kd.k_v, objective=kd.secondary,
                                  k_w=kd.k_w)
    chi0 = model.perturbed_parameters(dyn.parameter_error, rng)
    cg = CompensationGains(
        K_v=dyn.K_v, L_v=dyn.L_v, adaptation_rate=dyn.adaptation_rate, leakage=dyn.leakage,
        floor=dyn.floor, leak_to=dyn.leak_to, vc_dot_filter=dyn.vc_dot_filter,
        projection=dyn.projection, mass_ratio=dyn.mass_ratio,
        payload_capacity=dyn.payload_capacity, size_margin=dyn.size_margin,
        dead_zone=np.asarray(dyn.dead_zone, dtype=float),
        noise_dead_zone=dyn.noise_dead_zone, step_gain=dyn.step_gain,
    )
    fields = {"dt": "rates.control_hz", "chi_hat0": "dynamics", "saturate": "dynamics.saturate"}
    with _fields(fields, "dynamics"):
        comp = DynamicCompensation(model, dyn.mode, chi0, cg, control_dt, dyn.saturate)
    laser = avoidance = None
    if use_lasers:
        ld = cfg.laser
        laser = LaserRangefinder(ld.fov, ld.n_beams, ld.max_range, ld.noise_std,
                                 mount_xy=ld.mount_xy, seed=int(rng.integers(2**31)))
    if use_avoidance:
        a = cfg.avoidance
        repulsion = ObstacleAvoidance(a.k_u, a.k_omega, a.d_o, a.impedance, control_dt)
        avoidance = PlatformAvoidance(model, repulsion, a.teammate_gap)
    return RobotController(model, kin, sec, comp, avoidance, q0), laser


def build_team(sc: Scenario) -> TeamController:
    """The controller of a validated scenario (planning, formation, every robot's layers)."""
    return _build(sc).team


def build_plant(sc: Scenario, parts: _Parts) -> Plant:
    """The simulated robots of ``[plant]`` for the controller ``parts`` were built with."""
    cfg = sc.config
    engine = cfg.plant.engine
    args = (parts.true_models, parts.team.initial_configurations(), 1.0 / cfg.rates.plant_hz)
    disturbance = Disturbance(cfg.disturbance.amplitude, cfg.disturbance.frequency, cfg.seed)
    if engine == "mujoco":
        from mobman.world.mujoco_plant import MujocoPlant
        from mobman.world.mujoco_scene import RigidObject

        pay = cfg.payload
        rigid = RigidObject(pay.mass, pay.size) if pay.model == "rigid" else None
        rest = []  # each robot also rests with its arm at theta_d (eq. 18)
        for rc, q in zip(parts.team.robots, args[1], strict=True):
            qd = np.array(q)
            qd[rc.model.nq_p :] = rc.secondary.theta_d
            rest.append([qd])
        try:
            return MujocoPlant(*args, environment=parts.environment, lasers=parts.lasers,
                               disturbance=disturbance, rigid_object=rigid,
                               rest_configurations=rest)
        except SimulationError as exc:
            raise ScenarioError("plant.engine", str(exc)) from exc
    if engine != "pinocchio":  # pragma: no cover - validated in the scenario
        raise ScenarioError("plant.engine", f"unknown engine {engine!r}")
    return PinocchioPlant(*args, environment=parts.environment, lasers=parts.lasers,
                          disturbance=disturbance)


def build_simulation(sc: Scenario, recording_dir: str | os.PathLike | None = None) -> Simulation:
    """The closed loop of a validated scenario: its controller, its plant, faults, payload;
    ``recording_dir``: where a long run's recording streams (see
    :class:`mobman.world.simulation.Simulation`).
    """
    cfg = sc.config
    parts = _build(sc)
    plant = build_plant(sc, parts)
    try:
        sim = Simulation(
            parts.team, plant, cfg.duration,
            faults=Faults(**dataclasses.asdict(cfg.faults), seed=cfg.seed),
            payload=Payload(cfg.payload.mass, cfg.payload.attach_time),
            environment=parts.environment, recording_dir=recording_dir,
        )
        sim.feasibility_warnings = list(parts.warnings)
        return sim
    except SimulationError as exc:
        if "recording" in str(exc):
            raise attribute(ScenarioError("duration", str(exc)), sc.source,
                            sc.overrides) from None
        raise


#: Without a ``duration``, :func:`team_from_scenario` checks the plan over this time [s].
CONTROLLER_HORIZON_S = 60.0


def team_from_scenario(source: str | os.PathLike | Mapping[str, Any] | Scenario,
                       overrides: Mapping[str, Any] | None = None) -> TeamController:
    """The team controller a scenario (a path, a dict or a
    :class:`mobman.experiments.scenario.Scenario`) describes; ``duration`` and the robots'
    ``initial`` may be left out (see :meth:`mobman.TeamController.from_scenario`).
    """
    if isinstance(source, Scenario):
        sc = source
        if overrides:
            data = apply_override_values(sc.data, overrides)
            sc = Scenario.from_dict(data, sc.source, sc.base_dir)
        return build_team(sc)
    if isinstance(source, (str, os.PathLike)):
        raw, name, base_dir = read_toml(source), str(source), Path(source).resolve().parent
    elif isinstance(source, Mapping):
        raw, name, base_dir = copy.deepcopy(dict(source)), "<dict>", Path(".")
    else:
        raise ControlError(f"source: expected a scenario path, a dict or a Scenario, got "
                           f"{type(source).__name__}")
    if overrides:
        raw = apply_override_values(raw, overrides)
    try:
        raw = _controller_defaults(raw, name, base_dir)
        sc = Scenario.from_dict(raw, name, base_dir)
        return build_team(sc)
    except ScenarioError as exc:
        raise attribute(exc, name, (), overrides) from None


def _controller_defaults(raw: dict[str, Any], name: str, base_dir: Path) -> dict[str, Any]:
    """``raw`` with a ``duration`` (:data:`CONTROLLER_HORIZON_S`) and, for every robot without
    ``initial``, the platform pose on the desired formation at t = 0.
    """
    raw.setdefault("duration", CONTROLLER_HORIZON_S)
    robots = raw.get("robots")
    if not isinstance(robots, list) or not robots or not all(
            isinstance(r, Mapping) for r in robots):
        return raw  # validation names the problem
    missing = [i for i, r in enumerate(robots) if "initial" not in r]
    if not missing:
        return raw
    # a provisional pose (10 m apart) for the schema's check, then the formation's
    probe = copy.deepcopy(raw)
    for i in missing:
        probe["robots"][i] = {**probe["robots"][i],
                              "initial": {"x": 10.0 * i, "y": 0.0, "yaw": 0.0}}
    sc = Scenario.from_dict(probe, name, base_dir)
    cfg = sc.config
    models = [_robot_model(thaw(rob.model), sc.base_dir, f"robots.{i}.model")
              for i, rob in enumerate(cfg.robots)]
    arms = [None if rob.arm_initial is None or len(rob.arm_initial) != m.n_arm
            else np.asarray(rob.arm_initial, float) for rob, m in zip(cfg.robots, models,
                                                                        strict=True)]
    try:
        formation = Formation(sc.n_robots, cfg.formation.handedness)
        poses = planned_platform_poses(build_plan(sc), models, formation, 0.0, arms)
    except (MobmanError, TypeError, ValueError) as exc:
        raise ScenarioError("robots", f"no initial poses given, and the desired formation at "
                            f"t = 0 cannot be placed: {exc}") from exc
    for i in missing:
        x, y, yaw = (float(v) for v in poses[i])
        robots[i] = {**robots[i], "initial": {"x": x, "y": y, "yaw": yaw}}
    return raw
