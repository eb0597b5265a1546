"""The plant layer against independent references: Pinocchio on each robot, np.linalg.

- :func:`mobman.world.plant.team_model`: the team's ``crba`` is block diagonal with every robot's
own
  ``crba``, its ``rnea`` stacks theirs;
- :class:`mobman.world.plant.PlantBatch` over several team chunks and platform kinds equals
  :meth:`RobotPlant.step` one by one;
- the compiled Cholesky solve equals ``np.linalg.solve``;
- non-finite inputs do not produce a silent NaN state.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mobman.errors import RobotSpecError, SimulationError
from mobman.robots.catalog import load_robot
from mobman.world.plant import TEAM_SIZE, PlantBatch, RobotPlant, _cholesky_solve, team_model

#: robots with equal model.nq: (paper x3), two heterogeneous pairs of platform kinds
SAME_NQ_SETS = {
    "paper": ("paper", "paper", "paper"),
    "unicycle+omni (nq 9)": ("ur5-unicycle", "z1-omni", "ur5-unicycle"),
    "omni+carlike (nq 10)": ("panda-omni", "kinova-carlike", "panda-omni"),
}


@pytest.fixture(scope="module")
def robots():
    names = {n for names in SAME_NQ_SETS.values() for n in names}
    return {n: load_robot(n) for n in names}


def _random_q(robot, rng) -> np.ndarray:
    """A configuration inside the joint limits (platform pose anywhere)."""
    q = np.clip(rng.uniform(-2.0, 2.0, robot.nq), robot.lower, robot.upper)
    if robot.platform.kind == "carlike":
        q[3] = rng.uniform(-0.4, 0.4)
    return q


# ---------------------------------------------------------------------------- team_model
@pytest.mark.parametrize("key", SAME_NQ_SETS)
def test_team_crba_is_block_diagonal_of_robot_crba(robots, key) -> None:
    """crba(team) = blockdiag(crba(robot_j)); off-diagonal blocks exactly zero."""
    rs = [robots[n] for n in SAME_NQ_SETS[key]]
    models = [r.model for r in rs]
    team = team_model(models)
    nq = models[0].nq
    assert team.nq == team.nv == len(models) * nq
    data = team.createData()
    rng = np.random.default_rng(1)
    for _ in range(5):
        qs = [_random_q(r, rng) for r in rs]
        M = pin.crba(team, data, np.concatenate(qs)).copy()
        M = np.triu(M) + np.triu(M, 1).T  # only the upper triangle is documented
        for j, (m, q) in enumerate(zip(models, qs, strict=True)):
            Mj = pin.crba(m, m.createData(), q)
            Mj = np.triu(Mj) + np.triu(Mj, 1).T
            blk = slice(j * nq, (j + 1) * nq)
            np.testing.assert_allclose(M[blk, blk], Mj, rtol=0, atol=1e-14 * np.abs(Mj).max())
            off = np.ones(team.nv, dtype=bool)
            off[blk] = False
            assert not M[blk][:, off].any()
            assert not M[off][:, blk].any()


@pytest.mark.parametrize("key", SAME_NQ_SETS)
def test_team_rnea_stacks_robot_rnea(robots, key) -> None:
    """rnea(team, q, v, a) = [rnea(robot_j, q_j, v_j, a_j)]_j."""
    rs = [robots[n] for n in SAME_NQ_SETS[key]]
    models = [r.model for r in rs]
    team = team_model(models)
    data = team.createData()
    rng = np.random.default_rng(2)
    for _ in range(5):
        qs = [_random_q(r, rng) for r in rs]
        vs = [rng.uniform(-1.0, 1.0, m.nv) for m in models]
        As = [rng.uniform(-2.0, 2.0, m.nv) for m in models]
        tau = pin.rnea(team, data, np.concatenate(qs), np.concatenate(vs), np.concatenate(As))
        ref = np.concatenate([
            pin.rnea(m, m.createData(), q, v, a)
            for m, q, v, a in zip(models, qs, vs, As, strict=True)
        ])
        np.testing.assert_allclose(tau, ref, rtol=0, atol=1e-13 * np.abs(ref).max())


@pytest.mark.parametrize("key", SAME_NQ_SETS)
def test_team_joint_names_and_blocks(robots, key) -> None:
    """Robot j's joints are r<j>/<name> at the j-th block; the input models are untouched."""
    models = [robots[n].model for n in SAME_NQ_SETS[key]]
    before = [list(m.names) for m in models]
    team = team_model(models)
    nq = models[0].nq
    expected = {f"r{j}/{nm}" for j, m in enumerate(models) for nm in list(m.names)[1:]}
    assert set(list(team.names)[1:]) == expected
    assert team.njoints == 1 + sum(m.njoints - 1 for m in models)
    for j, m in enumerate(models):
        for i in range(1, m.njoints):
            jt = team.joints[team.getJointId(f"r{j}/{m.names[i]}")]
            assert jt.idx_q == j * nq + m.joints[i].idx_q
            assert jt.idx_v == j * nq + m.joints[i].idx_v
    assert [list(m.names) for m in models] == before


def test_team_of_one_is_the_model(robots) -> None:
    m = robots["paper"].model
    assert team_model([m]) is m


def test_team_with_different_gravity_raises(robots) -> None:
    m = robots["paper"].model
    moon = m.copy()
    moon.gravity = pin.Motion(np.array([0.0, 0.0, -1.62]), np.zeros(3))
    with pytest.raises(SimulationError, match="gravity"):
        team_model([m, m, moon])


# ---------------------------------------------------------------------------- PlantBatch
def test_plant_batch_many_chunks_matches_one_by_one(robots) -> None:
    """17 paper robots (chunks 8 + 8 + 1) mixed with other kinds, with a disturbance."""
    rng = np.random.default_rng(5)
    n_paper = 2 * TEAM_SIZE + 1
    names = ["paper"] * n_paper + ["panda-omni", "kinova-carlike", "panda-omni"]
    order = rng.permutation(len(names))
    rs = [robots[names[k]] for k in order]
    states = [(_random_q(r, rng), rng.uniform(-0.3, 0.3, r.nv)) for r in rs]
    v_refs = [rng.uniform(-0.5, 0.5, r.nv) for r in rs]
    phases = rng.uniform(0.0, 6.0, (len(rs), 10))

    def dist(i, t):
        if i % 3 == 0:
            return None
        return 0.05 * np.sin(4.0 * t + phases[i, : rs[i].nv])

    single = [RobotPlant(r, q, v) for r, (q, v) in zip(rs, states, strict=True)]
    batched = [RobotPlant(r, q, v) for r, (q, v) in zip(rs, states, strict=True)]
    batch = PlantBatch(batched)
    dt, sub, period = 1e-3, 10, 1e-2
    for k in range(3):
        t = k * period
        for _ in range(sub):
            for i, p in enumerate(single):
                p.step(v_refs[i], dt, dist(i, t))
            t += dt
        batch.step(v_refs, dt, sub, k * period, dist)
        for a, b in zip(single, batched, strict=True):
            np.testing.assert_allclose(b.q, a.q, rtol=0, atol=1e-12)
            np.testing.assert_allclose(b.v, a.v, rtol=0, atol=1e-12)
        if k == 0:  # the plants own their state: an external change is picked up, a new
            for a, b in zip(single[:4], batched[:4], strict=True):  # array ...
                a.q = a.q.copy()
                a.q[0] += 0.1
                b.q = a.q.copy()
        if k == 1:  # ... or a write into the arrays the last step handed out
            for a, b in zip(single[4:], batched[4:], strict=True):
                a.q[1] -= 0.05
                a.v[0] += 0.02
                b.q[1] -= 0.05
                b.v[0] += 0.02
    arrays = [p.q for p in batched] + [p.v for p in batched]
    stacked = [a for g in batch._groups for a in (g.QDA, g.UDV)]
    for a in arrays:  # the plants' arrays are not the batch's working arrays
        assert not any(np.shares_memory(a, s) for s in stacked)
    for i, a in enumerate(arrays):
        for b in arrays[i + 1 :]:
            assert not np.shares_memory(a, b)
    held = [p.q.copy() for p in batched], [p.v.copy() for p in batched]
    arrays_before = [p.q for p in batched], [p.v for p in batched]
    batch.step(v_refs, dt, sub, 3 * period, dist)  # what a caller held is left as it was
    for before, copies in zip(arrays_before, held, strict=True):
        for a, c in zip(before, copies, strict=True):
            np.testing.assert_array_equal(a, c)
    q_before = [p.q.copy() for p in batched[1:]]
    batched[0].q[:] = 123.0  # writing one plant's state leaves the others alone
    for p, q in zip(batched[1:], q_before, strict=True):
        np.testing.assert_array_equal(p.q, q)


# ---------------------------------------------------------------------------- Cholesky
@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 12), seed=st.integers(0, 2**32 - 1), log_cond=st.floats(0.0, 6.0))
def test_cholesky_solve_matches_numpy(n, seed, log_cond) -> None:
    rng = np.random.default_rng(seed)
    Qm, _ = np.linalg.qr(rng.standard_normal((n, n)))
    eig = np.logspace(0.0, log_cond, n) * rng.uniform(0.1, 10.0)
    A = (Qm * eig) @ Qm.T
    A = 0.5 * (A + A.T)
    b = rng.standard_normal(n)
    ref = np.linalg.solve(A, b)
    S = A.copy()
    work = np.zeros((n, 3))  # b as a strided column, the way _tick passes it
    work[:, 1] = b
    assert _cholesky_solve(S, work[:, 1])
    x = work[:, 1]
    cond = eig.max() / eig.min()
    assert np.linalg.norm(x - ref) <= 1e-14 * cond * n * np.linalg.norm(ref) + 1e-300
    np.testing.assert_allclose(np.tril(S), np.linalg.cholesky(A), rtol=0,
                               atol=1e-13 * np.sqrt(eig.max()) * n)


@pytest.mark.parametrize(
    "A",
    [
        np.diag([1.0, -1.0, 2.0]),
        np.array([[1.0, 2.0], [2.0, 1.0]]),  # eigenvalues 3, -1
        np.zeros((3, 3)),  # semidefinite
        np.array([[-4.0]]),
        np.array([[1.0, 0.0], [0.0, np.nan]]),
    ],
)
def test_cholesky_solve_rejects_non_positive_definite(A) -> None:
    assert _cholesky_solve(A.copy(), np.ones(A.shape[0])) is False


# ---------------------------------------------------------------------------- non-finite input
def _bad_v_ref(robot, value):
    v_ref = np.zeros(robot.nv)
    v_ref[0] = value
    return v_ref


def test_plant_rejects_non_finite_initial_configuration(robots) -> None:
    r = robots["paper"]
    q0 = r.neutral()
    q0[0] = np.nan
    with pytest.raises(RobotSpecError):
        RobotPlant(r, q0)


@pytest.mark.parametrize("substeps", [1, 5])
@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_plant_batch_non_finite_v_ref_raises_and_keeps_state(robots, value, substeps) -> None:
    """A non-finite servo reference is refused before any tick, naming the robot; no state
    is written back."""
    r = robots["paper"]
    p, other = RobotPlant(r, r.neutral()), RobotPlant(r, r.neutral())
    q0, v0 = p.q.copy(), p.v.copy()
    batch = PlantBatch([p, other])
    with pytest.raises(SimulationError, match="non-finite state or servo reference"):
        batch.step([_bad_v_ref(r, value), np.zeros(r.nv)], 1e-3, substeps)
    np.testing.assert_array_equal(p.q, q0)
    np.testing.assert_array_equal(p.v, v0)
    assert np.isfinite(other.q).all()


def test_plant_batch_non_finite_disturbance_raises(robots) -> None:
    r = robots["paper"]
    p = RobotPlant(r, r.neutral())
    q0 = p.q.copy()
    with pytest.raises(SimulationError, match="became non-finite"):
        PlantBatch([p]).step([np.zeros(r.nv)], 1e-3, 3, 0.0,
                             lambda i, t: np.full(r.nv, np.nan))
    np.testing.assert_array_equal(p.q, q0)


@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_robot_plant_non_finite_v_ref_or_disturbance_raises(robots, value) -> None:
    r = robots["paper"]
    p = RobotPlant(r, r.neutral())
    q0 = p.q.copy()
    with pytest.raises(SimulationError, match="non-finite servo reference"):
        p.step(_bad_v_ref(r, value), 1e-3)
    with pytest.raises(SimulationError, match="non-finite servo reference"):
        p.step(np.zeros(r.nv), 1e-3, _bad_v_ref(r, value))
    np.testing.assert_array_equal(p.q, q0)


def test_robot_plant_non_finite_v0_raises(robots) -> None:
    r = robots["paper"]
    v0 = np.zeros(r.nv)
    v0[0] = np.nan
    with pytest.raises(SimulationError, match="v0"):
        RobotPlant(r, r.neutral(), v0)
    with pytest.raises(SimulationError, match="v0"):
        RobotPlant(r, r.neutral(), np.zeros(r.nv + 1))


def test_plant_batch_takes_references_as_numpy_assigns_them(robots) -> None:
    """Servo references as lists, scalars or (1, nv) rows step the robots as the same values
    given as (nv,) arrays do; a wrong length is refused."""
    r = robots["paper"]
    rng = np.random.default_rng(9)
    states = [(_random_q(r, rng), rng.uniform(-0.3, 0.3, r.nv)) for _ in range(3)]
    given = [list(rng.uniform(-0.5, 0.5, r.nv)), 0.2, rng.uniform(-0.5, 0.5, (1, r.nv))]
    as_arrays = [np.full(r.nv, u) if np.ndim(u) == 0 else np.asarray(u, dtype=float).reshape(r.nv)
                 for u in given]
    odd = PlantBatch([RobotPlant(r, q, v) for q, v in states])
    plain = PlantBatch([RobotPlant(r, q, v) for q, v in states])
    for _ in range(2):
        odd.step(given, 1e-3, 3)
        plain.step(as_arrays, 1e-3, 3)
    for a, b in zip(odd.plants, plain.plants, strict=True):
        np.testing.assert_array_equal(a.q, b.q)
        np.testing.assert_array_equal(a.v, b.v)
    with pytest.raises(ValueError):
        odd.step([np.zeros(r.nv), np.zeros(r.nv + 1), np.zeros(r.nv)], 1e-3, 1)


def test_plant_batch_team_models_hold_at_most_team_size_robots(robots) -> None:
    """A large team is stepped on team models of at most TEAM_SIZE robots (a team model's
    Data grows faster than its size: one model of 100 robots takes gigabytes)."""
    r = robots["paper"]
    batch = PlantBatch([RobotPlant(r, r.neutral()) for _ in range(3 * TEAM_SIZE + 2)])
    (group,) = batch._groups
    models = [args[0] for args in group.crba_args + group.rnea_args]
    assert max(m.nq for m in models) <= TEAM_SIZE * r.nq
    assert sum(m.nq for m in models) == 2 * len(batch.plants) * r.nq
