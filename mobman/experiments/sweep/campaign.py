"""A campaign: every run of a sweep, resumed where an earlier invocation stopped
(:func:`run_sweep`).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mobman.boundary import boundary
from mobman.errors import MobmanError
from mobman.experiments.progress import Progress
from mobman.experiments.sweep.executors import (
    _run_dask,
    _run_processes,
    _run_serial,
    dask_address,
)
from mobman.experiments.sweep.figures import _aggregate_plots
from mobman.experiments.sweep.lock import _locked
from mobman.experiments.sweep.plan import SweepPlan, load_sweep
from mobman.experiments.sweep.results import RunRecord, _write_atomic, _write_results
from mobman.experiments.sweep.runs import (
    DONE_MARKER,
    Runner,
    _done_payload,
    _finished,
    _plan_digests,
    _Task,
)

__all__ = ["SweepResult", "run_sweep"]


class _Progress:
    """The campaign's progress (:class:`mobman.experiments.progress.Progress`), fed the finished
    runs.
    """

    def __init__(self, total: int, enabled: bool) -> None:
        self.total = total
        self.bar = Progress(enabled, "mobman sweep")
        self.done = self.failed = 0

    def update(self, record: RunRecord) -> None:
        self.done += 1
        self.failed += not record.ok
        frac = self.done / max(self.total, 1)
        elapsed = self.bar.elapsed()
        eta = elapsed / frac - elapsed if frac > 0 else 0.0
        self.bar.show(frac, f"{self.done}/{self.total} runs, {self.failed} failed, "
                            f"{elapsed:.0f} s elapsed, eta {eta:.0f} s ")

    def close(self) -> None:
        self.bar.close()


@dataclass(frozen=True)
class SweepResult:
    """What :func:`run_sweep` did.

    Attributes:
        plan: the expanded sweep.
        out_dir: the campaign folder.
        results_csv: ``out_dir/results.csv``.
        records: one per run, in index order.
        plots: the aggregate PNG files written.
        n_skipped: runs already finished by an earlier invocation (not run again).
        wall_time_s: duration of this invocation [s].

    """

    plan: SweepPlan
    out_dir: Path
    results_csv: Path
    records: tuple[RunRecord, ...]
    plots: tuple[Path, ...]
    n_skipped: int
    wall_time_s: float

    @property
    def n_ok(self) -> int:
        """Runs that completed."""
        return sum(r.ok for r in self.records)

    @property
    def n_failed(self) -> int:
        """Runs that failed (error, or ``completed == false``)."""
        return sum(not r.ok for r in self.records)


def run_sweep(
    sweep_file_or_dict: str | Path | Mapping[str, Any],
    out_dir: str | Path,
    workers: int | None = None,
    dask: str | None = None,
    progress: bool = True,
    runner: Runner | None = None,
    *,
    retry_failed: bool = False,
    plots: bool = True,
) -> SweepResult:
    """Run every combination of a sweep, skipping the runs an earlier invocation finished.

    Args:
        sweep_file_or_dict: the sweep file (see :mod:`mobman.experiments.sweep`) or its content.
        out_dir: campaign folder (created); reuse it to resume an interrupted campaign.
        workers: local worker processes (default: all cores; 1 runs in this process), or
            the number of Dask workers of ``dask="local"`` (default 2).
        dask: ``None`` (local processes), ``"local"`` (a loopback ``LocalCluster``) or a
            scheduler address such as ``"tcp://10.0.0.5:8786"`` (``out_dir`` must then be
            on a file system shared with the workers, at the same path).
        progress: draw a progress bar on stderr (only when it is a terminal).
        runner: replaces :func:`mobman.experiments.runner.run_scenario` (same signature; must be
            picklable, i.e. a module-level function importable by the workers, unless
            ``workers == 1``).
        retry_failed: run again the runs recorded as failed.
        plots: write the aggregate box plots in ``out_dir/plots``.

    Returns:
        The records of every run and where the results are.

    Raises:
        ScenarioError: the sweep file is invalid (``field`` names the key).
        MobmanError: Dask was asked for and is not installed or not reachable.

    """
    what = f"the sweep {sweep_file_or_dict if isinstance(sweep_file_or_dict, (str, Path)) else ''}"
    with boundary(" ".join(what.split()) + f" into {os.fspath(out_dir)!r}"):
        return _run_sweep(sweep_file_or_dict, out_dir, workers, dask, progress, runner,
                          retry_failed=retry_failed, plots=plots)


def _run_sweep(sweep_file_or_dict: str | Path | Mapping[str, Any], out_dir: str | Path,
               workers: int | None, dask: str | None, progress: bool, runner: Runner | None,
               *, retry_failed: bool, plots: bool) -> SweepResult:
    t0 = time.perf_counter()
    plan = load_sweep(sweep_file_or_dict)
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise MobmanError(f"workers must be a positive integer, got {workers!r}")
    if dask is not None and (not isinstance(dask, str) or not dask.strip()):
        raise MobmanError(f"dask must be 'local' or a scheduler address, got {dask!r}")
    if dask is not None and dask != "local":
        dask_address(dask)  # refused before anything is written
    out = Path(out_dir).resolve()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise MobmanError(f"cannot create the sweep folder {out}: {exc.strerror or exc}"
                          ) from None
    with _locked(out):
        (out / "runs").mkdir(exist_ok=True)
        # Each run's key: its resolved scenario, so that a changed base runs it again.
        bar = Progress(progress, "mobman sweep (planning)")
        try:
            digests = _plan_digests(
                plan.base, [r.overrides for r in plan.runs],
                on_progress=lambda k, n: bar.show(k / n, f"checked {k} of {n} runs' scenarios"))
        finally:
            bar.close()
        _write_atomic(out / "sweep.json", json.dumps({
            "source": plan.source, "base": str(plan.base), "fixed": plan.fixed,
            "dimensions": [{"field": d.field, "keys": list(d.keys),
                            "values": [list(v) for v in d.values]} for d in plan.dimensions],
            "runs": [{"index": r.index, "run_id": r.run_id, "overrides": list(r.overrides),
                      "scenario_sha256": h} for r, h in zip(plan.runs, digests, strict=True)],
        }, indent=1))
        tasks = [_Task(r.index, r.run_id, r.values, r.overrides, str(plan.base),
                       str(out / "runs" / r.run_id), plan.plots, plan.replay, runner, h)
                 for r, h in zip(plan.runs, digests, strict=True)]
        records: dict[int, RunRecord] = {}
        todo = []
        for task in tasks:
            rec = _finished(task, retry_failed)
            if rec is None:
                todo.append(task)
            else:
                records[task.index] = rec
        n_skipped = len(records)
        csv_path = out / "results.csv"
        _write_results(csv_path, plan, records)
        bar = _Progress(len(todo), progress)

        def on_done(task: _Task, record: RunRecord, persist: bool = True) -> None:
            # A crashed worker leaves no DONE marker: the run is retried on resume.
            if persist and not (Path(task.run_dir) / DONE_MARKER).is_file():
                # Remote workers without a shared folder, or a crashed worker.
                Path(task.run_dir).mkdir(parents=True, exist_ok=True)
                _write_atomic(Path(task.run_dir) / DONE_MARKER, _done_payload(task, record))
            records[task.index] = record
            _write_results(csv_path, plan, records)
            bar.update(record)

        try:
            if todo:
                if dask is not None:
                    _run_dask(todo, dask, workers, on_done)
                else:
                    n = min(workers or os.cpu_count() or 1, len(todo))
                    if n == 1:
                        _run_serial(todo, on_done)
                    else:
                        _run_processes(todo, n, on_done)
        finally:
            bar.close()
            _write_results(csv_path, plan, records)
        ordered = tuple(records[i] for i in sorted(records))
        figures = _aggregate_plots(plan, ordered, out / "plots") if plots else ()
        return SweepResult(plan, out, csv_path, ordered, figures, n_skipped,
                           time.perf_counter() - t0)
