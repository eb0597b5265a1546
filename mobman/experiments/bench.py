"""``mobman bench``: how long each layer of Fig. 1 takes, per robot and control step.

Measured in one run (medians of repeated timings, warm-up runs not counted, spread as the
inter-quartile range and min/max):

- ``layers_us``: one robot's share of every layer per control step [us]: kinematics pass
  (eq. 1, 15), planning + formation (eq. 7, divided by n), secondary objectives (eq. 18),
  kinematic control (eq. 13 pinv, QP per installed solver), adaptive compensation (eq. 20, 25);
- ``step_us``: the full per-robot control step keyed by kinematic backend (``"pinv"``,
  ``"qp-osqp"``, ...), formation share included;
- ``team_step_us``: one robot's share of a whole :meth:`mobman.TeamController.step` of
  experiment 1 (planning, formation, avoidance, eq. 18, eq. 13, eq. 20/25, input checks) [us];
- ``peers``: with pink installed, ``peers["pink"]``: pink's ``solve_ik`` and mobman's QP step
  on the same robot and end-effector task, and their ``ratio``
  (:mod:`mobman.experiments.bench_peers`);
- ``mujoco``: experiment 1 on the MuJoCo plant: ``plant_tick_us`` (one robot's share of a
  1 ms ``mj_step``, as the loop runs it) and ``rtf_experiment1``;
- ``plant_tick_us``: one robot's share of a plant tick (1 kHz) as the loop runs it (experiment
  1's plants stepped together by :class:`mobman.world.plant.PlantBatch`) [us];
  ``plant_tick_reference_us``: the one-robot NumPy reference
  :meth:`mobman.world.plant.RobotPlant.step`;
- ``floor_us``: the bare Pinocchio calls these rely on (``computeFrameJacobian``, ``crba``,
  ``rnea``, two ``computeJointTorqueRegressor``), and ``floor_ratio``, mobman over the floor;
- ``rtf_experiment1``: real-time factor (simulated / wall time of the loop) of the paper's
  experiment 1 (``examples/paper_experiment1.toml``);
- ``scaling``: wall seconds per simulated second with n robots (keys are n as strings), and
  ``scaling_per_robot_us``: wall time per robot per simulated millisecond [us].

Every timing is ``{"median", "q1", "q3", "min", "max", "n"}``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

#: Robot counts of the scaling run (full mode; ``--quick`` uses the first two).
SCALING_N = (3, 10, 30, 100)
#: Persistent QP backends tried in order (those installed are timed).
QP_SOLVERS = ("osqp", "proxqp", "daqp")
#: The file ``mobman bench --out DIR`` writes in an existing folder DIR.
OUT_NAME = "bench.json"


# ---------------------------------------------------------------------------- statistics
def summarize(samples: Sequence[float]) -> dict[str, float]:
    """Median, quartiles, min, max and count of timing samples."""
    s = sorted(float(x) for x in samples)
    if not s:
        raise ValueError("no samples")
    if len(s) == 1:
        q1 = q3 = s[0]
    else:
        q1, _, q3 = statistics.quantiles(s, n=4, method="inclusive")
    return {"median": statistics.median(s), "q1": q1, "q3": q3, "min": s[0], "max": s[-1],
            "n": len(s)}


#: Clock of :func:`time_us`: wall time by default; ``--clock cpu`` (process time) is steadier
#: on a machine shared with other jobs.
CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}
_clock = CLOCKS["wall"]


def time_us(fn: Callable[[], Any], number: int, repeats: int, warmup: int = 1) -> dict:
    """Time ``fn`` [us per call]: ``repeats`` samples of ``number`` calls after warm-up."""
    perf = _clock
    for _ in range(warmup):
        for _ in range(number):
            fn()
    samples = []
    for _ in range(repeats):
        t0 = perf()
        for _ in range(number):
            fn()
        samples.append((perf() - t0) / number * 1e6)
    return summarize(samples)


# ---------------------------------------------------------------------------- machine
def machine_info() -> dict[str, Any]:
    """CPU model, core count, Python / NumPy / Numba / Pinocchio versions."""
    import numba
    import pinocchio as pin

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    info = {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "pinocchio": pin.__version__,
        "numba": numba.__version__,
        "platform": platform.platform(),
    }
    try:
        import scipy

        info["scipy"] = scipy.__version__
    except ImportError:  # pragma: no cover
        pass
    return info


# ---------------------------------------------------------------------------- scenarios
def examples_dir() -> Path:
    """The repository's ``examples`` directory (next to the package)."""
    import mobman

    return Path(mobman.__file__).resolve().parent.parent / "examples"


def experiment1(duration: float | None = None):
    """The validated scenario of the paper's experiment 1, optionally shortened."""
    from mobman.experiments.scenario import load_scenario

    overrides: list[str] = []
    if duration is not None:
        overrides = [f"duration={duration}", f"analysis.transient_s={duration / 4}"]
    return load_scenario(examples_dir() / "paper_experiment1.toml", overrides)


def formation_scenario(n: int, duration: float = 1.0, spacing: float = 1.2) -> Any:
    """A scenario of n paper robots on a zig-zag strip moving along a line.

    The end-effectors start on the desired strip of prisms (handedness from
    :func:`mobman.control.formation.strip_handedness`); the centroid moves at 0.1 m/s along x.
    """
    from mobman.control.formation import Formation, strip_handedness
    from mobman.control.planning import shape_names
    from mobman.experiments.scenario import Scenario
    from mobman.robots.catalog import load_robot

    robot = load_robot("paper")
    h0 = robot.kinematics(robot.neutral()).h  # end-effector offset at the home pose, yaw 0
    hand = strip_handedness(n)
    P = np.array([[spacing * k, 0.0 if k % 2 else spacing, h0[2]] for k in range(n)])
    r = Formation(n, hand).forward(P)
    robots = [
        {"model": "paper", "label": f"R{k + 1}",
         "initial": {"x": float(P[k, 0] - h0[0]), "y": float(P[k, 1] - h0[1]), "yaw": 0.0}}
        for k in range(n)
    ]
    names = shape_names(n)
    data = {
        "name": f"bench_{n}_robots",
        "duration": float(duration),
        "seed": 1,
        "robots": robots,
        "formation": {"handedness": list(hand)},
        "trajectory": {"kind": "line", "start": [float(r[0]), float(r[1])],
                       "velocity": [0.1, 0.0], "psi": float(r[2])},
        "shape": {name: float(r[3 + j]) for j, name in enumerate(names)},
        "analysis": {"transient_s": duration / 4},
    }
    return Scenario.from_dict(data, f"<bench n={n}>")


def _run_loop(sc: Any) -> tuple[float, float]:
    """Build and run a scenario; (simulated time [s], wall time of the loop [s])."""
    from mobman.experiments.runner import build_simulation

    sim = build_simulation(sc)
    res = sim.run()
    if not res.completed:
        raise RuntimeError(f"benchmark run of {sc.source} stopped: {res.stop_reason}")
    return sim.duration, res.wall_time_s


# ---------------------------------------------------------------------------- layers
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
    from mobman.experiments.runner import build_simulation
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
    layers["formation_per_robot"] = {
        k: (val / n if k != "n" else val) for k, val in layers["formation_total"].items()
    }
    for name, ctrl in kin.items():
        layers[name] = time_us(lambda c=ctrl: c.compute(ks, q, v, task, dt), number, repeats)
    layers["compensation"] = time_us(lambda: comp.compute(q, v, v_c), number, repeats)
    comp.reset()

    step: dict[str, Any] = {}
    share = layers["formation_per_robot"]["median"]
    for name, ctrl in kin.items():

        def robot_step(c=ctrl) -> Any:
            k = model.kinematics(q)
            lam = rs.secondary.compute(q, None)
            t = KinematicTask(task.h_d, task.h_d_dot, lam)
            vc = c.compute(k, q, v, t, dt)
            return comp.compute(q, v, vc)

        st = time_us(robot_step, number, repeats)
        step[name] = {k: (val + share if k != "n" else val) for k, val in st.items()}
        comp.reset()
        ctrl.reset()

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
    plant_tick = {k: (val / (n * ticks) if k != "n" else val) for k, val in st.items()}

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
    ratio = {name: st["median"] / floor["control_step"] for name, st in step.items()}
    ratio["plant_tick"] = plant_tick["median"] / floor["plant_tick"]
    return {
        "layers_us": layers, "step_us": step, "plant_tick_us": plant_tick,
        "plant_tick_reference_us": plant_reference, "floor_us": floor,
        "floor_ratio": ratio, "qp_errors": qp_errors,
        "robot": {"name": model.spec.name, "nq": model.nq, "nv": model.nv,
                  "n_params": model.n_params},
    }


def team_step_timings(number: int, repeats: int) -> dict[str, Any]:
    """A whole :meth:`mobman.TeamController.step` of experiment 1, per robot [us].

    The measured states are those of a 1 s closed-loop run of experiment 1, replayed in a
    cycle with the time advancing by one control period per call (the controller's filters,
    adaptation and warm starts run as in the loop).
    """
    from mobman.experiments.runner import build_team

    sc = experiment1(1.0)
    res = _closed_loop(sc)
    team = build_team(sc)
    qs = [[res.q[i][k].copy() for i in range(team.n)] for k in range(len(res.t))]
    vs = [[res.v[i][k].copy() for i in range(team.n)] for k in range(len(res.t))]
    state = {"k": 0, "t": 0.0}
    dt = team.control_dt

    def step() -> Any:
        k = state["k"]
        cmd = team.step(state["t"], qs[k], vs[k])
        state["k"] = (k + 1) % len(qs)
        state["t"] += dt
        return cmd

    st = time_us(step, number, repeats)
    return {k: (val / team.n if k != "n" else val) for k, val in st.items()}


def mujoco_timings(number: int, repeats: int, duration: float | None) -> dict[str, Any] | None:
    """Experiment 1 on the MuJoCo plant: one robot's share of a 1 ms step [us] and the
    real-time factor of the closed loop (None when MuJoCo is not installed).
    """
    try:
        import mujoco  # noqa: F401
    except ImportError:  # pragma: no cover - a dependency
        return None
    from mobman.experiments.runner import build_simulation

    sc = experiment1(duration)
    sc.data["plant"]["engine"] = "mujoco"
    sim = build_simulation(sc)
    plant = sim.plant
    refs = [np.zeros(m.nv) for m in plant.models]
    n = len(refs)
    ticks = int(round(sim.control_dt / plant.plant_dt))
    st = time_us(lambda: plant.step(refs, 0.0, sim.control_dt), max(1, number // ticks),
                 repeats)
    tick = {k: (val / (n * ticks) if k != "n" else val) for k, val in st.items()}
    samples = []
    for _ in range(repeats):
        res = build_simulation(sc).run()
        if not res.completed:
            raise RuntimeError(f"benchmark run on MuJoCo stopped: {res.stop_reason}")
        samples.append(float(res.t[-1]) / res.wall_time_s)
    import mujoco as mj

    return {"plant_tick_us": tick, "rtf_experiment1": summarize(samples),
            "version": mj.__version__}


def _closed_loop(sc: Any) -> Any:
    from mobman.experiments.runner import build_simulation

    res = build_simulation(sc).run()
    if not res.completed:
        raise RuntimeError(f"benchmark run of {sc.source} stopped: {res.stop_reason}")
    return res


def plant_batch_timings(ns: Sequence[int], ticks: int, repeats: int) -> dict[str, Any]:
    """Per-robot cost [us] of a plant tick, n plants stepped by
    :class:`mobman.world.plant.PlantBatch`.
    """
    from mobman.experiments.runner import build_simulation
    from mobman.world.plant import PlantBatch

    out = {}
    for n in ns:
        sim = build_simulation(formation_scenario(n, 0.05))
        batch = PlantBatch(sim.plant.plants)
        rng = np.random.default_rng(0)
        v_refs = [rng.uniform(-0.2, 0.2, p.robot.nv) for p in sim.plant.plants]
        dt = sim.plant.plant_dt
        st = time_us(lambda b=batch, u=v_refs, h=dt: b.step(u, h, ticks), 1, repeats, 1)
        out[str(n)] = {k: (val / (n * ticks) if k != "n" else val) for k, val in st.items()}
    return out


# ---------------------------------------------------------------------------- whole runs
def rtf_experiment1(repeats: int, duration: float | None = None, warmup: int = 1) -> dict:
    """Real-time factor of the paper's experiment 1 (median over repeated runs)."""
    sc = experiment1(duration)
    samples = []
    for k in range(warmup + repeats):
        sim_s, wall_s = _run_loop(sc)
        if k >= warmup:
            samples.append(sim_s / wall_s)
    return summarize(samples)


def scaling(ns: Sequence[int], duration: float, repeats: int) -> tuple[dict, dict]:
    """Wall seconds per simulated second with n robots, and per robot per ms [us]."""
    out, per_robot = {}, {}
    for n in ns:
        sc = formation_scenario(n, duration)
        samples = []
        _run_loop(formation_scenario(n, min(duration, 0.05)))  # warm-up
        for _ in range(repeats):
            sim_s, wall_s = _run_loop(sc)
            samples.append(wall_s / sim_s)
        out[str(n)] = summarize(samples)
        per_robot[str(n)] = {
            k: (val * 1e3 / n if k != "n" else val) for k, val in out[str(n)].items()
        }
    return out, per_robot


def run_benchmark(
    quick: bool = False, repeats: int = 5, number: int | None = None,
    scaling_n: Sequence[int] | None = None, log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Every measurement of the module docstring, as a JSON-serialisable dict."""
    if repeats < 1:
        raise ValueError("repeats must be >= 1")
    if number is not None and number < 1:
        raise ValueError("number must be >= 1 (or None for the default)")
    say = log or (lambda s: None)
    number = number or (100 if quick else 1000)
    ns = tuple(scaling_n or (SCALING_N[:2] if quick else SCALING_N))
    t0 = time.perf_counter()
    clock = next(k for k, v in CLOCKS.items() if v is _clock)
    result: dict[str, Any] = {"machine": machine_info(),
                              "settings": {"quick": quick, "repeats": repeats, "number": number,
                                           "scaling_n": list(ns), "clock": clock}}
    say("layers ...")
    result.update(layer_timings(number, repeats))
    say("team controller ...")
    result["team_step_us"] = team_step_timings(number, repeats)
    say("peers ...")
    from mobman.experiments.bench_peers import pink_peer

    peers = {}
    pink = pink_peer(max(1, number // 5), repeats)
    if pink is not None:
        peers["pink"] = pink
    result["peers"] = peers
    say("MuJoCo plant ...")
    mj = mujoco_timings(number, 1 if quick else repeats, 1.0 if quick else None)
    if mj is not None:
        result["mujoco"] = mj
    say("batched plants ...")
    result["plant_batch_tick_us"] = plant_batch_timings(ns, 10 if quick else 100, repeats)
    say("experiment 1 ...")
    result["rtf_experiment1"] = rtf_experiment1(
        1 if quick else repeats, 1.0 if quick else None, warmup=0 if quick else 1
    )
    result["settings"]["experiment1_duration_s"] = 1.0 if quick else 60.0
    say("scaling ...")
    sim_s = 0.1 if quick else 1.0
    result["scaling"], result["scaling_per_robot_us"] = scaling(
        ns, sim_s, 1 if quick else repeats
    )
    result["settings"]["scaling_sim_s"] = sim_s
    result["bench_wall_s"] = time.perf_counter() - t0
    return result


# ---------------------------------------------------------------------------- report
def _fmt(st: dict) -> str:
    return (f"{st['median']:9.2f}  [{st['q1']:8.2f}, {st['q3']:8.2f}]  "
            f"({st['min']:.2f}-{st['max']:.2f})")


def format_report(res: dict[str, Any]) -> str:
    """A plain-text table of :func:`run_benchmark`'s result."""
    m = res["machine"]
    lines = [
        f"machine: {m['cpu']}, {m['cores']} cores; python {m['python']}, numpy {m['numpy']}, "
        f"numba {m.get('numba', '?')}, pinocchio {m['pinocchio']}",
        f"robot: {res['robot']['name']} (nq={res['robot']['nq']}, nv={res['robot']['nv']})",
        "",
        f"{'per robot and control step [us]':40s} {'median':>9s}  {'[q1, q3]':>20s}  (min-max)",
    ]
    for name, st in res["layers_us"].items():
        lines.append(f"  layer {name:34s}{_fmt(st)}")
    for name, st in res["step_us"].items():
        lines.append(f"  full step, {name:29s}{_fmt(st)}")
    if "team_step_us" in res:
        lines.append(f"  TeamController.step (experiment 1) {'':5s}{_fmt(res['team_step_us'])}")
    lines.append(f"  plant tick (experiment 1, batched) {'':5s}{_fmt(res['plant_tick_us'])}")
    if "plant_tick_reference_us" in res:
        lines.append(f"  plant tick, RobotPlant (reference) {'':4s}"
                     f"{_fmt(res['plant_tick_reference_us'])}")
    for n, st in res.get("plant_batch_tick_us", {}).items():
        lines.append(f"  plant tick, PlantBatch of n = {n:10s}{_fmt(st)}")
    fl = res["floor_us"]
    lines += [
        "",
        "Pinocchio floor [us]: " + ", ".join(
            f"{k} {v['median']:.2f}" for k, v in fl.items() if isinstance(v, dict)
        ),
        f"  control step floor {fl['control_step']:.2f} us, plant tick floor "
        f"{fl['plant_tick']:.2f} us; mobman / floor: " + ", ".join(
            f"{k} {v:.1f}x" for k, v in res["floor_ratio"].items()
        ),
        "",
        f"experiment 1 ({res['settings']['experiment1_duration_s']:g} s simulated): real-time "
        f"factor {_fmt(res['rtf_experiment1'])}",
        f"scaling (wall s per simulated s, {res['settings']['scaling_sim_s']:g} s runs):",
    ]
    for n, st in res["scaling"].items():
        pr = res["scaling_per_robot_us"][n]["median"]
        lines.append(f"  n = {n:>4s}  {_fmt(st)}   {pr:.1f} us per robot per ms")
    mj = res.get("mujoco")
    if mj is not None:
        lines.append(
            f"MuJoCo {mj['version']} plant, experiment 1: {mj['plant_tick_us']['median']:.1f} us "
            f"per robot per 1 ms step; real-time factor {_fmt(mj['rtf_experiment1'])}"
        )
    pink = res.get("peers", {}).get("pink")
    if pink is not None:
        lines.append(
            f"peer: pink {pink['pink_version']} solve_ik on {pink['robot']} "
            f"{pink['pink_solve_ik_us']['median']:.1f} us vs mobman's QP step "
            f"{pink['mobman_qp_step_us']['median']:.1f} us: ratio {pink['ratio']:.1f}"
        )
    for solver, err in res.get("qp_errors", {}).items():
        lines.append(f"QP backend {solver} skipped: {err}")
    lines.append(f"(benchmark took {res['bench_wall_s']:.1f} s)")
    return "\n".join(lines)


def add_bench_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the flags of ``mobman bench`` to ``parser``."""
    parser.add_argument("--json", action="store_true", help="print the results as JSON only")
    parser.add_argument("--quick", action="store_true",
                        help="few calls, 1 s experiment 1, n = 3, 10 for 0.1 s (seconds)")
    parser.add_argument("--repeats", type=int, default=5, metavar="N",
                        help="timed repetitions of every measurement (median reported)")
    parser.add_argument("--number", type=int, default=None, metavar="K",
                        help="calls per timing sample, >= 1 (default 1000, quick 100)")
    parser.add_argument("--scaling", type=int, nargs="+", default=None, metavar="N",
                        help=f"robot counts of the scaling run (default {list(SCALING_N)})")
    parser.add_argument("--out", type=Path, default=None, metavar="PATH",
                        help=f"also write the JSON to this file, or to PATH/{OUT_NAME} when "
                             "PATH is an existing folder; checked before the benchmark runs "
                             "(a missing folder or an unwritable path: exit code 2)")
    parser.add_argument("--clock", choices=sorted(CLOCKS), default="wall",
                        help="timer of the per-call timings (cpu: process time, steadier on a "
                             "loaded machine); whole runs are always wall time")


def _out_file(out: str | os.PathLike) -> Path:
    """The file ``--out`` names (``out/bench.json`` for an existing folder), probed for writing.

    Nothing is left behind: an existing file is opened for appending (not modified), a new one
    is created and removed again.

    Raises:
        ValueError: the file cannot be written (its folder is missing, it is a folder, no
            permission, ...); the message names the path.

    """
    path = Path(out)
    if path.is_dir():
        path = path / OUT_NAME
    if path.is_dir():
        raise ValueError(f"{path} is a folder")
    parent = path.parent
    if not parent.exists():
        raise ValueError(f"cannot write {path}: the folder {parent} does not exist")
    if not parent.is_dir():
        raise ValueError(f"cannot write {path}: {parent} is not a folder")
    try:
        if path.exists():
            with open(path, "ab"):
                pass
        else:
            with open(path, "xb"):
                pass
            path.unlink()
    except OSError as exc:
        raise ValueError(f"cannot write {path}: {exc.strerror or exc}") from None
    return path


def bench_command(args: argparse.Namespace) -> int:
    """Run ``mobman bench``; prints a table (or JSON with ``--json``). Returns the exit code.

    Every argument (``--repeats``, ``--number``, ``--scaling``, ``--out``) is checked before
    the benchmark runs: a bad one is exit code 2 with a message on stderr.
    """
    if args.repeats < 1:
        print("mobman bench: --repeats must be >= 1", file=sys.stderr)
        return 2
    number = getattr(args, "number", None)
    if number is not None and number < 1:
        print(f"mobman bench: --number must be >= 1, got {number}", file=sys.stderr)
        return 2
    if args.scaling is not None and any(n < 3 for n in args.scaling):
        print("mobman bench: --scaling needs robot counts >= 3", file=sys.stderr)
        return 2
    out = getattr(args, "out", None)
    if out is not None:
        try:
            out = _out_file(out)
        except ValueError as exc:
            print(f"mobman bench: --out {str(args.out)!r}: {exc}", file=sys.stderr)
            return 2
    global _clock
    _clock = CLOCKS[getattr(args, "clock", "wall")]
    log = None if args.json else (lambda s: print(s, file=sys.stderr, flush=True))
    res = run_benchmark(args.quick, args.repeats, number, args.scaling, log)
    text = json.dumps(res, indent=2, allow_nan=False)
    written = True
    if out is not None:
        try:
            out.write_text(text + "\n", encoding="utf-8")
        except OSError as exc:  # the path was writable when checked: report, keep the results
            print(f"mobman bench: could not write {out}: {exc.strerror or exc}",
                  file=sys.stderr)
            written = False
    print(text if args.json else format_report(res))
    bad = [k for k, v in _numbers(res) if not (math.isfinite(v) and v > 0)]
    return 1 if bad or not written else 0


def _numbers(obj: Any, prefix: str = "") -> list[tuple[str, float]]:
    """Every timing number of a result (machine info and settings excluded)."""
    out = []
    if isinstance(obj, dict):
        for k, v in obj.items():
            if prefix == "" and k in ("machine", "settings", "robot", "qp_errors"):
                continue
            if prefix == "mujoco." and k == "version":
                continue
            if prefix.startswith("peers.") and prefix.count(".") == 2 and not (
                k.endswith("_us") or k.startswith("ratio")
            ):
                continue  # a peer's settings and notes, not timings
            out += _numbers(v, f"{prefix}{k}.")
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        out.append((prefix.rstrip("."), float(obj)))
    return out
