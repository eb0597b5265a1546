"""The tip-over envelope of car-like platforms (mobman.control.tip_over) as numerics:

- its limits against a hand computation from the wheels' positions in the MuJoCo scene and
  Pinocchio's centre of mass;
- a command within every bound passes unchanged (the same array), a step in speed is ramped;
- a closed loop on MuJoCo: commands at full speed and full steering lock, the speed reversed
  every second (a tricycle whose centre of mass is close above its rear axle lifts its front
  wheel when it speeds up at full servo effort), keep the robot upright, and the measured
  lateral and forward accelerations stay under the thresholds; without the envelope the same
  commands tip it over (``pytest -m slow``).
"""

from __future__ import annotations

import math
import sys

import numpy as np
import pinocchio as pin
import pytest

import mobman
from mobman.control.formation import Formation
from mobman.control.tip_over import SAFETY_FACTOR, TipOverEnvelope
from mobman.experiments.build import build_simulation
from mobman.experiments.scenario import Scenario
from mobman.robots.stability import GRAVITY_M_S2, tip_over_limits, wheel_track
from tests.conftest import EXAMPLES


def _q(model, x=0.0, y=0.0, yaw=0.0):
    q = np.array(model.home, dtype=float)
    q[:3] = (x, y, yaw)
    return q


def test_the_limits_are_those_of_the_wheels_and_the_centre_of_mass_by_hand():
    m = mobman.load_robot("kinova-carlike")
    q = _q(m, 3.0, -1.0, 0.7)  # the platform's pose does not matter
    c = pin.centerOfMass(m.model, m.model.createData(), _q(m))
    xc, yc, h = float(c[0]), float(c[1]), float(c[2])
    b2, L, g = wheel_track(m) / 2, m.platform.wheelbase, GRAVITY_M_S2
    lim = tip_over_limits(m, q)
    np.testing.assert_allclose(lim.com, c, atol=1e-12)
    # the tricycle (0, +-b/2), (L, 0): speeding up tips it over the rear axle; sideways, over
    # the edge from a rear wheel to the front wheel at the centre of mass's x
    assert lim.forward == pytest.approx(g * xc / h, rel=1e-12)
    side = b2 * (1.0 - xc / L) - abs(yc)
    assert lim.lateral == pytest.approx(g * side / h, rel=1e-12)
    # with the safety factor every bound shrinks by it
    shrunk = tip_over_limits(m, q, SAFETY_FACTOR)
    assert shrunk.lateral == pytest.approx(lim.lateral / SAFETY_FACTOR, rel=1e-12)
    # the arm's configuration moves the centre of mass, and the limits with it
    q2 = _q(m)
    q2[m.nq_p + 1] += 1.0
    assert tip_over_limits(m, q2).forward != pytest.approx(lim.forward)


def test_commands_within_the_bounds_pass_unchanged_and_a_speed_step_is_ramped():
    kin, paper = mobman.load_robot("kinova-carlike"), mobman.load_robot("paper")
    env = TipOverEnvelope([paper, kin])
    assert env.robots == [1]
    qs, vs = [_q(paper), _q(kin)], [np.zeros(paper.nv), np.zeros(kin.nv)]
    a_cent, a_lo, a_hi, _, rate = env.limits(1, qs[1])
    dt = 0.01
    small = [np.full(paper.nv, 0.5), np.zeros(kin.nv)]
    small[1][0] = 0.5 * a_hi * dt
    out = env.apply(qs, vs, small, dt)
    assert out[0] is small[0] and out[1] is small[1] and env.active_steps == 0
    step = [np.zeros(paper.nv), np.zeros(kin.nv)]
    step[1][0] = 1.0
    env.reset()  # from the measured speed again
    u = []
    for _ in range(20):
        out = env.apply(qs, vs, step, dt)
        u.append(out[1][0])
    np.testing.assert_allclose(np.diff(np.concatenate([[0.0], u])), a_hi * dt, rtol=1e-12)
    assert step[1][0] == 1.0  # the caller's array is not written
    # at full steering lock the speed is held to the centripetal bound
    lock = _q(kin)
    lock[3] = kin.platform.max_steer
    env.reset()
    fast = np.zeros(kin.nv)
    fast[0] = -5.0
    moving = np.zeros(kin.nv)
    moving[0] = -1.0
    out = env.apply([qs[0], lock], [vs[0], moving], [np.zeros(paper.nv), fast], dt)
    u_top = math.sqrt(a_cent * kin.platform.wheelbase / math.tan(kin.platform.max_steer))
    # ... at most as fast as the speed may change (slowing down from reverse tips it back)
    assert out[1][0] == pytest.approx(np.clip(-u_top, -1.0 + a_lo * dt, -1.0 + a_hi * dt))
    assert out[1][1] == 0.0


def test_the_speed_range_is_what_apply_lets_through():
    """After ``update`` with the velocities, every command's bounded speed lies in
    ``speed_range``, and commands far beyond either end reach its ends (random steering
    angles, measured and previous speeds)."""
    kin, paper = mobman.load_robot("kinova-carlike"), mobman.load_robot("paper")
    env = TipOverEnvelope([paper, kin])
    rng = np.random.default_rng(3)
    dt = 0.01
    assert np.all(np.isinf(env.speed_range[0]))
    for _ in range(40):
        q = _q(kin)
        q[3] = rng.uniform(-1.0, 1.0) * kin.platform.max_steer
        v = np.zeros(kin.nv)
        v[0] = rng.uniform(-1.0, 1.0)
        qs, vs = [_q(paper), q], [np.zeros(paper.nv), v]
        bounded = []
        for u_c in (-1e3, rng.uniform(-2.0, 2.0), 1e3):
            env.update(qs, vs, dt)
            lo, hi = env.speed_range[1]
            prev = env._prev[1]
            cmd = np.zeros(kin.nv)
            cmd[0] = u_c
            bounded.append(env.apply(qs, vs, [np.zeros(paper.nv), cmd], dt)[1][0])
            env._prev[1] = prev  # the same step again
            assert lo - 1e-12 <= bounded[-1] <= hi + 1e-12
        assert bounded[0] == pytest.approx(lo, abs=1e-12)
        assert bounded[2] == pytest.approx(hi, abs=1e-12)
        env.reset()


# ---------------------------------------------------------------------- closed loop, MuJoCo
class _Script:
    """Stands in for the kinematic layer: the platform's (u, steering rate) from ``f(t)``."""

    name = "script"

    def __init__(self, model, f):
        self.model, self.f, self.t, self.fallbacks = model, f, 0.0, 0

    def reset(self) -> None:
        self.t = 0.0

    def compute(self, ks, q, v, task, dt, constraints=()):
        self.t += dt
        out = np.zeros(self.model.nv)
        out[:2] = self.f(self.t)
        return out


def _carlike_alone(f, duration: float):
    """kinova-carlike on MuJoCo with two robots far away (the team needs three), driven by
    ``f``; no avoidance, governor or envelope supervisor (the commands are the test)."""
    names = ["kinova-carlike", "paper", "paper"]
    spots = [(0.0, 0.0), (8.0, 8.0), (-8.0, 8.0)]
    models = [mobman.load_robot(n) for n in names]
    x0 = np.concatenate([m.kinematics(_q(m, x, y)).h for m, (x, y) in zip(models, spots,
                                                                             strict=True)])
    hand = Formation(3).handedness_of(x0)
    r0 = Formation(3, hand).forward(x0)
    shape = {k: float(v) for k, v in zip(Formation(3).variable_names, r0, strict=True)
             if k not in ("x", "y", "psi")}
    data = {"name": "carlike", "duration": duration, "seed": 0,
            "robots": [{"model": n, "label": f"R{i + 1}", "initial": {"x": x, "y": y,
                                                                      "yaw": 0.0}}
                       for i, (n, (x, y)) in enumerate(zip(names, spots, strict=True))],
            "formation": {"handedness": list(hand)},
            "trajectory": {"kind": "line", "start": [float(r0[0]), float(r0[1])],
                           "velocity": [0.0, 0.0], "psi": float(r0[2])},
            "shape": shape, "plant": {"engine": "mujoco"},
            "avoidance": {"enabled": False}, "safety": {"governor": False},
            "envelope": {"enabled": False}, "faults": {"on_breakdown": "continue"},
            "dynamics": {"mode": "fixed", "parameter_error": 0.0}}
    sim = build_simulation(Scenario.from_dict(data, "<carlike>", EXAMPLES))
    from tests.test_safety_filter import _AnyArrangement

    sim.team.formation = _AnyArrangement(sim.team.formation)
    for i, rc in enumerate(sim.team.robots):
        rc.kinematic = _Script(rc.model, f if i == 0 else (lambda t: (0.0, 0.0)))
    return sim


def _tilt_log(plant):
    """Hooks the plant's step: the chassis's tilt from upright [rad] of robot 0, per control
    step."""
    body = plant._robots[0]["body"]
    step, tilt = plant.step, []

    def stepped(v_refs, t: float, duration: float) -> None:
        step(v_refs, t, duration)
        tilt.append(math.acos(min(1.0, float(plant.data.xmat[body][8]))))

    plant.step = stepped
    return tilt


def _reversing(t: float) -> tuple[float, float]:
    """Full speed backward for a second, then forward, the steering driven to its lock."""
    return (-1.0 if t < 1.0 else 1.0), 1.0


@pytest.mark.parametrize("bounded", [True, pytest.param(False, marks=pytest.mark.slow)])
def test_full_lock_full_speed_reversals_keep_the_tricycle_upright(bounded, monkeypatch):
    """Bounded, the robot stays upright and the measured accelerations stay under the
    thresholds; without the envelope the same commands tip it over."""
    import mujoco

    if not bounded:
        monkeypatch.setattr(TipOverEnvelope, "apply", lambda self, q, v, v_c, dt: v_c)
    sim = _carlike_alone(_reversing, 1.6 if bounded else 2.5)
    plant, m = sim.plant, sim.team.models[0]
    # the support polygon is the plant's: its wheels' floor contacts
    mm, d = plant.model, plant.data
    mujoco.mj_forward(mm, d)
    chassis = plant._robots[0]["body"]
    R, p0 = d.xmat[chassis].reshape(3, 3), d.xpos[chassis]
    wheels = {}
    for w in ("wl", "wr", "wf"):
        b = mujoco.mj_name2id(mm, mujoco.mjtObj.mjOBJ_BODY, f"r0_{w}")
        wheels[w] = R.T @ (d.xpos[b] - p0)
    b2, L = wheel_track(m) / 2, m.platform.wheelbase
    np.testing.assert_allclose(wheels["wl"][:2], (0.0, b2), atol=1e-9)
    np.testing.assert_allclose(wheels["wr"][:2], (0.0, -b2), atol=1e-9)
    np.testing.assert_allclose(wheels["wf"][:2], (L, 0.0), atol=1e-6)
    tilt = _tilt_log(plant)
    res = sim.run()
    worst = math.degrees(max(tilt))
    q, v = res.q[0], res.v[0]
    lim = tip_over_limits(m, q[0])
    a_lat = v[:, 0] ** 2 * np.abs(np.tan(q[:, 3])) / L
    a_fwd = np.diff(v[:, 0]) / np.diff(res.t)
    a_cent = sim.team.tip_over.limits(0, q[0])[0]
    print(f"bounded {bounded}: largest tilt {worst:.2f} deg; lateral acceleration "
          f"{a_lat.max():.3f} m/s^2 (bound {a_cent:.3f}, threshold {lim.lateral:.3f}); forward "
          f"{a_fwd.max():.3f} m/s^2 (threshold {lim.forward:.3f})", file=sys.stderr)
    if not bounded:
        assert worst > 30.0  # rolled over
        return
    assert worst < 1.0
    assert a_lat.max() <= a_cent * 1.02  # the servo's speed follows the bounded command
    assert a_lat.max() < lim.lateral / SAFETY_FACTOR
    assert a_fwd.max() < lim.forward
    assert q[:, 3].max() > m.platform.max_steer - 0.01  # at full lock
    assert np.abs(v[:, 0]).max() > 0.85  # at full speed


def test_the_envelope_kernel_gives_the_reference_limits_in_any_arm_configuration():
    """TipOverEnvelope.limits (one compiled kernel) against the NumPy reference
    tip_over_limits with the same safety factor: the centre of mass's offset, and the forward
    and backward accelerations the polygon holds with the turning share of its lateral room."""
    from mobman.control.tip_over import LATERAL_SHARE

    m = mobman.load_robot("kinova-carlike")
    env = TipOverEnvelope([m])
    rng = np.random.default_rng(3)
    lo_j, hi_j = m.model.lowerPositionLimit, m.model.upperPositionLimit
    for _ in range(20):
        q = _q(m)
        arm = slice(m.nq_p, m.nq)
        q[arm] = rng.uniform(np.maximum(lo_j[arm], -3.0), np.minimum(hi_j[arm], 3.0))
        a_cent, a_lo, a_hi, x_c, rate = env.limits(0, q)
        ref = tip_over_limits(m, q, SAFETY_FACTOR)
        a_lat = LATERAL_SHARE * ref.lateral
        room = np.maximum(ref.bounds - np.abs(ref.normals[:, 1]) * a_lat, 0.0)
        fwd, back = ref.normals[:, 0] > 1e-12, ref.normals[:, 0] < -1e-12
        assert x_c == pytest.approx(ref.com[0], abs=1e-12)
        assert a_hi == pytest.approx(np.min(room[fwd] / ref.normals[fwd, 0]), rel=1e-9)
        assert a_lo == pytest.approx(np.max(room[back] / ref.normals[back, 0]), rel=1e-9)
        assert 0.0 <= a_cent <= a_lat + 1e-12 and rate > 0.0
