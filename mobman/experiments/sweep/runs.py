"""One run of a sweep: its task, its key (the digest of its resolved scenario), its
execution in a worker and its ``DONE`` marker, which lets a resumed sweep skip it.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mobman.experiments.scenario import MAX_TOML_BYTES
from mobman.experiments.sweep.results import RunRecord, _write_atomic, headline_metrics
from mobman.files import UnsafeFileError, loads_json, read_regular

__all__ = ["DONE_MARKER", "Runner"]

Runner = Callable[..., Mapping[str, Any]]
"""Signature of :func:`mobman.experiments.runner.run_scenario` (scenario, out_dir, *, live, replay,
...)."""

DONE_MARKER = "DONE"
"""The file in a run's folder that marks it finished (JSON: its key, status and metrics)."""


@dataclass(frozen=True)
class _Task:
    """What a worker needs for one run (picklable)."""

    index: int
    run_id: str
    values: dict[str, Any]
    overrides: tuple[str, ...]
    base: str
    run_dir: str
    plots: bool
    replay: bool
    runner: Runner | None
    scenario_sha256: str = ""  #: :func:`_scenario_digest` of the run's scenario when planned


def _scenario_digest(data: Mapping[str, Any]) -> str:
    """SHA-256 of a resolved scenario (``Scenario.data``) as canonical JSON: the run's key."""
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=True,
                      default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _invalid_digest(base: str | Path, overrides: Sequence[str]) -> str:
    """The key of a run whose scenario does not load: the base's bytes and the overrides."""
    h = hashlib.sha256(b"mobman-invalid-scenario\0")
    try:
        h.update(hashlib.sha256(read_regular(Path(base), MAX_TOML_BYTES)).digest())
    except UnsafeFileError as exc:
        h.update(f"unreadable: {exc}".encode())
    h.update(json.dumps(list(overrides)).encode("utf-8"))
    return h.hexdigest()


def _plan_digests(base: Path, overrides: Sequence[tuple[str, ...]]) -> list[str]:
    """The key of each run (what :func:`_execute` will compute when it loads the scenario).

    The base is read once; each run's overrides are applied to a copy and validated as
    :func:`mobman.experiments.scenario.load_scenario` does.
    """
    from mobman.experiments.scenario import Scenario, apply_overrides, read_toml

    try:
        raw = read_toml(base)
    except Exception:  # noqa: BLE001 - the runs fail the same way in the workers
        return [_invalid_digest(base, o) for o in overrides]
    out = []
    for items in overrides:
        try:
            data = Scenario.from_dict(apply_overrides(raw, items), str(base), base.parent).data
        except Exception:  # noqa: BLE001 - recorded as a failed run by the worker
            out.append(_invalid_digest(base, items))
        else:
            out.append(_scenario_digest(data))
    return out


def _done_payload(task: _Task, record: RunRecord, digest: str | None = None) -> str:
    """The DONE marker; ``digest`` is the key of the scenario that ran (default: planned)."""
    return json.dumps({
        "run_id": record.run_id, "index": record.index, "base": task.base,
        "scenario_sha256": task.scenario_sha256 if digest is None else digest,
        "overrides": list(task.overrides), "values": record.values,
        "status": record.status, "error": record.error, "metrics": record.metrics,
    }, indent=1, default=str)


def _execute(task: _Task) -> RunRecord:
    """Run one scenario; never raises for a failing run (the failure is the record)."""
    run_dir = Path(task.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    for stale in (DONE_MARKER, "summary.json", "error.txt"):
        with contextlib.suppress(FileNotFoundError):
            (run_dir / stale).unlink()
    status, error, metrics = "ok", "", {}
    digest = None
    try:
        from mobman.experiments.scenario import load_scenario

        try:
            scenario = load_scenario(task.base, task.overrides)
        except Exception:
            digest = _invalid_digest(task.base, task.overrides)
            raise
        # The key of what runs now (the base may have changed since the plan was made).
        digest = _scenario_digest(scenario.data)
        if task.runner is None:
            from mobman.experiments.runner import run_scenario as runner
        else:
            runner = task.runner
        summary = runner(scenario, run_dir, live=False, replay=task.replay, plots=task.plots,
                         progress=False)
        metrics = headline_metrics(summary)
        if not summary.get("completed", False):
            status = "failed"
            error = f"not completed: {summary.get('stop_reason', 'unknown reason')}"
    except Exception as exc:  # noqa: BLE001 - a failing run is recorded, not raised
        status, error = "failed", f"{type(exc).__name__}: {exc}"
        _write_atomic(run_dir / "error.txt", traceback.format_exc())
    record = RunRecord(task.index, task.run_id, task.values, status, error, metrics)
    _write_atomic(run_dir / DONE_MARKER, _done_payload(task, record, digest or ""))
    return record


def _finished(task: _Task, retry_failed: bool) -> RunRecord | None:
    """The record of a run finished by an earlier invocation, if its DONE marker matches.

    It matches when it was written for the same overrides and the scenario that ran then
    resolves to the same content as the run's scenario now (``scenario_sha256``): a marker
    of an older base, or without that key (an older mobman), is run again.
    """
    run_dir = Path(task.run_dir)
    try:
        done = loads_json(read_regular(run_dir / DONE_MARKER, 1 << 20))
    except (UnsafeFileError, ValueError, UnicodeDecodeError):  # missing, unsafe or malformed
        return None
    if not isinstance(done, dict) or done.get("overrides") != list(task.overrides) \
            or not task.scenario_sha256 \
            or done.get("scenario_sha256") != task.scenario_sha256:
        return None
    status = done.get("status")
    if status not in ("ok", "failed") or (status == "failed" and retry_failed):
        return None
    if status == "ok" and not (run_dir / "summary.json").is_file():
        return None
    return RunRecord(task.index, task.run_id, task.values, status, str(done.get("error", "")),
                     dict(done.get("metrics") or {}), reused=True)
