"""Feasibility over each interval, not on a grid: the centroid's peak speed from the
trajectory's formula (checked against dense sampling), each keyframe interval's peak rate
(a key a millisecond after the previous one cannot hide between samples), heights kept above
the floor by the run's position tolerance.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import EXAMPLES, experiment1_dict
from hypothesis import example, given, settings
from hypothesis import strategies as st

from mobman.control.planning import FormationPlan, make_trajectory
from mobman.control.shapes import ConstantShape
from mobman.errors import ScenarioError
from mobman.experiments.build import build_team
from mobman.experiments.scenario import Scenario
from mobman.experiments.validation import centroid_peak_speed


def _plan(kind, **params) -> FormationPlan:
    from mobman.control.planning import PAPER_SHAPE, shape_vector

    return FormationPlan(make_trajectory(kind, **params),
                         ConstantShape(shape_vector(3, PAPER_SHAPE)))


def _sampled_peak(plan, duration, n=4001) -> float:
    return max(math.hypot(*plan.centroid.sample(t).velocity[:2])
               for t in np.linspace(0.0, duration, n).tolist())


@given(st.floats(0.1, 5.0), st.floats(1.0, 100.0), st.floats(1.0, 60.0))
@settings(max_examples=12, deadline=None)
def test_lemniscate_peak_speed_is_exact(size, period, duration):
    plan = _plan("lemniscate", size=size, period=period)
    speed, _, field = centroid_peak_speed(plan, duration)
    assert field == "trajectory.period"
    assert speed == pytest.approx(_sampled_peak(plan, duration), rel=1e-9)


@given(st.floats(-1.0, 1.0), st.floats(0.0, 5.0), st.floats(0.01, 2.0), st.floats(1.0, 60.0))
@settings(max_examples=12, deadline=None)
def test_paper_trajectory_peak_speed_is_exact(x_speed, amplitude, w, duration):
    plan = _plan("paper", x_speed=x_speed, y_amplitude=amplitude, y_angular_frequency=w)
    speed, _, _ = centroid_peak_speed(plan, duration)
    sampled = _sampled_peak(plan, duration)
    assert sampled <= speed * (1 + 1e-9) + 1e-12
    assert speed <= sampled * (1 + 1e-4) + 1e-9


@given(st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5)), min_size=2, max_size=6),
       st.floats(0.2, 3.0))
@settings(max_examples=12, deadline=None)
def test_spline_peak_speed_bounds_the_samples(points, step):
    times = [step * k for k in range(len(points))]
    try:
        plan = _plan("spline", times=times, points=[list(p) for p in points],
                     psi=[0.0] * len(points))
    except ScenarioError:
        return
    duration = times[-1]
    speed, _, field = centroid_peak_speed(plan, duration)
    assert field == "trajectory.points"
    sampled = _sampled_peak(plan, duration)
    assert sampled <= speed * (1 + 1e-9) + 1e-9
    assert speed <= sampled * (1 + 1e-2) + 1e-9


def _keyed(dt: float, key: str, a: float, b: float, **extra):
    d = experiment1_dict(duration=12.0, **extra)
    d["shape"] = {**d["shape"], "times": [0.0, 10.0, 10.0 + dt], key: [a, a, b]}
    return Scenario.from_dict(d, "keys", EXAMPLES)


@pytest.mark.parametrize("key,a,b", [("p", 1.75, 2.6), ("q", 1.2, 1.6), ("beta", 1.4, 1.0),
                                     ("z1", 0.4, 0.5)])
@pytest.mark.parametrize("dt", [1e-3, 2e-2])
def test_a_key_too_close_to_the_previous_one_is_refused_naming_the_entry(dt, key, a, b):
    with pytest.raises(ScenarioError) as info:
        build_team(_keyed(dt, key, a, b))
    assert info.value.field == f"shape.{key}", info.value
    assert "keyframes from t = 10" in str(info.value)


@given(st.floats(1e-3, 10.0), st.floats(0.05, 0.8))
@example(dt=1.0, dp=0.625)  # refused by the whole-speed check (1.024 of 1.0 m/s)
@settings(max_examples=8, deadline=None)
def test_a_keyframe_passes_only_if_its_sampled_peak_is_within_the_limits(dt, dp):
    """The per-interval check against the truth: the shape-only end-effector speed sampled
    densely over the interval. (A keyframe whose shape rate added to the centroid's motion
    exceeds the platform's limit is refused by the whole-speed check, field ``trajectory``:
    not this check's case.)"""
    sc = _keyed(dt, "p", 1.75, 1.75 + dp)
    try:
        team = build_team(sc)
    except ScenarioError as exc:
        if exc.field == "trajectory":  # the whole-speed checks (shape rates or servo speed)
            return
        if exc.field != "shape.p":
            raise
        passed = False
    else:
        passed = True
        del team
    from mobman.experiments.build import _build

    if passed:
        parts = _build(sc)
        plan, formation = parts.team.plan, parts.team.formation.formation
        limit = min(float(m.velocity_limit[0]) for m in parts.team.models)
        worst = 0.0
        for t in np.linspace(10.0, 10.0 + dt, 401).tolist():
            s = plan.sample(t)
            r_dot = np.concatenate((np.zeros(3), s.r_d_dot[3:]))
            x = formation.inverse_velocity(s.r_d, r_dot).reshape(-1, 3)
            worst = max(worst, float(np.max(np.hypot(x[:, 0], x[:, 1]))))
        assert worst <= limit * 1.001
    else:
        assert 1.875 * dp / dt > 0.5  # refused only when the blend is fast


@pytest.mark.parametrize("z", [0.0, 0.005, 0.0199, -0.1])
@pytest.mark.parametrize("k", [1, 2, 3])
def test_a_height_at_the_floor_is_refused(z, k):
    d = experiment1_dict(duration=5.0)
    d["shape"] = {**d["shape"], f"z{k}": z}
    with pytest.raises(ScenarioError) as info:
        build_team(Scenario.from_dict(d, "floor", EXAMPLES))
    assert info.value.field == f"shape.z{k}"


def test_a_keyframe_down_to_the_floor_is_refused():
    d = experiment1_dict(duration=12.0)
    d["shape"] = {**d["shape"], "times": [0.0, 5.0], "z1": [0.4, 0.01]}
    with pytest.raises(ScenarioError, match="z1") as info:
        build_team(Scenario.from_dict(d, "floor", EXAMPLES))
    assert info.value.field == "shape.z1"


@pytest.mark.parametrize("params,field", [
    ({"kind": "lemniscate", "period": 1e-6}, "trajectory.period"),
    ({"kind": "circle", "radius": 2.0, "angular_speed": 50.0}, "trajectory.angular_speed"),
    ({"kind": "line", "start": [0.0, 0.0], "velocity": [30.0, 0.0]}, "trajectory.velocity"),
    ({"kind": "paper", "x_speed": 0.2, "y_angular_frequency": 80.0},
     "trajectory.y_angular_frequency"),
])
def test_a_trajectory_too_fast_is_refused_naming_its_parameter(params, field):
    d = experiment1_dict(duration=5.0, trajectory=params)
    with pytest.raises(ScenarioError) as info:
        build_team(Scenario.from_dict(d, "fast", EXAMPLES))
    assert info.value.field == field, info.value
