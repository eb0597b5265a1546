"""The schema in mobman/scenario.py's docstring is valid TOML that validate() accepts."""

from __future__ import annotations

import sys

import mobman.experiments.scenario as scenario
import mobman.experiments.scenario_schema as scenario_schema

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def test_docstring_schema_is_a_valid_scenario():
    doc = scenario_schema.__doc__
    start = doc.index("```toml\n") + len("```toml\n")
    block = doc[start:doc.index("```\n", start)]
    data = tomllib.loads(block)
    # three robots, labelled apart (duplicate labels are refused)
    data["robots"] = [dict(r, label=f"R{i + 1}") for i, r in enumerate(data["robots"] * 3)]
    checked = scenario.validate(data)
    documented = {k for k in data if isinstance(data[k], dict)}
    # every section of the schema is documented, with every key validate() accepts
    for section, keys in scenario.SCHEMA.items():
        if section in ("", "shape", "trajectory", "robots", "robots.initial"):
            continue
        assert section in documented, section
        missing = set(keys) - set(data[section]) - {"unresponsive_robot", "arm_clearance_height",
                                                    "breakdown_after_s"}
        assert not missing, (section, missing)
    assert checked["faults"].get("unresponsive_robot") is None
