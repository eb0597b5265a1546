"""The deployed team's layers in one process: the formation node's and the robot nodes' layers
give what :meth:`mobman.TeamController.step` gives, bit for bit, with the safety filter acting
and with the formation acquisition; the safety filter's decentralised form keeps every barrier.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import mobman
from mobman.control.formation.controller import later_prism_references
from mobman.control.safety_filter import SafetyFilter
from mobman.deployment.formation_node import FormationLayers
from mobman.deployment.robot_node import RobotLayers
from mobman.experiments.build import build_simulation, build_team
from mobman.experiments.scenario import load_scenario
from tests.conftest import EXAMPLES

SQUEEZED = ["shape.p=[1.75, 0.5]", "shape.q=[1.2, 0.5]", "shape.times=[0.0, 2.0]",
            "avoidance.enabled=false", "safety.governor=false"]
ACQUIRED = ["acquisition.position_threshold_m=0.5", "acquisition.angle_threshold_rad=0.5"]


class _Both:
    """The team of a simulation, and the same layers as the nodes run them beside it."""

    def __init__(self, team, other) -> None:
        self.team = team
        self.formation_layers = FormationLayers(other)
        self.robot_layers = RobotLayers(other, range(other.n))
        self.held: tuple[int, ...] = ()
        self.filter_steps = 0
        self.worst = 0.0

    def __getattr__(self, name):
        return getattr(self.team, name)

    def step(self, t, q, v, scans=None):
        cmd = self.team.step(t, q, v, scans)
        qs, vs = list(q), list(v)
        readings = {i: None if scans is None else scans[i] for i in range(len(qs))}
        clearance = self.robot_layers.observe(qs, readings)
        ref = self.formation_layers.step(t, qs, clearance, self.held)
        assert np.array_equal(ref.arrays["x_d"], cmd.x_d)
        assert np.array_equal(ref.arrays["x_d_dot"], cmd.x_d_dot)
        out = self.robot_layers.step(t, qs, vs, readings, ref.arrays["x_d"], ref.arrays["x_d_dot"],
                               float(ref.fields["sigma"]), observed=clearance)
        self.held = tuple(i for i, o in enumerate(out) if o["held"])
        for o, v_ref in zip(out, cmd.v_ref, strict=True):
            self.worst = max(self.worst, float(np.max(np.abs(o["v_ref"] - v_ref))))
        self.filter_steps += bool(cmd.safety_filter is not None and cmd.safety_filter.active)
        return cmd


@pytest.mark.parametrize("sets, acting", [(SQUEEZED, "filter"), (ACQUIRED, "acquisition")])
def test_node_layers_give_the_team_step_bit_for_bit(sets, acting):
    sc = load_scenario(EXAMPLES / "paper_experiment1.toml", ["duration=3", *sets])
    sim = build_simulation(sc)
    both = _Both(sim.team, build_team(sc))
    sim.team = both
    sim.run()
    assert both.worst == 0.0
    if acting == "filter":
        assert both.filter_steps > 100  # the filter acted most of the run
    else:
        acq = both.formation_layers.team.acquisition
        assert acq.acquisition_time_s > 0 and acq.acquisition_time_s == \
            both.team.acquisition.acquisition_time_s


def _q(model, x, y, yaw):
    q = model.neutral()
    q[:3] = (x, y, yaw)
    return q


def _rate(f, q, z, v, i, j):
    """(d h_ij/dt through the commands z, h_ij less the lag term, the gap) of robots i, j."""
    d = np.array(q[i][:2]) - np.array(q[j][:2])
    dist = float(np.hypot(*d))
    n = d / dist
    gap = dist - f.radii[i] - f.radii[j] - f.margin

    def along(k, w, sign):
        c, s = math.cos(q[k][2]), math.sin(q[k][2])
        vel = np.array([c * w[0] - s * w[1], s * w[0] + c * w[1]]) if f.omni[k] else \
            np.array([c * w[0], s * w[0]])
        return sign * float(n @ vel)

    meas = along(i, v[i], 1.0) + along(j, v[j], -1.0)
    return (along(i, z[i], 1.0) + along(j, z[j], -1.0), gap - f.response_s * max(0.0, -meas),
            gap)


def test_decentralised_filters_keep_every_pair_barrier():
    """Random crowded teams of unicycles and omni platforms at random commands and velocities:
    each robot's filter alone (its share of every pair's barrier) gives commands that keep
    every pair's barrier, as the team-level filter does, wherever no barrier is violated
    already; one filter over every robot is the team-level filter exactly."""
    models = [mobman.load_robot("paper"), mobman.load_robot("panda-omni")]
    rng = np.random.default_rng(5)
    checked = acted = 0
    for _ in range(200):
        n = int(rng.integers(3, 7))
        team = [models[int(k)] for k in rng.integers(0, 2, size=n)]
        f = SafetyFilter(team, margin=0.05, rate=1.0, response_s=0.3)
        q = [_q(m, *rng.uniform(-1.2, 1.2, size=2), rng.uniform(-math.pi, math.pi))
             for m in team]
        lims = [m.velocity_limit for m in team]
        v_c = [rng.uniform(-1, 1, size=m.nv) * lim for m, lim in zip(team, lims, strict=True)]
        v = [rng.uniform(-0.5, 0.5, size=m.nv) * lim for m, lim in
             zip(team, lims, strict=True)]
        whole, _ = f.filter(q, v_c, v)
        same, _ = f.filter(q, v_c, v, own=range(n))
        assert all(np.array_equal(a, b) for a, b in zip(whole, same, strict=True))
        z, overlap = [], []
        for i in range(n):
            alone = [v_c[k] if k == i else None for k in range(n)]
            out, st = f.filter(q, alone, v, own=[i])
            acted += st.active
            z.append(out[i])
            overlap.append(st.min_barrier < 0)
        for i in range(n):
            for j in range(i + 1, n):
                for cmds in (whole, z):
                    rate, h, gap = _rate(f, q, cmds, v, i, j)
                    if overlap[i] or overlap[j] or gap >= f._reach_pair:
                        # a barrier of theirs already violated: its QP takes the least
                        # violation of all (the slack); too far: not checked
                        continue
                    checked += 1
                    assert rate >= -f.rate * h - 1e-6, (i, j, rate, h, cmds is z)
    assert checked > 100 and acted > 50


@pytest.mark.parametrize("jacobian_at", ["actual", "desired"])
def test_later_prisms_controllers_give_eq7_bit_for_bit(jacobian_at):
    """Each later prism's controller, from the first prism's references and its own prism's
    variables, gives the formation controller's x_d and x_d_dot (eq. 7) for every robot of
    the ten-robot example, at perturbed configurations and along the trajectory."""
    sc = load_scenario(EXAMPLES / "ten_robots.toml", [f'formation.jacobian_at="{jacobian_at}"'])
    team = build_team(sc)
    rng = np.random.default_rng(1)
    q0 = team.initial_configurations()
    for _ in range(30):
        qs = [q + rng.normal(scale=0.05, size=q.shape) for q in q0]
        x = np.array([m.kinematics(q).h for m, q in zip(team.models, qs, strict=True)])
        s = team.plan.sample(float(rng.uniform(0, 20)))
        cmd = team.formation.compute(s.r_d, s.r_d_dot, x)
        for upto in (3, 6, team.n - 1):
            x_d = np.full((team.n, 3), np.nan)
            x_d_dot = np.full(3 * team.n, np.nan)
            x_d[:3] = cmd.x_d.reshape(-1, 3)[:3]
            x_d_dot[:9] = cmd.x_d_dot[:9]
            later_prism_references(team.formation, upto, x, s.r_d, s.r_d_dot, x_d, x_d_dot)
            k = 3 * (upto + 1)
            assert np.array_equal(x_d.ravel()[:k], cmd.x_d[:k])
            assert np.array_equal(x_d_dot[:k], cmd.x_d_dot[:k])
            assert np.isnan(x_d_dot[k:]).all()  # nothing beyond the last robot asked for
