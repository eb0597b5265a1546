"""The team step's compensation over one team block: each robot's step buffer a span of it,
the layers' first kernels in one call; the layer alone, a heterogeneous team, a replaced or
patched layer give the same numbers as the layer-by-layer path.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from mobman.control.compensation import DynamicCompensation
from mobman.control.compensation.law import CompensationGains


def _arrays(obj, seen=None):
    """Every ndarray reachable from ``obj``'s attributes (tuples, partials, a workspace)."""
    seen = set() if seen is None else seen
    out = []

    def walk(x):
        if id(x) in seen:
            return
        seen.add(id(x))
        if isinstance(x, np.ndarray):
            out.append(x)
        elif isinstance(x, (tuple, list)):
            for y in x:
                walk(y)
        elif isinstance(x, functools.partial):
            walk(x.args)
        elif hasattr(x, "__dict__") and type(x).__module__.startswith("mobman"):
            for y in vars(x).values():
                walk(y)

    walk(obj)
    return out


@pytest.mark.parametrize("name", ["paper", "kinova-carlike", "tiago"])
def test_an_adopted_layer_alone_is_the_layer_bitwise(name) -> None:
    """A compensation whose buffer moved into a span of a bigger block computes the same bits
    alone, and none of its arrays still points into its old buffer.
    """
    from mobman.robots.catalog import load_robot

    robot = load_robot(name)
    chi = robot.parameters()
    make = functools.partial(DynamicCompensation, robot, "adaptive", chi, CompensationGains(),
                             0.01)
    a, b = make(), make()
    rng = np.random.default_rng(3)
    for _ in range(5):  # a state that is not the initial one
        q = robot.home + rng.normal(0.0, 0.05, robot.nq)
        args = (q, rng.normal(0.0, 0.2, robot.nv), rng.normal(0.0, 0.2, robot.nv))
        a.compute(*args)
        b.compute(*args)
    old = b._ws_buffer
    block = np.zeros(old.shape[0] + 17)
    b._adopt(block[9 : 9 + old.shape[0]])
    assert b._ws_buffer.base is block
    stale = [x for x in _arrays(b) if np.shares_memory(x, old)]
    assert not stale, [x.shape for x in stale]
    for _ in range(20):
        q = robot.home + rng.normal(0.0, 0.05, robot.nq)
        args = (q, rng.normal(0.0, 0.3, robot.nv), rng.normal(0.0, 0.3, robot.nv))
        assert np.array_equal(a.compute(*args), b.compute(*args))
        assert np.array_equal(a.chi_hat, b.chi_hat)
        assert np.array_equal(a.envelope_center, b.envelope_center)
    assert (a.guarded_steps, a.saturated_steps, a.at_bound, a.at_bound_steps,
            a.nonfinite_steps, a.max_drift) == \
        (b.guarded_steps, b.saturated_steps, b.at_bound, b.at_bound_steps,
         b.nonfinite_steps, b.max_drift)
    assert type(b.saturated_steps) is int and type(b.at_bound) is int
    b.saturated_steps += 2
    assert b.saturated_steps == a.saturated_steps + 2
    with pytest.raises(Exception, match="C-contiguous float64"):
        b._adopt(np.zeros(old.shape[0] + 1))


def _same_commands(xs, ys) -> None:
    for a, b in zip(xs, ys, strict=True):
        for u, w in zip(a.v_ref + a.v_c, b.v_ref + b.v_c, strict=True):
            assert np.array_equal(u, w)
        assert a.robots == b.robots
        for d, e in zip(a.robots, b.robots, strict=True):
            assert [type(f) for f in d] == [type(f) for f in e]


@pytest.fixture(scope="module")
def mixed():
    """The ten-robot team of robots of several sizes and platforms, and 16 recorded states."""
    from mobman.experiments.build import build_simulation
    from mobman.experiments.scenario import load_scenario

    sim = build_simulation(load_scenario("examples/ten_robots.toml", ["duration=0.15"]))
    res = sim.run()  # its team replays the run's states from a reset
    k = len(res.t)
    qs = [[res.q[i][j].copy() for i in range(len(res.q))] for j in range(k)]
    vs = [[res.v[i][j].copy() for i in range(len(res.v))] for j in range(k)]
    return sim.team, [float(x) for x in res.t], qs, vs


def _run(team, ts, qs, vs):
    team.reset()
    return [team.step(ts[k], qs[k], vs[k]) for k in range(len(ts))]


def test_a_mixed_team_on_the_block_is_the_layer_by_layer_step(mixed, monkeypatch) -> None:
    """Robots of different sizes share the team's block; the step gives the numbers of the
    layers called one by one (the compensation's method patched on its class, passing
    through), bit for bit; the stepping layer's counters and diagnostics are the same.
    """
    team, ts, qs, vs = mixed
    assert len({rc.compensation._ws_buffer.shape for rc in team.robots}) > 1
    assert all(rc.compensation._ws_buffer.base is team._comp_block for rc in team.robots)
    batched = _run(team, ts, qs, vs)
    calls = []
    original = DynamicCompensation.compute
    monkeypatch.setattr(DynamicCompensation, "compute",
                        lambda self, *a, **k: (calls.append(1), original(self, *a, **k))[1])
    layered = _run(team, ts, qs, vs)
    monkeypatch.undo()
    assert len(calls) == team.n * len(ts)
    _same_commands(batched, layered)


def test_a_replaced_compensation_is_taken_into_the_block(mixed) -> None:
    """A robot's compensation replaced after the team was built (the same layer built again,
    or a layer of the user's class) is stepped with the numbers of a team built with it.
    """
    team, ts, qs, vs = mixed
    reference = _run(team, ts, qs, vs)
    rc = team.robots[2]
    old = rc.compensation

    class Own(DynamicCompensation):
        """A user's class: called as a layer, never adopted."""

    for cls in (DynamicCompensation, Own):
        rc.compensation = cls(rc.model, old.mode, old.chi_hat0.copy(), old.gains, old.dt,
                              old.saturate)
        again = _run(team, ts, qs, vs)
        assert (team._comps[2] is rc.compensation)
        assert (rc.compensation._ws_buffer.base is team._comp_block) == (cls is not Own)
        _same_commands(reference, again)
    rc.compensation = old
    _same_commands(reference, _run(team, ts, qs, vs))


@pytest.mark.parametrize("name", ["paper", "panda-omni", "kinova-carlike"])
def test_the_kinematics_pass_on_a_row_is_kinematics_bitwise(name) -> None:
    """The team's kinematics pass on a row of its q block (and h a view of its x) gives the
    robot's own kinematics bit for bit.
    """
    from mobman.robots.catalog import load_robot

    robot = load_robot(name)
    rng = np.random.default_rng(5)
    Q, x = np.zeros((2, robot.nq + 2)), np.zeros(6)
    h, J = x[3:], np.empty((3, robot.nv))
    for _ in range(5):
        q = robot.neutral() + rng.uniform(-0.3, 0.3, robot.nq)
        Q[1, : robot.nq] = q
        ref = robot.kinematics(q)
        got = robot._kinematics_pass(Q[1, : robot.nq], h, J)
        assert got.h is h and got.J is J
        assert h.tobytes() == ref.h.tobytes() and J.tobytes() == ref.J.tobytes()
        assert got.w == ref.w


def test_two_teams_stepped_in_turn_share_no_state(mixed) -> None:
    """Two teams of the same scenario, stepped alternately on the same states, give the bits
    of one team stepped alone: each team's block is its own. A step's commands are fresh
    arrays that the next step leaves as they were.
    """
    from mobman.experiments.build import build_team
    from mobman.experiments.scenario import load_scenario

    team, ts, qs, vs = mixed
    reference = _run(team, ts, qs, vs)
    other = build_team(load_scenario("examples/ten_robots.toml", ["duration=0.15"]))
    assert other._comp_block is not team._comp_block
    team.reset()
    other.reset()
    mine, theirs, kept = [], [], []
    for k in range(len(ts)):
        mine.append(team.step(ts[k], qs[k], vs[k]))
        theirs.append(other.step(ts[k], qs[k], vs[k]))
        kept.append([v.copy() for v in mine[-1].v_ref])
    _same_commands(reference, mine)
    _same_commands(reference, theirs)
    for cmd, copies in zip(mine, kept, strict=True):
        assert all(np.array_equal(v, c) for v, c in zip(cmd.v_ref, copies, strict=True))
        assert len({id(v) for v in cmd.v_ref}) == team.n
