"""Regression: a shortened paper experiment 1 reproduces the recorded time series.

``tests/data/regression_exp1.npz`` was recorded before the performance work of issue 7 (and
re-recorded three times for intended changes: the discrete-time guard of the adaptation law;
the URDF mend of the paper robot, whose arm no longer intersects its platform (the platform box
is a low slab, the arm's column taller, the shoulder still at 0.35 m); the saturation of the
platforms' servo references to their velocity limits, with conditional integration of eq. 25;
eq. 25 projected onto physical parameters with rates from the parameters' physical scales and
every input's reference clipped to its gravity-centred envelope): 10 s
of ``examples/paper_experiment1.toml``, every 5th control sample. Any
optimisation of the control loop must leave the trajectory unchanged up to round-off.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import mobman
from mobman.experiments.runner import build_simulation
from mobman.experiments.scenario import load_scenario

DATA = Path(__file__).parent / "data" / "regression_exp1.npz"
EXAMPLE = Path(mobman.__file__).parent.parent / "examples" / "paper_experiment1.toml"
#: relative tolerance; reformulated small-matrix algebra (closed-form solves, fused products)
#: changes round-off only, which stays far below this over 10 s of closed loop.
RTOL = 1e-9


@pytest.fixture(scope="module")
def run():
    ref = np.load(DATA)
    duration = float(ref["duration"])
    sc = load_scenario(EXAMPLE, [f"duration={duration}", f"analysis.transient_s={duration / 4}"])
    res = build_simulation(sc).run()
    assert res.completed, res.stop_reason
    return ref, res, int(ref["subsample"])


def _check(name: str, ref: np.ndarray, new: np.ndarray) -> None:
    assert new.shape == ref.shape, name
    scale = np.maximum(np.abs(ref).max(axis=0), 1e-3)  # per-column scale, no 0/0
    err = np.abs(new - ref) / scale
    assert np.all(np.isfinite(new)), name
    assert err.max() <= RTOL, f"{name}: max relative deviation {err.max():.3e}"


def test_time_and_formation_error(run) -> None:
    ref, res, sub = run
    np.testing.assert_array_equal(res.t[::sub], ref["t"])
    _check("r_tilde", ref["r_tilde"], res.r_tilde[::sub])


def test_robot_states_and_commands(run) -> None:
    ref, res, sub = run
    n = len(res.q)
    assert all(f"q{i}" in ref for i in range(n))
    for i in range(n):
        _check(f"q{i}", ref[f"q{i}"], res.q[i][::sub])
        _check(f"v_ref{i}", ref[f"v_ref{i}"], res.v_ref[i][::sub])


# ---------------------------------------------------------------------------- exact rewrites
ROBOTS = ("paper", "panda-omni", "kinova-carlike")


@pytest.fixture(scope="module")
def robots():
    from mobman.robots.catalog import load_robot

    return {name: load_robot(name) for name in ROBOTS}


def _state(robot, rng):
    q = robot.neutral()
    q[:3] = rng.uniform(-2.0, 2.0, 3)
    if robot.platform.kind == "carlike":
        q[3] = rng.uniform(-0.4, 0.4)
    return q, rng.uniform(-0.3, 0.3, robot.nv)


@pytest.mark.parametrize("name", ROBOTS)
def test_crba_fills_the_whole_symmetric_matrix(robots, name) -> None:
    """Pinocchio's crba binding returns M_q with both triangles: no symmetrisation needed."""
    import pinocchio as pin

    r = robots[name]
    rng = np.random.default_rng(7)
    assert r._crba_full
    for _ in range(20):
        q = np.clip(rng.uniform(-2.0, 2.0, r.nq), r.lower, r.upper)
        M = pin.crba(r.model, r.data, q)
        np.testing.assert_array_equal(M, M.T)
        np.testing.assert_array_equal(r.joint_mass_matrix(q), np.triu(M) + np.triu(M, 1).T)


@pytest.mark.parametrize("name", ROBOTS)
def test_plant_batch_matches_one_by_one(robots, name) -> None:
    """PlantBatch = RobotPlant.step in a loop (with a disturbance and a model swap)."""
    from mobman.world.plant import PlantBatch, RobotPlant

    r = robots[name]
    rng = np.random.default_rng(3)
    states = [_state(r, rng) for _ in range(4)]
    v_refs = [rng.uniform(-0.5, 0.5, r.nv) for _ in states]
    v_refs[1][r.nv_p - 1] = 0.0  # a platform turning at exactly zero rate: series branch
    states[1][1][r.nv_p - 1] = 0.0
    phases = rng.uniform(0, 6, (len(states), r.nv))

    def dist(i, t):
        return None if i == 0 else 0.05 * np.sin(3.0 * t + phases[i])

    single = [RobotPlant(r, q, v) for q, v in states]
    batched = [RobotPlant(r, q, v) for q, v in states]
    batch = PlantBatch(batched)
    dt, sub = 1e-3, 10
    heavy = r.with_payload(0.5)
    for k in range(6):
        if k == 3:  # payload attached: the batch picks up the new model
            for p in single + batched[:2]:
                p.set_model(heavy)
            for p in single[2:]:
                p.set_model(r)
        t = 0.01 * k
        for _ in range(sub):
            for i, p in enumerate(single):
                p.step(v_refs[i], dt, dist(i, t))
            t += dt
        batch.step(v_refs, dt, sub, 0.01 * k, dist)
    for a, b in zip(single, batched, strict=True):
        np.testing.assert_allclose(b.q, a.q, rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.v, a.v, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", ROBOTS)
def test_fast_paths_match_reference_formulas(robots, name) -> None:
    """kinematics, regressor(out=), integrate against their textbook forms."""
    import pinocchio as pin

    r = robots[name]
    rng = np.random.default_rng(11)
    for _ in range(5):
        q, v = _state(r, rng)
        ks = r.kinematics(q)
        np.testing.assert_allclose(ks.h, r.ee_position(q), atol=1e-12)
        h_saved = ks.h.copy()
        r.kinematics(q + 0.1)  # h is not a view into Pinocchio's Data
        np.testing.assert_array_equal(ks.h, h_saved)
        Jq = pin.computeFrameJacobian(r.model, r.data, q, r.ee_frame_id,
                                      pin.LOCAL_WORLD_ALIGNED)[:3]
        np.testing.assert_allclose(ks.J, Jq @ r.transform(q), atol=1e-14)
        A = ks.J @ ks.J.T
        assert ks.w == pytest.approx(np.sqrt(max(np.linalg.det(A), 0.0)), rel=1e-9, abs=1e-12)
        v_c, sigma = rng.uniform(-0.5, 0.5, (2, r.nv))
        Phi = r.regressor(q, v, v_c, sigma)
        out = np.full_like(Phi, np.nan)
        np.testing.assert_array_equal(r.regressor(q, v, v_c, sigma, out=out), Phi)
        dyn = r.dynamics(q, v)
        np.testing.assert_allclose(
            Phi @ r.parameters(), dyn.M @ sigma + r.dynamics(q, v).C @ v_c + dyn.G,
            rtol=1e-9, atol=1e-9,
        )
        dt = 1e-3
        qn = r.integrate(q, v, dt)
        ref = np.concatenate([r.platform.integrate(q[: r.nq_p], v[: r.nv_p], dt),
                              q[r.nq_p :] + dt * v[r.nv_p :]])
        np.testing.assert_array_equal(qn, ref)
