"""mobman.TeamController: the whole controller as one object driving plants it does not know.

The plant of most tests is written here (not mobman's): kinematic unicycles whose velocity
servos follow ``v_ref`` with a first-order lag, integrated at 1 kHz in a plain for loop.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from conftest import EXAMPLES

import mobman
from mobman.control.avoidance import (
    ImpedanceFilter,
    ObstacleAvoidance,
    PlatformAvoidance,
    platform_avoidance_vector,
)
from mobman.control.compensation import DynamicCompensation
from mobman.control.kinematic.base import PlatformConstraint
from mobman.experiments.runner import build_simulation
from mobman.experiments.scenario import Scenario, load_scenario, read_toml
from mobman.world.pinocchio_plant import PinocchioPlant
from mobman.world.plant import GroundTruth, Plant
from mobman.world.sensing import Scan, as_scan
from mobman.world.simulation import Simulation

EXP1 = EXAMPLES / "paper_experiment1.toml"
EXP2 = EXAMPLES / "paper_experiment2.toml"
DURATION = 30.0  # [s] test 1's run (half of the paper's 60 s)
# The transient after which the formation error must stay within the issue's bounds: the
# scenario's own [analysis] transient_s (a quarter of the paper's 60 s run). The robots start
# 0.3-0.9 m away from the desired formation; eq. 7 (k1 = 0.5 1/s, saturated) takes a few
# seconds to close that gap, then the servo lag and the adaptation settle.
TRANSIENT = 15.0
POSITION_BOUND = 0.03  # [m] lengths (x, y, p, q, z_i)
ANGLE_BOUND = 0.03  # [rad] angles (psi, beta)

TAU = 0.05  # [s] time constant of the test plant's velocity servos
PLANT_DT = 1e-3  # [s] the test plant's integration step


# ---------------------------------------------------------------------------- the test plant
class LaggedUnicycles:
    """Per robot: q = (x, y, yaw, arm joints), v = (u, omega, arm rates); the velocity follows
    the reference with a first-order lag, ``v <- v + (h / tau)(v_ref - v)``, and q integrates
    v with the unicycle's kinematics (semi-implicit Euler, steps h <= 1 ms).
    """

    def __init__(self, models, q0) -> None:
        for m in models:
            assert m.platform.kind == "unicycle"
        self.q = [np.array(q, dtype=float) for q in q0]
        self.v = [np.zeros(m.nv) for m in models]

    def advance(self, v_refs, duration: float) -> None:
        """Integrate exactly ``duration`` [s]: ceil(duration / 1 ms) equal substeps."""
        n = max(1, math.ceil(duration / PLANT_DT - 1e-9))
        h = duration / n
        gain = h / TAU
        for _ in range(n):
            for q, v, u in zip(self.q, self.v, v_refs, strict=True):
                v += gain * (u - v)  # first-order servo
                q[0] += h * v[0] * math.cos(q[2])
                q[1] += h * v[0] * math.sin(q[2])
                q[2] += h * v[1]
                q[3:] += h * v[2:]


class LaggedPlant(LaggedUnicycles):
    """The same robots behind the :class:`mobman.world.plant.Plant` interface."""

    def __init__(self, models, q0) -> None:
        super().__init__(models, q0)
        self.payload_mass = 0.0

    def measure(self):
        return [q.copy() for q in self.q], [v.copy() for v in self.v]

    def step(self, v_refs, t: float, duration: float) -> None:
        self.advance(v_refs, duration)

    def scan(self, i: int):
        return None

    def attach_payload(self, mass: float) -> None:
        self.payload_mass = float(mass)

    def ground_truth(self) -> GroundTruth:
        return GroundTruth([q.copy() for q in self.q], [v.copy() for v in self.v], math.nan)


def _team() -> mobman.TeamController:
    return mobman.TeamController.from_scenario(EXP1, {"duration": DURATION})


def _angles(team) -> np.ndarray:
    return np.asarray(team.formation.formation.angle_mask, dtype=bool)


def _worst(r_tilde: np.ndarray, angles: np.ndarray) -> tuple[float, float]:
    """Largest |error| of the length variables [m] and of the angle variables [rad]."""
    e = np.abs(r_tilde)
    return float(e[:, ~angles].max()), float(e[:, angles].max())


@pytest.fixture(scope="module")
def plain_loop():
    """Test 1's run: experiment 1's controller on the lagged unicycles, 30 s, plain loop."""
    team = _team()
    plant = LaggedUnicycles(team.models, team.initial_configurations())
    n_steps = round(DURATION / team.control_dt)
    ts, rt = [], []
    for k in range(n_steps + 1):
        t = k * team.control_dt
        cmd = team.step(t, plant.q, plant.v)  # the plant's own arrays (updated in place)
        ts.append(t)
        rt.append(cmd.r_tilde)
        if k < n_steps:
            plant.advance(cmd.v_ref, team.control_dt)
    return team, np.array(ts), np.array(rt)


# ---------------------------------------------------------------------------- 1. own plant
def test_own_plant_keeps_the_formation_within_the_issue_bounds(plain_loop):
    """Experiment 1's controller on the lagged unicycles: within 3 cm / 0.03 rad after the
    transient. Measured: 0.90 m at t = 0, at most 3.7 mm and 3.3 mrad over 15-30 s (already
    within 6.8 mm / 6.3 mrad from 5 s on); the bounds are the issue's, not the measurement's."""
    team, t, rt = plain_loop
    angles = _angles(team)
    assert angles.sum() == 2  # psi, beta
    assert np.all(np.isfinite(rt))
    after = t >= TRANSIENT - 1e-12
    pos, ang = _worst(rt[after], angles)
    assert pos <= POSITION_BOUND, pos
    assert ang <= ANGLE_BOUND, ang
    e0, e_end = np.abs(rt[0]).max(), np.abs(rt[-1]).max()
    assert e0 > 0.5  # a visibly wrong initial formation
    assert e_end < e0 / 50  # it converged (measured: 0.0037 vs 0.90)
    assert [rc.kinematic.fallbacks for rc in team.robots] == [0, 0, 0]


# ---------------------------------------------------------------------------- 2. jitter
def test_jittered_control_intervals_stay_stable_and_are_integrated():
    """Intervals uniform in control_dt (0.7, 1.3); the plant integrates each actual interval;
    every command reports that interval as its dt. Measured: 3.7 mm / 3.3 mrad after 15 s,
    as without jitter."""
    team = _team()
    plant = LaggedUnicycles(team.models, team.initial_configurations())
    rng = np.random.default_rng(20240611)
    dt0 = team.control_dt
    t, prev = 0.0, None
    ts, rt, dts, intervals, drawn = [], [], [], [], []
    while t <= DURATION:
        cmd = team.step(t, plant.q, plant.v)
        assert cmd.t == t
        dts.append(cmd.dt)
        intervals.append(dt0 if prev is None else t - prev)
        ts.append(t)
        rt.append(cmd.r_tilde)
        step = dt0 * rng.uniform(0.7, 1.3)
        drawn.append(step)
        t_next = t + step
        plant.advance(cmd.v_ref, t_next - t)  # exactly the interval the next step sees
        prev, t = t, t_next
    dts, intervals = np.array(dts), np.array(intervals)
    np.testing.assert_array_equal(dts, intervals)
    assert dts[0] == dt0
    np.testing.assert_allclose(dts[1:], drawn[: len(dts) - 1], rtol=1e-12)
    assert dts.min() < 0.72 * dt0 and dts.max() > 1.28 * dt0  # it did jitter
    ts, rt = np.array(ts), np.array(rt)
    assert np.all(np.isfinite(rt))
    angles = _angles(team)
    pos, ang = _worst(rt[ts >= TRANSIENT], angles)
    assert pos <= POSITION_BOUND, pos
    assert ang <= ANGLE_BOUND, ang
    assert np.abs(rt[-1]).max() < np.abs(rt[0]).max() / 50


# ---------------------------------------------------------------------------- 3. time
def _rest(team):
    return team.initial_configurations(), [np.zeros(m.nv) for m in team.models]


def _same_command(a, b, where: str = "") -> None:
    """Every field of two TeamCommands equal, bit for bit."""
    assert a.t == b.t and a.dt == b.dt, where
    for f in ("x", "x_d", "x_d_dot", "r", "r_d", "r_d_dot", "r_tilde"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f"{where} {f}")
    for f in ("v_ref", "v_c"):
        assert len(getattr(a, f)) == len(getattr(b, f)), where
        for u, w in zip(getattr(a, f), getattr(b, f), strict=True):
            np.testing.assert_array_equal(u, w, err_msg=f"{where} {f}")
    assert a.robots == b.robots, where


@pytest.fixture(scope="module")
def team1():
    return _team()


def test_time_contract(team1):
    team = team1
    team.reset()
    q, v = _rest(team)
    dt0 = team.control_dt
    chi0 = [rc.compensation.chi_hat.copy() for rc in team.robots]
    first = team.step(0.0, q, v)
    assert first.dt == dt0 and first.t == 0.0
    # within 1e-9 (relative) of control_dt: control_dt itself
    t1 = dt0 * (1 + 5e-10)
    assert t1 - 0.0 != dt0
    assert team.step(t1, q, v).dt == dt0
    t2 = t1 + dt0 * (1 - 5e-10)
    assert team.step(t2, q, v).dt == dt0
    # beyond it: the actual interval
    t3 = t2 + dt0 * (1 + 1e-8)
    c3 = team.step(t3, q, v)
    assert c3.dt == t3 - t2 and c3.dt != dt0
    for bad in (t3, t3 - 1e-3, -1.0, math.nan, math.inf, -math.inf, "x", None, [t3 + 1]):
        with pytest.raises(mobman.ControlError, match=r"\bt\b"):
            team.step(bad, q, v)
    # a refused step changed nothing: the next one integrates from t3
    c4 = team.step(t3 + 0.02, q, v)
    assert c4.dt == pytest.approx(0.02, rel=1e-12)
    assert any(not np.array_equal(rc.compensation.chi_hat, c)
               for rc, c in zip(team.robots, chi0, strict=True))
    team.reset()
    assert team.steps == 0
    for rc, c in zip(team.robots, chi0, strict=True):
        np.testing.assert_array_equal(rc.compensation.chi_hat, c)
        np.testing.assert_array_equal(rc.compensation.chi_hat, rc.compensation.chi_hat0)
    again = team.step(0.0, q, v)  # the same t as the first step: a first step again
    assert again.dt == dt0
    _same_command(again, first)  # the state after reset is the state after construction


def test_time_as_a_numeric_string_or_a_bool_is_refused(team1):
    team = team1
    team.reset()
    q, v = _rest(team)
    team.step(0.0, q, v)
    for bad in ("0.02", b"0.02", True):
        with pytest.raises(mobman.ControlError, match=r"\bt\b"):
            team.step(bad, q, v)
    assert team.step(np.float64(0.01), q, v).dt == team.control_dt  # NumPy scalars are times


def test_a_step_that_fails_in_a_layer_consumes_its_time(team1, monkeypatch):
    """A layer raising part-way through the robots leaves the robots before it advanced: the
    same t again would integrate them twice, so it is refused.
    """
    team = team1
    team.reset()
    q, v = _rest(team)
    team.step(0.0, q, v)

    def boom(*args, **kwargs):
        raise RuntimeError("injected")

    monkeypatch.setattr(team.robots[2].compensation, "compute", boom)
    with pytest.raises(RuntimeError):
        team.step(0.01, q, v)
    monkeypatch.undo()
    with pytest.raises(mobman.ControlError, match="must increase"):
        team.step(0.01, q, v)
    assert team.step(0.02, q, v).dt == pytest.approx(0.01)


# ---------------------------------------------------------------------------- 4. bad inputs
def _one_robot(values, i, new):
    out = list(values)
    out[i] = new
    return out


@pytest.mark.parametrize("which", ["q", "v"])
def test_bad_state_names_the_argument_and_the_robot(team1, which):
    team = team1
    team.reset()
    q, v = _rest(team)
    good = q if which == "q" else v
    n_exp = team.models[1].nq if which == "q" else team.models[1].nv
    label = team.labels[1]

    def call(values):
        team.reset()
        return team.step(0.0, values, v) if which == "q" else team.step(0.0, q, values)

    def refused(values, pattern):
        with pytest.raises(mobman.ControlError, match=pattern) as info:
            call(values)
        return str(info.value)

    refused(good[:2], rf"^{which} must have one array per robot: 3 robots, got 2")
    refused(good + [good[0]], rf"^{which} must have one array per robot")
    msg = refused(_one_robot(good, 1, good[1][:-1]), rf"^{which}\[1\] \({label}\)")
    assert f"must have {n_exp} entries" in msg and f"({n_exp - 1},)" in msg
    msg = refused(_one_robot(good, 1, np.r_[good[1], 0.0]), rf"^{which}\[1\] \({label}\)")
    assert f"must have {n_exp} entries" in msg
    for bad_value in (math.nan, math.inf, -math.inf):
        a = good[2].copy()
        a[1] = bad_value
        msg = refused(_one_robot(good, 2, a), rf"^{which}\[2\] \({team.labels[2]}\): entry 1")
        assert "finite" in msg
    refused(_one_robot(good, 0, good[0] + 0j), rf"^{which}\[0\] \({team.labels[0]}\).*complex")
    refused(_one_robot(good, 0, [complex(x, 1) for x in good[0]]), rf"^{which}\[0\].*complex")
    refused(_one_robot(good, 1, ["a"] * n_exp), rf"^{which}\[1\] \({label}\)")
    refused(_one_robot(good, 1, None), rf"^{which}\[1\] \({label}\)")
    refused("abc", rf"^{which} must be a list with one array per robot \(3 robots\), got str")
    refused(b"abc", rf"^{which} must be a list")
    refused(np.concatenate(good), rf"^{which} must be a list")  # 1-D: not one per robot
    refused(np.array(good)[None], rf"^{which} must be a list")  # 3-D
    refused({0: good[0], 1: good[1], 2: good[2]}, rf"^{which} must be a list")
    refused(3.0, rf"^{which} must be a list")


def test_equivalent_state_containers_give_the_same_command(team1):
    """Arrays, a 2-D array (same-sized robots), tuples, lists of floats: 0 ulp apart."""
    team = team1
    q, _ = _rest(team)
    q = [qi + 0.01 * np.arange(qi.size) for qi in q]
    v = [np.linspace(-0.1, 0.2, m.nv) for m in team.models]
    variants = {
        "arrays": (q, v),
        "2-D arrays": (np.array(q), np.array(v)),
        "tuple of arrays": (tuple(q), tuple(v)),
        "lists of floats": ([[float(x) for x in a] for a in q], [[float(x) for x in a] for a in v]),
        "tuples of floats": (tuple(tuple(float(x) for x in a) for a in q),
                             tuple(tuple(float(x) for x in a) for a in v)),
        "tolist / list of np.float64": ([a.tolist() for a in q], [list(a) for a in v]),
    }
    results = {}
    for name, (qq, vv) in variants.items():
        team.reset()
        # two steps: the second one uses the state (v_c difference, adaptation) of the first
        results[name] = (team.step(0.0, qq, vv), team.step(team.control_dt, qq, vv))
    ref = results["arrays"]
    for name, cmds in results.items():
        for a, b in zip(cmds, ref, strict=True):
            _same_command(a, b, name)
    # the caller's arrays are not modified
    np.testing.assert_array_equal(variants["2-D arrays"][0], np.array(q))


def test_bad_scans_name_the_robot(team1):
    team = team1
    q, v = _rest(team)
    angles = np.linspace(-1.0, 1.0, 5)
    ok = (np.full(5, 2.0), angles, 4.0)

    def refused(scans, pattern):
        team.reset()
        with pytest.raises(mobman.ControlError, match=pattern):
            team.step(0.0, q, v, scans)

    refused([ok, ok], r"^scans must have one entry per robot.*3 robots, got 2")
    refused([ok] * 4, r"^scans must have one entry per robot")
    refused("abc", r"^scans must be None or a list")
    refused({0: ok}, r"^scans must be None or a list")
    refused(5, r"^scans must be None or a list")
    lab = team.labels
    nan_range = (np.array([1.0, math.nan, 2.0, 2.0, 2.0]), angles)
    refused([None, nan_range, None], rf"^scans\[1\] \({lab[1]}\): range 1 is \S*nan")
    negative = (np.array([1.0, 2.0, -0.1, 2.0, 2.0]), angles)
    refused([None, None, negative], rf"^scans\[2\] \({lab[2]}\): range 2 is \S*-0\.1")
    refused([(np.ones(4), angles), None, None], rf"^scans\[0\] \({lab[0]}\): ranges and angles")
    refused([None, (np.ones((5, 1)), angles), None], r"^scans\[1\]")
    refused([None, (np.ones(0), np.ones(0)), None], r"^scans\[1\]")
    refused([None, (np.ones(5), np.r_[angles[:4], math.nan]), None], r"^scans\[1\].*angles")
    refused([None, (np.ones(5), angles, 0.0), None], r"^scans\[1\].*max_range")
    refused([None, (np.ones(5), angles, "far"), None], r"^scans\[1\]")
    refused([None, None, {"ranges": np.ones(5)}], rf"^scans\[2\] \({lab[2]}\): expected a "
            r"mobman.control.avoidance.scan.Scan")
    refused([None, None, np.ones(5)], r"^scans\[2\].*expected")
    refused([None, None, (np.ones(5),)], r"^scans\[2\].*expected")
    refused([1.0, None, None], r"^scans\[0\].*expected")
    # good ones are accepted: a Scan, a tuple, lists, all None
    team.reset()
    team.step(0.0, q, v, [Scan(angles, np.full(5, 4.0), 4.0), ok,
                          ([1.0, 2.0, 3.0], [0.0, 0.5, 1.0])])
    team.step(team.control_dt, q, v, [None, None, None])


# ---------------------------------------------------------------------------- 5. avoidance
def _old_platform_terms(model, laser_max_range, avoidance, scan, q, v):
    """The body of ``Simulation._platform_terms`` at 88fa842~1 (mobman/simulation.py), from
    the scan on (the old loop cast it itself with ``rs.laser.scan(...)``; now the plant does).
    ``avoidance`` is the robot's ObstacleAvoidance (``rs.avoidance``), ``model`` its
    controller model (``rs.model``), ``laser_max_range`` ``rs.laser.max_range``.
    """
    d, alpha = scan.nearest()
    cons: tuple[PlatformConstraint, ...] = ()
    if math.isfinite(d) and d < laser_max_range:
        grad = np.zeros(model.nv)
        grad[0] = -math.cos(alpha)
        if model.platform.kind == "omni":
            grad[1] = -math.sin(alpha)
        cons = (PlatformConstraint(d - model.footprint_radius, grad),)
    if avoidance is None:
        return None, cons
    vel = avoidance.update(d if math.isfinite(d) else np.inf, alpha)
    lam = platform_avoidance_vector(
        model.platform.kind, vel, wheelbase=model.platform.wheelbase, speed=v[0],
        steering_angle=q[3] if model.platform.kind == "carlike" else 0.0,
        max_steer=model.platform.max_steer if model.platform.kind == "carlike" else None,
    )
    return lam, cons


def _experiment2_mixed() -> Scenario:
    """Experiment 2 (3 s) with R2 omnidirectional and R3 car-like, and four more obstacles so
    that every platform has a return within d_o (the repulsion acts, Lambda is not zero)."""
    d = copy.deepcopy(read_toml(EXP2))
    d["duration"] = 3.0
    for i, model in ((1, "panda-omni"), (2, "kinova-carlike")):
        rob = d["robots"][i]
        rob["model"] = model
        rob.pop("arm_initial", None)  # the model's home configuration
        rob["kinematic"] = {"D": 1.0, "L_D": 0.5}  # the file's are for 5 mobility entries
    d["environment"]["obstacles"] += [
        {"kind": "cylinder", "center": [1.9, 0.0], "radius": 0.15, "height": 0.2},
        {"kind": "cylinder", "center": [0.6, 1.1], "radius": 0.15, "height": 0.2},
        {"kind": "box", "center": [0.8, -1.0], "size": [0.3, 0.3, 0.15], "yaw": 0.3},
        {"kind": "cylinder", "center": [-0.75, -0.3], "radius": 0.15, "height": 0.2},
    ]
    return Scenario.from_dict(d, "paper_experiment2-mixed-test", EXAMPLES)


def _record_run(sc: Scenario):
    """Run the scenario, recording what the plant scanned, what the controller got (t, q, v,
    scans), its commands and what each robot's PlatformAvoidance returned."""
    sim = build_simulation(sc)
    team = sim.team
    scanned, steps, live = [], [], {i: [] for i in range(team.n)}
    plant_scan, team_step = sim.plant.scan, team.step

    def scan_spy(i):
        s = plant_scan(i)
        scanned.append((i, s))
        return s

    def step_spy(t, q, v, scans=None):
        cmd = team_step(t, q, v, scans)
        steps.append((t, [a.copy() for a in q], [a.copy() for a in v], scans, cmd))
        return cmd

    for i, rc in enumerate(team.robots):
        update = rc.avoidance.update

        def av_spy(scan, q, v, dt=None, teammate=None, constraints=True, _update=update, _i=i):
            lam, cons = _update(scan, q, v, dt, teammate)  # with the constraints, to compare
            live[_i].append((None if lam is None else lam.copy(), cons))
            return lam, (cons if constraints else ())

        rc.avoidance.update = av_spy
    sim.plant.scan = scan_spy
    team.step = step_spy
    res = sim.run()
    assert res.completed, res.stop_reason
    return sim, scanned, steps, live


@pytest.mark.parametrize("mixed", [False, True], ids=["experiment2", "omni+carlike"])
def test_avoidance_from_a_scan_equals_the_old_simulation_loop(mixed):
    sc = _experiment2_mixed() if mixed else load_scenario(EXP2, ["duration=3.0"])
    sim, scanned, steps, live = _record_run(sc)
    team = sim.team
    kinds = {m.platform.kind for m in team.models}
    assert kinds == ({"unicycle", "omni", "carlike"} if mixed else {"unicycle"})
    assert len(steps) == 301 and len(scanned) == 301 * team.n
    a = sc.data["avoidance"]
    for i, rc in enumerate(team.robots):
        model = rc.model
        rep = rc.avoidance.repulsion
        assert (rep.k_u, rep.k_omega, rep.d_o) == (a["k_u"], a["k_omega"], a["d_o"])
        old_av = ObstacleAvoidance(a["k_u"], a["k_omega"], a["d_o"], tuple(a["impedance"]),
                                   team.control_dt)
        new_av = PlatformAvoidance(model, ObstacleAvoidance(
            a["k_u"], a["k_omega"], a["d_o"], tuple(a["impedance"]), team.control_dt))
        max_range = sim.plant.lasers[i].max_range
        plant_scans = [s for j, s in scanned if j == i]
        n_cons = n_push = 0
        for k, (_t, q, v, scans, cmd) in enumerate(steps):
            scan = scans[i]
            assert scan is plant_scans[k]  # the controller got the plant's scan
            lam_old, cons_old = _old_platform_terms(model, max_range, old_av, scan, q[i], v[i])
            lam_new, cons_new = new_av.update(as_scan(scan), q[i], v[i], cmd.dt)
            lam_live, cons_live = live[i][k]
            # at rest with nothing within d_o, the layer gives None for Lambda's zeros
            zero = np.zeros(model.nv_p)
            np.testing.assert_array_equal(zero if lam_new is None else lam_new, lam_old)
            if cmd.robots[i].clearance >= 0.15 or lam_live is None:
                # no team-mate within its repulsion gap: exactly the laser's Lambda
                np.testing.assert_array_equal(zero if lam_live is None else lam_live, lam_old)
            assert len(cons_new) == len(cons_old) == len(cons_live) - 1  # + the team-mate's
            for c_new, c_old, c_live in zip(cons_new, cons_old, cons_live, strict=False):
                assert c_new.distance == c_old.distance == c_live.distance
                np.testing.assert_array_equal(c_new.grad, c_old.grad)
                np.testing.assert_array_equal(c_live.grad, c_old.grad)
            mate = cons_live[-1]
            assert mate.distance >= cmd.robots[i].clearance
            assert cmd.robots[i].nearest_obstacle == tuple(scan.nearest())
            n_cons += bool(cons_old)
            n_push += bool(np.any(lam_old != 0.0))
        assert n_cons > 100, (model.name, n_cons)  # returns within the laser's range
        if mixed:  # returns within d_o: the repulsion acted on every platform kind
            assert n_push > 50, (model.name, n_push)


# ---------------------------------------------------------------------------- 6. hold, none
def _paper_avoidance():
    model = mobman.load_robot("paper")
    return model, PlatformAvoidance(model, ObstacleAvoidance(1.0, 6.0, 0.8, (0.1, 0.7, 1.0),
                                                             0.01))


def test_platform_avoidance_holds_the_last_scan_and_starts_empty():
    model, av = _paper_avoidance()
    q, v = model.neutral(), np.zeros(model.nv)
    v[0] = 0.2
    assert av.nearest is None
    assert av.update(None, q, v, 0.01) == (None, ())
    assert av.update(None, q, v) == (None, ())
    angles = np.linspace(-math.pi / 2, math.pi / 2, 7)
    ranges = np.array([3.0, 3.0, 0.5, 3.0, 3.0, 3.0, 3.0])
    scan = as_scan((ranges, angles, 3.0))
    lam1, cons1 = av.update(scan, q, v, 0.01)
    lam2, cons2 = av.update(None, q, v, 0.01)  # no new scan: the last one holds
    assert av.nearest == (0.5, float(angles[2]))
    assert len(cons1) == len(cons2) == 1
    assert cons2[0].distance == cons1[0].distance == 0.5 - model.footprint_radius
    np.testing.assert_array_equal(cons2[0].grad, cons1[0].grad)
    np.testing.assert_array_equal(cons1[0].grad[:2], [-math.cos(angles[2]), 0.0])
    # the filter went on with the held force: as if the scan had come again
    _, ref = _paper_avoidance()
    np.testing.assert_array_equal(ref.update(scan, q, v, 0.01)[0], lam1)
    np.testing.assert_array_equal(ref.update(scan, q, v, 0.01)[0], lam2)
    assert np.all(lam1 != 0.0) and not np.array_equal(lam1, lam2)
    av.reset()
    assert av.nearest is None and av.update(None, q, v) == (None, ())


def test_platform_avoidance_without_constraints_gives_the_same_lambda():
    """For a kinematic layer that ignores the distance constraints (eq. 13), the update
    builds none; Lambda's platform entries and the filter's state are those of the full one."""
    model, av = _paper_avoidance()
    _, ref = _paper_avoidance()
    q, v = model.neutral(), np.zeros(model.nv)
    v[0] = 0.2
    angles = np.linspace(-math.pi / 2, math.pi / 2, 7)
    scan = as_scan((np.array([3.0, 3.0, 0.5, 3.0, 3.0, 3.0, 3.0]), angles, 3.0))
    mate = (1, 0.1, 2.5)  # a team-mate 0.1 m away behind the laser's beams
    for k in range(5):
        s = scan if k % 2 == 0 else None
        lam, cons = av.update(s, q, v, 0.01, mate, constraints=False)
        lam_ref, cons_ref = ref.update(s, q, v, 0.01, mate)
        assert cons == () and len(cons_ref) == 2
        np.testing.assert_array_equal(lam, lam_ref)
    assert av.nearest == ref.nearest


def test_a_scan_that_sees_nothing_gives_no_constraint_and_no_force():
    model, av = _paper_avoidance()
    q, v = model.neutral(), np.full(model.nv, 0.1)
    angles = np.linspace(-1.5, 1.5, 31)
    nothing = as_scan((np.full(31, math.inf), angles))
    assert nothing.max_range == math.inf
    assert tuple(nothing.nearest()) == (math.inf, 0.0)
    assert av.repulsion.forces(*nothing.nearest()) == (0.0, 0.0)
    lam, cons = av.update(nothing, q, v, 0.01)
    assert cons == () and lam is None  # None: Lambda's platform entries are zero
    assert av.repulsion.filter.at_rest
    lam, cons = av.update(None, q, v, 0.01)  # held
    assert cons == () and lam is None
    # after a return, a scan that sees nothing only lets the filter relax (zero force)
    hit = as_scan((np.r_[0.4, np.full(30, math.inf)], angles))
    lam_hit, cons_hit = av.update(hit, q, v, 0.01)
    assert len(cons_hit) == 1 and np.any(lam_hit != 0.0)
    ref = copy.deepcopy(av.repulsion)
    lam, cons = av.update(nothing, q, v, 0.01)
    assert cons == ()
    u, w = ref.filter.step(np.zeros(2), 0.01)
    np.testing.assert_array_equal(lam, [-u, w])


# ---------------------------------------------------------------------------- 7. variable dt
def test_impedance_filter_double_step_equals_two_nominal_steps():
    dt = 0.01
    a = ImpedanceFilter(0.1, 0.7, 1.0, dt, shape=(2,))
    for f in ([1.0, -2.0], [0.5, 0.3], [0.0, 1.0]):  # a state that is not at rest
        a.step(np.array(f))
    b = copy.deepcopy(a)
    c = copy.deepcopy(a)
    force = np.array([0.7, -0.4])
    y2 = a.step(force, 2 * dt)
    b.step(force)
    y11 = b.step(force)
    np.testing.assert_allclose(y2, y11, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(a.rate, b.rate, rtol=1e-12, atol=1e-15)
    assert np.any(y2 != c.output)  # it moved
    # dt=None and dt=nominal are the nominal step, bit for bit
    d = copy.deepcopy(c)
    np.testing.assert_array_equal(c.step(force), d.step(force, dt))
    np.testing.assert_array_equal(c.rate, d.rate)


def test_dynamic_compensation_dt_none_is_the_nominal_period_bit_for_bit(team1):
    rc = team1.robots[0]
    src, model = rc.compensation, rc.model
    make = lambda: DynamicCompensation(model, "adaptive", src.chi_hat0.copy(), src.gains,  # noqa: E731
                                       src.dt)
    a, b, c = make(), make(), make()
    rng = np.random.default_rng(7)
    q0 = team1.initial_configurations()[0]
    for _ in range(25):
        q = q0 + rng.normal(0.0, 0.05, model.nq)
        v = rng.normal(0.0, 0.2, model.nv)
        v_c = rng.normal(0.0, 0.2, model.nv)
        ra = a.compute(q, v, v_c)
        rb = b.compute(q, v, v_c, dt=b.dt)
        rc_ = c.compute(q, v, v_c, dt=2 * c.dt)
        np.testing.assert_array_equal(ra, rb)
        np.testing.assert_array_equal(a.chi_hat, b.chi_hat)
    assert a.guarded_steps == b.guarded_steps
    assert not np.array_equal(a.chi_hat, c.chi_hat)  # the dt argument is used
    assert np.all(np.isfinite(rc_))
    with pytest.raises(mobman.ControlError, match="dt"):
        a.compute(q, v, v_c, dt=-0.01)


# ---------------------------------------------------------------------------- 8. the Plant
def test_plant_protocol_and_a_simulation_of_the_test_plant(plain_loop):
    team = _team()
    pin_plant = PinocchioPlant(team.models, team.initial_configurations(), 1e-3)
    assert isinstance(pin_plant, Plant)
    assert isinstance(LaggedPlant(team.models, team.initial_configurations()), Plant)

    class NoGroundTruth:
        def measure(self):
            return [], []

        def step(self, v_refs, t, duration):
            pass

        def scan(self, i):
            return None

        def attach_payload(self, mass):
            pass

    class Driver(LaggedUnicycles):  # steps, but is not a Plant
        pass

    for bad in (NoGroundTruth(), Driver(team.models, team.initial_configurations()), object()):
        assert not isinstance(bad, Plant)
        with pytest.raises(mobman.SimulationError,
                           match=rf"{type(bad).__name__} does not implement "
                                 r"mobman.world.plant.Plant"
                           r" \(measure, step, scan, attach_payload, ground_truth\)"):
            Simulation(team, bad, 1.0)
    plant = LaggedPlant(team.models, team.initial_configurations())
    res = Simulation(team, plant, 2.0).run()
    assert res.completed, res.stop_reason
    _, t_ref, rt_ref = plain_loop
    n = len(res.t)
    assert n == 201
    np.testing.assert_allclose(res.t, t_ref[:n], rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.r_tilde, rt_ref[:n], rtol=0, atol=1e-12)
    assert np.all(np.isnan(res.min_clearance))
    np.testing.assert_array_equal(res.q[0][-1], plant.q[0])  # the plant's own state


# ---------------------------------------------------------------------------- 9. contents
def _rotated(qs, angle):
    """The whole team turned by ``angle`` about the platforms' centroid."""
    c = np.mean([q[:2] for q in qs], axis=0)
    rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    out = []
    for q in qs:
        q = q.copy()
        q[:2] = c + rot @ (q[:2] - c)
        q[2] += angle
        out.append(q)
    return out


def test_team_command_contents(team1):
    team = team1
    team.reset()
    angles = _angles(team)
    n = team.n
    nvar = team.formation.formation.n_vars
    # turned by 0.8 pi: r_d - r of psi is beyond pi before wrapping (eq. 7 itself: the move
    # into the formation that such a start gets is tests/test_acquisition.py's)
    qs = _rotated(team.initial_configurations(), 0.8 * math.pi)
    vs = [np.linspace(-0.05, 0.05, m.nv) for m in team.models]
    acquisition, team.acquisition = team.acquisition, None
    try:
        cmd = team.step(0.0, qs, vs)
    finally:
        team.acquisition = acquisition
    assert isinstance(cmd, mobman.TeamCommand)
    assert len(cmd.v_ref) == len(cmd.v_c) == len(cmd.robots) == n
    for i, m in enumerate(team.models):
        for a in (cmd.v_ref[i], cmd.v_c[i]):
            assert isinstance(a, np.ndarray) and a.shape == (m.nv,) and a.dtype == np.float64
            assert np.all(np.isfinite(a))
    for f in ("x", "x_d", "x_d_dot"):
        assert getattr(cmd, f).shape == (3 * n,), f
    for f in ("r", "r_d", "r_d_dot", "r_tilde"):
        assert getattr(cmd, f).shape == (nvar,), f
    x = np.concatenate([m.kinematics(q).h for m, q in zip(team.models, qs, strict=True)])
    np.testing.assert_array_equal(cmd.x, x)
    plan = team.plan.sample(0.0)
    np.testing.assert_array_equal(cmd.r_d, plan.r_d)
    np.testing.assert_array_equal(cmd.r_d_dot, plan.r_d_dot)
    raw = cmd.r_d - cmd.r
    np.testing.assert_array_equal(cmd.r_tilde[~angles], raw[~angles])
    assert np.abs(raw[angles]).max() > math.pi  # the wrap matters here
    wrapped = cmd.r_tilde[angles]
    assert np.all((wrapped > -math.pi) & (wrapped <= math.pi))
    np.testing.assert_allclose(np.exp(1j * wrapped), np.exp(1j * raw[angles]), atol=1e-12)
    turns = (raw[angles] - wrapped) / (2 * math.pi)
    np.testing.assert_allclose(turns, np.round(turns), atol=1e-12)
    assert mobman.RobotDiagnostics._fields == (
        "fallback", "fallbacks", "guarded", "guarded_steps", "v_ref_limit_ratio",
        "nearest_obstacle", "clearance", "saturated", "saturated_steps")
    for i, (diag, rc) in enumerate(zip(cmd.robots, team.robots, strict=True)):
        assert isinstance(diag, mobman.RobotDiagnostics)
        assert isinstance(diag.fallback, bool) and isinstance(diag.guarded, bool)
        assert diag.fallbacks == rc.kinematic.fallbacks
        assert diag.guarded_steps == rc.compensation.guarded_steps
        assert diag.guarded == (diag.guarded_steps == 1)
        assert diag.nearest_obstacle is None  # experiment 1: no laser
        ratio = float(np.max(np.abs(cmd.v_ref[i]) / rc.model.velocity_limit))
        assert diag.v_ref_limit_ratio == ratio
    # a later step does not overwrite an earlier command
    kept = copy.deepcopy(cmd)
    later = team.step(team.control_dt, [q + 0.01 for q in qs], vs)
    _same_command(cmd, kept)
    assert later.dt == team.control_dt and later.t == team.control_dt
    assert not np.array_equal(later.x, cmd.x)


def test_reset_zeroes_every_counter_of_the_compensation(team1):
    """After steps that saturate and leave estimates at a bound, reset() zeroes every counter
    the summary reports, and the same steps again give the same commands bit for bit."""
    team = team1
    team.reset()
    q, v = _rest(team)
    for rc in team.robots:  # an estimate at its bound from the first step
        rc.compensation.chi_hat[0] = rc.compensation.upper[0]

    def run():
        out = []
        for k in range(30):
            vk = [vi + 0.5 * (k % 2) for vi in v]  # jumps that the envelope clips
            out.append(team.step(k * team.control_dt, q, vk).v_ref)
        return out

    first = run()
    assert any(rc.compensation.saturated_steps for rc in team.robots)
    team.reset()
    for rc in team.robots:
        c = rc.compensation
        assert (c.guarded_steps, c.saturated_steps, c.at_bound_steps, c.nonfinite_steps) == \
            (0, 0, 0, 0)
        c.chi_hat[0] = c.upper[0]
    second = run()
    for a, b in zip(first, second, strict=True):
        for u, w in zip(a, b, strict=True):
            np.testing.assert_array_equal(u, w)
    team.reset()
