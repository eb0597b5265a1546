"""Parameter sweeps and Monte-Carlo campaigns over scenarios (``mobman sweep``).

A sweep file names a base scenario and the scenario keys to vary; every combination of
the values is one run of :func:`mobman.experiments.runner.run_scenario`:

    base = "paper_experiment1.toml"   # relative to this file (or to the CWD)
    repeats = 1                       # optional: N seeds per combination (see below)
    plots = false                     # per-run PNG plots (default false)
    replay = false                    # per-run replay.html (default false)

    [set]                             # fixed overrides for every run
    duration = 20.0

    [axes]                            # one dimension per key, the first is the outermost
    "dynamics.mode" = ["off", "fixed", "adaptive"]
    "dynamics.parameter_error" = { start = 0.1, stop = 0.5, num = 3 }
    seed = { start = 1, stop = 5, step = 1 }

    [[zip]]                           # one dimension whose lists advance together
    "kinematic.K" = [0.5, 1.0]
    "kinematic.L_K" = [0.25, 0.5]

Ranges include ``stop`` when it lies on the grid (``{start=1, stop=5, step=1}`` is
1, 2, 3, 4, 5); their values are rounded to 12 significant digits (0.1 + 0.2 is 0.3) and
are integers when ``start``, ``stop`` (and ``step``) are. ``repeats = N`` adds an
innermost ``seed`` dimension ``seed0, ..., seed0 + N - 1`` where ``seed0`` is the seed of the
base scenario after ``[set]``; it cannot be combined with a swept ``seed``.

Output in ``out_dir``: ``results.csv`` (one row per run, rewritten atomically after each
run), ``runs/<run_id>/`` (the run's own folder: ``summary.json``, ``timeseries.npz``, ...,
and a ``DONE`` marker), ``sweep.json`` (the expanded plan) and ``plots/*.png`` (box plots
of the RMS formation and velocity errors per value of the first dimension that is not a
seed, coloured by the next one, pooled over the others). A campaign
started again with the same ``out_dir`` skips every run whose ``DONE`` marker matches its
resolved scenario (the SHA-256 of the base with every override applied, defaults filled
in): editing the base, or anything else that changes a run's scenario, runs it again. One
sweep at a time holds ``out_dir`` (a lock on ``out_dir/.sweep.lock``); another is refused.
Runs execute in local worker processes (``spawn`` context; they die with the sweep process)
or on a Dask cluster; each run's seed comes from its scenario, so results do not depend on
where it ran.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import hashlib
import io
import itertools
import json
import math
import os
import re
import signal
import stat as _stat
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mobman.errors import MobmanError, ScenarioError
from mobman.experiments.progress import Progress
from mobman.experiments.scenario import MAX_TOML_BYTES
from mobman.files import UnsafeFileError, loads_json, read_regular

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "RunRecord",
    "SweepDimension",
    "SweepPlan",
    "SweepResult",
    "SweepRun",
    "add_sweep_arguments",
    "headline_metrics",
    "load_sweep",
    "main",
    "read_results",
    "run_sweep",
    "sweep_command",
]

Runner = Callable[..., Mapping[str, Any]]
"""Signature of :func:`mobman.experiments.runner.run_scenario` (scenario, out_dir, *, live, replay,
...)."""

DONE_MARKER = "DONE"
LOCK_NAME = ".sweep.lock"
MAX_RUNS = 100_000
_TOP_KEYS = ("base", "set", "axes", "zip", "repeats", "plots", "replay", "description", "name")
_KEY_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*|\.[0-9]+)*$")
_ID_UNSAFE_RE = re.compile(r"[^A-Za-z0-9._=+,-]+")
_MAX_ID_LEN = 120
_BASE_COLUMNS = ("run_id", "index")
_STATUS_COLUMNS = ("status", "error")


# ----------------------------------------------------------------------------------------
# The plan
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SweepDimension:
    """One dimension of the sweep: an ``[axes]`` key, a ``[[zip]]`` group or ``repeats``.

    Attributes:
        keys: the dotted scenario keys it sets (one, except for a zip group).
        values: one tuple per step, holding a value for each key.
        field: where it was defined in the sweep file (``axes.seed``, ``zip[0]``, ...).

    """

    keys: tuple[str, ...]
    values: tuple[tuple[Any, ...], ...]
    field: str

    @property
    def label(self) -> str:
        """The dimension's name in plots (its keys joined by ``,``)."""
        return ",".join(self.keys)

    def step_label(self, i: int) -> str:
        """The ``i``-th value in words (``fixed``, ``0.3``, ``0.5,0.25`` for a zip)."""
        return ",".join(_format_value(v) for v in self.values[i])


@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep.

    Attributes:
        index: position in the sweep (product order, first dimension outermost).
        run_id: folder name under ``runs/``, e.g. ``0003-dynamics.mode=fixed-seed=1``.
        values: the swept value of every swept key, in dimension order.
        overrides: the ``"dotted.key=value"`` strings given to ``load_scenario``
            (``[set]`` first, then the swept values).

    """

    index: int
    run_id: str
    values: dict[str, Any]
    overrides: tuple[str, ...]


@dataclass(frozen=True)
class SweepPlan:
    """A validated, expanded sweep file.

    Attributes:
        base: absolute path of the base scenario.
        fixed: the ``[set]`` overrides (dotted key to value).
        dimensions: the swept dimensions, outermost first.
        runs: every run, in index order.
        plots: whether each run writes its PNG plots.
        replay: whether each run writes its replay.html.
        source: the sweep file (or ``"<dict>"``).

    """

    base: Path
    fixed: dict[str, Any]
    dimensions: tuple[SweepDimension, ...]
    runs: tuple[SweepRun, ...]
    plots: bool = False
    replay: bool = False
    source: str = "<dict>"

    @property
    def swept_keys(self) -> tuple[str, ...]:
        """Every swept key, in dimension order (the CSV's value columns)."""
        return tuple(k for d in self.dimensions for k in d.keys)


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _check_value(value: Any, field: str, source: str) -> Any:
    """A value that can be written as a TOML/JSON literal override (finite numbers)."""
    if isinstance(value, float) and not math.isfinite(value):
        raise ScenarioError(field, f"non-finite value {value!r}", source)
    if isinstance(value, (str, bool, int, float)):
        return value
    if isinstance(value, (list, tuple)):
        return [_check_value(v, field, source) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _check_value(v, field, source) for k, v in value.items()}
    raise ScenarioError(field, f"unsupported value {value!r} of type {type(value).__name__}",
                        source)


def _round12(x: float) -> float:
    return float(f"{x:.12g}")


def _expand_range(spec: Mapping[str, Any], field: str, source: str) -> list[Any]:
    """Values of ``{start, stop, num}`` (linspace) or ``{start, stop, step}`` (inclusive)."""
    unknown = sorted(set(spec) - {"start", "stop", "num", "step"})
    if unknown:
        raise ScenarioError(f"{field}.{unknown[0]}",
                            "unknown range key; a range has start, stop and num or step", source)
    for k in ("start", "stop"):
        if k not in spec:
            raise ScenarioError(f"{field}.{k}", "missing (a range needs start and stop)", source)
        if not _is_number(spec[k]) or not math.isfinite(spec[k]):
            raise ScenarioError(f"{field}.{k}", f"must be a finite number, got {spec[k]!r}",
                                source)
    if ("num" in spec) == ("step" in spec):
        raise ScenarioError(field, "a range needs exactly one of num or step", source)
    start, stop = spec["start"], spec["stop"]
    all_int = isinstance(start, int) and isinstance(stop, int)
    if "num" in spec:
        num = spec["num"]
        if not isinstance(num, int) or isinstance(num, bool) or num < 1:
            raise ScenarioError(f"{field}.num", f"must be an integer >= 1, got {num!r}", source)
        if num > MAX_RUNS:
            raise ScenarioError(f"{field}.num", f"more than {MAX_RUNS} values", source)
        if num == 1:
            values = [start]
        else:
            values = [_round12(start + i * (stop - start) / (num - 1)) for i in range(num)]
            values[-1] = _round12(stop)
        if all_int and all(float(v).is_integer() for v in values):
            return [int(v) for v in values]
        return [float(v) for v in values]
    step = spec["step"]
    if not _is_number(step) or not math.isfinite(step) or step == 0:
        raise ScenarioError(f"{field}.step", f"must be a finite non-zero number, got {step!r}",
                            source)
    if (stop - start) * step < 0:
        raise ScenarioError(f"{field}.step", f"goes away from stop ({start} -> {stop})", source)
    count = math.floor((stop - start) / step + 1e-9) + 1
    if count > MAX_RUNS:
        raise ScenarioError(field, f"more than {MAX_RUNS} values", source)
    if all_int and isinstance(step, int):
        return [start + i * step for i in range(count)]
    return [_round12(start + i * step) for i in range(count)]


def _axis_values(raw: Any, field: str, source: str) -> list[Any]:
    """The list of values of one axis: a non-empty list or a range table."""
    if isinstance(raw, Mapping):
        values = _expand_range(raw, field, source)
    elif isinstance(raw, list):
        if not raw:
            raise ScenarioError(field, "empty list of values", source)
        values = [_check_value(v, field, source) for v in raw]
    else:
        raise ScenarioError(field, "must be a list of values or a range table "
                            "{start, stop, num|step}", source)
    return values


def _check_key(key: Any, field: str, source: str) -> str:
    if not isinstance(key, str) or not _KEY_RE.match(key):
        raise ScenarioError(field, f"{key!r} is not a dotted scenario key like "
                            "'dynamics.mode'", source)
    return key


def _format_value(value: Any) -> str:
    """A value in run ids, plots and the CSV: ``fixed``, ``0.3``, ``true``, ``[1,2]``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return value
    if isinstance(value, (int, float)):
        return repr(value)
    return json.dumps(value, separators=(",", ":"), sort_keys=True)


def _override(key: str, value: Any) -> str:
    """``key=value`` with the value as a JSON literal (also a valid TOML literal)."""
    return f"{key}={json.dumps(value, separators=(',', ':'))}"


def _run_id(index: int, width: int, values: Mapping[str, Any]) -> str:
    parts = [f"{index:0{width}d}"]
    parts += [_ID_UNSAFE_RE.sub("_", f"{k}={_format_value(v)}") for k, v in values.items()]
    run_id = "-".join(parts)
    if len(run_id) > _MAX_ID_LEN:
        digest = hashlib.sha1(run_id.encode()).hexdigest()[:8]
        run_id = f"{run_id[:_MAX_ID_LEN - 9]}~{digest}"
    return run_id


def _check_schema_key(key: str, field: str, source: str) -> None:
    """Refuse, before any run starts, a swept key that no scenario accepts (a typo)."""
    from mobman.experiments.scenario import SCHEMA

    parts = key.split(".")
    top = SCHEMA[""]
    if parts[0] not in top:
        raise ScenarioError(field, f"unknown scenario key {key!r}; valid top-level keys: "
                            f"{', '.join(sorted(top))}", source)
    section = SCHEMA.get(parts[0])
    if len(parts) >= 2 and isinstance(section, dict) and parts[0] != "robots":
        if parts[1] not in section:
            raise ScenarioError(field, f"unknown scenario key {key!r}; valid keys of "
                                f"[{parts[0]}]: {', '.join(sorted(section))}", source)


def _load_base(base: Path, fixed: Mapping[str, Any], source: str) -> Any:
    """Validate the base scenario with the ``[set]`` overrides; the loaded Scenario."""
    from mobman.experiments.scenario import load_scenario

    try:
        return load_scenario(base, [_override(k, v) for k, v in fixed.items()])
    except ScenarioError as exc:
        hit = [k for k in fixed if exc.field == k or exc.field.startswith(k + ".")]
        if hit:
            raise ScenarioError(f"set.{hit[0]}", exc.problem, source) from exc
        where = str(exc) if exc.source else f"{base}: {exc}"
        raise ScenarioError("base", f"invalid with the [set] overrides: {where}", source
                            ) from exc


def _resolve_base(raw: Any, source_dir: Path | None, source: str) -> Path:
    if not isinstance(raw, str) or not raw:
        raise ScenarioError("base", "must be the path of a scenario file", source)
    path = Path(raw).expanduser()
    candidates = [path] if path.is_absolute() else (
        ([source_dir / path] if source_dir is not None else []) + [Path.cwd() / path])
    for cand in candidates:
        if cand.is_file():
            return cand.resolve()
    tried = ", ".join(str(c) for c in candidates)
    raise ScenarioError("base", f"scenario file not found (tried {tried})", source)


def load_sweep(sweep: str | Path | Mapping[str, Any], *, check_base: bool = True) -> SweepPlan:
    """Read, validate and expand a sweep file (or an already parsed dict).

    Args:
        sweep: path of a TOML sweep file, or its content as a dict (then a relative
            ``base`` is resolved against the CWD).
        check_base: load the base scenario with the ``[set]`` overrides to validate them
            (and to read its seed when ``repeats`` is used).

    Returns:
        The expanded plan.

    Raises:
        ScenarioError: the file is invalid; ``field`` names the offending key
            (``axes.seed``, ``zip[1]``, ``set.duration``, ``repeats``, ...).

    """
    if isinstance(sweep, Mapping):
        data, source, source_dir = dict(sweep), "<dict>", None
    else:
        path = Path(sweep)
        source, source_dir = str(path), path.resolve().parent
        if not path.exists():
            raise ScenarioError("sweep", f"file not found: {path}", source)
        try:
            data = tomllib.loads(read_regular(path, MAX_TOML_BYTES).decode("utf-8"))
        except UnsafeFileError as exc:
            raise ScenarioError("sweep", str(exc), source) from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ScenarioError("sweep", f"invalid TOML: {exc}", source) from exc
        except RecursionError:
            raise ScenarioError("sweep", "TOML nested too deeply", source) from None

    unknown = sorted(set(data) - set(_TOP_KEYS))
    if unknown:
        raise ScenarioError(unknown[0], "unknown key; expected one of " + ", ".join(_TOP_KEYS),
                            source)
    base = _resolve_base(data.get("base"), source_dir, source)
    flags = {}
    for k in ("plots", "replay"):
        flags[k] = data.get(k, False)
        if not isinstance(flags[k], bool):
            raise ScenarioError(k, f"must be true or false, got {flags[k]!r}", source)

    raw_set = data.get("set", {})
    if not isinstance(raw_set, Mapping):
        raise ScenarioError("set", "must be a table of dotted keys to values", source)
    fixed = {_check_key(k, f"set.{k}", source): _check_value(v, f"set.{k}", source)
             for k, v in raw_set.items()}

    dims: list[SweepDimension] = []
    raw_axes = data.get("axes", {})
    if not isinstance(raw_axes, Mapping):
        raise ScenarioError("axes", "must be a table of dotted keys to lists or ranges", source)
    for key, raw in raw_axes.items():
        fld = f"axes.{key}"
        _check_key(key, fld, source)
        dims.append(SweepDimension((key,), tuple((v,) for v in _axis_values(raw, fld, source)),
                                   fld))

    raw_zip = data.get("zip", [])
    if not isinstance(raw_zip, list) or not all(isinstance(g, Mapping) for g in raw_zip):
        raise ScenarioError("zip", "must be an array of tables ([[zip]] groups)", source)
    for j, group in enumerate(raw_zip):
        fld = f"zip[{j}]"
        if not group:
            raise ScenarioError(fld, "empty group", source)
        columns = {}
        for key, raw in group.items():
            _check_key(key, f"{fld}.{key}", source)
            columns[key] = _axis_values(raw, f"{fld}.{key}", source)
        lengths = {k: len(v) for k, v in columns.items()}
        if len(set(lengths.values())) != 1:
            raise ScenarioError(fld, f"lists of different lengths {lengths}", source)
        dims.append(SweepDimension(tuple(columns), tuple(zip(*columns.values(), strict=True)),
                                   fld))

    repeats = data.get("repeats", 1)
    if not isinstance(repeats, int) or isinstance(repeats, bool) or repeats < 1:
        raise ScenarioError("repeats", f"must be an integer >= 1, got {repeats!r}", source)

    # Every key is set in one place only, and no key is a prefix of another.
    owners: dict[str, str] = {k: f"set.{k}" for k in fixed}
    for d in dims:
        for k in d.keys:
            for other, where in owners.items():
                if other == k or other.startswith(k + ".") or k.startswith(other + "."):
                    raise ScenarioError(f"{d.field}.{k}" if d.field.startswith("zip") else
                                        d.field, f"overlaps {where}", source)
            owners[k] = d.field

    scenario = _load_base(base, fixed, source) if check_base else None
    if check_base:
        for d in dims:
            for k in d.keys:
                _check_schema_key(k, f"{d.field}.{k}" if d.field.startswith("zip") else d.field,
                                  source)
    if repeats > 1:
        if "seed" in owners and not owners["seed"].startswith("set"):
            raise ScenarioError("repeats", f"cannot be combined with a swept seed "
                                f"({owners['seed']}); sweep the seed alone", source)
        seed0 = fixed.get("seed")
        if seed0 is None and scenario is not None:
            seed0 = scenario.data.get("seed")
        if not isinstance(seed0, int) or isinstance(seed0, bool):
            raise ScenarioError("repeats", "needs an integer seed in the base scenario or "
                                "in [set]", source)
        dims.append(SweepDimension(("seed",), tuple((seed0 + i,) for i in range(repeats)),
                                   "repeats"))
        if "seed" in fixed:
            fixed = {k: v for k, v in fixed.items() if k != "seed"}

    count = math.prod(len(d.values) for d in dims)
    if count > MAX_RUNS:
        raise ScenarioError("axes", f"{count} runs, more than {MAX_RUNS}", source)
    width = max(4, len(str(count - 1)))
    runs = []
    set_overrides = tuple(_override(k, v) for k, v in fixed.items())
    for index, combo in enumerate(itertools.product(*(d.values for d in dims))):
        values = {k: v for d, step in zip(dims, combo, strict=True)
                  for k, v in zip(d.keys, step, strict=True)}
        overrides = set_overrides + tuple(_override(k, v) for k, v in values.items())
        runs.append(SweepRun(index, _run_id(index, width, values), values, overrides))
    return SweepPlan(base, fixed, tuple(dims), tuple(runs), flags["plots"], flags["replay"],
                     source)


# ----------------------------------------------------------------------------------------
# One run (executes in a worker)
# ----------------------------------------------------------------------------------------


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
    ``ee_below_floor_s``. Missing entries are skipped.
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
    return out


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with tmp.open("w", encoding="utf-8", newline="") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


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


# ----------------------------------------------------------------------------------------
# results.csv
# ----------------------------------------------------------------------------------------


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


# ----------------------------------------------------------------------------------------
# Aggregate plots
# ----------------------------------------------------------------------------------------


def _box_figure(plan: SweepPlan, records: Sequence[RunRecord], stat: str, path: Path) -> bool:
    """Box plots of ``stat`` per formation variable (and velocity error) per first-axis value.

    Returns False (nothing written) when there is no successful run or no swept dimension.
    """
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    ok = [r for r in records if r.ok]
    if not ok or not plan.dimensions:
        return False
    prefix = f"{stat}_"
    names = [k for k in ok[0].metrics if k.startswith(prefix)]
    if stat == "rms" and "velocity_error_rms_mean" in ok[0].metrics:
        names.append("velocity_error_rms_mean")
    if not names:
        return False
    # x: the first dimension that is not a seed; colour: the next one (seeds are pooled).
    named = [d for d in plan.dimensions if d.keys != ("seed",)] or list(plan.dimensions)
    first = named[0]
    hue = next((d for d in named[1:] if 1 < len(d.values) <= 6), None)

    def step_of(rec: RunRecord, dim: SweepDimension) -> int:
        return dim.values.index(tuple(rec.values[k] for k in dim.keys))

    n_hue = len(hue.values) if hue else 1
    ncols = min(5, len(names))
    nrows = math.ceil(len(names) / ncols)
    height_in = 2.6 * nrows + 0.9
    fig = Figure(figsize=(3.2 * ncols, height_in))
    fig.subplots_adjust(left=0.06, right=0.98, top=1 - 0.45 / height_in,
                        bottom=(0.75 if hue is not None else 0.45) / height_in,
                        wspace=0.35, hspace=0.45)
    FigureCanvasAgg(fig)
    colors = [f"C{i}" for i in range(n_hue)]
    width = 0.8 / n_hue
    for n, name in enumerate(names):
        ax = fig.add_subplot(nrows, ncols, n + 1)
        for h in range(n_hue):
            data, pos = [], []
            for i in range(len(first.values)):
                xs = [float(r.metrics[name]) for r in ok if step_of(r, first) == i
                      and (hue is None or step_of(r, hue) == h)
                      and _is_number(r.metrics.get(name)) and math.isfinite(r.metrics[name])]
                if xs:
                    data.append(xs)
                    pos.append(i + (h - (n_hue - 1) / 2) * width)
            if data:
                bp = ax.boxplot(data, positions=pos, widths=0.9 * width, patch_artist=True,
                                manage_ticks=False)
                for patch in bp["boxes"]:
                    patch.set_facecolor(colors[h])
                    patch.set_alpha(0.6)
        ax.set_xticks(np.arange(len(first.values)))
        ax.set_xticklabels([first.step_label(i) for i in range(len(first.values))],
                           fontsize=8, rotation=30 if len(first.values) > 4 else 0)
        ax.set_title(name.removeprefix(prefix) if name.startswith(prefix) else name,
                     fontsize=9)
        ax.tick_params(labelsize=8)
        ax.grid(True, axis="y", alpha=0.3)
    if hue is not None:
        from matplotlib.patches import Patch

        handles = [Patch(facecolor=colors[h], alpha=0.6, label=hue.step_label(h))
                   for h in range(n_hue)]
        fig.legend(handles=handles, title=hue.label, loc="lower center",
                   ncols=n_hue, fontsize=8, title_fontsize=8)
    rest = [d.label for d in plan.dimensions if d is not hue and d is not first]
    across = f" (across {', '.join(rest)})" if rest else ""
    fig.suptitle(f"{stat.replace('_', ' ')} per {first.label}{across}, {len(ok)} runs",
                 fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    return True


def _aggregate_plots(plan: SweepPlan, records: Sequence[RunRecord], plots_dir: Path
                     ) -> tuple[Path, ...]:
    written = []
    for stat in ("rms", "max_after_transient"):
        path = plots_dir / f"{stat}_box.png"
        if _box_figure(plan, records, stat, path):
            written.append(path)
    return tuple(written)


# ----------------------------------------------------------------------------------------
# Progress
# ----------------------------------------------------------------------------------------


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


# ----------------------------------------------------------------------------------------
# Executors
# ----------------------------------------------------------------------------------------


_OnDone = Callable[..., None]


def _crash_record(task: _Task, why: str) -> RunRecord:
    return RunRecord(task.index, task.run_id, task.values, "failed", why)


def _run_serial(tasks: Sequence[_Task], on_done: _OnDone) -> None:
    for task in tasks:
        on_done(task, _execute(task))


_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
_PARENT_POLL_S = 0.5


def _watch_parent(parent: int) -> None:
    """Exit the worker as soon as its parent (the sweep) is gone (it is then re-parented)."""
    while True:
        time.sleep(_PARENT_POLL_S)
        if os.getppid() != parent:
            os._exit(1)


def _worker_init(parent: int, pdeathsig: bool) -> None:
    """Initializer of each local worker: die with the sweep process ``parent``.

    On Linux the kernel kills the worker when its parent dies (``PR_SET_PDEATHSIG``, armed
    only when the pool was started from the main thread: the signal follows the thread
    that started the worker, not the process); everywhere, a daemon thread exits the worker
    once ``os.getppid()`` is no longer ``parent``, even after a SIGKILL of the sweep.
    """
    if pdeathsig and sys.platform.startswith("linux"):
        with contextlib.suppress(Exception):  # no ctypes, or no prctl: the thread remains
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(ctypes.c_int(_PR_SET_PDEATHSIG), ctypes.c_ulong(signal.SIGKILL),
                       ctypes.c_ulong(0), ctypes.c_ulong(0), ctypes.c_ulong(0))
    if os.getppid() != parent:  # the sweep died before the signal was armed
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent,), name="mobman-sweep-parent",
                     daemon=True).start()


def _run_processes(tasks: Sequence[_Task], workers: int,
                   on_done: _OnDone) -> None:
    """Local worker processes (spawn), at most ``workers`` runs in flight.

    A worker that dies (e.g. a segfault) breaks the pool: the runs in flight are retried
    once in a fresh pool, then recorded as failed. The workers die with this process
    (:func:`_worker_init`), even when it is killed.
    """
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    queue = list(tasks)[::-1]
    crashes: dict[int, int] = {}
    main_thread = threading.current_thread() is threading.main_thread()
    while queue:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                   initializer=_worker_init,
                                   initargs=(os.getpid(), main_thread))
        inflight: dict[Future[RunRecord], _Task] = {}
        broken = False
        try:
            while queue or inflight:
                while queue and len(inflight) < workers and not broken:
                    task = queue.pop()
                    try:
                        inflight[pool.submit(_execute, task)] = task
                    except BrokenProcessPool:
                        queue.append(task)
                        broken = True
                if not inflight:
                    break
                done, _ = wait(inflight, return_when=FIRST_COMPLETED)
                for fut in done:
                    task = inflight.pop(fut)
                    try:
                        record = fut.result()
                    except BrokenProcessPool:
                        broken = True
                        crashes[task.index] = crashes.get(task.index, 0) + 1
                        if crashes[task.index] >= 2:
                            on_done(task, _crash_record(task, "worker process crashed twice"),
                                    False)
                        else:
                            queue.append(task)
                        continue
                    on_done(task, record)
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown(wait=not broken, cancel_futures=True)


def _run_dask(tasks: Sequence[_Task], dask: str, workers: int | None,
              on_done: _OnDone) -> None:
    """Runs on a Dask cluster: ``"local"`` starts a loopback LocalCluster, else an address."""
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError as exc:
        raise MobmanError("--dask needs dask.distributed: pip install 'mobman[cluster]'"
                          ) from exc
    with contextlib.ExitStack() as stack:
        if dask == "local":
            cluster = stack.enter_context(LocalCluster(
                n_workers=workers or 2, threads_per_worker=1, processes=True,
                host="127.0.0.1", dashboard_address=None))
            client = stack.enter_context(Client(cluster))
        else:
            try:
                client = stack.enter_context(Client(dask, timeout="20s"))
            except (OSError, TimeoutError) as exc:
                raise MobmanError(f"cannot connect to the Dask scheduler at {dask}: {exc}"
                                  ) from exc
        futures = {}
        for task in tasks:
            key = f"mobman-run-{task.run_id}-{hashlib.sha1(task.run_dir.encode()).hexdigest()}"
            futures[client.submit(_execute, task, key=key, pure=False)] = task
        try:
            for fut in as_completed(list(futures)):
                task = futures[fut]
                try:
                    record = fut.result()
                except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker
                    on_done(task, _crash_record(task, f"{type(exc).__name__}: {exc}"), False)
                else:
                    on_done(task, record)
        finally:
            for fut in futures:
                fut.cancel()


# ----------------------------------------------------------------------------------------
# The campaign
# ----------------------------------------------------------------------------------------


def _try_lock(fd: int) -> bool:
    """Lock ``fd`` exclusively without waiting; False when another process holds it."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        import msvcrt

        try:
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
        except OSError:
            return False
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


def _release_when_idle(fd: int, others: Iterable[Any]) -> None:
    """Close the lock ``fd`` once the local workers of this sweep have ended.

    After an interrupt the workers finish their runs in flight (and write into the run
    folders): the folder stays locked until then. A daemon thread waits for the child
    processes started since the sweep began (not ``others``, which were there before); the
    kernel releases the lock anyway when the process ends.
    """
    import multiprocessing
    from multiprocessing.connection import wait as wait_ready

    before = {id(c) for c in others}
    children = [c for c in multiprocessing.active_children() if id(c) not in before]
    if not children:
        os.close(fd)
        return

    def release() -> None:
        pending = [c.sentinel for c in children]
        with contextlib.suppress(OSError, ValueError):  # a sentinel closed: it has ended
            while pending:
                ready = wait_ready(pending)
                pending = [s for s in pending if s not in ready]
        os.close(fd)

    threading.Thread(target=release, name="mobman-sweep-unlock", daemon=True).start()


@contextlib.contextmanager
def _locked(out: Path) -> Iterator[None]:
    """Hold ``out/.sweep.lock`` for the sweep's lifetime: one sweep per folder at a time.

    The lock (``flock``) is released by the kernel when the process ends, even on SIGKILL;
    the file stays (removing it would let a third sweep lock a new file while a second
    one holds the old). A symlink or a non-regular file there is refused. When the sweep
    is interrupted, the lock is held until the local workers have finished their runs.

    Raises:
        MobmanError: another sweep holds the folder, or the lock file cannot be used.

    """
    path = out / LOCK_NAME
    flags = (os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0)
             | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    try:
        fd = os.open(path, flags, 0o644)
    except OSError as exc:
        raise MobmanError(f"cannot lock the sweep folder {out}: {path}: "
                          f"{exc.strerror or exc}") from None
    try:
        if not _stat.S_ISREG(os.fstat(fd).st_mode):
            raise MobmanError(f"cannot lock the sweep folder {out}: {path} is not a "
                              "regular file")
        if not _try_lock(fd):
            try:
                holder = os.read(fd, 32).decode("ascii", "replace").strip()
            except OSError:
                holder = ""
            who = f" (pid {holder})" if holder.isdigit() else ""
            raise MobmanError(f"the sweep folder {out} is in use: another sweep{who} holds "
                              f"its lock {path}; wait for it to end or choose another --out")
        with contextlib.suppress(OSError):  # who holds it, for the message above
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
    except BaseException:
        os.close(fd)
        raise
    import multiprocessing

    others = multiprocessing.active_children()
    try:
        yield
    except BaseException:
        _release_when_idle(fd, others)
        raise
    os.close(fd)  # releases the lock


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
        sweep_file_or_dict: the sweep file (see the module docstring) or its content.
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
    t0 = time.perf_counter()
    plan = load_sweep(sweep_file_or_dict)
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise MobmanError(f"workers must be a positive integer, got {workers!r}")
    if dask is not None and (not isinstance(dask, str) or not dask.strip()):
        raise MobmanError(f"dask must be 'local' or a scheduler address, got {dask!r}")
    out = Path(out_dir).resolve()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise MobmanError(f"cannot create the sweep folder {out}: {exc.strerror or exc}"
                          ) from None
    with _locked(out):
        (out / "runs").mkdir(exist_ok=True)
        # Each run's key: its resolved scenario, so that a changed base runs it again.
        digests = _plan_digests(plan.base, [r.overrides for r in plan.runs])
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


# ----------------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------------


def add_sweep_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``mobman sweep`` to ``parser``."""
    parser.add_argument("sweep", type=Path, help="sweep file (TOML: base, [set], [axes], "
                        "[[zip]], repeats)")
    parser.add_argument("--out", type=Path, required=True,
                        help="campaign folder; reuse it to resume (finished runs are skipped)")
    parser.add_argument("--workers", type=int, default=None,
                        help="local worker processes (default: all cores; 1 = in process), "
                        "or the workers of --dask local (default 2)")
    parser.add_argument("--dask", metavar="ADDRESS|local", default=None,
                        help="run on Dask: 'local' starts a loopback LocalCluster, else the "
                        "scheduler address (needs mobman[cluster])")
    parser.add_argument("--retry-failed", action="store_true",
                        help="run again the runs recorded as failed")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-plots", action="store_true", help="no aggregate box plots")


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def sweep_command(args: argparse.Namespace) -> int:
    """Run ``mobman sweep``; 0 when every run succeeded, 1 when some failed, 2 on errors.

    SIGTERM is handled like Ctrl-C: queued runs are cancelled, results.csv is written, and
    the process exits once the runs in the local workers end (each writes its DONE marker).
    Start again with the same ``--out`` to resume.
    """
    previous = signal.getsignal(signal.SIGTERM)
    with contextlib.suppress(ValueError):  # not in the main thread
        signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        result = run_sweep(args.sweep, args.out, workers=args.workers, dask=args.dask,
                           progress=not args.no_progress, retry_failed=args.retry_failed,
                           plots=not args.no_plots)
    except MobmanError as exc:
        print(f"mobman sweep: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"mobman sweep: interrupted; run again with --out {args.out} to resume",
              file=sys.stderr)
        return 130
    finally:
        with contextlib.suppress(ValueError, TypeError):
            signal.signal(signal.SIGTERM, previous)
    ran = len(result.records) - result.n_skipped
    print(f"{len(result.records)} runs: {result.n_ok} ok, {result.n_failed} failed "
          f"({result.n_skipped} already done, {ran} run now in {result.wall_time_s:.1f} s); "
          f"results in {result.results_csv}")
    for rec in result.records:
        if not rec.ok:
            print(f"  failed {rec.run_id}: {rec.error}", file=sys.stderr)
    return 0 if result.n_failed == 0 else 1


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m mobman.experiments.sweep SWEEP.toml --out DIR``: the same as ``mobman sweep``."""
    parser = argparse.ArgumentParser(prog="mobman sweep", description=__doc__.splitlines()[0])
    add_sweep_arguments(parser)
    return sweep_command(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
