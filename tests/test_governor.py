"""The safety governor (mobman.control.governor) and the team-mates as obstacles
(mobman.control.avoidance.teammates, PlatformAvoidance.observe), each layer on its own."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mobman
from mobman.control.avoidance import ObstacleAvoidance, PlatformAvoidance
from mobman.control.avoidance.scan import as_scan
from mobman.control.avoidance.teammates import Teammate, nearest_teammates
from mobman.control.governor import STALLED_SIGMA, SafetyGovernor
from mobman.errors import ScenarioError


# ------------------------------------------------------------------ governor
def test_sigma_is_one_above_slow_linear_between_and_zero_below_stop():
    for c, expected in ((1.0, 1.0), (0.08, 1.0), (0.055, 0.5), (0.03, 0.0), (-0.2, 0.0),
                        (math.inf, 1.0)):
        g = SafetyGovernor(slow_distance=0.08, stop_distance=0.03)
        s = g.update(0.0, 0.01, np.array([5.0, c, 7.0]))
        assert s.sigma == pytest.approx(expected, abs=1e-12), c
        assert s.clearance == min(c, 5.0) and s.robot == (1 if c < 5.0 else 0)
    s = SafetyGovernor().update(0.0, 0.01, np.array([math.inf, math.inf, math.inf]))
    assert s.sigma == 1.0 and s.clearance == math.inf and s.robot == -1


def test_tau_integrates_sigma_and_the_rise_is_rate_limited():
    g = SafetyGovernor(slow_distance=0.1, stop_distance=0.0, resume_rate=0.5)
    dt = 0.01
    first = g.update(2.0, dt, np.array([1.0]))
    assert first.tau == 2.0 and first.sigma == 1.0  # tau starts at the first step's time
    taus, sigmas = [], []
    for k in range(1, 401):
        c = -1.0 if k <= 100 else 1.0  # blocked for 1 s, then clear
        s = g.update(2.0 + k * dt, dt, np.array([c]))
        taus.append(s.tau)
        sigmas.append(s.sigma)
    # the fall is immediate, the rise takes 1 / resume_rate = 2 s
    assert sigmas[0] == 0.0 and sigmas[99] == 0.0
    np.testing.assert_allclose(np.diff(sigmas[100:300]), 0.5 * dt, atol=1e-12)
    assert sigmas[299] == pytest.approx(1.0) and sigmas[-1] == 1.0
    # tau advanced by the integral of sigma: 0.01 (first step) + 0 + 1 s ramp (mean 1/2 of 2 s)
    expected = 2.0 + dt + sum(sigmas[:-1]) * dt
    assert taus[-1] == pytest.approx(expected, abs=1e-9)
    assert g.stopped_time_s == pytest.approx(1.0) and g.slowed_time_s == pytest.approx(2.0 - dt)


def test_a_creeping_team_counts_as_stopped():
    g = SafetyGovernor(slow_distance=0.08, stop_distance=0.03, blocked_timeout=1.0)
    states = [g.update(k * 0.1, 0.1, np.array([0.034])) for k in range(12)]  # sigma = 0.08
    assert all(0.0 < s.sigma < STALLED_SIGMA for s in states)
    assert states[-1].blocked and g.stopped_time_s == 0.0  # creeping, never at 0


def test_blocked_after_the_timeout_and_the_count_restarts_when_moving():
    g = SafetyGovernor(blocked_timeout=0.5)
    states = [g.update(k * 0.1, 0.1, np.array([0.0, 1.0])) for k in range(8)]
    assert [s.blocked for s in states] == [False] * 5 + [True] * 3
    assert states[-1].robot == 0 and states[-1].stopped_s == pytest.approx(0.8)
    # clear again: sigma rises at resume_rate (0.05 a step); below STALLED_SIGMA it still counts
    s = g.update(0.8, 0.1, np.array([1.0, 1.0]))
    assert s.blocked and s.sigma == pytest.approx(0.05)
    s = g.update(0.9, 0.1, np.array([1.0, 1.0]))
    assert not s.blocked and s.stopped_s == 0.0 and s.sigma == pytest.approx(STALLED_SIGMA)
    assert g.stopped_time_s == pytest.approx(0.8) and g.slowed_time_s == pytest.approx(0.2)
    g.reset()
    assert g.sigma == 1.0 and g.tau is None and g.stopped_time_s == 0.0


@pytest.mark.parametrize("kw", [
    {"slow_distance": 0.03, "stop_distance": 0.03}, {"stop_distance": -0.1},
    {"slow_distance": math.nan}, {"resume_rate": 0.0}, {"blocked_timeout": -1.0},
    {"slow_distance": True},
])
def test_bad_governor_settings_are_refused_by_name(kw):
    with pytest.raises(ScenarioError, match=next(iter(kw)).split("_")[0]):
        SafetyGovernor(**kw)


# ------------------------------------------------------------------ team-mates
@settings(max_examples=60, deadline=None)
@given(st.integers(2, 8), st.integers(0, 2**31 - 1))
def test_nearest_teammates_equals_a_brute_force_search(n, seed):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-3, 3, (n, 2))
    yaw = rng.uniform(-4, 4, n)
    radii = rng.uniform(0.1, 0.5, n)
    index, gap, angle = np.empty(n, dtype=np.int64), np.empty(n), np.empty(n)
    nearest_teammates(xy, yaw, radii, index, gap, angle)
    for i in range(n):
        gaps = [np.linalg.norm(xy[j] - xy[i]) - radii[i] - radii[j] if j != i else np.inf
                for j in range(n)]
        j = int(np.argmin(gaps))
        assert index[i] == j and gap[i] == pytest.approx(gaps[j], abs=1e-12)
        # the bearing, in the platform frame, points at the team-mate's centre
        c, s = math.cos(yaw[i]), math.sin(yaw[i])
        rel = np.array([[c, s], [-s, c]]) @ (xy[j] - xy[i])
        assert angle[i] == pytest.approx(math.atan2(rel[1], rel[0]), abs=1e-12)
        assert -math.pi < angle[i] <= math.pi



@pytest.mark.parametrize("layout", ["random", "grid", "clustered"])
def test_nearest_teammates_skips_only_team_mates_that_cannot_be_nearer(layout):
    """The kernel passes over team-mates by their larger coordinate distance: its index and
    gap are bit for bit those of computing every distance in order (ties: the first)."""
    rng = np.random.default_rng(7)
    for n in (2, 3, 10, 100):
        if layout == "grid":  # equal radii on a grid: many exact ties
            k = math.ceil(math.sqrt(n))
            xy = np.array([(0.7 * (m % k), 0.7 * (m // k)) for m in range(n)], dtype=float)
            radii = np.full(n, 0.25)
        elif layout == "clustered":  # overlapping discs of very different sizes
            xy = rng.normal(0.0, 0.05, (n, 2))
            radii = rng.uniform(0.01, 1.0, n)
        else:
            xy = rng.uniform(-20, 20, (n, 2))
            radii = rng.uniform(0.1, 0.5, n)
        yaw = rng.uniform(-4, 4, n)
        index, gap, angle = np.empty(n, dtype=np.int64), np.empty(n), np.empty(n)
        nearest_teammates(xy, yaw, radii, index, gap, angle)
        for i in range(n):
            best, best_j = math.inf, -1
            for j in range(n):
                if j != i:
                    g = (math.hypot(xy[j, 0] - xy[i, 0], xy[j, 1] - xy[i, 1]) - radii[i]
                         - radii[j])
                    if g < best:
                        best, best_j = g, j
            assert (index[i], gap[i]) == (best_j, best)

def _paper_avoidance(gap=0.15):
    model = mobman.load_robot("paper")
    rep = ObstacleAvoidance(1.0, 6.0, 0.8, (0.1, 0.7, 1.0), 0.01)
    return model, PlatformAvoidance(model, rep, teammate_gap=gap)


def test_a_teammate_within_its_gap_repels_like_a_laser_return_without_a_laser():
    model, av = _paper_avoidance()
    q, v = model.neutral(), np.zeros(model.nv)
    ahead = Teammate(1, 0.05, 0.2)  # 5 cm gap, slightly to the left
    assert av.observe(None, ahead) == 0.05 and av.clearance_source == ("teammate", 1)
    lam, cons = av.update(None, q, v, 0.01)
    assert len(cons) == 1 and cons[0].distance == 0.05
    np.testing.assert_array_equal(cons[0].grad[:2], [-math.cos(0.2), 0.0])
    # the push of a laser return at d_o g / teammate_gap
    _, ref = _paper_avoidance()
    d = 0.8 * 0.05 / 0.15
    lam_ref, _ = ref.update(as_scan((np.array([d]), np.array([0.2]))), q, v, 0.01)
    np.testing.assert_allclose(lam, lam_ref, rtol=1e-15)
    assert lam[0] < 0.0 and lam[1] < 0.0  # brakes and turns right, away from it


def test_a_teammate_behind_pushes_forward_and_does_not_turn():
    model, av = _paper_avoidance()
    q, v = model.neutral(), np.zeros(model.nv)
    lam, _ = av.update(None, q, v, 0.01, Teammate(1, 0.05, 2.8))  # behind, to the left
    assert lam[0] > 0.0 and lam[1] == 0.0
    f_u, f_omega = av.repulsion.forces(0.8 * 0.05 / 0.15, 2.8, full_circle=True)
    assert f_u == pytest.approx(1.0 * (0.8 - 0.8 / 3) * (math.pi / 2 - 2.8)) and f_omega == 0.0
    assert av.repulsion.forces(0.1, 2.8) == (0.0, 0.0)  # the paper's laser: nothing behind


def test_a_teammate_beyond_its_gap_only_constrains_the_qp():
    model, av = _paper_avoidance()
    q, v = model.neutral(), np.zeros(model.nv)
    lam, cons = av.update(None, q, v, 0.01, Teammate(2, 0.3, 0.0))
    assert lam is None and len(cons) == 1 and cons[0].distance == 0.3
    _, off = _paper_avoidance(gap=0.0)
    lam, cons = off.update(None, q, v, 0.01, Teammate(2, 0.01, 0.0))
    assert lam is None and cons[0].distance == 0.01


def test_a_teammate_the_laser_sees_counts_once_one_it_cannot_adds_its_push():
    model, av = _paper_avoidance()
    q, v = model.neutral(), np.zeros(model.nv)
    r = model.footprint_radius
    angles = np.linspace(-math.pi / 2, math.pi / 2, 31)
    ranges = np.full(31, math.inf)
    ranges[10] = r + 0.02  # 2 cm from the footprint, to the right
    scan = as_scan((ranges, angles))
    _, ref = _paper_avoidance()
    lam_laser, _ = ref.update(scan, q, v, 0.01)
    # a team-mate ahead (within the beams): the laser's return is what acts
    assert av.observe(scan, Teammate(1, 0.1, 0.5)) == pytest.approx(0.02)
    assert av.clearance_source == "laser"
    lam, cons = av.update(None, q, v, 0.01)
    np.testing.assert_array_equal(lam, lam_laser)
    assert [c.distance for c in cons] == [pytest.approx(0.02), 0.1]
    # a team-mate behind (outside the beams): its push is added to the laser's
    av.reset()
    lam, _ = av.update(scan, q, v, 0.01, Teammate(1, 0.05, 3.0))
    _, alone = _paper_avoidance()
    lam_mate, _ = alone.update(None, q, v, 0.01, Teammate(1, 0.05, 3.0))
    np.testing.assert_allclose(lam, lam_laser + lam_mate, rtol=1e-12, atol=1e-15)


def test_bad_teammate_gap_is_refused():
    model = mobman.load_robot("paper")
    for bad in (-0.1, math.nan, "0.1", True):
        with pytest.raises(ScenarioError, match="teammate_gap"):
            PlatformAvoidance(model, None, teammate_gap=bad)


def test_a_held_team_names_what_holds_it_not_a_step_when_the_way_cleared():
    """Robot 1 at the stop distance holds the team; one step in which its clearance is large
    (the filter let go for a moment) and robot 0 is nearest does not make robot 0 the cause
    while sigma is still below STALLED_SIGMA; robot 1's hold by the filter is kept with it."""
    g = SafetyGovernor(slow_distance=0.08, stop_distance=0.03, resume_rate=0.5)
    for k in range(10):
        s = g.update(0.01 * k, 0.01, np.array([0.5, 0.03, 0.9]), held=(1,))
        assert s.robot == 1 and s.clearance == 0.03 and s.filter_held
    s = g.update(0.1, 0.01, np.array([0.5, 0.9, 0.9]))  # the way clears for one step
    assert 0.0 < s.sigma < STALLED_SIGMA
    assert (s.robot, s.clearance, s.filter_held) == (1, 0.03, True)
    s = g.update(0.11, 0.01, np.array([0.02, 0.9, 0.9]))  # robot 0 now asks for a stop
    assert (s.robot, s.clearance, s.filter_held) == (0, 0.02, False)
    while s.sigma < STALLED_SIGMA:  # resumed: this step's nearest again
        s = g.update(g.tau + 0.01, 0.01, np.array([0.5, 0.7, 0.9]))
    assert (s.robot, s.clearance, s.filter_held) == (0, 0.5, False)


def test_the_nearest_robot_is_numpy_argmin_first_smallest():
    """The governor's nearest robot and clearance are NumPy's ``argmin`` (its first smallest,
    a NaN first of all) on ties, infinities, signed zeros and NaN.
    """
    rng = np.random.default_rng(5)
    pool = [0.0, -0.0, 0.3, 0.3, 1.5, math.inf, -math.inf, math.nan]
    for _ in range(400):
        c = rng.choice(pool, size=int(rng.integers(3, 7)))
        state = SafetyGovernor(slow_distance=1.0, stop_distance=0.2).update(0.0, 0.01, c)
        k = int(np.argmin(c))
        want = float(c[k])
        assert (state.clearance == want or (math.isnan(want) and math.isnan(state.clearance)))
        assert state.robot == (k if want < math.inf else -1)
