"""``mobman bench``: the quick run produces every key, with positive finite timings."""

from __future__ import annotations

import argparse
import json
import math

import pytest

from mobman.experiments.bench import (
    add_bench_arguments,
    bench_command,
    format_report,
    formation_scenario,
    summarize,
)


def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_bench_arguments(p)
    return p.parse_args(list(argv))


def _numbers(obj):
    if isinstance(obj, dict):
        for v in obj.values():
            yield from _numbers(v)
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        yield float(obj)


@pytest.fixture(scope="module")
def quick_json():
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = bench_command(_args("--quick", "--json", "--repeats", "2", "--number", "30"))
    return code, buf.getvalue()


def test_quick_json_has_every_key(quick_json) -> None:
    code, out = quick_json
    assert code == 0
    res = json.loads(out)  # --json prints JSON only
    for key in ("step_us", "plant_tick_us", "rtf_experiment1", "scaling", "floor_us",
                "machine", "layers_us", "floor_ratio", "plant_batch_tick_us", "team_step_us",
                "peers"):
        assert key in res, key
    assert "pinv" in res["step_us"]
    from mobman.control.kinematic.qp import available_qp_solvers

    if "osqp" in available_qp_solvers():
        assert "qp-osqp" in res["step_us"]
    assert set(res["scaling"]) == {"3", "10"}
    m = res["machine"]
    for key in ("cpu", "cores", "python", "numpy", "pinocchio"):
        assert m[key], key


def test_quick_numbers_are_positive_and_finite(quick_json) -> None:
    res = json.loads(quick_json[1])
    for section in ("step_us", "plant_tick_us", "rtf_experiment1", "scaling", "floor_us",
                    "layers_us", "floor_ratio", "scaling_per_robot_us", "plant_batch_tick_us",
                    "team_step_us"):
        values = list(_numbers(res[section]))
        assert values, section
        assert all(math.isfinite(v) and v > 0 for v in values), section
    for st in res["step_us"].values():
        assert st["min"] <= st["q1"] <= st["median"] <= st["q3"] <= st["max"]
    text = format_report(res)
    assert "real-time factor" in text and "pinv" in text
    assert "TeamController.step" in text


def test_quick_peers_report_pink_next_to_mobman(quick_json) -> None:
    pytest.importorskip("pink")
    res = json.loads(quick_json[1])
    pink = res["peers"]["pink"]
    for key in ("pink_solve_ik_us", "mobman_qp_step_us"):
        assert math.isfinite(pink[key]["median"]) and pink[key]["median"] > 0
    assert pink["ratio"] == pytest.approx(
        pink["pink_solve_ik_us"]["median"] / pink["mobman_qp_step_us"]["median"])
    assert "peer: pink" in format_report(res)


def test_quick_json_has_the_ratios_of_the_targets(quick_json) -> None:
    from mobman.experiments.bench import TARGETS

    res = json.loads(quick_json[1])
    rat = res["ratios"]
    fl = res["floor_us"]["control_step"]
    vals = rat["values"]
    assert vals["team_step_over_floor_n3"] == pytest.approx(
        res["team_step_n_us"]["3"]["median"] / fl)
    assert res["team_step_us"] == res["team_step_n_us"]["3"]
    assert vals["step_pinv_over_floor"] == pytest.approx(res["step_us"]["pinv"]["median"] / fl)
    loop = 1e3 / (res["rtf_experiment1"]["median"] * 3)
    assert vals["loop_over_floor_experiment1"] == pytest.approx(loop / res["loop_floor_us"])
    assert res["loop_floor_us"] == pytest.approx(
        res["floor_us"]["plant_tick"] + fl / 10.0)
    for key, (op, bound) in rat["targets"].items():
        assert TARGETS[key] == (op, bound)
        assert rat["met"][key] == (vals[key] <= bound if op == "<=" else vals[key] >= bound)
    mj = res.get("mujoco")
    if mj is not None:
        assert mj["mj_step_us"]["median"] > 0
        assert vals["mujoco_tick_over_mj_step"] == pytest.approx(mj["tick_over_mj_step"])
    for name in ("pink", "mink"):
        assert (name in res["peers"]) != (name in res["peers_skipped"])
        if name in res["peers"]:
            assert f"qp_over_{name}" in vals
    assert isinstance(res["thread_pools"], list)
    text = format_report(res)
    assert "team_step_over_floor_n3" in text and "bare mj_step" in text


def test_a_missing_peer_is_skipped_with_a_line(monkeypatch) -> None:
    import builtins

    real = builtins.__import__

    def no_mink(name, *args, **kwargs):
        if name == "mink":
            raise ImportError("no mink")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_mink)
    from mobman.experiments.bench_peers import mink_peer

    assert mink_peer(1, 1) is None


def test_callgrind_without_valgrind_says_so(monkeypatch, tmp_path) -> None:
    import shutil

    from mobman.experiments import bench_callgrind

    monkeypatch.setattr(shutil, "which", lambda name: None)
    got = bench_callgrind.callgrind_counts(10)
    assert got == {"available": False, "reason": "valgrind is not installed (on PATH)"}
    dump = tmp_path / "callgrind.out.1"
    dump.write_text("version: 1\ncreator: callgrind\nevents: Ir\nsummary: 123456\n")
    assert bench_callgrind._total(dump) == 123456
    with pytest.raises(ValueError):
        bench_callgrind.callgrind_counts(0)


def test_summarize_statistics() -> None:
    st = summarize([4.0, 1.0, 3.0, 2.0, 5.0])
    assert st == {"median": 3.0, "q1": 2.0, "q3": 4.0, "min": 1.0, "max": 5.0, "n": 5}
    assert summarize([2.5])["q1"] == 2.5
    with pytest.raises(ValueError):
        summarize([])


def test_time_pair_interleaves_the_samples(monkeypatch) -> None:
    """The two calls' samples alternate (a b, b a, ...) and each pair's ratio is b over a, on
    a clock that advances by a fixed amount per call of each.
    """
    from mobman.experiments import bench_timers

    now, order = [0.0], []

    def fn(name, cost):
        def call():
            order.append(name)
            now[0] += cost
        return call

    monkeypatch.setattr(bench_timers, "_clock", lambda: now[0])
    a, b, ratio = bench_timers.time_pair_us(fn("a", 2e-6), fn("b", 1e-6), 2, 4, warmup=0)
    assert "".join(order) == "aabb" "bbaa" "aabb" "bbaa"
    assert a["median"] == pytest.approx(2.0) and b["median"] == pytest.approx(1.0)
    assert a["n"] == b["n"] == ratio["n"] == 4
    assert ratio["median"] == pytest.approx(0.5) and ratio["max"] == pytest.approx(0.5)


@pytest.mark.parametrize("n", [3, 4, 7])
def test_formation_scenario_starts_on_the_desired_strip(n) -> None:
    from mobman.experiments.runner import build_simulation

    sim = build_simulation(formation_scenario(n, 0.05))
    x = [rs.model.kinematics(p.q).h for rs, p in zip(sim.robots, sim.plant.plants, strict=True)]
    plan = sim.plan.sample(0.0)
    cmd = sim.formation.compute(plan.r_d, plan.r_d_dot, x)
    assert max(abs(e) for e in cmd.r_tilde) < 1e-9


def test_bad_arguments_are_rejected() -> None:
    assert bench_command(_args("--repeats", "0")) == 2
    assert bench_command(_args("--scaling", "2")) == 2


@pytest.mark.slow
def test_loop_parts_add_up_and_the_plant_replays_the_loop() -> None:
    """The loop taken apart: the team and plant halves replayed alone cost less than the loop,
    and a 0.2 s run of experiment 1 is positive in every part."""
    from mobman.experiments.bench_runs import experiment1, loop_parts

    parts = loop_parts(experiment1(0.2), repeats=1)
    assert all(math.isfinite(v) for v in parts.values())
    assert parts["team"] > 0 and parts["plant"] > 0
    assert parts["team"] + parts["plant"] < 1.5 * parts["loop"]
    assert parts["rest"] == pytest.approx(parts["loop"] - parts["team"] - parts["plant"])
    assert parts["rtf_cpu"] == pytest.approx(1e3 / (3 * parts["loop"]))


def test_callgrind_counts_of_both_team_sizes_give_their_ratios(quick_json) -> None:
    """The instruction counts at n = 3 and n = 30 each give their ratio and report line."""
    from mobman.experiments.bench import ratios

    res = json.loads(quick_json[1])
    for key, n, ratio in (("callgrind", 3, 4.5), ("callgrind_n30", 30, 3.6)):
        res[key] = {"available": True, "steps": 30 if n == 3 else 3, "n": n,
                    "team_step_instructions_per_robot": ratio * 1000.0,
                    "floor_instructions": 1000.0, "ratio": ratio, "valgrind": "valgrind-3.19"}
    vals = ratios(res)["values"]
    assert vals["callgrind_team_step_over_floor"] == 4.5
    assert vals["callgrind_team_step_over_floor_n30"] == 3.6
    text = format_report(res)
    assert "callgrind (n = 3, 30 steps)" in text and "callgrind (n = 30, 3 steps)" in text


def test_robot_step_calls_run_the_layers_one_by_one() -> None:
    """The bench's per-robot step gives the v_ref of the robot's layers called by hand, and
    its reset restores the compensation's estimates.
    """
    import numpy as np

    from mobman.control.kinematic.base import KinematicTask
    from mobman.experiments.bench_layers import TARGET_OFFSET, robot_step_calls
    from mobman.experiments.bench_runs import experiment1
    from mobman.experiments.build import build_team

    team = build_team(experiment1(0.1))
    rc = team.robots[0]
    q, v = rc.model.home.copy(), np.full(rc.model.nv, 0.05)
    calls = robot_step_calls(rc, q, v, 0.01)
    assert "pinv" in calls
    chi0 = rc.compensation.chi_hat.copy()
    got = calls["pinv"]()
    calls["pinv"].reset()
    np.testing.assert_array_equal(rc.compensation.chi_hat, chi0)
    ks = rc.model.kinematics(q)
    task = KinematicTask(ks.h + np.asarray(TARGET_OFFSET), np.zeros(3),
                         rc.secondary.compute(q, None))
    want = rc.compensation.compute(q, v, rc.kinematic.compute(ks, q, v, task, 0.01))
    np.testing.assert_array_equal(got, want)
    rc.compensation.reset()


def test_robot_layer_calls_are_the_layers_alone() -> None:
    """Each layer of the per-robot step alone: the kinematics pass at q, Lambda of eq. 18,
    the robot's eq. 13 and the compensation on that command.
    """
    import numpy as np

    from mobman.experiments.bench_layers import robot_layer_calls
    from mobman.experiments.bench_runs import experiment1
    from mobman.experiments.build import build_team

    team = build_team(experiment1(0.1))
    rc = team.robots[0]
    q, v = rc.model.home.copy(), np.full(rc.model.nv, 0.05)
    calls = robot_layer_calls(rc, q, v, 0.01)
    assert list(calls) == ["kinematics", "secondary", "kinematic", "compensation"]
    np.testing.assert_array_equal(calls["kinematics"]().h, rc.model.kinematics(q).h)
    np.testing.assert_array_equal(calls["secondary"](), rc.secondary.compute(q, None))
    v_c = calls["kinematic"]()
    assert v_c.shape == (rc.model.nv,) and np.all(np.isfinite(v_c))
    v_ref = calls["compensation"]()
    assert v_ref.shape == (rc.model.nv,) and np.all(np.isfinite(v_ref))
    rc.compensation.reset()


def test_team_part_calls_run_each_part_of_a_step_on_its_buffers() -> None:
    """The parts the callgrind child counts alone: every part of TEAM_PARTS, on the state of
    the step just run, writing the team's own rows (what the step reads after them)."""
    import numpy as np

    from mobman.experiments.bench_layers import TEAM_PARTS, team_part_calls
    from mobman.experiments.bench_runs import experiment1
    from mobman.experiments.build import build_team

    team = build_team(experiment1(0.1))
    q = team.initial_configurations()
    v = [np.full(rc.model.nv, 0.01) for rc in team.robots]
    for k in range(4):
        cmd = team.step(0.01 * k, q, v)
    calls = team_part_calls(team, 0.03, q, v)
    assert tuple(calls) == TEAM_PARTS
    for call in calls.values():
        call()
    env = team.envelope
    env.Q[:] = 0.0
    calls["inputs"]()
    np.testing.assert_array_equal(env.Q, np.stack(q))
    v_c = calls["kinematic"]()
    assert [a.shape for a in v_c] == [(rc.model.nv,) for rc in team.robots]
    plan = calls["planning"]()
    np.testing.assert_array_equal(calls["formation"]().x_d,
                                  team.formation.compute(plan.r_d, plan.r_d_dot, cmd.x).x_d)
    assert all(np.all(np.isfinite(a)) for a in calls["compensation"]())


def test_quick_json_has_what_bounds_the_ratios(quick_json) -> None:
    """The step's own Pinocchio calls and the team step's parts, with their ratios."""
    res = json.loads(quick_json[1])
    fl = res["floor_us"]["control_step"]
    own = res["step_pinocchio_us"]
    assert own["total"] == pytest.approx(sum(v["median"] for k, v in own.items()
                                             if k != "total"))
    assert own["computeFrameJacobian"]["median"] > 0 and own["total"] > 0
    parts = res["team_parts_n3"]
    vals = res["ratios"]["values"]
    assert vals["step_pinocchio_over_floor"] == pytest.approx(own["total"] / fl)
    assert vals["team_parts_alone_over_floor_n3"] == pytest.approx(
        parts["parts_alone_sum_us"] / 3 / fl)
    assert vals["team_parts_sequence_over_floor_n3"] == pytest.approx(
        parts["parts_in_sequence_us"]["median"] / 3 / fl)
    text = format_report(res)
    assert "what bounds the ratios" in text and "parts in sequence" in text
