"""Overrides of a scenario dict: ``--set dotted.key=value`` items (:func:`apply_overrides`),
``{dotted.key: value}`` mappings (:func:`apply_override_values`) and their TOML literals
(:func:`parse_value`). List indices are numbers: ``robots.0.label``.
"""

from __future__ import annotations

import copy
import json
import sys
from collections.abc import Mapping, Sequence
from typing import Any

from mobman.errors import ScenarioError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["apply_override_values", "apply_overrides", "override_item", "parse_value",
           "toml_literal"]


def parse_value(text: str) -> Any:
    """Parse an override value as a TOML literal (``3``, ``0.5``, ``"x"``, ``[1, 2]``,
    ``true``), falling back to the raw string.
    """
    try:
        doc = tomllib.loads(f"v = {text}")
    except tomllib.TOMLDecodeError:
        try:
            return json.loads(text)
        except json.JSONDecodeError:
            return text
    if list(doc) != ["v"]:
        raise ScenarioError("--set", f"{text!r}: one value expected, found more after it "
                            f"({', '.join(k for k in doc if k != 'v')})")
    return doc["v"]


def toml_literal(value: Any) -> str:
    """``value`` as the TOML literal :func:`parse_value` reads back (strings double-quoted
    with escapes, ``true``/``false``, arrays, inline tables, ``inf``/``nan``).
    """
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if value != value:
            return "nan"
        if value in (float("inf"), float("-inf")):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, Mapping):
        items = ", ".join(f"{json.dumps(str(k))} = {toml_literal(v)}" for k, v in value.items())
        return "{" + items + "}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_literal(v) for v in value) + "]"
    return json.dumps(str(value))


def override_item(key: str, value: Any) -> str:
    """The ``--set`` item that sets ``key`` to the Python ``value``: ``key=<TOML literal>``."""
    return f"{key}={toml_literal(value)}"


def _set_dotted(d: dict[str, Any], key: str, value: Any) -> None:
    """``d[key] = value`` for a dotted key (list indices as numbers), creating tables."""
    parts = key.split(".")
    if not all(parts):
        raise ScenarioError(key, "empty part in the dotted key")
    node: Any = d
    for j, part in enumerate(parts[:-1]):
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise ScenarioError(key, f"no list element {part!r}")
            node = node[int(part)]
        else:
            if part not in node:
                node[part] = {}
            node = node[part]
            if not isinstance(node, (dict, list)):
                raise ScenarioError(".".join(parts[: j + 1]), "is not a table")
    last = parts[-1]
    if isinstance(node, list):
        if not last.isdigit() or int(last) >= len(node):
            raise ScenarioError(key, f"no list element {last!r}")
        node[int(last)] = value
    else:
        node[last] = value


def apply_overrides(data: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Apply ``"dotted.key=value"`` overrides (list indices as numbers: ``robots.0.label``)."""
    d = copy.deepcopy(data)
    for item in overrides:
        if "=" not in item:
            raise ScenarioError(str(item), "an override must look like dotted.key=value")
        key, text = item.split("=", 1)
        try:
            value = parse_value(text.strip())
        except ScenarioError as exc:
            raise ScenarioError(key.strip(), exc.problem) from None
        _set_dotted(d, key.strip(), value)
    return d


def apply_override_values(data: Mapping[str, Any], values: Mapping[str, Any]) -> dict[str, Any]:
    """Apply ``{dotted.key: value}`` overrides (values as Python objects, not TOML text)."""
    if not isinstance(values, Mapping):
        raise ScenarioError("<overrides>", f"must be a dict of dotted keys, got "
                            f"{type(values).__name__}")
    d = copy.deepcopy(dict(data))
    for key, value in values.items():
        if not isinstance(key, str):
            raise ScenarioError(repr(key), "override keys must be dotted strings")
        _set_dotted(d, key.strip(), copy.deepcopy(value))
    return d

