"""Collisions and limits are measured and reported, never silent (summary.json ``safety``)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import EXAMPLES, run_experiment1

from mobman import cli
from mobman.experiments.sweep import headline_metrics
from mobman.world.environment import BoxObstacle, CylinderObstacle, Environment
from mobman.world.safety import collision_intervals, footprint_gaps

EXP1 = str(EXAMPLES / "paper_experiment1.toml")
#: experiment 1 with the prism shrinking to 0.5 m sides by t = 8 s: the platforms (0.3 m
#: footprint radius) must overlap
SQUEEZE = ["duration=12", "analysis.transient_s=3", "shape.p=[1.75, 0.5]",
           "shape.q=[1.2, 0.5]", "shape.times=[0.0, 8.0]"]
#: ... with the paper's pure scheme: no avoidance of team-mates, no safety governor, no filter
UNGUARDED = [*SQUEEZE, "avoidance.enabled=false", "safety.governor=false", "safety.filter=false"]


_run = run_experiment1


def test_a_collision_is_reported_and_fails_the_run(tmp_path, capsys):
    code, s = _run(tmp_path, UNGUARDED)
    out = capsys.readouterr().out
    assert code == 4
    assert s["completed"] is True  # the run went through: it is flagged, not lost
    col = s["safety"]["collisions"]
    assert s["safety"]["collision_source"] == "footprints"
    assert {tuple(c["between"]) for c in col} >= {("R1", "R2")}
    first = min(col, key=lambda c: c["t_start"])
    # the interval matches the recorded positions: the discs overlap from t_start on
    ts = np.load(tmp_path / "timeseries.npz")
    i, j = (int(r[1]) - 1 for r in first["between"])
    gap = (np.linalg.norm(ts[f"robot{i}_q"][:, :2] - ts[f"robot{j}_q"][:, :2], axis=1) - 0.6)
    k = int(np.flatnonzero(gap < 0)[0])
    assert ts["t"][k] == pytest.approx(first["t_start"])
    assert first["max_penetration_m"] == pytest.approx(-gap.min(), rel=1e-9)
    assert s["safety"]["min_clearance_m"]["robots"] == pytest.approx(
        -max(c["max_penetration_m"] for c in col))
    assert "COLLISION" in out and "R1 / R2" in out
    assert "the safety filter was off (safety.filter = false)" in out  # said with the collision


def test_allow_collisions_keeps_exit_code_zero(tmp_path):
    code, s = _run(tmp_path, UNGUARDED, "--allow-collisions")
    assert code == 0 and s["safety"]["collisions"]


def test_the_governor_stops_a_squeezing_team_before_contact(tmp_path, capsys):
    """The same squeeze with avoidance and the governor (no safety filter): the team-mates repel,
    the governor slows the shape's schedule down and holds it; the run ends blocked, naming the
    robots, with no contact."""
    code, s = _run(tmp_path, [*SQUEEZE, "safety.blocked_timeout=2.0", "safety.filter=false"])
    out = capsys.readouterr()
    assert s["safety"]["collisions"] == []
    assert s["safety"]["min_clearance_m"]["robots"] > 0.0
    assert s["completed"] is False and s["stop_reason"].startswith("blocked:")
    assert "team-mate" in s["stop_reason"] and "safety.blocked_timeout" in s["stop_reason"]
    gov = s["safety"]["governor"]
    assert gov["slowed_s"] > 0.0 and gov["trajectory_time_s"] < 8.0  # the shape never closed
    assert code == 3 and "blocked" in out.out + out.err


def test_limits_are_measured_per_robot(tmp_path, capsys):
    code, s = _run(tmp_path, ["duration=4", "analysis.transient_s=1"], "--allow-incomplete")
    assert code == 0 and not s["safety"]["collisions"]
    ts = np.load(tmp_path / "timeseries.npz")
    import mobman

    lim = mobman.load_robot("paper").velocity_limit
    for i, label in enumerate(s["robots"]):
        for key, arr in (("v_ref_limit_ratio_max", "v_ref"), ("velocity_limit_ratio_max", "v")):
            expected = float(np.max(np.abs(ts[f"robot{i}_{arr}"]) / lim))
            assert s["safety"][key][label] == pytest.approx(expected, rel=1e-12)
    over = [k for k, v in s["safety"]["v_ref_limit_ratio_max"].items() if v > 1]
    out = capsys.readouterr().out
    assert bool(over) == ("velocity limits exceeded (commanded)" in out)
    z = ts["h"][:, :, 2]
    assert s["safety"]["ee_below_floor_s"] == pytest.approx(
        np.any(z < 0, axis=1).sum() * 0.01)


def test_footprint_gaps_agree_with_the_environment() -> None:
    rng = np.random.default_rng(3)
    env = Environment((CylinderObstacle((1.0, 0.5), 0.3, 0.2),
                       BoxObstacle((-1.0, 0.2), (0.8, 0.4, 0.2), 0.7)))
    for _ in range(50):
        xy = rng.uniform(-2.5, 2.5, (1, 2))
        radius = np.array([rng.uniform(0.1, 0.5)])
        pairs, gaps = footprint_gaps([xy[None, 0]], radius, env)
        assert [p[1] for p in pairs] == ["obstacle 0", "obstacle 1"]
        assert gaps.min() == pytest.approx(env.clearances(xy, radius)[0], abs=1e-12)


def test_collision_intervals_split_and_order() -> None:
    t = np.arange(8) * 0.5
    gaps = np.array([[1, -0.1, -0.3, 1, 1, -0.2, 1, 1]], float).T
    out = collision_intervals(t, gaps, [(0, 1)], ["A", "B"])
    assert [(c["t_start"], c["t_end"]) for c in out] == [(0.5, 1.0), (2.5, 2.5)]
    assert [c["max_penetration_m"] for c in out] == pytest.approx([0.3, 0.2])


def test_sweep_rows_carry_the_safety_columns() -> None:
    summary = {"safety": {"collisions": [{"between": ["A", "B"]}], "min_clearance_m":
                          {"robots": -0.1, "obstacles": None},
                          "velocity_limit_ratio_max": {"A": 0.5, "B": 1.2},
                          "v_ref_limit_ratio_max": {"A": 2.0, "B": 0.1},
                          "ee_below_floor_s": 0.3}}
    m = headline_metrics(summary)
    assert m["collisions"] == 1 and m["min_clearance_robots_m"] == -0.1
    assert m["velocity_limit_ratio_max"] == 1.2 and m["v_ref_limit_ratio_max"] == 2.0
    assert m["ee_below_floor_s"] == 0.3 and m["min_clearance_obstacles_m"] is None


def test_a_robot_starting_inside_an_obstacle_is_refused(tmp_path, capsys) -> None:
    code = cli.main(["run", EXP1, "--out", str(tmp_path / "x"), "--quiet", "--set",
                     "environment.obstacles=[{kind = 'cylinder', center = [2.75, 4.75], "
                     "radius = 0.2, height = 0.2}]"])
    err = capsys.readouterr().err
    assert code == 2
    assert "[robots.2.initial]" in err and "environment.obstacles.0" in err, err
    assert "starts inside" in err


#: experiment 2 with a 1.5 m box on R1's path, and with two 0.5 m boxes leaving the team a
#: 0.9 m gap: the end-effectors (0.35 m high) would be driven through them
TALL_BOX = ["environment.obstacles=[{kind='box', center=[4.5, 0.0], size=[0.4, 0.4, 1.5], "
            "yaw=0.4}]", "duration=50"]
GAP_BOXES = ["environment.obstacles=[{kind='box', center=[5.0, 1.45], size=[1.0, 2.0, 0.5]}, "
             "{kind='box', center=[5.0, -1.45], size=[1.0, 2.0, 0.5]}]", "duration=60"]


@pytest.mark.parametrize("sets, robot, t", [
    pytest.param(TALL_BOX, "R1", "16.60", marks=pytest.mark.slow), (GAP_BOXES, "R2", "26.00")])
def test_a_plan_through_an_obstacle_taller_than_the_end_effectors_is_refused(
        tmp_path, capsys, sets, robot, t) -> None:
    """The safety filter keeps the footprints off obstacles, not the arms: a desired
    end-effector path through an obstacle is refused before the run (on MuJoCo such a run
    pushes an arm into the box, on the reduced plant nothing would see it)."""
    argv = ["run", str(EXAMPLES / "paper_experiment2.toml"), "--out", str(tmp_path / "x"),
            "--quiet"]
    code = cli.main([*argv, *[a for s in sets for a in ("--set", s)]])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "[environment.obstacles.0]" in err and f"({robot})" in err and f"t = {t} s" in err
    assert "below its top" in err


def test_an_obstacle_below_the_end_effectors_is_accepted() -> None:
    """The same boxes 0.15 m high (below the 0.35 m end-effectors): the arms pass over."""
    from mobman.experiments.build import build_simulation
    from mobman.experiments.scenario import load_scenario

    sets = [GAP_BOXES[0].replace("0.5]", "0.15]"), GAP_BOXES[1]]
    assert "0.15]" in sets[0]
    build_simulation(load_scenario(EXAMPLES / "paper_experiment2.toml", sets))
