"""A run says whether it did its task (summary.json ``task``, a printed line, exit code 6).

Cases written for the tests: experiment 1 judged against a tolerance tighter than what it
reaches, experiment 1 stopped by a shape it cannot take, and a sweep's row.
"""

from __future__ import annotations

import pytest
from conftest import EXAMPLES, run_experiment1

from mobman import cli
from mobman.experiments.sweep import headline_metrics

EXP1 = str(EXAMPLES / "paper_experiment1.toml")


_run = run_experiment1


def test_experiment1_does_its_task_within_the_default_tolerance(tmp_path, capsys):
    code, s = _run(tmp_path / "a", ["duration=24", "analysis.transient_s=12"])
    out = capsys.readouterr().out
    task = s["task"]
    assert code == 0 and task["completed"] is True and task["reason"] == ""
    assert task["trajectory_fraction"] == 1.0 and task["trajectory_time_s"] == 24.0
    worst = task["max_error_after_transient"]
    mat = s["formation_error"]["max_after_transient"]
    assert worst["position_m"] == max(mat[k] for k in ("x", "y", "p", "q", "z1", "z2", "z3"))
    assert worst["angle_rad"] == max(mat["psi"], mat["beta"])
    assert worst["position_m"] < task["tolerance"]["position_m"] == 0.05
    assert "task done: 100.0 % of the trajectory" in out

    # the same run against a tolerance below what it reaches: incomplete, exit code 6
    tight = worst["position_m"] / 2
    code, s = _run(tmp_path / "b", ["duration=24", "analysis.transient_s=12",
                                    f"task.tolerance_m={tight}"])
    out = capsys.readouterr().out
    assert code == 6 and s["completed"] is True and s["task"]["completed"] is False
    assert "task.tolerance_m" in s["task"]["reason"] and "TASK INCOMPLETE" in out
    code, _ = _run(tmp_path / "c", ["duration=24", "analysis.transient_s=12",
                                    f"task.tolerance_m={tight}"], "--allow-incomplete")
    assert code == 0


def test_a_blocked_run_says_how_far_it_got_and_agrees_with_the_governor(tmp_path, capsys):
    """Experiment 1 with the prism shrinking below what the footprints allow: the governor holds
    the shape's schedule and the run ends blocked; the message's times are the summary's."""
    sets = ["duration=12", "analysis.transient_s=3", "shape.p=[1.75, 0.5]",
            "shape.q=[1.2, 0.5]", "shape.times=[0.0, 8.0]", "safety.blocked_timeout=2.0",
            "safety.filter=false"]
    code, s = _run(tmp_path, sets)
    out = capsys.readouterr().out
    assert code == 3 and s["completed"] is False
    gov, task = s["safety"]["governor"], s["task"]
    reason = s["stop_reason"]
    assert f"for {gov['stalled_s']:.1f} s without a break" in reason
    assert f"stopped outright for {gov['stopped_s']:.2f} s in all" in reason
    assert gov["stalled_s"] > 2.0  # the timeout
    assert task["completed"] is False
    assert task["trajectory_time_s"] == pytest.approx(gov["trajectory_time_s"])
    assert task["trajectory_fraction"] == pytest.approx(gov["trajectory_time_s"] / 12.0)
    assert f"{100 * task['trajectory_fraction']:.1f} % of the trajectory" in out


@pytest.mark.parametrize("sets, field", [
    (["task.tolerance_m=0"], "task.tolerance_m"),
    (["task.tolerance_rad=-1"], "task.tolerance_rad"),
    (["task.min_trajectory_fraction=1.5"], "task.min_trajectory_fraction"),
    (['task.tolerance="loose"'], "task.tolerance"),
])
def test_bad_task_settings_are_refused_naming_the_field(tmp_path, capsys, sets, field):
    code = cli.main(["run", EXP1, "--out", str(tmp_path / "x"), "--quiet",
                     *[a for s in sets for a in ("--set", s)]])
    assert code == 2 and field in capsys.readouterr().err


def test_a_sweep_row_records_the_task():
    row = headline_metrics({"completed": True, "task": {
        "completed": False, "trajectory_fraction": 0.47,
        "max_error_after_transient": {"position_m": 0.01, "angle_rad": 0.02}}})
    assert row["completed"] is True and row["task_completed"] is False
    assert row["task_trajectory_fraction"] == 0.47
    assert row["task_max_error_position_m"] == 0.01 and row["task_max_error_angle_rad"] == 0.02


EXP2 = str(EXAMPLES / "paper_experiment2.toml")


def _cli(tmp_path, scenario, sets, *flags):
    import json

    argv = ["run", scenario, "--out", str(tmp_path), "--quiet", "--no-plots", "--no-replay"]
    code = cli.main([*argv, *[a for s in sets for a in ("--set", s)], *flags])
    return code, json.loads((tmp_path / "summary.json").read_text())


@pytest.mark.slow
def test_a_team_held_by_the_filter_is_said_to_be_held_by_it(tmp_path, capsys):
    """Experiment 2 with a 2 cm cylinder on R2's path, too thin for its laser's beams: the
    filter holds R2 off it, the team waits and is blocked. The message names R2 and the
    cylinder: not R1 (0.6 m from every team-mate, whose command the filter's solver returns
    within round-off), nor whatever is nearest in a step in which the way clears for a
    moment."""
    sets = ["environment.obstacles=[{kind='cylinder', center=[4.0, 0.6], radius=0.02, "
            "height=0.1}]", "duration=40"]
    code, s = _cli(tmp_path, EXP2, sets)
    reason = s["stop_reason"]
    assert code == 3 and reason.startswith("blocked:"), reason
    assert "R2 " in reason and "environment.obstacles.0 (held by the safety filter" in reason
    assert s["safety"]["collisions"] == []


@pytest.mark.slow
def test_a_filter_touch_below_the_held_share_does_not_stop_the_trajectory(tmp_path):
    """The paper's curve twice as fast: the filter trims one command by 1.4e-5 of its limit at
    the start. Counted as a hold, that would stop the trajectory for a step and cost 1 s of it
    in the resume (96.7 %, exit 6); the run does its task."""
    sets = ["trajectory.x_speed=0.4", "trajectory.y_angular_frequency=0.2", "duration=30"]
    code, s = _cli(tmp_path, EXP1, sets)
    assert code == 0 and s["task"]["trajectory_fraction"] == 1.0
    assert s["safety"]["governor"]["stopped_s"] == 0.0
