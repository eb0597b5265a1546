"""The run folder as a transaction: one run at a time per folder, the new run swapped in
whole (beside the folder, or inside it for the current folder, mount points and long
names), a replacement cut by a crash at any point finished or undone by the next run, exact
manifest names read with a bound, SIGTERM handled as SIGINT.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from conftest import EXAMPLES, ROOT, experiment1_dict

import mobman.experiments.run_folder as rf
from mobman import cli
from mobman.errors import MobmanError
from mobman.experiments.run_folder import MANIFEST, RunFolder, read_manifest
from mobman.experiments.runner import run_scenario
from mobman.experiments.scenario import Scenario

EXP1 = str(EXAMPLES / "paper_experiment1.toml")


class _Died(BaseException):
    """The process dies here (nothing after runs, no handler catches it)."""


def _sc(seed: int) -> Scenario:
    return Scenario.from_dict(experiment1_dict(duration=0.3, seed=seed), f"s{seed}", EXAMPLES)


def _run(out, seed: int, **kwargs):
    return run_scenario(_sc(seed), out, plots=False, replay=False, **kwargs)


def _consistent(out, seeds) -> int:
    """DIR holds exactly one complete run (of one of ``seeds``); returns its seed."""
    manifest = read_manifest(out)
    assert manifest is not None and manifest["complete"], manifest
    names = {p.name for p in out.iterdir() if not p.name.startswith((".mobman-new",
                                                                        ".mobman-old"))}
    assert names - {MANIFEST} == set(manifest["files"]), (names, manifest["files"])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seed"] in seeds
    return summary["seed"]


def _no_leftovers(parent, out) -> None:
    assert not [p for p in parent.iterdir() if ".mobman-" in p.name]
    assert not [p for p in out.iterdir() if p.name.startswith((".mobman-new", ".mobman-old"))]


@pytest.fixture(params=["beside", "inside"])
def mode(request, monkeypatch):
    if request.param == "inside":  # as for a mount point
        monkeypatch.setattr(rf.os.path, "ismount", lambda p: True)
    return request.param


def test_a_run_replaces_the_previous_one_whole(tmp_path, mode):
    out = tmp_path / "run"
    _run(out, 1)
    _run(out, 2)
    assert _consistent(out, {2}) == 2
    _no_leftovers(tmp_path, out)


@pytest.mark.parametrize("point", range(6))
def test_a_crash_anywhere_in_the_replacement_is_recovered(tmp_path, monkeypatch, mode, point,
                                                          capsys):
    out = tmp_path / "run"
    _run(out, 1)
    calls = {"n": 0}
    real_replace, real_exchange, real_delete = os.replace, rf._exchange, rf._delete_run

    def die_at(real):
        def wrapped(*args, **kwargs):
            calls["n"] += 1
            if calls["n"] == point + 1:
                raise _Died
            return real(*args, **kwargs)
        return wrapped

    monkeypatch.setattr(rf.os, "replace", die_at(real_replace))
    monkeypatch.setattr(rf, "_exchange", die_at(real_exchange))
    monkeypatch.setattr(rf, "_delete_run", die_at(real_delete))
    try:
        _run(out, 2)
    except _Died:
        pass
    monkeypatch.setattr(rf.os, "replace", real_replace)
    monkeypatch.setattr(rf, "_exchange", real_exchange)
    monkeypatch.setattr(rf, "_delete_run", real_delete)
    if out.exists() and read_manifest(out) is not None:
        _consistent(out, {1, 2})  # before the next run, DIR is one run or the other
    _run(out, 3)
    assert _consistent(out, {3}) == 3
    _no_leftovers(tmp_path, out)


def test_the_current_folder_is_replaced_in_place(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _run(".", 1)
    _run(".", 2)
    assert _consistent(tmp_path, {2}) == 2
    _no_leftovers(tmp_path.parent, tmp_path)


def test_a_name_too_long_for_a_sibling_works(tmp_path):
    out = tmp_path / ("r" * 250)
    _run(out, 1)
    _run(out, 2)
    assert _consistent(out, {2}) == 2
    _no_leftovers(tmp_path, out)


def test_one_run_at_a_time_per_folder(tmp_path, capsys):
    out = tmp_path / "run"
    _run(out, 1)
    holder = RunFolder(out)
    try:
        assert cli.main(["run", EXP1, "--out", str(out), "--quiet", "--no-plots",
                         "--no-replay", "--set", "duration=0.3"]) == 2
        assert "another mobman run is writing" in capsys.readouterr().err
    finally:
        holder.release()
    assert _consistent(out, {1}) == 1


@pytest.mark.parametrize("files", [["*"], ["*.png"], ["../x"], ["a/b"], [".mobman-new-x"],
                                   "summary.json", [1], ["x"] * 20_000])
def test_a_manifest_of_patterns_or_paths_marks_no_run(tmp_path, files):
    out = tmp_path / "run"
    _run(out, 1)
    (out / "mine.txt").write_text("keep")
    (out / MANIFEST).write_text(json.dumps({"mobman_run": 2, "files": files}))
    assert read_manifest(out) is None
    with pytest.raises(MobmanError, match="holds no mobman run"):
        RunFolder(out)
    assert (out / "mine.txt").read_text() == "keep"


@pytest.mark.parametrize("kind", ["fifo", "huge", "nested", "link"])
def test_a_hostile_manifest_is_refused_without_reading_it_whole(tmp_path, kind):
    out = tmp_path / "run"
    out.mkdir()
    path = out / MANIFEST
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "huge":
        with open(path, "wb") as f:
            f.truncate(rf.MAX_MANIFEST_BYTES + 1)
    elif kind == "nested":
        path.write_text("[" * 100_000 + "]" * 100_000)
    else:
        (tmp_path / "elsewhere.json").write_text('{"files": []}')
        path.symlink_to(tmp_path / "elsewhere.json")
    t0 = time.monotonic()
    assert read_manifest(out) is None
    with pytest.raises(MobmanError):
        RunFolder(out)
    assert time.monotonic() - t0 < 5.0


def test_plot_lists_its_figures_so_the_next_run_replaces_them(tmp_path, capsys):
    out = tmp_path / "run"
    _run(out, 1)
    assert cli.main(["plot", str(out)]) == 0
    figures = {p.name for p in out.glob("*.png")}
    assert figures and figures <= set(read_manifest(out)["files"])
    _run(out, 2)
    assert not list(out.glob("*.png"))  # the old figures went with the old run
    _consistent(out, {2})


def test_force_never_overwrites_the_scenario_being_read(tmp_path, capsys):
    mine = tmp_path / "mine"
    mine.mkdir()
    text = (EXAMPLES / "paper_experiment1.toml").read_text()
    (mine / "scenario.toml").write_text(text)
    (mine / "notes.txt").write_text("n")
    code = cli.main(["run", str(mine / "scenario.toml"), "--out", str(mine), "--force",
                     "--quiet", "--no-plots", "--no-replay", "--set", "duration=0.3"])
    assert code == 2
    assert "never over them" in capsys.readouterr().err
    assert (mine / "scenario.toml").read_text() == text
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt", "scenario.toml"]


def test_a_failed_start_leaves_a_previous_run_and_creates_nothing(tmp_path, monkeypatch):
    import mobman.experiments.runner as runner

    out = tmp_path / "run"
    _run(out, 1)

    def broken(*args, **kwargs):
        raise RuntimeError("while building")

    monkeypatch.setattr(runner, "build_simulation", broken)
    with pytest.raises(MobmanError, match="a bug"):
        _run(out, 2)
    assert _consistent(out, {1}) == 1
    _no_leftovers(tmp_path, out)
    with pytest.raises(MobmanError):
        _run(tmp_path / "new" / "run", 2)
    assert not (tmp_path / "new").exists()


@pytest.mark.parametrize("out", ["", "  "])
def test_an_empty_out_is_refused(out, capsys):
    assert cli.main(["run", EXP1, "--out", out, "--quiet"]) == 2


def test_sigterm_keeps_the_run_like_ctrl_c(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mobman", "run", EXP1, "--out", str(out), "--no-replay",
         "--no-plots", "--quiet", "--set", "duration=600"],
        cwd=ROOT, env=dict(os.environ, PYTHONUNBUFFERED="1"), stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not (out / "summary.json").exists():
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no checkpoint"
            time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 3, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stop_reason"].startswith("interrupted at t = ")
    assert read_manifest(out)["complete"] is True


def test_a_run_of_the_earlier_manifest_format_is_replaced_without_its_patterns(tmp_path):
    out = tmp_path / "run"
    _run(out, 1)
    files = read_manifest(out)["files"]
    (out / MANIFEST).write_text(json.dumps({"mobman_run": 1, "files": [*files, "*.png"]}))
    (out / "mine.png").write_text("a user's figure")
    with pytest.raises(MobmanError, match="mine.png"):
        RunFolder(out)  # a pattern no longer claims a file
    (out / "mine.png").unlink()
    _run(out, 2)
    assert _consistent(out, {2}) == 2


def test_a_folder_that_refuses_the_swap_gets_the_run_moved_in(tmp_path, monkeypatch):
    import errno

    out = tmp_path / "run"
    _run(out, 1)

    def busy(a, b):
        raise OSError(errno.EBUSY, "Device or resource busy", str(a))

    monkeypatch.setattr(rf, "_swap", busy)  # a bind mount os.path.ismount does not see
    _run(out, 2)
    assert _consistent(out, {2}) == 2
    _no_leftovers(tmp_path, out)
