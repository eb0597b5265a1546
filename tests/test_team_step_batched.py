"""The team step's batched pieces: the kinematics pass into buffers, eq. 18's kernel, the
envelope's one-kernel checks against the per-robot rules, the step's memory, the light import.
"""

from __future__ import annotations

import math
import subprocess
import sys
import tracemalloc

import numpy as np
import pytest

from mobman.control.envelope import EnvelopeSettings, EnvelopeSupervisor
from mobman.control.kinematic.secondary import SecondaryObjectives
from mobman.robots.catalog import load_robot


@pytest.mark.parametrize("name", ["paper", "panda-omni", "kinova-carlike"])
def test_kinematics_into_is_kinematics_bitwise(name) -> None:
    robot = load_robot(name)
    rng = np.random.default_rng(3)
    h, J = np.empty(3), np.empty((3, robot.nv))
    for _ in range(5):
        q = robot.neutral() + rng.uniform(-0.3, 0.3, robot.nq)
        ref = robot.kinematics(q)
        got = robot._kinematics_into(q, h, J)
        assert got.h is h and got.J is J
        assert h.tobytes() == ref.h.tobytes() and J.tobytes() == ref.J.tobytes()
        assert got.w == ref.w


@pytest.mark.parametrize("scale", [1.0, 0.5, 0.0])
def test_joint_pull_kernel_is_the_numpy_expression(scale) -> None:
    robot = load_robot("paper")
    rng = np.random.default_rng(4)
    theta_d = rng.uniform(-1, 1, robot.n_arm)
    sec = SecondaryObjectives(robot, theta_d, k_v=rng.uniform(0.5, 2.0, robot.n_arm))
    q = robot.neutral() + rng.uniform(-0.5, 0.5, robot.nq)
    platform = np.array([0.1, -0.2])[: robot.nv_p]
    got = sec.compute(q, platform, None, scale).copy()
    ref = np.empty(robot.nv)
    ref[: robot.nv_p] = platform
    ref[robot.nv_p :] = sec.k_v * (theta_d - q[robot.nq_p :])
    if scale != 1.0:
        ref[robot.nv_p :] *= scale
    assert got.tobytes() == ref.tobytes()
    sec.theta_d = list(theta_d)  # not an array: the NumPy path, the same values
    assert sec.compute(q, platform, None, scale).tobytes() == ref.tobytes()


class _Reference:
    """The envelope's per-robot rules (module doc of mobman.control.envelope), in Python."""

    def __init__(self, s, limits, lower, upper, n_params, bound):
        self.s, self.limits, self.lower, self.upper = s, limits, lower, upper
        self.n_params, self.bound = n_params, bound
        self.over_v = [np.zeros(len(x)) for x in limits]
        self.over_e = [np.zeros(len(x)) for x in limits]
        self.ab_t = np.zeros(len(limits))
        self.e0 = None

    @staticmethod
    def _advance(timer, j, over, dt, hold):
        if over:
            timer[j] += dt
            return timer[j] >= hold - 1e-12
        if timer[j] > 0.0:
            timer[j] = max(timer[j] - dt / 3.0, 0.0)
        return False

    def check(self, dt, qs, vs, vcs, at_bound, nonfinite, r_tilde):
        s = self.s
        e = np.abs(r_tilde)
        if self.e0 is None:
            self.e0 = e.copy()
        for i in range(len(qs)):
            lim = self.limits[i]
            if nonfinite[i] or not np.all(np.isfinite(vcs[i])):
                return ("non_finite", i)
            first = -1
            for j in range(len(vs[i])):
                if self._advance(self.over_v[i], j, abs(vs[i][j]) > s.velocity_ratio * lim[j],
                                 dt, s.hold_s) and first < 0:
                    first = j
            if first >= 0:
                return ("velocity", i, first)
            for j in range(len(vs[i])):
                c = min(max(vcs[i][j], -lim[j]), lim[j])
                if self._advance(self.over_e[i], j,
                                 abs(c - vs[i][j]) > s.velocity_error_ratio * lim[j], dt,
                                 s.velocity_error_hold_s) and first < 0:
                    first = j
            if first >= 0:
                return ("velocity_error", i, first)
            m = s.joint_limit_margin
            bad = [j for j in range(len(qs[i]))
                   if qs[i][j] < self.lower[i][j] - m or qs[i][j] > self.upper[i][j] + m]
            if bad:
                return ("joint_limit", i, bad[0])
            if at_bound[i] > s.at_bound_fraction * self.n_params[i]:
                self.ab_t[i] += dt
                if self.ab_t[i] >= s.at_bound_s:
                    return ("estimates_at_bound", i)
            else:
                self.ab_t[i] = 0.0
        grown = e - self.e0
        k = int(np.argmax(grown - self.bound))
        if grown[k] > self.bound[k]:
            return ("formation_error", k)
        return None


@pytest.mark.parametrize("seed", range(6))
def test_envelope_kernel_follows_the_per_robot_rules(seed) -> None:
    rng = np.random.default_rng(seed)
    n, dt = 4, 0.01
    nvs = [int(rng.integers(2, 6)) for _ in range(n)]
    nqs = [nv + 1 for nv in nvs]
    limits = [rng.uniform(0.5, 2.0, nv) for nv in nvs]
    lower = [np.where(rng.random(nq) < 0.5, -1.0, -np.inf) for nq in nqs]
    upper = [-lo for lo in lower]
    n_params = [10 * nv for nv in nvs]
    s = EnvelopeSettings(hold_s=0.05, velocity_error_hold_s=0.05, at_bound_s=0.05,
                         error_m=0.3, error_rad=0.5)
    angles = np.zeros(3 * n, dtype=bool)
    angles[[2, 5]] = True
    sup = EnvelopeSupervisor(s, limits, lower, upper, [[f"v{j}" for j in range(nv)]
                                                     for nv in nvs],
                             [[f"q{j}" for j in range(nq)] for nq in nqs], n_params,
                             [f"R{i}" for i in range(n)], angles, [(3, 2)] * n)
    ref = _Reference(s, limits, lower, upper, n_params, np.where(angles, 0.5, 0.3))
    r0 = rng.uniform(-0.1, 0.1, 3 * n)
    for step in range(300):
        grow = 1.0 + step / 100.0
        qs = [rng.uniform(-1.05, 1.05, nq) for nq in nqs]
        vs = [rng.uniform(-2.6, 2.6, nv) * lim for nv, lim in zip(nvs, limits, strict=True)]
        vcs = [v + rng.normal(0.0, 0.6, len(v)) for v in vs]
        at_bound = [int(rng.integers(0, p + 1)) for p in n_params]
        nonfinite = [bool(rng.random() < 0.002) for _ in range(n)]
        if rng.random() < 0.003:
            vcs[int(rng.integers(n))][0] = math.nan
        r_tilde = r0 * grow
        want = ref.check(dt, qs, vs, vcs, at_bound, nonfinite, r_tilde)
        sup.check(step * dt, dt, qs, vs, vcs, at_bound, nonfinite, r_tilde)
        st = sup.state
        if want is None:
            assert st.status == "ok", (step, st)
            continue
        assert st.status == "stopping" and st.quantity == want[0], (step, st, want)
        if want[0] == "formation_error":
            k = want[1]
            assert st.robot == (-1 if k < 9 else (k - 9) // 3 + 3)
            assert f"r[{k}]" in st.reason
        else:
            assert st.robot == want[1]
            if len(want) == 3:
                assert st.joint == (f"q{want[2]}" if want[0] == "joint_limit"
                                    else f"v{want[2]}")
        for a, b in zip(sup._over_v + sup._over_e, ref.over_v + ref.over_e, strict=True):
            assert np.array_equal(a, b)
        break
    else:
        pytest.fail("the supervisor never tripped")


def test_the_step_keeps_nothing_and_holds_little_at_once() -> None:
    from mobman.experiments.bench_layers import recorded_team, replay

    team, ts, qs, vs = recorded_team(3, 120)
    step = replay(team, ts, qs, vs)
    for _ in range(60):
        step()  # kernels loaded, buffers built
    peaks = np.zeros(50)  # allocated before tracing: the loop itself keeps nothing
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        for k in range(50):
            tracemalloc.reset_peak()
            before = tracemalloc.get_traced_memory()[0]
            cmd = step()
            peaks[k] = tracemalloc.get_traced_memory()[1] - before
            del cmd
        kept = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
    # the step keeps nothing from one call to the next (no list or buffer grows)
    assert kept < 1024, kept
    # at most: its command (the returned arrays and diagnostics) and one robot's Pinocchio
    # results (the Jacobian, three torque regressors) at a time, plus Python's small objects
    cmd = step()
    arrays = [a for a in cmd if isinstance(a, np.ndarray)] + list(cmd.v_ref) + list(cmd.v_c)
    out_bytes = sum(a.nbytes for a in arrays)
    pin_bytes = max(8 * (6 * m.nq + 3 * m.nq * 10 * (m.model.njoints - 1))
                    for m in team.models)
    assert max(peaks) < out_bytes + pin_bytes + 6000 * team.n, (max(peaks), out_bytes,
                                                                 pin_bytes)


def test_import_mobman_loads_no_layer_until_used() -> None:
    code = ("import sys, mobman; heavy = [m for m in ('numba', 'scipy', 'pinocchio', "
            "'qpsolvers', 'mujoco', 'zenoh', 'mobman.control.team') if m in sys.modules]; "
            "print(heavy); assert mobman.TeamController.__name__ == 'TeamController'; "
            "assert 'mobman.control.team' in sys.modules; assert 'load_robot' in dir(mobman); "
            "import mobman.control.kinematic as k; assert 'qpsolvers' not in sys.modules; "
            "assert k.QPController.__name__ == 'QPController'")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize("seed", range(4))
def test_safety_filter_on_the_team_rows_is_the_list_form_bitwise(seed) -> None:
    """The team step's form of the safety filter (the team's padded rows of q, v and v_c)
    gives the list form's commands and state, bit for bit, active or not."""
    from mobman.control.safety_filter import SafetyFilter

    rng = np.random.default_rng(seed)
    names = ["paper", "panda-omni", "kinova-carlike", "paper"]
    models = [load_robot(nm) for nm in names]
    circles = np.array([[0.0, 0.0, 0.3]])
    boxes = np.array([[1.5, -1.0, 0.3, 0.6, 0.4]])
    f_list = SafetyFilter(models, circles=circles, boxes=boxes)
    f_team = SafetyFilter(models, circles=circles, boxes=boxes)
    n = len(models)
    nq_max, nv_max = max(m.nq for m in models), max(m.nv for m in models)
    active = 0
    for k in range(40):
        spread = 1.5 if k % 2 else 8.0  # crowded (mostly active) or spread out
        qs, vs, vcs = [], [], []
        for m in models:
            q = m.neutral()
            q[:3] = (rng.uniform(-spread, spread), rng.uniform(-spread, spread),
                     rng.uniform(-np.pi, np.pi))
            qs.append(q)
            vs.append(rng.uniform(-1, 1, m.nv) * m.velocity_limit)
            vcs.append(rng.uniform(-1, 1, m.nv) * m.velocity_limit)
        Q, V, VC = np.zeros((n, nq_max)), np.zeros((n, nv_max)), np.zeros((n, nv_max))
        for i in range(n):
            Q[i, : len(qs[i])], V[i, : len(vs[i])], VC[i, : len(vcs[i])] = qs[i], vs[i], vcs[i]
        braking = np.where(rng.random((n, 2)) < 0.5, np.inf, rng.uniform(0.5, 3.0, (n, 2)))
        want, st_want = f_list.filter(qs, vcs, vs, braking=braking)
        got, st_got = f_team.filter_team(Q, V, VC, vcs, braking)
        assert st_got == st_want
        active += st_want.active
        for a, b, c in zip(got, want, vcs, strict=True):
            assert a.tobytes() == b.tobytes()
            assert (a is c) == (b is c)
    assert 0 < active < 40  # both kinds of step were compared
    assert (f_team.active_steps, f_team.min_barrier) == (f_list.active_steps,
                                                          f_list.min_barrier)


_TRAJECTORIES = {
    "paper": {},
    "paper-slow": {"x_speed": 0.0, "y_amplitude": 1e-12, "heading_sign": -1.0},
    "line": {"start": [0.3, -1.0], "velocity": [0.2, 0.05]},
    "line-backward": {"start": [0.3, -1.0], "velocity": [-0.2, 0.0], "psi_offset": 0.3},
    "line-psi": {"start": [0.3, -1.0], "velocity": [0.0, 0.0], "psi": 0.7},
}


@pytest.mark.parametrize("case", sorted(_TRAJECTORIES))
def test_plan_sample_is_the_trajectory_and_shape_samples_bitwise(case) -> None:
    """The plan's sample of a built-in trajectory and a constant shape, written straight into
    its arrays, is the concatenation of the two samples; a patched trajectory is called."""
    from mobman.control.planning import PAPER_SHAPE, ConstantShape, FormationPlan, make_trajectory

    kind = case.split("-")[0]
    traj = make_trajectory(kind, **_TRAJECTORIES[case])
    plan = FormationPlan(traj, ConstantShape.from_names(3, **PAPER_SHAPE))
    for t in np.linspace(0.0, 40.0, 17):
        got = plan.sample(float(t))
        c, s = traj.sample(float(t)), plan.shape.sample(float(t))
        assert got.r_d.tobytes() == np.concatenate((c.pose, s.values)).tobytes()
        assert got.r_d_dot.tobytes() == np.concatenate((c.velocity, s.rates)).tobytes()
    if kind == "line":  # a trajectory changed after it was built: the plan follows it
        traj.start[0] += 0.25
        traj.velocity = [0.1, -0.3]
        traj.psi = None
    else:
        traj.x_speed, traj.psi = 0.15, 0.4
    for t in (0.0, 7.5):
        got = plan.sample(t)
        c = traj.sample(t)
        assert got.r_d[:3].tobytes() == c.pose.tobytes()
        assert got.r_d_dot[:3].tobytes() == c.velocity.tobytes()
    traj.sample = lambda t: type(traj).sample(traj, t + 1.0)  # a patched trajectory is called
    assert plan.sample(2.0).r_d.tobytes() == type(traj).sample(traj, 3.0).pose.tobytes() + \
        plan.shape.sample(3.0).values.tobytes()


@pytest.mark.parametrize("case", ["paper", "line-psi"])
@pytest.mark.parametrize("scale", [1.0, 0.37, 0.0])
def test_planning_and_eq7_in_one_kernel_are_the_layers_one_by_one(case, scale) -> None:
    """The team's planning and eq. 7 in one kernel give the plan's sample (its rates times the
    governor's sigma) and the formation controller's command, bit for bit; its errors are the
    controller's; a patched layer is called instead."""
    from mobman.control.planning import make_trajectory
    from mobman.errors import FormationError
    from mobman.experiments.bench_runs import experiment1
    from mobman.experiments.build import build_team

    team = build_team(experiment1(1.0))
    team.plan.centroid = make_trajectory(case.split("-")[0], **_TRAJECTORIES[case])
    rng = np.random.default_rng(5)
    r0 = team.plan.sample(0.0).r_d
    base = team.formation.formation.inverse(r0)
    for t in np.linspace(0.0, 30.0, 7):
        team._x[:] = base + rng.uniform(-0.05, 0.05, base.shape)
        plan, cmd = team._planned_formation(float(t), scale, team._x)
        want = team.plan.sample(float(t))
        want.r_d_dot[:] *= scale
        ref = team.formation.compute(want.r_d, want.r_d_dot, team._x)
        assert plan.r_d.tobytes() == want.r_d.tobytes()
        assert plan.r_d_dot.tobytes() == want.r_d_dot.tobytes()
        for a, b in zip(cmd, ref, strict=True):
            assert a.tobytes() == b.tobytes()
    team._x[:] = 0.0  # coincident end-effectors: eq. 7's own error
    with pytest.raises(FormationError) as got:
        team._planned_formation(1.0, scale, team._x)
    with pytest.raises(FormationError) as want:
        team.formation.compute(team.plan.sample(1.0).r_d, team.plan.sample(1.0).r_d_dot,
                               team._x)
    assert str(got.value) == str(want.value)
    calls = []
    team.formation.compute = lambda *a: calls.append(a) or type(team.formation).compute(
        team.formation, *a)
    team._x[:] = base
    team._planned_formation(1.0, scale, team._x)
    assert len(calls) == 1
    del team.formation.compute  # a method patched on the class is called too
    cls = type(team.plan)
    own = cls.sample
    try:
        cls.sample = lambda self, t: calls.append(t) or own(self, t)
        team._planned_formation(2.0, scale, team._x)
    finally:
        cls.sample = own
    assert calls[-1] == 2.0


def _replayed(team, ts, qs, vs, steps: int) -> list:
    team.reset()
    return [team.step(ts[k], qs[k], vs[k]) for k in range(steps)]


@pytest.mark.parametrize("where", ["instance", "class"])
def test_patched_layers_are_called_and_give_the_fused_paths_numbers(where, monkeypatch):
    """Every layer the step fuses (planning and eq. 7, eq. 18 and eq. 13, the compensation's
    step) is called as a layer once its method is replaced, on the instance or on its class;
    a replacement that passes through gives the fused paths' numbers bit for bit.
    """
    from mobman.control.compensation import DynamicCompensation
    from mobman.control.formation import FormationController
    from mobman.control.kinematic.pinv import PseudoInverseController
    from mobman.control.planning import FormationPlan
    from mobman.experiments.bench_layers import recorded_team

    team, ts, qs, vs = recorded_team(3, 40)
    steps = 30
    fused = _replayed(team, ts, qs, vs, steps)
    calls: dict[str, int] = {}

    def through(name, method):
        def wrapper(*args, **kwargs):
            calls[name] = calls.get(name, 0) + 1
            return method(*args, **kwargs)
        return wrapper

    layers = [("plan", team.plan, FormationPlan, "sample"),
              ("eq7", team.formation, FormationController, "compute")]
    for i, rc in enumerate(team.robots):
        layers += [(f"eq13-{i}", rc.kinematic, PseudoInverseController, "compute"),
                   (f"eq18-{i}", rc.secondary, SecondaryObjectives, "compute"),
                   (f"eq20-{i}", rc.compensation, DynamicCompensation, "compute")]
    if where == "instance":
        for name, obj, _, attr in layers:
            monkeypatch.setattr(obj, attr, through(name, getattr(obj, attr)))
    else:
        for name, _, cls, attr in {(n.split("-")[0], None, c, a): 0
                                   for n, _, c, a in layers}:
            original = getattr(cls, attr)
            monkeypatch.setattr(cls, attr, lambda self, *a, _f=original, _n=name, **k: (
                calls.__setitem__(_n, calls.get(_n, 0) + 1), _f(self, *a, **k))[1])
    layered = _replayed(team, ts, qs, vs, steps)
    monkeypatch.undo()
    expect = {name: steps for name, *_ in layers} if where == "instance" else \
        {"plan": steps, "eq7": steps, "eq13": 3 * steps, "eq18": 3 * steps, "eq20": 3 * steps}
    # every step calls each layer (planning once more: the acquisition's start samples it)
    assert calls.keys() == expect.keys()
    assert all(calls[k] == v for k, v in expect.items() if k != "plan")
    assert calls["plan"] >= steps
    for a, b in zip(fused, layered, strict=True):
        for field in ("x", "x_d", "x_d_dot", "r", "r_d", "r_d_dot", "r_tilde"):
            assert np.array_equal(getattr(a, field), getattr(b, field)), field
        for u, w in zip(a.v_ref + a.v_c, b.v_ref + b.v_c, strict=True):
            assert np.array_equal(u, w)
        assert a.robots == b.robots and a.governor == b.governor
        assert a.envelope == b.envelope and a.safety_filter == b.safety_filter
