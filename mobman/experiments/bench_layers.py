"""Per-call timings of ``mobman bench``: each layer of Fig. 1 on one robot of experiment 1
(eq. 1/15, 7, 13, 18, 20/25), the full per-robot step per kinematic backend, a whole
:meth:`mobman.TeamController.step`, the plant tick, and the bare Pinocchio calls (the floor).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from mobman.experiments.bench_runs import experiment1, formation_scenario, run_closed_loop
from mobman.experiments.bench_timers import map_timing, time_us

__all__ = ["QP_SOLVERS", "SEQUENCE_PARTS", "TARGET_OFFSET", "TEAM_PARTS", "layer_timings",
           "plant_batch_timings", "recorded_team", "replay", "robot_layer_calls", "robot_step",
           "robot_step_calls", "step_pinocchio_call", "step_pinocchio_calls",
           "team_part_calls", "team_parts_timings", "team_step_timings"]

#: Persistent QP backends tried in order (those installed are timed).
QP_SOLVERS = ("osqp", "proxqp", "daqp")


def _qp_solvers() -> list[str]:
    try:
        from mobman.control.kinematic.qp import available_qp_solvers
    except ImportError:
        return []
    installed = available_qp_solvers()
    return [s for s in QP_SOLVERS if s in installed]


def layer_timings(number: int, repeats: int) -> dict[str, Any]:
    """Per-robot, per-step timings of every layer on experiment 1's first robot [us]."""
    import pinocchio as pin

    from mobman.control.kinematic import make_kinematic_controller
    from mobman.control.kinematic.base import KinematicTask
    from mobman.experiments.build import build_simulation
    from mobman.world.plant import PlantBatch, RobotPlant

    sim = build_simulation(experiment1(1.0))
    n = sim.n
    rs = sim.robots[0]
    model = rs.model
    plants = sim.plant.plants
    q = plants[0].q.copy()
    v = np.linspace(0.05, 0.15, model.nv)
    dt = sim.control_dt
    x = np.concatenate([r.model.kinematics(p.q).h for r, p in zip(sim.robots, plants,
                                                                     strict=True)])
    plan, fc = sim.plan, sim.formation

    def formation() -> Any:
        p = plan.sample(0.5)
        return fc.compute(p.r_d, p.r_d_dot, x)

    cmd = formation()
    ks = model.kinematics(q)
    Lambda = rs.secondary.compute(q, None).copy()
    task = KinematicTask(cmd.x_d[:3].copy(), cmd.x_d_dot[:3].copy(), Lambda)
    comp = rs.compensation
    v_c = rs.kinematic.compute(ks, q, v, task, dt)

    kin: dict[str, Any] = {"pinv": rs.kinematic}
    qp_errors: dict[str, str] = {}
    for solver in _qp_solvers():
        try:
            kin[f"qp-{solver}"] = make_kinematic_controller(
                "qp", model, rs.kinematic.gains, solver=solver
            )
        except Exception as exc:  # noqa: BLE001 - a broken backend is reported, not fatal
            qp_errors[solver] = f"{type(exc).__name__}: {exc}"

    layers: dict[str, Any] = {
        "kinematics": time_us(lambda: model.kinematics(q), number, repeats),
        "formation_total": time_us(formation, number, repeats),
        "secondary": time_us(lambda: rs.secondary.compute(q, None), number, repeats),
    }
    layers["formation_per_robot"] = map_timing(layers["formation_total"], lambda val: val / n)
    for name, ctrl in kin.items():
        layers[name] = time_us(lambda c=ctrl: c.compute(ks, q, v, task, dt), number, repeats)
    layers["compensation"] = time_us(lambda: comp.compute(q, v, v_c), number, repeats)
    comp.reset()

    step: dict[str, Any] = {}
    share = layers["formation_per_robot"]["median"]
    for name, robot_step in robot_step_calls(rs, q, v, dt, task, kin).items():
        st = time_us(robot_step, number, repeats)
        step[name] = map_timing(st, lambda val: val + share)
        robot_step.reset()

    plant = RobotPlant(plants[0].robot, q, v)
    v_ref = comp.compute(q, v, v_c)
    comp.reset()
    plant_dt = sim.plant.plant_dt
    plant_reference = time_us(lambda: plant.step(v_ref, plant_dt), number, repeats)
    # what the loop runs: experiment 1's plants stepped together, 10 ticks per control period
    batch = PlantBatch([RobotPlant(p.robot, p.q, v) for p in plants])
    v_refs = [v_ref] * n
    ticks = int(round(dt / plant_dt))
    st = time_us(lambda: batch.step(v_refs, plant_dt, ticks), max(1, number // ticks), repeats)
    plant_tick = map_timing(st, lambda val: val / (n * ticks))

    m, d = model.model, model.data
    qd = np.full(model.nq, 0.1)
    frame, lwa = model.ee_frame_id, pin.LOCAL_WORLD_ALIGNED
    floor = {
        "computeFrameJacobian": time_us(
            lambda: pin.computeFrameJacobian(m, d, q, frame, lwa), number, repeats),
        "crba": time_us(lambda: pin.crba(m, d, q), number, repeats),
        "rnea": time_us(lambda: pin.rnea(m, d, q, qd, qd), number, repeats),
        "computeJointTorqueRegressor": time_us(
            lambda: pin.computeJointTorqueRegressor(m, d, q, qd, qd), number, repeats),
    }
    med = {k: val["median"] for k, val in floor.items()}
    floor["control_step"] = med["computeFrameJacobian"] + 2 * med["computeJointTorqueRegressor"]
    floor["plant_tick"] = med["crba"] + med["rnea"]
    # the Pinocchio calls a team step makes for this robot, each timed alone as the floor's
    own: dict[str, Any] = {name: time_us(call, number, repeats)
                           for name, call in step_pinocchio_calls(rs, q).items()}
    own["total"] = sum(st["median"] for st in own.values())
    ratio = {name: st["median"] / floor["control_step"] for name, st in step.items()}
    ratio["plant_tick"] = plant_tick["median"] / floor["plant_tick"]
    return {
        "layers_us": layers, "step_us": step, "plant_tick_us": plant_tick,
        "plant_tick_reference_us": plant_reference, "floor_us": floor,
        "floor_ratio": ratio, "qp_errors": qp_errors, "step_pinocchio_us": own,
        "robot": {"name": model.spec.name, "nq": model.nq, "nv": model.nv,
                  "n_params": model.n_params, "n_robots": n},
    }


def robot_step(rc: Any, kinematic: Any, q: np.ndarray, v: np.ndarray, dt: float,
               task: Any) -> Callable[[], np.ndarray]:
    """One robot's layers below formation control called one by one, as a user calls them:
    the kinematics pass, eq. 18 (``SecondaryObjectives.compute``), the kinematic layer's
    ``compute`` (eq. 13 or the QP) and the compensation's ``compute`` (eq. 20, 25), on a fixed
    state and task (its Lambda unused). The call returns v_ref; its ``reset()`` resets the
    compensation and the kinematic layer (estimates, warm starts).
    """
    from mobman.control.kinematic.base import KinematicTask

    model, secondary, comp = rc.model, rc.secondary, rc.compensation
    h_d, h_d_dot = task.h_d, task.h_d_dot

    def step() -> np.ndarray:
        ks = model.kinematics(q)
        lam = secondary.compute(q, None)
        v_c = kinematic.compute(ks, q, v, KinematicTask(h_d, h_d_dot, lam), dt)
        return comp.compute(q, v, v_c)

    def reset() -> None:
        comp.reset()
        kinematic.reset()

    step.reset = reset  # type: ignore[attr-defined]
    return step


def step_pinocchio_calls(rc: Any, q: np.ndarray, tip_over: Any = None,
                         index: int = 0) -> dict[str, Callable[[], Any]]:
    """The Pinocchio calls one :meth:`mobman.TeamController.step` makes for the robot
    controller ``rc`` at ``q``, each as a no-argument call on the layers' own models, data and
    argument buffers (as they hold after the layers' last step): the kinematics pass's
    ``computeFrameJacobian`` (eq. 1), the compensation's ``computeJointTorqueRegressor`` with
    the step's two argument pairs of eq. 20 (``"computeJointTorqueRegressor"`` and, on the
    model without gravity, ``"computeJointTorqueRegressor_no_gravity"``) and, when its
    envelope holds gravity, the gravity regressor at rest (``"gravity_regressor"``: of the arm
    alone where that is exact, :func:`mobman.robots.dynamics.gravity_regressor`); with the
    team's ``tip_over`` envelope (:class:`mobman.control.tip_over.TipOverEnvelope`) and the
    robot's ``index`` in the team, the ``centerOfMass`` its bounds need when the robot is
    car-like. A compensation other than the built-in one adds only the Jacobian.
    """
    import pinocchio as pin

    model = rc.model
    m, d, frame, lwa = model.model, model.data, model.ee_frame_id, pin.LOCAL_WORLD_ALIGNED
    calls: dict[str, Callable[[], Any]] = {
        "computeFrameJacobian": lambda: pin.computeFrameJacobian(m, d, q, frame, lwa),
    }
    args = getattr(rc.compensation, "_regressor_args", None)
    if args is not None:
        (m1, d1, a1, b1), (m2, d2, a2, b2), gravity = args
        calls["computeJointTorqueRegressor"] = \
            lambda: pin.computeJointTorqueRegressor(m1, d1, q, a1, b1)
        calls["computeJointTorqueRegressor_no_gravity"] = \
            lambda: pin.computeJointTorqueRegressor(m2, d2, q, a2, b2)
        if gravity and rc.compensation._gravity_call is not None:
            mg, dg, qg, zg, zg2 = gravity
            calls["gravity_regressor"] = \
                lambda: pin.computeJointTorqueRegressor(mg, dg, qg, zg, zg2)
    if tip_over is not None and index in tip_over.robots:  # on the envelope's own buffers
        mc, dc, qc = tip_over.models[index].model, tip_over._data[index], tip_over._qbuf[index]
        calls["centerOfMass"] = lambda: pin.centerOfMass(mc, dc, qc)
    return calls


def step_pinocchio_call(rc: Any, q: np.ndarray, tip_over: Any = None,
                        index: int = 0) -> Callable[[], None]:
    """One no-argument call that makes every call of :func:`step_pinocchio_calls` in turn."""
    fs = tuple(step_pinocchio_calls(rc, q, tip_over, index).values())

    def call() -> None:
        for f in fs:
            f()

    return call


#: the end-effector target of :func:`robot_step_calls` without a task, from h [m]
TARGET_OFFSET = (0.02, -0.01, 0.01)


def robot_step_calls(
    rc: Any, q: np.ndarray, v: np.ndarray, dt: float, task: Any = None,
    kinematic: dict[str, Any] | None = None,
) -> dict[str, Callable[[], np.ndarray]]:
    """The per-robot step of ``mobman bench`` (:func:`robot_step`) of the robot controller
    ``rc`` (:class:`mobman.control.team.RobotController`) at ``(q, v)``, keyed by kinematic
    layer: ``kinematic`` (name -> controller), or by default the robot's own (by its name)
    and the QP on DAQP (``"qp-daqp"``, with the robot's gains) when DAQP is installed.
    ``task``: a :class:`mobman.control.kinematic.base.KinematicTask` (its Lambda unused);
    None: the end-effector held :data:`TARGET_OFFSET` away, at rest.
    """
    from mobman.control.kinematic import make_kinematic_controller
    from mobman.control.kinematic.base import KinematicTask

    if task is None:
        h = rc.model.kinematics(q).h
        task = KinematicTask(h + np.asarray(TARGET_OFFSET), np.zeros(3), np.zeros(rc.model.nv))
    if kinematic is None:
        kinematic = {rc.kinematic.name: rc.kinematic}
        if "daqp" in _qp_solvers() and rc.kinematic.name != "qp":
            kinematic["qp-daqp"] = make_kinematic_controller("qp", rc.model,
                                                             rc.kinematic.gains, solver="daqp")
    return {name: robot_step(rc, ctrl, q, v, dt, task) for name, ctrl in kinematic.items()}


def robot_layer_calls(rc: Any, q: np.ndarray, v: np.ndarray,
                      dt: float) -> dict[str, Callable[[], Any]]:
    """Each layer of :func:`robot_step` alone for the robot controller ``rc`` at ``(q, v)``,
    with the task of :func:`robot_step_calls` (the end-effector held :data:`TARGET_OFFSET`
    away): ``"kinematics"``, ``"secondary"`` (eq. 18), ``"kinematic"`` (the robot's eq. 13 or
    QP) and ``"compensation"`` (eq. 20, 25, on that layer's command; it adapts from call to
    call as in a run).
    """
    from mobman.control.kinematic.base import KinematicTask

    model, secondary, kin, comp = rc.model, rc.secondary, rc.kinematic, rc.compensation
    ks = model.kinematics(q)
    lam = secondary.compute(q, None).copy()
    task = KinematicTask(ks.h + np.asarray(TARGET_OFFSET), np.zeros(3), lam)
    v_c = kin.compute(ks, q, v, task, dt)
    return {
        "kinematics": lambda: model.kinematics(q),
        "secondary": lambda: secondary.compute(q, None),
        "kinematic": lambda: kin.compute(ks, q, v, task, dt),
        "compensation": lambda: comp.compute(q, v, v_c),
    }


#: the parts of :meth:`mobman.TeamController.step` that :func:`team_part_calls` calls alone
TEAM_PARTS = ("inputs", "kinematics", "observe", "planning", "governor", "formation",
              "above_robots", "kinematic", "safety_filter", "compensation", "envelope")


def team_part_calls(team: Any, t: float, q: list, v: list) -> dict[str, Callable[[], Any]]:
    """Each part of one :meth:`mobman.TeamController.step` of ``team`` alone, at the measured
    ``q``, ``v`` (per robot) of a step at ``t`` [s] that the team has just run, on the same
    buffers and in the same order as the step (:data:`TEAM_PARTS`): ``inputs`` (the checks
    of q and v, their copy into the team's rows, the finiteness check and the nearest
    team-mates, one kernel), ``kinematics`` (every robot's kinematics pass), ``observe`` (the
    team-mate and laser readings of the robots with avoidance: their clearances),
    ``planning`` (``plan.sample``), ``governor`` (``governor.update``), ``formation`` (eq.
    7), ``above_robots`` (the acquisition, the governor, planning and eq. 7 together, as
    the step calls them), ``kinematic`` (every robot's avoidance, eq. 18 and eq. 13 or QP),
    ``safety_filter`` (the tip-over bounds and the filter's team pass), ``compensation``
    (every robot's eq. 20/25) and ``envelope`` (the supervisor's checks). What a step runs
    besides these (the diagnostics, the command, the loops between them) is the step less
    their sum. The calls advance the layers' states as a step does.
    """
    from mobman.checks import own_method
    from mobman.control import team as tm
    from mobman.control.compensation import DynamicCompensation

    robots, n, dt = team.robots, team.n, team.control_dt
    env = team.envelope
    x = team._x
    clearance = team._observe(q, team._no_scans)
    plan, gov, cmd = team.formation_reference(t, dt, x, clearance, None, q)
    sigma = 1.0 if gov is None else gov.sigma
    x_d, x_d_dot = team._x_d_rows, team._x_d_dot_rows
    kss = team._kss
    v_c = [tm.kinematic_command(rc, kss[i], q[i], v[i], x_d[i], x_d_dot[i], sigma, dt)
           for i, rc in enumerate(robots)]

    def inputs() -> None:
        qs, vs = team._states(q, v)
        if team._flat_q is not None:
            tm._concat(qs, out=team._flat_q)
            tm._concat(vs, out=team._flat_v)
        else:
            for i in range(n):
                env.q_rows[i][:] = qs[i]
                env.v_rows[i][:] = vs[i]
        tm._check_rows(env.Q, env.V, team._sizes, team._poses, team._radii, team._mates,
                       team._avoids)

    def kinematics() -> None:
        for i, rc in enumerate(robots):
            kss[i] = rc.model._kinematics_into(q[i], team._h[i], team._J[i])

    def kinematic() -> list:
        return [tm.kinematic_command(rc, kss[i], q[i], v[i], x_d[i], x_d_dot[i], sigma, dt)
                for i, rc in enumerate(robots)]

    def safety_filter() -> Any:
        tip = team.tip_over
        if team.safety_filter is None:
            return tip.apply(q, v, v_c, dt)
        tip.update(q, v, dt)
        out, _ = team.safety_filter.filter_team(env.Q, env.V, env.VC, v_c, tip.braking, dt=dt,
                                                speed=tip.speed_range)
        return tip.apply(q, v, out, dt)

    def compensation() -> list:  # the built-in layer on the step's checked vectors, as there
        out = []
        for i, rc in enumerate(robots):
            comp = rc.compensation
            if type(comp) is DynamicCompensation and dt == comp.dt \
                    and own_method(comp, comp.compute, tm._DC_COMPUTE):
                out.append(comp._step(q[i], v[i], v_c[i], dt, comp._alpha,
                                      np.empty(v_c[i].shape[0])))
            else:
                out.append(comp.compute(q[i], v[i], v_c[i], dt))
        return out

    calls: dict[str, Callable[[], Any]] = {
        "inputs": inputs,
        "kinematics": kinematics,
        "observe": lambda: team._observe(q, team._no_scans),
        "planning": lambda: team.plan.sample(t),
        "governor": (lambda: None) if team.governor is None else
                    (lambda: team.governor.update(t, dt, clearance)),
        "formation": lambda: team.formation.compute(plan.r_d, plan.r_d_dot, x),
        "above_robots": lambda: team.formation_reference(t, dt, x, clearance, None, q),
        "kinematic": kinematic,
        "safety_filter": safety_filter,
        "compensation": compensation,
        "envelope": lambda: env.check_filled(t, dt, n, cmd.r_tilde),
    }
    return calls

def recorded_team(n: int = 3, steps: int = 500) -> tuple[Any, list, list, list]:
    """A team controller and the measured states of ``steps`` control periods of a closed-loop
    run (experiment 1 for n = 3, :func:`formation_scenario` otherwise): ``(team, t, q, v)``.

    Replayed from a :meth:`mobman.TeamController.reset` on, the controller sees exactly what it
    saw in the loop (its filters, adaptation and warm starts run as there).
    """
    from mobman.experiments.build import build_team

    duration = steps * 0.01
    sc = experiment1(duration) if n == 3 else formation_scenario(n, duration)
    _, res = run_closed_loop(sc)
    team = build_team(sc)
    k = len(res.t)
    qs = [[res.q[i][j].copy() for i in range(team.n)] for j in range(k)]
    vs = [[res.v[i][j].copy() for i in range(team.n)] for j in range(k)]
    return team, [float(x) for x in res.t], qs, vs


def replay(team: Any, ts: list, qs: list, vs: list) -> Any:
    """A no-argument call that runs the next recorded step of ``team`` (from the first again,
    after a reset, once the recording is used up).
    """
    state = [0]
    k_end = len(ts)

    def step() -> Any:
        k = state[0]
        if k == k_end:
            team.reset()
            k = 0
        state[0] = k + 1
        return team.step(ts[k], qs[k], vs[k])

    team.reset()
    return step


def team_step_timings(number: int, repeats: int, n: int = 3) -> dict[str, Any]:
    """A whole :meth:`mobman.TeamController.step` of n robots, per robot [us].

    The measured states are those of a closed-loop run (experiment 1 for n = 3), replayed in
    order from a reset (:func:`recorded_team`, :func:`replay`): every timed step is a step of
    the loop, never the envelope's controlled stop.
    """
    team, ts, qs, vs = recorded_team(n, max(100, min(number, 1000)))
    st = time_us(replay(team, ts, qs, vs), number, repeats)
    return map_timing(st, lambda val: val / team.n)


#: the parts of :data:`TEAM_PARTS` that a step runs one after the other (planning, the
#: governor and eq. 7 are inside ``above_robots``)
SEQUENCE_PARTS = tuple(p for p in TEAM_PARTS if p not in ("planning", "governor", "formation"))


def team_parts_timings(number: int, repeats: int, n: int = 3,
                       steps: int = 300) -> dict[str, Any]:
    """A team step against its parts, per team step of n robots [us]: what running many
    different pieces of code one after the other costs on top of each piece alone.

    ``step_us``: a whole :meth:`mobman.TeamController.step`, replayed from a closed-loop run
    of ``steps`` control periods (:func:`recorded_team`); then, at the state of its
    ``steps * 2 // 3``-th step, ``parts_alone_us``: each part of :data:`SEQUENCE_PARTS`
    (:func:`team_part_calls`) timed alone (``number`` calls in a row, as the floor is),
    ``parts_alone_sum_us`` their medians' sum, and ``parts_in_sequence_us``: the same parts
    called one after the other, as a step calls them, ``number`` times. The sequence pays
    what the parts alone do not: the instruction cache, the branch predictor and the data
    caches refilled by each part's code in turn. ``sequence_over_alone`` and
    ``step_over_sequence`` are the ratios of the medians.
    """
    team, ts, qs, vs = recorded_team(n, steps)
    step = time_us(replay(team, ts, qs, vs), number, repeats)
    team.reset()
    k = steps * 2 // 3
    for j in range(k):
        team.step(ts[j], qs[j], vs[j])
    calls = team_part_calls(team, ts[k - 1], qs[k - 1], vs[k - 1])
    fs = tuple(calls[name] for name in SEQUENCE_PARTS)

    def sequence() -> None:
        for f in fs:
            f()

    alone = {name: time_us(calls[name], number, repeats) for name in SEQUENCE_PARTS}
    total = sum(st["median"] for st in alone.values())
    seq = time_us(sequence, number, repeats)
    return {"n": team.n, "step_us": step, "parts_alone_us": alone,
            "parts_alone_sum_us": total, "parts_in_sequence_us": seq,
            "sequence_over_alone": seq["median"] / total,
            "step_over_sequence": step["median"] / seq["median"]}


def plant_batch_timings(ns: Sequence[int], ticks: int, repeats: int) -> dict[str, Any]:
    """Per-robot cost [us] of a plant tick, n plants stepped by
    :class:`mobman.world.plant.PlantBatch`.
    """
    from mobman.experiments.build import build_simulation
    from mobman.world.plant import PlantBatch

    out = {}
    for n in ns:
        sim = build_simulation(formation_scenario(n, 0.05))
        batch = PlantBatch(sim.plant.plants)
        rng = np.random.default_rng(0)
        v_refs = [rng.uniform(-0.2, 0.2, p.robot.nv) for p in sim.plant.plants]
        dt = sim.plant.plant_dt
        st = time_us(lambda b=batch, u=v_refs, h=dt: b.step(u, h, ticks), 1, repeats, 1)
        out[str(n)] = map_timing(st, lambda val, n=n: val / (n * ticks))
    return out
