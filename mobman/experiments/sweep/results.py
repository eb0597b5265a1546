"""The outcome of the runs: :class:`RunRecord`, the headline metrics of a summary and
``results.csv`` (written atomically, formula-like text quoted, read back typed).
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mobman.experiments.sweep.plan import SweepPlan, _format_value, _is_number

__all__ = ["RunRecord", "headline_metrics", "read_results"]

_BASE_COLUMNS = ("run_id", "index")
_STATUS_COLUMNS = ("status", "error")


@dataclass(frozen=True)
class RunRecord:
    """The outcome of one run, one row of ``results.csv``.

    Attributes:
        index: the run's position in the sweep.
        run_id: its folder name under ``runs/``.
        values: the swept values.
        status: ``"ok"`` or ``"failed"``.
        error: why it failed (empty when ok).
        metrics: the headline metrics of its summary (see :func:`headline_metrics`).
        reused: True when it was finished by an earlier invocation and skipped.

    """

    index: int
    run_id: str
    values: dict[str, Any]
    status: str
    error: str
    metrics: dict[str, Any] = field(default_factory=dict)
    reused: bool = False

    @property
    def ok(self) -> bool:
        """True when the run completed."""
        return self.status == "ok"


def _mean(values: Iterable[Any]) -> float:
    xs = [float(v) for v in values if _is_number(v)]
    return sum(xs) / len(xs) if xs else math.nan


def headline_metrics(summary: Mapping[str, Any]) -> dict[str, Any]:
    """The CSV metrics of a run's ``summary.json``.

    ``rms_<var>`` and ``max_after_transient_<var>`` for every formation variable
    (``x, y, psi, p, q, beta, z1, ...``), ``velocity_error_rms_mean`` (mean over the
    robots), ``velocity_error_rms_<robot>``, ``n_robots``, ``sim_time_s``, ``wall_time_s``,
    ``real_time_factor``, ``completed`` and ``stop_reason``, and the safety columns
    ``collisions`` (their number), ``min_clearance_robots_m``, ``min_clearance_obstacles_m``,
    ``velocity_limit_ratio_max``, ``v_ref_limit_ratio_max`` (over the robots) and
    ``ee_below_floor_s``, and the task's ``task_completed``, ``task_trajectory_fraction``,
    ``task_max_error_position_m`` and ``task_max_error_angle_rad`` (summary ``task``). Missing
    entries are skipped.
    """
    out: dict[str, Any] = {}
    ferr = summary.get("formation_error") or {}
    for stat in ("rms", "max_after_transient"):
        for var, value in (ferr.get(stat) or {}).items():
            out[f"{stat}_{var}"] = value
    vel = summary.get("velocity_error_rms") or {}
    if vel:
        out["velocity_error_rms_mean"] = _mean(vel.values())
        for label, value in vel.items():
            out[f"velocity_error_rms_{label}"] = value
    for key in ("n_robots", "transient_s", "sim_time_s", "wall_time_s", "real_time_factor",
                "completed", "stop_reason"):
        if key in summary:
            out[key] = summary[key]
    safety = summary.get("safety")
    if isinstance(safety, Mapping):  # a run with a collision is completed, and flagged here
        out["collisions"] = len(safety.get("collisions") or [])
        clear = safety.get("min_clearance_m") or {}
        out["min_clearance_robots_m"] = clear.get("robots")
        out["min_clearance_obstacles_m"] = clear.get("obstacles")
        for key in ("velocity_limit_ratio_max", "v_ref_limit_ratio_max"):
            ratios = [v for v in (safety.get(key) or {}).values() if _is_number(v)]
            out[key] = max(ratios) if ratios else None
        out["ee_below_floor_s"] = safety.get("ee_below_floor_s")
    task = summary.get("task")
    if isinstance(task, Mapping):  # a completed run may still have missed its task
        out["task_completed"] = task.get("completed")
        out["task_trajectory_fraction"] = task.get("trajectory_fraction")
        worst = task.get("max_error_after_transient") or {}
        out["task_max_error_position_m"] = worst.get("position_m")
        out["task_max_error_angle_rad"] = worst.get("angle_rad")
    return out


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with tmp.open("w", encoding="utf-8", newline="") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _columns(plan: SweepPlan, records: Iterable[RunRecord]) -> list[str]:
    metric_cols: list[str] = []
    seen: set[str] = set()
    for rec in records:
        for k in rec.metrics:
            if k not in seen:
                seen.add(k)
                metric_cols.append(k)
    return [*_BASE_COLUMNS, *plan.swept_keys, *_STATUS_COLUMNS, *metric_cols]


def _csv_cell(value: Any) -> Any:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, dict)):
        value = _format_value(value)
    if isinstance(value, str) and value[:1] in ("=", "+", "-", "@", "\t", "\r") \
            and not _is_number_text(value):
        return "'" + value  # a spreadsheet would run it as a formula
    return value


def _is_number_text(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _write_results(path: Path, plan: SweepPlan, records: Mapping[int, RunRecord]) -> None:
    ordered = [records[i] for i in sorted(records)]
    columns = _columns(plan, ordered)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for rec in ordered:
        row = {"run_id": rec.run_id, "index": rec.index, "status": rec.status,
               "error": rec.error, **rec.values, **rec.metrics}
        writer.writerow({k: _csv_cell(row.get(k, "")) for k in columns})
    _write_atomic(path, buf.getvalue())


def _parse_cell(text: str) -> Any:
    if text == "":
        return None
    if text in ("true", "false"):
        return text == "true"
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def read_results(path: str | Path) -> list[dict[str, Any]]:
    """Rows of a ``results.csv``, numbers as int/float, ``true``/``false`` as bool.

    Empty cells are ``None``; the ``run_id``, ``status`` and ``error`` columns stay strings.
    """
    with Path(path).open(encoding="utf-8", newline="") as f:
        rows = list(csv.DictReader(f))
    keep = {"run_id", "status", "error", "stop_reason"}
    return [{k: (v if k in keep else _parse_cell(v)) for k, v in row.items()} for row in rows]
