"""The sweep file (:mod:`mobman.experiments.sweep`): validated and expanded into runs.

``[axes]``, ``[[zip]]`` and ``repeats`` become the dimensions of the sweep; every combination
of their values is one run, with the ``"dotted.key=value"`` overrides of its scenario.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mobman.errors import ScenarioError
from mobman.experiments.scenario import MAX_TOML_BYTES
from mobman.files import UnsafeFileError, read_regular

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["MAX_RUNS", "SweepDimension", "SweepPlan", "SweepRun", "load_sweep"]

MAX_RUNS = 100_000
_TOP_KEYS = ("base", "set", "axes", "zip", "repeats", "plots", "replay", "description", "name")
_KEY_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*|\.[0-9]+)*$")
_ID_UNSAFE_RE = re.compile(r"[^A-Za-z0-9._=+,-]+")
_MAX_ID_LEN = 120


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
    if parts[0] == "trajectory":  # the parameters of every kind, as --set takes them
        import inspect

        from mobman.control.planning import TRAJECTORY_KINDS

        section = {"kind": str, **{name: None for cls in TRAJECTORY_KINDS.values()
                                   for name in inspect.signature(cls).parameters}}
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
            seed0 = scenario.config.seed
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
