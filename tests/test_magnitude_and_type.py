"""Validation of magnitude and element type: every numeric scenario field has a physical
range (scenario_schema.RANGES) and every list element is a real number; robot-spec fields
and the controller's inputs refuse bools, text, dates and complex numbers; the outputs are
strict JSON and TOML whatever the inputs.
"""

from __future__ import annotations

import datetime
import json
import math
from pathlib import Path

import numpy as np
import pytest
import tomllib
from conftest import EXAMPLES, experiment1_dict
from hypothesis import given, settings
from hypothesis import strategies as st

import mobman
from mobman.control.kinematic.backends import check_solver_options
from mobman.errors import ControlError, RobotSpecError, ScenarioError, SolverError
from mobman.experiments.overrides import apply_overrides
from mobman.experiments.run_folder import scenario_toml
from mobman.experiments.runner import finite_json
from mobman.experiments.scenario import Scenario
from mobman.experiments.scenario_schema import RANGES
from mobman.robots.spec import SPEC_RANGES, RobotSpec, check_spec

# scalar fields of a section (the per-robot, shape and trajectory entries are tested apart)
SCALAR = sorted(f for f in RANGES if f.count(".") == 1 and not f.startswith("robots"))
LISTS = {"payload.size": 3, "avoidance.impedance": 3, "laser.mount_xy": 2}


def _validate(**changes):
    return Scenario.from_dict(experiment1_dict(**changes), "t", EXAMPLES)


def _with(field: str, value):
    section, key = field.split(".")
    d = experiment1_dict()
    d.setdefault(section, {})[key] = value
    if section == "payload" and key == "size":
        d["payload"]["model"] = "point"
    return d


def _refused(d, field):
    with pytest.raises(ScenarioError) as info:
        Scenario.from_dict(d, "t", EXAMPLES)
    assert info.value.field.startswith(field), (info.value.field, field)
    return info.value


@pytest.mark.parametrize("field", SCALAR)
def test_beyond_the_range_is_refused_naming_the_field(field):
    lo, hi, _ = RANGES[field]
    if field in LISTS:
        n = LISTS[field]
        _refused(_with(field, [hi * 10 + 1] * n), field)
        return
    if math.isfinite(hi):
        _refused(_with(field, hi * 10 + 1.0), field)
        _refused(_with(field, 1e300), field)
    _refused(_with(field, lo - abs(lo) - 1.0), field)


@pytest.mark.parametrize("field", sorted(LISTS))
@pytest.mark.parametrize("bad", [True, "1.0", [1.0], {"a": 1}])
def test_list_elements_must_be_numbers(field, bad):
    n = LISTS[field]
    _refused(_with(field, [bad] + [0.5] * (n - 1)), field)


@pytest.mark.parametrize("key", ["k1", "k2"])
def test_list_valued_gains_are_ranged_element_by_element(key):
    d = experiment1_dict()
    d["formation"][key] = [0.5] * 8 + [1e300]
    err = _refused(d, f"formation.{key}")
    assert err.field == f"formation.{key}.8"


def test_huge_trajectory_and_shape_numbers_are_refused():
    for section, key in (("trajectory", "x_offset"), ("shape", "p")):
        d = experiment1_dict()
        d[section][key] = 1e300
        _refused(d, f"{section}.{key}")


def test_per_robot_values_are_ranged():
    d = experiment1_dict()
    d["robots"][1]["initial"]["x"] = 1e12
    assert _refused(d, "robots.1.initial.x").field == "robots.1.initial.x"
    d = experiment1_dict()
    d["robots"][2]["kinematic"] = {"K": [1.0, 1e9]}
    assert _refused(d, "robots.2.kinematic.K").field == "robots.2.kinematic.K.1"


@pytest.mark.parametrize("options,match", [
    ({"eps_abs": math.nan}, "finite"), ({"eps_rel": -1e-3}, "finite number in"),
    ({"max_iter": -1}, "integer >= 1"), ({"max_iter": 0.5}, "integer >= 1"),
    ({"time_limit": math.inf}, "finite"), ({"x": {"y": 1}}, "true/false, text or a number"),
    ({"x": [1, 2]}, "true/false, text or a number"), ({"x": 1e300}, "finite number in"),
])
def test_solver_options_are_checked(options, match):
    with pytest.raises(SolverError, match=match):
        check_solver_options(options)
    d = experiment1_dict()
    d["kinematic"]["qp"] = {"solver_options": options}
    _refused(d, "kinematic.qp.solver_options")


def test_valid_solver_options_pass():
    check_solver_options({"eps_abs": 1e-6, "max_iter": 4000, "polish": True, "verbose": False})


@pytest.mark.parametrize("text", ["1\nseed = 3", "2.0\n[rates]\nplant_hz = 10", '1 \n x = 2'])
def test_set_refuses_trailing_content(text):
    with pytest.raises(ScenarioError, match="one value expected") as info:
        apply_overrides(experiment1_dict(), [f"duration={text}"])
    assert info.value.field == "duration"


def test_set_keeps_a_single_value_and_its_comment():
    d = apply_overrides(experiment1_dict(), ["duration=3 # seconds", 'name="a b"'])
    assert d["duration"] == 3 and d["name"] == "a b"


# ---------------------------------------------------------------- robot specs
def _spec(**changes) -> RobotSpec:
    spec = mobman.robots.catalog.bundled_spec("ur5-unicycle")
    for k, v in changes.items():
        setattr(spec, k, v)
    return spec


@pytest.mark.parametrize("field,value", [
    ("name", 7), ("name", ""), ("urdf", 3), ("urdf", None), ("platform", 1),
    ("end_effector", ["tool0"]), ("check_meshes", "yes"), ("check_meshes", 1),
    ("package_dirs", "/"), ("package_dirs", "meshes"), ("package_dirs", [3]),
    ("home", "0.1"), ("home", {"shoulder_pan_joint": "0.1"}),
    ("home", {"shoulder_pan_joint": True}), ("mount", "0 0 0"),
    ("mount", {"xyz": ["0", 0, 0]}), ("mount", {"xyz": [0, 0, 1e9]}),
    ("servo_bandwidth", "5"), ("servo_bandwidth", {"platform": "5"}),
    ("servo_bandwidth", {"platform": 1e9}), ("friction_ratio", 1e9), ("friction_ratio", True),
    ("armature_ratio", complex(1, 1)), ("wheelbase", datetime.date(2020, 1, 1)),
    ("max_steer", 2.0), ("footprint_radius", "0.3"), ("locked_joints", "wrist_3_joint"),
    ("wheels", {"track": 1e-6}), ("wheels", {"radius": True}),
    ("platform_velocity_limits", ["1", 1]), ("platform_body", {"mass": "2"}),
    ("position_limits", {"shoulder_pan_joint": [1.0, -1.0]}),
])
def test_spec_fields_of_the_wrong_type_or_size_are_refused_by_name(field, value):
    with pytest.raises(RobotSpecError, match=field.split(".")[0]):
        check_spec(_spec(**{field: value}))
    with pytest.raises(RobotSpecError):
        mobman.load_robot(_spec(**{field: value}))


def test_every_spec_range_has_a_field():
    fields = set(RobotSpec.__dataclass_fields__)
    assert {k.split(".")[0] for k in SPEC_RANGES} <= fields


def test_the_bundled_robots_pass_the_spec_check():
    for name in mobman.BUNDLED:
        check_spec(mobman.robots.catalog.bundled_spec(name))


# ---------------------------------------------------------------- controller inputs
@pytest.fixture(scope="module")
def team():
    return mobman.TeamController.from_scenario(str(EXAMPLES / "paper_experiment1.toml"),
                                               {"duration": 2.0})


NON_REAL = [True, "0.5", b"1", complex(0.5, 1e-9), datetime.date(2020, 1, 1),
            np.datetime64("2020-01-01"), None, np.bool_(False), {"x": 1}]


@pytest.mark.parametrize("bad", NON_REAL, ids=lambda b: type(b).__name__)
@pytest.mark.parametrize("which", ["q", "v"])
def test_team_step_refuses_non_real_state_entries(team, which, bad):
    q, v = team.initial_configurations(), [np.zeros(m.nv) for m in team.models]
    state = {"q": [a.copy() for a in q], "v": [a.copy() for a in v]}
    row = state[which][1].tolist()
    row[0] = bad
    state[which][1] = row
    with pytest.raises(ControlError, match=rf"{which}\[1\]"):
        team.step(0.0, state["q"], state["v"])


@pytest.mark.parametrize("dtype", [bool, complex, "U8", "datetime64[s]", object])
def test_team_step_refuses_arrays_of_non_real_dtype(team, dtype):
    q, v = team.initial_configurations(), [np.zeros(m.nv) for m in team.models]
    v[0] = np.zeros(len(v[0])).astype(dtype) if dtype is not object else np.array(
        ["a"] * len(v[0]), dtype=object)
    with pytest.raises(ControlError, match=r"v\[0\]"):
        team.step(0.0, q, v)


@pytest.mark.parametrize("bad", [True, "1.0", complex(1, 2), datetime.date(2020, 1, 1)],
                         ids=lambda b: type(b).__name__)
@pytest.mark.parametrize("part", [0, 1, 2])
def test_scans_refuse_non_real_entries(team, bad, part):
    from mobman.control.avoidance.scan import as_scan

    reading = [[1.0, 2.0], [0.0, 0.5], 4.0]
    if part == 2:
        reading[2] = bad
    else:
        reading[part][0] = bad
    with pytest.raises(ControlError, match="must be real numbers"):
        as_scan(tuple(reading), "scans[0]")


# ---------------------------------------------------------------- outputs
@given(st.recursive(st.floats() | st.integers() | st.text(max_size=5) | st.none(),
                    lambda c: st.lists(c, max_size=3) | st.dictionaries(
                        st.text(max_size=3), c, max_size=3), max_leaves=12))
@settings(max_examples=200, deadline=None)
def test_summary_json_is_strict_json(data):
    text = json.dumps(finite_json(data), allow_nan=False)
    json.loads(text, parse_constant=lambda c: pytest.fail(f"literal {c}"))


@given(st.text(max_size=40))
@settings(max_examples=200, deadline=None)
def test_scenario_toml_round_trips_any_string(text):
    d = _validate().data
    d["name"] = text
    d["description"] = text
    d["robots"][0]["label"] = text + "x"
    back = tomllib.loads(scenario_toml(d, Path(EXAMPLES)))
    assert back["name"] == text and back["description"] == text
    assert back["robots"][0]["label"] == text + "x"


def test_scenario_toml_reloads_as_the_same_scenario():
    sc = _validate(name="emoji 🤖 \u2028 \"quoted\" \\ back")
    text = scenario_toml(sc.data, Path(EXAMPLES))
    again = Scenario.from_dict(tomllib.loads(text), "again", EXAMPLES)
    assert again.data == sc.data


@pytest.mark.parametrize("obstacle,field", [
    ({"kind": "cylinder", "center": [True, 0.0], "radius": 0.3, "height": 1.0}, "center.0"),
    ({"kind": "cylinder", "center": [1e300, 0.0], "radius": 0.3, "height": 1.0}, "center.0"),
    ({"kind": "cylinder", "center": [50.0, 0.0], "radius": 1e9, "height": 1.0}, "radius"),
    ({"kind": "cylinder", "center": [50.0, 0.0], "radius": 0.3, "height": "1"}, "height"),
    ({"kind": "box", "center": [50.0, 0.0], "size": ["1", 1, 1]}, "size.0"),
    ({"kind": "box", "center": [50.0, 0.0], "size": [1, 1, 1], "yaw": 1e300}, "yaw"),
])
def test_obstacle_numbers_are_typed_and_ranged(obstacle, field):
    d = experiment1_dict()
    d["environment"] = {"obstacles": [obstacle]}
    assert _refused(d, "environment.obstacles.0").field == f"environment.obstacles.0.{field}"


@pytest.mark.parametrize("value,field", [(True, "formation.handedness"),
                                         (2, "formation.handedness"),
                                         ([1, False], "formation.handedness.1")])
def test_handedness_is_plus_or_minus_one(value, field):
    d = experiment1_dict()
    d["formation"]["handedness"] = value
    assert _refused(d, "formation.handedness").field == field
