"""Experiment 2 (four robots, chained prisms, platform obstacle avoidance) and n = 10 robots."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from mobman.experiments.runner import build_simulation, summarize
from mobman.experiments.scenario import Scenario, read_toml

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def _scenario(name: str, **changes) -> Scenario:
    d = copy.deepcopy(read_toml(EXAMPLES / f"{name}.toml"))
    for key, value in changes.items():
        if isinstance(value, dict):
            d[key].update(value)
        else:
            d[key] = value
    return Scenario.from_dict(d, f"{name}-test", EXAMPLES)


@pytest.fixture(scope="module")
def short_experiment2():
    """Experiment 2 cut to 17 s with one obstacle on R1's and R3's platform paths."""
    sc = _scenario(
        "paper_experiment2",
        duration=17.0,
        rates={"plant_hz": 500.0},
        environment={"obstacles": [
            {"kind": "cylinder", "center": [2.6, -0.30], "radius": 0.15, "height": 0.2},
        ]},
    )
    sim = build_simulation(sc)
    res = sim.run()
    return sc, sim, res


def test_short_experiment2_platforms_never_touch_anything(short_experiment2):
    """min clearance (obstacles and other platforms) stays positive, and the platforms did
    have to avoid: without eq. 16-17, R1's path runs through the obstacle."""
    sc, sim, res = short_experiment2
    assert res.completed, res.stop_reason
    summary = summarize(sc, sim, res)
    assert summary["min_clearance_m"] > 0.05
    obstacle = np.array([2.6, -0.30])
    d_o = sc.data["avoidance"]["d_o"]
    d_r1 = np.linalg.norm(res.q[0][:, :2] - obstacle, axis=1) - 0.15
    assert d_r1.min() < d_o  # R1 entered the avoidance zone
    # R1 swerved to the left (its nominal path is y = 0, which would hit the obstacle)
    assert res.q[0][:, 1].max() > 0.15


def test_short_experiment2_errors_bounded_while_avoiding(short_experiment2):
    """Formation errors stay small during avoidance (the avoidance acts in N(J))."""
    sc, sim, res = short_experiment2
    obstacle = np.array([2.6, -0.30])
    d_o = sc.data["avoidance"]["d_o"]
    d = np.stack([np.linalg.norm(q[:, :2] - obstacle, axis=1) - 0.15 for q in res.q], axis=1)
    avoiding = (d < d_o).any(axis=1)
    assert avoiding.sum() > 100
    err = np.abs(res.r_tilde[avoiding])
    angles = np.asarray(sim.formation.formation.angle_mask, dtype=bool)
    assert err[:, ~angles].max() < 0.03  # [m]
    assert err[:, angles].max() < 0.03  # [rad]


@pytest.fixture(scope="module")
def ten_robots():
    sc = _scenario("ten_robots", duration=5.0, rates={"plant_hz": 500.0})
    sim = build_simulation(sc)
    res = sim.run()
    return sc, sim, res


def test_ten_robot_chain_converges(ten_robots):
    """Ten heterogeneous robots, 8 chained prisms: the errors shrink (prisms that start almost
    right may take a few cm from the transients of the robots before them in the chain)."""
    sc, sim, res = ten_robots
    assert res.completed, res.stop_reason
    assert sim.n == 10
    assert len({rs.model.platform.kind for rs in sim.robots}) == 3
    formation = sim.formation.formation
    assert len(formation.prism_slices) == 8
    early = np.abs(res.r_tilde[:20]).max(axis=0)
    late = np.abs(res.r_tilde[-20:]).max(axis=0)
    assert np.linalg.norm(late) < 0.4 * np.linalg.norm(early)
    for sl in formation.prism_slices:
        assert np.linalg.norm(late[sl]) < max(0.5 * np.linalg.norm(early[sl]), 0.06)
    summary = summarize(sc, sim, res)
    assert [p["prism"] for p in summary["prisms"]] == list(range(8))
    assert all(np.isfinite(list(p["rms"].values())).all() for p in summary["prisms"])
    assert summary["min_clearance_m"] > 0.1
