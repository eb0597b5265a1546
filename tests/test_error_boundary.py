"""The error boundary of the entry points: every failure leaves as one line naming what
failed, with the documented exit code (2 bad input or refused resource, 1 a bug), and the run
folder stays consistent.
"""

from __future__ import annotations

import errno
import json
import socket
import threading

import pytest
from conftest import EXAMPLES

from mobman import cli
from mobman.boundary import as_mobman_error, boundary
from mobman.errors import InternalError, MobmanError, ResourceError
from mobman.experiments.run_folder import MANIFEST
from mobman.files import UnsafeFileError

EXP1 = str(EXAMPLES / "paper_experiment1.toml")
SHORT = ("--set", "duration=0.3", "--no-replay", "--no-plots", "--quiet")


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("mobman: error: ")
    return err[0]


@pytest.mark.parametrize("exc", [
    OSError(errno.ENOSPC, "No space left on device", "/x/summary.json"),
    OSError(errno.EROFS, "Read-only file system", "/x"),
    OSError(errno.ENAMETOOLONG, "File name too long", "/" + "a" * 300),
    OSError(errno.EBUSY, "Device or resource busy", "/mnt", "/mnt2"),
    MemoryError(),
    RecursionError("maximum recursion depth exceeded"),
])
def test_refused_resources_are_input_errors_naming_the_cause(exc):
    err = as_mobman_error(exc, "writing the run")
    assert isinstance(err, MobmanError) and not isinstance(err, InternalError)
    assert str(err).startswith("writing the run: ")
    if isinstance(exc, OSError):
        assert isinstance(err, ResourceError) and exc.strerror in str(err)
        assert str(exc.filename) in str(err)


@pytest.mark.parametrize("exc", [ZeroDivisionError("x"), KeyError("k"), TypeError("t"),
                                 ValueError("bad\nmultiline"), AttributeError("a")])
def test_anything_else_is_a_bug_with_its_traceback_logged(exc, tmp_path):
    with pytest.raises(InternalError) as info, boundary("doing y", tmp_path):
        raise exc
    err = info.value
    assert "a bug" in str(err) and type(exc).__name__ in str(err) and "\n" not in str(err)
    assert err.log_path == tmp_path / "error.log"
    assert "Traceback" in err.log_path.read_text()


def test_unsafe_files_are_mobman_errors():
    assert issubclass(UnsafeFileError, MobmanError)


def test_a_full_disk_during_a_run_is_exit_code_2(tmp_path, capsys, monkeypatch):
    import mobman.experiments.runner as runner

    def full(path, data):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(runner, "write_new", full)
    assert cli.main(["run", EXP1, "--out", str(tmp_path / "r"), *SHORT]) == 2
    line = _one_line_error(capsys)
    assert "No space left on device" in line and str(tmp_path / "r") in line


def test_a_bug_after_the_loop_is_exit_code_1_and_the_folder_holds_the_run(
        tmp_path, capsys, monkeypatch):
    import mobman.viz.figures as figures

    def broken(*args, **kwargs):
        raise ZeroDivisionError("inside the figures")

    monkeypatch.setattr(figures, "plot_run", broken)
    out = tmp_path / "r"
    assert cli.main(["run", EXP1, "--out", str(out), "--set", "duration=0.3", "--no-replay",
                     "--quiet"]) == 1
    line = _one_line_error(capsys)
    assert "a bug" in line and "ZeroDivisionError" in line and str(out / "error.log") in line
    listed = set(json.loads((out / MANIFEST).read_text())["files"])
    assert {p.name for p in out.iterdir()} - {MANIFEST} <= listed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is False and "ZeroDivisionError" in summary["error"]
    assert "Traceback" in (out / "error.log").read_text()


def test_the_api_raises_only_mobman_errors(tmp_path, monkeypatch, exp1_scenario):
    import mobman.experiments.runner as runner

    def boom(*args, **kwargs):
        raise IndexError("in a layer")

    monkeypatch.setattr(runner, "build_simulation", boom)
    with pytest.raises(InternalError, match="IndexError: in a layer"):
        runner.run_scenario(exp1_scenario(duration=0.3), tmp_path / "r", plots=False,
                            replay=False)


def test_every_command_has_the_boundary(tmp_path, capsys):
    assert cli.main(["plot", str(tmp_path / "absent")]) == 2
    _one_line_error(capsys)
    (tmp_path / "f").write_text("x")
    assert cli.main(["run", EXP1, "--out", str(tmp_path / "f" / "sub"), *SHORT]) == 2
    _one_line_error(capsys)


@pytest.mark.parametrize("address", ["tcp://", "ucx://10.0.0.1:8786", "inproc://abc",
                                     " tcp://127.0.0.1:8786", "127.0.0.1", "tcp://h:0",
                                     "http://h:80", "tcp://h:8786/path", "a b:1"])
def test_malformed_dask_addresses_are_refused_before_anything_is_written(address, tmp_path):
    from mobman.experiments.sweep import run_sweep

    sweep = {"base": EXP1, "axes": {"seed": [1, 2]}}
    with pytest.raises(MobmanError, match="not a Dask scheduler address"):
        run_sweep(sweep, tmp_path / "s", dask=address, progress=False)
    assert not (tmp_path / "s").exists()


def test_a_silent_server_does_not_hang_the_dask_connection():
    pytest.importorskip("distributed")
    from distributed import Client

    from mobman.experiments.sweep.executors import _connect

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(4)
    accepted = []
    threading.Thread(target=lambda: accepted.append(server.accept()), daemon=True).start()
    port = server.getsockname()[1]
    try:
        with pytest.raises(MobmanError, match="Dask scheduler at tcp://127.0.0.1"):
            _connect(Client, f"tcp://127.0.0.1:{port}", timeout_s=1.0)
    finally:
        server.close()


@pytest.mark.parametrize("scenario,out", [("examples/paper_experiment1.toml", "/tmp/x"),
                                          (None, "/tmp/x"), ("sc", 3)])
def test_run_scenario_refuses_arguments_of_the_wrong_type(scenario, out, exp1_scenario):
    from mobman.experiments.runner import run_scenario

    if scenario == "sc":
        scenario = exp1_scenario(duration=0.3)
    with pytest.raises(MobmanError) as info:
        run_scenario(scenario, out)
    assert not isinstance(info.value, InternalError)


@pytest.mark.parametrize("args", [["--scaling", "100000000"], ["--number", "1000000000"],
                                  ["--repeats", "1000000"]])
def test_bench_sizes_beyond_a_run_are_refused_at_once(args, capsys):
    assert cli.main(["bench", "--quick", *args]) == 2
    assert "mobman bench:" in capsys.readouterr().err
