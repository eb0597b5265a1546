"""The whole stack in closed loop (Fig. 1) and the simulation's bookkeeping."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mobman.experiments.runner import build_simulation, run_scenario


def test_short_closed_loop_run_of_the_whole_stack(exp1_scenario, tmp_path):
    """From a wrong initial formation the errors fall (eq. 39 bound) within a few seconds."""
    sc = exp1_scenario(duration=8.0)
    summary = run_scenario(sc, tmp_path, replay=False, plots=False)
    assert summary["completed"]
    ts = np.load(tmp_path / "timeseries.npz")
    rt = ts["r_tilde"]
    assert np.all(np.isfinite(rt))
    pos = [i for i, n in enumerate(ts["variable_names"]) if n not in ("psi", "beta")]
    e0 = np.abs(rt[0, pos]).max()
    e_end = np.abs(rt[-1, pos]).max()
    assert e0 > 0.1  # visibly wrong initial formation
    assert e_end < 0.03
    assert summary["formation_error"]["final"].keys() == set(ts["variable_names"])
    assert set(summary["velocity_error_rms"]) == {"R1", "R2", "R3"}
    saved = json.loads((tmp_path / "summary.json").read_text())
    for key in ("formation_error", "velocity_error_rms", "transient_s", "n_robots",
                "sim_time_s", "wall_time_s", "real_time_factor"):
        assert key in saved
    assert saved["n_robots"] == 3
    assert saved["sim_time_s"] == 8.0


def test_interrupted_run_returns_what_it_has(exp1_scenario):
    sim = build_simulation(exp1_scenario(duration=20.0))
    calls = {"n": 0}

    def stop():
        calls["n"] += 1
        return calls["n"] > 30

    res = sim.run(should_stop=stop)
    assert not res.completed
    assert "interrupted" in res.stop_reason
    assert 0 < len(res.t) < 2001
    assert np.all(np.isfinite(res.r_tilde))


def test_payload_changes_the_true_model_only(exp1_scenario):
    sim = build_simulation(exp1_scenario(duration=1.0, payload={"mass": 3.0, "attach_time": 0.5}))
    masses0 = [p.robot.summary()["mass_kg"] for p in sim.plant.plants]
    sim.run()
    masses1 = [p.robot.summary()["mass_kg"] for p in sim.plant.plants]
    np.testing.assert_allclose(np.subtract(masses1, masses0), 1.0)
    # the controllers' models are untouched
    for rs in sim.robots:
        assert rs.model.summary()["mass_kg"] == masses0[0]


def test_control_runs_at_its_rate_with_zero_order_hold(exp1_scenario):
    """The plants receive v_ref held constant over the substeps of one control period."""
    sim = build_simulation(exp1_scenario(duration=0.5))
    seen, ticks = [], []
    step, batch_step = sim.plant.step, sim.plant.batch.step

    def spy(v_refs, t, duration):
        seen.append((t, duration, [u.copy() for u in v_refs]))
        return step(v_refs, t, duration)

    def batch_spy(v_refs, dt, substeps, t0, disturbance):
        ticks.append((dt, substeps, t0))
        return batch_step(v_refs, dt, substeps, t0, disturbance)

    sim.plant.step = spy
    sim.plant.batch.step = batch_spy
    res = sim.run()
    np.testing.assert_allclose(np.diff(res.t), 0.01)
    # one plant call per control period, 10 ticks each, with that period's v_ref
    assert len(seen) == len(res.t) - 1 == len(ticks)
    for k, (t0, duration, refs) in enumerate(seen):
        assert duration == pytest.approx(0.01) and t0 == pytest.approx(res.t[k])
        assert ticks[k][1] == 10 and ticks[k][0] == pytest.approx(1e-3)
        for i in range(3):
            np.testing.assert_array_equal(refs[i], res.v_ref[i][k])


def test_laser_rays_are_recorded_for_the_replay(tmp_path):
    """With obstacles, each robot's beams that hit something are kept as world segments."""
    from conftest import EXAMPLES

    from mobman.experiments.scenario import load_scenario

    sc = load_scenario(EXAMPLES / "paper_experiment2.toml", ["duration=2.0"])
    res = build_simulation(sc).run()
    rays = res.info["laser_rays"]
    assert len(rays) == 4 and rays[0].shape == (len(res.t), 15, 2, 3)
    lengths = np.linalg.norm(rays[0][:, :, 1, :2] - rays[0][:, :, 0, :2], axis=-1)
    assert np.all(lengths <= sc.data["laser"]["max_range"] + 1e-9)
    assert lengths.max() > 0  # the team-mates are seen
    # the segments start at the robot's platform (laser at its centre)
    np.testing.assert_allclose(rays[0][:, 0, 0, :2], res.q[0][:, :2], atol=1e-12)
