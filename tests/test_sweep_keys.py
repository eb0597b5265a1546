"""Campaign keys and schema: a run's key hashes every file its scenario references (the
URDF and its meshes), every key ``--set`` takes can be swept, a DONE marker of the wrong
shape is run again, planning shows progress.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from conftest import EXAMPLES

from mobman.errors import ScenarioError
from mobman.experiments.sweep import DONE_MARKER, load_sweep, run_sweep
from mobman.robots.catalog import bundled_spec

EXP1 = str(EXAMPLES / "paper_experiment1.toml")


def quick_runner(scenario, out_dir, *, live=False, replay=True, plots=True, progress=False):
    """A stand-in for run_scenario: the summary only."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = {"completed": True, "formation_error": {"rms": {"x": 0.1}},
               "velocity_error_rms": {"a": 0.1}, "seed": scenario.data["seed"]}
    (out / "summary.json").write_text(json.dumps(summary))
    return summary


def _robot_copy(tmp_path) -> tuple[Path, list[Path]]:
    """A copy of the paper robot's URDF and its meshes in tmp_path/robot."""
    spec = bundled_spec("ur5-unicycle")
    src = Path(spec.urdf)
    from mobman.robots.urdf_check import read_urdf

    info = read_urdf(src, spec.package_dirs, check_meshes=False)
    dst = tmp_path / "robot"
    dst.mkdir()
    text = src.read_text()
    meshes = []
    for j, mesh in enumerate(info.meshes[:3]):
        local = dst / f"m{j}{Path(mesh).suffix}"
        shutil.copy(mesh, local)
        meshes.append(local)
    (dst / "r.urdf").write_text(text)
    return dst / "r.urdf", [Path(m) for m in info.meshes]


def _sweep(urdf: Path, pkg: list[str]) -> dict:
    model = {"robot": "ur5-unicycle", "urdf": str(urdf), "package_dirs": pkg}
    return {"base": EXP1, "axes": {"seed": [1, 2]},
            "set": {"duration": 1.0, "robots.0.model": model}}


def _reused(res) -> list[bool]:
    return [r.reused for r in res.records]


def test_a_changed_urdf_or_mesh_runs_the_runs_again(tmp_path):
    spec = bundled_spec("ur5-unicycle")
    urdf = tmp_path / "r.urdf"
    shutil.copy(spec.urdf, urdf)
    pkg = [str(p) for p in spec.package_dirs]
    sweep = _sweep(urdf, pkg)
    out = tmp_path / "c"
    kw = {"workers": 1, "runner": quick_runner, "progress": False, "plots": False}
    assert _reused(run_sweep(sweep, out, **kw)) == [False, False]
    assert _reused(run_sweep(sweep, out, **kw)) == [True, True]
    urdf.write_text(urdf.read_text() + "\n<!-- edited -->\n")
    assert _reused(run_sweep(sweep, out, **kw)) == [False, False]
    assert _reused(run_sweep(sweep, out, **kw)) == [True, True]


def test_the_key_covers_the_meshes(tmp_path, monkeypatch):
    import mobman.experiments.sweep.runs as runs

    spec = bundled_spec("ur5-unicycle")
    from mobman.robots.urdf_check import read_urdf

    meshes = read_urdf(spec.urdf, spec.package_dirs, check_meshes=False).meshes
    assert meshes
    data = {"robots": [{"model": {"robot": "ur5-unicycle"}}]}
    before = runs._files_digest(data, tmp_path, {})
    real = runs._file_sha
    target = str(meshes[-1])
    monkeypatch.setattr(runs, "_file_sha",
                        lambda p: b"changed" if str(p) == target else real(p))
    assert runs._files_digest(data, tmp_path, {}) != before


@pytest.mark.parametrize("key,values,kind", [
    ("trajectory.size", [1.0, 1.5], "lemniscate"), ("trajectory.period", [80.0, 90.0],
                                                    "lemniscate"),
    ("trajectory.radius", [2.0, 2.5], "circle"), ("trajectory.x_speed", [0.1, 0.2], "paper"),
])
def test_trajectory_parameters_can_be_swept(key, values, kind):
    plan = load_sweep({"base": EXP1, "set": {"trajectory.kind": kind}, "axes": {key: values}})
    assert len(plan.runs) == 2


def test_a_misspelt_trajectory_key_is_still_refused():
    with pytest.raises(ScenarioError, match="unknown scenario key"):
        load_sweep({"base": EXP1, "axes": {"trajectory.sise": [1.0, 2.0]}})


@pytest.mark.parametrize("metrics", [[1, 2], 3, "x", {"a": [1]}, {"a": {"b": 1}}])
def test_a_done_marker_of_the_wrong_shape_is_run_again(tmp_path, metrics):
    sweep = {"base": EXP1, "axes": {"seed": [1]}, "set": {"duration": 1.0}}
    kw = {"workers": 1, "runner": quick_runner, "progress": False, "plots": False}
    out = tmp_path / "c"
    run_sweep(sweep, out, **kw)
    marker = next((out / "runs").iterdir()) / DONE_MARKER
    done = json.loads(marker.read_text())
    done["metrics"] = metrics
    marker.write_text(json.dumps(done))
    assert _reused(run_sweep(sweep, out, **kw)) == [False]


def test_planning_reports_progress(tmp_path, capsys):
    sweep = {"base": EXP1, "axes": {"seed": {"start": 1, "stop": 300, "step": 1}},
             "set": {"duration": 1.0}}
    run_sweep(sweep, tmp_path / "c", workers=1, runner=quick_runner, progress=True,
              plots=False)
    out = capsys.readouterr()
    assert "planning" in out.out + out.err and "runs' scenarios" in out.out + out.err
