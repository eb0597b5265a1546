"""The run folder: replaced whole, never a mixture, never a user's file deleted; the resolved
scenario beside the results reproduces them.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import EXAMPLES

from mobman import cli
from mobman.errors import MobmanError
from mobman.experiments.run_folder import MANIFEST, RunFolder

EXP1 = str(EXAMPLES / "paper_experiment1.toml")
EXP2 = str(EXAMPLES / "paper_experiment2.toml")


def _run(scenario, out, *args) -> int:
    # short runs: the task (after the transient) is not what these tests judge
    return cli.main(["run", str(scenario), "--out", str(out), "--quiet", "--allow-incomplete",
                     *args])


def test_a_reused_folder_holds_only_the_last_run(tmp_path):
    out = tmp_path / "run"
    assert _run(EXP2, out, "--set", "duration=2", "--no-replay") == 0
    assert (out / "prism1_errors.png").exists()  # experiment 2 has a second prism
    assert _run(EXP1, out, "--set", "duration=2", "--no-plots", "--no-replay") == 0
    names = {p.name for p in out.iterdir()}
    assert not any(n.endswith(".png") for n in names), names  # no figure of the earlier run
    assert "replay.html" not in names
    assert json.loads((out / "summary.json").read_text())["scenario"] == "paper_experiment1"
    assert not list(tmp_path.glob(".run.previous-*"))  # the old run is gone


def test_a_refused_scenario_creates_nothing(tmp_path, capsys):
    out = tmp_path / "new" / "run"
    assert _run(EXP1, out, "--set", "dynamics.mode=turbo") == 2
    assert not (tmp_path / "new").exists()


def test_a_refused_scenario_leaves_the_previous_run(tmp_path):
    out = tmp_path / "run"
    assert _run(EXP1, out, "--set", "duration=1", "--no-plots", "--no-replay") == 0
    before = sorted(p.name for p in out.iterdir())
    assert _run(EXP1, out, "--set", "dynamics.mode=turbo") == 2
    assert sorted(p.name for p in out.iterdir()) == before


def test_a_folder_that_is_not_a_run_is_refused_unless_forced(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("my notes")
    assert _run(EXP1, out, "--set", "duration=1", "--no-plots", "--no-replay") == 2
    assert "holds no mobman run" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    assert _run(EXP1, out, "--set", "duration=1", "--no-plots", "--no-replay", "--force") == 0
    assert (out / "notes.txt").read_text() == "my notes" and (out / "summary.json").exists()


def test_files_added_to_a_run_are_never_deleted(tmp_path):
    out = tmp_path / "run"
    assert _run(EXP1, out, "--set", "duration=1", "--no-plots", "--no-replay") == 0
    (out / "analysis.ipynb").write_text("{}")
    with pytest.raises(MobmanError, match="files mobman did not write.*analysis.ipynb"):
        RunFolder(out)
    assert _run(EXP1, out, "--set", "duration=1", "--no-plots", "--no-replay") == 2
    assert (out / "analysis.ipynb").exists()


def test_a_crash_leaves_the_old_run_whole_and_the_next_run_cleans_up(tmp_path, capsys):
    out = tmp_path / "run"
    assert _run(EXP1, out, "--set", "duration=1", "--no-plots", "--no-replay") == 0
    before = sorted(p.name for p in out.iterdir())
    folder = RunFolder(out)
    stage = folder.open()  # the new run begins ... and the process dies here
    folder.note("summary.json")
    (stage / "summary.json").write_text("{}")
    folder.release()
    assert sorted(p.name for p in out.iterdir()) == before  # the old run, untouched
    assert stage.parent == tmp_path and stage.name.startswith(".run.mobman-new-")
    capsys.readouterr()
    assert _run(EXP1, out, "--set", "duration=1", "--no-plots", "--no-replay") == 0
    assert "removed the unfinished run" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_the_resolved_scenario_reproduces_the_run(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    sets = ["--set", "duration=4", "--set", "dynamics.mode=fixed", "--set",
            "robots.0.initial.x=3.4"]
    assert _run(EXP1, a, *sets, "--no-plots", "--no-replay") == 0
    assert _run(a / "scenario.toml", b, "--no-plots", "--no-replay") == 0
    sa = json.loads((a / "summary.json").read_text())
    sb = json.loads((b / "summary.json").read_text())
    for key in ("formation_error", "velocity_error_rms", "safety", "min_clearance_m",
                "settling_time_s", "joint_limit_violation_max", "n_robots", "robots",
                "dynamics_mode"):
        assert sa[key] == sb[key], key
    ta, tb = np.load(a / "timeseries.npz"), np.load(b / "timeseries.npz")
    np.testing.assert_array_equal(ta["r_tilde"], tb["r_tilde"])
    assert sa["overrides"] == ["duration=4", "dynamics.mode=fixed", "robots.0.initial.x=3.4"]
    assert sa["command"][:3] == ["mobman", "run", EXP1]
    for key in ("mobman", "python", "numpy", "pinocchio", "numba", "osqp"):
        assert sa["versions"][key], key


NAMES = ("summary.json", "timeseries.npz", "scenario.toml", "scene.json", "stroboscopic.png",
         "replay.html", MANIFEST)


def test_links_planted_in_the_folder_are_never_written_through(tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    out = tmp_path / "run"
    out.mkdir()
    for name in NAMES:
        (outside / name).write_text("precious")
        (out / name).symlink_to(outside / name)
    assert _run(EXP1, out, "--set", "duration=1", "--force") == 0
    for name in NAMES:
        assert (outside / name).read_text() == "precious", name
        assert not (out / name).is_symlink(), name  # replaced by mobman's own file
    assert json.loads((out / "summary.json").read_text())["completed"] is True


def test_links_planted_in_a_previous_run_are_refused(tmp_path):
    out = tmp_path / "run"
    assert _run(EXP1, out, "--set", "duration=1", "--no-plots", "--no-replay") == 0
    (tmp_path / "target").write_text("precious")
    (out / "summary.json").unlink()
    (out / "summary.json").symlink_to(tmp_path / "target")
    with pytest.raises(MobmanError, match="symbolic links"):
        RunFolder(out)
    assert (tmp_path / "target").read_text() == "precious"


def test_a_meshes_link_is_refused(tmp_path):
    from mobman.files import UnsafeFileError, ensure_dir

    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "meshes").symlink_to(tmp_path / "elsewhere")
    with pytest.raises(UnsafeFileError, match="symbolic link"):
        ensure_dir(tmp_path / "meshes")
