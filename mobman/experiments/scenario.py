"""Scenario files (TOML): an experiment described end to end, validated once at load.

:func:`load_scenario` reads a file, applies the overrides
(:mod:`mobman.experiments.overrides`) and validates every field
(:func:`mobman.experiments.scenario_checks.validate`, the schema and its documented example in
:mod:`mobman.experiments.scenario_schema`); the :class:`Scenario` it returns holds the typed,
immutable :class:`mobman.experiments.config.ScenarioConfig` the layers are built from.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from mobman.errors import ScenarioError
from mobman.experiments.config import ScenarioConfig
from mobman.experiments.overrides import (
    apply_override_values,
    apply_overrides,
    override_item,
    parse_value,
    tomllib,
)
from mobman.experiments.scenario_checks import validate
from mobman.experiments.scenario_schema import (
    DEFAULTS,
    INFINITE_OK,
    MAX_OBSTACLES,
    MAX_ROBOTS,
    MAX_SHAPE_TIMES,
    MAX_WAYPOINTS,
    NUM,
    PAYLOAD_MODELS,
    PLANT_ENGINES,
    QP_OPTIONS,
    SCHEMA,
)
from mobman.files import UnsafeFileError, read_regular

__all__ = [
    "DEFAULTS", "INFINITE_OK", "MAX_OBSTACLES", "MAX_ROBOTS", "MAX_SHAPE_TIMES", "MAX_TOML_BYTES",
    "MAX_WAYPOINTS", "NUM", "PAYLOAD_MODELS", "PLANT_ENGINES", "QP_OPTIONS", "SCHEMA", "Scenario",
    "apply_override_values", "apply_overrides", "attribute", "load_scenario", "parse_value",
    "read_toml", "validate",
]

#: the largest scenario file read [bytes]
MAX_TOML_BYTES = 5_000_000


class Scenario:
    """A validated scenario, immutable: :attr:`config` holds its typed values.

    Args:
        data: a dict :func:`mobman.experiments.scenario_checks.validate` returned.
        source: where it was read from (named in the errors).
        base_dir: the folder relative paths (URDF files) resolve against.
        overrides: the ``--set`` items it was loaded with.

    """

    __slots__ = ("_base_dir", "_config", "_data", "_overrides", "_source")

    def __init__(self, data: Mapping[str, Any], source: str = "<dict>",
                 base_dir: Path = Path("."), overrides: Sequence[str] = ()) -> None:
        self._data = copy.deepcopy(dict(data))
        self._config = ScenarioConfig.from_validated(self._data)
        self._source = source
        self._base_dir = base_dir
        self._overrides = tuple(overrides)

    @classmethod
    def from_dict(
        cls, data: Mapping[str, Any], source: str = "<dict>", base_dir: Path | None = None
    ) -> Scenario:
        """Validate ``data`` and fill in the defaults."""
        d = validate(data, source)
        return cls(d, source, base_dir or Path("."))

    @property
    def config(self) -> ScenarioConfig:
        """The typed, immutable values."""
        return self._config

    @property
    def data(self) -> dict[str, Any]:
        """Every value (defaults filled in) as plain data: a fresh copy, writing into it does
        not change the scenario (derive a new one with :meth:`from_dict`).
        """
        return copy.deepcopy(self._data)

    @property
    def source(self) -> str:
        """Where the scenario was read from."""
        return self._source

    @property
    def base_dir(self) -> Path:
        """The folder relative paths resolve against."""
        return self._base_dir

    @property
    def overrides(self) -> tuple[str, ...]:
        """The ``--set`` items (and override values) it was loaded with."""
        return self._overrides

    @property
    def n_robots(self) -> int:
        """Number of robots."""
        return len(self._config.robots)

    def get(self, dotted: str) -> Any:
        """The value at a dotted key (``"dynamics.mode"``, ``"robots.0.label"``), a copy."""
        node: Any = self._data
        for part in dotted.split("."):
            node = node[int(part)] if isinstance(node, list) else node[part]
        return copy.deepcopy(node)

    def __repr__(self) -> str:
        return f"Scenario(source={self._source!r}, n_robots={self.n_robots})"

    def __reduce__(self) -> tuple:
        return (Scenario, (self._data, self._source, self._base_dir, self._overrides))


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file, with errors that name the file."""
    p = Path(path)
    try:
        text = read_regular(p, MAX_TOML_BYTES)
    except UnsafeFileError as exc:
        problem = str(exc)
        if problem.startswith("file too large"):
            problem = f"file larger than 5 MB ({problem})"
        elif problem.startswith("cannot open"):
            problem = "cannot read" + problem[len("cannot open"):]
        elif problem == "not a regular file":  # a directory, a FIFO, a device
            problem = "cannot read: not a regular file"
        raise ScenarioError("<file>", problem, str(p)) from None
    try:
        return tomllib.loads(text.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError("<file>", f"not valid TOML: {exc}", str(p)) from None
    except RecursionError:
        raise ScenarioError("<file>", "TOML nested too deeply", str(p)) from None




def load_scenario(
    path: str | Path, overrides: Sequence[str] = (), values: Mapping[str, Any] | None = None
) -> Scenario:
    """Read, override and validate a scenario file.

    Args:
        path: the TOML file.
        overrides: ``"dotted.key=value"`` items (``--set``), applied first.
        values: ``{dotted.key: value}`` overrides as Python values, applied next.

    """
    raw = read_toml(path)
    raw = apply_overrides(raw, overrides)
    if values:
        raw = apply_override_values(raw, values)
    try:
        d = validate(raw, str(path))
    except ScenarioError as exc:
        raise attribute(exc, str(path), overrides, values) from None
    applied = tuple(overrides) + tuple(override_item(k, v) for k, v in (values or {}).items())
    return Scenario(d, str(path), Path(path).resolve().parent, applied)


def attribute(exc: ScenarioError, path: str, overrides: Sequence[str] = (),
              values: Mapping[str, Any] | None = None) -> ScenarioError:
    """``exc`` citing the ``--set`` item (or override value) that set its field, else the
    file: an error caused by ``--set`` names the ``--set``, not the TOML file.
    """
    field = exc.field
    keys = [(item.split("=", 1)[0].strip(), f"--set {item}") for item in overrides
            if "=" in item]
    keys += [(k, f"override {override_item(k, v)}") for k, v in (values or {}).items()]
    for key, where in reversed(keys):  # the last override of a key wins
        if field == key or field.startswith(key + ".") or key.startswith(field + "."):
            return ScenarioError(field, exc.problem, f"{path} ({where})")
    return ScenarioError(field, exc.problem, exc.source or path)
