"""Scenario fields that used to reach the layers unvalidated (issue 17, class 6): each is
refused at load or build with the field, never a traceback.
"""

from __future__ import annotations

import pytest
from conftest import EXAMPLES

from mobman import cli

EXP1 = str(EXAMPLES / "paper_experiment1.toml")


@pytest.mark.parametrize(("item", "field", "text"), [
    ('shape.p="x"', "shape.p", "finite number"),
    ("shape.p=[1.75, 1.7]", "shape.times", "needed"),
    ("shape.times=[0.0, 5.0, 3.0]", "shape.times", "increase"),
    ('shape.times=[0, "a"]', "shape.times.1", "finite time"),
    ("kinematic.k_v=[1.0, 2.0]", "kinematic.k_v", "one per arm joint"),
    ('kinematic.k_v=[1.0, "a", 1.0]', "kinematic.k_v.1", "finite number"),
    ("kinematic.K=[1.0, 2.0]", "kinematic.K", ""),
    ('kinematic.qp={task_weight = "a"}', "kinematic.qp.task_weight", "expected a number"),
    ("kinematic.qp={max_dampers = 1.5}", "kinematic.qp.max_dampers", "integer"),
    ("kinematic.qp={task_wieght = 1.0}", "kinematic.qp.task_wieght", "did you mean"),
    ('robots.0.model={robot = "paper", footprint_radius = -1.0}', "robots.0.model", "> 0"),
    ('robots.0.model={robot = "paper", mount = 3}', "robots.0.model", "mount"),
    ('robots.1.label="R1"', "robots.1.label", "must differ"),
])
def test_bad_field_is_refused_naming_it(tmp_path, capsys, item, field, text):
    code = cli.main(["run", EXP1, "--out", str(tmp_path / "x"), "--quiet", "--set", item])
    err = capsys.readouterr().err
    assert code == 2, err
    assert f"[{field}]" in err and text in err, err
    assert "Traceback" not in err


def test_a_relative_urdf_resolves_against_the_scenario_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the shell is elsewhere
    code = cli.main(["run", EXP1, "--out", str(tmp_path / "x"), "--quiet", "--no-plots",
                     "--no-replay", "--allow-incomplete", "--set", "duration=0.5", "--set",
                     'robots.0.model={robot = "paper", urdf = "../urdf/paper_mm.urdf"}'])
    assert code == 0


@pytest.mark.parametrize("value", ["fixed", 'a "quoted" value', 3, 0.5, True, [1.0, 2.0],
                                   {"method": "qp", "K": 2.0}, float("inf")])
def test_python_overrides_are_echoed_as_the_set_items_that_give_them_back(value):
    """An override given as a Python value is echoed as a ``--set`` item (a TOML literal) that
    parses back to the same value."""
    from mobman.experiments.overrides import override_item, parse_value

    item = override_item("dynamics.mode", value)
    key, text = item.split("=", 1)
    assert key == "dynamics.mode"
    assert parse_value(text) == value
