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
                     "--set", "duration=40", *_turned_start(math.radians(150))])
    s = json.loads((out / "summary.json").read_text())
    assert code == 0, capsys.readouterr()
    # the move: 150 degrees at 0.3 rad/s with the profile's peak rate, then settled
    move = move_duration_s(2.618 / 0.3)
    assert move <= s["acquisition_time_s"] < move + 3.0
    assert s["safety"]["collisions"] == [] and s["safety"]["min_clearance_m"]["robots"] > 0.2
    task = s["task"]
    assert task["completed"] and task["max_error_after_transient"]["position_m"] < 0.05
    assert task["trajectory_time_s"] == pytest.approx(40.0 - s["acquisition_time_s"], abs=0.02)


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


def test_in_a_user_loop_the_move_starts_where_the_team_is():
    """TeamController.step on its own (no simulation): the first desired formation is the
    actual one, turned toward the plan's start along psi's shorter way round."""
    team = mobman.TeamController.from_scenario(EXP2)
    qs = _turned_configurations(team, math.radians(150))
    vs = [np.zeros(m.nv) for m in team.models]
    first = team.step(0.0, qs, vs)
    assert team.acquisition.active
    np.testing.assert_allclose(first.r_d, first.r, atol=1e-12)
    assert np.all(first.r_d_dot == 0.0)
    second = team.step(team.control_dt, qs, vs)
    psi_rate = second.r_d_dot[2]
    target = team.plan.sample(0.0).r_d[2]
    turn = (target - first.r[2] + math.pi) % (2 * math.pi) - math.pi
    assert math.copysign(1.0, psi_rate) == math.copysign(1.0, turn)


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
