"""The command line: robots, run (with --set), plot, error reporting."""

from __future__ import annotations

import json
import subprocess
import sys

from conftest import EXAMPLES, ROOT

from mobman.cli import main


def test_robots_lists_every_bundled_robot(capsys):
    assert main(["robots", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    names = {r["name"] for r in rows}
    assert {"paper", "tiago", "ur5-unicycle", "panda-omni", "kinova-carlike"} <= names
    paper = next(r for r in rows if r["name"] == "paper")
    assert (paper["nq"], paper["nv"], paper["platform"]) == (6, 5, "unicycle")


def test_run_with_overrides_writes_the_outputs(tmp_path):
    out = tmp_path / "run"
    code = main(["run", str(EXAMPLES / "paper_experiment1.toml"), "--out", str(out), "--no-viz",
                 "--no-replay", "--quiet", "--allow-incomplete", "--set", "duration=2.0",
                 "--set", "dynamics.mode=fixed", "--set", "robots.0.label=leader"])
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["dynamics_mode"] == "fixed"
    assert summary["sim_time_s"] == 2.0
    assert "leader" in summary["velocity_error_rms"]
    assert (out / "timeseries.npz").exists()
    assert (out / "stroboscopic.png").exists()
    (out / "pose_errors.png").unlink()
    assert main(["plot", str(out)]) == 0
    assert (out / "pose_errors.png").exists()


def test_bad_scenario_value_is_a_clear_error(tmp_path, capsys):
    code = main(["run", str(EXAMPLES / "paper_experiment1.toml"), "--out", str(tmp_path),
                 "--set", "dynamics.mode=turbo"])
    assert code == 2
    err = capsys.readouterr().err
    assert "dynamics.mode" in err and "turbo" in err


def test_module_entry_point_runs():
    proc = subprocess.run([sys.executable, "-m", "mobman", "robots"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0
    assert "kinova-carlike" in proc.stdout
