"""``mobman bench``: how long each layer of Fig. 1 takes, per robot and control step.

Measured in one run (medians of repeated timings, warm-up runs not counted, spread as the
inter-quartile range and min/max):

- ``layers_us``: one robot's share of every layer per control step [us]: kinematics pass
  (eq. 1, 15), planning + formation (eq. 7, divided by n), secondary objectives (eq. 18),
  kinematic control (eq. 13 pinv, QP per installed solver), adaptive compensation (eq. 20, 25);
- ``step_us``: the full per-robot control step keyed by kinematic backend (``"pinv"``,
  ``"qp-osqp"``, ...), formation share included;
- ``team_step_us``: one robot's share of a whole :meth:`mobman.TeamController.step` of
  experiment 1 (planning, formation, avoidance, eq. 18, eq. 13, eq. 20/25, input checks) [us],
  replayed from a closed-loop run; ``team_step_n_us``: the same for n = 3 (experiment 1) and
  n = 30 (:func:`formation_scenario`), keys n as strings;
- ``peers``: ``peers["pink"]`` and ``peers["mink"]`` when installed (the ``bench`` extra):
  the peer's ``solve_ik`` and mobman's QP step on the same robot and end-effector task, with
  OSQP and with DAQP (:mod:`mobman.experiments.bench_peers`); a peer not installed is listed
  in ``peers_skipped``;
- ``mujoco``: experiment 1 on the MuJoCo plant: ``plant_tick_us`` (one robot's share of a
  1 ms tick, as the loop runs it), ``mj_step_us`` (the bare ``mj_step`` of the same scene per
  robot), ``tick_over_mj_step`` and ``rtf_experiment1``;
- ``plant_tick_us``: one robot's share of a plant tick (1 kHz) as the loop runs it (experiment
  1's plants stepped together by :class:`mobman.world.plant.PlantBatch`) [us];
  ``plant_tick_reference_us``: the one-robot NumPy reference
  :meth:`mobman.world.plant.RobotPlant.step`;
- ``floor_us``: the bare Pinocchio calls these rely on (``computeFrameJacobian``, ``crba``,
  ``rnea``, two ``computeJointTorqueRegressor``), and ``floor_ratio``, mobman over the floor;
- ``rtf_experiment1``: real-time factor (simulated / wall time of the loop) of the paper's
  experiment 1 (``examples/paper_experiment1.toml``);
- ``scaling``: wall seconds per simulated second with n robots (keys are n as strings), and
  ``scaling_per_robot_us``: wall time per robot per simulated millisecond [us];
- ``loop_floor_us``: the floor of one robot's simulated millisecond (a plant tick floor plus a
  tenth of a control-step floor: the control runs every tenth tick);
- ``step_pinocchio_us``: the Pinocchio calls a team step makes for one robot
  (:func:`mobman.experiments.bench_layers.step_pinocchio_calls`: the kinematics pass's
  Jacobian, the compensation's two regressors and its gravity regressor), each timed alone
  as the floor's are, and their ``total``;
- ``team_parts_n3``: a team step of experiment 1 against its parts each timed alone and the
  same parts called one after the other (:func:`team_parts_timings`, per team step);
- ``callgrind`` (with ``--callgrind N``): instructions of N team steps per robot against N
  floor calls, counted by Valgrind (:mod:`mobman.experiments.bench_callgrind`), for
  experiment 1's three robots, and of N per-robot steps (without the formation share);
  ``callgrind_n30`` the same for 30 robots over ``ceil(N / 10)``
  team steps (as many robot steps); both also take the counts apart by where the
  instructions execute (``breakdown``, ``floors``: Pinocchio, its bindings, Python, Numba's
  kernels and runtime, NumPy, the C library) and count the step's own Pinocchio calls
  (``step_pinocchio_instructions``);
- ``ratios``: the figures the performance targets are stated in, each against the floor
  measured in the same run, with ``targets`` and ``met`` (:data:`TARGETS`);
- ``thread_pools``: the native thread pools (BLAS, OpenMP) as pinned to one thread by
  threadpoolctl for the run (empty without threadpoolctl), so that process time charges no
  other thread's spinning.

Every timing is ``{"median", "q1", "q3", "min", "max", "n"}``. The measures live in
:mod:`mobman.experiments.bench_layers` (per-call timings), :mod:`mobman.experiments.bench_runs`
(whole runs), :mod:`mobman.experiments.bench_mujoco` and the timers in
:mod:`mobman.experiments.bench_timers`; this module runs them all, reports and is the command.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mobman.experiments.bench_layers import (
    QP_SOLVERS,
    layer_timings,
    plant_batch_timings,
    team_parts_timings,
    team_step_timings,
)
from mobman.experiments.bench_mujoco import mujoco_timings
from mobman.experiments.bench_runs import (
    examples_dir,
    experiment1,
    formation_scenario,
    rtf_experiment1,
    scaling,
)
from mobman.experiments.bench_timers import CLOCKS, clock_name, set_clock, summarize, time_us

__all__ = ["CLOCKS", "OUT_NAME", "QP_SOLVERS", "SCALING_N", "TARGETS", "TEAM_N",
           "add_bench_arguments", "ratios",
           "bench_command", "examples_dir", "experiment1", "format_report",
           "formation_scenario", "layer_timings", "machine_info", "mujoco_timings",
           "plant_batch_timings", "rtf_experiment1", "run_benchmark", "scaling", "summarize",
           "team_parts_timings", "team_step_timings", "time_us"]

#: Robot counts of the scaling run (full mode; ``--quick`` uses the first two).
SCALING_N = (3, 10, 30, 100)
#: Team sizes of ``team_step_n_us`` (``--quick``: the first).
TEAM_N = (3, 30)
#: The performance targets: ratio name -> ("<=" or ">=", bound) (``ratios`` in the report).
TARGETS = {
    "team_step_over_floor_n3": ("<=", 3.0),
    "team_step_over_floor_n30": ("<=", 3.0),
    "step_pinv_over_floor": ("<=", 3.0),
    "step_qp_daqp_over_floor": ("<=", 4.0),
    "loop_over_floor_experiment1": ("<=", 3.0),
    "rtf_n100": (">=", 1.5),
    "mujoco_tick_over_mj_step": ("<=", 1.3),
    "qp_over_pink": ("<=", 0.3),
    "qp_over_mink": ("<=", 0.3),
}
#: The file ``mobman bench --out DIR`` writes in an existing folder DIR.
OUT_NAME = "bench.json"


# ---------------------------------------------------------------------------- machine
def machine_info() -> dict[str, Any]:
    """CPU model, core count, Python / NumPy / Numba / Pinocchio versions."""
    import numba
    import pinocchio as pin

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    info = {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "pinocchio": pin.__version__,
        "numba": numba.__version__,
        "platform": platform.platform(),
    }
    try:
        import scipy

        info["scipy"] = scipy.__version__
    except ImportError:  # pragma: no cover
        pass
    return info


def run_benchmark(
    quick: bool = False, repeats: int = 5, number: int | None = None,
    scaling_n: Sequence[int] | None = None, log: Callable[[str], None] | None = None,
    callgrind: int = 0,
) -> dict[str, Any]:
    """Every measurement of the module docstring, as a JSON-serialisable dict.

    ``callgrind``: team steps counted under Valgrind's callgrind (0: none).
    """
    if repeats < 1:
        raise ValueError("repeats must be >= 1")
    if number is not None and number < 1:
        raise ValueError("number must be >= 1 (or None for the default)")
    with _pinned_threads() as pools:
        res = _run(quick, repeats, number, scaling_n, log or (lambda s: None), callgrind)
    res["thread_pools"] = pools
    return res


def _run(quick: bool, repeats: int, number: int | None, scaling_n: Sequence[int] | None,
         say: Callable[[str], None], callgrind: int) -> dict[str, Any]:
    number = number or (100 if quick else 1000)
    ns = tuple(scaling_n or (SCALING_N[:2] if quick else SCALING_N))
    t0 = time.perf_counter()
    clock = clock_name()
    result: dict[str, Any] = {"machine": machine_info(),
                              "settings": {"quick": quick, "repeats": repeats, "number": number,
                                           "scaling_n": list(ns), "clock": clock}}
    say("layers ...")
    result.update(layer_timings(number, repeats))
    say("team controller ...")
    team_n = TEAM_N[:1] if quick else TEAM_N
    result["team_step_n_us"] = {str(n): team_step_timings(number if n == 3 else
                                                          max(1, number // 10), repeats, n)
                                for n in team_n}
    result["team_step_us"] = result["team_step_n_us"]["3"]
    say("team step parts ...")
    result["team_parts_n3"] = team_parts_timings(number, repeats, 3, 100 if quick else 300)
    say("peers ...")
    from mobman.experiments.bench_peers import mink_peer, pink_peer

    peers, skipped = {}, {}
    for name, peer in (("pink", pink_peer), ("mink", mink_peer)):
        got = peer(max(1, number // 5), repeats)
        if got is None:
            skipped[name] = (f"{name} is not installed: pip install 'mobman[bench]' to compare "
                             "with it")
            say(f"peer {name} skipped: not installed")
        else:
            peers[name] = got
    result["peers"] = peers
    result["peers_skipped"] = skipped
    say("MuJoCo plant ...")
    mj = mujoco_timings(number, 1 if quick else repeats, 1.0 if quick else None)
    if mj is not None:
        result["mujoco"] = mj
    say("batched plants ...")
    result["plant_batch_tick_us"] = plant_batch_timings(ns, 10 if quick else 100, repeats)
    say("experiment 1 ...")
    result["rtf_experiment1"] = rtf_experiment1(
        1 if quick else repeats, 1.0 if quick else None, warmup=0 if quick else 1
    )
    result["settings"]["experiment1_duration_s"] = 1.0 if quick else 60.0
    say("scaling ...")
    sim_s = 0.1 if quick else 1.0
    result["scaling"], result["scaling_per_robot_us"] = scaling(
        ns, sim_s, 1 if quick else repeats
    )
    result["settings"]["scaling_sim_s"] = sim_s
    fl = result["floor_us"]
    result["loop_floor_us"] = fl["plant_tick"] + fl["control_step"] / 10.0
    if callgrind:
        say(f"callgrind ({callgrind} team steps under valgrind, minutes) ...")
        from mobman.experiments.bench_callgrind import callgrind_counts

        result["callgrind"] = callgrind_counts(callgrind)
        result["callgrind_n30"] = callgrind_counts(-(-callgrind // 10), n=30)
    result["ratios"] = ratios(result)
    result["bench_wall_s"] = time.perf_counter() - t0
    return result


def ratios(res: dict[str, Any]) -> dict[str, Any]:
    """The ratios of :data:`TARGETS` that a result holds, with the targets and which are met.

    Every ratio is against the floor of the same run: the team step per robot and the
    per-robot steps over the control-step floor; experiment 1's loop per robot per simulated
    ms over ``loop_floor_us``; the real-time factor of 100 robots (from ``scaling``); the
    MuJoCo plant's tick over the bare ``mj_step``; mobman's QP step over each peer's (DAQP
    for both when installed, else OSQP). Without targets, what bounds them: the step's own
    Pinocchio calls over the floor (``step_pinocchio_over_floor``), a team step's parts
    alone, in sequence and the step at n = 3 per robot over the floor
    (``team_parts_*_over_floor_n3``) and, with callgrind, the team step's instructions in
    Pinocchio and its bindings in floors (``callgrind_team_step_pinocchio_floors``) and the
    step's own Pinocchio calls over the floor (``callgrind_step_pinocchio_over_floor``), for
    n = 3 and with ``_n30`` for n = 30; the instructions the machine ran per nanosecond in
    the floor and in the team step (``instructions_per_ns_*``: callgrind's count over the
    wall time of the same code in this run).
    """
    fl = res["floor_us"]["control_step"]
    out: dict[str, float] = {}
    for n, st in res.get("team_step_n_us", {}).items():
        out[f"team_step_over_floor_n{n}"] = st["median"] / fl
    step = res["step_us"]
    if "pinv" in step:
        out["step_pinv_over_floor"] = step["pinv"]["median"] / fl
    if "qp-daqp" in step:
        out["step_qp_daqp_over_floor"] = step["qp-daqp"]["median"] / fl
    own = res.get("step_pinocchio_us")
    if own is not None:  # the Pinocchio calls of a team step per robot
        out["step_pinocchio_over_floor"] = own["total"] / fl
    parts = res.get("team_parts_n3")
    if parts is not None:  # a team step's parts alone, in sequence, and the step
        n_p = parts["n"]
        out["team_parts_alone_over_floor_n3"] = parts["parts_alone_sum_us"] / n_p / fl
        out["team_parts_sequence_over_floor_n3"] = \
            parts["parts_in_sequence_us"]["median"] / n_p / fl
        out["team_parts_step_over_floor_n3"] = parts["step_us"]["median"] / n_p / fl
    n1 = res["robot"].get("n_robots", 3)
    rtf = res["rtf_experiment1"]["median"]
    loop_us = 1e3 / (rtf * n1)  # wall us per robot per simulated ms
    out["loop_per_robot_ms_us"] = loop_us
    out["loop_over_floor_experiment1"] = loop_us / res["loop_floor_us"]
    if "100" in res.get("scaling", {}):
        out["rtf_n100"] = 1.0 / res["scaling"]["100"]["median"]
    mj = res.get("mujoco")
    if mj is not None:
        out["mujoco_tick_over_mj_step"] = mj["tick_over_mj_step"]
    for name, peer in res.get("peers", {}).items():
        key = "mobman_over_peer_daqp" if "mobman_over_peer_daqp" in peer else \
            "mobman_over_peer"
        out[f"qp_over_{name}"] = peer[key]
    for key, name in (("callgrind", "callgrind_team_step_over_floor"),
                      ("callgrind_n30", "callgrind_team_step_over_floor_n30")):
        cg = res.get(key)
        if cg and cg.get("available"):
            out[name] = cg["ratio"]
    cg = res.get("callgrind")
    if cg and cg.get("available"):  # the per-robot steps, no formation share
        for layer, val in cg.get("robot_step_ratio", {}).items():
            out[f"callgrind_step_{layer.replace('-', '_')}_over_floor"] = val
    for key, suffix in (("callgrind", ""), ("callgrind_n30", "_n30")):
        cg = res.get(key)
        if cg and cg.get("available") and "floors" in cg:  # Pinocchio's part of the ratio
            share = cg["floors"]["team_step_per_robot"]
            out[f"callgrind_team_step_pinocchio_floors{suffix}"] = \
                share["pinocchio"] + share["pinocchio_bindings"]
            if "step_pinocchio_over_floor" in cg:
                out[f"callgrind_step_pinocchio_over_floor{suffix}"] = \
                    cg["step_pinocchio_over_floor"]
        if cg and cg.get("available"):  # how fast the machine runs each: instructions per ns
            if key == "callgrind":
                out["instructions_per_ns_floor"] = cg["floor_instructions"] / (fl * 1e3)
            st = res.get("team_step_n_us", {}).get(str(cg["n"]))
            if st is not None:
                out[f"instructions_per_ns_team_step_n{cg['n']}"] = \
                    cg["team_step_instructions_per_robot"] / (st["median"] * 1e3)
    targets = {k: list(v) for k, v in TARGETS.items() if k in out}
    met = {k: (out[k] <= b if op == "<=" else out[k] >= b)
           for k, (op, b) in TARGETS.items() if k in out}
    return {"values": out, "targets": targets, "met": met}


@contextlib.contextmanager
def _pinned_threads() -> Iterator[list[dict[str, Any]]]:
    """Native thread pools limited to one thread (threadpoolctl), and what they are."""
    try:
        from threadpoolctl import threadpool_info, threadpool_limits
    except ImportError:
        yield []
        return
    with threadpool_limits(limits=1):
        pools = [{k: p.get(k) for k in ("user_api", "internal_api", "num_threads", "version")}
                 for p in threadpool_info()]
        yield pools


# ---------------------------------------------------------------------------- report
def _fmt(st: dict) -> str:
    return (f"{st['median']:9.2f}  [{st['q1']:8.2f}, {st['q3']:8.2f}]  "
            f"({st['min']:.2f}-{st['max']:.2f})")


def format_report(res: dict[str, Any]) -> str:
    """A plain-text table of :func:`run_benchmark`'s result."""
    m = res["machine"]
    lines = [
        f"machine: {m['cpu']}, {m['cores']} cores; python {m['python']}, numpy {m['numpy']}, "
        f"numba {m.get('numba', '?')}, pinocchio {m['pinocchio']}",
        f"robot: {res['robot']['name']} (nq={res['robot']['nq']}, nv={res['robot']['nv']})",
        "",
        f"{'per robot and control step [us]':40s} {'median':>9s}  {'[q1, q3]':>20s}  (min-max)",
    ]
    for name, st in res["layers_us"].items():
        lines.append(f"  layer {name:34s}{_fmt(st)}")
    for name, st in res["step_us"].items():
        lines.append(f"  full step, {name:29s}{_fmt(st)}")
    if "team_step_us" in res:
        lines.append(f"  TeamController.step (experiment 1) {'':5s}{_fmt(res['team_step_us'])}")
    for n, st in res.get("team_step_n_us", {}).items():
        if n != "3":
            lines.append(f"  TeamController.step, n = {n:14s}{_fmt(st)}")
    lines.append(f"  plant tick (experiment 1, batched) {'':5s}{_fmt(res['plant_tick_us'])}")
    if "plant_tick_reference_us" in res:
        lines.append(f"  plant tick, RobotPlant (reference) {'':4s}"
                     f"{_fmt(res['plant_tick_reference_us'])}")
    for n, st in res.get("plant_batch_tick_us", {}).items():
        lines.append(f"  plant tick, PlantBatch of n = {n:10s}{_fmt(st)}")
    fl = res["floor_us"]
    lines += [
        "",
        "Pinocchio floor [us]: " + ", ".join(
            f"{k} {v['median']:.2f}" for k, v in fl.items() if isinstance(v, dict)
        ),
        f"  control step floor {fl['control_step']:.2f} us, plant tick floor "
        f"{fl['plant_tick']:.2f} us; mobman / floor: " + ", ".join(
            f"{k} {v:.1f}x" for k, v in res["floor_ratio"].items()
        ),
        "",
        f"experiment 1 ({res['settings']['experiment1_duration_s']:g} s simulated): real-time "
        f"factor {_fmt(res['rtf_experiment1'])}",
        f"scaling (wall s per simulated s, {res['settings']['scaling_sim_s']:g} s runs):",
    ]
    for n, st in res["scaling"].items():
        pr = res["scaling_per_robot_us"][n]["median"]
        lines.append(f"  n = {n:>4s}  {_fmt(st)}   {pr:.1f} us per robot per ms")
    mj = res.get("mujoco")
    if mj is not None:
        lines.append(
            f"MuJoCo {mj['version']} plant, experiment 1: {mj['plant_tick_us']['median']:.1f} us "
            f"per robot per 1 ms tick, bare mj_step {mj['mj_step_us']['median']:.1f} us "
            f"({mj['tick_over_mj_step']:.2f}x); real-time factor {_fmt(mj['rtf_experiment1'])}"
        )
    for name, peer in res.get("peers", {}).items():
        line = (f"peer: {name} {peer.get(name + '_version', '?')} solve_ik on {peer['robot']} "
                f"{peer[name + '_solve_ik_us']['median']:.1f} us vs mobman's QP step "
                f"{peer['mobman_qp_step_us']['median']:.1f} us (OSQP): ratio {peer['ratio']:.1f}")
        if name + "_solve_ik_daqp_us" in peer:
            line += (f"; DAQP {peer[name + '_solve_ik_daqp_us']['median']:.1f} us vs "
                     f"{peer['mobman_qp_daqp_step_us']['median']:.1f} us")
        lines.append(line)
    for name, why in res.get("peers_skipped", {}).items():
        lines.append(f"peer: {name} skipped ({why})")
    for key in ("callgrind", "callgrind_n30"):
        cg = res.get(key)
        if cg is None:
            continue
        if cg.get("available"):
            per_robot = cg["team_step_instructions_per_robot"]
            lines.append(
                f"callgrind (n = {cg['n']}, {cg['steps']} steps): team step {per_robot:.0f} "
                f"instructions per robot, floor {cg['floor_instructions']:.0f}: "
                f"{cg['ratio']:.2f}x")
            for layer, val in cg.get("robot_step_instructions", {}).items():
                lines.append(f"  per-robot step, {layer}: {val:.0f} instructions "
                             f"({cg['robot_step_ratio'][layer]:.2f}x the floor)")
        else:
            lines.append(f"callgrind skipped: {cg['reason']}")
            break
    lines += _bounds_report(res)
    rat = res.get("ratios")
    if rat is not None:
        w = max([38, *map(len, rat["values"])])
        lines += ["", f"{'ratio':{w + 2}s} {'value':>9s}  target  met"]
        for k, v in rat["values"].items():
            tgt = rat["targets"].get(k)
            t = f"{tgt[0]} {tgt[1]:g}" if tgt else ""
            met = {True: "yes", False: "no"}.get(rat["met"].get(k), "")
            lines.append(f"  {k:{w}s} {v:9.2f}  {t:6s}  {met}")
    for solver, err in res.get("qp_errors", {}).items():
        lines.append(f"QP backend {solver} skipped: {err}")
    lines.append(f"(benchmark took {res['bench_wall_s']:.1f} s)")
    return "\n".join(lines)


#: the groups of :data:`mobman.experiments.bench_callgrind.GROUPS` as the report names them
_GROUP_NAMES = {"pinocchio": "Pinocchio", "pinocchio_bindings": "its bindings",
                "python": "Python", "numba_kernels": "Numba kernels",
                "numba_runtime": "Numba runtime", "numpy": "NumPy", "libc": "libc/libm",
                "other": "other", "unattributed": "unattributed"}


def _bounds_report(res: dict[str, Any]) -> list[str]:
    """The report's lines on what bounds the ratios (wall: the step's own Pinocchio calls,
    the team step's parts alone and in sequence; callgrind: where the instructions run).
    """
    fl = res["floor_us"]["control_step"]
    lines = ["", "what bounds the ratios (floor: the control-step floor of this run):"]
    own = res.get("step_pinocchio_us")
    if own is not None:
        calls = ", ".join(f"{k} {v['median']:.2f}" for k, v in own.items() if k != "total")
        lines.append(f"  the team step's own Pinocchio calls per robot: {own['total']:.2f} us "
                     f"= {own['total'] / fl:.2f} floors ({calls})")
    parts = res.get("team_parts_n3")
    if parts is not None:
        n = parts["n"]
        alone, seq = parts["parts_alone_sum_us"], parts["parts_in_sequence_us"]["median"]
        step = parts["step_us"]["median"]
        lines.append(
            f"  team step, n = {n} [us per step]: {step:.1f} ({step / n / fl:.2f} floors per "
            f"robot); its parts in sequence {seq:.1f} ({seq / n / fl:.2f}); the same parts "
            f"each alone {alone:.1f} ({alone / n / fl:.2f}): sequence / alone "
            f"{parts['sequence_over_alone']:.2f}x, step / sequence "
            f"{parts['step_over_sequence']:.2f}x")
        lines.append("    alone: " + ", ".join(f"{k} {v['median']:.1f}"
                                               for k, v in parts["parts_alone_us"].items()))
    for key in ("callgrind", "callgrind_n30"):
        cg = res.get(key)
        if not (cg and cg.get("available") and "breakdown" in cg):
            continue
        bd, floors = cg["breakdown"], cg["floors"]
        fl_i = bd["floor"]["total"]
        lines.append(f"  callgrind, n = {cg['n']}: where the instructions run, per robot "
                     f"(in floors of {fl_i:.0f} instructions):")
        rows = [("team step", "team_step_per_robot")] + [
            (f"per-robot step, {k[len('robot_step_'):]}", k) for k in floors
            if k.startswith("robot_step_")] + [("the step's Pinocchio calls",
                                                 "step_pinocchio_calls"), ("floor", "floor")]
        for label, k in rows:
            if k not in bd:
                continue
            groups = {g: c for g, c in bd[k]["groups"].items() if c}
            lines.append(f"    {label}: {bd[k]['total']:.0f} = " + ", ".join(
                f"{_GROUP_NAMES.get(g, g)} {c:.0f} ({c / fl_i:.2f})" for g, c in groups.items()))
        lines.append("    Pinocchio's library: team step "
                     f"{cg['pinocchio_over_floor_pinocchio']:.2f}x the floor's")
    vals = res.get("ratios", {}).get("values", {})
    speed = [(k[len("instructions_per_ns_"):], v) for k, v in vals.items()
             if k.startswith("instructions_per_ns_")]
    if speed:
        lines.append("  instructions per ns (callgrind's count over this run's wall time): "
                     + ", ".join(f"{k.replace('_', ' ')} {v:.2f}" for k, v in speed))
    return lines


def add_bench_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the flags of ``mobman bench`` to ``parser``."""
    parser.add_argument("--json", action="store_true", help="print the results as JSON only")
    parser.add_argument("--quick", action="store_true",
                        help="few calls, 1 s experiment 1, n = 3, 10 for 0.1 s (seconds)")
    parser.add_argument("--repeats", type=int, default=5, metavar="N",
                        help="timed repetitions of every measurement (median reported)")
    parser.add_argument("--number", type=int, default=None, metavar="K",
                        help="calls per timing sample, >= 1 (default 1000, quick 100)")
    parser.add_argument("--scaling", type=int, nargs="+", default=None, metavar="N",
                        help=f"robot counts of the scaling run (default {list(SCALING_N)})")
    parser.add_argument("--out", type=Path, default=None, metavar="PATH",
                        help=f"also write the JSON to this file, or to PATH/{OUT_NAME} when "
                             "PATH is an existing folder; checked before the benchmark runs "
                             "(a missing folder or an unwritable path: exit code 2)")
    parser.add_argument("--callgrind", type=int, default=0, metavar="N",
                        help="also count the instructions of N team steps against N floor "
                             "calls under valgrind --tool=callgrind (minutes; 0: off)")
    parser.add_argument("--clock", choices=sorted(CLOCKS), default="wall",
                        help="timer of the per-call timings (cpu: process time, steadier on a "
                             "loaded machine); whole runs are always wall time")


def _out_file(out: str | os.PathLike) -> Path:
    """The file ``--out`` names (``out/bench.json`` for an existing folder), probed for writing.

    Nothing is left behind: an existing file is opened for appending (not modified), a new one
    is created and removed again.

    Raises:
        ValueError: the file cannot be written (its folder is missing, it is a folder, no
            permission, ...); the message names the path.

    """
    path = Path(out)
    if path.is_dir():
        path = path / OUT_NAME
    if path.is_dir():
        raise ValueError(f"{path} is a folder")
    parent = path.parent
    if not parent.exists():
        raise ValueError(f"cannot write {path}: the folder {parent} does not exist")
    if not parent.is_dir():
        raise ValueError(f"cannot write {path}: {parent} is not a folder")
    try:
        if path.exists():
            with open(path, "ab"):
                pass
        else:
            with open(path, "xb"):
                pass
            path.unlink()
    except OSError as exc:
        raise ValueError(f"cannot write {path}: {exc.strerror or exc}") from None
    return path


def bench_command(args: argparse.Namespace) -> int:
    """Run ``mobman bench``; prints a table (or JSON with ``--json``). Returns the exit code.

    Every argument (``--repeats``, ``--number``, ``--scaling``, ``--out``) is checked before
    the benchmark runs: a bad one is exit code 2 with a message on stderr.
    """
    if args.repeats < 1:
        print("mobman bench: --repeats must be >= 1", file=sys.stderr)
        return 2
    number = getattr(args, "number", None)
    if number is not None and number < 1:
        print(f"mobman bench: --number must be >= 1, got {number}", file=sys.stderr)
        return 2
    if args.scaling is not None and any(n < 3 for n in args.scaling):
        print("mobman bench: --scaling needs robot counts >= 3", file=sys.stderr)
        return 2
    from mobman.experiments.scenario_schema import MAX_ROBOTS

    if args.scaling is not None and any(n > MAX_ROBOTS for n in args.scaling):
        print(f"mobman bench: --scaling takes at most {MAX_ROBOTS} robots (a run's bound)",
              file=sys.stderr)
        return 2
    number = getattr(args, "number", None)
    if number is not None and number > 10_000_000:
        print(f"mobman bench: --number must be <= 10000000, got {number}", file=sys.stderr)
        return 2
    repeats = getattr(args, "repeats", None)
    if repeats is not None and repeats > 10_000:
        print(f"mobman bench: --repeats must be <= 10000, got {repeats}", file=sys.stderr)
        return 2
    out = getattr(args, "out", None)
    if out is not None:
        try:
            out = _out_file(out)
        except ValueError as exc:
            print(f"mobman bench: --out {str(args.out)!r}: {exc}", file=sys.stderr)
            return 2
    set_clock(getattr(args, "clock", "wall"))
    log = None if args.json else (lambda s: print(s, file=sys.stderr, flush=True))
    callgrind = getattr(args, "callgrind", 0) or 0
    if callgrind < 0 or callgrind > 100_000:
        print(f"mobman bench: --callgrind must be between 0 and 100000, got {callgrind}",
              file=sys.stderr)
        return 2
    res = run_benchmark(args.quick, args.repeats, number, args.scaling, log, callgrind)
    text = json.dumps(res, indent=2, allow_nan=False)
    written = True
    if out is not None:
        try:
            out.write_text(text + "\n", encoding="utf-8")
        except OSError as exc:  # the path was writable when checked: report, keep the results
            print(f"mobman bench: could not write {out}: {exc.strerror or exc}",
                  file=sys.stderr)
            written = False
    print(text if args.json else format_report(res))
    bad = [k for k, v in _numbers(res) if not (math.isfinite(v) and v > 0)]
    return 1 if bad or not written else 0


def _numbers(obj: Any, prefix: str = "") -> list[tuple[str, float]]:
    """Every timing number of a result (machine info and settings excluded)."""
    out = []
    if isinstance(obj, dict):
        for k, v in obj.items():
            if prefix == "" and k in ("machine", "settings", "robot", "qp_errors",
                                      "peers_skipped", "thread_pools", "callgrind", "callgrind_n30",
                                      "ratios"):
                continue
            if prefix == "mujoco." and k == "version":
                continue
            if prefix.startswith("peers.") and prefix.count(".") == 2 and not (
                k.endswith("_us") or k.startswith("ratio")
            ):
                continue  # a peer's settings and notes, not timings
            out += _numbers(v, f"{prefix}{k}.")
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        out.append((prefix.rstrip("."), float(obj)))
    return out
