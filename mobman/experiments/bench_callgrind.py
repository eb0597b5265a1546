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
(:func:`mobman.experiments.bench_layers.team_part_calls`).
Callgrind's counters are zeroed before each part (at the ``nanosleep`` of the C library's
``usleep(0)``) and dumped after it (at the ``setitimer`` of ``ualarm(0, 0)``: functions the
interpreter does not call otherwise, and named even in a C library without symbols), so
imports, building and warm-up are not counted. The child's kernels are compiled for a generic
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

__all__ = ["CHILD", "callgrind_counts"]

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
        :func:`mobman.experiments.bench_layers.team_part_calls`) and ``valgrind`` (its
        version).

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
               "--zero-before=nanosleep", "--dump-before=setitimer", sys.executable, "-c", CHILD,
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
                 if line.startswith(("robot step:", "layer:", "team part:"))]
        counts = [(kind, name.strip(), _total(dump) / steps)
                  for (kind, name), dump in zip(parts, dumps[2:], strict=False)]
        robot = {name: val for kind, name, val in counts if kind == "robot step"}
        layers = {name: val for kind, name, val in counts if kind == "layer"}
        team_parts = {name: val for kind, name, val in counts if kind == "team part"}
    per_robot = team / (steps * n)
    per_floor = floor / steps
    return {"available": True, "steps": steps, "n": n,
            "team_step_instructions_per_robot": per_robot,
            "floor_instructions": per_floor, "ratio": per_robot / per_floor,
            "robot_step_instructions": robot,
            "robot_step_ratio": {k: val / per_floor for k, val in robot.items()},
            "layer_instructions": layers,
            "team_part_instructions": team_parts,
            "valgrind": version}
