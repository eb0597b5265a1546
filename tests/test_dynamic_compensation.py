"""Adaptive dynamic compensation, eq. 20-25, against the true model and in closed loop."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import mobman
from mobman.control.compensation import CompensationGains, DynamicCompensation
from mobman.robots.dynamics import gravity_regressor
from mobman.world.plant import RobotPlant

R = mobman.load_robot("paper")


def test_off_mode_passes_the_command_through_within_the_limits():
    comp = DynamicCompensation(R, "off", R.parameters(), CompensationGains(), 0.01,
                               saturate="all")
    v_c = 0.9 * R.velocity_limit * np.where(np.arange(R.nv) % 2, -1.0, 1.0)
    np.testing.assert_array_equal(comp.compute(R.neutral(), np.zeros(R.nv), v_c), v_c)
    assert comp.saturated_steps == 0
    big = np.arange(R.nv, dtype=float) - 2.0  # beyond the limits in both directions
    v_ref = comp.compute(R.neutral(), np.zeros(R.nv), big)
    np.testing.assert_array_equal(v_ref, np.clip(big, -R.velocity_limit, R.velocity_limit))
    assert comp.saturated_steps == 1
    raw = DynamicCompensation(R, "off", R.parameters(), CompensationGains(), 0.01,
                              saturate="none")
    np.testing.assert_array_equal(raw.compute(R.neutral(), np.zeros(R.nv), big), big)


@pytest.mark.parametrize("mode", ["fixed", "adaptive"])
def test_v_ref_is_clipped_to_the_envelope_round_the_gravity_reference_and_counted(mode):
    """The envelope is [G - limit, G + limit], G = H^-1 Gbar of eq. 3 (here from the true
    parameters, compared with Pinocchio's gravity through the robot's dynamics)."""
    comp = DynamicCompensation(R, mode, R.parameters(), CompensationGains(), 0.01,
                               saturate="all")
    raw = DynamicCompensation(R, mode, R.parameters(), CompensationGains(), 0.01,
                              saturate="none")
    q, v = R.neutral(), np.zeros(R.nv)
    q[3:] = [0.3, -0.5, 0.9]
    G = R.dynamics(q, v).G
    assert np.any(np.abs(G[R.nv_p:]) > 0.05)  # gravity matters for this pose
    lim = R.velocity_limit
    for sign in (1.0, -1.0):
        v_c = sign * 3.0 * lim  # far beyond: eq. 20 asks for more still
        unclipped = raw.compute(q, v, v_c)
        v_ref = comp.compute(q, v, v_c)
        if mode == "fixed" or sign > 0:  # adaptive: the second step's estimates moved
            np.testing.assert_allclose(comp.envelope_center, G, rtol=1e-9, atol=1e-12)
        c = comp.envelope_center
        assert np.all(np.abs(unclipped - c) > lim)
        np.testing.assert_allclose(v_ref, np.clip(unclipped, c - lim, c + lim), rtol=0,
                                   atol=1e-12)
        assert comp.envelope_ratio == pytest.approx(1.0)
    assert comp.saturated_steps == 2 and raw.saturated_steps == 0
    assert raw.max_envelope_ratio > 1.0
    platform = DynamicCompensation(R, mode, R.parameters(), CompensationGains(), 0.01,
                                   saturate="platform")
    v_c = 3.0 * lim
    raw.reset()  # both on their first step (v_c_dot = 0)
    unclipped = raw.compute(q, v, v_c)
    v_ref = platform.compute(q, v, v_c)  # the platform's inputs only
    np.testing.assert_array_equal(v_ref[R.nv_p:], unclipped[R.nv_p:])
    np.testing.assert_array_equal(v_ref[: R.nv_p], np.clip(unclipped[: R.nv_p],
                                  -R.velocity_limit[: R.nv_p], R.velocity_limit[: R.nv_p]))
    with pytest.raises(mobman.ScenarioError, match="saturate"):
        DynamicCompensation(R, mode, R.parameters(), CompensationGains(), 0.01, saturate=True)


def _random_configuration(robot, rng):
    q = robot.neutral()
    lo = np.where(robot.position_limited, robot.lower, -np.pi)
    hi = np.where(robot.position_limited, robot.upper, np.pi)
    q[:] = rng.uniform(lo, hi)
    q[:2] = rng.uniform(-5.0, 5.0, 2)  # the platform anywhere, heading anywhere
    return q


@pytest.mark.parametrize("name", ["paper", "tiago", "ur5-unicycle", "panda-omni",
                                  "kinova-carlike", "z1-omni"])
def test_envelope_center_is_the_gravity_reference_of_every_bundled_robot(name):
    """c = H^-1 Gbar(q) (eq. 3's G) at random configurations, from the arm's own gravity
    regressor (the arm alone, which every bundled platform allows), against Pinocchio's
    gravity through the robot's dynamics."""
    robot = mobman.load_robot(name)
    gr = gravity_regressor(robot)
    assert gr.model is not robot.model and gr.model.nq == robot.nq - robot.nq_p
    for center, G in _centers_and_gravity(robot, 7, 5):
        np.testing.assert_allclose(center[robot.nv_p:], G[robot.nv_p:], rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(center[: robot.nv_p], 0.0)


def _centers_and_gravity(robot, seed: int, count: int):
    """The envelope centre of a fixed-mode compensation and eq. 3's G (Pinocchio, through the
    robot's dynamics) at ``count`` random configurations."""
    comp = DynamicCompensation(robot, "fixed", robot.parameters(), CompensationGains(), 0.01)
    rng = np.random.default_rng(seed)
    for _ in range(count):
        q = _random_configuration(robot, rng)
        comp.compute(q, np.zeros(robot.nv), np.zeros(robot.nv))
        yield comp.envelope_center.copy(), robot.dynamics(q, np.zeros(robot.nv)).G


def test_envelope_center_with_gravity_off_the_yaw_axis_uses_the_whole_model():
    """Gravity tilted off the platform's yaw axis: the arm alone no longer gives the arm's
    gravity (the platform's heading changes it), which the check when built finds; the
    centre comes from the whole model's gravity regressor and is still eq. 3's G."""
    robot = mobman.load_robot("ur5-unicycle")
    robot.model.gravity = pin.Motion(np.array([2.0, -1.0, -9.5]), np.zeros(3))
    gr = gravity_regressor(robot)
    assert gr.model is robot.model and gr.row0 == robot.nq_p
    for center, G in _centers_and_gravity(robot, 8, 3):
        assert np.max(np.abs(G[robot.nv_p:])) > 0.01
        np.testing.assert_allclose(center[robot.nv_p:], G[robot.nv_p:], rtol=1e-9, atol=1e-12)


def test_no_windup_a_clipped_input_does_not_adapt():
    """Eq. 25 with conditional integration: the clipped inputs' terms H_i v~_i Phi_i are left
    out, the others and the leakage stay (checked against the formula in NumPy)."""
    chi0 = R.perturbed_parameters(0.3, np.random.default_rng(1))
    g = CompensationGains(vc_dot_filter=0)
    comp = DynamicCompensation(R, "adaptive", chi0, g, 0.01, saturate="all")
    q = R.neutral()
    q[2] = 0.3
    v = np.zeros(R.nv)
    v_c = 0.01 * R.velocity_limit
    v_c[0] = 5.0 * R.velocity_limit[0]  # input 0 saturates
    comp.compute(q, v, v_c)  # the same command twice: v_c_dot = 0 in the second step
    chi_before = comp.chi_hat.copy()
    v_ref = comp.compute(q, v, v_c)
    lim = R.velocity_limit
    c = comp.envelope_center
    assert abs(v_ref[0]) == lim[0] and np.all(np.abs(v_ref[1:] - c[1:]) < lim[1:]), v_ref / lim
    # the regressor of this step, from the model: Phi(q, v, v_c, sigma) (eq. 20)
    sigma = g.L_v * np.tanh(g.K_v * (v_c - v) / g.L_v)
    Phi = R.regressor(q, v, v_c, sigma)
    H, v_tilde = R.servo.H, v_c - v
    keep = np.abs(v_ref - c) < R.velocity_limit
    gain = 0.01 * np.sum(H * ((Phi**2) @ comp.gamma_inv))
    scale = min(1.0, g.step_gain / gain)
    chi_dot = comp.gamma_inv * (Phi[keep].T @ (H[keep] * v_tilde[keep])) * scale
    chi_dot -= g.leakage * chi_before
    expected = np.clip(chi_before + 0.01 * chi_dot, comp.lower, comp.upper)  # the projection
    np.testing.assert_allclose(comp.chi_hat, expected, rtol=1e-9, atol=1e-12)


def test_control_law_eq20_with_exact_parameters_is_the_model():
    """v_ref = Phi chi = M sigma + C(q, v) v_c + G (eq. 20) when chi_hat = chi."""
    comp = DynamicCompensation(R, "fixed", R.parameters(), CompensationGains(vc_dot_filter=0),
                               0.01, saturate="none")  # the law itself, unbounded
    rng = np.random.default_rng(0)
    q = R.neutral()
    q[2] = 0.4
    v = rng.normal(0, 0.2, R.nv)
    comp.compute(q, v, np.zeros(R.nv))  # first call: v_c_dot = 0
    v_c = rng.normal(0, 0.2, R.nv)
    v_ref = comp.compute(q, v, v_c)
    v_c_dot = v_c / 0.01
    g = comp.gains
    sigma = v_c_dot + g.L_v * np.tanh(g.K_v * (v_c - v) / g.L_v)
    d = R.dynamics(q, v)
    np.testing.assert_allclose(v_ref, d.M @ sigma + d.C @ v_c + d.G, rtol=1e-9, atol=1e-9)


def run_velocity_tracking(mode, chi_hat0, duration=8.0, plant=R, payload=0.0):
    """One robot tracking a persistently exciting v_c(t) with the plant of eq. 3."""
    true = plant.with_payload(payload) if payload else plant
    comp = DynamicCompensation(R, mode, chi_hat0, CompensationGains(), 0.01)
    p = RobotPlant(true, R.neutral())
    errs, chis = [], []
    for k in range(int(duration / 0.01)):
        t = k * 0.01
        v_c = np.array([0.3 * np.sin(0.5 * t), 0.4 * np.sin(0.7 * t), 0.3 * np.sin(0.9 * t),
                        0.3 * np.cos(0.6 * t), 0.4 * np.sin(1.1 * t)])
        v_ref = comp.compute(p.q, p.v, v_c)
        errs.append(np.linalg.norm(v_c - p.v))
        chis.append(comp.chi_hat.copy())
        for _ in range(10):
            p.step(v_ref, 1e-3)
    return np.array(errs), np.array(chis)


def test_exact_model_tracks_velocity_closely():
    errs, _ = run_velocity_tracking("fixed", R.parameters())
    errs_off, _ = run_velocity_tracking("off", R.parameters())
    tail = slice(len(errs) // 2, None)
    assert np.sqrt(np.mean(errs[tail] ** 2)) < 0.2 * np.sqrt(np.mean(errs_off[tail] ** 2))
    assert errs[tail].max() < 0.02


def test_adaptation_reduces_velocity_error_with_wrong_parameters_and_payload():
    """30% wrong estimates and an unmodelled 3 kg payload: adaptive beats fixed (paper §6.3)."""
    chi0 = R.perturbed_parameters(0.3, np.random.default_rng(3))
    e_fix, _ = run_velocity_tracking("fixed", chi0, duration=20, payload=3.0)
    e_ad, chis = run_velocity_tracking("adaptive", chi0, duration=20, payload=3.0)
    tail = slice(len(e_ad) // 2, None)
    rms_fix = np.sqrt(np.mean(e_fix[tail] ** 2))
    rms_ad = np.sqrt(np.mean(e_ad[tail] ** 2))
    assert rms_ad < 0.5 * rms_fix
    assert np.all(np.isfinite(chis))


@pytest.mark.slow
def test_estimates_stay_bounded_under_sigma_modification_over_a_long_run():
    """Eq. 34: v~ and chi~ ultimately bounded. 120 s with persistent excitation (with
    ``pytest -m slow``; tests/test_bounded_adaptation.py bounds the estimates by the box in
    closed loop on every bundled robot)."""
    chi0 = R.perturbed_parameters(0.3, np.random.default_rng(5))
    errs, chis = run_velocity_tracking("adaptive", chi0, duration=120)
    norms = np.linalg.norm(chis, axis=1)
    third = len(norms) // 3
    assert norms.max() < 10 * np.linalg.norm(R.parameters())
    # no drift: the last third does not grow beyond the second third
    assert norms[2 * third:].max() <= 1.05 * norms[third:2 * third].max() + 1e-9
    assert errs[2 * third:].max() < 0.1


def test_bad_inputs_raise():
    with pytest.raises(mobman.ScenarioError, match=r"\[mode\] unknown mode"):
        DynamicCompensation(R, "turbo", R.parameters(), CompensationGains(), 0.01)
    with pytest.raises(mobman.ScenarioError, match="chi_hat0"):
        DynamicCompensation(R, "fixed", np.full(R.n_params, np.nan), CompensationGains(), 0.01)
    with pytest.raises(mobman.ScenarioError, match="K_v"):
        DynamicCompensation(R, "fixed", R.parameters(), CompensationGains(K_v=-1), 0.01)


def test_sampled_adaptation_stays_stable_on_light_joints():
    """TIAGo's wrist joints have small servo gains H: at the physical rates an Euler step of
    eq. 25 has a gain far above 1 on them; the sampled rates cap those parameters, so the loop
    stays bounded without the step guard."""
    tiago = mobman.load_robot("tiago")
    comp = DynamicCompensation(tiago, "adaptive", tiago.parameters(), CompensationGains(), 0.01)
    p = RobotPlant(tiago, tiago.neutral())
    w = np.linspace(0.3, 1.2, tiago.nv)
    amp = 0.2 * np.minimum(tiago.velocity_limit, 1.0)
    errs = []
    for k in range(300):
        v_c = amp * np.sin(w * k * 0.01)
        v_ref = comp.compute(p.q, p.v, v_c)
        for _ in range(10):
            p.step(v_ref, 1e-3)
        errs.append(np.linalg.norm(v_c - p.v))
    assert np.all(np.isfinite(errs)) and max(errs[100:]) < 0.1
    assert comp.guarded_steps == 0
    # the uncapped physical rates: the step's gain in this state would be far beyond the
    # stability limit of the Euler step (2); the sampled rates keep it within step_gain
    scale = comp.parameter_set.scale
    Phi = tiago.regressor(p.q, p.v, v_c, np.zeros(tiago.nv))
    H = tiago.servo.H
    uncapped = 0.01 * np.sum(H * ((Phi**2) @ (comp.gains.adaptation_rate * scale**2)))
    capped = 0.01 * np.sum(H * ((Phi**2) @ comp.gamma_inv))
    assert uncapped > 2.0 and capped <= comp.gains.step_gain, (uncapped, capped)
    assert np.linalg.norm(comp.chi_hat) < 2 * np.linalg.norm(tiago.parameters())
