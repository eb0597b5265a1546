"""Hardening of ``mobman sweep`` (issue "Hardening, round two", class 7).

A resumed sweep keys its DONE markers on the resolved scenario, not on the base file's name;
one sweep at a time per output folder; the local workers die with the sweep process; values
a spreadsheet would execute are quoted in results.csv.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mobman.errors import MobmanError
from mobman.experiments.sweep import DONE_MARKER, LOCK_NAME, main, run_sweep

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "examples" / "paper_experiment1.toml"


def _base(tmp_path: Path, duration: float = 0.5, plant_hz: float | None = None) -> Path:
    """A copy of the paper's experiment 1 with a short duration (and lower rates)."""
    text = BASE.read_text().replace("duration = 60.0", f"duration = {duration}", 1)
    if plant_hz is not None:
        text = text.replace("plant_hz = 1000.0", f"plant_hz = {plant_hz}", 1)
    assert f"duration = {duration}" in text
    path = tmp_path / "base.toml"
    path.write_text(text)
    return path


def _sweep_file(tmp_path: Path, base: Path, axes: str, name: str = "sweep.toml") -> Path:
    path = tmp_path / name
    path.write_text(f'base = "{base.as_posix()}"\n[axes]\n{axes}\n')
    return path


def _digest(out: Path, run_id: str) -> str:
    return json.loads((out / "runs" / run_id / DONE_MARKER).read_text())["scenario_sha256"]


# ---------------------------------------------------------------------------------------
# 1. DONE markers keyed on the resolved scenario
# ---------------------------------------------------------------------------------------


def test_resume_reruns_when_the_base_changes(tmp_path):
    """Editing a value of the base re-runs every run; an unchanged base reuses them all."""
    base = _base(tmp_path)
    sweep = _sweep_file(tmp_path, base, "seed = [1, 2]")
    out = tmp_path / "out"
    first = run_sweep(sweep, out, workers=1, progress=False, plots=False)
    assert first.n_skipped == 0 and first.n_ok == 2, first.records
    ids = [r.run_id for r in first.records]
    before = {i: _digest(out, i) for i in ids}

    base.write_text(base.read_text().replace("K = 1.0 ", "K = 2.0 ", 1))  # [kinematic] K
    assert "K = 2.0 " in base.read_text()
    second = run_sweep(sweep, out, workers=1, progress=False, plots=False)
    assert second.n_skipped == 0 and second.n_ok == 2
    assert not any(r.reused for r in second.records)
    assert all(_digest(out, i) != before[i] for i in ids)
    for i in ids:  # the run folder holds the new scenario
        assert "K = 2.0" in (out / "runs" / i / "scenario.toml").read_text()
    assert [r.metrics["rms_x"] for r in second.records] != \
        [r.metrics["rms_x"] for r in first.records]

    third = run_sweep(sweep, out, workers=1, progress=False, plots=False)
    assert third.n_skipped == 2 and all(r.reused for r in third.records)
    assert [r.metrics for r in third.records] == [r.metrics for r in second.records]

    # What resolves to the same scenario (a comment, the file's name) is reused as well.
    moved = tmp_path / "renamed.toml"
    moved.write_text("# a comment\n" + base.read_text())
    fourth = run_sweep(_sweep_file(tmp_path, moved, "seed = [1, 2]", "s2.toml"), out,
                       workers=1, progress=False, plots=False)
    assert fourth.n_skipped == 2


def test_marker_of_another_scenario_or_without_digest_is_not_reused(tmp_path):
    """A DONE marker from an older mobman (no digest) or a forged digest runs again."""
    base = _base(tmp_path)
    sweep = _sweep_file(tmp_path, base, "seed = [1]")
    out = tmp_path / "out"
    (run,) = run_sweep(sweep, out, workers=1, progress=False, plots=False).records
    marker = out / "runs" / run.run_id / DONE_MARKER
    done = json.loads(marker.read_text())
    assert len(done["scenario_sha256"]) == 64
    for digest in (None, "0" * 64):
        if digest is None:
            del done["scenario_sha256"]
        else:
            done["scenario_sha256"] = digest
        marker.write_text(json.dumps(done))
        again = run_sweep(sweep, out, workers=1, progress=False, plots=False,
                          runner=_stub_runner)
        assert again.n_skipped == 0 and again.records[0].ok
        done = json.loads(marker.read_text())


def _stub_runner(scenario, out_dir, *, live=False, replay=True, plots=True, progress=False):
    """A run that takes no time (a real run's results are not needed here)."""
    summary = {"completed": True, "stop_reason": "", "n_robots": scenario.n_robots,
               "sim_time_s": scenario.data["duration"]}
    (Path(out_dir) / "summary.json").write_text(json.dumps(summary))
    return summary


# ---------------------------------------------------------------------------------------
# 2. One sweep at a time per output folder
# ---------------------------------------------------------------------------------------


def test_second_sweep_on_a_locked_folder_is_refused(tmp_path, capsys):
    """While another process holds DIR's lock, ``mobman sweep`` exits with 2 at once."""
    base = _base(tmp_path)
    sweep = _sweep_file(tmp_path, base, "seed = [1]")
    out = tmp_path / "out"
    out.mkdir()
    holder = subprocess.Popen(
        [sys.executable, "-c", "import fcntl, sys, time\n"
         f"f = open({str(out / LOCK_NAME)!r}, 'a')\n"
         "fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)\n"
         "print('locked', flush=True)\ntime.sleep(60)\n"],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        t0 = time.monotonic()
        code = main([str(sweep), "--out", str(out), "--no-progress", "--no-plots",
                     "--workers", "1"])
        err = capsys.readouterr().err
        assert code == 2, err
        assert time.monotonic() - t0 < 5  # refused at once, not after waiting
        assert str(out.resolve()) in err and "another sweep" in err
        assert not (out / "runs").exists() and not (out / "results.csv").exists()
    finally:
        holder.kill()
        holder.wait(timeout=10)
    # The holder is gone: the kernel released its lock and the sweep runs.
    assert main([str(sweep), "--out", str(out), "--no-progress", "--no-plots",
                 "--workers", "1"]) == 0
    capsys.readouterr()


def test_lock_file_that_is_a_symlink_is_refused(tmp_path):
    """A symlink planted as DIR's lock file is not followed (nothing is truncated)."""
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    out = tmp_path / "out"
    out.mkdir()
    (out / LOCK_NAME).symlink_to(victim)
    base = _base(tmp_path)
    with pytest.raises(MobmanError, match="lock"):
        run_sweep(_sweep_file(tmp_path, base, "seed = [1]"), out, workers=1, progress=False,
                  plots=False, runner=_stub_runner)
    assert victim.read_text() == "keep me"


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_interrupted_sweep_keeps_the_lock_until_its_runs_end(tmp_path, capsys):
    """After SIGTERM the workers finish their runs in flight: the folder stays locked until
    then, and the next sweep reuses what they wrote.
    """
    base = _base(tmp_path, duration=40.0, plant_hz=200.0)
    sweep = _sweep_file(tmp_path, base, "seed = [1, 2]")
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "mobman", "sweep", str(sweep), "--out",
                             str(out), "--workers", "2", "--no-progress", "--no-plots"],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    workers: dict[int, str] = {}
    try:
        _wait_for_runs(proc, out, workers)
        proc.send_signal(signal.SIGTERM)
        time.sleep(0.3)
        assert proc.poll() is None, "the runs in flight ended too soon for this test"
        assert not list(out.glob(f"runs/*/{DONE_MARKER}"))
        assert main([str(sweep), "--out", str(out), "--no-progress", "--no-plots"]) == 2
        assert "another sweep" in capsys.readouterr().err
        assert proc.wait(timeout=60) == 130
    finally:
        _stop(proc, workers)
    assert len(list(out.glob(f"runs/*/{DONE_MARKER}"))) == 2
    assert main([str(sweep), "--out", str(out), "--no-progress", "--no-plots"]) == 0
    assert "2 already done" in capsys.readouterr().out


# ---------------------------------------------------------------------------------------
# 3. The local workers die with the sweep process
# ---------------------------------------------------------------------------------------


def _children(pid: int) -> dict[int, str]:
    """The child processes of ``pid`` and their command lines (scanning /proc)."""
    found = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            if ppid == pid:
                cmd = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ")
                found[int(entry)] = cmd.decode(errors="replace")
        except (OSError, ValueError, IndexError):
            continue
    return found


def _alive(pid: int, cmdline: str) -> bool:
    """``pid`` still runs the same command (and is not a zombie)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(
            errors="replace")
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z" and cmd == cmdline


def _wait_for_runs(proc: subprocess.Popen, out: Path, workers: dict[int, str]) -> None:
    """Wait until the sweep ``proc`` has 2 workers (filled into ``workers``) running a run."""
    deadline = time.monotonic() + 60
    while True:
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.monotonic() < deadline, "the workers did not start in time"
        workers.update({p: c for p, c in _children(proc.pid).items() if "spawn_main" in c})
        if len(workers) >= 2 and len(list((out / "runs").glob("*"))) >= 2:
            return
        time.sleep(0.1)


def _stop(proc: subprocess.Popen, workers: dict[int, str]) -> None:
    """Kill the sweep and whatever of its workers still runs."""
    if proc.poll() is None:
        proc.kill()
        proc.wait(timeout=10)
    for pid, cmd in workers.items():
        if _alive(pid, cmd):
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_workers_die_with_a_killed_sweep(tmp_path, capsys):
    """SIGKILL of ``python -m mobman sweep`` with 2 workers: the workers are gone within 5 s.

    While it runs, a second sweep on the same folder is refused (the lock of test 2, held by
    a real sweep).
    """
    base = _base(tmp_path, duration=600.0, plant_hz=200.0)
    sweep = _sweep_file(tmp_path, base, "seed = [1, 2]")
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "mobman", "sweep", str(sweep), "--out",
                             str(out), "--workers", "2", "--no-progress", "--no-plots"],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    workers: dict[int, str] = {}
    try:
        _wait_for_runs(proc, out, workers)
        assert main([str(sweep), "--out", str(out), "--no-progress"]) == 2
        assert "another sweep" in capsys.readouterr().err
        time.sleep(0.5)  # the runs are under way
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        deadline = time.monotonic() + 5
        while any(_alive(p, c) for p, c in workers.items()) and time.monotonic() < deadline:
            time.sleep(0.05)
        left = [p for p, c in workers.items() if _alive(p, c)]
        assert not left, f"workers {left} outlived the killed sweep"
    finally:
        _stop(proc, workers)


# ---------------------------------------------------------------------------------------
# 4. Spreadsheet formulas quoted in results.csv
# ---------------------------------------------------------------------------------------


def test_formula_values_are_quoted_in_results_csv(tmp_path, capsys):
    """A swept text like '=1+1' reaches results.csv as "'=1+1"; numbers stay numbers."""
    base = _base(tmp_path)
    sweep = _sweep_file(tmp_path, base,
                        "description = ['=1+1', '@SUM(A1)', '-2+3', '-5', 'plain']")
    out = tmp_path / "out"
    assert main([str(sweep), "--out", str(out), "--no-progress", "--no-plots",
                 "--workers", "1"]) == 0, capsys.readouterr().err
    with (out / "results.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["description"] for r in rows] == ["'=1+1", "'@SUM(A1)", "'-2+3", "-5", "plain"]
    assert all(r["status"] == "ok" for r in rows)
    # Each run ran with the text itself, unquoted.
    scenario = (out / "runs" / rows[0]["run_id"] / "scenario.toml").read_text()
    assert 'description = "=1+1"' in scenario.splitlines()
