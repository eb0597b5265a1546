"""Hardening, round two (class 10): public entry points refuse bad input before any work.

- ``mobman bench``: ``--number`` < 1 and an ``--out`` that cannot be written are exit code 2
  before the benchmark runs; ``--out DIR`` (an existing folder) writes ``DIR/bench.json``.
- :class:`mobman.MobileManipulator`: every public method taking q or v accepts any array-like of
  the right length (same result as the float64 array, to the last bit) and refuses a wrong
  length, a non-finite entry, complex values or text with a :class:`mobman.RobotSpecError`
  naming the robot, the method, the argument and the expected length.
"""

from __future__ import annotations

import argparse
import json
import os
import re
from pathlib import Path

import numpy as np
import pytest

import mobman
from mobman import bench
from mobman.errors import RobotSpecError

# ---------------------------------------------------------------------------- mobman bench


def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    bench.add_bench_arguments(p)
    return p.parse_args(list(argv))


FAKE_RESULT = {"machine": {"cpu": "x"}, "settings": {"quick": True},
               "layers_us": {"kinematics": {"median": 1.5, "n": 2}}}


@pytest.fixture
def no_benchmark(monkeypatch):
    """run_benchmark fails the test if called: the refusal must come first."""

    def fail(*a, **k):
        raise AssertionError("the benchmark ran before the arguments were checked")

    monkeypatch.setattr(bench, "run_benchmark", fail)


@pytest.fixture
def fake_benchmark(monkeypatch):
    """run_benchmark returns a small result at once; records the calls."""
    calls = []

    def fake(*a, **k):
        calls.append(a)
        return json.loads(json.dumps(FAKE_RESULT))

    monkeypatch.setattr(bench, "run_benchmark", fake)
    return calls


@pytest.mark.parametrize("number", ["0", "-1", "-1000"])
def test_bench_refuses_number_below_one_before_running(no_benchmark, capsys, number) -> None:
    assert bench.bench_command(_args("--number", number)) == 2
    err = capsys.readouterr().err
    assert "--number must be >= 1" in err and number in err


def test_run_benchmark_refuses_number_below_one() -> None:
    for number in (0, -1):
        with pytest.raises(ValueError, match="number must be >= 1"):
            bench.run_benchmark(quick=True, number=number)


def test_bench_refuses_repeats_and_scaling_before_running(no_benchmark) -> None:
    assert bench.bench_command(_args("--repeats", "0")) == 2
    assert bench.bench_command(_args("--scaling", "2")) == 2


def test_bench_out_missing_folder_is_refused_before_running(
    no_benchmark, capsys, tmp_path
) -> None:
    target = tmp_path / "missing" / "b.json"
    assert bench.bench_command(_args("--out", str(target))) == 2
    err = capsys.readouterr().err
    assert str(target) in err and "does not exist" in err
    assert not (tmp_path / "missing").exists()


def test_bench_out_under_a_file_is_refused_before_running(no_benchmark, capsys, tmp_path) -> None:
    f = tmp_path / "f.txt"
    f.write_text("keep\n")
    target = f / "b.json"
    assert bench.bench_command(_args("--out", str(target))) == 2
    err = capsys.readouterr().err
    assert str(target) in err and "not a folder" in err
    assert f.read_text() == "keep\n"


def test_bench_out_folder_holding_a_bench_json_folder_is_refused(
    no_benchmark, capsys, tmp_path
) -> None:
    (tmp_path / bench.OUT_NAME).mkdir()
    assert bench.bench_command(_args("--out", str(tmp_path))) == 2
    err = capsys.readouterr().err
    assert str(tmp_path / bench.OUT_NAME) in err and "is a folder" in err


def test_bench_out_unwritable_folder_is_refused(no_benchmark, capsys, tmp_path) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if os.access(ro, os.W_OK):  # root writes anyway
            pytest.skip("running with permission to write a read-only folder")
        target = ro / "b.json"
        assert bench.bench_command(_args("--out", str(target))) == 2
        err = capsys.readouterr().err
        assert str(target) in err and "cannot write" in err
    finally:
        ro.chmod(0o700)


@pytest.mark.skipif(not Path("/proc/version").is_file(), reason="needs Linux /proc")
def test_bench_out_unwritable_file_is_refused(no_benchmark, capsys) -> None:
    """A file no one may write (even root): /proc/version."""
    assert bench.bench_command(_args("--out", "/proc/version")) == 2
    err = capsys.readouterr().err
    assert "/proc/version" in err and "cannot write" in err


def test_bench_out_folder_writes_bench_json(fake_benchmark, capsys, tmp_path) -> None:
    code = bench.bench_command(_args("--json", "--out", str(tmp_path)))
    assert code == 0 and len(fake_benchmark) == 1
    written = tmp_path / bench.OUT_NAME
    assert json.loads(written.read_text()) == FAKE_RESULT
    assert json.loads(capsys.readouterr().out) == FAKE_RESULT
    assert sorted(p.name for p in tmp_path.iterdir()) == [bench.OUT_NAME]


def test_bench_out_file_probe_leaves_nothing_behind(monkeypatch, capsys, tmp_path) -> None:
    """The check creates and removes a new file; an existing one is only replaced at the end."""
    new, old = tmp_path / "new.json", tmp_path / "old.json"
    old.write_text("previous\n")
    seen = {}

    def fake(*a, **k):
        seen["new"], seen["old"] = new.exists(), old.read_text()
        return json.loads(json.dumps(FAKE_RESULT))

    monkeypatch.setattr(bench, "run_benchmark", fake)
    assert bench.bench_command(_args("--json", "--out", str(new))) == 0
    assert seen["new"] is False and json.loads(new.read_text()) == FAKE_RESULT
    assert bench.bench_command(_args("--json", "--out", str(old))) == 0
    assert seen["old"] == "previous\n" and json.loads(old.read_text()) == FAKE_RESULT
    capsys.readouterr()


def test_bench_refused_arguments_create_no_out_file(no_benchmark, tmp_path) -> None:
    target = tmp_path / "b.json"
    assert bench.bench_command(_args("--number", "0", "--out", str(target))) == 2
    assert bench.bench_command(_args("--repeats", "0", "--out", str(target))) == 2
    assert not target.exists()


def test_bench_out_help_documents_folders() -> None:
    p = argparse.ArgumentParser()
    bench.add_bench_arguments(p)
    text = " ".join(p.format_help().split())
    assert "bench.json" in text and "exit code 2" in text


# ---------------------------------------------------------------------------- MobileManipulator
ROBOTS = {name: mobman.load_robot(name) for name in ("paper", "panda-omni", "kinova-carlike")}


def _state(r: mobman.MobileManipulator, seed: int = 0):
    rng = np.random.default_rng(seed)
    q = r.neutral()
    q[:3] = rng.uniform(-1, 1, 3)
    if r.platform.kind == "carlike":
        q[3] = 0.2
    arm = slice(r.nq_p, r.nq)
    q[arm] = np.clip(q[arm] + rng.uniform(-0.3, 0.3, r.n_arm), r.lower[arm], r.upper[arm])
    v = rng.uniform(-0.3, 0.3, r.nv)
    return q, v, rng.uniform(-0.3, 0.3, r.nv), rng.uniform(-0.5, 0.5, r.nv)


#: method -> its vector arguments ("q": nq, others nv), in order; integrate also takes dt
METHODS = {
    "kinematics": ("q",),
    "ee_position": ("q",),
    "jacobian": ("q",),
    "manipulability": ("q",),
    "manipulability_gradient": ("q",),
    "platform_pose": ("q",),
    "transform": ("q",),
    "transform_dot": ("q", "v"),
    "joint_mass_matrix": ("q",),
    "integrate": ("q", "v"),
    "rigid_body_dynamics": ("q", "v"),
    "dynamics": ("q", "v"),
    "regressor": ("q", "v", "v_c", "sigma"),
    "holding_capacity": ("q",),
}


def _values(r, seed: int = 0) -> dict[str, np.ndarray]:
    q, v, v_c, sigma = _state(r, seed)
    return {"q": q, "v": v, "v_c": v_c, "sigma": sigma}


def _call(r, method: str, vals: dict):
    args = [vals[a] for a in METHODS[method]]
    if method == "integrate":
        args.append(0.01)
    return getattr(r, method)(*args)


def _snapshot(x):
    """A copy of a result (some methods return internal buffers)."""
    if isinstance(x, tuple):
        items = [_snapshot(e) for e in x]
        return type(x)(*items) if hasattr(x, "_fields") else tuple(items)
    if isinstance(x, np.ndarray):
        return x.copy()
    if isinstance(x, str):
        return x
    return float(x)


def _assert_bitwise_equal(a, b) -> None:
    if isinstance(a, tuple):
        assert type(a) is type(b) and len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _assert_bitwise_equal(x, y)
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape
        assert a.tobytes() == b.tobytes()  # 0 ulp (and the same signed zeros)
    elif isinstance(a, str):
        assert a == b
    else:
        assert np.float64(a).tobytes() == np.float64(b).tobytes()


def test_every_public_method_taking_q_or_v_is_covered() -> None:
    import inspect

    taking = {
        name for name, fn in inspect.getmembers(mobman.MobileManipulator, inspect.isfunction)
        if not name.startswith("_")
        and {"q", "v"} & set(inspect.signature(fn).parameters)
    }
    assert taking == set(METHODS) | {"check_configuration"}


@pytest.mark.parametrize("name", list(ROBOTS))
@pytest.mark.parametrize("method", list(METHODS))
@pytest.mark.parametrize("kind", ["list", "tuple", "strided", "readonly", "int"])
def test_array_likes_give_the_array_result_bit_for_bit(name, method, kind) -> None:
    r = ROBOTS[name]
    vals = _values(r)
    if kind == "int":  # v integer-valued: Python ints against the float64 array
        vals["v"] = np.round(vals["v"] * 10.0)
    ref = _snapshot(_call(r, method, vals))
    if kind == "list":
        other = {k: a.tolist() for k, a in vals.items()}
    elif kind == "tuple":
        other = {k: tuple(a.tolist()) for k, a in vals.items()}
    elif kind == "strided":
        other = {k: np.repeat(a, 2)[::2] for k, a in vals.items()}
        assert not other["q"].flags.c_contiguous
    elif kind == "readonly":
        other = {k: a.copy() for k, a in vals.items()}
        for a in other.values():
            a.setflags(write=False)
    else:
        other = dict(vals)
        other["v"] = [int(x) for x in vals["v"]]
    _assert_bitwise_equal(_call(r, method, other), ref)


def _bad_inputs(n: int) -> list[tuple[str, object]]:
    nan = np.zeros(n)
    nan[n // 2] = np.nan
    inf = np.zeros(n)
    inf[-1] = -np.inf
    return [
        ("short", np.zeros(n - 1)),
        ("long", np.zeros(n + 1)),
        ("short list", [0.0] * (n - 1)),
        ("2-D", np.zeros((1, n))),
        ("scalar", 0.0),
        ("empty", []),
        ("nan", nan),
        ("nan list", nan.tolist()),
        ("inf", inf),
        ("complex", np.zeros(n) + 1j),
        ("complex list", [1j] * n),
        ("complex, zero imaginary", np.zeros(n, dtype=complex)),
        ("string", "abc"),
        ("numeric strings", ["0.1"] * n),
        ("bools", [True] * n),
        ("None", None),
        ("objects", [object()] * n),
        ("ragged", [[0.0]] * (n - 1) + [[0.0, 1.0]]),
    ]


BAD_LABELS = [label for label, _ in _bad_inputs(4)]


@pytest.mark.parametrize("name", list(ROBOTS))
@pytest.mark.parametrize("method", list(METHODS))
@pytest.mark.parametrize("label", BAD_LABELS)
def test_bad_vectors_raise_robot_spec_error_naming_robot_argument_and_length(
    name, method, label
) -> None:
    r = ROBOTS[name]
    for arg in METHODS[method]:
        n = r.nq if arg == "q" else r.nv
        bad = dict(_bad_inputs(n))[label]
        vals = _values(r)
        vals[arg] = bad
        pattern = rf"^{re.escape(r.name)}: {method}: {arg} must be {n} "
        with pytest.raises(RobotSpecError, match=pattern):
            _call(r, method, vals)


@pytest.mark.parametrize("name", list(ROBOTS))
def test_manipulability_of_a_nan_configuration_raises(name) -> None:
    r = ROBOTS[name]
    q = _values(r)["q"]
    assert r.manipulability(q) > 0.0
    for i in range(r.nq):
        for bad in (np.nan, np.inf):
            qb = q.copy()
            qb[i] = bad
            for method in ("manipulability", "kinematics", "manipulability_gradient"):
                with pytest.raises(RobotSpecError, match=rf"finite numbers, q\[{i}\] is"):
                    getattr(r, method)(qb)


def test_nan_message_names_the_entry() -> None:
    r = ROBOTS["paper"]
    q = r.neutral()
    q[4] = np.nan
    with pytest.raises(RobotSpecError) as info:
        r.ee_position(q)
    assert str(info.value) == f"paper: ee_position: q must be {r.nq} finite numbers, q[4] is nan"


def test_ee_position_of_a_wrong_length_is_a_mobman_error() -> None:
    r = ROBOTS["paper"]
    with pytest.raises(RobotSpecError, match=r"ee_position: q must be 6 numbers: expected "
                                             r"shape \(6,\), got \(5,\)"):
        r.ee_position(r.neutral()[:-1])


@pytest.mark.parametrize("bad", [np.nan, np.inf, "0.1", None, 1j, True, [0.1]])
def test_integrate_refuses_a_bad_dt(bad) -> None:
    r = ROBOTS["paper"]
    vals = _values(r)
    with pytest.raises(RobotSpecError, match=r"^paper: integrate: dt must be"):
        r.integrate(vals["q"], vals["v"], bad)


def test_integrate_accepts_real_dt_types_bit_for_bit() -> None:
    r = ROBOTS["paper"]
    vals = _values(r)
    ref = r.integrate(vals["q"], vals["v"], 0.25)
    for dt in (np.float64(0.25), np.float32(0.25), 0.25, np.array(0.25)):
        _assert_bitwise_equal(r.integrate(vals["q"], vals["v"], dt), ref)
    _assert_bitwise_equal(r.integrate(vals["q"], vals["v"], 1),
                          r.integrate(vals["q"], vals["v"], 1.0))


def test_check_configuration() -> None:
    r = ROBOTS["paper"]
    q = r.neutral()
    assert r.check_configuration(q) is q  # a correct array is not copied
    _assert_bitwise_equal(r.check_configuration(q.tolist()), q)
    for label, bad in _bad_inputs(r.nq):
        with pytest.raises(RobotSpecError, match=rf"^paper: initial q must be {r.nq} "):
            r.check_configuration(bad, "initial q")
        del label


def test_correct_arrays_take_the_fast_path_unconverted() -> None:
    r = ROBOTS["paper"]
    q = r.neutral()
    assert r.platform_pose(q).base is q  # a view of q itself: no conversion
    assert np.shares_memory(r.platform_pose(q), q)
