"""Run a scenario end to end (:func:`run_scenario`): build its closed loop, simulate, write the
run folder.

Outputs in ``out_dir``: ``timeseries.npz``, ``summary.json``, ``scene.json``, the paper's plots
(PNG) and ``replay.html`` (meshcat animation, self-contained). The closed loop comes from
:mod:`mobman.experiments.build` (every layer, then
:func:`mobman.experiments.validation.check_scenario_feasibility`), whose builders are
re-exported here.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mobman.boundary import as_mobman_error, boundary
from mobman.errors import InternalError, MobmanError
from mobman.experiments.build import (
    build_plan,
    build_plant,
    build_simulation,
    build_team,
    team_from_scenario,
)
from mobman.experiments.progress import Progress
from mobman.experiments.run_folder import RunFolder, scenario_toml
from mobman.experiments.scenario import Scenario
from mobman.files import write_new, write_new_with
from mobman.world.safety import safety_summary
from mobman.world.simulation import Results, Simulation

#: the folder inside the run folder a long run's recording streams to (removed at the end)
RECORDING_DIR = ".recording"

__all__ = ["build_plan", "build_plant", "build_simulation", "build_team", "run_scenario",
           "save_timeseries", "settling_time", "summarize", "task_outcome", "team_from_scenario",
           "versions"]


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


def task_outcome(sc: Scenario, res: Results, max_after_transient: dict[str, float],
                 trajectory_time_s: float | None, acquisition_s: float = 0.0) -> dict[str, Any]:
    """The summary's ``task`` block: did the run do its task?

    The task is done when the run went to its end, reached at least ``[task]
    min_trajectory_fraction`` of the planned trajectory (the safety governor slows and stops it:
    ``trajectory_time_s`` is the planning time reached) and its largest formation error after
    the transient is within ``[task] tolerance_m`` (positions) and ``tolerance_rad`` (angles).
    ``reason`` says, in words, why not (empty when done). After a move into the formation
    (``acquisition_s``), the trajectory has the rest of the run.
    """
    cfg = sc.config.task
    duration = sc.config.duration - acquisition_s
    end = float(res.t[-1]) if len(res.t) else 0.0
    reached = end if trajectory_time_s is None else float(trajectory_time_s)
    reached = max(reached - acquisition_s, 0.0)
    fraction = min(max(reached / duration, 0.0), 1.0) if duration > 0 else 0.0
    angles = _angle_names(list(max_after_transient))
    pos = [v for k, v in max_after_transient.items() if k not in angles]
    ang = [v for k, v in max_after_transient.items() if k in angles]
    worst_m = max(pos) if pos else None
    worst_rad = max(ang) if ang else None
    reasons = []
    if not res.completed:
        reasons.append("the run stopped early")
    if fraction < cfg.min_trajectory_fraction:
        reasons.append(f"reached {reached:.1f} s of the {duration:.1f} s trajectory "
                       f"({100 * fraction:.1f} %, task.min_trajectory_fraction = "
                       f"{100 * cfg.min_trajectory_fraction:.0f} %)")
    if not max_after_transient:
        reasons.append("no sample after the transient")
    else:
        if worst_m is not None and worst_m > cfg.tolerance_m:
            reasons.append(f"position error {worst_m:.3f} m after the transient, beyond "
                           f"task.tolerance_m = {cfg.tolerance_m} m")
        if worst_rad is not None and worst_rad > cfg.tolerance_rad:
            reasons.append(f"angle error {worst_rad:.3f} rad after the transient, beyond "
                           f"task.tolerance_rad = {cfg.tolerance_rad} rad")
    return {
        "completed": not reasons,
        "trajectory_fraction": fraction,
        "trajectory_time_s": reached,
        "max_error_after_transient": {"position_m": worst_m, "angle_rad": worst_rad},
        "tolerance": {"position_m": cfg.tolerance_m, "angle_rad": cfg.tolerance_rad,
                      "min_trajectory_fraction": cfg.min_trajectory_fraction},
        "reason": "; ".join(reasons),
    }


def summarize(sc: Scenario, sim: Simulation, res: Results) -> dict[str, Any]:
    """The ``summary.json`` dict of a run (the scenario's values as written in it)."""
    d = sc.data
    names = res.variable_names
    t = res.t
    transient = float(d["analysis"]["transient_s"])
    acquisition = float(res.info.get("acquisition_time_s") or 0.0)
    # the transient counts from the start of tracking (after a move into the formation)
    after = t >= acquisition + transient - 1e-12 if acquisition else t >= transient - 1e-12
    rt = res.r_tilde
    n_done = len(t)

    def per_var(values: np.ndarray) -> dict[str, float]:
        return {k: float(v) for k, v in zip(names, values, strict=True)}

    fe: dict[str, Any] = {
        "rms": per_var(np.sqrt(np.mean(rt**2, axis=0))) if n_done else {},
        "max_after_transient": per_var(np.max(np.abs(rt[after]), axis=0)) if after.any() else {},
        "rms_after_transient": per_var(np.sqrt(np.mean(rt[after] ** 2, axis=0)))
        if after.any() else {},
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
        "task": task_outcome(sc, res, mat, (res.info.get("governor") or {}).get(
            "trajectory_time_s"), acquisition),
        "acquisition_time_s": acquisition,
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
                                 contacts=res.info.get("contacts"),
                                 self_contacts=res.info.get("self_contacts")),
        "envelope": res.info.get("envelope"),
        "adaptation": res.info.get("adaptation", {}),
        "plant": d["plant"]["engine"],
        "plant_warnings": list(getattr(getattr(sim.plant, "scene", None), "warnings", [])),
        # what the checks before the run accepted within their margins
        "feasibility_warnings": list(getattr(sim, "feasibility_warnings", [])),
        "contacts": res.info.get("contacts", []),
        "internal_force_n": _internal_force_summary(res, after),
        "controller_time_per_step_us": res.info.get("layer_time_us", {}),
        "sim_time_s": sim_time,
        "wall_time_s": res.wall_time_s,
        "jit_compile_s": res.info.get("jit_compile_s", 0.0),
        "real_time_factor": sim_time / res.wall_time_s if res.wall_time_s > 0 else None,
        "rates_hz": dict(d["rates"]),
        **({"network": res.info["network"]} if "network" in res.info else {}),
    }


def _internal_force_summary(res: Results, after: np.ndarray) -> dict[str, float] | None:
    """``{max, rms}`` of the rigid object's internal force after the transient [N], or None."""
    f = res.internal_force[after] if len(res.t) else np.zeros(0)
    f = f[np.isfinite(f)]
    if f.size == 0:
        return None
    return {"max": float(f.max()), "rms": float(np.sqrt(np.mean(f**2)))}


def save_timeseries(path: Path, res: Results, sc: Scenario, compress: bool = True) -> None:
    """Write ``timeseries.npz`` (format documented in docs/cli.md, "Outputs of a run")."""
    arrays: dict[str, Any] = {
        "t": res.t, "r": res.r, "r_desired": res.r_desired, "r_tilde": res.r_tilde,
        "h": res.h, "h_desired": res.h_desired,
        "variable_names": np.array(res.variable_names), "robot_names": np.array(res.robot_names),
        "min_clearance": res.min_clearance,
        "transient_s": np.array(sc.get("analysis.transient_s")),
    }
    if np.isfinite(res.internal_force).any():
        arrays["internal_force"] = res.internal_force
    for i in range(len(res.q)):
        arrays[f"robot{i}_q"] = res.q[i]
        arrays[f"robot{i}_v"] = res.v[i]
        arrays[f"robot{i}_v_c"] = res.v_c[i]
        arrays[f"robot{i}_v_ref"] = res.v_ref[i]
        arrays[f"robot{i}_chi_hat"] = res.chi_hat[i]
    save = np.savez_compressed if compress else np.savez
    write_new_with(path, lambda f: save(f, **arrays))  # streamed: the arrays may be on disk


def _write_json(path: Path, data: Any) -> None:
    """Strict JSON (a non-finite number is written as null: JSON has no NaN or Infinity)."""
    write_new(path, json.dumps(finite_json(data), indent=2, default=_json_default,
                               allow_nan=False).encode("utf-8"))


def finite_json(data: Any) -> Any:
    """``data`` with every non-finite float (also inside lists and dicts) replaced by None."""
    if isinstance(data, float):
        return data if math.isfinite(data) else None
    if isinstance(data, np.floating):
        return float(data) if np.isfinite(data) else None
    if isinstance(data, dict):
        return {k: finite_json(v) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [finite_json(v) for v in data]
    if isinstance(data, np.ndarray):
        return finite_json(data.tolist())
    return data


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
    term = signal.getsignal(signal.SIGTERM)
    own_term = term in (signal.SIG_DFL, None, signal.default_int_handler)
    if own_term:  # SIGTERM as SIGINT (unless the caller, e.g. a sweep, handles it)
        signal.signal(signal.SIGTERM, state)
    try:
        yield state
    finally:
        signal.signal(signal.SIGINT, previous)
        if own_term:
            signal.signal(signal.SIGTERM, term)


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
        out_dir: the run folder (see :mod:`mobman.experiments.run_folder`: an earlier run
            there is replaced whole; another non-empty folder is refused unless ``force``).
            Nothing is created when the scenario is refused.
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
    if not isinstance(scenario, Scenario):
        raise MobmanError(f"run_scenario: expected a Scenario (mobman.experiments.scenario."
                          f"load_scenario(path)), got {type(scenario).__name__}")
    if not isinstance(out_dir, (str, os.PathLike)):
        raise MobmanError(f"run_scenario: out_dir must be a folder path, got {out_dir!r}")
    what = f"running {scenario.source} into {os.fspath(out_dir)!r}"
    with _terminate_as_interrupt():
        with boundary(what):
            folder = RunFolder(out_dir, force)  # checked and locked before anything is built
        for line in folder.notes:
            print(f"mobman: {line}", file=sys.stderr)
        try:
            return _run(scenario, folder, live=live, replay=replay, plots=plots,
                        progress=progress, live_options=live_options, overrides=overrides,
                        command=command)
        except KeyboardInterrupt:  # outside the loop (which keeps its results itself)
            folder.fail(KeyboardInterrupt("interrupted"))
            raise
        except Exception as exc:
            stage = folder.stage
            keep = stage is not None and (stage / "summary.json").exists()
            err = as_mobman_error(exc, what, stage if keep else None)
            folder.fail(err)
            if isinstance(err, InternalError) and keep and err.log_path is not None:
                final = folder.path / Path(err.log_path).name  # where the swap put it
                err = InternalError(str(err).replace(str(err.log_path), str(final)), final)
            if err is exc:
                raise
            raise err from exc
        finally:
            folder.release()


@contextlib.contextmanager
def _terminate_as_interrupt() -> Iterator[None]:
    """SIGTERM handled as SIGINT (a ``KeyboardInterrupt``) while a run writes its folder, so
    that ``kill`` keeps the results as Ctrl-C does (main thread only).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGTERM)
    if previous not in (signal.SIG_DFL, None):  # someone else handles it (e.g. a sweep)
        yield
        return
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _run(scenario: Scenario, folder: RunFolder, *, live: bool, replay: bool, plots: bool,
         progress: bool, live_options: dict[str, Any] | None, overrides: Sequence[str],
         command: Sequence[str] | None) -> dict[str, Any]:
    final = folder.path
    out = folder.open()  # the new run's own folder, swapped in at the end
    recording = out / RECORDING_DIR  # a long run's recording streams there
    sim = build_simulation(scenario, recording_dir=recording)
    for warning in getattr(sim, "feasibility_warnings", []):
        print(f"warning: {warning}", file=sys.stderr)
    if scenario.config.deployment.mode == "zenoh":  # every layer its own process
        from mobman.deployment.launcher import build_deployment

        sim = build_deployment(scenario, sim)
    folder.note("scenario.toml")
    write_new(out / "scenario.toml",
              scenario_toml(scenario.data, scenario.base_dir).encode("utf-8"))
    meta = {"overrides": list(overrides), "command": list(command) if command else None,
            "versions": versions(scenario.config.plant.engine)}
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

    bar = _Progress(scenario.config.duration, progress)
    folder.note("timeseries.npz", "summary.json")
    if sim.recording_dir is not None:
        folder.note(RECORDING_DIR)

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
        print(f"run stopped early: {res.stop_reason}; results so far are in {final}",
              file=sys.stderr)
    if interrupts.held:
        print(f"interrupted: the results are saved in {final}, the figures and the replay "
              "skipped", file=sys.stderr)
        plots = replay = False
    if plots and len(res.t) > 1:
        from mobman.viz.figures import plot_run

        summary["plots"] = [str(p.name) for p in plot_run(out, note=folder.note)]
    if replay and len(res.t) > 1:
        from mobman.viz.replay import write_replay

        folder.note("replay.html")
        write_replay(out / "replay.html", [rs.model for rs in sim.robots], res.t, res.q,
                     res.h, res.h_desired, scene["obstacles"],
                     lasers=res.info.get("laser_rays"),
                     collisions=summary["safety"]["collisions"])  # marked red while in contact
        summary["replay"] = "replay.html"
    _write_json(out / "summary.json", summary)
    spill = res.info.pop("recording", None)
    if spill is not None:  # timeseries.npz, the figures and the replay have what it held
        spill.close()
        with contextlib.suppress(OSError):
            recording.rmdir()
    folder.commit()
    return summary
