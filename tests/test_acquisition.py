"""Formation acquisition: a team that starts far from its formation moves into it first.

Case written for the tests: experiment 2's four robots starting in the desired formation turned
by 150 degrees about its centroid (eq. 7 alone drives the platforms through each other, 0.6 m
deep, and the run ends blocked); the profile's rates against finite differences; experiment 1's
start (0.90 m, 0.72 rad off) left to eq. 7.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import EXAMPLES

import mobman
from mobman import cli
from mobman.control.acquisition import FormationAcquisition, move_duration_s
from mobman.control.formation import Formation, strip_handedness

EXP2 = str(EXAMPLES / "paper_experiment2.toml")


def _turned_start(angle: float) -> list[str]:
    """Experiment 2's platforms turned by ``angle`` about the desired centroid (1, 0)."""
    start = [(1.30, 0.10), (0.10, 0.70), (0.05, -0.55), (-1.15, 0.10)]
    c, s = math.cos(angle), math.sin(angle)
    out = []
    for i, (x, y) in enumerate(start):
        dx, dy = x - 1.0, y
        out += ["--set", f"robots.{i}.initial={{x={1.0 + c * dx - s * dy:.4f},"
                         f"y={s * dx + c * dy:.4f},yaw={angle:.4f}}}"]
    return out


def test_a_start_turned_by_150_degrees_is_acquired_then_tracked(tmp_path, capsys):
    out = tmp_path / "run"
    code = cli.main(["run", EXP2, "--out", str(out), "--quiet", "--no-plots", "--no-replay",
                     "--set", "duration=38", *_turned_start(math.radians(150))])
    s = json.loads((out / "summary.json").read_text())
    assert code == 0, capsys.readouterr()
    # the move: 150 degrees at 0.3 rad/s with the profile's peak rate, then settled
    move = move_duration_s(2.618 / 0.3)
    assert move <= s["acquisition_time_s"] < move + 3.0
    assert s["safety"]["collisions"] == [] and s["safety"]["min_clearance_m"]["robots"] > 0.2
    task = s["task"]
    assert task["completed"] and task["max_error_after_transient"]["position_m"] < 0.05
    assert task["trajectory_time_s"] == pytest.approx(38.0 - s["acquisition_time_s"], abs=0.02)


def test_experiment1_s_start_is_left_to_the_formation_controller():
    team = mobman.TeamController.from_scenario(EXAMPLES / "paper_experiment1.toml")
    q = team.initial_configurations()
    cmd = team.step(0.0, q, [np.zeros(m.nv) for m in team.models])
    acq = team.acquisition
    assert acq.started and not acq.active and acq.acquisition_time_s == 0.0
    np.testing.assert_array_equal(cmd.r_d, team.plan.sample(0.0).r_d)


def _turned_configurations(team, a: float) -> list[np.ndarray]:
    """The team's start turned by ``a`` [rad] about the desired centroid (1, 0)."""
    qs = team.initial_configurations()
    c, s = math.cos(a), math.sin(a)
    for q in qs:
        dx, dy = q[0] - 1.0, q[1]
        q[0], q[1], q[2] = 1.0 + c * dx - s * dy, s * dx + c * dy, q[2] + a
    return qs


@pytest.mark.parametrize("scale", [1.0, 0.1])
def test_the_profile_keeps_its_rates_and_ends_at_the_plan_s_start(scale):
    """A long move (10 s at full speed) and a short one (1 s): the rates are the profile's
    derivative, none beyond its bound, the fastest at it."""
    names = ["x", "y", "psi", "p", "q", "beta"]
    angles = np.array([n in ("psi", "beta") for n in names])
    acq = FormationAcquisition(speed_m_s=0.2, rate_rad_s=0.25, position_threshold_m=0.1)
    r0 = np.array([0.0, 0.0, 3.0, 1.0, 1.2, 1.0])
    r1 = np.array([2.0, -1.0, -3.0, 1.5, 1.2, 1.1])  # psi: 0.28 rad the short way round
    r1[[0, 1, 3, 5]] = r0[[0, 1, 3, 5]] + scale * (r1[[0, 1, 3, 5]] - r0[[0, 1, 3, 5]])
    r1[2] = 3.0 + scale * 0.2832 - 2 * math.pi if scale == 1.0 else 3.0 + scale * 0.2832
    assert acq.begin(0.0, r0, r1, angles)
    assert acq.move_s == pytest.approx(move_duration_s(10.0 * scale), rel=1e-12)
    dt = 0.001
    rs, rates = [acq.sample(1.0, 0.0).r_d], []
    while acq._s < acq.move_s:
        smp = acq.sample(1.0, dt)
        rs.append(smp.r_d)
        rates.append(smp.r_d_dot)
    rs, rates = np.array(rs), np.array(rates)
    np.testing.assert_allclose(rs[-1][~angles], r1[~angles], atol=1e-12)
    assert math.cos(rs[-1][2] - r1[2]) == pytest.approx(1.0, abs=1e-12)
    fd = np.diff(np.unwrap(rs, axis=0), axis=0) / dt
    np.testing.assert_allclose(fd, rates, atol=2e-4)  # the rates are the profile's derivative
    assert np.max(np.abs(rates[:, ~angles])) <= 0.2 * (1 + 1e-6)
    assert np.max(np.abs(rates[:, 0])) == pytest.approx(0.2, rel=1e-3)  # at its bound
    assert np.max(np.abs(rates[:, angles])) <= 0.25 * (1 + 1e-6)
    assert np.max(np.abs(np.unwrap(rs[:, 2]) - 3.0)) < 0.3  # the short way round
    acq.update(acq.move_s, dt, np.zeros(6))
    assert not acq.active and acq.acquisition_time_s == acq.move_s


@pytest.mark.parametrize("item, field", [
    ("acquisition.speed_m_s=0", "acquisition.speed_m_s"),
    ("acquisition.settle_timeout_s=-1", "acquisition.settle_timeout_s"),
    ('acquisition.enabled="yes"', "acquisition.enabled"),
])
def test_bad_acquisition_settings_are_refused_naming_the_field(tmp_path, capsys, item, field):
    code = cli.main(["run", EXP2, "--out", str(tmp_path / "x"), "--quiet", "--set", item])
    assert code == 2 and field in capsys.readouterr().err


def test_a_turn_of_the_formation_is_as_slow_as_its_farthest_end_effector():
    """Turning the prism by psi moves each end-effector on a circle about the formation's
    reference point: the fastest covers its lever arm times the angle, which sets the move's
    duration when it is longer than the angle at rate_rad_s."""
    from mobman.control.acquisition import end_effector_path_m
    from mobman.control.formation import Formation

    F = Formation(4, (1, -1))
    r0 = np.array([1.0, 2.0, 0.3, 1.8, 1.2, 1.3, 0.5, 0.5, 0.5, 1.6, 1.1, 0.6])
    delta = np.zeros(12)
    delta[2] = 2.0
    x0 = F.inverse(r0).reshape(-1, 3)
    x1 = F.inverse(r0 + 1e-6 * delta).reshape(-1, 3)
    lever = np.linalg.norm(x1[:, :2] - x0[:, :2], axis=1) / 1e-6  # |dx_i/dp| (a rigid turn)
    path = end_effector_path_m(F.inverse, r0, delta, F.angle_mask)
    assert path == pytest.approx(lever.max(), rel=1e-4)
    acq = FormationAcquisition(speed_m_s=0.3, rate_rad_s=0.3)
    assert acq.begin(0.0, r0, r0 + delta, F.angle_mask, F.inverse)
    assert acq.move_s == pytest.approx(move_duration_s(max(2.0, lever.max()) / 0.3), rel=1e-4)
    assert lever.max() > 2.0  # the end-effectors, not the angle, set it here


def _sampled_needs(acq, F, reach):
    """Each robot's largest platform need along the move [m/s], by finite differences of the
    sampled profile (1000 steps): its end-effector's speed plus the formation's turn rate
    times its reach; and the largest turn rate [rad/s]."""
    dt = acq.move_s / 1000
    rs = [acq.sample(1.0, 0.0).r_d]
    while acq._s < acq.move_s:
        rs.append(acq.sample(1.0, dt).r_d)
    rs = np.array(rs)
    xs = np.array([F.inverse(r).reshape(-1, 3)[:, :2] for r in rs])
    ee = np.linalg.norm(np.diff(xs, axis=0), axis=2) / dt
    turn = np.abs(np.diff(np.unwrap(rs[:, 2]))) / dt
    return np.max(ee + reach[None, :] * turn[:, None], axis=0), float(turn.max())


def _long_chain_turn():
    """A chain of six robots (prisms 1.6 m apart) turned by 2.5 rad: its far vertices move
    about 4 m each per radian."""
    F = Formation(6, strip_handedness(6))
    P = np.array([[1.6 * k, 0.0 if k % 2 else 1.44, 0.6] for k in range(6)])
    r0 = F.forward(P)
    delta = np.zeros_like(r0)
    delta[2] = 2.5
    delta[:2] = (1.0, -0.5)
    return F, r0, delta


def test_the_move_keeps_every_platform_within_its_share_of_what_its_servo_holds():
    """Heterogeneous robots, each with its own steady servo speed: the move lasts long enough
    that no platform needs more than the share of its own, and the robot that sets the
    duration needs exactly that (a slow robot near the pivot can be it)."""
    F, r0, delta = _long_chain_turn()
    reach = np.array([0.4, 0.6, 0.3, 0.5, 0.45, 0.35])
    angles = F.angle_mask
    for tops in (np.full(6, 0.95), np.array([0.95, 0.9, 0.15, 0.95, 0.9, 0.95])):
        acq = FormationAcquisition(servo_speed_share=0.8)
        assert acq.begin(0.0, r0, r0 + delta, angles, F.inverse, tops, None, reach)
        need, _ = _sampled_needs(acq, F, reach)
        ratio = need / (0.8 * tops)
        assert ratio.max() <= 1.0 + 2e-3 and ratio.max() == pytest.approx(1.0, abs=5e-3)
        # longer than the entries' bounds alone, which would ask beyond the servos
        plain = FormationAcquisition(servo_speed_share=None)
        plain.begin(0.0, r0, r0 + delta, angles, F.inverse, tops, None, reach)
        assert plain.move_s == pytest.approx(move_duration_s(2.5 / 0.3), rel=1e-12)
        assert acq.move_s > plain.move_s
    # the slow robot sets the second move's duration
    assert int(np.argmax(ratio)) == 2


def test_the_formation_turns_no_faster_than_the_share_of_the_slowest_platform_s_turn():
    F, r0, delta = _long_chain_turn()
    rates = np.array([2.0, 2.0, 0.05, 2.0, 2.0, 2.0])  # one platform turns at 0.05 rad/s
    acq = FormationAcquisition(servo_speed_share=0.9)
    acq.begin(0.0, r0, r0 + delta, F.angle_mask, F.inverse, np.full(6, 10.0), rates)
    assert acq.move_s == pytest.approx(move_duration_s(2.5 / (0.9 * 0.05)), rel=1e-12)
    _, turn = _sampled_needs(acq, F, np.zeros(6))
    assert turn == pytest.approx(0.9 * 0.05, rel=2e-3)


def test_what_the_servos_hold_in_turning_follows_eq_3_at_steady_state():
    """H / (H + b) of the yaw input's limit (unicycle, omni); a car-like platform turns
    through its speed, at most that speed over its smallest turning radius."""
    from mobman.control.compensation.steady import steady_platform_rate, steady_platform_speed

    for name, k in (("paper", 1), ("panda-omni", 2)):
        m = mobman.load_robot(name)
        lim, s = m.velocity_limit, m.servo
        assert steady_platform_rate(m, "all") == pytest.approx(lim[k] * s.H[k] / s.P[k],
                                                               rel=1e-12)
        assert steady_platform_rate(m, "none") == lim[k]
    car = mobman.load_robot("kinova-carlike")
    assert steady_platform_rate(car, "platform") == pytest.approx(
        steady_platform_speed(car, "platform") / car.platform.min_turning_radius_m, rel=1e-12)


def test_in_a_user_loop_the_move_starts_where_the_team_is_within_what_each_servo_holds():
    """TeamController.step on its own (no simulation): the first desired formation is the
    actual one, turned toward the plan's start along psi's shorter way round. On by default,
    with the scenario's share (here small enough to bind), the move lasts long enough that no
    platform would follow it beyond that share of what its own servo holds, longer than
    rate_rad_s alone would make it."""
    from mobman.control.acquisition import (
        SERVO_SPEED_SHARE,
        platform_speed_needs,
        platform_turn_needs,
    )
    from mobman.control.compensation.steady import steady_platform_rate, steady_platform_speed
    from mobman.experiments.scenario import load_scenario

    assert load_scenario(EXP2).config.acquisition.servo_speed_share == SERVO_SPEED_SHARE == 0.9
    team = mobman.TeamController.from_scenario(
        load_scenario(EXP2, ["acquisition.servo_speed_share=0.2"]))
    qs = _turned_configurations(team, math.radians(150))
    vs = [np.zeros(m.nv) for m in team.models]
    first = team.step(0.0, qs, vs)
    acq = team.acquisition
    assert acq.active and not acq.unfolding
    np.testing.assert_allclose(first.r_d, first.r, atol=1e-12)
    assert np.all(first.r_d_dot == 0.0)
    second = team.step(team.control_dt, qs, vs)
    turn = (team.plan.sample(0.0).r_d[2] - first.r[2] + math.pi) % (2 * math.pi) - math.pi
    assert math.copysign(1.0, second.r_d_dot[2]) == math.copysign(1.0, turn)
    F = team.formation.formation
    x = np.concatenate([m.ee_position(q) for m, q in zip(team.models, qs, strict=True)])
    r0 = F.forward(x)
    delta = team.plan.sample(0.0).r_d - r0
    delta[F.angle_mask] = np.angle(np.exp(1j * delta[F.angle_mask]))
    reach = np.array([math.hypot(x[3 * i] - q[0], x[3 * i + 1] - q[1])
                      for i, q in enumerate(qs)])
    tops = np.array([steady_platform_speed(m, "all") for m in team.models])
    need = platform_speed_needs(F.inverse, r0, delta, F.angle_mask, reach)
    # the unicycles' turns toward and along their end-effectors' paths, from their headings
    turn = platform_turn_needs(F.inverse, r0, delta, F.angle_mask, [q[2] for q in qs])
    rates = np.array([steady_platform_rate(m, "all") for m in team.models])
    assert all(m.platform.kind == "unicycle" for m in team.models)
    assert acq.move_s == pytest.approx(max(
        float(np.max(need / (0.2 * tops))), move_duration_s(abs(delta[2]) / (0.2 * rates.min())),
        move_duration_s(float(np.max(turn / (0.2 * rates))))), rel=1e-12)
    assert acq.move_s > move_duration_s(abs(delta[2]) / 0.3)


def test_a_servo_speed_share_outside_0_to_1_is_refused(tmp_path, capsys):
    for bad in (0.0, 1.5, math.nan):
        with pytest.raises(mobman.MobmanError, match="servo_speed_share"):
            FormationAcquisition(servo_speed_share=bad)
    code = cli.main(["run", EXP2, "--out", str(tmp_path / "x"), "--quiet", "--set",
                     'acquisition.servo_speed_share="all"'])
    assert code == 2 and "acquisition.servo_speed_share" in capsys.readouterr().err


def test_a_platform_that_cannot_move_sideways_turns_toward_its_path_and_along_it():
    """The heading turns to the end-effector's path (or backward along it) and follows its
    turns: nothing for a straight path along the heading or against it, a quarter turn across
    it; a rigid turn of the formation by psi turns every path by psi. A platform that turns
    slowly makes the move last until that turn takes no more than the share of its rate."""
    from mobman.control.acquisition import platform_turn_needs

    F, r0, _ = _long_chain_turn()
    angles = F.angle_mask
    shift = np.zeros_like(r0)
    shift[:2] = (3.0, 0.0)  # every end-effector straight along +x
    for heading, want in ((0.0, 0.0), (math.pi, 0.0), (math.pi / 2, math.pi / 2),
                          (-0.3, 0.3)):
        turn = platform_turn_needs(F.inverse, r0, shift, angles, np.full(6, heading))
        np.testing.assert_allclose(turn, want, atol=1e-9)
    spin = np.zeros_like(r0)
    spin[2] = 1.2
    x0 = F.inverse(r0).reshape(-1, 3)[:, :2]
    c = F.inverse(r0 + 1e-6 * spin).reshape(-1, 3)[:, :2] - x0  # each path's first direction
    along = np.arctan2(c[:, 1], c[:, 0])
    turn = platform_turn_needs(F.inverse, r0, spin, angles, along)
    np.testing.assert_allclose(turn, 1.2, rtol=2e-2)
    rates = np.full(6, 2.0)
    rates[4] = 0.1  # one unicycle turns slowly
    sideways = np.array([True] * 5 + [False])  # the last one is omni: its heading is free
    acq = FormationAcquisition(servo_speed_share=0.9, rate_rad_s=10.0, speed_m_s=10.0)
    acq.begin(0.0, r0, r0 + spin, angles, F.inverse, np.full(6, 100.0), rates, None,
              along + math.pi / 2, sideways)  # every heading across its path at first
    turn = platform_turn_needs(F.inverse, r0, spin, angles, along + math.pi / 2)
    assert acq.move_s == pytest.approx(move_duration_s(turn[4] / 0.09), rel=1e-12)
    assert turn[4] > 1.2 + 1.5  # the quarter turn toward the path, then the path's turn
