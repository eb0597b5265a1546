"""Bounded adaptation (eq. 25 projected onto physical parameters), the command envelope and the
envelope supervisor: properties of the box, the estimates and the commands, and closed-loop runs
of every bundled robot with measurement noise and a payload step."""

from __future__ import annotations

import importlib.util
import json
import math

import numpy as np
import pinocchio as pin
import pytest
from conftest import EXAMPLES, run_experiment1
from hypothesis import given, settings
from hypothesis import strategies as st

import mobman
from mobman.cli import main
from mobman.control.compensation import CompensationGains, DynamicCompensation, parameter_box
from mobman.control.compensation.law import NOISE_FLOOR
from mobman.control.envelope import EnvelopeSettings, EnvelopeSupervisor
from mobman.control.formation import Formation
from mobman.control.kinematic.secondary import SecondaryObjectives
from mobman.experiments.runner import build_simulation, summarize
from mobman.experiments.scenario import load_scenario
from mobman.robots.catalog import BUNDLED
from mobman.robots.dynamics import parameter_joints
from mobman.world.plant import RobotPlant

ROBOTS = {name: mobman.load_robot(name) for name in BUNDLED}


# ---------------------------------------------------------------------------- the box
@pytest.mark.parametrize("name", BUNDLED)
def test_the_box_holds_the_true_parameters_and_a_payload_within_capacity(name):
    """The box is built from 30%-wrong estimates; the true parameters, and the true parameters
    with the payload capacity at the end-effector, lie inside it."""
    r = ROBOTS[name]
    for seed in range(5):
        chi0 = r.perturbed_parameters(0.3, np.random.default_rng(seed))
        box = parameter_box(r, chi0, payload_capacity=2.0)
        for chi in (r.parameters(), r.with_payload(2.0).parameters()):
            assert np.all(chi >= box.lower - 1e-12) and np.all(chi <= box.upper + 1e-12)
        assert np.all(box.lower <= box.upper) and np.all(box.scale > 0)
        masses = box.lower[: r.n_inertial : 10]
        assert np.all(masses >= 0)


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(sorted(BUNDLED)), st.integers(0, 40), st.integers(1, 8),
       st.integers(0, 2**31 - 1))
def test_any_mass_distribution_inside_the_ball_is_inside_the_box(name, body, n_points, seed):
    """Point masses anywhere in a body's ball (radius R about its joint frame), total mass
    within the mass bounds: their inertial parameters (Pinocchio's toDynamicParameters, about
    the joint frame) satisfy every bound of the box."""
    r = ROBOTS[name]
    chi0 = r.parameters()
    box = parameter_box(r, chi0, payload_capacity=0.0)
    b = body % len(parameter_joints(r.model))
    k, R = 10 * b, box.radius[b]
    m_lo, m_hi = box.lower[k], box.upper[k]
    if m_hi <= 0:
        return
    rng = np.random.default_rng(seed)
    mass = rng.uniform(m_lo, m_hi)
    inertia = pin.Inertia.Zero()
    for w in rng.dirichlet(np.ones(n_points)):
        d = rng.normal(size=3)
        p = d / np.linalg.norm(d) * R * rng.uniform() ** (1 / 3)
        inertia += pin.Inertia(w * mass, p, np.zeros((3, 3)))
    params = inertia.toDynamicParameters()
    lo, hi = box.lower[k : k + 10], box.upper[k : k + 10]
    assert np.all(params >= lo - 1e-9 * m_hi) and np.all(params <= hi + 1e-9 * m_hi)


@settings(max_examples=25, deadline=None)
@given(st.sampled_from(sorted(BUNDLED)), st.integers(0, 2**31 - 1),
       st.floats(0.0, 50.0), st.floats(1e-3, 1e4))
def test_estimates_and_commands_stay_in_their_sets_whatever_the_inputs(name, seed, spread,
                                                                       rate):
    """Random, large, noisy measurements and commands at any adaptation rate: after every
    step the estimates are inside the box and v_ref inside its envelope, all finite."""
    r = ROBOTS[name]
    rng = np.random.default_rng(seed)
    chi0 = r.perturbed_parameters(0.3, rng)
    comp = DynamicCompensation(r, "adaptive", chi0, CompensationGains(adaptation_rate=rate),
                               0.01)
    lim = r.velocity_limit
    for _ in range(40):
        q = r.neutral() + rng.normal(0, 1.0, r.nq)
        v = rng.normal(0, 1.0 + spread, r.nv) * lim
        v_c = rng.normal(0, 1.0 + spread, r.nv) * lim
        v_ref = comp.compute(q, v, v_c)
        c = comp.envelope_center
        assert np.all(np.isfinite(v_ref)) and np.all(np.abs(v_ref - c) <= lim * (1 + 1e-12))
        assert np.all(comp.chi_hat >= comp.lower) and np.all(comp.chi_hat <= comp.upper)


def test_projection_none_is_eq25_as_printed_and_may_leave_the_box():
    """``projection = "none"``: the same update without the clip (a light joint driven hard
    leaves the box within a few steps)."""
    r = ROBOTS["tiago"]
    chi0 = r.parameters()
    g = CompensationGains(projection="none", adaptation_rate=1e3, step_gain=100.0)
    comp = DynamicCompensation(r, "adaptive", chi0, g, 0.01)
    rng = np.random.default_rng(0)
    outside = False
    for _ in range(50):
        q = r.neutral()
        comp.compute(q, rng.normal(0, 1, r.nv), rng.normal(0, 1, r.nv))
        chi = comp.chi_hat
        outside |= bool(np.any(chi < comp.lower) or np.any(chi > comp.upper))
    assert outside
    with pytest.raises(mobman.ScenarioError, match="projection"):
        DynamicCompensation(r, "adaptive", chi0, CompensationGains(projection="clip"), 0.01)


def test_dead_zone_stops_adaptation_within_it():
    r = ROBOTS["paper"]
    chi0 = r.perturbed_parameters(0.3, np.random.default_rng(2))
    comp = DynamicCompensation(r, "adaptive", chi0, CompensationGains(dead_zone=0.5,
                                                                      leakage=0.0), 0.01)
    q = r.neutral()
    v = np.zeros(r.nv)
    before = comp.chi_hat.copy()
    comp.compute(q, v, 0.1 * np.ones(r.nv))  # every error within the dead zone
    np.testing.assert_array_equal(np.clip(before, comp.lower, comp.upper), comp.chi_hat)
    comp.compute(q, v, 0.9 * np.ones(r.nv))  # beyond it: adapts
    assert np.any(comp.chi_hat != np.clip(before, comp.lower, comp.upper))


def test_holding_capacity_is_the_payload_the_servos_hold_within_the_limits():
    """At the capacity, the limiting joint's gravity reference moves by exactly its velocity
    limit (eq. 3's G = H^-1 Gbar, from Pinocchio through the robot's dynamics)."""
    r = ROBOTS["tiago"]
    cap, joint = r.holding_capacity(r.neutral())
    j = r.nv_p + r.arm_joint_names.index(joint)
    q, v = r.neutral(), np.zeros(r.nv)
    dG = r.with_payload(cap).dynamics(q, v).G - r.dynamics(q, v).G
    assert abs(dG[j]) == pytest.approx(r.velocity_limit[j], rel=1e-9)
    assert np.all(np.abs(dG[r.nv_p:]) <= r.velocity_limit[r.nv_p:] * (1 + 1e-9))
    assert r.holding_capacity(r.neutral(), share=0.5)[0] == pytest.approx(cap / 2)


# ---------------------------------------------------------------------------- supervisor
def _supervisor(**settings_):
    r = ROBOTS["paper"]
    n = 3
    lower = np.where(r.position_limited, r.lower, -np.inf)
    upper = np.where(r.position_limited, r.upper, np.inf)
    return r, EnvelopeSupervisor(
        EnvelopeSettings(**settings_), [r.velocity_limit] * n, [lower] * n, [upper] * n,
        [["u", "omega"] + r.arm_joint_names] * n, [["x", "y", "yaw"] + r.arm_joint_names] * n,
        [r.n_params] * n, ["A", "B", "C"], Formation(3, 1).angle_mask, [(r.nq_p, r.nv_p)] * n)


@pytest.mark.parametrize("quantity", ["velocity", "velocity_error", "joint_limit",
                                      "estimates_at_bound", "formation_error", "non_finite"])
def test_each_check_trips_naming_robot_joint_and_quantity(quantity):
    r, sup = _supervisor()
    dt = 0.01
    q = [r.neutral() for _ in range(3)]
    v = [np.zeros(r.nv) for _ in range(3)]
    vt = [np.zeros(r.nv) for _ in range(3)]
    at_bound, bad, e = [0, 0, 0], [False] * 3, np.zeros(9)
    sup.check(0.0, dt, q, v, vt, at_bound, bad, e)
    assert sup.state.status == "ok"
    if quantity == "velocity":
        v[1][3] = 3.0 * r.velocity_limit[3]
    elif quantity == "velocity_error":
        vt[1][3] = 0.9 * r.velocity_limit[3]  # an achievable command ...
        v[1][3] = -0.3 * r.velocity_limit[3]  # ... the servo does not follow
    elif quantity == "joint_limit":
        q[1][4] = r.upper[4] + 0.2
    elif quantity == "estimates_at_bound":
        at_bound[1] = r.n_params
    elif quantity == "formation_error":
        e[3] = 1.5  # p grew 1.5 m beyond its start
    else:
        bad[1] = True
    t = 0.0
    while sup.state.status == "ok" and t < 10.0:
        t += dt
        sup.check(t, dt, q, v, vt, at_bound, bad, e)
    s = sup.state
    assert s.status == "stopping" and s.quantity == quantity, s
    if quantity != "non_finite":
        assert "envelope." in s.reason.removeprefix("envelope:")  # the setting that decided it
    if quantity != "formation_error":
        assert s.robot == 1 and s.reason.startswith("envelope: B")
    if quantity in ("velocity", "velocity_error", "joint_limit"):
        assert s.joint == r.arm_joint_names[1] and s.joint in s.reason
    # the stop: ramps within the limits, then at rest -> stopped
    vs = [np.array(x) for x in v]
    for _ in range(400):
        cmds = sup.stop_commands(dt, q, vs)
        for c in cmds:
            assert np.all(np.abs(c) <= r.velocity_limit + 1e-12)
        vs = [0.5 * x for x in vs]
        sup.update_rest(t, dt, vs)
        t += dt
        if sup.state.status == "stopped":
            break
    assert sup.state.status == "stopped" and "at rest" in sup.state.reason
    sup.reset()
    assert sup.state.status == "ok" and not sup.tripped


def test_a_start_far_from_the_formation_is_not_a_formation_error():
    """The formation error counts from its value at the first step."""
    r, sup = _supervisor()
    q = [r.neutral() for _ in range(3)]
    z = [np.zeros(r.nv) for _ in range(3)]
    e0 = np.full(9, 2.5)
    for k in range(200):
        sup.check(0.01 * k, 0.01, q, z, z, [0] * 3, [False] * 3, e0 * (1 - k / 400))
    assert sup.state.status == "ok"


def test_envelope_settings_are_checked_by_name():
    for field, value in (("velocity_ratio", 0.5), ("hold_s", -1.0), ("rest_ratio", 1.5),
                         ("at_bound_fraction", 2.0), ("error_m", math.nan), ("stop_time_s", 0)):
        with pytest.raises(mobman.ScenarioError, match=f"envelope.{field}"):
            EnvelopeSettings(**{field: value})


# ---------------------------------------------------------------------------- noise dead zone
def _compensation(name: str, noise_dead_zone: float = 2.0) -> DynamicCompensation:
    r = ROBOTS[name]
    gains = CompensationGains(noise_dead_zone=noise_dead_zone, leakage=0.0)
    return DynamicCompensation(r, "adaptive", r.parameters(), gains, dt=0.01)


@pytest.mark.parametrize("sigma", [0.003, 0.02, 0.08])
def test_the_noise_estimate_is_the_white_noise_standard_deviation(sigma):
    """Velocity measurements with white noise of a known standard deviation: after 20 time
    constants the online estimate of every input is within 15 % of it, and the dead zone in
    use is 2 (estimate - floor)."""
    comp = _compensation("panda-omni")
    r = comp.robot
    q, v_c = r.neutral(), np.zeros(r.nv)
    rng = np.random.default_rng(3)
    for _ in range(4000):
        comp.compute(q, sigma * rng.standard_normal(r.nv), v_c)
    assert np.all(np.abs(comp.velocity_noise / sigma - 1) < 0.15), comp.velocity_noise
    floor = NOISE_FLOOR * np.asarray(r.velocity_limit)
    np.testing.assert_allclose(comp.dead_zone, 2 * (comp.velocity_noise - floor), rtol=1e-12)


@pytest.mark.parametrize("name", BUNDLED)
def test_smooth_motion_sizes_no_dead_zone(name):
    """Noise-free, smooth velocities (a 0.5 Hz sine at a third of the limits, with a step in
    the command): the estimate stays below the floor and the dead zone is exactly zero, so
    eq. 25 runs as printed (projected)."""
    comp = _compensation(name)
    r = comp.robot
    q = r.neutral()
    lim = 0.3 * np.minimum(np.asarray(r.velocity_limit), 1.0)
    for k in range(1000):
        t = 0.01 * k
        v = lim * math.sin(math.pi * t)
        v_c = v + (0.05 * lim if k > 300 else 0.0)
        comp.compute(q, v, v_c)
        assert np.all(comp.dead_zone == 0.0)
    assert np.all(comp.velocity_noise < NOISE_FLOOR * np.asarray(r.velocity_limit))


def test_the_noise_dead_zone_removes_the_noise_driven_drift():
    """A robot at rest whose velocity measurements carry 0.02 rad/s of white noise: eq. 25's
    products of noisy terms have a mean that integrates (the estimates, scaled by their
    physical size, walk to the box's bounds in 40 s); with the noise-sized dead zone the
    mean drift is at least 5 times smaller and no estimate reaches a bound."""
    drift = {}
    for k in (0.0, 2.0):
        comp = _compensation("panda-omni", noise_dead_zone=k)
        r = comp.robot
        q, v_c = r.neutral(), np.zeros(r.nv)
        rng = np.random.default_rng(1)
        for _ in range(4000):
            comp.compute(q, 0.02 * rng.standard_normal(r.nv), v_c)
        d = (comp.chi_hat - comp.chi_hat0) / comp.parameter_set.scale
        drift[k] = (float(np.mean(d)), comp.at_bound)
    assert drift[0.0][1] > 0
    assert drift[2.0][1] == 0
    assert abs(drift[2.0][0]) * 5 < abs(drift[0.0][0]), drift


def test_a_carlike_platform_steers_back_under_its_arm():
    """The end-effector 0.2 m left of where the arm's desired posture puts it in the platform's
    frame, driving forward along the heading: the steering target turns left (toward it) by
    atan(L k_heading atan(k_lateral 0.2 / s) / s); right of it, right; without the measured
    end-effector position, straight."""
    r = ROBOTS["kinova-carlike"]
    sec = SecondaryObjectives(r, r.neutral()[r.nq_p:])
    q = r.neutral()
    q[2] = 0.3
    h = r.ee_position(q)
    left = np.array([-math.sin(q[2]), math.cos(q[2]), 0.0])
    speed = 0.25
    vel = speed * np.array([math.cos(q[2]), math.sin(q[2])])
    L = r.platform.wheelbase
    expected = math.atan(L * sec.k_heading * math.atan(sec.k_lateral * 0.2 / speed) / speed)
    expected = min(expected, 0.9 * r.platform.max_steer)
    assert sec._steer_target(q, vel, h + 0.2 * left) == pytest.approx(expected, rel=1e-9)
    assert sec._steer_target(q, vel, h - 0.2 * left) == pytest.approx(-expected, rel=1e-9)
    assert sec._steer_target(q, vel, h) == pytest.approx(0.0, abs=1e-9)
    assert sec._steer_target(q, vel, None) == 0.0


# ---------------------------------------------------------------------------- closed loop
def _soak_example():
    """examples/adaptation_soak.py as a module (its team builder and payload rule)."""
    spec = importlib.util.spec_from_file_location("adaptation_soak",
                                                  EXAMPLES / "adaptation_soak.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


SOAK = _soak_example()


@pytest.mark.parametrize("name", BUNDLED)
def test_every_bundled_robot_adapts_stably_with_noise_and_a_payload_step(name):
    """Twice the noise level of the fault tests, and half the payload the robots' servos can
    hold (at most 1 kg each) attached mid-run: the run completes, the estimates stay in the
    box, the step guard never acts, no measured velocity beyond 1.1x its limit, no command
    beyond its envelope, and the formation error after the transient stays below 5 cm / 5 cm
    rad."""
    each = SOAK.payload_per_robot([ROBOTS[name]])
    sc = SOAK.team_of_three(name, 36.0, (0.004, 0.02), 3 * each, 18.0)
    sim = build_simulation(sc)
    res = sim.run()
    assert res.completed, res.stop_reason
    s = summarize(sc, sim, res)
    assert s["faults"]["payload"]["attached"]
    for i, rc in enumerate(sim.robots):
        comp = rc.compensation
        assert comp.guarded_steps == 0
        chi = res.chi_hat[i]
        assert np.all(chi >= comp.lower - 1e-12) and np.all(chi <= comp.upper + 1e-12)
    assert max(s["safety"]["velocity_limit_ratio_max"].values()) <= 1.1
    assert max(s["safety"]["v_ref_envelope_ratio_max"].values()) <= 1.0 + 1e-9
    worst = max(s["formation_error"]["max_after_transient"].values())
    assert worst < 0.05, s["formation_error"]["max_after_transient"]
    assert s["envelope"]["status"] == "ok"


def test_a_controller_made_to_diverge_is_stopped_in_a_controlled_way(tmp_path, capsys):
    """Eq. 25 as printed (no projection), a huge rate and no step guard: the supervisor stops
    the team, the reason names the robot, the joint and the quantity, no command leaves its
    envelope, the state stays finite, and ``mobman run`` exits with 5."""
    out = tmp_path / "run"
    code = main(["run", str(EXAMPLES / "paper_experiment1.toml"), "--out", str(out),
                 "--set", "duration=10", "--set", "dynamics.adaptation_rate=1e4",
                 "--set", 'dynamics.projection="none"', "--set", "dynamics.step_gain=100",
                 "--no-plots", "--no-replay", "--quiet"])
    assert code == 5
    s = json.loads((out / "summary.json").read_text())
    env = s["envelope"]
    assert env["status"] == "stopped" and env["quantity"] in (
        "velocity", "velocity_error", "joint_limit", "non_finite", "formation_error")
    assert env["robot"] in ("R1", "R2", "R3")
    assert s["stop_reason"].startswith(f"envelope: {env['robot']}")
    assert not s["completed"] and not s["faults"]["non_finite"]
    assert max(s["safety"]["v_ref_envelope_ratio_max"].values()) <= 1.0 + 1e-9
    assert s["sim_time_s"] < 10.0
    ts = np.load(out / "timeseries.npz")
    for i in range(3):
        assert np.all(np.isfinite(ts[f"robot{i}_q"])) and np.all(np.isfinite(ts[f"robot{i}_v"]))


def test_team_controller_request_stop_in_a_users_loop():
    """A user's loop (mobman's plant stands in for the robots): ``request_stop`` brings every
    robot to rest within the stop time and the limits; ``reset`` resumes tracking."""
    sc = load_scenario(EXAMPLES / "paper_experiment1.toml", ["duration=6"])
    team = mobman.TeamController.from_scenario(sc)
    plants = [RobotPlant(m, q0) for m, q0 in zip(team.models, team.initial_configurations(),
                                                  strict=True)]
    dt = team.control_dt
    status = []
    for k in range(400):
        if k == 150:
            team.request_stop("operator button")
        cmd = team.step(k * dt, [p.q for p in plants], [p.v for p in plants])
        status.append(cmd.envelope.status)
        for p, m, v_ref in zip(plants, team.models, cmd.v_ref, strict=True):
            assert np.all(np.abs(v_ref - team.robots[plants.index(p)].compensation
                                 .envelope_center) <= m.velocity_limit * (1 + 1e-12))
            for _ in range(10):
                p.step(v_ref, dt / 10)
        if cmd.envelope.status == "stopped":
            break
    assert status[149] == "ok" and status[151] == "stopping" and status[-1] == "stopped"
    assert "operator button" in cmd.envelope.reason
    stop_steps = len(status) - 151
    assert stop_steps * dt <= 3.0 * team.envelope.settings.stop_time_s
    for p, m in zip(plants, team.models, strict=True):
        assert np.all(np.abs(p.v) <= 0.05 * m.velocity_limit)
    team.reset()
    assert team.envelope.state.status == "ok"
    assert all(rc.compensation.mode == "adaptive" for rc in team.robots)


def test_noise_free_runs_at_other_control_rates_size_no_dead_zone(tmp_path):
    """Experiment 1 at 50 Hz (larger second differences of the same motion per step), not the
    rate the floor was chosen at: the noise estimate stays below the floor, the dead zone in
    the summary is exactly zero for every robot."""
    code, s = run_experiment1(tmp_path, ["rates.control_hz=50", "duration=10",
                                         "analysis.transient_s=5"], "--allow-incomplete")
    assert code == 0
    for name, a in s["adaptation"].items():
        assert a["dead_zone"] == 0.0, (name, a)
        assert a["velocity_noise"] < 1e-3


@pytest.mark.parametrize("value", ["-1.0", "nan", '"two"', "1e9"])
def test_a_bad_noise_dead_zone_is_refused_naming_the_field(tmp_path, capsys, value):
    code = main(["run", str(EXAMPLES / "paper_experiment1.toml"), "--out", str(tmp_path),
                 "--quiet", "--set", f"dynamics.noise_dead_zone={value}"])
    assert code == 2
    assert "dynamics.noise_dead_zone" in capsys.readouterr().err
