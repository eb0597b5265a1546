"""Run a scenario end to end: build every layer, simulate, write the results.

Outputs in ``out_dir``: ``timeseries.npz``, ``summary.json``, ``scene.json``, the paper's plots
(PNG) and ``replay.html`` (meshcat animation, self-contained).
"""

from __future__ import annotations

import contextlib
import inspect
import io
import json
import math
import os
import signal
import sys
import threading
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from mobman.control.avoidance import ObstacleAvoidance, PlatformAvoidance
from mobman.control.compensation import CompensationGains, DynamicCompensation
from mobman.control.formation import Formation, FormationController
from mobman.control.kinematic import KinematicGains, make_kinematic_controller
from mobman.control.kinematic.secondary import SecondaryObjectives
from mobman.control.planning import (
    ConstantShape,
    FormationPlan,
    InterpolatedShape,
    make_trajectory,
    shape_names,
)
from mobman.control.team import RobotController, TeamController
from mobman.errors import ControlError, MobmanError, ScenarioError, SimulationError, SolverError
from mobman.experiments.progress import Progress
from mobman.experiments.run_folder import RunFolder, scenario_toml
from mobman.experiments.scenario import Scenario, apply_override_values, attribute, load_scenario
from mobman.experiments.validation import check_scenario_feasibility
from mobman.files import write_new
from mobman.robots.catalog import load_robot
from mobman.world.environment import Environment, obstacle_from_dict
from mobman.world.pinocchio_plant import Disturbance, PinocchioPlant
from mobman.world.plant import Plant
from mobman.world.safety import safety_summary
from mobman.world.sensing import LaserRangefinder
from mobman.world.simulation import Faults, Payload, Results, Simulation


def _robot_model(spec: Any, base_dir: Path, field: str):
    try:
        return load_robot(spec, base_dir=base_dir)
    except MobmanError as exc:
        raise ScenarioError(field, str(exc)) from exc


def build_plan(sc: Scenario) -> FormationPlan:
    """The planning layer from ``[trajectory]`` and ``[shape]``."""
    d = sc.data
    params = dict(d["trajectory"])
    kind = params.pop("kind")
    centroid = make_trajectory(kind, **params)
    n = sc.n_robots
    names = shape_names(n)
    shape = dict(d.get("shape", {}))
    times = shape.pop("times", None)
    unknown = set(shape) - set(names)
    if unknown:
        raise ScenarioError(
            "shape", f"unknown entries {sorted(unknown)} for {n} robots; valid: {names}"
        )
    missing = [k for k in names if k not in shape]
    if missing:
        raise ScenarioError("shape", f"missing entries {missing} for {n} robots")
    if any(isinstance(v, list) for v in shape.values()):
        if not times:
            raise ScenarioError("shape.times", "needed when a shape entry is a list")
        keys = [
            [shape[k][j] if isinstance(shape[k], list) else shape[k] for k in names]
            for j in range(len(times))
        ]
        sched = InterpolatedShape(np.asarray(times, float), np.asarray(keys, float))
    else:
        sched = ConstantShape.from_names(n, **{k: float(shape[k]) for k in names})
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
    d = sc.data
    n = sc.n_robots
    rng = np.random.default_rng(d["seed"])
    control_dt = 1.0 / d["rates"]["control_hz"]
    kin_defaults = d["kinematic"]
    dyn = d["dynamics"]
    env_d = d["environment"]
    obstacles = [
        obstacle_from_dict(o, f"environment.obstacles.{k}")
        for k, o in enumerate(env_d["obstacles"])
    ]
    environment = Environment(obstacles, arm_clearance_height=env_d["arm_clearance_height"])
    use_avoidance = bool(obstacles) and d["avoidance"]["enabled"]
    robots: list[RobotController] = []
    true_models, lasers = [], []
    for i, rob in enumerate(d["robots"]):
        f = f"robots.{i}"
        model = _robot_model(rob["model"], sc.base_dir, f + ".model")
        if "label" in rob:
            model.name = rob["label"]
        else:
            model.name = f"R{i + 1}-{model.name}"
        q0 = model.neutral()
        init = rob["initial"]
        q0[0], q0[1], q0[2] = init.get("x", 0.0), init.get("y", 0.0), init.get("yaw", 0.0)
        if "arm_initial" in rob:
            arm = np.asarray(rob["arm_initial"], float)
            if arm.shape != (model.n_arm,):
                raise ScenarioError(
                    f + ".arm_initial", f"{model.name} has {model.n_arm} arm joints: "
                    f"{model.arm_joint_names}"
                )
            q0[model.nq_p :] = arm
        lim = model.position_limited
        bad = lim & ((q0 < model.lower - 1e-9) | (q0 > model.upper + 1e-9))
        if np.any(bad):
            k = int(np.flatnonzero(bad)[0])
            name = model.model.names[k + 1]
            raise ScenarioError(
                f + ".arm_initial", f"joint {name} = {q0[k]:.4f} is outside its limits "
                f"[{model.lower[k]:.4f}, {model.upper[k]:.4f}]"
            )
        theta_d = np.asarray(rob.get("arm_desired", q0[model.nq_p :]), float)
        if theta_d.shape != (model.n_arm,):
            raise ScenarioError(f + ".arm_desired", f"needs {model.n_arm} values")
        kd = dict(kin_defaults)
        kd.update(rob.get("kinematic", {}))
        where = f"{f}.kinematic" if rob.get("kinematic") else "kinematic"
        gains = KinematicGains.create(
            model.nv, K=kd["K"], L_K=kd["L_K"], D=kd["D"], L_D=kd["L_D"], W=kd["W"],
            damping=kd["damping"], w_threshold=kd["w_threshold"], field_prefix=where,
        )
        options: dict[str, Any] = {}
        if kd["method"] == "qp":
            options = {"solver": kd["solver"], **dict(kd.get("qp", {}))}
            from mobman.control.kinematic.qp import QPController

            valid = set(inspect.signature(QPController).parameters) - {"robot", "gains"}
            unknown = set(options) - valid
            if unknown:
                raise ScenarioError(
                    f"{where}.qp", f"unknown options {sorted(unknown)}; valid: "
                    f"{', '.join(sorted(valid - {'solver'}))}"
                )
        try:
            kin = make_kinematic_controller(kd["method"], model, gains, **options)
        except ScenarioError as exc:  # the layer names its argument; the scenario, its field
            sub = "method" if exc.field == "method" else f"qp.{exc.field}"
            raise ScenarioError(f"{where}.{sub}", exc.problem) from exc
        except SolverError as exc:
            raise ScenarioError(f"{where}.solver", str(exc)) from exc
        with _fields({"theta_d": f"{f}.arm_desired", "objective": f"{where}.secondary"},
                     where):
            sec = SecondaryObjectives(model, theta_d, k_v=kd["k_v"], objective=kd["secondary"],
                                      k_w=kd["k_w"])
        chi0 = model.perturbed_parameters(dyn["parameter_error"], rng)
        cg = CompensationGains(
            K_v=dyn["K_v"], L_v=dyn["L_v"], adaptation_rate=dyn["adaptation_rate"],
            leakage=dyn["leakage"], floor=dyn["floor"], leak_to=dyn["leak_to"],
            vc_dot_filter=dyn["vc_dot_filter"],
        )
        with _fields({"dt": "rates.control_hz", "chi_hat0": "dynamics"}, "dynamics"):
            comp = DynamicCompensation(model, dyn["mode"], chi0, cg, control_dt)
        laser = avoidance = None
        if use_avoidance:
            ld = d["laser"]
            laser = LaserRangefinder(ld["fov"], ld["n_beams"], ld["max_range"], ld["noise_std"],
                                     mount_xy=ld["mount_xy"],
                                     seed=int(rng.integers(2**31)))
            a = d["avoidance"]
            repulsion = ObstacleAvoidance(a["k_u"], a["k_omega"], a["d_o"],
                                          tuple(a["impedance"]), control_dt)
            avoidance = PlatformAvoidance(model, repulsion)
        # the plant reads the true parameters (the model's own); the controller only chi_hat
        true_models.append(model)
        lasers.append(laser)
        robots.append(RobotController(model, kin, sec, comp, avoidance, q0))
    fd = d["formation"]
    try:
        formation = Formation(n, fd["handedness"])
    except (MobmanError, TypeError, ValueError) as exc:
        raise ScenarioError("formation.handedness", str(exc)) from exc
    try:
        fc = FormationController(formation, fd["k1"], fd["k2"], jacobian_at=fd["jacobian_at"])
    except (MobmanError, TypeError, ValueError) as exc:
        raise ScenarioError("formation", str(exc)) from exc
    plan = build_plan(sc)
    check_scenario_feasibility(sc, [rc.model for rc in robots], plan, formation)
    team = TeamController(plan, fc, robots, control_dt)
    return _Parts(team, true_models, lasers, environment)


def build_team(sc: Scenario) -> TeamController:
    """The controller of a validated scenario (planning, formation, every robot's layers)."""
    return _build(sc).team


def build_plant(sc: Scenario, parts: _Parts) -> Plant:
    """The simulated robots of ``[plant]`` for the controller ``parts`` were built with."""
    d = sc.data
    engine = d["plant"]["engine"]
    args = (parts.true_models, parts.team.initial_configurations(), 1.0 / d["rates"]["plant_hz"])
    disturbance = Disturbance(d["disturbance"]["amplitude"], d["disturbance"]["frequency"],
                              d["seed"])
    if engine == "mujoco":
        from mobman.world.mujoco_plant import MujocoPlant
        from mobman.world.mujoco_scene import RigidObject

        pay = d["payload"]
        rigid = (RigidObject(float(pay["mass"]), tuple(float(x) for x in pay["size"]))
                 if pay["model"] == "rigid" else None)
        try:
            return MujocoPlant(*args, environment=parts.environment, lasers=parts.lasers,
                               disturbance=disturbance, rigid_object=rigid)
        except SimulationError as exc:
            raise ScenarioError("plant.engine", str(exc)) from exc
    if engine != "pinocchio":  # pragma: no cover - validated in the scenario
        raise ScenarioError("plant.engine", f"unknown engine {engine!r}")
    return PinocchioPlant(*args, environment=parts.environment, lasers=parts.lasers,
                          disturbance=disturbance)


def build_simulation(sc: Scenario) -> Simulation:
    """The closed loop of a validated scenario: its controller, its plant, faults, payload."""
    d = sc.data
    parts = _build(sc)
    plant = build_plant(sc, parts)
    try:
        return Simulation(
            parts.team, plant, d["duration"],
            faults=Faults(**d["faults"], seed=d["seed"]),
            payload=Payload(d["payload"]["mass"], d["payload"]["attach_time"]),
            environment=parts.environment,
        )
    except SimulationError as exc:
        if "recording" in str(exc):
            raise attribute(ScenarioError("duration", str(exc)), sc.source,
                            sc.overrides) from None
        raise


# ---------------------------------------------------------------------------- results
def _angle_names(names: list[str]) -> set[str]:
    return {n for n in names if n == "psi" or n.startswith("beta")}


def settling_time(res: Results, pos_tol: float, ang_tol: float) -> float | None:
    """First time after which every formation error stays within tolerance (None: never)."""
    angles = _angle_names(res.variable_names)
    tol = np.array([ang_tol if n in angles else pos_tol for n in res.variable_names])
    ok = np.all(np.abs(res.r_tilde) <= tol, axis=1)
    if len(ok) == 0 or not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return 0.0 if len(bad) == 0 else float(res.t[min(bad[-1] + 1, len(res.t) - 1)])


def summarize(sc: Scenario, sim: Simulation, res: Results) -> dict[str, Any]:
    """The ``summary.json`` dict of a run."""
    d = sc.data
    names = res.variable_names
    t = res.t
    transient = float(d["analysis"]["transient_s"])
    after = t >= transient - 1e-12
    rt = res.r_tilde
    n_done = len(t)

    def per_var(values: np.ndarray) -> dict[str, float]:
        return {k: float(v) for k, v in zip(names, values, strict=True)}

    fe: dict[str, Any] = {
        "rms": per_var(np.sqrt(np.mean(rt**2, axis=0))) if n_done else {},
        "max_after_transient": per_var(np.max(np.abs(rt[after]), axis=0)) if after.any() else {},
        "final": per_var(rt[-1]) if n_done else {},
    }
    formation = sim.formation.formation
    prisms = []
    for j, sl in enumerate(formation.prism_slices):
        sub = [names[i] for i in range(sl.start, sl.stop)]
        prisms.append({
            "prism": j,
            "robots": [0, 1, 2] if j == 0 else [j, j + 1, j + 2],
            "rms": {k: fe["rms"][k] for k in sub} if n_done else {},
            "max_after_transient": {k: fe["max_after_transient"][k] for k in sub}
            if after.any() else {},
        })
    vel = {}
    joint_violations = {}
    for i, rs in enumerate(sim.robots):
        m = rs.model
        e = res.v_c[i] - res.v[i]
        vel[m.name] = float(np.sqrt(np.mean(np.sum(e**2, axis=1)))) if n_done else float("nan")
        q = res.q[i]
        lim = m.position_limited
        over = np.maximum(q - m.upper, 0.0) + np.maximum(m.lower - q, 0.0)
        joint_violations[m.name] = float(np.max(over[:, lim])) if n_done and lim.any() else 0.0
    sim_time = float(t[-1]) if n_done else 0.0
    clear = res.min_clearance[np.isfinite(res.min_clearance)]
    pos_tol = d["analysis"]["position_tolerance"]
    ang_tol = d["analysis"]["angle_tolerance"]
    angles = _angle_names(names)
    mat = fe["max_after_transient"]
    within = bool(mat) and all(
        v <= (ang_tol if k in angles else pos_tol) for k, v in mat.items()
    )
    return {
        "scenario": d.get("name", Path(sc.source).stem),
        "source": sc.source,
        "completed": res.completed,
        "stop_reason": res.stop_reason,
        "n_robots": sim.n,
        "robots": [rs.model.name for rs in sim.robots],
        "kinematic_methods": [rs.kinematic.name for rs in sim.robots],
        "dynamics_mode": d["dynamics"]["mode"],
        "parameter_error": d["dynamics"]["parameter_error"],
        "seed": d["seed"],
        "formation_error": fe,
        "prisms": prisms,
        "velocity_error_rms": vel,
        "transient_s": transient,
        "settling_time_s": settling_time(res, pos_tol, ang_tol),
        "within_tolerance_after_transient": within,
        "joint_limit_violation_max": joint_violations,
        "min_clearance_m": float(clear.min()) if clear.size else None,
        "kinematic_fallbacks": res.info.get("kinematic_fallbacks", {}),
        "faults": {
            "configured": {k: v for k, v in d["faults"].items()},
            **res.info.get("faults", {}),
            "breakdown": res.info.get("breakdown"),
            "unresponsive_robots": res.info.get("unresponsive", []),
            "non_finite": bool(n_done and not np.all(np.isfinite(res.r_tilde))),
            "payload": {"mass_kg": d["payload"]["mass"],
                        "attach_time_s": d["payload"]["attach_time"],
                        "attached": bool(sim.payload_attached)},
            "disturbance": dict(d["disturbance"]),
        },
        "safety": safety_summary(res, sim.team.models, sim.environment,
                                 contacts=res.info.get("contacts")),
        "plant": d["plant"]["engine"],
        "plant_warnings": list(getattr(getattr(sim.plant, "scene", None), "warnings", [])),
        "contacts": res.info.get("contacts", []),
        "internal_force_n": _internal_force_summary(res, after),
        "controller_time_per_step_us": res.info.get("layer_time_us", {}),
        "sim_time_s": sim_time,
        "wall_time_s": res.wall_time_s,
        "jit_compile_s": res.info.get("jit_compile_s", 0.0),
        "real_time_factor": sim_time / res.wall_time_s if res.wall_time_s > 0 else None,
        "rates_hz": dict(d["rates"]),
    }


def _internal_force_summary(res: Results, after: np.ndarray) -> dict[str, float] | None:
    """``{max, rms}`` of the rigid object's internal force after the transient [N], or None."""
    f = res.internal_force[after] if len(res.t) else np.zeros(0)
    f = f[np.isfinite(f)]
    if f.size == 0:
        return None
    return {"max": float(f.max()), "rms": float(np.sqrt(np.mean(f**2)))}


def save_timeseries(path: Path, res: Results, sc: Scenario, compress: bool = True) -> None:
    """Write ``timeseries.npz`` (format documented in the README)."""
    arrays: dict[str, Any] = {
        "t": res.t, "r": res.r, "r_desired": res.r_desired, "r_tilde": res.r_tilde,
        "h": res.h, "h_desired": res.h_desired,
        "variable_names": np.array(res.variable_names), "robot_names": np.array(res.robot_names),
        "min_clearance": res.min_clearance,
        "transient_s": np.array(sc.data["analysis"]["transient_s"]),
    }
    if np.isfinite(res.internal_force).any():
        arrays["internal_force"] = res.internal_force
    for i in range(len(res.q)):
        arrays[f"robot{i}_q"] = res.q[i]
        arrays[f"robot{i}_v"] = res.v[i]
        arrays[f"robot{i}_v_c"] = res.v_c[i]
        arrays[f"robot{i}_v_ref"] = res.v_ref[i]
        arrays[f"robot{i}_chi_hat"] = res.chi_hat[i]
    buf = io.BytesIO()
    (np.savez_compressed if compress else np.savez)(buf, **arrays)
    write_new(path, buf.getvalue())


def _write_json(path: Path, data: Any) -> None:
    write_new(path, json.dumps(data, indent=2, default=_json_default).encode("utf-8"))


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return str(o)


class _InterruptOnce:
    """SIGINT while the loop runs stops it (``KeyboardInterrupt``); once :meth:`hold` is called
    (the loop has returned) further SIGINTs are only counted, so that a second Ctrl-C cannot
    skip the save of the results. Only in the main thread (signals are delivered there).
    """

    def __init__(self) -> None:
        self.holding = False
        self.held = 0

    def __call__(self, signum: int, frame: Any) -> None:
        if self.holding:
            self.held += 1
            return
        self.holding = True  # a second Ctrl-C while the loop unwinds is held too
        raise KeyboardInterrupt

    def hold(self) -> None:
        self.holding = True


@contextlib.contextmanager
def _interrupt_once() -> Iterator[_InterruptOnce]:
    state = _InterruptOnce()
    if threading.current_thread() is not threading.main_thread():
        yield state
        return
    previous = signal.signal(signal.SIGINT, state)
    try:
        yield state
    finally:
        signal.signal(signal.SIGINT, previous)


class _Progress:
    """The run's progress (:class:`mobman.experiments.progress.Progress`), fed the simulated time
    [s].
    """

    def __init__(self, total: float, enabled: bool) -> None:
        self.total = total
        self.bar = Progress(enabled, "mobman run")

    def __call__(self, t: float) -> None:
        frac = t / self.total if self.total > 0 else 1.0
        self.bar.show(frac, f"t={t:7.2f} s  wall={self.bar.elapsed():6.1f} s")

    def close(self) -> None:
        self.bar.close()


def versions(plant: str = "pinocchio") -> dict[str, str]:
    """The versions a run's numbers depend on: mobman, Python, NumPy, Pinocchio, Numba, the QP
    solvers, MuJoCo when it is the plant.
    """
    import platform
    from importlib import metadata

    import numba
    import pinocchio as pin

    from mobman import __version__

    out = {"mobman": __version__, "python": platform.python_version(),
           "numpy": np.__version__, "pinocchio": pin.__version__, "numba": numba.__version__}
    for dist in ("qpsolvers", "osqp", "proxsuite", "daqp", "scipy"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            pass
    if plant == "mujoco":
        import mujoco

        out["mujoco"] = mujoco.__version__
    return out


def run_scenario(
    scenario: Scenario, out_dir: str | os.PathLike, *, live: bool = False,
    replay: bool = True, plots: bool = True, progress: bool = False,
    live_options: dict[str, Any] | None = None, force: bool = False,
    overrides: Sequence[str] = (), command: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Run one experiment and write its outputs; returns the summary dict.

    Args:
        scenario: a validated :class:`mobman.experiments.scenario.Scenario`
        (``load_scenario(path)``).
        out_dir: the run folder (see :mod:`mobman.experiments.run_folder`: an earlier run there is
        replaced
            whole; another non-empty folder is refused unless ``force``). Nothing is created
            when the scenario is refused.
        live: stream the run to a meshcat viewer.
        live_options: the viewer's speed, open_browser, host, allow_remote.
        replay: write ``replay.html``.
        plots: write the figures.
        progress: show progress (a bar on a terminal, a line every ~10 % otherwise).
        force: write into a non-empty folder that is not a mobman run.
        overrides: the ``--set`` items the scenario was loaded with (recorded in the summary).
        command: the command line (recorded in the summary).

    Returns:
        The ``summary.json`` dict.

    """
    folder = RunFolder(out_dir, force)  # checked before anything is built or written
    sim = build_simulation(scenario)
    out = folder.open()
    write_new(out / "scenario.toml",
              scenario_toml(scenario.data, scenario.base_dir).encode("utf-8"))
    folder.note("scenario.toml")
    meta = {"overrides": list(overrides), "command": list(command) if command else None,
            "versions": versions(scenario.data["plant"]["engine"])}
    scene = {
        "obstacles": [o.to_dict() for o in sim.environment.obstacles]
        if sim.environment is not None else [],
        "robots": [rs.model.summary() for rs in sim.robots],
    }
    folder.note("scene.json")
    _write_json(out / "scene.json", scene)
    if hasattr(sim.plant, "write_scene"):  # what MuJoCo simulated, for its own viewer
        folder.note("scene.xml", "meshes")
        sim.plant.write_scene(out)
    viewer = None
    on_frame = None
    if live:
        from mobman.viz.live import LiveViewer

        viewer = LiveViewer([rs.model for rs in sim.robots], scene["obstacles"],
                            **(live_options or {}))
        print(f"meshcat viewer: {viewer.url}", flush=True)

        def on_frame(t, qs, h, hd):
            viewer.update(t, qs, h, hd)

    bar = _Progress(scenario.data["duration"], progress)
    folder.note("timeseries.npz", "summary.json")

    def checkpoint(partial: Results) -> None:
        save_timeseries(out / "timeseries.npz", partial, scenario, compress=False)
        part = summarize(scenario, sim, partial)
        part["completed"] = False
        part["stop_reason"] = f"in progress (checkpoint at t = {partial.t[-1]:.2f} s)"
        _write_json(out / "summary.json", {**part, **meta})

    with _interrupt_once() as interrupts:
        try:
            res = sim.run(progress=bar, on_frame=on_frame, on_checkpoint=checkpoint)
        finally:
            interrupts.hold()  # from here on a Ctrl-C is noted, the results are saved first
            bar.close()
            if viewer is not None:
                viewer.close()
        save_timeseries(out / "timeseries.npz", res, scenario)
        summary = {**summarize(scenario, sim, res), **meta}
        _write_json(out / "summary.json", summary)
    if not res.completed:
        print(f"run stopped early: {res.stop_reason}; results so far are in {out}",
              file=sys.stderr)
    if interrupts.held:
        print(f"interrupted: the results are saved in {out}, the figures and the replay "
              "skipped", file=sys.stderr)
        plots = replay = False
    if plots and len(res.t) > 1:
        from mobman.viz.figures import plot_run

        folder.note("*.png")  # before writing: a crash while plotting leaves only mobman's
        summary["plots"] = [str(p.name) for p in plot_run(out)]
    if replay and len(res.t) > 1:
        from mobman.viz.replay import write_replay

        folder.note("replay.html")
        write_replay(out / "replay.html", [rs.model for rs in sim.robots], res.t, res.q,
                     res.h, res.h_desired, scene["obstacles"],
                     lasers=res.info.get("laser_rays"))
        summary["replay"] = "replay.html"
    _write_json(out / "summary.json", summary)
    folder.close()
    return summary


def team_from_scenario(source: str | os.PathLike | Scenario,
                       overrides: Mapping[str, Any] | None = None) -> TeamController:
    """The team controller a scenario (a path or a :class:`mobman.experiments.scenario.Scenario`)
    describes; see
    :meth:`mobman.TeamController.from_scenario`.
    """
    if isinstance(source, Scenario):
        sc = source
        if overrides:
            data = apply_override_values(sc.data, overrides)
            sc = Scenario.from_dict(data, sc.source, sc.base_dir)
    elif isinstance(source, (str, os.PathLike)):
        sc = load_scenario(source, values=overrides or {})
    else:
        raise ControlError(f"source: expected a scenario path or a Scenario, got "
                           f"{type(source).__name__}")
    return build_team(sc)
