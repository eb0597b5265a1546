"""The team step's fused kinematic path (eq. 18's joint pull and eq. 13 in one kernel) gives
bit for bit what the two layers give called one after the other: SecondaryObjectives.compute,
then PseudoInverseController.compute (eq. 13)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mobman import TeamController
from mobman.control.kinematic import KinematicTask

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def team() -> TeamController:
    # every bundled robot, with the pseudo-inverse law
    return TeamController.from_scenario(ROOT / "examples" / "ten_robots.toml")


@pytest.mark.parametrize("sigma", [1.0, 0.37, 0.0])
@pytest.mark.parametrize("with_platform", [False, True])
def test_fused_pull_and_eq13_equal_the_layers_one_by_one(team, sigma, with_platform):
    rng = np.random.default_rng(7)
    fused_robots = 0
    for rc, q0 in zip(team.robots, team.initial_configurations(), strict=True):
        m, kin, sec = rc.model, rc.kinematic, rc.secondary
        if kin.name != "pinv" or not sec._joint_pull_only(q0):
            continue  # e.g. a car-like platform's steering pull: the per-layer path
        fused_robots += 1
        for _ in range(5):
            q = q0 + rng.normal(0.0, 0.2, m.nq)
            v = rng.normal(0.0, 0.1, m.nv)
            ks = m.kinematics(q)
            x_d = ks.h + rng.normal(0.0, 0.05, 3)
            x_d_dot = rng.normal(0.0, 0.2, 3)
            platform = rng.normal(0.0, 0.3, m.nv_p) if with_platform else None
            fused = kin._compute_with_pull(
                ks, q, sec.k_v, sec.theta_d,
                np.zeros(0) if platform is None else platform, sigma, sec._Lambda, x_d,
                x_d_dot, team.control_dt).copy()
            lam = sec.compute(q, platform, x_d_dot[:2], sigma, ks.h).copy()
            plain = kin.compute(ks, q, v, KinematicTask(x_d, x_d_dot, lam), team.control_dt)
            np.testing.assert_array_equal(fused, plain)
            assert np.all(np.isfinite(fused))
    assert fused_robots >= 5
