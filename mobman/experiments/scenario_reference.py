"""The scenario reference page, generated from the schema
(:mod:`mobman.experiments.scenario_schema`).

Every section and key with its type (``SCHEMA``), its default (``DEFAULTS``) and its meaning and
unit (the comments of the schema's TOML example), the QP options, the robot spec fields of a
``model`` table and the trajectory kinds with their parameters (their classes' signatures and
docstrings). The documentation's ``docs/scenario.md`` is this page, written by
``python -m mobman.experiments.scenario_reference > docs/scenario.md``
(``tests/test_docs_site.py`` checks that the file is up to date).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import re
import sys
from typing import Any

from mobman._annotations import section_entries
from mobman.control.planning import TRAJECTORY_KINDS
from mobman.experiments import scenario_schema as schema
from mobman.robots.spec import RobotSpec

__all__ = ["scenario_reference_markdown"]

_SECTION = re.compile(r"^\[\[?([\w.]+)\]\]?\s*(?:#\s?(.*))?$")
_KEY = re.compile(r"^(#\s*)?([A-Za-z_][\w]*)\s*=\s*(.*?)\s*(?:#\s?(.*))?$")


#: meanings of the keys the schema's example leaves uncommented
_MEANINGS = {
    ("", "name"): "the scenario's name (in the summary, the figures and the replay)",
    ("", "description"): "free text",
    ("robots", "label"): "the robot's name in messages and results (default `R<i>-<model>`)",
    ("formation", "k2"): "eq. 7 gain k2, a number or 3n numbers",
    ("kinematic", "L_K"): "eq. 13 saturation of the task term, a number or one per entry [m/s]",
    ("kinematic", "D"): "eq. 13 gain of the secondary (null-space) term",
    ("kinematic", "L_D"): "eq. 13 saturation of the secondary term [units of v]",
    ("dynamics", "K_v"): "eq. 20 velocity-error gain, a number or one per input",
    ("dynamics", "L_v"): "eq. 20 saturation of the velocity-error term",
    ("dynamics", "adaptation_rate"): "eq. 25 adaptation gain, relative to each parameter's "
    "initial estimate squared",
    ("avoidance", "enabled"): "platform avoidance of obstacles (through the lasers) and "
    "team-mates",
    ("avoidance", "k_u"): "eq. 16 braking gain",
    ("avoidance", "k_omega"): "eq. 17 turning gain",
    ("laser", "n_beams"): "number of beams over the field of view",
    ("faults", "breakdown_after_s"): "time from which a formation breakdown is detected [s] "
    "(default: the transient)",
}


def _type_name(t: Any) -> str:
    if t is None:
        return "table"
    if t == schema.NUM:
        return "number"
    if isinstance(t, tuple):
        return " or ".join(dict.fromkeys(_type_name(x) for x in t))
    return {str: "string", int: "integer", bool: "boolean", list: "array", dict: "table",
            float: "number"}.get(t, getattr(t, "__name__", str(t)))


def _toml(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml(x)}" for k, x in v.items()) + "}" if v else "{}"
    return str(v)


def _cell(text: str) -> str:
    return text.replace("|", "\\|").strip()


def _documented() -> tuple[dict[str, str], dict[tuple[str, str], str]]:
    """(section -> its comment, (section, key) -> comment) from the schema's TOML example."""
    doc = schema.__doc__ or ""
    start = doc.index("```toml\n") + len("```toml\n")
    block = doc[start:doc.index("```", start)]
    sections: dict[str, str] = {"": ""}
    keys: dict[tuple[str, str], str] = {}
    section, last = "", None
    for raw in block.splitlines():
        line = raw.strip()
        if not line:
            continue
        m = _SECTION.match(line)
        if m:
            section, last = m.group(1), None
            sections[section] = (m.group(2) or "").strip()
            continue
        m = _KEY.match(line)
        if m and not (m.group(1) and raw.startswith(" ")):
            key = m.group(2)
            comment = (m.group(4) or "").strip()
            value = m.group(3)
            if "{" in value and "=" in value and section == "robots" and key == "initial":
                pass
            last = (section, key)
            keys[last] = comment
            continue
        if line.startswith("#") and last is not None and raw.startswith(" "):
            keys[last] = f"{keys[last]} {line.lstrip('#').strip()}".strip()
        elif line.startswith("#"):
            last = None
    return sections, keys


def _args_section(doc: str) -> dict[str, str]:
    """Map each name to its text in a Google-style ``Args:`` section (``a, b: text`` gives both)."""
    return {name: text for names, text in section_entries(doc, "Args") for name in names}


def _table(rows: list[tuple[str, str, str, str]]) -> list[str]:
    lines = ["| key | type | default | meaning [unit] |", "|---|---|---|---|"]
    lines += [f"| `{k}` | {t} | {d} | {_cell(m)} |" for k, t, d, m in rows]
    return lines


def scenario_reference_markdown() -> str:
    """The scenario reference as Markdown (module docstring)."""
    sections, keys = _documented()
    out = [
        "# Scenario reference",
        "",
        "<!-- generated by `python -m mobman.experiments.scenario_reference > "
        "docs/scenario.md`: edit mobman/experiments/scenario_schema.py instead -->",
        "",
        "A scenario is a TOML file (or a dict with the same tables) that describes one "
        "experiment end to end: `mobman run FILE --out DIR` runs it, `--set key=value` "
        "overrides any entry (dotted keys, `robots.0.initial.x`). Unknown keys, wrong types "
        "and values out of range are errors that name the field; every key is optional "
        "unless marked required. Units: m, rad, s, kg, unless the table says otherwise.",
        "",
        "The whole schema, as a valid scenario with every default:",
        "",
        "```toml",
        (schema.__doc__ or "").split("```toml\n", 1)[1].split("```", 1)[0].rstrip(),
        "```",
        "",
    ]
    order = list(schema.SCHEMA)
    for section in order:
        spec = schema.SCHEMA[section]
        if section == "":
            title, prefix = "Top level", ""
        elif section == "robots":
            title, prefix = "`[[robots]]`", "robots.<i>."
        elif section == "robots.initial":
            title, prefix = "`robots.<i>.initial`", "robots.<i>.initial."
        else:
            title, prefix = f"`[{section}]`", f"{section}."
        out += [f"## {title}", ""]
        lookup = section.split(".")[-1] if section == "robots.initial" else section
        if sections.get(lookup) and section != "shape":
            out += [sections[lookup].rstrip(".") + ".", ""]
        if section == "shape":
            out += [
                "The desired shape: every structure variable after x, y, psi, named for n "
                "robots `p, q, beta, z1, z2, z3`, then `q2, beta2, z4`, `q3, beta3, z5`, ... "
                "(lengths in m, angles in rad, heights z of the end-effectors above the floor "
                "in m). A number holds the value for the whole run; lists of values with "
                "`times` (strictly increasing [s], as long as the lists) make the shape pass "
                "through those keyframes (C2 quintic rest-to-rest blends between keys, no "
                "overshoot).",
                "",
            ]
            continue
        if section == "trajectory":
            kinds = " | ".join(TRAJECTORY_KINDS)
            out += _table([("trajectory.kind", "string", '`"paper"`',
                            f"{kinds}; the parameters of that kind are keys of the same "
                            "table ([Trajectory kinds](#trajectory-kinds))")]) + [""]
            continue
        rows = []
        defaults = schema.DEFAULTS if section == "" else schema.DEFAULTS.get(section, {})
        for key, t in spec.items():
            if section == "" and (t is dict or key == "robots"):
                continue  # the sections, below
            meaning = keys.get((lookup, key), "") or _MEANINGS.get((lookup, key), "")
            if section == "robots.initial":
                meaning = {"x": "platform x in the world [m]", "y": "platform y [m]",
                           "yaw": "platform heading, counter-clockwise from +x [rad]"}[key]
            if key == "model" and section == "robots":
                meaning += " (the fields: [Robot spec fields](#robot-spec-fields))"
            default = defaults.get(key, None) if isinstance(defaults, dict) else None
            if "(required)" in meaning:
                shown = "required"
            elif default is None:
                shown = "—"
            else:
                shown = f"`{_toml(default)}`"
            rows.append((prefix + key, _type_name(t), shown, meaning))
        if section == "":
            rows.append(("robots", "array of tables", "required",
                         "n >= 3 robots, in formation order R1..Rn (`[[robots]]`, below)"))
        out += _table(rows) + [""]
        if section == "kinematic":
            out += ["### `kinematic.qp`", "",
                    "Options of the QP variant (`method = \"qp\"`), the keywords of "
                    "`mobman.control.kinematic.qp.QPController` (checked at load whether the QP "
                    "is used or not):", ""]
            from mobman.control.kinematic.qp import QPController

            sig = inspect.signature(QPController)
            args = _args_section(inspect.getdoc(QPController.__init__) or "")
            args.update(_args_section(inspect.getdoc(QPController) or ""))
            rows = []
            for key, t in schema.QP_OPTIONS.items():
                p = sig.parameters.get(key)
                d = "—" if p is None or p.default is inspect.Parameter.empty or \
                    p.default is None else f"`{_toml(p.default)}`"
                rows.append((f"kinematic.qp.{key}", _type_name(t), d, args.get(key, "")))
            out += _table(rows) + [""]
    # robot spec fields
    out += ["## Robot spec fields", "",
            "`robots.<i>.model` is a bundled robot's name (`mobman robots` lists them; "
            "`mobman robots show NAME` prints what it is made of) or a table: "
            "`{robot = \"paper\", <field> = ...}` changes fields of a bundled robot, a table "
            "with `urdf` builds your own. The fields of `mobman.robots.spec.RobotSpec`:", ""]
    attrs = _attributes(inspect.getdoc(RobotSpec) or "")
    rows = []
    for f in dataclasses.fields(RobotSpec):
        if f.default is not dataclasses.MISSING:
            d = f"`{_toml(f.default)}`" if f.default is not None else "`none`"
        elif f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            d = f"`{_toml(f.default_factory())}`"  # type: ignore[misc]
        else:
            d = "required"
        rows.append((f.name, str(f.type).replace("|", "or"), d, attrs.get(f.name, "")))
    out += _table(rows) + [""]
    # trajectory kinds
    out += ["## Trajectory kinds", "",
            "`[trajectory] kind = \"...\"` and that kind's parameters as keys of `[trajectory]`; "
            "psi is the prism's orientation, measured from +y toward +x; the heading-based psi "
            "is `psi_offset + heading_sign * atan2(y_dot, x_dot)`.", ""]
    for kind, cls in TRAJECTORY_KINDS.items():
        doc = inspect.getdoc(cls) or ""
        summary = doc.split("\n\n", 1)[0].replace("\n", " ")
        out += [f"### `{kind}`", "", summary, ""]
        args = _args_section(doc)
        rows = []
        for name, p in inspect.signature(cls).parameters.items():
            if p.default is inspect.Parameter.empty:
                d = "required"
            elif p.default is None:
                d = "— (leave out)"
            else:
                d = f"`{_toml(p.default)}`"
            ann = str(p.annotation).replace("|", "or") if p.annotation is not \
                inspect.Parameter.empty else ""
            text = args.get(name, "").replace("(module doc)", "(above)")
            rows.append((f"trajectory.{name}", ann, d, text))
        out += _table(rows) + [""]
    return "\n".join(out).rstrip() + "\n"


def _attributes(doc: str) -> dict[str, str]:
    text = doc.replace("Attributes:", "Args:", 1)
    found = _args_section(text)
    # "wheelbase: ...; max_steer: ..." entries
    out = {}
    for k, v in found.items():
        parts = re.split(r";\s*(\w+):\s*", v)
        out[k] = parts[0]
        for name, txt in zip(parts[1::2], parts[2::2], strict=False):
            out[name] = txt
    return out


if __name__ == "__main__":  # pragma: no cover - the command of the module docstring
    sys.stdout.write(scenario_reference_markdown())
