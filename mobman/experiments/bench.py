"""``mobman bench``: how long each layer of Fig. 1 takes, per robot and control step.

Measured in one run (medians of repeated timings, warm-up runs not counted, spread as the
inter-quartile range and min/max):

- ``layers_us``: one robot's share of every layer per control step [us]: kinematics pass
  (eq. 1, 15), planning + formation (eq. 7, divided by n), secondary objectives (eq. 18),
  kinematic control (eq. 13 pinv, QP per installed solver), adaptive compensation (eq. 20, 25);
- ``step_us``: the full per-robot control step keyed by kinematic backend (``"pinv"``,
  ``"qp-osqp"``, ...), formation share included;
- ``team_step_us``: one robot's share of a whole :meth:`mobman.TeamController.step` of
  experiment 1 (planning, formation, avoidance, eq. 18, eq. 13, eq. 20/25, input checks) [us];
- ``peers``: with pink installed, ``peers["pink"]``: pink's ``solve_ik`` and mobman's QP step
  on the same robot and end-effector task, and their ``ratio``
  (:mod:`mobman.experiments.bench_peers`);
- ``mujoco``: experiment 1 on the MuJoCo plant: ``plant_tick_us`` (one robot's share of a
  1 ms ``mj_step``, as the loop runs it) and ``rtf_experiment1``;
- ``plant_tick_us``: one robot's share of a plant tick (1 kHz) as the loop runs it (experiment
  1's plants stepped together by :class:`mobman.world.plant.PlantBatch`) [us];
  ``plant_tick_reference_us``: the one-robot NumPy reference
  :meth:`mobman.world.plant.RobotPlant.step`;
- ``floor_us``: the bare Pinocchio calls these rely on (``computeFrameJacobian``, ``crba``,
  ``rnea``, two ``computeJointTorqueRegressor``), and ``floor_ratio``, mobman over the floor;
- ``rtf_experiment1``: real-time factor (simulated / wall time of the loop) of the paper's
  experiment 1 (``examples/paper_experiment1.toml``);
- ``scaling``: wall seconds per simulated second with n robots (keys are n as strings), and
  ``scaling_per_robot_us``: wall time per robot per simulated millisecond [us].

Every timing is ``{"median", "q1", "q3", "min", "max", "n"}``. The measures live in
:mod:`mobman.experiments.bench_layers` (per-call timings), :mod:`mobman.experiments.bench_runs`
(whole runs), :mod:`mobman.experiments.bench_mujoco` and the timers in
:mod:`mobman.experiments.bench_timers`; this module runs them all, reports and is the command.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mobman.experiments.bench_layers import (
    QP_SOLVERS,
    layer_timings,
    plant_batch_timings,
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

__all__ = ["CLOCKS", "OUT_NAME", "QP_SOLVERS", "SCALING_N", "add_bench_arguments",
           "bench_command", "examples_dir", "experiment1", "format_report",
           "formation_scenario", "layer_timings", "machine_info", "mujoco_timings",
           "plant_batch_timings", "rtf_experiment1", "run_benchmark", "scaling", "summarize",
           "team_step_timings", "time_us"]

#: Robot counts of the scaling run (full mode; ``--quick`` uses the first two).
SCALING_N = (3, 10, 30, 100)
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
) -> dict[str, Any]:
    """Every measurement of the module docstring, as a JSON-serialisable dict."""
    if repeats < 1:
        raise ValueError("repeats must be >= 1")
    if number is not None and number < 1:
        raise ValueError("number must be >= 1 (or None for the default)")
    say = log or (lambda s: None)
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
    result["team_step_us"] = team_step_timings(number, repeats)
    say("peers ...")
    from mobman.experiments.bench_peers import pink_peer

    peers = {}
    pink = pink_peer(max(1, number // 5), repeats)
    if pink is not None:
        peers["pink"] = pink
    result["peers"] = peers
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
    result["bench_wall_s"] = time.perf_counter() - t0
    return result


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
            f"per robot per 1 ms step; real-time factor {_fmt(mj['rtf_experiment1'])}"
        )
    pink = res.get("peers", {}).get("pink")
    if pink is not None:
        lines.append(
            f"peer: pink {pink['pink_version']} solve_ik on {pink['robot']} "
            f"{pink['pink_solve_ik_us']['median']:.1f} us vs mobman's QP step "
            f"{pink['mobman_qp_step_us']['median']:.1f} us: ratio {pink['ratio']:.1f}"
        )
    for solver, err in res.get("qp_errors", {}).items():
        lines.append(f"QP backend {solver} skipped: {err}")
    lines.append(f"(benchmark took {res['bench_wall_s']:.1f} s)")
    return "\n".join(lines)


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
    res = run_benchmark(args.quick, args.repeats, number, args.scaling, log)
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
            if prefix == "" and k in ("machine", "settings", "robot", "qp_errors"):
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
