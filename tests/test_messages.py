"""Messages a user can act on: the near miss suggested, the --set that caused an error named,
the file in every scenario error; progress lines in a log; --quiet silences them.
"""

from __future__ import annotations

import subprocess
import sys

import pytest
from conftest import EXAMPLES

from mobman import cli
from mobman.errors import ScenarioError, did_you_mean
from mobman.experiments.scenario import load_scenario

EXP1 = str(EXAMPLES / "paper_experiment1.toml")


@pytest.mark.parametrize(("item", "field", "hint"), [
    ("duraton=5", "duraton", "duration"),
    ("dynamics.mdoe=fixed", "dynamics.mdoe", "mode"),
    ("trajectory.x_sped=0.1", "trajectory", "x_speed"),
    ("dynamics.mode=adaptve", "dynamics.mode", "adaptive"),
    ("kinematic.method=pinvv", "kinematic.method", "pinv"),
    ("kinematic.solver=osqpp", "kinematic.solver", "osqp"),
    ("trajectory.kind=lemniscat", "trajectory.kind", "lemniscate"),
    ("robots.0.model=papr", "robots.0.model", "paper"),
    ("plant.engine=mujocoo", "plant.engine", "mujoco"),
])
def test_near_misses_are_suggested_and_the_set_is_named(tmp_path, capsys, item, field, hint):
    code = cli.main(["run", EXP1, "--out", str(tmp_path / "x"), "--quiet", "--set", item])
    err = capsys.readouterr().err
    assert code == 2
    assert f"[{field}" in err, err
    assert f"did you mean '{hint}'?" in err, err
    assert f"{EXP1} (--set {item})" in err, err  # the file and the --set that caused it
    assert not (tmp_path / "x").exists()


def test_an_error_of_the_file_cites_the_file_not_a_set(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text((EXAMPLES / "paper_experiment1.toml").read_text().replace(
        'kind = "paper"', 'kind = "papr"'))
    with pytest.raises(ScenarioError) as info:
        from mobman.experiments.runner import build_simulation

        build_simulation(load_scenario(bad, ["duration=2"]))
    assert str(info.value).startswith(f"{bad}: [trajectory.kind]")
    assert "--set" not in str(info.value)


def test_an_unknown_solver_is_refused_even_when_unused() -> None:
    with pytest.raises(ScenarioError, match=r"\[kinematic.solver\] unknown or uninstalled QP "
                                            r"solver 'gurobi'"):
        load_scenario(EXP1, ["kinematic.method=pinv", "kinematic.solver=gurobi"])
    with pytest.raises(ScenarioError, match=r"\[robots.1.kinematic.solver\]"):
        load_scenario(EXP1, ['robots.1.kinematic={solver = "cplex"}'])


def test_did_you_mean_only_for_close_names() -> None:
    assert did_you_mean("adaptve", ["off", "fixed", "adaptive"]) == " (did you mean 'adaptive'?)"
    assert did_you_mean("banana", ["off", "fixed", "adaptive"]) == ""
    assert did_you_mean(3, ["off"]) == ""


def _run_piped(*extra: str) -> str:
    out = subprocess.run(
        [sys.executable, "-m", "mobman", "run", EXP1, "--out", "OUT", "--no-plots",
         "--no-replay", "--allow-incomplete", "--set", "duration=6", *extra],
        capture_output=True, text=True, timeout=300, check=True, cwd=EXTRA_DIR[0],
    )
    return out.stdout


EXTRA_DIR: list = []


def test_progress_lines_when_the_output_is_piped(tmp_path) -> None:
    EXTRA_DIR[:] = [tmp_path]
    lines = [ln for ln in _run_piped().splitlines() if ln.startswith("mobman run:")]
    assert 8 <= len(lines) <= 11, lines  # one per ~10 %
    percents = [float(ln.split()[2].rstrip("%")) for ln in lines]
    assert percents == sorted(percents) and percents[0] < 20 and percents[-1] >= 80
    assert not any(ln.startswith("mobman run:") for ln in _run_piped("--quiet").splitlines())
