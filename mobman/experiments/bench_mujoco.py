"""MuJoCo measures of ``mobman bench``: experiment 1 on the MuJoCo plant (one robot's share of
a 1 ms tick as the loop runs it, next to the bare ``mj_step`` of the same scene along the same
trajectory, and the real-time factor of the closed loop).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mobman.experiments.bench_runs import experiment1, run_closed_loop
from mobman.experiments.bench_timers import map_timing, summarize, time_us

__all__ = ["mujoco_timings"]


def mujoco_timings(number: int, repeats: int, duration: float | None) -> dict[str, Any] | None:
    """Experiment 1 on the MuJoCo plant (None when MuJoCo is not installed).

    Returns ``plant_tick_us`` (one robot's share of a 1 ms tick of the plant, servo references
    set, contacts scanned at every tick, health checks and measurement included),
    ``mj_step_us`` (one robot's share of a bare ``mj_step`` of the same scene), their ratio
    ``tick_over_mj_step``, ``rtf_experiment1`` and MuJoCo's ``version``. Both ticks replay the
    servo references of the first closed-loop run from its initial state, so they step along
    the loop's own trajectory (the bare one with the same ``ctrl``).
    """
    try:
        import mujoco
    except ImportError:  # pragma: no cover - a dependency
        return None
    from mobman.experiments.build import build_simulation

    sc = experiment1(duration, engine="mujoco")
    samples, recorded = [], None
    for _ in range(repeats):
        _, res = run_closed_loop(sc)
        samples.append(float(res.t[-1]) / res.wall_time_s)
        recorded = recorded or res
    sim = build_simulation(sc)
    plant = sim.plant
    dt = sim.control_dt
    ticks = int(round(dt / plant.plant_dt))
    n = plant.n_robots
    m = plant.model
    refs = [[np.array(recorded.v_ref[i][k]) for i in range(n)]
            for k in range(len(recorded.t) - 1)]
    ctrl = np.zeros((len(refs), m.nu))
    for k, row in enumerate(refs):
        ctrl[k, plant._act_index] = np.concatenate(row)
    start = mujoco.MjData(m)
    mujoco.mj_copyData(start, m, plant.data)
    bare = mujoco.MjData(m)  # the same scene from the same state, stepped by MuJoCo alone
    mujoco.mj_copyData(bare, m, start)
    at = {"plant": 0, "bare": 0}

    def plant_step() -> None:
        k = at["plant"]
        if k == len(refs):  # from the start again
            mujoco.mj_copyData(plant.data, m, start)
            k = 0
        at["plant"] = k + 1
        plant.step(refs[k], k * dt, dt)

    def bare_step() -> None:
        k = at["bare"]
        if k == len(refs):
            mujoco.mj_copyData(bare, m, start)
            k = 0
        at["bare"] = k + 1
        bare.ctrl[:] = ctrl[k]
        mujoco.mj_step(m, bare, ticks)

    calls = max(1, number // ticks)
    st = time_us(plant_step, calls, repeats)
    tick = map_timing(st, lambda val: val / (n * ticks))
    st = time_us(bare_step, calls, repeats)
    mj_step = map_timing(st, lambda val: val / (n * ticks))
    return {"plant_tick_us": tick, "mj_step_us": mj_step,
            "tick_over_mj_step": tick["median"] / mj_step["median"],
            "rtf_experiment1": summarize(samples), "version": mujoco.__version__}
