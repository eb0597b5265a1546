"""The repeatable measure of ``mobman bench --callgrind N``: instructions executed by N team
steps against N calls of the Pinocchio floor, counted by Valgrind's callgrind.

Wall and process times on a shared machine move between runs; the number of instructions the
same code executes on the same inputs does not (to a few parts per million: the allocator and
the interpreter's caches). One child process, started under ``valgrind --tool=callgrind``,
builds experiment 1's controller, warms it up on the recorded states of a closed-loop run
(:func:`mobman.experiments.bench_layers.recorded_team`, recorded by the parent and replayed
from a reset), then runs N team steps and N floor calls (``computeFrameJacobian`` + two
``computeJointTorqueRegressor`` on the first robot, from Python as the timed floor is), then N
calls of the first robot's layers one by one on its first recorded state (kinematics pass,
eq. 18, its kinematic layer, eq. 20/25: the bench's per-robot step without the formation
share), the same with the QP on DAQP when installed, N calls of each of those layers alone,
and N calls of each part of a team step alone
(:func:`mobman.experiments.bench_layers.team_part_calls`); after the floor, N calls of the
Pinocchio calls a team step makes for its first robot
(:func:`mobman.experiments.bench_layers.step_pinocchio_call`). Each count is also taken apart
by the object whose code executed the instructions (:data:`GROUPS`: Pinocchio's library, its
Python bindings, the interpreter, Numba's compiled kernels and runtime, NumPy, the C library),
read from callgrind's output (:func:`object_instructions`).
Callgrind's counters are zeroed before each part (at the ``nanosleep`` of the C library's
``usleep(0)``) and dumped after it (at the ``setitimer`` of ``ualarm(0, 0)``: functions the
interpreter does not call otherwise, and named even in a C library without symbols), so
imports, building and warm-up are not counted (``--skip-plt=no``: the calls through the
libraries' linkage tables are counted where they execute and zeroed with the rest, so that
each dump's costs add up to its total). The child's kernels are compiled for a generic
x86-64 (``NUMBA_CPU_NAME=generic``) by one run of it without Valgrind, and loaded from Numba's
cache under Valgrind.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

__all__ = ["CHILD", "GROUPS", "callgrind_counts", "group_instructions", "object_instructions"]

#: The child's program: argv = steps, warm-up steps, team size, the recording (.npz).
CHILD = r"""
import ctypes, sys
import numpy as np
import pinocchio as pin
from mobman.experiments.bench_runs import experiment1, formation_scenario
from mobman.experiments.build import build_team

steps, warmup, n = (int(a) for a in sys.argv[1:4])
rec = np.load(sys.argv[4])
libc = ctypes.CDLL(None)
k = len(rec["t"])
team = build_team(experiment1(k * 0.01) if n == 3 else formation_scenario(n, k * 0.01))
ts = [float(x) for x in rec["t"]]
# each robot's rows as plain float64 arrays, as a user's loop passes them
q_rows = [rec[f"q{i}"] for i in range(n)]
v_rows = [rec[f"v{i}"] for i in range(n)]
qs = [[q_rows[i][j] for i in range(n)] for j in range(k)]
vs = [[v_rows[i][j] for i in range(n)] for j in range(k)]
state = [0]

def step():
    k = state[0]
    if k == len(ts):
        team.reset()
        k = 0
    state[0] = k + 1
    return team.step(ts[k], qs[k], vs[k])

team.reset()
for _ in range(warmup):
    step()
model = team.robots[0].model
m, d = model.model, model.data
q = qs[0][0]
qd = np.full(model.nq, 0.1)
frame, lwa = model.ee_frame_id, pin.LOCAL_WORLD_ALIGNED
for _ in range(10):
    pin.computeFrameJacobian(m, d, q, frame, lwa)
    pin.computeJointTorqueRegressor(m, d, q, qd, qd)
libc.usleep(0)
for _ in range(steps):
    step()
libc.ualarm(0, 0)
libc.usleep(0)
for _ in range(steps):
    pin.computeFrameJacobian(m, d, q, frame, lwa)
    pin.computeJointTorqueRegressor(m, d, q, qd, qd)
    pin.computeJointTorqueRegressor(m, d, q, qd, qd)
libc.ualarm(0, 0)
# the Pinocchio calls a team step makes for the first robot, on the layers' own buffers
from mobman.experiments.bench_layers import step_pinocchio_call
own = step_pinocchio_call(team.robots[0], q, team.tip_over, 0)
for _ in range(10):
    own()
print("pinocchio calls: step", flush=True)
libc.usleep(0)
for _ in range(steps):
    own()
libc.ualarm(0, 0)
# the first robot's layers called one by one on its first recorded state, as the bench's
# per-robot step: with its own kinematic layer, then with the QP on DAQP when installed
from mobman.experiments.bench_layers import robot_layer_calls, robot_step_calls
rc = team.robots[0]
for name, call in robot_step_calls(rc, qs[0][0], vs[0][0], 0.01).items():
    for _ in range(10):
        call()
    call.reset()
    print("robot step:", name, flush=True)
    libc.usleep(0)
    for _ in range(steps):
        call()
    libc.ualarm(0, 0)
# and each of those layers alone
for name, call in robot_layer_calls(rc, qs[0][0], vs[0][0], 0.01).items():
    for _ in range(10):
        call()
    print("layer:", name, flush=True)
    libc.usleep(0)
    for _ in range(steps):
        call()
    libc.ualarm(0, 0)
# each part of a team step alone, at the last counted step's state
from mobman.experiments.bench_layers import team_part_calls
k = state[0] - 1
for name, call in team_part_calls(team, ts[k], qs[k], vs[k]).items():
    for _ in range(10):
        call()
    print("team part:", name, flush=True)
    libc.usleep(0)
    for _ in range(steps):
        call()
    libc.ualarm(0, 0)
"""


#: Where the instructions of a dump execute, by the object (executable or shared library)
#: that holds the code: group -> regular expression on the object's path (the first group
#: whose expression matches; ``"other"`` for none). Numba's compiled kernels live in memory
#: that LLVM maps with no file behind it, which Valgrind names ``???`` (so does any other code
#: without an object; CPython 3.11 makes none).
GROUPS: dict[str, str] = {
    "pinocchio": r"/libpinocchio[^/]*$",
    "pinocchio_bindings": r"/(pinocchio_pywrap[^/]*|libboost_python[^/]*|libeigenpy[^/]*)$",
    "python": r"(/python3[.\d]*|/libpython[^/]*|/lib-dynload/[^/]*)$",
    "numba_kernels": r"^\?\?\?$",
    "numba_runtime": r"/numba/",
    "numpy": r"/numpy(\.libs)?/",
    "libc": r"/(libc|libm|libpthread|ld-linux[^/]*)[.-][^/]*$",
    "other": r"",
}


#: how callgrind names a call's stub in a library's procedure linkage table (its object is
#: ``???``); its instructions are the caller's
_PLT = "[PLT]"


def object_instructions(path: str | os.PathLike) -> tuple[dict[str, int], dict[str, int], int]:
    """The instructions of one callgrind dump by object (self cost: each instruction counted
    once, in the object whose code executed it), the C library's share of them by the object
    that called into it, and the dump's total (its ``summary:`` line).

    The self costs add up to the total when Valgrind ran with ``--skip-plt=no`` (otherwise
    the cost of the calls through a library's procedure linkage table is charged to the
    calling line and is not zeroed with the other counters). The stubs of the procedure
    linkage tables (``[PLT]``, which callgrind puts in no object) count as their callers'
    code. The C library's (libc, libm)
    instructions are shared out over the objects that call it: each of its functions' self
    cost in proportion to the inclusive cost of the calls from each caller (a caller inside
    the C library passes its own shares on), so that they add up to the C library's self
    cost.

    Reads callgrind's format: ``ob=`` / ``fn=`` name the current object and function,
    ``cob=`` / ``cfn=`` the called ones, with name compression (``(id) name`` the first
    time, ``(id)`` after; a call without ``cob=`` stays in the caller's object); a cost line
    (the positions of the ``positions:`` header, then the events, the first one ``Ir``)
    after a ``calls=`` line is the call's inclusive cost, every other cost line a self cost
    of the current function.

    Raises:
        RuntimeError: no total in the file.

    """
    names: dict[str, dict[str, str]] = {"ob": {}, "fn": {}}
    own: dict[tuple[str, str], int] = {}
    calls: dict[tuple[str, str], dict[tuple[str, str], int]] = {}  # callee -> caller -> cost
    libc_re = re.compile(GROUPS["libc"])
    ob = fn = cob = cfn = ""
    in_call = False
    npos = 1  # position fields before the costs
    total = None
    with open(path, encoding="utf-8", errors="replace") as fh:
        for line in fh:
            head = line[:1]
            if head.isdigit() or head in "+-*":
                parts = line.split()
                cost = int(parts[npos]) if len(parts) > npos else 0
                if in_call:
                    in_call = False
                    if libc_re.search(cob) or cfn.endswith(_PLT):
                        into = calls.setdefault((cob, cfn), {})
                        into[(ob, fn)] = into.get((ob, fn), 0) + cost
                    cob = ob  # the next call's cob= is omitted when it is the caller's
                else:
                    own[(ob, fn)] = own.get((ob, fn), 0) + cost
                continue
            key, sep, val = line.rstrip("\n").partition("=")
            if sep:
                if key == "ob":
                    ob = cob = _name(names["ob"], val)
                elif key == "cob":
                    cob = _name(names["ob"], val)
                elif key == "fn":
                    fn = _name(names["fn"], val)
                    cob = ob
                elif key == "cfn":
                    cfn = _name(names["fn"], val)
                elif key == "calls":
                    in_call = True
                continue
            if line.startswith("positions:"):  # "line" (the default), or "instr line"
                npos = len(line.split()) - 1
                continue
            found = re.match(r"(?:summary|totals):\s+(\d+)", line)
            if found and total is None:
                total = int(found.group(1))
    if total is None:
        raise RuntimeError(f"no instruction total in {path}")
    by_object: dict[str, int] = {}
    libc_by_caller: dict[str, float] = {}
    memo: dict[tuple[str, str], dict[str, float]] = {}
    plt: dict[str, float] = {}
    for (o, f), cost in own.items():
        if f.endswith(_PLT):  # a linkage stub: its caller's code
            for caller, share in _callers((o, f), calls, libc_re, memo, set()).items():
                plt[caller] = plt.get(caller, 0.0) + cost * share
            continue
        by_object[o] = by_object.get(o, 0) + cost
        if libc_re.search(o):
            for caller, share in _callers((o, f), calls, libc_re, memo, set()).items():
                libc_by_caller[caller] = libc_by_caller.get(caller, 0.0) + cost * share
    _add_rounded(by_object, plt)
    return by_object, _add_rounded({}, libc_by_caller), total


def _add_rounded(into: dict[str, int], shares: dict[str, float]) -> dict[str, int]:
    """``into`` plus the shares rounded to whole instructions, their sum kept (the largest
    share takes the rounding's remainder).
    """
    if shares:
        whole = {o: round(c) for o, c in shares.items()}
        top = max(shares, key=shares.__getitem__)
        whole[top] += round(sum(shares.values())) - sum(whole.values())
        for o, c in whole.items():
            into[o] = into.get(o, 0) + c
    return into


def _callers(f: tuple[str, str], calls: dict, libc_re: re.Pattern, memo: dict,
             seen: set) -> dict[str, float]:
    """The C library function's or linkage stub's ``f`` shares by calling object outside the
    C library and the stubs (its own object where no such caller is found): fractions adding
    up to 1.
    """
    if f in memo:
        return memo[f]
    into = calls.get(f, {})
    weight = sum(into.values())
    if weight <= 0 or f in seen:
        return {f[0]: 1.0}
    out: dict[str, float] = {}
    for caller, cost in into.items():
        sub = (_callers(caller, calls, libc_re, memo, seen | {f})
               if libc_re.search(caller[0]) or caller[1].endswith(_PLT) else {caller[0]: 1.0})
        for o, x in sub.items():
            out[o] = out.get(o, 0.0) + cost / weight * x
    memo[f] = out
    return out


def _name(names: dict[str, str], val: str) -> str:
    """A compressed name: ``(id) name`` defines id, ``(id)`` refers to it."""
    if val.startswith("("):
        ident, _, rest = val.partition(")")
        if rest:
            names[ident] = rest.strip()
        return names.get(ident, rest.strip())
    return val


def group_instructions(objects: dict[str, int]) -> dict[str, int]:
    """Instructions by object (:func:`object_instructions`) summed by :data:`GROUPS` (every
    group present, 0 where none).
    """
    out = dict.fromkeys(GROUPS, 0)
    pats = [(g, re.compile(rx)) for g, rx in GROUPS.items()]
    for obj, cost in objects.items():
        out[next(g for g, rx in pats if rx.search(obj))] += cost
    return out


def _breakdown(path: Path, per: float) -> dict[str, Any]:
    """A dump's instructions: ``total``, ``groups`` (by :data:`GROUPS`, and
    ``"unattributed"``: the total less the groups' sum, 0 unless Valgrind charged some cost
    to no object) and ``libc_by_caller`` (the calls into the C library by calling group),
    each divided by ``per`` (the calls or robot steps the dump counted).
    """
    own, libc, total = object_instructions(path)
    groups = group_instructions(own)
    groups["unattributed"] = total - sum(groups.values())  # 0 with --skip-plt=no
    return {"total": total / per,
            "groups": {g: c / per for g, c in groups.items()},
            "libc_by_caller": {g: c / per for g, c in group_instructions(libc).items() if c}}


def _total(path: Path) -> int:
    """The total instruction count of one callgrind dump."""
    text = path.read_text(encoding="utf-8", errors="replace")
    found = re.search(r"^(?:summary|totals):\s+(\d+)", text, re.MULTILINE)
    if found is None:
        raise RuntimeError(f"no instruction total in {path}")
    return int(found.group(1))


def callgrind_counts(steps: int, n: int = 3, warmup: int = 50, timeout_s: float = 3600.0,
                     source: str | os.PathLike | None = None) -> dict[str, Any]:
    """Instructions per team step per robot and per floor call, counted by callgrind.

    Args:
        steps: team steps (and floor calls) counted, >= 1.
        n: robots in the team (3: experiment 1).
        warmup: team steps run before counting.
        timeout_s: the child's time limit [s] (under Valgrind it runs ~50x slower).
        source: a folder whose ``mobman`` package the child imports first (another checkout,
            to count its code on the same inputs); None: the current folder's.

    Returns:
        ``{"available": False, "reason": ...}`` without Valgrind; otherwise ``available``,
        ``steps``, ``n``, ``team_step_instructions_per_robot``, ``floor_instructions``,
        ``ratio`` (the first over the second), ``robot_step_instructions`` (per call of the
        first robot's layers one by one, the bench's per-robot step without the formation
        share, keyed by kinematic layer: the team's own, ``"qp-daqp"`` when DAQP is
        installed; :func:`mobman.experiments.bench_layers.robot_step_calls`),
        ``robot_step_ratio`` (those over the floor), ``layer_instructions`` (per call of
        each of those layers alone, the robot's own kinematic layer as ``"kinematic"``;
        :func:`mobman.experiments.bench_layers.robot_layer_calls`),
        ``team_part_instructions`` (per call of each part of a team step alone, the whole
        team's, keyed as :data:`mobman.experiments.bench_layers.TEAM_PARTS`;
        :func:`mobman.experiments.bench_layers.team_part_calls`), ``valgrind`` (its
        version), and what bounds the ratios: ``breakdown`` (the instructions of the team
        step per robot, of the floor, of each per-robot step and of the step's own Pinocchio
        calls by where they execute, :data:`GROUPS`), ``floors`` (those of the team step and
        the per-robot steps in floors, adding up to their ratios),
        ``pinocchio_over_floor_pinocchio``, ``step_pinocchio_instructions`` and
        ``step_pinocchio_over_floor`` (the Pinocchio calls a team step makes for one robot,
        :func:`mobman.experiments.bench_layers.step_pinocchio_call`, over the floor).

    Raises:
        ValueError: ``steps`` below 1.
        RuntimeError: the child failed (its stderr's last lines in the message).

    """
    if steps < 1:
        raise ValueError("steps must be >= 1")
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        return {"available": False, "reason": "valgrind is not installed (on PATH)"}
    version = subprocess.run([valgrind, "--version"], capture_output=True, text=True,
                             check=False).stdout.strip()
    # the compiled kernels for a generic x86-64: Valgrind reports another processor than the
    # host's, so kernels cached for the host would all be compiled again under Valgrind
    # (tens of minutes); a run of the child without Valgrind first fills the cache for it
    env = dict(os.environ, PYTHONHASHSEED="0", OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1",
               MKL_NUM_THREADS="1", NUMBA_NUM_THREADS="1", NUMBA_CPU_NAME="generic")
    cwd = os.fspath(source) if source is not None else os.getcwd()
    env["PYTHONPATH"] = os.pathsep.join(p for p in (cwd, env.get("PYTHONPATH", "")) if p)
    import numpy as np

    from mobman.experiments.bench_layers import recorded_team

    _, ts, qs, vs = recorded_team(n, steps + warmup)
    with tempfile.TemporaryDirectory(prefix="mobman-callgrind-") as tmp:
        rec = Path(tmp) / "recording.npz"
        rows = {}
        for i in range(n):  # one (steps, nq) and one (steps, nv) array per robot
            rows[f"q{i}"] = np.array([qs[k][i] for k in range(len(ts))], dtype=float)
            rows[f"v{i}"] = np.array([vs[k][i] for k in range(len(ts))], dtype=float)
        np.savez(rec, t=np.asarray(ts), **rows)
        warm = subprocess.run([sys.executable, "-c", CHILD, "1", "1", str(n), str(rec)],
                              capture_output=True, text=True, env=env, cwd=cwd,
                              timeout=timeout_s, check=False)
        if warm.returncode != 0:
            tail = "\n".join(warm.stderr.strip().splitlines()[-5:])
            raise RuntimeError(f"callgrind child failed without Valgrind (exit "
                               f"{warm.returncode}): {tail}")
        out = Path(tmp) / "callgrind.out"
        cmd = [valgrind, "--tool=callgrind", f"--callgrind-out-file={out}",
               "--zero-before=nanosleep", "--dump-before=setitimer", "--skip-plt=no",
               sys.executable, "-c", CHILD,
               str(steps), str(warmup), str(n), str(rec)]
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=cwd,
                              timeout=timeout_s, check=False)
        dumps = sorted((p for p in Path(tmp).glob("callgrind.out.*") if p.suffix[1:].isdigit()),
                       key=lambda p: int(p.suffix[1:]))
        if proc.returncode != 0 or len(dumps) < 2:
            tail = "\n".join(proc.stderr.strip().splitlines()[-5:])
            raise RuntimeError(f"callgrind child failed (exit {proc.returncode}): {tail}")
        team, floor = _total(dumps[0]), _total(dumps[1])
        parts = [line.split(":", 1) for line in proc.stdout.splitlines()
                 if line.startswith(("pinocchio calls:", "robot step:", "layer:", "team part:"))]
        named = [(kind, name.strip(), dump)
                 for (kind, name), dump in zip(parts, dumps[2:], strict=False)]
        counts = [(kind, name, _total(dump) / steps) for kind, name, dump in named]
        robot = {name: val for kind, name, val in counts if kind == "robot step"}
        layers = {name: val for kind, name, val in counts if kind == "layer"}
        team_parts = {name: val for kind, name, val in counts if kind == "team part"}
        per_robot = team / (steps * n)
        per_floor = floor / steps
        where = {"team_step_per_robot": _breakdown(dumps[0], steps * n),
                 "floor": _breakdown(dumps[1], steps)}
        where.update({f"robot_step_{name}": _breakdown(dump, steps)
                      for kind, name, dump in named if kind == "robot step"})
        own = [_breakdown(dump, steps) for kind, _, dump in named if kind == "pinocchio calls"]
    out = {"available": True, "steps": steps, "n": n,
           "team_step_instructions_per_robot": per_robot,
           "floor_instructions": per_floor, "ratio": per_robot / per_floor,
           "robot_step_instructions": robot,
           "robot_step_ratio": {k: val / per_floor for k, val in robot.items()},
           "layer_instructions": layers,
           "team_part_instructions": team_parts,
           "valgrind": version}
    out.update(_bounds(where, own[0] if own else None))
    return out


def _bounds(where: dict[str, dict[str, Any]], own: dict[str, Any] | None) -> dict[str, Any]:
    """What bounds the instruction ratios: ``breakdown`` (each dump's instructions by group,
    :data:`GROUPS`), ``floors`` (each group of the team step and of the per-robot steps in
    floors: the floor's total instructions; they add up to the step's ratio),
    ``pinocchio_over_floor_pinocchio`` (the team step's instructions in Pinocchio's library
    per robot over the floor's) and, with the count of the step's own Pinocchio calls
    (``own``), ``step_pinocchio_instructions`` and ``step_pinocchio_over_floor``: the
    Pinocchio calls a team step makes for one robot, called from Python as the floor is,
    over the floor.
    """
    floor = where["floor"]
    fl = floor["total"]
    out: dict[str, Any] = {
        "breakdown": where,
        "floors": {key: {g: c / fl for g, c in bd["groups"].items()}
                   for key, bd in where.items() if key != "floor"},
        "pinocchio_over_floor_pinocchio": (where["team_step_per_robot"]["groups"]["pinocchio"]
                                           / floor["groups"]["pinocchio"]),
    }
    if own is not None:
        where["step_pinocchio_calls"] = own
        out["step_pinocchio_instructions"] = own["total"]
        out["step_pinocchio_over_floor"] = own["total"] / fl
    return out
