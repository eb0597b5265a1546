"""The team-level layers called alone: the safety governor (bit for bit against its reference
update, whichever way it finds the smallest clearance) and the avoidance's clearance from its
readings, of every numeric type a caller may hand them.
"""

import math

import numpy as np
import pytest

from mobman.control.avoidance.platform import PlatformAvoidance
from mobman.control.governor import SafetyGovernor
from mobman.robots.catalog import load_robot

R = load_robot("paper")


def test_the_governor_takes_the_first_smallest_clearance_and_nan_first():
    """The nearest robot is the first of equal clearances; a NaN clearance is the smallest
    (as NumPy's argmin) and counts as nothing seen; sigma rises at most at resume_rate.
    """
    g = SafetyGovernor(slow_distance=0.08, stop_distance=0.03)
    s = g.update(0.0, 0.01, np.array([0.5, 0.055, 0.055]))
    assert s.robot == 1 and s.clearance == 0.055
    assert s.sigma == pytest.approx((0.055 - 0.03) / 0.05, rel=1e-15)
    s = g.update(0.01, 0.01, np.array([0.5, math.nan, 0.01]))
    assert s.robot == -1 and math.isnan(s.clearance)
    assert s.sigma == pytest.approx(0.5 + 0.5 * 0.01, rel=1e-15)
    s = g.update(0.02, 0.01, np.full(3, math.inf))
    assert s.robot == -1 and s.sigma == pytest.approx(0.5 + 2 * 0.5 * 0.01, rel=1e-15)
    assert s.tau == pytest.approx(0.02 - 0.5 * 0.01 - 0.495 * 0.01, rel=1e-12)


def test_the_avoidance_clearance_is_the_nearer_of_laser_and_team_mate():
    av = PlatformAvoidance(R)
    assert av.observe(None, None) == math.inf and av.clearance_source is None
    assert av.observe(None, (2, 0.4, 0.1)) == 0.4
    assert av.clearance_source == ("teammate", 2)
    assert av._mate == (0.4, 0.1)
    assert av.observe(None, (np.int64(1), np.float64(0.2), np.float64(-0.3))) == 0.2
    assert av.clearance_source == ("teammate", 1)
    assert all(type(x) is float for x in av._mate)
    assert av.observe(None, None) == math.inf and av._mate is None


def _reference_update(g, state, t, dt, clearances, held):
    """The governor's update as the module doc states it, with NumPy's argmin and the
    builtins min and max, on a state dict."""
    k = int(clearances.argmin())
    c = float(clearances[k])
    if state["tau"] is not None:
        state["lost"] += (1.0 - state["sigma"]) * dt
    state["tau"] = float(t) - state["lost"]
    span = g.slow_distance - g.stop_distance
    target = min(max((c - g.stop_distance) / span, 0.0), 1.0) if c < math.inf else 1.0
    sigma = target if target <= state["sigma"] else min(target,
                                                       state["sigma"] + g.resume_rate * dt)
    state["stopped"] = state["stopped"] + dt if sigma < 0.1 else 0.0
    state["sigma"] = sigma
    robot = k if c < math.inf else -1
    if sigma >= 0.1:
        state["hold"] = None
    elif target < 0.1 or state["hold"] is None:
        state["hold"] = (robot, c, robot in held)
    if state["hold"] is not None:
        robot, c, by_filter = state["hold"]
    else:
        by_filter = robot in held
    return (sigma, state["tau"], c, robot, state["stopped"],
            state["stopped"] > g.blocked_timeout, by_filter)


@pytest.mark.parametrize("n", [3, 12])
def test_the_governor_follows_its_reference_over_random_clearances(n):
    """Over random clearances (ties, inf, NaN, zero of either sign, a few robots and many),
    every state is the reference's bit for bit, and of the same types."""
    rng = np.random.default_rng(n)
    g = SafetyGovernor(slow_distance=0.08, stop_distance=0.03, blocked_timeout=0.05)
    state = {"sigma": 1.0, "tau": None, "lost": 0.0, "stopped": 0.0, "hold": None}
    special = np.array([math.inf, math.nan, 0.0, -0.0, 0.03, 0.055, 0.08])
    for step in range(400):
        c = rng.uniform(-0.01, 0.12, n)
        pick = rng.random(n) < 0.3
        c[pick] = rng.choice(special, pick.sum())
        held = tuple(int(i) for i in np.flatnonzero(rng.random(n) < 0.2))
        got = g.update(0.01 * step, 0.01, c, held)
        want = _reference_update(g, state, 0.01 * step, 0.01, c, held)
        assert [type(x) for x in got] == [type(x) for x in want]
        bits = [np.array(x[:5], dtype=float).view(np.int64) for x in (got, want)]
        assert np.array_equal(bits[0], bits[1]), (step, c)
        assert got[5:] == want[5:]
