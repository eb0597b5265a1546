"""TeamController for real robots: the time gap it accepts, exact messages for bad inputs,
a controller from a scenario without initial poses or duration, the platform poses of the
desired formation, the angle entries of r."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from conftest import EXAMPLES

import mobman
from mobman.control.team import MAX_GAP_PERIODS
from mobman.experiments.build import CONTROLLER_HORIZON_S
from mobman.experiments.scenario import read_toml

EXP1 = EXAMPLES / "paper_experiment1.toml"


@pytest.fixture(scope="module")
def team():
    return mobman.TeamController.from_scenario(EXP1)


def rest(team):
    return team.initial_configurations(), [np.zeros(m.nv) for m in team.models]


def test_a_time_gap_beyond_max_time_gap_is_refused_in_seconds(team):
    team.reset()
    q, v = rest(team)
    dt = team.control_dt
    assert team.max_time_gap == MAX_GAP_PERIODS * dt
    team.step(0.0, q, v)
    assert team.step(3 * dt, q, v).dt == pytest.approx(3 * dt)  # a few late periods pass
    t_prev = 3 * dt
    for late in (t_prev + 100.0, t_prev + 1e6, 10.0):  # a long pause; a clock in ms
        with pytest.raises(mobman.ControlError) as info:
            team.step(late, q, v)
        msg = str(info.value)
        assert f"t = {late!r} s is" in msg and f"after the previous step (t = {t_prev!r} s)" in msg
        assert f"max_time_gap = {MAX_GAP_PERIODS * dt:.6g} s" in msg and "reset()" in msg
    # refused steps changed nothing; a configured gap is honoured
    team.max_time_gap = 1.0
    assert team.max_time_gap == 1.0
    assert team.step(t_prev + 0.9, q, v).dt == pytest.approx(0.9)
    with pytest.raises(mobman.ControlError, match=r"more than max_time_gap = 1 s"):
        team.step(t_prev + 2.0, q, v)
    team.max_time_gap = math.inf
    assert team.step(t_prev + 50.0, q, v).dt == pytest.approx(50.0 - 0.9, rel=1e-9)
    team.max_time_gap = None
    assert team.max_time_gap == MAX_GAP_PERIODS * dt
    # after a pause: reset, then any time is a first step
    team.reset()
    assert team.step(1e4, q, v).dt == dt
    for bad in (0.0, -1.0, math.nan, "1", True):
        with pytest.raises(mobman.ControlError, match=r"^max_time_gap must be a time in s"):
            team.max_time_gap = bad
    team.max_time_gap = None


def test_zero_dimensional_arrays_and_numpy_scalars_are_times(team):
    team.reset()
    q, v = rest(team)
    assert team.step(np.array(0.0), q, v).t == 0.0
    assert team.step(np.float32(0.01), q, v).dt == pytest.approx(0.01, rel=1e-6)
    c = team.step(np.array(0.02), q, v)
    assert type(c.t) is float and c.t == 0.02
    assert team.step(np.array(3, dtype=np.int64) / 100, q, v).t == 0.03
    for bad in (np.array(True), np.array("0.04"), np.array([0.04]), np.array(0.04 + 0j)):
        with pytest.raises(mobman.ControlError, match=r"^t must be a time in s"):
            team.step(bad, q, v)


@pytest.mark.parametrize("which", ["q", "v"])
def test_a_none_entry_is_named_exactly(team, which):
    team.reset()
    q, v = rest(team)
    m = team.models[1]
    if which == "q":
        q[1] = None
        expected = (f"q[1] ({m.name}): is None; expected an array of {m.nq} numbers "
                    f"(x, y, yaw, {m.n_arm} arm joints)")
    else:
        v[1] = None
        expected = (f"v[1] ({m.name}): is None; expected an array of {m.nv} numbers "
                    f"(u, omega, {m.n_arm} arm joints rates)")
    with pytest.raises(mobman.ControlError) as info:
        team.step(0.0, q, v)
    assert str(info.value) == expected


def test_a_degenerate_measured_formation_raises_formation_error(team):
    team.reset()
    q, v = rest(team)
    same = [q[0].copy() for _ in q]  # three robots on one spot: coincident end-effectors
    with pytest.raises(mobman.FormationError):
        team.step(0.0, same, v)
    assert team.step(0.0, q, v).t == 0.0  # refused before any layer advanced


def test_angle_entries_of_r_are_public(team):
    mask = team.angle_mask
    names = team.variable_names
    assert [n for n, a in zip(names, mask, strict=True) if a] == ["psi", "beta"]
    mask[:] = True  # a copy
    assert team.angle_mask.sum() == 2


def exp1_without(*keys: str) -> dict:
    raw = copy.deepcopy(read_toml(EXP1))
    for k in keys:
        if k == "initial":
            for r in raw["robots"]:
                del r["initial"]
        else:
            del raw[k]
    return raw


def test_from_scenario_without_initial_poses_or_duration_places_the_formation(team):
    raw = exp1_without("initial", "duration")
    built = mobman.TeamController.from_scenario(raw)
    q0 = built.initial_configurations()
    sample = built.plan.sample(0.0)
    x_d = built.formation.formation.inverse(sample.r_d).reshape(-1, 3)
    heading = math.atan2(sample.r_d_dot[1], sample.r_d_dot[0])
    for i, (m, q) in enumerate(zip(built.models, q0, strict=True)):
        h = m.kinematics(q).h
        np.testing.assert_allclose(h[:2], x_d[i, :2], atol=1e-9)
        assert q[2] == pytest.approx(heading, abs=1e-12)
        arm = read_toml(EXP1)["robots"][i]["arm_initial"]
        np.testing.assert_array_equal(q[m.nq_p:], arm)
    poses = built.desired_platform_poses(0.0)
    np.testing.assert_allclose(poses, np.array([q[:3] for q in q0]), atol=1e-12)
    # the controller runs from there: the first steps' formation error is the height only
    c = built.step(0.0, q0, [np.zeros(m.nv) for m in built.models])
    xy = np.ones(c.x.size, dtype=bool)
    xy[2::3] = False
    np.testing.assert_allclose(c.x[xy], c.x_d[xy], atol=1e-9)
    assert CONTROLLER_HORIZON_S > 0


def test_from_scenario_keeps_given_initial_poses_and_places_only_the_missing(team):
    raw = copy.deepcopy(read_toml(EXP1))
    del raw["robots"][2]["initial"]
    built = mobman.TeamController.from_scenario(raw)
    q0 = built.initial_configurations()
    given = read_toml(EXP1)["robots"]
    for i in (0, 1):
        assert (q0[i][0], q0[i][1], q0[i][2]) == (given[i]["initial"]["x"],
                                                  given[i]["initial"]["y"],
                                                  given[i]["initial"]["yaw"])
    np.testing.assert_allclose(q0[2][:3], built.desired_platform_poses(0.0)[2], atol=1e-12)


def test_desired_platform_poses_follow_the_plan_and_check_their_arguments(team):
    for t in (0.0, 7.5, 30.0):
        poses = team.desired_platform_poses(t)
        sample = team.plan.sample(t)
        x_d = team.formation.formation.inverse(sample.r_d).reshape(-1, 3)
        for i, m in enumerate(team.models):
            q = m.home.copy()
            q[:3] = poses[i]
            np.testing.assert_allclose(m.kinematics(q).h[:2], x_d[i, :2], atol=1e-9)
    arm = [np.zeros(m.n_arm) for m in team.models]
    p = team.desired_platform_poses(1.0, arm)
    q = np.zeros(team.models[0].nq)
    q[:3] = p[0]
    x_d = team.formation.formation.inverse(team.plan.sample(1.0).r_d).reshape(-1, 3)
    np.testing.assert_allclose(team.models[0].kinematics(q).h[:2], x_d[0, :2], atol=1e-9)
    with pytest.raises(mobman.ControlError, match="one entry per robot"):
        team.desired_platform_poses(0.0, arm[:2])
    with pytest.raises(mobman.ControlError, match=r"arm\[1\] .*must have 3 entries"):
        team.desired_platform_poses(0.0, [None, np.zeros(2), None])
    for bad in (math.nan, "0", None):
        with pytest.raises(mobman.ControlError, match="finite time"):
            team.desired_platform_poses(bad)


def test_a_scenario_error_of_a_dict_names_the_field():
    raw = exp1_without("initial")
    raw["robots"][0]["model"] = "papr"
    with pytest.raises(mobman.ScenarioError, match=r"robots\.0\.model"):
        mobman.TeamController.from_scenario(raw)
    with pytest.raises(mobman.ControlError, match="expected a scenario path, a dict"):
        mobman.TeamController.from_scenario(42)


def test_exact_servo_parameters_by_rebuilding_the_compensation():
    """The documented recipe for a real robot's H, D, P: the gravity share of v_ref (G / H at
    rest) halves when H doubles (measured 0.510 and 0.508 for the shoulder and elbow)."""
    from mobman.control.compensation import CompensationGains, DynamicCompensation
    from mobman.robots.spec import ServoParameters

    team = mobman.TeamController.from_scenario(
        EXP1, {"dynamics.mode": "fixed", "dynamics.parameter_error": 0.0})
    q, v = rest(team)
    before = team.step(0.0, q, v)
    rc = team.robots[0]
    s = rc.model.servo
    rc.model.set_servo(ServoParameters(H=2 * s.H, D=s.D, P=2 * s.P))
    rc.compensation = DynamicCompensation(rc.model, "fixed", rc.model.parameters(),
                                          CompensationGains(), team.control_dt)
    team.reset()
    after = team.step(0.0, q, v)
    ratio = (after.v_ref[0] - after.v_c[0])[3:] / (before.v_ref[0] - before.v_c[0])[3:]
    np.testing.assert_allclose(ratio, 0.5, atol=0.05)


def test_unpickled_state_arrays_give_the_same_command_without_conversion() -> None:
    """Float64 arrays whose dtype object is not NumPy's own (unpickled ones) are taken as
    they are: the same command as for the originals, the caller's list untouched."""
    import pickle

    from mobman.experiments.bench_layers import recorded_team

    team, ts, qs, vs = recorded_team(3, 3)
    ref = [team.step(t, q, v) for t, q, v in zip(ts, qs, vs, strict=True)]
    team.reset()
    for k, (t, q, v) in enumerate(zip(ts, qs, vs, strict=True)):
        q2, v2 = pickle.loads(pickle.dumps(q)), pickle.loads(pickle.dumps(v))
        assert q2[0].dtype is not np.dtype(np.float64)  # what the fast path is for
        before = [a for a in q2]
        cmd = team.step(t, q2, v2)
        assert all(a is b for a, b in zip(q2, before, strict=True))
        for a, b in zip(cmd.v_ref, ref[k].v_ref, strict=True):
            assert a.tobytes() == b.tobytes()
