"""The scenario as a typed, immutable configuration (issue 17, class 6): built once at load from
the validated dict, read by the builders; ``Scenario.data`` cannot change a scenario.
"""

from __future__ import annotations

import dataclasses
import inspect
import pickle

import pytest
from conftest import EXAMPLES

from mobman.errors import ScenarioError
from mobman.experiments.build import build_team
from mobman.experiments.config import QPOptions, ScenarioConfig
from mobman.experiments.run_folder import scenario_toml
from mobman.experiments.scenario import QP_OPTIONS, Scenario, load_scenario, validate
from mobman.experiments.sweep.runs import _scenario_digest

EXP1 = EXAMPLES / "paper_experiment1.toml"


def test_config_values_are_typed():
    sc = load_scenario(EXP1, ["duration=2", "kinematic.k_v=[1, 2, 3]", "seed=3"])
    cfg = sc.config
    assert isinstance(cfg, ScenarioConfig)
    assert cfg.duration == 2.0 and isinstance(cfg.duration, float)
    assert cfg.seed == 3 and isinstance(cfg.seed, int)
    assert isinstance(cfg.dynamics.K_v, (float, tuple))
    assert cfg.kinematic.k_v == (1.0, 2.0, 3.0)
    assert all(isinstance(x, float) for x in cfg.kinematic.k_v)
    r0 = cfg.robots[0]
    assert isinstance(r0.initial.x, float) and isinstance(r0.initial.yaw, float)
    assert r0.arm_initial is None or all(isinstance(x, float) for x in r0.arm_initial)
    assert isinstance(cfg.laser.mount_xy, tuple) and isinstance(cfg.avoidance.impedance, tuple)
    assert sc.n_robots == len(cfg.robots) == 3


def test_per_robot_kinematic_overrides_merge_into_the_defaults():
    sc = load_scenario(EXP1, ['robots.1.kinematic={method = "qp", k_v = 2, '
                              'qp = {task_weight = 3}}'])
    k0, k1 = sc.config.kinematic_for(0), sc.config.kinematic_for(1)
    assert k0 == sc.config.kinematic and k0.method == "pinv"
    assert (k1.method, k1.k_v, k1.K) == ("qp", 2.0, k0.K)
    assert k1.qp == QPOptions(task_weight=3.0) and k1.qp.keywords() == {"task_weight": 3.0}


def test_config_is_immutable():
    cfg = load_scenario(EXP1).config
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.duration = 1.0  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.robots[0].initial.x = 1.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        cfg.trajectory.params["x"] = 1  # type: ignore[index]
    with pytest.raises(TypeError):
        cfg.robots[0].kinematic["k_v"] = 1.0  # type: ignore[index]


def test_writing_into_data_does_not_change_the_scenario():
    sc = load_scenario(EXP1)
    before, text = sc.config, scenario_toml(sc.data, sc.base_dir)
    d = sc.data
    d["duration"], d["analysis"]["transient_s"] = 1.0, 0.25
    d["robots"][0]["initial"]["x"] = 99.0
    d["dynamics"]["mode"] = "off"
    sc.data["plant"]["engine"] = "mujoco"
    assert sc.config is before and sc.config.duration == 60.0
    assert sc.config.robots[0].initial.x != 99.0 and sc.config.plant.engine == "pinocchio"
    assert scenario_toml(sc.data, sc.base_dir) == text
    with pytest.raises(AttributeError):
        sc.config = before  # type: ignore[misc]
    with pytest.raises(AttributeError):
        sc.data = d  # type: ignore[misc]
    changed = Scenario.from_dict(d, sc.source, sc.base_dir)  # a new scenario from new data
    assert changed.config.duration == 1.0 and changed.config.dynamics.mode == "off"


def test_data_is_the_validated_dict():
    raw = load_scenario(EXP1).data
    sc = Scenario.from_dict(raw, str(EXP1), EXAMPLES)
    assert sc.data == validate(raw) == raw
    assert _scenario_digest(sc.data) == _scenario_digest(validate(raw))
    again = pickle.loads(pickle.dumps(sc))
    assert again.config == sc.config and again.data == sc.data and again.source == sc.source


@pytest.mark.parametrize(("item", "field"), [
    ('kinematic.k_v=[1.0, "a", 1.0]', "kinematic.k_v.1"),
    ('formation.k1=[0.5, "a"]', "formation.k1.1"),
    ("dynamics.K_v=[10.0, true]", "dynamics.K_v.1"),
    ('kinematic.qp={damper_distances = [0.1, "x"]}', "kinematic.qp.damper_distances.1"),
])
def test_bad_values_are_refused_at_load(item, field):
    with pytest.raises(ScenarioError) as err:
        load_scenario(EXP1, [item])
    assert err.value.field == field and "finite number" in err.value.problem


def test_a_gain_of_the_wrong_length_is_refused_naming_the_field():
    sc = load_scenario(EXP1, ["kinematic.k_v=[1.0, 2.0]"])  # the robot has 3 arm joints
    assert sc.config.kinematic.k_v == (1.0, 2.0)
    with pytest.raises(ScenarioError) as err:
        build_team(sc)
    assert err.value.field == "kinematic.k_v" and "one per arm joint" in err.value.problem


def test_qp_options_are_the_qp_controller_keywords():
    from mobman.control.kinematic.qp import QPController

    names = {f.name for f in dataclasses.fields(QPOptions)}
    assert names == set(QP_OPTIONS)
    assert names <= set(inspect.signature(QPController).parameters)
