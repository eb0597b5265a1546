"""Tests of mobman.experiments.sweep: plan expansion, validation, failures, resume, local vs
Dask."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mobman.errors import MobmanError, ScenarioError
from mobman.experiments.scenario import parse_value
from mobman.experiments.sweep import (
    DONE_MARKER,
    headline_metrics,
    load_sweep,
    read_results,
    run_sweep,
)
from mobman.experiments.sweep.plan import _expand_range, _override

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "examples" / "paper_experiment1.toml"
TESTS = Path(__file__).resolve().parent
VARS = ("x", "y", "psi", "p", "q", "beta", "z1", "z2", "z3")
# Real runs: 1 s of the paper experiment (about 1 s of wall time each).
SHORT = {"duration": 1.0, "analysis.transient_s": 0.5}


# ---------------------------------------------------------------------------------------
# Fake runners (module level: picklable for worker processes and importable by subprocesses)
# ---------------------------------------------------------------------------------------


def fake_runner(scenario, out_dir, *, live=False, replay=True, plots=True, progress=False):
    """Deterministic stand-in for run_scenario; logs each call to <campaign>/calls.log."""
    out = Path(out_dir)
    campaign = out.parent.parent
    with (campaign / "calls.log").open("a") as f:
        f.write(f"{out.name} start\n")
    time.sleep(float(os.environ.get("MOBMAN_TEST_SLEEP", "0")))
    d = scenario.data
    seed = d["seed"]
    gain = {"off": 3.0, "fixed": 2.0, "adaptive": 1.0}[d["dynamics"]["mode"]]
    rms = {v: gain * d["dynamics"]["parameter_error"] + 0.01 * seed + 0.001 * i
           for i, v in enumerate(VARS)}
    summary = {
        "formation_error": {"rms": rms, "max_after_transient": {v: 2 * x for v, x in rms.items()},
                            "final": rms},
        "velocity_error_rms": {"R1": gain, "R2": gain + 1.0, "R3": gain + 2.0},
        "transient_s": 0.5, "n_robots": 3, "sim_time_s": d["duration"], "wall_time_s": 0.1,
        "real_time_factor": 10.0, "completed": seed != 13, "stop_reason": "" if seed != 13
        else "formation degenerated",
    }
    if d["kinematic"]["K"] == 99.0:
        raise RuntimeError("boom")
    (out / "summary.json").write_text(json.dumps(summary))
    with (campaign / "calls.log").open("a") as f:
        f.write(f"{out.name} end\n")
    return summary


def _calls(campaign: Path, what: str = "start") -> list[str]:
    path = campaign / "calls.log"
    if not path.exists():
        return []
    return [line.split()[0] for line in path.read_text().splitlines() if line.endswith(what)]


def _sweep(axes, **extra):
    return {"base": str(BASE), "set": dict(SHORT), "axes": axes, **extra}


# ---------------------------------------------------------------------------------------
# Plan expansion
# ---------------------------------------------------------------------------------------


def test_product_order_and_run_ids():
    """Every combination is one run, first axis outermost; ids are readable and unique."""
    plan = load_sweep(_sweep({"dynamics.mode": ["off", "fixed", "adaptive"], "seed": [1, 2, 3]}))
    assert len(plan.runs) == 9
    assert plan.runs[3].run_id == "0003-dynamics.mode=fixed-seed=1"
    assert plan.runs[3].values == {"dynamics.mode": "fixed", "seed": 1}
    assert plan.runs[3].overrides[-2:] == ('dynamics.mode="fixed"', "seed=1")
    assert len({r.run_id for r in plan.runs}) == 9
    assert load_sweep(_sweep({"dynamics.mode": ["off", "fixed", "adaptive"],
                              "seed": [1, 2, 3]})).runs == plan.runs  # stable


def test_zip_set_and_repeats():
    """A zip group advances together; repeats adds seeds seed0..seed0+N-1 from [set]."""
    plan = load_sweep({"base": str(BASE), "set": {**SHORT, "seed": 7}, "repeats": 3,
                       "axes": {"dynamics.mode": ["off", "adaptive"]},
                       "zip": [{"kinematic.K": [0.5, 1.0], "kinematic.L_K": [0.25, 0.5]}]})
    assert len(plan.runs) == 2 * 2 * 3
    assert [d.field for d in plan.dimensions] == ["axes.dynamics.mode", "zip[0]", "repeats"]
    pairs = {(r.values["kinematic.K"], r.values["kinematic.L_K"]) for r in plan.runs}
    assert pairs == {(0.5, 0.25), (1.0, 0.5)}
    assert sorted({r.values["seed"] for r in plan.runs}) == [7, 8, 9]
    assert all("seed=7" not in r.overrides[:-1] for r in plan.runs)  # [set] seed replaced
    assert plan.runs[0].overrides[0] == "duration=1.0"


def test_ranges_closed_forms():
    """Ranges: linspace with exact end points, inclusive step ranges, integers stay ints."""
    assert _expand_range({"start": 0.1, "stop": 0.5, "num": 3}, "f", "s") == [0.1, 0.3, 0.5]
    assert _expand_range({"start": 1, "stop": 5, "step": 1}, "f", "s") == [1, 2, 3, 4, 5]
    assert _expand_range({"start": 1, "stop": 5, "num": 3}, "f", "s") == [1, 3, 5]
    assert _expand_range({"start": 5, "stop": 1, "step": -2}, "f", "s") == [5, 3, 1]
    assert _expand_range({"start": 0, "stop": 1, "step": 0.25}, "f", "s") == \
        [0.0, 0.25, 0.5, 0.75, 1.0]
    assert _expand_range({"start": 0.0, "stop": 1.0, "step": 0.3}, "f", "s") == \
        [0.0, 0.3, 0.6, 0.9]
    assert _expand_range({"start": 2.5, "stop": 9, "num": 1}, "f", "s") == [2.5]


@settings(max_examples=100, deadline=None)
@given(start=st.floats(-100, 100), length=st.floats(0, 100), step=st.floats(0.01, 10),
       down=st.booleans())
def test_step_range_property(start, length, step, down):
    """A step range stays within [start, stop], has equal spacing and ends < 1 step from stop."""
    sign = -1.0 if down else 1.0
    stop = start + sign * length
    values = _expand_range({"start": start, "stop": stop, "step": sign * step}, "f", "s")
    assert math.isclose(values[0], start, rel_tol=1e-11, abs_tol=1e-9)
    lo, hi = min(start, stop), max(start, stop)
    tol = 1e-9 * (1 + abs(start) + abs(stop))
    assert all(lo - tol <= v <= hi + tol for v in values)
    assert abs(stop - values[-1]) < step + tol
    assert len(values) == math.floor(length / step + 1e-9) + 1


@settings(max_examples=100, deadline=None)
@given(value=st.one_of(st.text(max_size=20), st.integers(-10**12, 10**12), st.booleans(),
                       st.floats(allow_nan=False, allow_infinity=False),
                       st.lists(st.integers(-5, 5), max_size=4)))
def test_override_round_trip(value):
    """The scenario loader parses every override we write back to the same value."""
    key, text = _override("a.b", value).split("=", 1)
    assert key == "a.b"
    parsed = parse_value(text.strip())
    assert parsed == value and type(parsed) is type(value)


def test_headline_metrics():
    """Headline metrics: per-variable rms/max and the mean of the robots' velocity errors."""
    m = headline_metrics({"formation_error": {"rms": {"x": 1.0}, "max_after_transient":
                                              {"x": 2.0}}, "velocity_error_rms":
                          {"R1": 1.0, "R2": 2.0}, "wall_time_s": 3.0, "completed": True})
    assert m == {"rms_x": 1.0, "max_after_transient_x": 2.0, "velocity_error_rms_mean": 1.5,
                 "velocity_error_rms_R1": 1.0, "velocity_error_rms_R2": 2.0,
                 "wall_time_s": 3.0, "completed": True}


# ---------------------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------------------

BAD = [
    ({"axis": {}}, "axis"),
    ({"base": None}, "base"),
    ({"base": "no/such/scenario.toml"}, "base"),
    ({"plots": "yes"}, "plots"),
    ({"set": [1]}, "set"),
    ({"set": {"bad key": 1}}, "set.bad key"),
    ({"axes": {"seed": 3}}, "axes.seed"),
    ({"axes": {"seed": []}}, "axes.seed"),
    ({"axes": {"dynamics..mode": ["off"]}}, "axes.dynamics..mode"),
    ({"axes": {"seed": {"start": 1, "stop": 3, "num": 3, "step": 1}}}, "axes.seed"),
    ({"axes": {"seed": {"start": 1}}}, "axes.seed.stop"),
    ({"axes": {"seed": {"start": 1, "stop": 3, "by": 1}}}, "axes.seed.by"),
    ({"axes": {"seed": {"start": 1, "stop": 3, "step": -1}}}, "axes.seed.step"),
    ({"axes": {"seed": {"start": 1, "stop": 3, "num": 0}}}, "axes.seed.num"),
    ({"axes": {"dynamics.parameter_error": [0.1, float("nan")]}},
     "axes.dynamics.parameter_error"),
    ({"zip": [{"seed": [1, 2], "dynamics.mode": ["off"]}]}, "zip[0]"),
    ({"zip": [{}]}, "zip[0]"),
    ({"zip": {"seed": [1]}}, "zip"),
    ({"axes": {"duration": [1.0, 2.0]}}, "axes.duration"),  # also in [set]
    ({"set": {**SHORT, "dynamics": {"mode": "off"}}, "axes": {"dynamics.mode": ["off"]}},
     "axes.dynamics.mode"),
    ({"axes": {"seed": [1]}, "zip": [{"seed": [2]}]}, "zip[0].seed"),
    ({"repeats": 0}, "repeats"),
    ({"repeats": 2, "axes": {"seed": [1, 2]}}, "repeats"),
    ({"set": {**SHORT, "duration": -1.0}}, "set.duration"),
    ({"set": {"duration": 5.0, "analysis.transient_s": 5.0}}, "set.analysis.transient_s"),
]


@pytest.mark.parametrize(("patch", "field"), BAD, ids=[f for _, f in BAD])
def test_validation_names_the_field(patch, field):
    """Every invalid sweep raises ScenarioError whose field names the offending key."""
    data = {"base": str(BASE), "set": dict(SHORT), **patch}
    if data["base"] is None:
        del data["base"]
    with pytest.raises(ScenarioError) as info:
        load_sweep(data)
    assert info.value.field == field, str(info.value)


def test_validation_of_files(tmp_path):
    """A bad TOML file names 'sweep'; a base relative to the sweep file is found."""
    bad = tmp_path / "bad.toml"
    bad.write_text("base = [\n")
    with pytest.raises(ScenarioError) as info:
        load_sweep(bad)
    assert info.value.field == "sweep"
    (tmp_path / "scen.toml").write_text(BASE.read_text())
    good = tmp_path / "sub" / "s.toml"
    good.parent.mkdir()
    good.write_text('base = "../scen.toml"\n[set]\nduration = 2.0\n"analysis.transient_s" = 1.0'
                    '\n[axes]\nseed = [1, 2]\n')
    plan = load_sweep(good)
    assert plan.base == (tmp_path / "scen.toml").resolve() and len(plan.runs) == 2
    with pytest.raises(MobmanError):
        run_sweep(good, tmp_path / "out", workers=0, runner=fake_runner)


# ---------------------------------------------------------------------------------------
# Failures and resume (fake runner, in process)
# ---------------------------------------------------------------------------------------


def test_failures_are_recorded_and_others_finish(tmp_path):
    """An exception or completed == false is a failed row with its error; the rest is ok."""
    sweep = _sweep({"seed": [1, 13]}, zip=[{"kinematic.K": [1.0, 99.0]}])
    res = run_sweep(sweep, tmp_path, workers=1, runner=fake_runner, progress=False)
    by_id = {r.run_id: r for r in res.records}
    assert len(by_id) == 4 and res.n_ok == 1 and res.n_failed == 3
    rows = {row["run_id"]: row for row in read_results(res.results_csv)}
    ok = rows["0000-seed=1-kinematic.K=1.0"]
    assert ok["status"] == "ok" and ok["error"] == ""
    assert ok["rms_x"] == pytest.approx(1.0 * 0.3 + 0.01)  # adaptive, 30 %, seed 1
    assert ok["velocity_error_rms_mean"] == pytest.approx(2.0)
    boom = rows["0001-seed=1-kinematic.K=99.0"]
    assert boom["status"] == "failed" and boom["error"] == "RuntimeError: boom"
    assert "Traceback" in (tmp_path / "runs" / boom["run_id"] / "error.txt").read_text()
    stopped = rows["0002-seed=13-kinematic.K=1.0"]
    assert stopped["status"] == "failed"
    assert stopped["error"] == "not completed: formation degenerated"
    assert stopped["rms_x"] == pytest.approx(0.3 + 0.13)  # metrics of a stopped run are kept
    assert [p.name for p in res.plots] == ["rms_box.png", "max_after_transient_box.png"]
    assert all(p.stat().st_size > 1000 for p in res.plots)
    # Started again: nothing runs; --retry-failed runs the failed ones only.
    n_calls = len(_calls(tmp_path))
    again = run_sweep(sweep, tmp_path, workers=1, runner=fake_runner, plots=False)
    assert again.n_skipped == 4 and len(_calls(tmp_path)) == n_calls
    assert [r.status for r in again.records] == [r.status for r in res.records]
    retried = run_sweep(sweep, tmp_path, workers=1, runner=fake_runner, retry_failed=True,
                        plots=False)
    assert sorted(_calls(tmp_path)[n_calls:]) == sorted(
        r.run_id for r in res.records if not r.ok)
    assert retried.n_skipped == 1


def test_changed_overrides_rerun(tmp_path):
    """A DONE marker whose overrides differ from the plan's does not count as finished."""
    run_sweep(_sweep({"seed": [1, 2]}), tmp_path, workers=1, runner=fake_runner, plots=False)
    sweep = _sweep({"seed": [1, 2]})
    sweep["set"]["duration"] = 2.0
    res = run_sweep(sweep, tmp_path, workers=1, runner=fake_runner, plots=False)
    assert res.n_skipped == 0 and len(_calls(tmp_path)) == 4


def test_killed_campaign_resumes(tmp_path):
    """SIGKILL after the first runs finished; started again, only the rest is run."""
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(f'base = "{BASE.as_posix()}"\n[set]\nduration = 1.0\n'
                     '"analysis.transient_s" = 0.5\n[axes]\n'
                     '"dynamics.mode" = ["off", "adaptive"]\nseed = [1, 2, 3]\n')
    out = tmp_path / "out"
    code = (f"import sys; sys.path.insert(0, {str(TESTS)!r}); from test_sweep import fake_runner;"
            "from mobman.experiments.sweep import run_sweep; "
            f"run_sweep({str(sweep)!r}, {str(out)!r}, "
            "workers=1, runner=fake_runner, progress=False)")
    env = {**os.environ, "MOBMAN_TEST_SLEEP": "0.4"}
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, cwd=ROOT)
    try:
        deadline = time.monotonic() + 60
        while len(list(out.glob(f"runs/*/{DONE_MARKER}"))) < 2:
            assert proc.poll() is None, "the campaign ended before it was killed"
            assert time.monotonic() < deadline, "no run finished in time"
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    finished = {p.parent.name for p in out.glob(f"runs/*/{DONE_MARKER}")}
    assert 2 <= len(finished) < 6
    rows_before = read_results(out / "results.csv")
    assert {r["run_id"] for r in rows_before} <= finished  # the CSV never runs ahead
    started_before = _calls(out)
    res = run_sweep(sweep, out, workers=1, runner=fake_runner, progress=False, plots=False)
    resumed = _calls(out)[len(started_before):]
    assert res.n_skipped == len(finished) and res.n_ok == 6
    assert not set(resumed) & finished  # the runner was not called again for them
    assert sorted(set(resumed) | finished) == sorted(r.run_id for r in res.plan.runs)
    rows = read_results(out / "results.csv")
    assert [r["index"] for r in rows] == list(range(6))
    assert all(r["status"] == "ok" for r in rows)


# ---------------------------------------------------------------------------------------
# Real runs: worker processes vs Dask
# ---------------------------------------------------------------------------------------

REAL = _sweep({"dynamics.mode": ["adaptive", "bogus"]})
TIMING = {"wall_time_s", "real_time_factor"}


def _metric_rows(csv_path):
    with open(csv_path, newline="") as f:
        return [{k: v for k, v in row.items() if k not in TIMING} for row in csv.DictReader(f)]


@pytest.fixture(scope="module")
def local_campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    return run_sweep(REAL, out, workers=2, progress=False, plots=False)


def test_real_runs_with_a_failing_one(local_campaign):
    """With the real runner an invalid override fails its run only; summaries exist."""
    res = local_campaign
    status = {r.values["dynamics.mode"]: r for r in res.records}
    assert status["adaptive"].ok
    assert not status["bogus"].ok
    assert status["bogus"].error.startswith("ScenarioError") and "bogus" in \
        status["bogus"].error
    for mode in ("adaptive",):
        run_dir = res.out_dir / "runs" / status[mode].run_id
        summary = json.loads((run_dir / "summary.json").read_text())
        assert summary["dynamics_mode"] == mode
        m = status[mode].metrics
        assert set(VARS) <= {k.removeprefix("rms_") for k in m if k.startswith("rms_")}
        assert all(math.isfinite(m[f"rms_{v}"]) for v in VARS)
        assert m["rms_x"] == summary["formation_error"]["rms"]["x"]


def test_dask_matches_local(local_campaign, tmp_path):
    """The same sweep on a 2-worker loopback Dask cluster gives identical metrics."""
    pytest.importorskip("distributed", reason="dask[distributed] is not installed "
                        "(pip install 'mobman[cluster]'); Dask part skipped")
    res = run_sweep(REAL, tmp_path, dask="local", workers=2, progress=False, plots=False)
    assert [r.status for r in res.records] == [r.status for r in local_campaign.records]
    assert _metric_rows(res.results_csv) == _metric_rows(local_campaign.results_csv)


def test_dask_scheduler_address(tmp_path):
    """dask=<address> connects to a running scheduler; the fake runner's rows come back."""
    distributed = pytest.importorskip("distributed", reason="dask[distributed] is not "
                                      "installed; Dask part skipped")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        res = run_sweep(_sweep({"seed": [1, 2]}), tmp_path, dask=cluster.scheduler_address,
                        runner=fake_runner, progress=False, plots=False)
    assert [r.status for r in res.records] == ["ok", "ok"]
    assert [r.metrics["rms_x"] for r in res.records] == pytest.approx([0.31, 0.32])
    assert all((tmp_path / "runs" / r.run_id / DONE_MARKER).is_file() for r in res.records)


def test_missing_dask_is_a_clear_error(tmp_path, monkeypatch):
    """Without dask.distributed, --dask raises a MobmanError that names the extra."""
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(MobmanError, match=r"mobman\[cluster\]"):
        run_sweep(_sweep({"seed": [1]}), tmp_path, dask="local", runner=fake_runner)


def test_cli_reports_invalid_sweep(tmp_path, capsys):
    """``mobman sweep`` exits with 2 and names the field of an invalid sweep file."""
    from mobman.experiments.sweep import main

    bad = tmp_path / "s.toml"
    bad.write_text(f'base = "{BASE.as_posix()}"\n[axes]\nseed = []\n')
    assert main([str(bad), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    assert "[axes.seed] empty list" in capsys.readouterr().err
