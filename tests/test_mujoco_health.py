"""MuJoCo's health is watched every step: a NaN / Inf / huge position, velocity,
acceleration or control (after which MuJoCo silently resets the state) stops the run with
the cause in stop_reason and plant_warnings; a full contact buffer is recorded, not fatal.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import EXAMPLES

from mobman import cli
from mobman.errors import SimulationError
from mobman.world.mujoco_plant import MujocoPlant

EXP1 = str(EXAMPLES / "paper_experiment1.toml")


def _plant() -> MujocoPlant:
    import mobman

    models = [mobman.load_robot("paper") for _ in range(3)]
    q0 = []
    for i, m in enumerate(models):
        q = np.zeros(m.nq)
        q[0] = 3.0 * i
        q0.append(q)
    return MujocoPlant(models, q0, 1e-3)


@pytest.mark.parametrize("what", ["qvel", "qacc"])
def test_a_fatal_warning_stops_with_its_cause(what):
    plant = _plant()
    zero = [np.zeros(m.nv) for m in plant.models]
    plant.step(zero, 0.0, 0.01)  # healthy
    assert not any(w.startswith("MuJoCo at") for w in plant.scene.warnings)
    if what == "qvel":
        plant.data.qvel[2] = 1e30
    else:  # an acceleration MuJoCo finds huge: a force no servo could give
        plant.data.qfrc_applied[:] = 1e30
    with pytest.raises(SimulationError, match="MuJoCo at t = 0.010-0.020 s: NaN, Inf or huge"):
        plant.step(zero, 0.01, 0.01)
    assert any("MuJoCo reset the state" in w for w in plant.scene.warnings)


def test_a_too_fast_servo_for_the_plant_rate_stops_the_run(tmp_path, capsys):
    out = tmp_path / "r"
    code = cli.main(["run", EXP1, "--out", str(out), "--quiet", "--no-plots", "--no-replay",
                     "--set", "plant.engine=mujoco", "--set", "duration=1",
                     "--set", "rates.plant_hz=200",
                     "--set", 'robots.0.model={robot = "paper", servo_bandwidth = '
                              '{platform = 1e4, arm = 1e4}}'])
    assert code == 3
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is False
    assert "MuJoCo" in summary["stop_reason"] and "huge value" in summary["stop_reason"]
    assert any("MuJoCo reset the state" in w for w in summary["plant_warnings"])
    assert summary["sim_time_s"] < 0.5


def test_a_healthy_run_has_no_engine_warnings(tmp_path):
    out = tmp_path / "r"
    assert cli.main(["run", EXP1, "--out", str(out), "--quiet", "--no-plots", "--no-replay",
                     "--set", "plant.engine=mujoco", "--set", "duration=0.5",
                     "--allow-incomplete"]) in (0, 4)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is True
    assert not any(w.startswith("MuJoCo at") for w in summary["plant_warnings"])
