"""The checks before a run follow each platform's steady motion with its arm at its desired
configuration (``mobman.experiments.validation.check_platform_motion``).

Cases: experiment 1's robots spinning almost in place at 0.5 rad/s counter-clockwise (eq. 18's
pull, saturated at ``kinematic.L_D``, cannot hold the arms: they drift and the team ends
blocked), and three car-like robots on circles of 1.0-1.5 m (the rear axle of the inner one
must turn tighter than its 0.731 m turning radius: the platforms come within 0.07 m, the team
crawls or is blocked). Both were accepted; now refused with the numbers. Their neighbours (a
slower spin, the same spin clockwise, a wider circle) are accepted and run to exit 0.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import EXAMPLES

import mobman
from mobman import cli
from mobman.errors import ScenarioError
from mobman.experiments import validation
from mobman.experiments.build import build_simulation
from mobman.experiments.scenario import load_scenario
from mobman.experiments.validation import (
    arm_pull_ratio,
    end_effector_offset,
    steady_platforms,
)

EXP1 = str(EXAMPLES / "paper_experiment1.toml")

#: three car-like robots in an equilateral prism of 1.6 m sides (footprints 0.58 m)
CARS = """
name = "carlike_circle"
duration = 40.0
seed = 1
[[robots]]
model = "kinova-carlike"
label = "C1"
initial = { x = 0.0, y = 0.0, yaw = 0.0 }
[[robots]]
model = "kinova-carlike"
label = "C2"
initial = { x = -1.4, y = 0.8, yaw = 0.0 }
[[robots]]
model = "kinova-carlike"
label = "C3"
initial = { x = -1.4, y = -0.8, yaw = 0.0 }
[formation]
handedness = 1
[trajectory]
kind = "circle"
center = [0.0, 0.0]
radius = 1.5
angular_speed = 0.1
[shape]
p = 1.6
q = 1.6
beta = 1.0472
z1 = 0.84
z2 = 0.84
z3 = 0.84
[dynamics]
mode = "adaptive"
parameter_error = 0.3
"""


def _spin(w: float, duration: float = 40.0) -> list[str]:
    """Experiment 1's formation turning at w [rad/s] counter-clockwise on a 5 cm circle."""
    return ['trajectory.kind="circle"', "trajectory.center=[3.43, 5.87]",
            "trajectory.radius=0.05", f"trajectory.angular_speed={w}", f"duration={duration}"]


def _car_circle(radius: float) -> list[str]:
    """The car-like team's centroid on a circle of ``radius`` at 0.2 m/s."""
    return [f"trajectory.radius={radius}", f"trajectory.angular_speed={0.2 / radius}"]


@pytest.fixture
def cars(tmp_path):
    path = tmp_path / "cars.toml"
    path.write_text(CARS)
    return str(path)


def _refusal(path: str, sets: list[str]) -> str:
    with pytest.raises(ScenarioError) as info:
        build_simulation(load_scenario(path, sets))
    assert info.value.field == "trajectory"
    return str(info.value)


def _warnings(path: str, sets: list[str]) -> list[str]:
    return build_simulation(load_scenario(path, sets)).feasibility_warnings


#: the spin as first reported, from experiment 1's start (accepted, then blocked: exit 3)
HOSTILE_SPIN = ['trajectory.kind="circle"', "trajectory.center=[3.0, 5.5]",
                "trajectory.radius=0.05", "trajectory.angular_speed=0.5", "duration=30"]


def test_the_hostile_spin_is_refused_with_the_numbers():
    msg = _refusal(EXP1, HOSTILE_SPIN)
    assert "111.4 % of eq. 18's saturated pull (kinematic.L_D)" in msg and "R1" in msg


def test_a_user_may_run_the_refused_task_anyway_with_a_warning():
    """``task.infeasible = "warn"`` (``mobman run --allow-infeasible``): the refusal becomes a
    warning with the same numbers; the task outcome then says what the team did."""
    warned = _warnings(EXP1, [*HOSTILE_SPIN, 'task.infeasible="warn"'])
    assert any("111.4 % of eq. 18's saturated pull" in w and "run anyway" in w
               for w in warned), warned
    with pytest.raises(ScenarioError) as info:
        load_scenario(EXP1, [*HOSTILE_SPIN, 'task.infeasible="maybe"'])
    assert info.value.field == "task.infeasible" and "refuse, warn" in str(info.value)


@pytest.mark.slow
def test_the_hostile_spin_is_refused_before_the_run(tmp_path, capsys):
    """From the command line: exit 2, nothing written."""
    sets = HOSTILE_SPIN
    argv = ["run", EXP1, "--out", str(tmp_path / "x"), "--quiet"]
    code = cli.main([*argv, *[a for s in sets for a in ("--set", s)]])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "[trajectory]" in err and "111.4 % of eq. 18's saturated pull (kinematic.L_D)" in err
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("w, share, outcome", [
    (0.5, "111.4 %", "refused"), pytest.param(0.4, "89.1 %", "warned", marks=pytest.mark.slow),
    (0.35, "78.0 %", "warned"), (0.3, None, "accepted"),
])
def test_a_spinning_formation_needs_a_share_of_the_pull_that_grows_with_its_rate(w, share,
                                                                               outcome):
    if outcome == "refused":
        assert share in _refusal(EXP1, _spin(w))
        return
    mine = [x for x in _warnings(EXP1, _spin(w)) if "saturated pull" in x]
    assert len(mine) == (3 if outcome == "warned" else 0), mine
    assert all(share in x and "less than 25 % left" in x for x in mine)


@pytest.mark.slow
def test_the_same_spin_clockwise_needs_little_of_the_pull():
    """Turning the other way the kinematic law's share of the turn and the pull agree: 6.4 %,
    accepted without a warning (and it runs to exit 0, the slow test below)."""
    sets = ['trajectory={kind="spline", times=[0.0, 40.0], points=[[3.2, 5.9], [3.2, 5.9]], '
            'psi=[0.0, 20.0]}', "duration=40"]
    assert _warnings(EXP1, sets) == []


@pytest.mark.slow
def test_a_larger_pull_accepts_the_fast_spin():
    assert [x for x in _warnings(EXP1, [*_spin(0.5), "kinematic.L_D=1.0"])
            if "saturated pull" in x] == []


@pytest.mark.parametrize("w, outcome", [
    (0.3, "refused"), pytest.param(0.27, "warned", marks=pytest.mark.slow),
    pytest.param(0.2, "accepted", marks=pytest.mark.slow)])
def test_a_platform_that_cannot_turn_with_the_formation_is_refused(w, outcome):
    """R1's platform limited to 0.3 rad/s: its servo holds 95.2 % of it, 0.286 rad/s."""
    sets = [*_spin(w), 'robots.0.model={robot="paper", platform_velocity_limits=[1.0, 0.3]}']
    if outcome == "refused":
        msg = _refusal(EXP1, sets)
        assert "the formation turns at 0.300 rad/s" in msg and "R1" in msg
        assert "its servo holds 0.286 rad/s (95.2 % of its 0.300 rad/s limit)" in msg
        return
    mine = [x for x in _warnings(EXP1, sets) if "turns with it" in x]
    assert len(mine) == (1 if outcome == "warned" else 0), mine


@pytest.mark.parametrize("radius, turn, steer", [
    (1.0, "0.339 m radius", "0.976 rad"),
    pytest.param(1.25, "0.480 m radius", "0.806 rad", marks=pytest.mark.slow),
    pytest.param(1.5, "0.674 m radius", "0.638 rad", marks=pytest.mark.slow),
])
def test_a_carlike_team_on_a_tight_circle_is_refused_with_the_numbers(cars, radius, turn, steer):
    msg = _refusal(cars, _car_circle(radius))
    assert "C2" in msg and turn in msg and f"steering {steer}" in msg
    assert "minimum turning radius is 0.731 m (wheelbase 0.5 m / tan(max_steer 0.6 rad))" in msg


@pytest.mark.parametrize("radius", [pytest.param(1.75, marks=pytest.mark.slow), 2.0])
def test_a_carlike_team_on_a_wider_circle_is_accepted(cars, radius):
    assert _warnings(cars, _car_circle(radius)) == []


@pytest.mark.slow
def test_a_carlike_team_on_a_figure_eight_too_tight_for_it_is_refused(cars):
    msg = _refusal(cars, ['trajectory={kind="lemniscate", center=[0.0, 0.0], size=4.0, '
                          'period=120.0}', "duration=120"])
    import re

    steer = float(re.search(r"steering ([0-9.]+) rad", msg).group(1))
    assert "C2" in msg and steer > 0.9  # at the inner lobe: 1.033 rad (sampled)


def test_footprints_the_steady_motion_brings_together_are_warned_about():
    mine = [x for x in _warnings(EXP1, ["shape.p=0.7", "shape.q=0.7"]) if "footprints" in x]
    assert mine and all("closer than safety.slow_distance = 0.08 m" in x for x in mine)


@pytest.mark.parametrize("name", ["joint_limits", *(
    pytest.param(x, marks=pytest.mark.slow)
    for x in ("paper_experiment1", "paper_experiment2", "ten_robots", "tiago_box_mujoco"))])
def test_the_examples_raise_nothing_about_their_platforms(name):
    """(Experiments 1 and 2 and ten_robots raise no warning at all: tests/test_speed_margins.py.)"""
    assert _warnings(str(EXAMPLES / f"{name}.toml"), []) == []


# ---------------------------------------------------------------------------- numerics
def _parts(path: str, sets: list[str]):
    """The scenario, models, plan and formation of a task (built even if it is refused)."""
    sc = load_scenario(path, sets)
    team = build_simulation(load_scenario(path, [*sets, 'task.infeasible="warn"'])).team
    return sc, team.models, team.plan, team.formation.formation


@pytest.mark.parametrize("case", [pytest.param("spin", marks=pytest.mark.slow), "cars",
                                  pytest.param("ten", marks=pytest.mark.slow)])
def test_the_steady_motion_carries_the_end_effectors_along_their_paths(case, cars):
    """The end-effector is the platform point e: ``p + R(theta) e`` is its desired position,
    and a unicycle or car-like platform moves along its heading (finite differences)."""
    path, sets = {"spin": (EXP1, _spin(0.3)), "cars": (cars, _car_circle(2.0)),
                  "ten": (str(EXAMPLES / "ten_robots.toml"),
                          ['trajectory={kind="circle", center=[0.0, 3.0], radius=3.0, '
                           'angular_speed=0.05, phase=-1.5708}'])}[case]
    sc, robots, plan, formation = _parts(path, sets)
    grid = np.linspace(0.0, 20.0, 4001)
    st = steady_platforms(sc, robots, plan, formation, grid)
    n = len(robots)
    for k in (0, 1234, 4000):
        x = formation.inverse(plan.sample(float(grid[k])).r_d).reshape(n, 3)[:, :2]
        for i in range(n):
            c, s = math.cos(st.heading[k, i]), math.sin(st.heading[k, i])
            ex, ey = st.offset[i]
            assert st.xy[k, i] + [c * ex - s * ey, s * ex + c * ey] == pytest.approx(x[i],
                                                                                    abs=1e-12)
    dp = np.gradient(st.xy, grid, axis=0)
    for i, r in enumerate(robots):
        if r.platform.kind == "omni":
            continue
        side = -np.sin(st.heading[:, i]) * dp[:, i, 0] + np.cos(st.heading[:, i]) * dp[:, i, 1]
        fwd = np.cos(st.heading[:, i]) * dp[:, i, 0] + np.sin(st.heading[:, i]) * dp[:, i, 1]
        assert np.max(np.abs(side[1:-1])) < 2e-3, r.name
        assert fwd[1:-1] == pytest.approx(st.speed[1:-1, i], abs=2e-3)


def test_the_pull_ratio_is_the_smallest_over_every_pull_that_gives_the_motion():
    """Against a linear program over s2 = v* + W^-1 J^T y (zero platform entries), at random
    configurations and motions of a unicycle, a car-like and an omnidirectional robot."""
    from scipy.optimize import linprog

    rng = np.random.default_rng(5)
    for name in ("paper", "kinova-carlike", "z1-omni", "tiago"):
        robot = mobman.load_robot(name)
        for _ in range(6):
            q = robot.neutral()
            arm = slice(robot.nq_p, robot.nq)
            lo, hi = validation._arm_bounds(robot)
            q[arm] = rng.uniform(np.maximum(lo, q[arm] - 0.5), np.minimum(hi, q[arm] + 0.5))
            q[2] = rng.uniform(-math.pi, math.pi)
            v = np.zeros(robot.nv)
            v[: robot.nv_p] = rng.normal(size=robot.nv_p) * 0.3
            if robot.platform.kind == "carlike":
                v[1] = 0.0
            W = rng.uniform(0.5, 2.0, robot.nv)
            L = rng.uniform(0.3, 1.0, robot.nv)
            free = None
            if robot.platform.kind == "omni":
                ex, ey = end_effector_offset(robot, q)
                free = np.zeros(robot.nv)
                free[0], free[1], free[2] = ey, -ex, 1.0
            got = arm_pull_ratio(robot, q, v, W, L, free)
            B = (robot.kinematics(q).J / W[None, :]).T
            npf = robot.nv_p
            cols = [B] if free is None else [B, free[:, None]]
            M = np.hstack(cols)  # s2 = v + M z
            nz = M.shape[1]
            # minimise t: M_p z = -v_p, |v_a + M_a z| <= t L_a
            c = np.zeros(nz + 1)
            c[-1] = 1.0
            Ma, La = M[npf:], L[npf:]
            A_ub = np.vstack([np.hstack([Ma, -La[:, None]]), np.hstack([-Ma, -La[:, None]])])
            b_ub = np.concatenate([-v[npf:], v[npf:]])
            A_eq = np.hstack([M[:npf], np.zeros((npf, 1))])
            res = linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=-v[:npf],
                          bounds=[(None, None)] * nz + [(0, None)], method="highs")
            if res.status == 2:
                assert got == math.inf
            else:
                assert res.status == 0
                assert got == pytest.approx(res.fun, rel=1e-6, abs=1e-9), name


# ---------------------------------------------------------------------------- runs
def _steady_start(path: str, sets: list[str]) -> list[str]:
    """Overrides putting every platform where its steady motion starts (arm at home)."""
    sc, robots, plan, formation = _parts(path, sets)
    st = steady_platforms(sc, robots, plan, formation, np.linspace(0.0, 0.5, 11))
    return [f"robots.{i}.initial={{x={x:.4f}, y={y:.4f}, yaw={th:.4f}}}"
            for i, ((x, y), th) in enumerate(zip(st.xy[0], st.heading[0], strict=True))]


def _run(tmp_path, path: str, sets: list[str], *flags: str) -> int:
    """Run; print the exit code and the smallest footprint gap (the table in docs/safety.md)."""
    import json

    argv = ["run", path, "--out", str(tmp_path / "x"), "--quiet", "--no-plots", "--no-replay",
            *flags]
    code = cli.main([*argv, *[a for s in sets for a in ("--set", s)]])
    summary = json.loads((tmp_path / "x" / "summary.json").read_text())
    gap = summary["safety"]["min_clearance_m"]["robots"]
    print(f"\n{sets[:5]}: exit {code}, smallest footprint gap {gap:.3f} m")
    return code


@pytest.mark.slow
@pytest.mark.parametrize("case", ["spin-0.3", "spin-0.5-clockwise", "spin-0.5-L_D-1",
                                  "cars-1.75", "cars-2.0"])
def test_the_neighbouring_tasks_run_to_their_end(tmp_path, cars, case):
    """From the steady start, so that only the steady motion is judged: exit 0."""
    path, sets = {
        "spin-0.3": (EXP1, _spin(0.3)),
        "spin-0.5-clockwise": (EXP1, [
            'trajectory={kind="spline", times=[0.0, 40.0], points=[[3.2, 5.9], [3.2, 5.9]], '
            'psi=[0.0, 20.0]}', "duration=40"]),
        "spin-0.5-L_D-1": (EXP1, [*_spin(0.5), "kinematic.L_D=1.0"]),
        "cars-1.75": (cars, _car_circle(1.75)),
        "cars-2.0": (cars, _car_circle(2.0)),
    }[case]
    assert _run(tmp_path, path, [*sets, *_steady_start(path, sets)]) == 0


#: run anyway (``--allow-infeasible``), from the steady start: the exit code of each
#: (docs/safety.md)
_CHECK_OFF = {
    "spin-0.5": (EXP1, _spin(0.5), 3),         # refused: the arms drift, blocked
    "spin-0.4": (EXP1, _spin(0.4), 6),         # warned (89.1 %): the arms drift, crawls
    "spin-0.35": (EXP1, _spin(0.35), 0),       # warned (78.0 %)
    "cars-1.0": (None, _car_circle(1.0), 3),   # refused: blocked
    "cars-1.1": (None, _car_circle(1.1), 0),   # refused: the arm takes up the rest
    "cars-1.25": (None, _car_circle(1.25), 6),  # refused: crawls
    "cars-1.5": (None, _car_circle(1.5), 0),   # refused: the arm takes up the rest
    "cars-eight": (None, ['trajectory={kind="lemniscate", center=[0.0, 0.0], size=4.0, '
                          'period=120.0}', "duration=120"], 3),  # refused: blocked
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(_CHECK_OFF))
def test_what_the_refused_and_warned_tasks_do_when_run_anyway(tmp_path, cars, case):
    """With ``--allow-infeasible`` and from the steady start. Beyond the pull, the arms drift
    and the filter holds the platforms apart: blocked or crawling. Beyond the turning radius
    the outcome depends on whether the arm takes up the rest: 2 of the 4 circles fail."""
    path, sets, code = _CHECK_OFF[case]
    path = path or cars
    assert _run(tmp_path, path, [*sets, *_steady_start(path, sets)], "--allow-infeasible") == code
