"""Closed-loop runs of the safety layer (issue 15): scenarios that collide under the paper's pure
scheme run without contact with the defaults (team-mates avoided, the safety governor on).

Written for the tests (not the issue's own scenarios): a heterogeneous team on a figure eight
whose platforms the shape drives into each other, and experiment 2 with its last cylinder moved
onto the centroid's line.
"""

from __future__ import annotations

import json

import pytest

from mobman import cli
from tests.conftest import EXAMPLES

HETERO = """
name = "hetero_lemniscate_b"
duration = 40.0
seed = 3
[[robots]]
model = "panda-omni"
label = "A"
initial = { x = 1.1, y = 0.5, yaw = 0.3 }
[[robots]]
model = "z1-omni"   # a car-like platform cannot turn as tightly as this figure eight asks
label = "B"
initial = { x = -0.3, y = 1.0, yaw = 0.0 }
[[robots]]
model = "ur5-unicycle"
label = "C"
initial = { x = -0.2, y = -0.9, yaw = 0.0 }
[trajectory]
kind = "lemniscate"
size = 2.0
period = 40.0
[shape]
p = 1.6
q = 1.3
beta = 1.3
z1 = 0.7
z2 = 0.8
z3 = 0.6
"""
PURE = ["avoidance.enabled=false", "safety.governor=false", "safety.filter=false"]
#: the governor's cases: without the safety filter (tests/test_safety_filter.py has its own)
CYLINDER_ON_THE_LINE = ["duration=60", "environment.obstacles.2.center=[7.8, 0.0]",
                        "safety.filter=false"]


def _run(tmp_path, scenario, sets, name):
    out = tmp_path / name
    argv = ["run", str(scenario), "--out", str(out), "--no-plots", "--no-replay", "--quiet",
            "--allow-collisions"]
    for s in sets:
        argv += ["--set", s]
    code = cli.main(argv)
    return code, json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def hetero(tmp_path_factory):
    path = tmp_path_factory.mktemp("hetero") / "hetero.toml"
    path.write_text(HETERO)
    return path


def test_a_heterogeneous_team_collides_under_the_pure_scheme(tmp_path, hetero):
    _, s = _run(tmp_path, hetero, PURE, "pure")
    assert s["safety"]["collisions"], "the scenario must be a hard one"
    assert s["safety"]["min_clearance_m"]["robots"] < -0.1


def test_the_same_team_with_the_defaults_never_touches(tmp_path, hetero):
    code, s = _run(tmp_path, hetero, [], "defaults")
    safety = s["safety"]
    assert safety["collisions"] == [] and safety["min_clearance_m"]["robots"] > 0.0
    assert safety["governor"]["slowed_s"] > 0.0
    # it cannot pass without contact: held, then ended blocked with the robots named
    if not s["completed"]:
        assert s["stop_reason"].startswith("blocked:") and "team-mate" in s["stop_reason"]
        assert code == 3


def test_a_cylinder_on_the_line_is_hit_without_the_governor(tmp_path):
    _, s = _run(tmp_path, EXAMPLES / "paper_experiment2.toml",
                [*CYLINDER_ON_THE_LINE, "safety.governor=false"], "nogov")
    hits = {tuple(c["between"]) for c in s["safety"]["collisions"]}
    assert any("obstacle 2" in pair for pair in hits), hits


def test_a_cylinder_on_the_line_is_passed_slowly_with_the_governor(tmp_path, capsys):
    code, s = _run(tmp_path, EXAMPLES / "paper_experiment2.toml", CYLINDER_ON_THE_LINE, "gov")
    out = capsys.readouterr().out
    safety = s["safety"]
    assert s["completed"]
    assert safety["collisions"] == []
    assert 0.0 < safety["min_clearance_m"]["obstacles"] < 0.08  # it came into the slow band
    assert safety["governor"]["slowed_s"] > 1.0
    reached = safety["governor"]["trajectory_time_s"]
    assert reached < 60.0  # time was lost, not the shape
    # the trajectory is unfinished when the run ends: the task is incomplete and says so
    task = s["task"]
    assert task["trajectory_fraction"] == pytest.approx(reached / 60.0)
    assert task["trajectory_fraction"] < task["tolerance"]["min_trajectory_fraction"]
    assert task["completed"] is False and code == 6
    assert f"reached {reached:.1f} s of the 60.0 s trajectory" in out


@pytest.mark.slow
def test_ten_heterogeneous_robots_meet_a_cylinder_without_contact(tmp_path):
    """Not tuned for: the ten-robot chain (three platform kinds) with a cylinder on its path
    (with ``pytest -m slow``; the safety filter's adversarial runs meet cylinders by default)."""
    _, s = _run(tmp_path, EXAMPLES / "ten_robots.toml",
                ['environment.obstacles=[{kind="cylinder", center=[3.0, 0.0], radius=0.2, '
                 'height=0.2}]'], "ten")
    safety = s["safety"]
    assert safety["collisions"] == []
    assert safety["min_clearance_m"]["obstacles"] > 0.0
    assert safety["min_clearance_m"]["robots"] > 0.0
    if not s["completed"]:
        assert s["stop_reason"].startswith("blocked:") and "environment.obstacles.0" in \
            s["stop_reason"]


@pytest.mark.parametrize("sets, field", [
    (["safety.stop_distance=0.2"], "safety.slow_distance"),
    (["safety.slow_distance=-1"], "safety.slow_distance"),
    (["safety.blocked_timeout=0"], "safety.blocked_timeout"),
    (['safety.governor="yes"'], "safety.governor"),
    (["avoidance.teammate_gap=-0.1"], "avoidance.teammate_gap"),
    (['dynamics.saturate="wheels"'], "dynamics.saturate"),
])
def test_bad_safety_settings_are_refused_naming_the_field(tmp_path, capsys, sets, field):
    argv = ["run", str(EXAMPLES / "paper_experiment1.toml"), "--out", str(tmp_path / "x"),
            "--no-plots", "--no-replay", "--quiet"]
    for item in sets:
        argv += ["--set", item]
    assert cli.main(argv) == 2
    assert f"[{field}]" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
