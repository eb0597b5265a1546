"""Nothing lost (issue 8): an interrupted, killed or crashing run leaves readable results.

- ``mobman run`` in a subprocess, SIGINT after its first checkpoint: exit code 3,
  ``summary.json`` with ``completed = false`` and ``stop_reason = "interrupted at t = ..."``,
  a loadable ``timeseries.npz`` up to that time;
- the same killed with SIGKILL (no chance to clean up): the last checkpoint (every 5 s of wall
  time) is on disk and readable;
- an exception inside a layer (kinematic controller, dynamic compensation) or a non-finite
  command at some step: the run stops there, the results before it are written, the reason
  names the exception and the time.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import EXAMPLES, ROOT, experiment1_dict

import mobman.experiments.runner as runner
from mobman.errors import SolverError
from mobman.experiments.scenario import Scenario

EXP1 = str(EXAMPLES / "paper_experiment1.toml")


def _start(out) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, "-m", "mobman", "run", EXP1, "--out", str(out), "--no-replay",
         "--no-plots", "--quiet", "--set", "duration=600"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def _wait_for_checkpoint(proc: subprocess.Popen, out, timeout=90.0) -> None:
    deadline = time.monotonic() + timeout
    while not (out / "summary.json").exists():
        if proc.poll() is not None:
            raise AssertionError(f"run ended early: {proc.communicate()}")
        if time.monotonic() > deadline:
            proc.kill()
            raise AssertionError("no checkpoint written")
        time.sleep(0.2)
    time.sleep(0.5)


def _read(out):
    summary = json.loads((out / "summary.json").read_text())
    ts = np.load(out / "timeseries.npz")
    t = ts["t"]
    assert len(t) > 10 and np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)
    assert np.all(np.isfinite(ts["r_tilde"]))
    for i in range(summary["n_robots"]):
        assert ts[f"robot{i}_q"].shape[0] == len(t)
        assert np.all(np.isfinite(ts[f"robot{i}_q"]))
    return summary, ts


@pytest.fixture(scope="module")
def killed_runs(tmp_path_factory):
    """Two runs started together: one gets SIGINT, the other SIGKILL, after a checkpoint."""
    outs = [tmp_path_factory.mktemp("sigint"), tmp_path_factory.mktemp("sigkill")]
    procs = [_start(o) for o in outs]
    try:
        for p, o in zip(procs, outs, strict=True):
            _wait_for_checkpoint(p, o)
        procs[0].send_signal(signal.SIGINT)
        procs[1].send_signal(signal.SIGKILL)
        results = [p.communicate(timeout=60) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    return [(o, p.returncode, r) for o, p, r in zip(outs, procs, results, strict=True)]


def test_sigint_keeps_results(killed_runs):
    out, rc, (stdout, stderr) = killed_runs[0]
    assert rc == 3, (rc, stderr)
    assert "run stopped early" in stderr
    summary, ts = _read(out)
    assert summary["completed"] is False
    assert summary["stop_reason"].startswith("interrupted at t = ")
    t_stop = float(summary["stop_reason"].split("=")[1].split()[0])
    assert 0.0 < t_stop < 600.0
    assert ts["t"][-1] == pytest.approx(summary["sim_time_s"])
    assert ts["t"][-1] <= t_stop + 1e-9


def test_sigkill_leaves_last_checkpoint(killed_runs):
    out, rc, _ = killed_runs[1]
    assert rc == -signal.SIGKILL
    summary, ts = _read(out)
    assert summary["completed"] is False
    assert summary["stop_reason"].startswith("in progress (checkpoint at t = ")
    assert ts["t"][-1] == pytest.approx(summary["sim_time_s"])
    assert not list(out.glob("*.tmp*")) or (out / "summary.json").exists()


def _short(**changes) -> Scenario:
    changes.setdefault("duration", 3.0)
    changes.setdefault("rates", {"plant_hz": 500.0, "control_hz": 100.0})
    return Scenario.from_dict(experiment1_dict(**changes), "crash", EXAMPLES)


def _patched_build(monkeypatch, layer: str, robot: int, at_step: int, action):
    orig = runner.build_simulation

    def build(sc, **kwargs):
        sim = orig(sc, **kwargs)
        obj = getattr(sim.robots[robot], layer)
        compute = obj.compute
        calls = {"n": 0}

        def faulty(*args, **kwargs):
            calls["n"] += 1
            if calls["n"] == at_step + 1:
                return action(compute(*args, **kwargs))
            return compute(*args, **kwargs)

        monkeypatch.setattr(obj, "compute", faulty)
        return sim

    monkeypatch.setattr(runner, "build_simulation", build)


def _raise(exc):
    def action(_):
        raise exc

    return action


def test_crash_in_kinematic_layer(tmp_path, monkeypatch):
    _patched_build(monkeypatch, "kinematic", 1, 150, _raise(RuntimeError("injected fault")))
    s = runner.run_scenario(_short(), tmp_path, replay=False, plots=False)
    assert s["completed"] is False
    assert s["stop_reason"] == "RuntimeError at t = 1.500 s: injected fault"
    summary, ts = _read(tmp_path)
    assert summary["completed"] is False and summary["stop_reason"] == s["stop_reason"]
    assert len(ts["t"]) == 150 and ts["t"][-1] == pytest.approx(1.49)


def test_mobman_error_in_compensation_layer(tmp_path, monkeypatch):
    _patched_build(monkeypatch, "compensation", 0, 80, _raise(SolverError("QP infeasible")))
    s = runner.run_scenario(_short(), tmp_path, replay=False, plots=False)
    assert s["completed"] is False
    assert s["stop_reason"].startswith("SolverError at t = 0.800 s")
    summary, ts = _read(tmp_path)
    assert len(ts["t"]) == 80


def test_non_finite_command_stops_cleanly(tmp_path, monkeypatch):
    _patched_build(monkeypatch, "compensation", 2, 120, lambda v: v * np.nan)
    s = runner.run_scenario(_short(), tmp_path, replay=False, plots=False)
    assert s["completed"] is False
    assert "non-finite" in s["stop_reason"] and "t = 1.200 s" in s["stop_reason"]
    summary, ts = _read(tmp_path)
    assert len(ts["t"]) == 120
    assert np.all(np.isfinite(ts["robot2_v_ref"]))  # the NaN step is not recorded


def test_should_stop_interrupts(tmp_path):
    sim = runner.build_simulation(_short())
    calls = {"n": 0}

    def stop():
        calls["n"] += 1
        return calls["n"] > 50

    res = sim.run(should_stop=stop)
    assert not res.completed and res.stop_reason.startswith("interrupted at t = 0.5")
    # the 51st sample (t = 0.5 s) was complete when should_stop answered
    assert len(res.t) == 51 and np.all(np.isfinite(res.r_tilde))


def test_checkpoints_written_during_run(tmp_path):
    sc = _short(duration=1.0)
    sim = runner.build_simulation(sc)
    seen = []
    res = sim.run(on_checkpoint=lambda part: seen.append(len(part.t)), checkpoint_every_s=0.0)
    assert res.completed
    # how many fit depends on the wall time (at most ~1/6 of it goes to checkpoints): 100 on
    # a machine at load 4, 41 at load 12
    assert len(seen) >= 10 and seen == sorted(seen) and seen[-1] <= len(res.t)


@pytest.mark.parametrize("gap_s", [pytest.param(0.001, marks=pytest.mark.slow), 0.0])
def test_a_second_interrupt_right_after_the_first_loses_nothing(tmp_path, gap_s):
    """Two SIGINTs 1 ms apart (or at once): the second lands while the loop unwinds or the
    results are saved, and is held until they are on disk.
    """
    out = tmp_path / "run"
    proc = _start(out)
    _wait_for_checkpoint(proc, out)
    proc.send_signal(signal.SIGINT)
    time.sleep(gap_s)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 3, err
    summary, ts = _read(out)
    assert summary["completed"] is False
    assert summary["stop_reason"].startswith("interrupted at t = "), summary["stop_reason"]
    assert ts["t"][-1] == pytest.approx(summary["sim_time_s"])
