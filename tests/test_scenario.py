"""Every scenario validation error (issue 8): one hostile input per test, named by its field.

Each test asserts the exception type (:class:`ScenarioError`, a :class:`MobmanError`) and that
the error names the offending field. Checks that need the built layers (robots, plan,
formation) go through :func:`build_checked`, which uses ``runner.build_simulation`` and, until
the runner calls :func:`mobman.experiments.validation.check_scenario_feasibility` itself, calls it
here.
"""

from __future__ import annotations

import copy
import inspect
import math
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import EXAMPLES, experiment1_dict

import mobman.experiments.runner as runner
from mobman.errors import MobmanError, ScenarioError
from mobman.experiments.scenario import (
    SCHEMA,
    Scenario,
    apply_overrides,
    load_scenario,
    parse_value,
)
from mobman.experiments.validation import (
    check_scenario_feasibility,
    reachable_height_range,
    time_grid,
)

WIRED = "check_scenario_feasibility" in inspect.getsource(runner)


def base(**changes) -> dict:
    """Experiment 1, shortened to 10 s (a small feasibility grid)."""
    d = experiment1_dict(**changes)
    d.setdefault("duration", 10.0)
    if "duration" not in changes:
        d["duration"] = 10.0
    return d


def build_checked(d: dict):
    """Validate, build every layer and run the feasibility checks, as the runner does."""
    sc = Scenario.from_dict(d, "hostile.toml", EXAMPLES)
    sim = runner.build_simulation(sc)
    if not WIRED:
        check_scenario_feasibility(
            sc, [rs.model for rs in sim.robots], sim.plan, sim.formation.formation
        )
    return sim


def expect(field: str, fn, *args, contains: str | None = None) -> ScenarioError:
    with pytest.raises(ScenarioError) as ei:
        fn(*args)
    exc = ei.value
    assert isinstance(exc, MobmanError)
    assert exc.field == field, f"field {exc.field!r} != {field!r}: {exc}"
    assert f"[{field}]" in str(exc)
    if contains is not None:
        assert contains in str(exc), str(exc)
    return exc


def validate(d):
    return Scenario.from_dict(d, "hostile.toml", EXAMPLES)


# ---------------------------------------------------------------------------- baseline
def test_experiment1_is_valid_and_feasible():
    sim = build_checked(base())
    assert sim.n == 3


def test_feasibility_check_is_fast():
    import time

    sc = Scenario.from_dict(base(duration=60.0), "x", EXAMPLES)
    sim = runner.build_simulation(sc)
    t0 = time.perf_counter()
    check_scenario_feasibility(sc, [rs.model for rs in sim.robots], sim.plan,
                               sim.formation.formation)
    assert time.perf_counter() - t0 < 1.0


# ---------------------------------------------------------------------------- unknown keys
def test_unknown_top_level_key():
    expect("colour", validate, base(colour="red"), contains="unknown key")


SECTIONS = [s for s in SCHEMA if s and "." not in s and s not in ("robots", "shape",
                                                                 "trajectory")]


@pytest.mark.parametrize("section", SECTIONS)
def test_unknown_key_in_section(section):
    d = base()
    d.setdefault(section, {})
    d[section] = dict(d[section], bogus=1)
    expect(f"{section}.bogus", validate, d, contains="unknown key")


def test_unknown_key_in_trajectory():
    d = base(trajectory={"kind": "paper", "speed": 2.0})
    expect("trajectory", build_checked, d, contains="accepted")


def test_unknown_key_in_robot_table():
    d = base()
    d["robots"][1]["colour"] = "blue"
    expect("robots.1.colour", validate, d)


def test_unknown_key_in_robot_initial():
    d = base()
    d["robots"][0]["initial"]["z"] = 1.0
    expect("robots.0.initial.z", validate, d)


def test_unknown_key_in_robot_kinematic():
    d = base()
    d["robots"][2]["kinematic"] = {"methd": "qp"}
    expect("robots.2.kinematic.methd", validate, d)


def test_unknown_key_in_robot_model_table():
    d = base()
    d["robots"][0]["model"] = {"robot": "paper", "wheelz": 4}
    expect("robots.0.model", build_checked, d, contains="wheelz")


@pytest.mark.parametrize("wheels", [4, {"radius": -0.1}, {"radius": "big"}, {"spokes": 12}])
def test_bad_wheels_in_robot_model_table(wheels):
    d = base()
    d["robots"][0]["model"] = {"robot": "paper", "wheels": wheels}
    expect("robots.0.model", build_checked, d, contains="wheels")


# ---------------------------------------------------------------------------- wrong types
def test_string_for_duration():
    expect("duration", validate, base(duration="60"), contains="number")


def test_list_for_seed():
    expect("seed", validate, base(seed=[1]), contains="integer")


def test_bool_for_number():
    expect("duration", validate, base(duration=True))


def test_bool_for_rate():
    expect("rates.plant_hz", validate, base(rates={"plant_hz": True}))


def test_number_for_bool():
    expect("faults.saturation", validate, base(faults={"saturation": 1}))


def test_string_for_section():
    expect("dynamics", validate, base(dynamics="adaptive"), contains="table")


def test_robot_not_a_table():
    d = base()
    d["robots"][1] = "paper"
    expect("robots.1", validate, d)


def test_non_number_in_arm_initial():
    d = base()
    d["robots"][0]["arm_initial"] = [0.0, "x", 1.0]
    expect("robots.0.arm_initial.1", validate, d)


@pytest.mark.parametrize("value", [math.inf, math.nan])
def test_non_finite_duration(value):
    expect("duration", validate, base(duration=value), contains="finite")


# ---------------------------------------------------------------------------- units / ranges
def test_negative_duration():
    expect("duration", validate, base(duration=-1.0), contains="> 0")


def test_absurd_duration():
    expect("duration", validate, base(duration=1e9), contains="unreasonably long")


def test_control_hz_zero():
    expect("rates.control_hz", validate, base(rates={"control_hz": 0.0}))


def test_plant_not_multiple_of_control():
    expect("rates.plant_hz", validate, base(rates={"plant_hz": 150.0, "control_hz": 100.0}),
           contains="multiple")


def test_parameter_error_too_large():
    expect("dynamics.parameter_error", validate, base(dynamics={"parameter_error": 1.5}))


def test_negative_payload_mass():
    expect("payload.mass", validate, base(payload={"mass": -1.0}))


def test_drop_probability_one():
    expect("faults.drop_probability", validate, base(faults={"drop_probability": 1.0}))


def test_negative_noise():
    expect("faults.noise_q", validate, base(faults={"noise_q": -0.1}))


def test_unresponsive_robot_out_of_range():
    expect("faults.unresponsive_robot", validate, base(faults={"unresponsive_robot": 3}))


def test_transient_longer_than_run():
    expect("analysis.transient_s", validate, base(analysis={"transient_s": 20.0}))


# ---------------------------------------------------------------------------- structure
def test_two_robots():
    d = base()
    d["robots"] = d["robots"][:2]
    expect("robots", validate, d, contains="n >= 3")


def test_missing_duration():
    d = base()
    del d["duration"]
    expect("duration", validate, d, contains="missing")


def test_missing_robots():
    d = base()
    del d["robots"]
    expect("robots", validate, d, contains="missing")


def test_missing_model():
    d = base()
    del d["robots"][1]["model"]
    expect("robots.1.model", validate, d, contains="missing")


def test_missing_initial():
    d = base()
    del d["robots"][2]["initial"]
    expect("robots.2.initial", validate, d, contains="missing")


def test_unknown_dynamics_mode():
    expect("dynamics.mode", validate, base(dynamics={"mode": "magic"}), contains="adaptive")


def test_unknown_plant_engine():
    expect("plant.engine", validate, base(plant={"engine": "gazebo"}), contains="pinocchio")


def test_plant_engine_wrong_type_and_unknown_key():
    expect("plant.engine", validate, base(plant={"engine": 3}))
    expect("plant.solver", validate, base(plant={"solver": "x"}), contains="engine")


def test_plant_engine_override_reaches_the_simulation(tmp_path):
    sc = load_scenario(EXAMPLES / "paper_experiment1.toml",
                       ["plant.engine=pinocchio", "duration=0.1"])
    from mobman.world.pinocchio_plant import PinocchioPlant

    assert isinstance(runner.build_simulation(sc).plant, PinocchioPlant)
    with pytest.raises(ScenarioError, match=r"\[plant.engine\] unknown engine 'bullet'"):
        load_scenario(EXAMPLES / "paper_experiment1.toml", ["plant.engine=bullet"])


def test_rigid_payload_needs_the_mujoco_plant_a_mass_and_a_size():
    expect("payload.model", validate, base(payload={"model": "rigid", "mass": 3.0}),
           contains="mujoco")
    expect("payload.model", validate, base(payload={"model": "solid"}), contains="rigid")
    expect("payload.mass", validate,
           base(plant={"engine": "mujoco"}, payload={"model": "rigid"}), contains="> 0")
    for size, field in (([1.0, 1.0], "payload.size"), ([1.0, -1.0, 0.1], "payload.size.1"),
                        ([1.0, True, 0.1], "payload.size.1")):
        expect(field, validate, base(plant={"engine": "mujoco"},
                                     payload={"model": "rigid", "mass": 1.0, "size": size}))


def test_override_values_are_python_values():
    sc = load_scenario(EXAMPLES / "paper_experiment1.toml", ["duration=5"],
                       values={"dynamics.mode": "fixed", "robots.1.label": "B",
                               "shape.p": 1.5})
    assert sc.data["duration"] == 5 and sc.data["dynamics"]["mode"] == "fixed"
    assert sc.data["robots"][1]["label"] == "B" and sc.data["shape"]["p"] == 1.5
    expect("robots.9.label", load_scenario, EXAMPLES / "paper_experiment1.toml", (),
           {"robots.9.label": "x"})
    expect("dynamics.mode", load_scenario, EXAMPLES / "paper_experiment1.toml", (),
           {"dynamics.mode": "magic"})


def test_unknown_kinematic_method():
    expect("kinematic.method", build_checked, base(kinematic={"method": "magic"}),
           contains="pinv")


def test_unknown_trajectory_kind():
    expect("trajectory.kind", build_checked, base(trajectory={"kind": "spiral"}),
           contains="lemniscate")


def test_unknown_robot_name():
    d = base()
    d["robots"][0]["model"] = "wall-e"
    expect("robots.0.model", build_checked, d, contains="bundled robots")


def test_arm_initial_wrong_length():
    d = base()
    d["robots"][0]["arm_initial"] = [0.0, 0.1]
    expect("robots.0.arm_initial", build_checked, d, contains="3 arm joints")


def test_arm_initial_outside_limits():
    d = base()
    d["robots"][1]["arm_initial"] = [0.0, 3.0, 0.0]  # arm_joint_2 limit is 1.6 rad
    expect("robots.1.arm_initial", build_checked, d, contains="limits")


def test_arm_desired_wrong_length():
    d = base()
    d["robots"][2]["arm_desired"] = [0.0]
    expect("robots.2.arm_desired", build_checked, d)


def test_shape_entry_missing():
    d = base()
    del d["shape"]["z3"]
    expect("shape", build_checked, d, contains="z3")


def test_shape_entry_unknown():
    d = base()
    d["shape"]["q2"] = 1.0  # only for n >= 4
    expect("shape", build_checked, d, contains="q2")


def test_shape_list_without_times():
    d = base()
    d["shape"]["p"] = [1.75, 2.0]
    expect("shape.times", build_checked, d)


# ---------------------------------------------------------------------------- feasibility
@pytest.mark.parametrize("beta", [0.0, math.pi, 1e-4, math.pi - 1e-4])
def test_degenerate_beta(beta):
    d = base()
    d["shape"]["beta"] = beta
    expect("shape.beta", build_checked, d)


@pytest.mark.parametrize("name", ["p", "q"])
def test_zero_side_length(name):
    d = base()
    d["shape"][name] = 0.0
    expect(f"shape.{name}", build_checked, d)


def test_negative_side_length():
    d = base()
    d["shape"]["q"] = -1.2
    expect("shape.q", build_checked, d)


def test_degenerate_only_late_in_the_run():
    """Valid at t = 0, the keyframed beta flattens at t = 8 s: caught before the run."""
    d = base()
    d["shape"]["beta"] = [1.4, 1.4, 5e-4]
    d["shape"]["times"] = [0.0, 4.0, 8.0]
    exc = expect("shape.beta", build_checked, d, contains="flat")
    t_bad = float(re.search(r"at t = ([0-9.]+) s", str(exc)).group(1))
    assert 4.0 < t_bad <= 8.0


def test_height_out_of_reach():
    d = base()
    d["shape"]["z1"] = 3.0
    exc = expect("shape.z1", build_checked, d, contains="cannot reach")
    assert "R1" in str(exc) and "range" in str(exc)


def test_height_below_floor():
    d = base()
    d["shape"]["z2"] = -0.2
    expect("shape.z2", build_checked, d)


def test_reachable_range_of_paper_robot():
    """Closed form for the paper's arm: z = 0.16 + 0.25 + 0.1 + 0.3 s2 + 0.3 s23 (URDF)."""
    from mobman.robots.catalog import load_robot

    r = load_robot("paper")
    rng = reachable_height_range(r)
    # upper: both links vertical; lower: both links pointing down
    assert abs(rng.high - (0.35 + 0.6)) < 1e-3
    assert abs(rng.low - (0.35 - 0.6)) < 1e-3


def test_line_trajectory_too_fast():
    d = base(trajectory={"kind": "line", "start": [3.0, 5.9], "velocity": [5.0, 0.0]})
    exc = expect("trajectory.velocity", build_checked, d, contains="centroid speed")
    assert "5.000 m/s" in str(exc)


def test_rotation_too_fast_for_end_effectors():
    """Slow centroid (0.3 m/s) but psi_dot = 3 rad/s swings the end-effectors at > 1 m/s."""
    d = base(trajectory={"kind": "circle", "center": [3.0, 5.9], "radius": 0.1,
                         "angular_speed": 3.0})
    expect("trajectory", build_checked, d, contains="end-effector speed")


def test_overlapping_initial_platforms():
    d = base()
    d["robots"][1]["initial"] = {"x": 3.6, "y": 6.4, "yaw": 0.0}  # 0.16 m from R1
    exc = expect("robots.1.initial", build_checked, d, contains="overlap")
    assert "R1" in str(exc) and "R2" in str(exc)


def test_mirrored_initial_formation():
    """Refused without formation acquisition; with it (the default) the team turns over."""
    d = base()
    d["robots"][1]["initial"], d["robots"][2]["initial"] = (
        d["robots"][2]["initial"], d["robots"][1]["initial"])
    build_checked(d)
    d["acquisition"] = {"enabled": False}
    expect("robots.2.initial", build_checked, d, contains="handedness")


def test_time_grid_covers_run_and_keys():
    sc = Scenario.from_dict(base(), "x", EXAMPLES)
    plan = runner.build_plan(sc)
    g = time_grid(10.0, plan)
    assert g[0] == 0.0 and g[-1] == 10.0 and np.all(np.diff(g) > 0)


# ---------------------------------------------------------------------------- --set overrides
@pytest.mark.parametrize(
    ("text", "value"),
    [("3", 3), ("0.5", 0.5), ("-2e-3", -2e-3), ('"qp"', "qp"), ("qp", "qp"),
     ("[1, 2.5]", [1, 2.5]), ("true", True), ("false", False),
     ("{x = 1.0, y = 2.0}", {"x": 1.0, "y": 2.0})],
)
def test_parse_value(text, value):
    assert parse_value(text) == value
    assert type(parse_value(text)) is type(value)


def test_overrides_nested_and_list_index():
    d = apply_overrides(base(), ["duration=5", "dynamics.mode=fixed", "robots.1.label=B",
                                 "robots.0.initial.x=3.5", "kinematic.K=[1, 2, 3]",
                                 "faults.saturation=true", "payload.mass = 2.5"])
    assert d["duration"] == 5 and d["dynamics"]["mode"] == "fixed"
    assert d["robots"][1]["label"] == "B" and d["robots"][0]["initial"]["x"] == 3.5
    assert d["kinematic"]["K"] == [1, 2, 3] and d["faults"]["saturation"] is True
    assert d["payload"]["mass"] == 2.5
    validate(d)


def test_override_does_not_mutate_input():
    d = base()
    before = copy.deepcopy(d)
    apply_overrides(d, ["robots.0.label=X"])
    assert d == before


@pytest.mark.parametrize(
    ("item", "field"),
    [("duration", "duration"), ("dynamics..mode=x", "dynamics..mode"),
     ("robots.7.label=x", "robots.7.label"), ("robots.a.label=x", "robots.a.label"),
     ("robots.9=x", "robots.9"), ("duration.x=1", "duration")],
)
def test_bad_override_syntax(item, field):
    expect(field, apply_overrides, base(), [item])


def test_override_unknown_key_caught_by_validation():
    d = apply_overrides(base(), ["dynamics.moed=fixed"])
    expect("dynamics.moed", validate, d)


def test_override_wrong_type_caught_by_validation():
    d = apply_overrides(base(), ["duration=abc"])
    expect("duration", validate, d)


def test_cli_reports_bad_override(tmp_path, capsys):
    from mobman.cli import main

    rc = main(["run", str(EXAMPLES / "paper_experiment1.toml"), "--out", str(tmp_path),
               "--no-replay", "--no-plots", "--quiet", "--set", "rates.control_hz=0"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "[rates.control_hz]" in err and "mobman: error" in err


# ---------------------------------------------------------------------------- files
def test_malformed_toml(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("duration = \n[rates\n")
    exc = expect("<file>", load_scenario, p, contains="not valid TOML")
    assert exc.source == str(p)


def test_not_utf8(tmp_path):
    p = tmp_path / "bin.toml"
    p.write_bytes(b"name = \"\xff\xfe\"\n")
    expect("<file>", load_scenario, p)


def test_missing_file(tmp_path):
    expect("<file>", load_scenario, tmp_path / "nope.toml", contains="cannot read")


def test_directory_instead_of_file(tmp_path):
    expect("<file>", load_scenario, tmp_path, contains="cannot read")


def test_huge_file(tmp_path):
    p = tmp_path / "huge.toml"
    with p.open("w") as fh:
        fh.write("duration = 1.0\n")
        fh.write("# " + "x" * 6_000_000 + "\n")
    expect("<file>", load_scenario, p, contains="5 MB")


def test_valid_file_with_override(tmp_path):
    sc = load_scenario(EXAMPLES / "paper_experiment1.toml", ["duration=2"])
    assert sc.data["duration"] == 2 and isinstance(sc.base_dir, Path)
