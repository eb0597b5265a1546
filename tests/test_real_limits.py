"""Bounds against the process's real limits (rlimit, cgroup) rather than the machine's RAM,
element counts capped where a run folder is read, figures that survive huge finite values.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
import zipfile

import numpy as np
import pytest
from conftest import EXAMPLES, ROOT, experiment1_dict

from mobman.experiments.runner import run_scenario
from mobman.experiments.scenario import Scenario
from mobman.files import memory_available_bytes
from mobman.viz.figures import plot_run
from mobman.viz.figures.load import RunDataError, load_run


def _bomb(path, n_floats: int) -> None:
    """An .npz whose one array declares n_floats float64 (zeros, deflated: a few MB)."""
    header = {"descr": "<f8", "fortran_order": False, "shape": (n_floats,)}
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z, z.open("t.npy", "w",
                                                                        force_zip64=True) as f:
        np.lib.format.write_array_header_1_0(f, header)
        chunk = bytes(1 << 20)
        for _ in range(n_floats * 8 // len(chunk)):
            f.write(chunk)


def test_the_available_memory_follows_the_rlimit():
    code = ("import resource; from mobman.files import memory_available_bytes as m; "
            "a = m(); resource.setrlimit(resource.RLIMIT_AS, (3 << 30, resource.RLIM_INFINITY));"
            " b = m(); print(a, b)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, timeout=60, check=True).stdout.split()
    before, after = int(out[0]), int(out[1])
    assert after < 3 << 30 and after <= before
    assert memory_available_bytes() > 0


def test_a_small_file_that_would_outgrow_the_rlimit_is_refused(tmp_path):
    _bomb(tmp_path / "timeseries.npz", 100_000_000)  # 800 MB declared, ~1 MB on disk
    assert (tmp_path / "timeseries.npz").stat().st_size < 10 << 20
    code = ("import resource, sys; resource.setrlimit(resource.RLIMIT_AS, (2 << 30, "
            "resource.RLIM_INFINITY)); from mobman.viz.figures.load import load_run, "
            "RunDataError\ntry:\n load_run(sys.argv[1])\nexcept RunDataError as e:\n "
            "print('refused', e)\n")
    proc = subprocess.run([sys.executable, "-c", code, str(tmp_path)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.stdout.startswith("refused"), (proc.stdout, proc.stderr[-2000:])
    assert "would take" in proc.stdout


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "r"
    sc = Scenario.from_dict(experiment1_dict(duration=1.0), "lim", EXAMPLES)
    run_scenario(sc, out, plots=False, replay=False)
    return out


def _rewrite(src, dst, change):
    dst.mkdir(exist_ok=True)
    for name in ("scene.json", "summary.json"):
        (dst / name).write_bytes((src / name).read_bytes())
    with np.load(src / "timeseries.npz") as data:
        arrays = {k: data[k] for k in data.files}
    change(arrays)
    np.savez(dst / "timeseries.npz", **arrays)


KEYS = ["r", "r_tilde", "h", "h_desired", "robot0_q", "robot1_v", "robot2_chi_hat",
        "robot0_v_ref", "min_clearance", "t"]


@pytest.mark.parametrize("value", [1e308, -1.7e308, 1e200])
def test_figures_survive_huge_finite_values(run_dir, tmp_path, value):
    def change(arrays):
        for j, key in enumerate(KEYS):
            a = arrays[key].astype(float)
            flat = a.reshape(-1)
            flat[j % 5 :: max(1, flat.size // 7)] = value if key != "t" else flat[-1]
            arrays[key] = a

    _rewrite(run_dir, tmp_path / "huge", change)
    paths = plot_run(tmp_path / "huge")
    assert paths and all(p.stat().st_size > 0 for p in paths)


@pytest.mark.parametrize("n", [10_001, 200_000])
def test_too_many_obstacles_in_scene_json_are_refused_quickly(run_dir, tmp_path, n):
    dst = tmp_path / "many"
    _rewrite(run_dir, dst, lambda a: None)
    scene = json.loads((dst / "scene.json").read_text())
    scene["obstacles"] = [{"kind": "cylinder", "center": [0.0, 0.0], "radius": 0.1,
                           "height": 1.0}] * n
    (dst / "scene.json").write_text(json.dumps(scene))
    t0 = time.monotonic()
    with pytest.raises(RunDataError, match="obstacles"):
        load_run(dst)
    assert time.monotonic() - t0 < 10.0


def test_sweep_box_plots_leave_out_huge_metrics(tmp_path):
    from mobman.experiments.sweep import load_sweep
    from mobman.experiments.sweep.figures import _box_figure
    from mobman.experiments.sweep.results import RunRecord

    plan = load_sweep({"base": str(EXAMPLES / "paper_experiment1.toml"),
                       "axes": {"seed": [1, 2, 3]}})
    records = [RunRecord(run.index, run.run_id, dict(run.values), "ok", "",
                         {"rms_x": [1e308, 0.1, 1.7e308][k], "rms_y": 0.2})
               for k, run in enumerate(plan.runs)]
    assert _box_figure(plan, records, "rms", tmp_path / "box.png") in (True, False)
    assert (tmp_path / "box.png").exists()
