"""MuJoCo measures of ``mobman bench``: experiment 1 on the MuJoCo plant (one robot's share of
a 1 ms tick as the loop runs it, next to the bare ``mj_step`` of the same scene from the same
state, and the real-time factor of the closed loop).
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
    set, health checks and measurement included), ``mj_step_us`` (one robot's share of a bare
    ``mj_step`` of the same scene, from the same state), their ratio ``tick_over_mj_step``,
    ``rtf_experiment1`` and MuJoCo's ``version``.
    """
    try:
        import mujoco
    except ImportError:  # pragma: no cover - a dependency
        return None
    from mobman.experiments.build import build_simulation

    sc = experiment1(duration, engine="mujoco")
    sim = build_simulation(sc)
    plant = sim.plant
    refs = [np.zeros(m.nv) for m in plant.models]
    n = len(refs)
    ticks = int(round(sim.control_dt / plant.plant_dt))
    m = plant.model
    bare = mujoco.MjData(m)  # the same scene from the same state, stepped by MuJoCo alone
    mujoco.mj_copyData(bare, m, plant.data)
    calls = max(1, number // ticks)
    st = time_us(lambda: plant.step(refs, 0.0, sim.control_dt), calls, repeats)
    tick = map_timing(st, lambda val: val / (n * ticks))
    st = time_us(lambda: mujoco.mj_step(m, bare, ticks), calls, repeats)
    mj_step = map_timing(st, lambda val: val / (n * ticks))
    samples = []
    for _ in range(repeats):
        _, res = run_closed_loop(sc)
        samples.append(float(res.t[-1]) / res.wall_time_s)
    return {"plant_tick_us": tick, "mj_step_us": mj_step,
            "tick_over_mj_step": tick["median"] / mj_step["median"],
            "rtf_experiment1": summarize(samples), "version": mujoco.__version__}
