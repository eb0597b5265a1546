"""Readers of untrusted files: special files, nesting bombs, decompression bombs."""

from __future__ import annotations

import io
import os
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from conftest import EXAMPLES

from mobman.errors import ScenarioError
from mobman.experiments.scenario import read_toml
from mobman.experiments.sweep import load_sweep
from mobman.files import UnsafeFileError, check_npz, loads_json, read_regular


def test_a_device_is_refused_before_it_is_read() -> None:
    with pytest.raises(ScenarioError, match="not a regular file"):
        read_toml("/dev/zero")


def test_a_fifo_is_refused_without_blocking(tmp_path) -> None:
    fifo = tmp_path / "scenario.toml"
    os.mkfifo(fifo)
    code = ("import sys; from mobman.experiments.scenario import read_toml\n"
            "try:\n    read_toml(sys.argv[1])\nexcept Exception as e:\n    print(e)\n")
    out = subprocess.run([sys.executable, "-c", code, str(fifo)], capture_output=True,
                         text=True, timeout=60)
    assert "not a regular file" in out.stdout, out


def test_deeply_nested_toml_is_an_error(tmp_path) -> None:
    p = tmp_path / "deep.toml"
    p.write_text("x = " + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(ScenarioError, match="nested too deeply|not valid TOML"):
        read_toml(p)
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(f'base = "{EXAMPLES / "paper_experiment1.toml"}"\n' + "x = "
                     + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(ScenarioError, match="nested too deeply|invalid TOML"):
        load_sweep(sweep)


def test_deeply_nested_json_is_an_error() -> None:
    with pytest.raises(ValueError, match="nested too deeply"):
        loads_json("[" * 100_000 + "]" * 100_000)


def test_read_regular_bounds_the_size(tmp_path) -> None:
    p = tmp_path / "big"
    p.write_bytes(b"x" * 100)
    assert read_regular(p, 100) == b"x" * 100
    with pytest.raises(UnsafeFileError, match="too large"):
        read_regular(p, 99)


def _bomb(path, shape) -> None:
    """An npz whose one array declares ``shape`` (zeros compress to almost nothing)."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False,
                                               "shape": shape})
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("t.npy", buf.getvalue() + b"\0" * 1024)


def test_a_decompression_bomb_is_refused_before_numpy_reads_it(tmp_path) -> None:
    p = tmp_path / "timeseries.npz"
    _bomb(p, (10**9,))
    with pytest.raises(UnsafeFileError, match="would take"):
        check_npz(p, 1 << 30)
    from mobman.viz.figures import RunDataError, load_run

    with pytest.raises(RunDataError, match="would take"):
        load_run(tmp_path)


def test_a_real_run_passes_the_npz_check(tmp_path) -> None:
    np.savez_compressed(tmp_path / "a.npz", t=np.arange(10.0), r=np.zeros((10, 9)))
    check_npz(tmp_path / "a.npz", 1 << 20)
    with pytest.raises(UnsafeFileError, match="not a readable"):
        (tmp_path / "b.npz").write_bytes(b"not a zip")
        check_npz(tmp_path / "b.npz", 1 << 20)
