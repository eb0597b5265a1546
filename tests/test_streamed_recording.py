"""A long run's recording streams to disk (issue 17, class 3): with a recording folder and a
recording above ``STREAM_ABOVE_BYTES``, the results' arrays are disk-backed files, the numbers
are those of the in-memory run, and the files go when closed; the bound is then the free disk."""

from __future__ import annotations

import collections

import numpy as np
import pytest

import mobman.world.simulation as simulation
from mobman.errors import MobmanError, SimulationError
from mobman.experiments.build import build_simulation
from mobman.experiments.scenario import load_scenario
from tests.conftest import EXAMPLES

EXP1 = EXAMPLES / "paper_experiment1.toml"
SHORT = ["duration=2.0", "analysis.transient_s=0.5"]


def _sim(recording_dir=None, sets=SHORT):
    sim = build_simulation(load_scenario(EXP1, sets))
    if recording_dir is None:
        return sim
    return simulation.Simulation(sim.team, sim.plant, sim.duration, sim.faults, sim.payload,
                                 sim.environment, recording_dir=recording_dir)


def test_a_streamed_recording_equals_the_in_memory_one(tmp_path, monkeypatch):
    memory = _sim().run()
    monkeypatch.setattr(simulation, "STREAM_ABOVE_BYTES", 0)
    folder = tmp_path / ".recording"
    sim = _sim(folder)
    assert sim.recording_dir == folder
    res = sim.run()
    assert res.completed
    spill = res.info["recording"]
    assert isinstance(res.q[0], np.memmap) and isinstance(res.t, np.memmap)
    assert len(spill.paths) > 10 and all(p.parent == folder for p in spill.paths)
    np.testing.assert_array_equal(res.t, memory.t)
    np.testing.assert_array_equal(res.r_tilde, memory.r_tilde)
    for a, b in zip(res.v_ref, memory.v_ref, strict=True):
        np.testing.assert_array_equal(a, b)
    spill.close()
    assert not list(folder.iterdir())


def test_a_small_recording_stays_in_memory(tmp_path):
    sim = _sim(tmp_path / ".recording")
    assert sim.recording_dir is None
    res = sim.run()
    assert not isinstance(res.t, np.memmap) and "recording" not in res.info


def test_the_bound_of_a_streamed_recording_is_the_free_disk(tmp_path, monkeypatch):
    Usage = collections.namedtuple("Usage", "total used free")
    monkeypatch.setattr(simulation.shutil, "disk_usage", lambda p: Usage(1 << 40, 0, 1 << 20))
    with pytest.raises(SimulationError, match=r"free on .*: shorten the run \(duration\)"):
        _sim(tmp_path / ".recording", ["duration=2000"])
    # without a folder, the same run is bounded by the memory only (and fits)
    assert _sim(None, ["duration=2000"]).recording_dir is None


def test_a_run_too_large_for_the_memory_names_the_way_out(monkeypatch):
    monkeypatch.setattr(simulation, "memory_budget_bytes", lambda: 1 << 20)
    with pytest.raises(MobmanError, match="recording_dir"):  # the builder names the field
        _sim(None, ["duration=2000"])


def test_disk_arrays_never_write_through_a_planted_link(tmp_path):
    from mobman.world.recorder import DiskArrays

    target = tmp_path / "outside"
    target.write_bytes(b"keep")
    folder = tmp_path / "rec"
    folder.mkdir()
    (folder / "array0.f64").symlink_to(target)
    with pytest.raises(OSError):
        DiskArrays(folder).new((10,), np.nan)
    assert target.read_bytes() == b"keep"


def test_mobman_run_streams_into_the_run_folder_and_cleans_up(tmp_path, monkeypatch):
    from mobman import cli

    argv = ["run", str(EXP1), "--no-plots", "--no-replay", "--quiet", "--allow-incomplete",
            "--set", "duration=1.0"]
    assert cli.main([*argv, "--out", str(tmp_path / "memory")]) == 0
    monkeypatch.setattr(simulation, "STREAM_ABOVE_BYTES", 0)
    out = tmp_path / "streamed"
    assert cli.main([*argv, "--out", str(out)]) == 0
    assert not (out / ".recording").exists()  # the stream is gone once saved
    a, b = np.load(tmp_path / "memory" / "timeseries.npz"), np.load(out / "timeseries.npz")
    assert a.files == b.files
    for name in a.files:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
