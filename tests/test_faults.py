"""Fault injection (issue 8): every fault of the ``[faults]``, ``[payload]`` and
``[disturbance]`` sections, in short closed-loop runs of experiment 1.

Each run starts on the desired formation (platforms placed so that the end-effectors sit at
``f^-1(r_d(0))``), so that the fault-free errors are small and the bounds below measure what
the fault costs. Runs: 4 s at 100 Hz control / 500 Hz plant through
``runner.run_scenario``; each test checks that the run completes (or, for the unresponsive
robot, stops with a reported breakdown), that nothing became NaN, and that the summary reports
the fault.
"""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest
from conftest import EXAMPLES, experiment1_dict

from mobman.control.formation import Formation
from mobman.experiments.runner import build_plan, run_scenario
from mobman.experiments.scenario import Scenario
from mobman.robots.catalog import load_robot

DURATION = 4.0
RATES = {"plant_hz": 500.0, "control_hz": 100.0}
#: max |r_tilde| after the transient (1 s) of the fault-free run is about 0.02 (m or rad)
BASELINE_BOUND = 0.05


def on_formation(d: dict) -> dict:
    """Place every platform so that its end-effector starts at f^-1(r_d(0)) (yaw 0)."""
    d = copy.deepcopy(d)
    sc = Scenario.from_dict(d, "faults", EXAMPLES)
    x = Formation(sc.n_robots, d["formation"]["handedness"]).inverse(
        build_plan(sc).sample(0.0).r_d).reshape(-1, 3)
    for i, rob in enumerate(d["robots"]):
        m = load_robot(rob["model"])
        q = m.neutral()
        q[:3] = 0.0
        q[m.nq_p :] = rob["arm_initial"]
        ee = m.ee_position(q)
        rob["initial"] = {"x": float(x[i, 0] - ee[0]), "y": float(x[i, 1] - ee[1]), "yaw": 0.0}
    return d


def scenario(start_on_formation: bool = True, **changes) -> Scenario:
    changes.setdefault("duration", DURATION)
    changes.setdefault("rates", RATES)
    changes.setdefault("analysis", {"transient_s": 1.0})
    d = experiment1_dict(**changes)
    if start_on_formation:
        d = on_formation(d)
    return Scenario.from_dict(d, "faults", EXAMPLES)


def run(tmp_path, sc: Scenario):
    s = run_scenario(sc, tmp_path, replay=False, plots=False)
    ts = np.load(tmp_path / "timeseries.npz")
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["completed"] == s["completed"]
    assert not s["faults"]["non_finite"]
    assert np.all(np.isfinite(ts["r_tilde"])) and np.all(np.isfinite(ts["h"]))
    for i in range(s["n_robots"]):
        for k in ("q", "v", "v_c", "v_ref", "chi_hat"):
            assert np.all(np.isfinite(ts[f"robot{i}_{k}"])), (i, k)
    return s, ts


def max_error(s) -> float:
    return max(s["formation_error"]["max_after_transient"].values())


@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    return run(tmp_path_factory.mktemp("baseline"), scenario())


def test_baseline_tracks(baseline):
    s, _ = baseline
    assert s["completed"] and s["stop_reason"] == ""
    assert max_error(s) < BASELINE_BOUND
    f = s["faults"]
    assert f["dropped_updates"] == 0 and f["saturated_commands"] == 0
    assert f["breakdown"] is None


def test_baseline_flags_no_robot(baseline):
    assert baseline[0]["faults"]["unresponsive_robots"] == []


def test_measurement_noise(tmp_path, baseline):
    s, ts = run(tmp_path, scenario(faults={"noise_q": 0.002, "noise_v": 0.01}))
    assert s["completed"]
    assert s["faults"]["configured"]["noise_q"] == 0.002
    assert s["faults"]["configured"]["noise_v"] == 0.01
    # 2 mm / 2 mrad of noise on q: errors stay within a few noise sigmas of the baseline
    assert max_error(s) < max_error(baseline[0]) + 0.03
    # the noise reaches the controller: the commands differ from the noise-free run
    assert not np.allclose(ts["robot0_v_c"], baseline[1]["robot0_v_c"])


def test_delayed_updates(tmp_path, baseline):
    s, _ = run(tmp_path, scenario(faults={"delay_steps": 3}))
    assert s["completed"]
    assert s["faults"]["delayed_steps"] == 3
    assert max_error(s) < max_error(baseline[0]) + 0.05


def test_dropped_updates(tmp_path, baseline):
    s, ts = run(tmp_path, scenario(faults={"drop_probability": 0.3}))
    assert s["completed"]
    n_updates = len(ts["t"]) - 1
    dropped = s["faults"]["dropped_updates"]
    # binomial(400, 0.3): mean 120, std 9.2 -> +/- 5 std
    assert abs(dropped - 0.3 * n_updates) < 5 * math.sqrt(n_updates * 0.3 * 0.7)
    assert max_error(s) < max_error(baseline[0]) + 0.05


def test_actuator_saturation(tmp_path):
    """Tight platform limits (0.4 m/s, 0.8 rad/s) and a wrong initial formation: the
    references saturate and the robots' velocities stay within the limits."""
    model = {"robot": "paper", "platform_velocity_limits": [0.4, 0.8]}
    d = experiment1_dict()
    robots = d["robots"]
    for rob in robots:
        rob["model"] = model
    sc = scenario(start_on_formation=False, robots=robots, faults={"saturation": True})
    s, ts = run(tmp_path, sc)
    assert s["completed"]
    # the controller's compensation clips the platforms' references itself (no windup); the
    # fault channel's actuator saturation clips whatever is left
    assert sum(s["safety"]["v_ref_saturated_steps"].values()) > 0
    lim = load_robot(model).velocity_limit
    for i in range(3):
        v = np.abs(ts[f"robot{i}_v"])
        assert np.all(v <= lim * 1.05 + 0.02), (i, v.max(axis=0), lim)
        assert np.all(np.abs(ts[f"robot{i}_v_ref"][:, :2]) <= lim[:2]), i


def test_payload_step(tmp_path):
    """6 kg (2 kg per end-effector) attached at t = 2 s: the heights sag (about 0.1 m), the
    adaptive layer recovers (about 0.04 m by t = 6 s), the fixed one does not (about 0.3 m)."""
    changes = {"duration": 6.0, "payload": {"mass": 6.0, "attach_time": 2.0}}
    s, ts = run(tmp_path / "adaptive", scenario(**changes))
    sf, tsf = run(tmp_path / "fixed", scenario(dynamics={"mode": "fixed"}, **changes))
    assert s["completed"] and sf["completed"]
    t = ts["t"]
    err = np.abs(ts["r_tilde"]).max(axis=1)
    err_f = np.abs(tsf["r_tilde"]).max(axis=1)
    before, hit, late = t < 2.0, (t >= 2.0) & (t < 3.0), t >= 5.0
    assert err[hit].max() > err[before & (t > 1.0)].max()  # the step is felt
    assert err[hit].max() < 0.2
    assert err[late].max() < 0.6 * err[hit].max()  # adaptation recovers
    assert err[late].max() < 0.5 * err_f[late].max()  # ... better than fixed estimates
    # the estimates move after the attach time
    chi = ts["robot0_chi_hat"]
    assert np.abs(chi[-1] - chi[np.searchsorted(t, 2.0)]).max() > 0


def test_bounded_disturbance(tmp_path, baseline):
    s, _ = run(tmp_path, scenario(disturbance={"amplitude": 0.05, "frequency": 0.5}))
    assert s["completed"]
    assert max_error(s) < max_error(baseline[0]) + 0.05


def test_unresponsive_robot_breakdown(tmp_path):
    """R2 stops responding at t = 1 s: the run stops with a reported formation breakdown."""
    sc = scenario(duration=6.0, faults={"unresponsive_robot": 1, "unresponsive_at": 1.0,
                                        "breakdown_position_m": 0.3})
    s, ts = run(tmp_path, sc)
    assert not s["completed"]
    assert "formation breakdown" in s["stop_reason"]
    br = s["faults"]["breakdown"]
    assert br is not None and 1.0 < br["t"] < 6.0
    assert "R2" in s["faults"]["unresponsive_robots"]
    # R2 does stop: its platform speed decays after t = 1 s
    t = ts["t"]
    assert np.abs(ts["robot1_v"][t > 1.5, 0]).max() < 0.02
    assert s["sim_time_s"] == pytest.approx(br["t"], abs=0.02)


def test_unresponsive_robot_continue(tmp_path):
    sc = scenario(duration=4.0, faults={"unresponsive_robot": 2, "unresponsive_at": 0.5,
                                        "breakdown_position_m": 0.3,
                                        "on_breakdown": "continue"})
    s, _ = run(tmp_path, sc)
    assert s["completed"]
    assert s["faults"]["breakdown"] is not None
    assert "R3" in s["faults"]["unresponsive_robots"]


def test_all_faults_at_once(tmp_path):
    faults = {"noise_q": 0.002, "noise_v": 0.01, "delay_steps": 2, "drop_probability": 0.2,
              "saturation": True}
    s, _ = run(tmp_path, scenario(faults=faults, payload={"mass": 4.0, "attach_time": 1.5},
                                  disturbance={"amplitude": 0.03}))
    assert s["completed"]
    assert max_error(s) < 0.15
    assert s["faults"]["dropped_updates"] > 0 and s["faults"]["delayed_steps"] == 2
