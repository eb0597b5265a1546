"""Adaptive dynamic compensation, eq. 20-25, against the true model and in closed loop."""

from __future__ import annotations

import numpy as np
import pytest

import mobman
from mobman.control.compensation import CompensationGains, DynamicCompensation
from mobman.world.plant import RobotPlant

R = mobman.load_robot("paper")


def test_off_mode_passes_the_command_through():
    comp = DynamicCompensation(R, "off", R.parameters(), CompensationGains(), 0.01)
    v_c = np.arange(R.nv, dtype=float)
    np.testing.assert_array_equal(comp.compute(R.neutral(), np.zeros(R.nv), v_c), v_c)


def test_control_law_eq20_with_exact_parameters_is_the_model():
    """v_ref = Phi chi = M sigma + C(q, v) v_c + G (eq. 20) when chi_hat = chi."""
    comp = DynamicCompensation(R, "fixed", R.parameters(), CompensationGains(vc_dot_filter=0),
                               0.01)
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


def test_estimates_stay_bounded_under_sigma_modification_over_a_long_run():
    """Eq. 34: v~ and chi~ ultimately bounded. 120 s with persistent excitation."""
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
    """TIAGo's wrist joints have small servo gains H: an unguarded Euler step of eq. 25 blows
    up within a few control periods; the discrete-time guard keeps it bounded."""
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
    assert comp.guarded_steps > 0
    assert np.linalg.norm(comp.chi_hat) < 2 * np.linalg.norm(tiago.parameters())
