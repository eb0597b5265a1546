"""The scenarios ``mobman bench`` runs, and its whole closed-loop runs: the real-time factor of
the paper's experiment 1 and the scaling with the number of robots (wall time of the loop).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mobman.experiments.bench_timers import map_timing, summarize

if TYPE_CHECKING:
    from mobman.experiments.scenario import Scenario
    from mobman.world.simulation import Results, Simulation

__all__ = ["examples_dir", "experiment1", "formation_scenario", "loop_parts", "rtf_experiment1",
           "run_closed_loop", "scaling"]


def examples_dir() -> Path:
    """The repository's ``examples`` directory (next to the package)."""
    import mobman

    return Path(mobman.__file__).resolve().parent.parent / "examples"


def experiment1(duration: float | None = None, engine: str = "pinocchio") -> Scenario:
    """The validated scenario of the paper's experiment 1, optionally shortened, simulated by
    ``engine`` (``[plant] engine``).
    """
    from mobman.experiments.scenario import load_scenario

    overrides: list[str] = []
    if duration is not None:
        overrides = [f"duration={duration}", f"analysis.transient_s={duration / 4}"]
    return load_scenario(examples_dir() / "paper_experiment1.toml", overrides,
                         {"plant.engine": engine})


def formation_scenario(n: int, duration: float = 1.0, spacing: float = 1.2) -> Scenario:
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


def run_closed_loop(sc: Scenario) -> tuple[Simulation, Results]:
    """Build and run a scenario's closed loop; the simulation and its results.

    Raises:
        RuntimeError: the run stopped before its end.

    """
    from mobman.experiments.build import build_simulation

    sim = build_simulation(sc)
    res = sim.run()
    if not res.completed:
        raise RuntimeError(f"benchmark run of {sc.source} stopped: {res.stop_reason}")
    return sim, res


def rtf_experiment1(repeats: int, duration: float | None = None, warmup: int = 1) -> dict:
    """Real-time factor of the paper's experiment 1 (median over repeated runs)."""
    sc = experiment1(duration)
    samples = []
    for k in range(warmup + repeats):
        sim, res = run_closed_loop(sc)
        if k >= warmup:
            samples.append(sim.duration / res.wall_time_s)
    return summarize(samples)


def scaling(ns: Sequence[int], duration: float, repeats: int) -> tuple[dict, dict]:
    """Wall seconds per simulated second with n robots, and per robot per ms [us]."""
    out, per_robot = {}, {}
    for n in ns:
        sc = formation_scenario(n, duration)
        samples = []
        run_closed_loop(formation_scenario(n, min(duration, 0.05)))  # warm-up
        for _ in range(repeats):
            sim, res = run_closed_loop(sc)
            samples.append(res.wall_time_s / sim.duration)
        out[str(n)] = summarize(samples)
        per_robot[str(n)] = map_timing(out[str(n)], lambda val, n=n: val * 1e3 / n)
    return out, per_robot


def loop_parts(sc: Scenario, repeats: int = 3) -> dict[str, float]:
    """A closed loop taken apart, in process time per robot per simulated ms [us].

    The scenario's loop is run, then its team steps are replayed alone on the recorded states
    (a fresh controller from a reset) and its plant steps alone with the recorded servo
    references (a fresh plant, the first step not counted: it loads the kernels); ``rest`` is
    the loop's time not in either (the loop's own Python, the recorder, the ground truth, and
    the two halves missing each other's caches). Minimum over ``repeats``.

    Returns ``loop``, ``team``, ``plant``, ``rest`` [us per robot per simulated ms] and
    ``rtf_cpu`` (simulated over process time of the loop).
    """
    import time

    from mobman.experiments.build import build_simulation, build_team

    cpu = time.process_time
    loop, team_s, plant_s = [], [], []
    for _ in range(repeats):
        sim = build_simulation(sc)
        n = sim.n
        t0 = cpu()
        res = sim.run()
        loop.append(cpu() - t0)
        if not res.completed:
            raise RuntimeError(f"benchmark run of {sc.source} stopped: {res.stop_reason}")
        K = len(res.t)
        qs = [[res.q[i][k].copy() for i in range(n)] for k in range(K)]
        vs = [[res.v[i][k].copy() for i in range(n)] for k in range(K)]
        team = build_team(sc)
        team.reset()
        t0 = cpu()
        for k in range(K):
            team.step(float(res.t[k]), qs[k], vs[k])
        team_s.append(cpu() - t0)
        plant = build_simulation(sc).plant
        refs = [[res.v_ref[i][k].copy() for i in range(n)] for k in range(K - 1)]
        dt = sim.control_dt
        plant.step(refs[0], 0.0, dt)
        t0 = cpu()
        for k in range(1, K - 1):
            plant.step(refs[k], k * dt, dt)
        plant_s.append((cpu() - t0) * (K - 1) / max(K - 2, 1))
    per = 1e6 / (sim.duration * 1e3 * n)
    out = {"loop": min(loop) * per, "team": min(team_s) * per, "plant": min(plant_s) * per}
    out["rest"] = out["loop"] - out["team"] - out["plant"]
    out["rtf_cpu"] = sim.duration / min(loop)
    return out
