"""The safety filter (control barrier functions on the platforms' commands) as a guarantee.

- its quadratic program against closed forms: two unicycles head on, an omni platform sliding
  into a wall, the filter exactly inactive when clearances are large, a measured velocity
  moving away from its command, a car-like platform that cannot speed up this step;
- adversarial closed loops: random teams of 3-10 heterogeneous bundled robots whose kinematic
  layer is replaced by commands at the velocity limits (half the time aimed at a cylinder in
  the middle of the team, where the others are), 60 s on the reduced plant and on MuJoCo
  (``pytest -m slow``; short runs in the default suite): no footprint ever overlaps a
  team-mate's or the cylinder's, and MuJoCo logs no contact;
- the scenarios that collide under the paper's pure scheme run without contact with the filter
  alone (no avoidance, no governor).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import mobman
from mobman import cli
from mobman.control.formation import Formation
from mobman.control.safety_filter import SafetyFilter
from mobman.errors import FormationError
from mobman.experiments.build import build_simulation
from mobman.experiments.scenario import Scenario, load_scenario
from mobman.robots.catalog import BUNDLED
from mobman.world.safety import footprint_gaps
from tests.conftest import EXAMPLES


def _q(model, x, y, yaw):
    q = model.neutral()
    q[:3] = (x, y, yaw)
    return q


def test_far_apart_the_commands_pass_unchanged():
    paper = mobman.load_robot("paper")
    f = SafetyFilter([paper] * 3, margin=0.05, rate=1.0)
    q = [_q(paper, 0, 0, 0), _q(paper, 5, 0, math.pi), _q(paper, 0, 5, 0)]
    v = [paper.velocity_limit.copy() for _ in range(3)]
    out, state = f.filter(q, v)
    assert all(a is b for a, b in zip(out, v, strict=True)) and not state.active


def test_two_unicycles_head_on_share_the_braking():
    """Head on at full speed, 0.3 m apart (footprints 0.3 m): the barrier row is
    u_1 + u_2 <= rate h, the least change of equal weights brakes both alike."""
    paper = mobman.load_robot("paper")
    f = SafetyFilter([paper] * 2, margin=0.05, rate=1.0)
    gap = 0.3
    d = 2 * paper.footprint_radius + gap
    q = [_q(paper, 0, 0, 0), _q(paper, d, 0, math.pi)]
    u = float(paper.velocity_limit[0])
    v = [np.r_[u, 0.2, np.zeros(paper.n_arm)], np.r_[u, -0.1, np.zeros(paper.n_arm)]]
    out, state = f.filter(q, v)
    h = gap - 0.05
    assert state.active and state.min_barrier == pytest.approx(h)
    assert out[0][0] + out[1][0] == pytest.approx(h, abs=1e-7)  # on the barrier
    assert out[0][0] == pytest.approx(h / 2, abs=1e-7) and out[1][0] == pytest.approx(h / 2,
                                                                                       abs=1e-7)
    assert out[0][1] == 0.2 and out[1][1] == -0.1  # turning is left alone
    assert v[0][0] == u  # the input is not written into


def test_an_omni_platform_slides_along_a_wall_instead_of_into_it():
    """An omni platform 0.2 m from a box, commanded diagonally into it: the normal component is
    cut to rate h, the tangential one kept."""
    panda = mobman.load_robot("panda-omni")
    paper = mobman.load_robot("paper")
    r = panda.footprint_radius
    boxes = np.array([[0.0, r + 0.2 + 0.5, 0.0, 4.0, 1.0]])  # its near face 0.2 m ahead in +y
    f = SafetyFilter([panda, paper], margin=0.05, rate=2.0, boxes=boxes)
    q = [_q(panda, 0, 0, 0), _q(paper, 0, -5, 0)]
    lim = panda.velocity_limit
    v0 = np.zeros(panda.nv)
    v0[:2] = (0.8 * lim[0], 0.8 * lim[1])  # forward is +x, lateral +y
    out, state = f.filter(q, [v0, np.zeros(paper.nv)])
    h = 0.2 - 0.05
    assert state.active
    assert out[0][1] == pytest.approx(2.0 * h, abs=1e-7)
    assert out[0][0] == pytest.approx(v0[0], abs=1e-7)


def test_a_velocity_moving_away_from_its_command_is_allowed_for():
    """A unicycle 0.1 m from a cylinder, facing it. Its measured speed lags toward the command
    sent: only the lag term counts. Its measured speed moves away from the command sent (a
    wheel without grip, a push): the barrier is taken smaller by that departure over the rate,
    and the departure fades with ``response_s``."""
    paper = mobman.load_robot("paper")
    r = paper.footprint_radius
    circles = np.array([[r + 0.1 + 0.2, 0.0, 0.2]])
    f = SafetyFilter([paper, paper], margin=0.05, rate=1.0, response_s=0.3, circles=circles)
    q = [_q(paper, 0, 0, 0), _q(paper, 0, -5, 0)]
    rest = np.zeros(paper.nv)

    def cmd(u):
        v = np.zeros(paper.nv)
        v[0] = u
        return v

    def speed(u):  # the filtered forward speed of robot 1 commanded at full speed
        out, _ = f.filter(q, [cmd(1.0), rest], [cmd(u), rest], dt=0.01)
        return float(out[0][0])

    f.filter(q, [cmd(0.0), rest], [cmd(0.05), rest], dt=0.01)  # sent 0, measured 0.05
    h = 0.1 - 0.05 - 0.3 * 0.04
    assert speed(0.04) == pytest.approx(h, abs=1e-7)  # lagging toward 0: no departure
    f.reset()
    f.filter(q, [cmd(0.0), rest], [cmd(0.0), rest], dt=0.01)  # sent 0, measured 0
    e = 0.02
    h = 0.1 - 0.05 - 0.3 * e
    assert speed(e) == pytest.approx(h - e, abs=1e-7)  # moving away from 0: less by e / rate
    sent = h - e
    # the next step the speed lags toward what was sent: the departure fades
    u = 0.022
    assert e < u < sent
    h = 0.1 - 0.05 - 0.3 * u
    assert speed(u) == pytest.approx(h - e * math.exp(-0.01 / 0.3), abs=1e-7)


def test_a_platform_that_cannot_speed_up_is_not_asked_to_make_room():
    """An omni platform closes in from behind on a car-like one commanded away at full speed.
    Counting on that speed, the filter lets the omni platform close in; with the car-like
    platform's speed range this step (its tip-over envelope lets it speed up by a_hi dt only)
    the omni platform gives way: the least change with the car-like speed at its bound."""
    car = mobman.load_robot("kinova-carlike")
    panda = mobman.load_robot("panda-omni")
    f = SafetyFilter([car, panda], margin=0.05, rate=1.0, response_s=0.0)
    gap = 0.25
    q = [_q(car, 0, 0, 0), _q(panda, -(car.footprint_radius + panda.footprint_radius + gap), 0,
                               0)]
    v_car, v_panda = np.zeros(car.nv), np.zeros(panda.nv)
    v_car[0], v_panda[0] = 1.0, 0.8
    rest = [np.zeros(car.nv), np.zeros(panda.nv)]
    out, state = f.filter(q, [v_car, v_panda], rest)
    assert not state.active and out[1] is v_panda  # 1.0 - 0.8 >= -rate h
    speed = np.array([[-0.02, 0.02], [-math.inf, math.inf]])
    out, state = f.filter(q, [v_car, v_panda], rest, speed=speed)
    h = gap - 0.05
    assert state.active and out[1][0] == pytest.approx(0.02 + h, abs=1e-7)
    assert out[0][0] == pytest.approx(0.02, abs=1e-7)  # the highest it can be given


# ---------------------------------------------------------------------- adversarial loops
class _Adversary:
    """Stands in for a robot's kinematic layer: commands at the velocity limits, in segments of
    0.3-1.5 s, either at random or driving the platform at a point (the team's middle)."""

    name = "adversary"

    def __init__(self, model, target, rng, arms=True):
        self.model, self.target, self.rng, self.arms = model, np.asarray(target), rng, arms
        self.fallbacks = 0
        self._until = -1.0
        self._t = 0.0
        self._mode = 0
        self._v = np.zeros(model.nv)

    def reset(self) -> None:
        self._t, self._until = 0.0, -1.0

    def compute(self, ks, q, v, task, dt, constraints=()):
        self._t += dt
        lim = self.model.velocity_limit
        if self._t >= self._until:
            self._until = self._t + self.rng.uniform(0.3, 1.5)
            self._mode = int(self.rng.integers(2))
            self._v = lim * self.rng.choice([-1.0, 1.0], size=lim.shape)
            if not self.arms:
                self._v[self.model.nv_p :] = 0.0
        out = self._v.copy()
        if self._mode == 1:  # at the target, full speed
            d = self.target - q[:2]
            c, s = math.cos(q[2]), math.sin(q[2])
            fwd, left = c * d[0] + s * d[1], -s * d[0] + c * d[1]
            if self.model.platform.kind == "omni":
                nrm = math.hypot(fwd, left) or 1.0
                out[0], out[1] = lim[0] * fwd / nrm, lim[1] * left / nrm
            else:
                out[0] = lim[0] * math.copysign(1.0, fwd)
                if self.model.platform.kind == "unicycle":
                    out[1] = lim[1] * math.copysign(1.0, left * fwd)
        return out


class _AnyArrangement:
    """The formation controller, holding its last command when the adversary mirrors or flattens
    a prism (the formation is not what these runs test)."""

    def __init__(self, controller):
        self._controller, self._last = controller, None

    def __getattr__(self, name):
        return getattr(self._controller, name)

    def compute(self, r_d, r_d_dot, x):
        try:
            self._last = self._controller.compute(r_d, r_d_dot, x)
        except FormationError:
            if self._last is None:
                raise
        return self._last


def _random_team(seed: int, n: int, engine: str = "pinocchio", duration: float = 60.0,
                 gap: float = 0.1, spread: float = 0.9, between: int = 0):
    """A random team of n bundled robots around a cylinder at the origin, at least ``gap`` [m]
    apart (footprints) and from the cylinder, in a square of half side ``spread sqrt(n)`` [m];
    ``between`` more obstacles (cylinders and boxes) where two neighbours leave room for one
    between them."""
    rng = np.random.default_rng(seed)
    bundled = sorted(BUNDLED)
    names = [bundled[k] for k in rng.integers(len(bundled), size=n)]
    models = [mobman.load_robot(nm) for nm in names]
    cyl = 0.25
    spots: list[tuple[float, float, float]] = []
    while len(spots) < n:  # platforms around a cylinder, none overlapping
        rad = models[len(spots)].footprint_radius
        x, y = rng.uniform(-spread, spread, 2) * math.sqrt(n)
        ok = math.hypot(x, y) > cyl + rad + gap and all(
            math.hypot(x - a, y - b) > rad + rb + gap for a, b, rb in spots)
        if ok:
            spots.append((x, y, rad))
    obstacles = [{"kind": "cylinder", "center": [0.0, 0.0], "radius": cyl, "height": 0.15}]
    extra = np.random.default_rng(seed + 7)
    placed = [(0.0, 0.0, cyl)]
    for a, b in sorted(((i, j) for i in range(n) for j in range(i + 1, n)),
                       key=lambda ij: math.dist(spots[ij[0]][:2], spots[ij[1]][:2])):
        if len(placed) > between:
            break
        (xa, ya, ra), (xb, yb, rb) = spots[a], spots[b]
        room = (math.dist((xa, ya), (xb, yb)) - ra - rb) / 2 - 0.05
        mx, my = (xa + xb) / 2, (ya + yb) / 2
        if room < 0.08 or any(math.dist((mx, my), s[:2]) < s[2] + room + 0.05 for s in placed) \
                or any(math.dist((mx, my), s[:2]) < s[2] + room + 0.04 for s in spots):
            continue
        size = min(room, 0.3)
        if extra.integers(2):
            obstacles.append({"kind": "cylinder", "center": [mx, my], "radius": size,
                              "height": 0.15})
        else:  # a square box, turned, inside the same disc
            obstacles.append({"kind": "box", "center": [mx, my],
                              "size": [size * 1.4, size * 1.4, 0.15],
                              "yaw": float(extra.uniform(-math.pi, math.pi))})
        placed.append((mx, my, size))
    yaw = rng.uniform(-math.pi, math.pi, n)
    x0 = np.concatenate([m.kinematics(_q(m, sx, sy, th)).h
                         for m, (sx, sy, _), th in zip(models, spots, yaw, strict=True)])
    hand = Formation(n).handedness_of(x0)
    if 0 in hand:
        return None
    r0 = Formation(n, hand).forward(x0)
    names_r = Formation(n).variable_names
    shape = {k: float(v) for k, v in zip(names_r, r0, strict=True)
             if k not in ("x", "y", "psi")}
    data = {
        "name": f"adversarial-{seed}", "duration": duration, "seed": seed,
        "robots": [{"model": nm, "label": f"R{i + 1}",
                    "initial": {"x": sx, "y": sy, "yaw": float(th)}}
                   for i, (nm, (sx, sy, _), th) in enumerate(zip(names, spots, yaw,
                                                                 strict=True))],
        "formation": {"handedness": list(hand)},
        "trajectory": {"kind": "line", "start": [float(r0[0]), float(r0[1])],
                       "velocity": [0.0, 0.0], "psi": float(r0[2])},
        "shape": shape,
        "plant": {"engine": engine},
        # lower than the arms (outside this filter: an arm reaching over a footprint would hit
        # a taller one and shove its platform), as tall as the platforms' bodies
        "environment": {"obstacles": obstacles},
        "avoidance": {"enabled": False},
        "safety": {"governor": False},
        # the adversarial commands drive the arms past their limits, which the envelope
        # supervisor would stop: this is the filter's guarantee alone
        "envelope": {"enabled": False},
        "faults": {"on_breakdown": "continue"},
        "dynamics": {"mode": "fixed", "parameter_error": 0.0},
    }
    sc = Scenario.from_dict(data, f"<adversarial {seed}>", EXAMPLES)
    sim = build_simulation(sc)
    sim.team.formation = _AnyArrangement(sim.team.formation)
    for i, rc in enumerate(sim.team.robots):
        rc.kinematic = _Adversary(rc.model, (0.0, 0.0), np.random.default_rng(seed * 100 + i),
                                  arms=engine != "mujoco")
    return sim


def _worst_gaps(sim, res) -> tuple[float, float]:
    """The smallest gap between two footprints and between a footprint and the cylinder [m]."""
    radii = np.array([m.footprint_radius for m in sim.team.models])
    pairs, gaps = footprint_gaps(res.q, radii, sim.environment)
    mates = [k for k, (_, j) in enumerate(pairs) if not isinstance(j, str)]
    others = [k for k, (_, j) in enumerate(pairs) if isinstance(j, str)]
    return float(gaps[:, mates].min()), float(gaps[:, others].min())


def _platform_contacts(plant) -> dict[str, dict]:
    """Hooks the MuJoCo plant's contact log. Returns the deepest penetration [m] by kind, filled
    as the run goes: ``platform`` (two robots' platform bodies, or a platform body and an
    obstacle: the bodies no arm joint moves, wheels included) and ``arm`` (the rest)."""
    import mujoco

    m, d = plant.model, plant.data
    arm_bodies = {int(m.jnt_bodyid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)])
                  for idx in plant.scene.robots for name in idx.arm_joints}
    by_arm = np.zeros(m.nbody, dtype=bool)
    for b in range(1, m.nbody):  # parents first
        by_arm[b] = by_arm[m.body_parentid[b]] or b in arm_bodies
    owner, role = plant._geom_robot, plant._geom_role
    platform = (owner >= 0) & ~by_arm[m.geom_bodyid]
    found: dict[str, dict] = {"platform": {}, "arm": {}}
    log = plant._log_contacts

    def logged(t: float, *scan) -> None:
        log(t, *scan)
        for k in range(d.ncon):
            g1, g2 = (int(g) for g in d.contact.geom[k])
            a, b = owner[g1], owner[g2]
            robots = a >= 0 and b >= 0 and a != b
            obstacle = (a >= 0 and role[g2] == 1) or (b >= 0 and role[g1] == 1)
            if not (robots or obstacle):
                continue
            mine = [g for g in (g1, g2) if owner[g] >= 0]
            kind = "platform" if all(platform[g] for g in mine) else "arm"
            key = (min(a, b) if robots else max(a, b), max(a, b) if robots else "obstacle")
            found[kind][key] = max(found[kind].get(key, 0.0), -float(d.contact.dist[k]))

    plant._log_contacts = logged
    return found


#: a chassis tilted further than this from upright has rolled over [rad]
TIPPED_RAD = math.radians(30.0)


def _tip_overs(plant) -> dict[int, float]:
    """Hooks the MuJoCo plant's step: the time [s] each robot's chassis first tilts beyond
    :data:`TIPPED_RAD` (its footprint is then no longer a disc on the floor)."""
    tipped: dict[int, float] = {}
    bodies = [r["body"] for r in plant._robots]
    step = plant.step
    cos_tip = math.cos(TIPPED_RAD)

    def stepped(v_refs, t: float, duration: float) -> None:
        step(v_refs, t, duration)
        for i, b in enumerate(bodies):
            if i not in tipped and plant.data.xmat[b][8] < cos_tip:
                tipped[i] = float(t + duration)

    plant.step = stepped
    return tipped


def _adversarial_run(seed: int, n: int, engine: str, duration: float, **team) -> None:
    """A random team of n (``team``: :func:`_random_team`'s options) driven by the adversary
    for ``duration`` s: no footprint overlaps a team-mate's or an obstacle's; on MuJoCo no
    platform touches another or an obstacle."""
    sim = None
    while sim is None:  # a start with a flat prism is drawn again
        sim = _random_team(seed, n, engine=engine, duration=duration, **team)
        seed += 1000
    mujoco = engine == "mujoco"
    found = _platform_contacts(sim.plant) if mujoco else {"platform": {}, "arm": {}}
    tipped = _tip_overs(sim.plant) if mujoco else {}
    res = sim.run()
    assert res.completed, res.stop_reason
    filt = sim.team.safety_filter
    assert filt.active_steps > 0.3 * len(res.t)  # the adversary was a real one
    mates, obstacle = _worst_gaps(sim, res)
    print(f"{n} robots, {engine}, {duration:g} s: smallest gap between footprints "
          f"{mates:.4f} m, to the cylinder {obstacle:.4f} m, filter active "
          f"{filt.active_steps} of {len(res.t)} steps; contacts of platforms "
          f"{len(found['platform'])}, of arms {len(found['arm'])} (deepest "
          f"{max(found['arm'].values(), default=0.0):.4f} m); rolled over: "
          f"{ {sim.team.models[i].name: t for i, t in tipped.items()} }")
    assert mates >= 0.0 and obstacle >= 0.0
    # the tip-over envelope keeps every car-like platform on its wheels
    assert not tipped, {sim.team.models[i].name: t for i, t in tipped.items()}
    assert found["platform"] == {}, found["platform"]


@pytest.mark.parametrize("seed, n, engine, duration", [
    (2, 5, "pinocchio", 10.0),
    (4, 10, "mujoco", 1.5),
])
def test_adversarial_commands_for_seconds_bring_no_footprints_into_contact(seed, n, engine,
                                                                            duration):
    """The default suite's short counterpart of the 60 s runs below."""
    _adversarial_run(seed, n, engine, duration)


@pytest.mark.slow
@pytest.mark.parametrize("engine", ["pinocchio", "mujoco"])
@pytest.mark.parametrize("seed, n", [(1, 3), (2, 5), (3, 7), (4, 10)])
def test_adversarial_commands_for_60_s_never_bring_footprints_into_contact(seed, n, engine):
    """The platforms' commands only on MuJoCo (the arms held: an arm driven into the floor
    lifts and shoves its platform, a push outside what velocity commands answer for). Arms
    reach beyond the footprints and are outside this filter: their contacts are counted, not
    failures."""
    _adversarial_run(seed, n, engine, 60.0)


# ---------------------------------------------------------------------- the pure scheme
@pytest.mark.parametrize("method", ["pinv", "qp"])
def test_the_pure_scheme_with_the_filter_alone_never_touches(tmp_path, method):
    """Experiment 1 squeezed to a prism the footprints cannot take, with no avoidance and no
    governor (they collide without the filter, tests/test_safety.py): the filter holds them
    apart, the formation error grows instead."""
    sets = ["duration=12", "analysis.transient_s=3", "shape.p=[1.75, 0.5]",
            "shape.q=[1.2, 0.5]", "shape.times=[0.0, 8.0]", "avoidance.enabled=false",
            "safety.governor=false", f"kinematic.method={method}"]
    out = tmp_path / "run"
    argv = ["run", str(EXAMPLES / "paper_experiment1.toml"), "--out", str(out), "--quiet",
            "--no-plots", "--no-replay", "--allow-incomplete"]
    code = cli.main([*argv, *[a for s in sets for a in ("--set", s)]])
    s = json.loads((out / "summary.json").read_text())
    assert code == 0 and s["safety"]["collisions"] == []
    assert s["safety"]["min_clearance_m"]["robots"] > 0.0
    filt = s["safety"]["filter"]
    assert filt["active_s"] > 1.0 and filt["fallbacks"] == 0
    assert s["task"]["completed"] is False  # the shape was not reached: said so


# ---------------------------------------------------------------------- with and without a laser
EXP2 = EXAMPLES / "paper_experiment2.toml"


def test_without_lasers_the_map_alone_keeps_the_platforms_off_the_obstacles():
    """Experiment 2 with no avoidance, so no laser: the obstacles are known only from the
    scenario's map. The filter holds R1 at its margin before the first cylinder; the team is
    blocked there (nothing steers it round), without contact."""
    from mobman.world.simulation import Simulation

    sc = load_scenario(EXP2, ["duration=30", "avoidance.enabled=false",
                              "safety.blocked_timeout=3"])
    sim = build_simulation(sc)
    assert all(rc.avoidance is None for rc in sim.team.robots)
    assert isinstance(sim, Simulation) and len(sim.team.safety_filter._circles) == 2
    res = sim.run()
    assert not res.completed and "held by the safety filter" in res.stop_reason
    assert "environment.obstacles.0" in res.stop_reason
    radii = np.array([m.footprint_radius for m in sim.team.models])
    _, gaps = footprint_gaps(res.q, radii, sim.environment)
    print(f"no laser: smallest gap {gaps.min():.4f} m")
    assert gaps.min() >= 0.9 * sim.team.safety_filter.margin


def test_with_obstacles_seen_only_by_the_lasers_the_team_keeps_off_them():
    """Experiment 2 past its first obstacle with a filter that has no map (team-mates only):
    the lasers alone see the obstacles, the null-space avoidance steers round them."""
    sc = load_scenario(EXP2, ["duration=26"])
    sim = build_simulation(sc)
    models = sim.team.models
    sim.team.safety_filter = SafetyFilter(models, margin=0.05, rate=1.0, response_s=0.3)
    res = sim.run()
    assert res.completed, res.stop_reason
    radii = np.array([m.footprint_radius for m in models])
    pairs, gaps = footprint_gaps(res.q, radii, sim.environment)
    obstacle = [k for k, (_, j) in enumerate(pairs) if isinstance(j, str)]
    print(f"laser only: smallest gap to an obstacle {gaps[:, obstacle].min():.4f} m")
    assert gaps.min() > 0.0


@pytest.mark.slow
def test_adversarial_commands_six_robots_with_two_carlike_on_mujoco_keep_off_the_cylinder():
    """ur5-unicycle facing the cylinder while its yaw rate is reversed at full effort: the
    reversal rocks it onto a caster and one wheel, the wheel in the air spins, and the platform
    surges forward (up to 0.2 m/s) while commanded backward; the filter allows for the measured
    departure from the command."""
    _adversarial_run(11, 6, "mujoco", 20.0)


@pytest.mark.slow
@pytest.mark.parametrize("seed, n, engine, duration, team", [
    (32, 5, "pinocchio", 60.0, {}),
    (34, 7, "pinocchio", 30.0, {}),
    (41, 5, "mujoco", 20.0, {"gap": 0.02, "spread": 0.6}),
    (52, 8, "pinocchio", 30.0, {"between": 3, "spread": 1.2}),
])
def test_adversarial_commands_in_other_random_teams_bring_no_footprints_into_contact(
        seed, n, engine, duration, team):
    """Teams the tests above do not draw: with car-like platforms an omni one closes in on
    from behind (seeds 32 and 34), packed 0.02 m apart at the start (41), with obstacles
    between team-mates (52)."""
    _adversarial_run(seed, n, engine, duration, **team)


def test_a_robot_the_solver_leaves_within_round_off_is_not_held_back():
    """Two unicycles head on and a third within reach of both, drifting away: the QP over the
    three returns the third's command within the solver's round-off; it passes bit for bit
    and is not among the robots held back (the safety governor waits only for those)."""
    paper = mobman.load_robot("paper")
    f = SafetyFilter([paper] * 3, margin=0.05, rate=1.0)
    d = 2 * paper.footprint_radius + 0.3
    q = [_q(paper, 0, 0, 0), _q(paper, d, 0, math.pi), _q(paper, 0.5 * d, 1.2, math.pi / 2)]
    u = float(paper.velocity_limit[0])
    v = [np.r_[u, 0.0, np.zeros(paper.n_arm)], np.r_[u, 0.0, np.zeros(paper.n_arm)],
         np.r_[0.3, 0.1, np.zeros(paper.n_arm)]]
    out, state = f.filter(q, v)
    assert state.active and state.robots == (0, 1)
    assert out[2] is v[2]


def test_a_change_below_the_held_share_changes_the_command_but_holds_no_robot():
    """A command the barrier trims by less than HELD_SHARE of the limit is trimmed (the
    guarantee), and the robot is not held back (no stop of the trajectory for it)."""
    from mobman.control.safety_filter import HELD_SHARE

    paper = mobman.load_robot("paper")
    f = SafetyFilter([paper] * 2, margin=0.05, rate=1.0, response_s=0.0)
    gap = 0.3
    d = 2 * paper.footprint_radius + gap
    q = [_q(paper, 0, 0, 0), _q(paper, d, 0, math.pi)]
    h = gap - 0.05
    lim = float(paper.velocity_limit[0])
    over = 0.5 * HELD_SHARE * lim  # u_1 + u_2 = rate h + over: each trimmed by over / 2
    v = [np.r_[h / 2 + over / 2, 0.0, np.zeros(paper.n_arm)],
         np.r_[h / 2 + over / 2, 0.0, np.zeros(paper.n_arm)]]
    out, state = f.filter(q, v)
    assert state.active and state.robots == ()
    assert out[0][0] + out[1][0] == pytest.approx(h, abs=1e-9)
    assert state.change == pytest.approx(over / 2 / lim, rel=1e-6)
