"""What a run records: :class:`Results` (one row per control step), checkpoints of it, the
formation-breakdown check, and the laser beams drawn in the replay.
"""

from __future__ import annotations

import contextlib
import math
import operator
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mobman.control.team import TeamCommand, TeamController
from mobman.jit import jit
from mobman.world.faults import Faults
from mobman.world.plant import GATHER_FROM, GroundTruth, TeamRows

__all__ = ["LASER_HEIGHT_M", "RAYS_RECORDED", "BreakdownError", "DiskArrays", "Recorder",
           "Results", "memory_budget_bytes", "recording_bytes"]

#: beams of each scan kept for the replay, and the height they are drawn at [m]
RAYS_RECORDED = 15
LASER_HEIGHT_M = 0.2


@dataclass
class Results:
    """Time series recorded at the control rate, plus run metadata."""

    t: np.ndarray
    r: np.ndarray
    r_desired: np.ndarray
    r_tilde: np.ndarray
    h: np.ndarray
    h_desired: np.ndarray
    q: list[np.ndarray]
    v: list[np.ndarray]
    v_c: list[np.ndarray]
    v_ref: list[np.ndarray]
    chi_hat: list[np.ndarray]
    min_clearance: np.ndarray
    internal_force: np.ndarray
    variable_names: list[str]
    robot_names: list[str]
    wall_time_s: float = 0.0
    completed: bool = True
    stop_reason: str = ""
    n_steps: int = 0
    info: dict = field(default_factory=dict)

    def truncated(self, n: int) -> Results:
        """The first n samples."""
        return Results(
            self.t[:n], self.r[:n], self.r_desired[:n], self.r_tilde[:n], self.h[:n],
            self.h_desired[:n], [a[:n] for a in self.q], [a[:n] for a in self.v],
            [a[:n] for a in self.v_c], [a[:n] for a in self.v_ref],
            [a[:n] for a in self.chi_hat], self.min_clearance[:n], self.internal_force[:n],
            self.variable_names,
            self.robot_names, self.wall_time_s, self.completed, self.stop_reason, n, self.info,
        )


def recording_bytes(team: TeamController, n_samples: int, rays: bool) -> int:
    """The memory [bytes] a :class:`Recorder` preallocates for ``n_samples``."""
    n, nvar = team.n, team.formation.formation.n_vars
    per = 1 + 3 * nvar + 6 * n + 2  # t, r, r_d, r_tilde, h, h_d, clearance, internal force
    per += sum(m.nq + 3 * m.nv + m.n_params for m in team.models)
    if rays:
        per += n * RAYS_RECORDED * 6
    return 8 * per * n_samples


def memory_budget_bytes() -> int:
    """What a run may preallocate for its recording, and the most an untrusted array file
    may decompress to: a quarter of the memory this process may still take
    (:func:`mobman.files.memory_available_bytes`: physical memory, ``RLIMIT_AS`` /
    ``RLIMIT_DATA``, the cgroup's ``memory.max``).
    """
    from mobman.files import memory_available_bytes

    return memory_available_bytes() // 4


class DiskArrays:
    """Arrays backed by files in one folder (``numpy.memmap``): a long run's recording streams
    to disk as it is written, the memory holding only the pages in use.

    Each file is created new (``O_EXCL``, ``O_NOFOLLOW``: never through a link planted in the
    folder) and sparse until written. :meth:`close` drops the files (after the run folder's
    ``timeseries.npz`` has been written from the arrays).

    Args:
        folder: an existing folder mobman owns (e.g. ``<run folder>/.recording``).

    """

    def __init__(self, folder: str | os.PathLike) -> None:
        self.folder = Path(folder)
        self.paths: list[Path] = []

    def new(self, shape: int | tuple[int, ...], fill: float) -> np.ndarray:
        """A float64 array of ``shape`` on disk, every entry ``fill`` where it is read before
        being written (NaN: "not recorded").
        """
        shape = (shape,) if isinstance(shape, int) else tuple(shape)
        path = self.folder / f"array{len(self.paths)}.f64"
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
        self.paths.append(path)
        size = 8 * int(np.prod(shape))
        with os.fdopen(fd, "r+b") as f:
            f.truncate(size)
            a = np.memmap(f, dtype=np.float64, mode="r+", shape=shape)
        if fill != 0.0:
            _fill_in_chunks(a, fill)  # a chunk at a time: the memory holds one chunk
        return a

    def close(self) -> None:
        """Remove the files (the arrays must not be used afterwards)."""
        for path in self.paths:
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
        self.paths.clear()


def _fill_in_chunks(a: np.ndarray, fill: float, chunk: int = 1 << 20) -> None:
    """``a[:] = fill``, ``chunk`` entries at a time (each written page can be paged out)."""
    flat = a.reshape(-1)
    for k in range(0, flat.size, chunk):
        flat[k : k + chunk] = fill


class BreakdownError(Exception):
    """The formation broke down (reported in the results, not raised to the caller)."""


class Recorder:
    """Owns a run's :class:`Results`: records every control step, writes checkpoints, checks
    for a formation breakdown.

    Args:
        team: the controller (labels, sizes, variable names, the estimates chi_hat).
        n_samples: rows to allocate.
        faults: the breakdown limits and what to do on a breakdown.
        rays: record the replay's laser beams.
        checkpoint_every_s: wall time between checkpoints [s].
        spill: where the arrays live when the recording is streamed to disk
            (:class:`DiskArrays`); None: in memory.

    """

    def __init__(
        self, team: TeamController, n_samples: int, faults: Faults, rays: bool,
        checkpoint_every_s: float = 5.0, spill: DiskArrays | None = None,
    ) -> None:
        N, n = n_samples, team.n
        F = team.formation.formation
        models = team.models
        self.team = team
        self.faults = faults
        new = np.full if spill is None else spill.new
        nan = np.nan
        series = {name: _TeamSeries(new, N, [size(m) for m in models]) for name, size in (
            ("q", lambda m: m.nq), ("v", lambda m: m.nv), ("v_c", lambda m: m.nv),
            ("v_ref", lambda m: m.nv), ("chi_hat", lambda m: m.n_params))}
        self.res = Results(
            t=new(N, nan), r=new((N, F.n_vars), nan),
            r_desired=new((N, F.n_vars), nan), r_tilde=new((N, F.n_vars), nan),
            h=new((N, n, 3), nan), h_desired=new((N, n, 3), nan),
            q=series["q"].arrays, v=series["v"].arrays, v_c=series["v_c"].arrays,
            v_ref=series["v_ref"].arrays, chi_hat=series["chi_hat"].arrays,
            min_clearance=new(N, nan),
            internal_force=new(N, nan),
            variable_names=list(F.variable_names),
            robot_names=[m.name for m in models],
        )
        #: the per-robot series, each written a row of the whole team at a time
        self._series = (series["q"], series["v"], series["v_c"], series["v_ref"],
                        series["chi_hat"])
        self._comps = [rc.compensation for rc in team.robots]  # their estimates chi_hat
        #: below GATHER_FROM robots, per robot: the arrays its rows go to and its compensation
        #: layer (fewer instructions than a call per series)
        self._rows = None if n >= GATHER_FROM else list(zip(
            self.res.q, self.res.v, self.res.v_c, self.res.v_ref, self.res.chi_hat, self._comps,
            strict=True))
        self._h = self.res.h.reshape(N, 3 * n)  # views: one row per sample
        self._hd = self.res.h_desired.reshape(N, 3 * n)
        self._angles = np.asarray(F.angle_mask, dtype=bool)
        self._limits = np.where(self._angles, faults.breakdown_angle_rad,
                                faults.breakdown_position_m)
        self.rays = [new((N, RAYS_RECORDED, 2, 3), nan) for _ in models] if rays else None
        self._ray_beams: dict[int, np.ndarray] = {}  # beams drawn in the replay, per beam count
        self.breakdown: dict | None = None
        self.checkpoint_every_s = checkpoint_every_s
        self._next_checkpoint = time.perf_counter() + checkpoint_every_s

    def record(
        self, k: int, cmd: TeamCommand, truth: GroundTruth, scans: Sequence | None = None
    ) -> None:
        """Row k: the command, the true state, the estimates, the clearance, the beams."""
        res = self.res
        res.t[k] = cmd.t
        res.r[k] = cmd.r
        res.r_desired[k] = cmd.r_d
        res.r_tilde[k] = cmd.r_tilde
        self._h[k] = cmd.x
        self._hd[k] = cmd.x_d
        res.min_clearance[k] = truth.min_clearance_m
        res.internal_force[k] = truth.internal_force_n
        if self._rows is not None:  # a small team: robot by robot
            for (q, v, v_c, v_ref, chi, comp), qi, vi, v_ci, v_refi in zip(
                    self._rows, truth.q, truth.v, cmd.v_c, cmd.v_ref, strict=True):
                q[k] = qi
                v[k] = vi
                v_c[k] = v_ci
                v_ref[k] = v_refi
                chi[k] = comp.chi_hat
            if self.rays is not None and scans is not None:
                self._record_rays(k, truth.q, scans)
            return
        q, v, v_c, v_ref, chi = self._series
        q.write(k, truth.q)
        v.write(k, truth.v)
        v_c.write(k, cmd.v_c)
        v_ref.write(k, cmd.v_ref)
        chi.write(k, list(map(_chi_hat, self._comps)))
        if self.rays is not None and scans is not None:
            self._record_rays(k, truth.q, scans)

    def check_breakdown(self, t: float, r_tilde: np.ndarray) -> bool:
        """Record the first breakdown; True when the run must stop for it."""
        f = self.faults
        if t < f.breakdown_after_s or not _exceeds(r_tilde, self._limits):
            return False
        if self.breakdown is None:
            self.breakdown = {"t": t, "reason": self._breakdown_reason(r_tilde)}
            return f.on_breakdown == "stop"
        return False

    def _breakdown_reason(self, r_tilde: np.ndarray) -> str:
        f, angles = self.faults, self._angles
        bad_len = np.abs(r_tilde[~angles]) > f.breakdown_position_m
        bad_ang = np.abs(r_tilde[angles]) > f.breakdown_angle_rad
        names = np.array(self.res.variable_names)
        worst = list(names[~angles][bad_len]) + list(names[angles][bad_ang])
        return (
            "formation breakdown: errors beyond the limits on " + ", ".join(worst)
            + f" (faults.breakdown_position_m = {f.breakdown_position_m} m, "
            f"faults.breakdown_angle_rad = {f.breakdown_angle_rad} rad; "
            "faults.on_breakdown = 'continue' keeps running)"
        )

    def checkpoint(self, n_done: int, on_checkpoint: Callable[[Results], None] | None) -> None:
        """Hand the first ``n_done`` samples to ``on_checkpoint`` when one is due; never spends
        more than ~1/6 of the wall time on checkpoints.
        """
        if on_checkpoint is None or time.perf_counter() < self._next_checkpoint:
            return
        tc = time.perf_counter()
        on_checkpoint(self.res.truncated(n_done))
        cost = time.perf_counter() - tc
        self._next_checkpoint = time.perf_counter() + max(self.checkpoint_every_s, 5.0 * cost)

    def results(self, n_done: int, completed: bool, stop_reason: str = "") -> Results:
        """The first ``n_done`` samples with the run's status and the beams."""
        res = self.res if completed else self.res.truncated(n_done)
        res.completed, res.stop_reason = completed, stop_reason
        if completed:
            res.n_steps = n_done
        res.info["breakdown"] = self.breakdown
        if self.rays is not None:
            res.info["laser_rays"] = [a[: len(res.t)] for a in self.rays]
        return res

    def _record_rays(self, k: int, qs: list[np.ndarray], scans: Sequence) -> None:
        """World segments of a few beams of each robot's scan (for the replay); beams that hit
        nothing are recorded with zero length.
        """
        for i, scan in enumerate(scans):
            if scan is None:
                continue
            sel = self._ray_beams.get(len(scan.angles))
            if sel is None:
                sel = np.linspace(0, len(scan.angles) - 1, RAYS_RECORDED).astype(int)
                self._ray_beams[len(scan.angles)] = sel
            mx, my = scan.mount_xy
            _beam_segments(qs[i], mx, my, scan.angles, scan.ranges, sel, scan.max_range,
                           LASER_HEIGHT_M, self.rays[i][k])


_chi_hat = operator.attrgetter("chi_hat")


class _TeamSeries:
    """One per-robot series of the recording (``q``, ``v``, ...): robot i's (N, size_i) array
    is a row of a block holding every robot of its size, ``(robots, N, size)``, so that a
    sample of the whole team is written with one gather and one copy per block instead of
    one assignment per robot.

    Args:
        new: makes an array ``new(shape, fill)`` (``numpy.full`` or :meth:`DiskArrays.new`).
        n_samples: rows per robot.
        sizes: per robot, the entries of a row.

    """

    def __init__(self, new: Callable, n_samples: int, sizes: Sequence[int]) -> None:
        self.sizes = list(sizes)
        by_size: dict[int, list[int]] = {}
        for i, s in enumerate(self.sizes):
            by_size.setdefault(s, []).append(i)
        self.arrays: list[np.ndarray] = [np.empty(0)] * len(self.sizes)
        #: per size: the robots (None: all, in order), the block, a gathered row
        self._blocks = []
        for s, idx in by_size.items():
            block = new((len(idx), n_samples, s), np.nan)
            for j, i in enumerate(idx):
                self.arrays[i] = block[j]  # C-contiguous (N, s), as a separate array is
            whole = len(idx) == len(self.sizes)
            self._blocks.append((None if whole else idx, block, np.empty(len(idx) * s)))
        #: the block of every robot, when they all have one size
        self._whole = self._blocks[0][1] if len(self._blocks) == 1 else None
        self._gather = len(self.sizes) >= GATHER_FROM

    def write(self, k: int, values: Sequence) -> None:
        """Row k of every robot: ``values[i]`` (an array of ``sizes[i]`` entries) for robot i."""
        if type(values) is TeamRows and self._whole is not None:
            if values.block.shape == self._whole.shape[::2] and values.intact():
                self._whole[:, k] = values.block  # the rows of one block: one copy
                return
        try:
            fits = self._gather and list(map(len, values)) == self.sizes
        except TypeError:  # a scalar among them
            fits = False
        if fits:
            try:
                for idx, block, row in self._blocks:
                    np.concatenate(values if idx is None else [values[i] for i in idx],
                                   out=row)
                    block[:, k] = row.reshape(block.shape[0], block.shape[2])
                return
            except (ValueError, TypeError):
                pass  # not one vector each: robot by robot, as numpy assigns a row
        for a, value in zip(self.arrays, values, strict=True):
            a[k] = value


def unresponsive_robots(res: Results, models: Sequence, control_dt: float) -> list[str]:
    """Robots that stopped moving while commanded to move, for over a second."""
    out = []
    window = max(1, int(round(1.0 / control_dt)))
    for i, m in enumerate(models):
        if len(res.t) < window:
            continue
        # the platform's inputs: no gravity there, so a lag is not mistaken for a failure
        n_p = m.nv_p
        moving = np.linalg.norm(res.v[i][:, :n_p], axis=1)
        cmd = np.linalg.norm(res.v_c[i][:, :n_p], axis=1)
        bad = (moving < 0.2 * cmd) & (cmd > 0.05)
        run = 0
        for b in bad:
            run = run + 1 if b else 0
            if run >= window:
                out.append(m.name)
                break
    return out


@jit
def _exceeds(r_tilde: np.ndarray, limits: np.ndarray) -> bool:
    """True if any ``|r_tilde_i| > limits_i`` (the breakdown check, cheap when all is well)."""
    for i in range(r_tilde.shape[0]):
        if abs(r_tilde[i]) > limits[i]:
            return True
    return False


@jit
def _beam_segments(q, mx, my, angles, ranges, sel, max_range, height, seg) -> None:
    """World segments (RAYS_RECORDED, 2, 3) of the beams ``sel`` of a scan from pose q[:3] with
    the laser at (mx, my) in the platform frame; beams that hit nothing have zero length.
    """
    x, y, th = q[0], q[1], q[2]
    c, s = math.cos(th), math.sin(th)
    ox, oy = x + c * mx - s * my, y + s * mx + c * my
    for m in range(sel.shape[0]):
        b = sel[m]
        a = th + angles[b]
        rng = ranges[b] if ranges[b] < max_range else 0.0  # hits only
        seg[m, 0, 0], seg[m, 0, 1], seg[m, 0, 2] = ox, oy, height
        seg[m, 1, 0] = ox + rng * math.cos(a)
        seg[m, 1, 1] = oy + rng * math.sin(a)
        seg[m, 1, 2] = height
