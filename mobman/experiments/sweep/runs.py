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


def _scenario_digest(data: Mapping[str, Any], base_dir: Path | None = None,
                     cache: dict | None = None) -> str:
    """SHA-256 of a resolved scenario (``Scenario.data``) as canonical JSON and, with
    ``base_dir`` (what relative paths resolve against), of every file it references: each
    robot's URDF and the meshes and textures that URDF names (:func:`_files_digest`). The
    run's key: editing a URDF or a mesh runs the run again.
    """
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=True,
                      default=str)
    h = hashlib.sha256(text.encode("utf-8"))
    if base_dir is not None:
        h.update(_files_digest(data, Path(base_dir), {} if cache is None else cache))
    return h.hexdigest()


#: the largest file a run's key reads (a URDF or a mesh) [bytes]
MAX_REFERENCED_BYTES = 1 << 30


def _file_sha(path: Path) -> bytes:
    """SHA-256 of a file's bytes, streamed (a missing or unreadable file hashes its error)."""
    import os
    import stat

    h = hashlib.sha256(os.fsencode(str(path)) + b"\0")
    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode) or st.st_size > MAX_REFERENCED_BYTES:
            raise OSError("not a regular file of a bounded size")
        with open(path, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
    except OSError as exc:
        h.update(f"unreadable: {exc}".encode())
    return h.digest()


def _files_digest(data: Mapping[str, Any], base_dir: Path, cache: dict) -> bytes:
    """One digest of the files the scenario's robots reference: each URDF given by path
    (relative to ``base_dir``) or as text, and every mesh or texture file it names (resolved
    as the robot loader resolves them, with the robot's ``package_dirs``). Cached per URDF
    in ``cache`` for one plan.
    """
    import os

    from mobman.robots.catalog import bundled_spec
    from mobman.robots.urdf_check import read_urdf

    h = hashlib.sha256()
    for robot in data.get("robots") or []:
        model = robot.get("model") if isinstance(robot, Mapping) else None
        if not isinstance(model, Mapping):
            continue
        urdf, dirs = model.get("urdf"), model.get("package_dirs")
        if "robot" in model and (urdf is None or dirs is None):
            try:
                spec = bundled_spec(str(model["robot"]))
            except Exception:  # noqa: BLE001 - the run fails the same way
                continue
            urdf = spec.urdf if urdf is None else urdf
            dirs = spec.package_dirs if dirs is None else dirs
        if not isinstance(urdf, (str, os.PathLike)):
            continue
        dirs = tuple(str(d) for d in dirs) if isinstance(dirs, (list, tuple)) else ()
        text = str(urdf)
        is_xml = text.lstrip().startswith("<")
        source = text if is_xml else str((base_dir / text).resolve())
        key = (source if not is_xml else hashlib.sha256(text.encode()).hexdigest(), dirs)
        if key not in cache:
            part = hashlib.sha256()
            if not is_xml:
                part.update(_file_sha(Path(source)))
            try:
                info = read_urdf(source, [str((base_dir / d).resolve()) for d in dirs],
                                 check_meshes=False)
                for mesh in info.meshes:
                    part.update(_file_sha(Path(mesh)))
            except Exception as exc:  # noqa: BLE001 - the run fails the same way
                part.update(f"unreadable: {type(exc).__name__}: {exc}".encode())
            cache[key] = part.digest()
        h.update(cache[key])
    return h.digest()


def _invalid_digest(base: str | Path, overrides: Sequence[str]) -> str:
    """The key of a run whose scenario does not load: the base's bytes and the overrides."""
    h = hashlib.sha256(b"mobman-invalid-scenario\0")
    try:
        h.update(hashlib.sha256(read_regular(Path(base), MAX_TOML_BYTES)).digest())
    except UnsafeFileError as exc:
        h.update(f"unreadable: {exc}".encode())
    h.update(json.dumps(list(overrides)).encode("utf-8"))
    return h.hexdigest()


def _plan_digests(base: Path, overrides: Sequence[tuple[str, ...]],
                  on_progress: Callable[[int, int], object] | None = None) -> list[str]:
    """The key of each run (what :func:`_execute` will compute when it loads the scenario).

    The base is read once; each run's overrides are applied to a copy and validated as
    :func:`mobman.experiments.scenario.load_scenario` does. ``on_progress(done, total)`` is
    called as the runs are checked (planning 100,000 runs takes a while).
    """
    from mobman.experiments.scenario import Scenario, apply_overrides, read_toml

    try:
        raw = read_toml(base)
    except Exception:  # noqa: BLE001 - the runs fail the same way in the workers
        return [_invalid_digest(base, o) for o in overrides]
    out = []
    cache: dict = {}
    total = len(overrides)
    for k, items in enumerate(overrides):
        if on_progress is not None and (k % 100 == 0 or k == total - 1):
            on_progress(k + 1, total)
        try:
            data = Scenario.from_dict(apply_overrides(raw, items), str(base), base.parent).data
        except Exception:  # noqa: BLE001 - recorded as a failed run by the worker
            out.append(_invalid_digest(base, items))
        else:
            out.append(_scenario_digest(data, base.parent, cache))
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
        digest = _scenario_digest(scenario.data, Path(scenario.base_dir))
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
    metrics, error = done.get("metrics") or {}, done.get("error", "")
    if not isinstance(metrics, dict) or not isinstance(error, str) or not all(
            isinstance(k, str) and (v is None or isinstance(v, (str, int, float)))
            for k, v in metrics.items()):
        return None  # a marker of the wrong shape: the run is done again
    return RunRecord(task.index, task.run_id, task.values, status, error, dict(metrics),
                     reused=True)
