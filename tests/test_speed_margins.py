"""The checks before a run use the speed the platforms can reach: the saturated servo's steady
speed with its friction, less the share the formation's rotation takes through the arm's reach.

Cases: experiment 1's robots on a circle of 3 m at 0.25 rad/s (its end-effectors need 97.7 % of
the platform speed limit) and at 0.235 rad/s (91.8 %): both passed the limit check and broke
down or missed their task; the first is refused now, the second warned about, with the numbers.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import EXAMPLES

import mobman
from mobman import cli
from mobman.experiments.build import build_simulation
from mobman.experiments.scenario import load_scenario
from mobman.experiments.validation import steady_platform_speed

EXP1 = str(EXAMPLES / "paper_experiment1.toml")


def _circle(w: float) -> list[str]:
    sets = ['trajectory.kind="circle"', "trajectory.center=[3.0, 3.0]", "trajectory.radius=3.0",
            f"trajectory.angular_speed={w}"]
    return [a for s in sets for a in ("--set", s)]


def test_the_servo_tops_out_below_the_limit_by_its_friction():
    paper = mobman.load_robot("paper")
    H, P = paper.servo.H[0], paper.servo.P[0]
    assert P > H  # viscous friction b = P - H
    limit = float(paper.velocity_limit[0])
    assert steady_platform_speed(paper, "platform") == pytest.approx(limit * H / P, rel=1e-12)
    assert steady_platform_speed(paper, "none") == limit
    omni = mobman.load_robot("panda-omni")
    lim, s = omni.velocity_limit, omni.servo
    assert steady_platform_speed(omni, "all") == pytest.approx(
        math.hypot(lim[0] * s.H[0] / s.P[0], lim[1] * s.H[1] / s.P[1]), rel=1e-12)


def test_a_circle_beyond_what_the_servo_holds_is_refused_with_the_numbers(tmp_path, capsys):
    code = cli.main(["run", EXP1, "--out", str(tmp_path / "x"), "--quiet", *_circle(0.25)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "[trajectory]" in err and "its velocity servo holds" in err
    assert "97.7 % of its limit" in err and "95.2 % of the 1.000 m/s limit" in err
    assert not (tmp_path / "x").exists()  # refused before anything is written


def test_a_circle_whose_turn_may_take_the_headroom_is_warned_about():
    """At 91.8 % of the limit the end-effectors are within what the servo holds, but turning
    with the formation may take the rest: accepted, with the numbers in a warning."""
    sc = load_scenario(EXP1, [s for s in _circle(0.235) if s != "--set"])
    warnings = build_simulation(sc).feasibility_warnings
    assert any("R3" in w and "arm's reach 0.439 m" in w and "107.2 %" in w for w in warnings), \
        warnings


def test_a_task_within_the_headroom_is_warned_about():
    """Experiment 1 hard may need 90.3 % of what R2's servo holds: accepted, with a warning."""
    sim = build_simulation(load_scenario(EXAMPLES / "paper_experiment1_hard.toml"))
    warnings = sim.feasibility_warnings
    assert len(warnings) == 1 and "R2" in warnings[0] and "90.3 %" in warnings[0]
    assert "less than 10 % left" in warnings[0]


@pytest.mark.parametrize("name", ["paper_experiment1", "paper_experiment2", "ten_robots"])
def test_the_examples_are_well_within_reach(name):
    sim = build_simulation(load_scenario(EXAMPLES / f"{name}.toml"))
    assert sim.feasibility_warnings == []


def test_the_circle_numbers_are_the_end_effector_speeds():
    """The 97.7 % and 91.8 % quoted above: the fastest end-effector's desired speed (eq. 5)
    over the platform limit."""
    from mobman.experiments import build

    for w, share in ((0.25, 0.977), (0.235, 0.918)):
        sc = load_scenario(EXP1, [s for s in _circle(w) if s != "--set"])
        plan = build.build_plan(sc)
        form = mobman.control.formation.Formation(3, 1)
        top = max(float(np.max(np.hypot(*form.inverse_velocity(
            plan.sample(t).r_d, plan.sample(t).r_d_dot).reshape(3, 3)[:, :2].T)))
            for t in np.linspace(0.0, 60.0, 1201))
        assert top == pytest.approx(share, abs=1e-3)


def _line(v: float, duration: float) -> list[str]:
    """Experiment 1's robots on a straight line at v [m/s] from the paper's start."""
    return ['trajectory.kind="line"', "trajectory.start=[3.56, 6.0]",
            f"trajectory.velocity=[{v}, 0.0]", "trajectory.heading_sign=1.0",
            f"duration={duration}"]


@pytest.mark.parametrize("v, duration, warned", [(0.85, 20.0, True), (0.85, 40.0, False)])
def test_a_start_error_closed_slower_than_the_transient_is_warned_about(v, duration, warned):
    """Experiment 1 starts 0.896 m from its formation; on a line at 0.85 m/s its servos have
    0.102 m/s left to close that: about 8.7 s, longer than a 20 s run's 5 s transient (that
    run ends 0.052 m off, exit 6), shorter than a 40 s run's 10 s (0.0004 m, exit 0)."""
    sim = build_simulation(load_scenario(EXP1, _line(v, duration)))
    mine = [w for w in sim.feasibility_warnings if w.startswith("analysis.transient_s")]
    assert bool(mine) == warned, mine
    if warned:
        assert "0.896 m from its desired formation" in mine[0]
        assert f"desired {v:.3f} m/s" in mine[0]


@pytest.mark.slow
@pytest.mark.parametrize("duration, code", [(20.0, 6), (40.0, 0)])
def test_the_warned_start_error_is_the_one_the_run_fails_by(tmp_path, duration, code):
    """The two 0.85 m/s runs above: the warned one exits incomplete, the other does its task."""
    argv = ["run", EXP1, "--out", str(tmp_path / "x"), "--quiet", "--no-plots", "--no-replay"]
    assert cli.main([*argv, *[a for s in _line(0.85, duration) for a in ("--set", s)]]) == code
