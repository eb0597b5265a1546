"""What bounds the bench's ratios: callgrind's output taken apart by object, the Pinocchio
calls of a team step, and a team step against its parts alone and in sequence."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mobman.experiments import bench_callgrind as bc

PINO = "/venv/lib/libpinocchio_default.so"
LIBC = "/usr/lib/x86_64-linux-gnu/libc.so.6"
PY = "/opt/python/lib/libpython3.11.so.1.0"

#: a small callgrind dump written by hand: name compression, relative positions, a call
#: whose cob= is omitted (it stays in the caller's object), calls into the C library from
#: Pinocchio (through its linkage stub, which callgrind puts in no object) and from Python,
#: a C library function that only the C library calls, and code without an object (Numba's
#: kernels)
DUMP = f"""# callgrind format
version: 1
creator: callgrind-3.19.0
positions: line
events: Ir
summary: 914

ob=(1) {PINO}
fl=(1) ???
fn=(1) pinocchio::computeJointTorqueRegressor
10 300
+2 100
cob=(4) ???
cfn=(8) 0x0000000000012340 [PLT]
calls=2 0
* 84
cfn=(3) pinocchio::helper
calls=1 0
* 50
-1 20

fn=(3)
5 50

ob=(4)
fn=(8)
0 4
cob=(2) {LIBC}
cfi=(2) ???
cfn=(2) memset
calls=2 0
* 80

ob=(2)
fl=(2)
fn=(2)
0 80
fn=(4) malloc
0 30
cfn=(5) _int_malloc
calls=1 0
0 40
fn=(5)
0 40

ob=(3) {PY}
fl=(3) ceval.c
fn=(6) _PyEval_EvalFrameDefault
1 200
cob=(2)
cfn=(4)
calls=1 0
+1 70
cob=(2)
cfn=(2)
calls=1 0
* 20

ob=(4)
fl=(1)
fn=(7) 0x0000000004a2b100
0 90

totals: 914
"""


def test_the_parser_takes_a_hand_written_dump_apart(tmp_path) -> None:
    path = tmp_path / "callgrind.out.1"
    path.write_text(DUMP)
    own, libc, total = bc.object_instructions(path)
    assert total == 914
    # self costs: the lines after calls= are the calls' inclusive costs, not counted here
    # the linkage stub's 4 are Pinocchio's
    assert own == {PINO: 300 + 100 + 20 + 50 + 4, LIBC: 80 + 30 + 40, PY: 200, "???": 90}
    assert sum(own.values()) == total
    # memset's 80: 80 of 100 from Pinocchio, 20 from Python; malloc's 30 and _int_malloc's
    # 40 (called by malloc only) all from Python
    assert libc[PINO] == 64 and libc[PY] == 16 + 30 + 40
    assert sum(libc.values()) == own[LIBC]
    groups = bc.group_instructions(own)
    assert list(groups) == list(bc.GROUPS)
    assert groups["pinocchio"] == 474 and groups["libc"] == 150 and groups["python"] == 200
    assert groups["numba_kernels"] == 90 and groups["numpy"] == 0
    assert sum(groups.values()) == total


def test_the_groups_name_the_objects_of_these_machines() -> None:
    site = "/venv/lib/python3.11/site-packages"
    cases = {
        f"{site}/cmeel.prefix/lib/libpinocchio_default.so": "pinocchio",
        f"{site}/cmeel.prefix/lib/libpinocchio_parsers.so.4.1.0": "pinocchio",
        f"{site}/cmeel.prefix/lib/python3.11/site-packages/pinocchio/"
        "pinocchio_pywrap_default.cpython-311-x86_64-linux-gnu.so": "pinocchio_bindings",
        f"{site}/cmeel.prefix/lib/libboost_python311.so.1.90.0": "pinocchio_bindings",
        f"{site}/cmeel.prefix/lib/libeigenpy.so": "pinocchio_bindings",
        "/root/.pyenv/versions/3.11.7/bin/python3.11": "python",
        "/root/.pyenv/versions/3.11.7/lib/libpython3.11.so.1.0": "python",
        "/usr/lib/python3.11/lib-dynload/_ctypes.cpython-311-x86_64-linux-gnu.so": "python",
        "???": "numba_kernels",
        f"{site}/numba/_dispatcher.cpython-311-x86_64-linux-gnu.so": "numba_runtime",
        f"{site}/numba/core/runtime/_nrt_python.cpython-311-x86_64-linux-gnu.so":
            "numba_runtime",
        f"{site}/numpy/_core/_multiarray_umath.cpython-311-x86_64-linux-gnu.so": "numpy",
        f"{site}/numpy.libs/libscipy_openblas64_-ff651d7f.so": "numpy",
        "/usr/lib/x86_64-linux-gnu/libc.so.6": "libc",
        "/usr/lib/x86_64-linux-gnu/libm.so.6": "libc",
        "/usr/lib/x86_64-linux-gnu/ld-linux-x86-64.so.2": "libc",
        "/usr/lib/x86_64-linux-gnu/libcrypto.so.3": "other",
        "/usr/lib/x86_64-linux-gnu/libffi.so.8.1.2": "other",
    }
    for obj, group in cases.items():
        got = bc.group_instructions({obj: 7})
        assert got[group] == 7 and sum(got.values()) == 7, obj


def test_the_bounds_add_up_to_the_ratio(tmp_path) -> None:
    """Each group of a step in floors adds up to the step's ratio; the step's Pinocchio
    library over the floor's is the ratio of their pinocchio groups."""
    step, floor = tmp_path / "callgrind.out.1", tmp_path / "callgrind.out.2"
    step.write_text(DUMP)
    floor.write_text(DUMP.replace("summary: 914", "summary: 924"))
    where = {"team_step_per_robot": bc._breakdown(step, 2), "floor": bc._breakdown(floor, 4)}
    assert where["floor"]["groups"]["unattributed"] == 10 / 4
    assert where["team_step_per_robot"]["groups"]["unattributed"] == 0
    out = bc._bounds(where, bc._breakdown(step, 1))
    fl = where["floor"]["total"]
    floors = out["floors"]["team_step_per_robot"]
    assert math.isclose(sum(floors.values()), 914 / 2 / fl)
    assert math.isclose(out["pinocchio_over_floor_pinocchio"], (474 / 2) / (474 / 4))
    assert math.isclose(out["step_pinocchio_over_floor"], 914 / fl)
    bd = where["team_step_per_robot"]
    assert math.isclose(sum(bd["libc_by_caller"].values()), bd["groups"]["libc"])


@pytest.fixture(scope="module")
def team():
    from mobman.experiments.bench_runs import experiment1
    from mobman.experiments.build import build_team

    team = build_team(experiment1(0.1))
    q = team.initial_configurations()
    v = [np.full(rc.model.nv, 0.01) for rc in team.robots]
    for k in range(3):
        team.step(0.01 * k, q, v)
    return team, q, v


def test_the_step_pinocchio_calls_are_every_pinocchio_call_of_a_team_step(monkeypatch) -> None:
    """Counted while a team step runs, the calls of Pinocchio's Jacobian and regressor that
    the layers make are those of step_pinocchio_calls, robot by robot."""
    import pinocchio as pin

    from mobman.control.compensation import law
    from mobman.experiments.bench_layers import step_pinocchio_calls
    from mobman.experiments.bench_runs import experiment1
    from mobman.experiments.build import build_team
    from mobman.robots import model as robot_model

    seen: list[str] = []

    def counted(name, fn):
        def call(*args):
            seen.append(name)
            return fn(*args)
        return call

    monkeypatch.setattr(robot_model, "_FRAME_JACOBIAN",
                        counted("computeFrameJacobian", pin.computeFrameJacobian))
    monkeypatch.setattr(law, "_REGRESSOR",
                        counted("computeJointTorqueRegressor", pin.computeJointTorqueRegressor))
    monkeypatch.setattr(pin, "centerOfMass", counted("centerOfMass", pin.centerOfMass))
    team = build_team(experiment1(0.1))  # the layers bind the counted calls when built
    q = team.initial_configurations()
    v = [np.full(rc.model.nv, 0.01) for rc in team.robots]
    team.step(0.0, q, v)
    seen.clear()
    team.step(0.01, q, v)
    want = []
    for i, rc in enumerate(team.robots):
        want += [name.split("_no_gravity")[0].replace("gravity_regressor",
                                                      "computeJointTorqueRegressor")
                 for name in step_pinocchio_calls(rc, q[i], team.tip_over, i)]
    assert sorted(seen) == sorted(want)
    assert want.count("computeFrameJacobian") == team.n


def test_the_step_pinocchio_calls_run_on_the_layers_buffers(team) -> None:
    import pinocchio as pin

    from mobman.experiments.bench_layers import step_pinocchio_call, step_pinocchio_calls

    tm, q, _ = team
    rc = tm.robots[0]
    calls = step_pinocchio_calls(rc, q[0], tm.tip_over, 0)
    assert list(calls)[:3] == ["computeFrameJacobian", "computeJointTorqueRegressor",
                               "computeJointTorqueRegressor_no_gravity"]
    assert ("gravity_regressor" in calls) == (rc.compensation._gravity_call is not None)
    m, d = rc.model.model, rc.model.data
    np.testing.assert_array_equal(
        calls["computeFrameJacobian"](),
        pin.computeFrameJacobian(m, d, q[0], rc.model.ee_frame_id, pin.LOCAL_WORLD_ALIGNED))
    (m1, d1, u0, u1), _, _ = rc.compensation._regressor_args
    assert np.any(u0 != 0.0)  # the step's own arguments, not zeros
    np.testing.assert_array_equal(calls["computeJointTorqueRegressor"](),
                                  pin.computeJointTorqueRegressor(m1, d1, q[0], u0, u1))
    assert step_pinocchio_call(rc, q[0])() is None


def test_team_parts_timings_time_the_parts_alone_and_in_sequence() -> None:
    from mobman.experiments.bench_layers import SEQUENCE_PARTS, TEAM_PARTS, team_parts_timings

    assert set(SEQUENCE_PARTS) < set(TEAM_PARTS) and "above_robots" in SEQUENCE_PARTS
    got = team_parts_timings(5, 2, 3, 30)
    assert got["n"] == 3 and list(got["parts_alone_us"]) == list(SEQUENCE_PARTS)
    alone = [st["median"] for st in got["parts_alone_us"].values()]
    assert all(a > 0 for a in alone)
    assert math.isclose(got["parts_alone_sum_us"], sum(alone))
    seq, step = got["parts_in_sequence_us"]["median"], got["step_us"]["median"]
    assert math.isclose(got["sequence_over_alone"], seq / got["parts_alone_sum_us"])
    assert math.isclose(got["step_over_sequence"], step / seq)
    assert seq > max(alone) and step > 0


def test_the_report_shows_what_bounds_the_ratios(tmp_path) -> None:
    from mobman.experiments.bench import _bounds_report, ratios

    step, floor = tmp_path / "callgrind.out.1", tmp_path / "callgrind.out.2"
    step.write_text(DUMP)
    floor.write_text(DUMP)
    where = {"team_step_per_robot": bc._breakdown(step, 2), "floor": bc._breakdown(floor, 4),
             "robot_step_pinv": bc._breakdown(step, 3)}
    cg = {"available": True, "n": 3, "steps": 4, "ratio": 2.0,
          "team_step_instructions_per_robot": 500.0, "floor_instructions": 250.0,
          **bc._bounds(where, bc._breakdown(floor, 4))}
    timing = {"median": 2.0, "q1": 2.0, "q3": 2.0, "min": 2.0, "max": 2.0, "n": 1}
    res = {"floor_us": {"control_step": 4.0, "plant_tick": 1.0},
           "step_pinocchio_us": {"computeFrameJacobian": timing, "total": 6.0},
           "team_parts_n3": {"n": 3, "step_us": dict(timing, median=36.0),
                             "parts_alone_us": {"inputs": timing},
                             "parts_alone_sum_us": 12.0,
                             "parts_in_sequence_us": dict(timing, median=24.0),
                             "sequence_over_alone": 2.0, "step_over_sequence": 1.5},
           "callgrind": cg, "step_us": {}, "robot": {"n_robots": 3},
           "team_step_n_us": {"3": dict(timing, median=50.0)},
           "rtf_experiment1": {"median": 10.0}, "loop_floor_us": 1.0}
    text = "\n".join(_bounds_report(res))
    assert "6.00 us = 1.50 floors" in text
    assert "parts in sequence 24.0 (2.00)" in text and "each alone 12.0 (1.00)" in text
    assert "team step: 457 = Pinocchio 237 (1.04)" in text
    assert "per-robot step, pinv" in text and "the step's Pinocchio calls: 228" in text
    vals = ratios(res)["values"]
    assert vals["step_pinocchio_over_floor"] == 1.5
    assert vals["team_parts_sequence_over_floor_n3"] == 2.0
    assert vals["team_parts_alone_over_floor_n3"] == 1.0
    assert vals["team_parts_step_over_floor_n3"] == 3.0
    assert math.isclose(vals["callgrind_team_step_pinocchio_floors"], 237 / 228.5)
    assert vals["callgrind_step_pinocchio_over_floor"] == 1.0
    assert vals["instructions_per_ns_floor"] == 250.0 / 4e3
    assert vals["instructions_per_ns_team_step_n3"] == 500.0 / 50e3
    res["ratios"] = ratios(res)
    assert "floor 0.06, team step n3 0.01" in "\n".join(_bounds_report(res))
