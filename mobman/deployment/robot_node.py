"""The robot node: one or several robots' layers below formation control, in their own process.

Per hosted robot, every control step, what :meth:`mobman.TeamController.step` does for it,
through the same functions: its laser and nearest team-mate (eq. 16-17, the team-mates'
footprints from the measured configurations), the secondary objectives (eq. 18) and the
kinematic controller (eq. 13 or the QP; :func:`mobman.control.team.kinematic_command`), the
safety filter (:mod:`mobman.control.safety_filter`) on the hosted robots' commands, the
adaptive compensation (eq. 20, 25); then the envelope checks of its robots
(:mod:`mobman.control.envelope`; the formation-error check is the formation node's). Once the
node's supervisor trips, or the plant node relays a team stop (a lost node, another node's
trip), its robots follow the envelope supervisor's controlled stop.

The safety filter: a node hosting every robot runs the team-level filter, exactly as a single
process; a node hosting fewer runs its decentralised form (barrier certificates): its robots'
barriers with the obstacles and with each other in full, and with each team-mate of another
node its share of the pair's barrier, from the team-mates' measured positions and velocities
in the ``state`` frame (their commands are not known here). The two sides' shares add up to
the pair's barrier, so the team keeps every barrier as the team-level filter does, more
cautiously (a robot brakes for its share even when its team-mate would have braked for it).

The loop, in lock-step with the plant's clock: the plant node's bundle of step k arrives (its
``state`` frame and the formation node's ``reference`` frames that came by then, relayed
unchanged: one frame, one wake-up per step); the node takes the newest measurement and the
newest reference deliverable at ``t_k`` and, if there is no reference of step k (late, lost,
or not yet deliverable after the link's latency), holds the last reference it used (counted:
``late``); it publishes its ``command`` of step k.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from mobman.control.avoidance.scan import Scan
from mobman.control.avoidance.teammates import nearest_teammates
from mobman.control.envelope import EnvelopeSupervisor
from mobman.control.formation.controller import later_prism_references
from mobman.control.safety_filter import FilterState
from mobman.control.team import (
    DT_ROUNDOFF,
    TeamController,
    configuration_names,
    freeze_for_stop,
    input_names,
    kinematic_command,
)
from mobman.control.tip_over import TipOverEnvelope
from mobman.deployment.messages import Message
from mobman.deployment.node import (
    FORMATION,
    PLANT,
    ROBOTS,
    Node,
    robot_groups,
    robot_node_name,
)
from mobman.experiments.build import build_team
from mobman.experiments.scenario import Scenario

__all__ = ["WALL_SLACK", "RobotLayers", "RobotNode", "scan_from_state"]

#: on wall time, a robot node steps when a new measurement arrives, within this share of a
#: control period of one period after its previous step (at the latest: from the last one)
WALL_SLACK = 0.5


def scan_from_state(msg: Message, i: int) -> Scan | None:
    """Robot i's laser scan in a ``state`` message (None: no laser, or no new reading)."""
    ranges = msg.arrays.get(f"ranges{i}")
    if ranges is None:
        return None
    max_range, mount_x, mount_y = msg.arrays[f"laser{i}"].tolist()
    return Scan(msg.arrays[f"angles{i}"], ranges, max_range, (mount_x, mount_y))


class RobotLayers:
    """The layers of the robots ``hosted`` (indices in formation order) of ``team``."""

    def __init__(self, team: TeamController, hosted: Sequence[int]) -> None:
        self.team = team
        self.hosted = list(hosted)
        self.rcs = [team.robots[i] for i in self.hosted]
        models = [rc.model for rc in self.rcs]
        self.envelope = EnvelopeSupervisor(
            team.envelope.settings, [m.velocity_limit for m in models],
            [np.where(m.position_limited, m.lower, -np.inf) for m in models],
            [np.where(m.position_limited, m.upper, np.inf) for m in models],
            [input_names(m) for m in models], [configuration_names(m) for m in models],
            [m.n_params for m in models], [m.name for m in models],
            np.zeros(1, dtype=bool), [(m.nq_p, m.nv_p) for m in models])
        n = team.n
        #: the safety filter (its counters: this node's), deciding the hosted robots' commands
        #: (all of them: the team-level filter; fewer: its decentralised form)
        self.filter = team.safety_filter
        self._own = None if sorted(self.hosted) == list(range(n)) else tuple(self.hosted)
        self._v_c_all: list[np.ndarray | None] = [None] * n
        #: the car-like platforms' tip-over bounds on the hosted robots' commands
        self.tip_over = TipOverEnvelope([rc.model for rc in team.robots])
        self._radii = np.array([rc.model.footprint_radius for rc in team.robots], dtype=float)
        self._xy = np.empty((n, 2))
        self._yaw = np.empty(n)
        self._mi = np.empty(n, dtype=np.int64)
        self._mg = np.empty(n)
        self._ma = np.empty(n)
        self._no_error = np.zeros(1)
        self._t_prev: float | None = None
        self._modes: list[str] | None = None
        self.layer_time_s = {"kinematic": 0.0, "dynamic_compensation": 0.0}
        if self.filter is not None:
            self.layer_time_s["safety_filter"] = 0.0
        #: the safety filter's state of the last step (None: no filter)
        self.filter_state: FilterState | None = None
        self.steps = 0

    def _dt(self, t: float) -> float:
        prev, dt0 = self._t_prev, self.team.control_dt
        if prev is None:
            return dt0
        dt = t - prev
        return dt0 if abs(dt - dt0) <= DT_ROUNDOFF * dt0 else dt

    def step(self, t: float, qs: list[np.ndarray], vs: list[np.ndarray],
             scans: dict[int, Scan | None], x_d: np.ndarray | None,
             x_d_dot: np.ndarray | None, sigma: float,
             observed: np.ndarray | None = None) -> list[dict[str, Any]]:
        """One control step of the hosted robots (module doc); per hosted robot a dict
        ``v_ref, v_c, clearance, ratio, fallback, guarded, saturated, nonfinite, at_bound,
        held`` (``held``: the safety filter changed its command).
        ``qs``, ``vs``: every robot's measurement (the team-mates' footprints need them);
        ``observed``: the clearances if :meth:`observe` already ran for this step.
        """
        dt = self._dt(t)
        clearance = self.observe(qs, scans) if observed is None else observed
        self._t_prev = t
        self.steps += 1
        if self.envelope.tripped:
            return self._stopping(t, dt, qs, vs, clearance)
        return self.act(t, dt, qs, vs, clearance, x_d.reshape(-1, 3),
                        x_d_dot.reshape(-1, 3), sigma)

    def act(self, t: float, dt: float, qs: list[np.ndarray], vs: list[np.ndarray],
            clearance: np.ndarray, x_d: np.ndarray, x_d_dot: np.ndarray,
            sigma: float) -> list[dict[str, Any]]:
        """The hosted robots' layers below formation control for one step, in the order of
        :meth:`mobman.TeamController.step`: every hosted robot's kinematic layer
        (:func:`mobman.control.team.kinematic_command`), the safety filter, the compensation,
        the envelope checks; ``x_d``, ``x_d_dot``: (n, 3), every robot's references (the
        hosted robots' rows are used).
        """
        clock = time.perf_counter
        fbs, v_c_all, kin_s = [], self._v_c_all, 0.0
        for i, rc in zip(self.hosted, self.rcs, strict=True):
            qi, vi = qs[i], vs[i]
            fbs.append(rc.kinematic.fallbacks)
            t0 = clock()
            ks = rc.model.kinematics(qi)
            v_c_all[i] = kinematic_command(rc, ks, qi, vi, x_d[i], x_d_dot[i], sigma, dt)
            kin_s += clock() - t0
        self.layer_time_s["kinematic"] += kin_s
        held: tuple[int, ...] = ()
        if self.filter is not None:
            t0 = clock()
            self.tip_over.update(qs, vs, dt)
            v_c_all, self.filter_state = self.filter.filter(qs, v_c_all, vs, own=self._own,
                                                            braking=self.tip_over.braking,
                                                            dt=dt, speed=self.tip_over.speed_range)
            self.layer_time_s["safety_filter"] += clock() - t0
            held = self.filter_state.robots
        v_c_all = self.tip_over.apply(qs, vs, v_c_all, dt)
        out, v_cs, at_bound, nonfinite = [], [], [], []
        t1 = clock()
        for li, (i, rc) in enumerate(zip(self.hosted, self.rcs, strict=True)):
            qi, vi, v_c = qs[i], vs[i], v_c_all[i]
            kin, comp = rc.kinematic, rc.compensation
            gs0, ss0, nf0 = comp.guarded_steps, comp.saturated_steps, comp.nonfinite_steps
            v_ref = comp.compute(qi, vi, v_c, dt)
            bad = comp.nonfinite_steps != nf0 or not bool(np.all(np.isfinite(v_c)))
            v_cs.append(v_c)
            at_bound.append(comp.at_bound)
            nonfinite.append(bad)
            out.append({"v_ref": v_ref, "v_c": v_c, "clearance": float(clearance[li]),
                        "ratio": comp.envelope_ratio, "fallback": kin.fallbacks != fbs[li],
                        "guarded": comp.guarded_steps != gs0,
                        "saturated": comp.saturated_steps != ss0, "nonfinite": bad,
                        "at_bound": int(comp.at_bound), "held": i in held})
        self.layer_time_s["dynamic_compensation"] += clock() - t1
        mine = [qs[i] for i in self.hosted], [vs[i] for i in self.hosted]
        self.envelope.check(t, dt, mine[0], mine[1], v_cs, at_bound, nonfinite, self._no_error)
        return out

    def request_stop(self, reason: str, t: float) -> None:
        """The team is being stopped (relayed by the plant node)."""
        self.envelope.request_stop(reason, t)

    def _stopping(self, t: float, dt: float, qs: list[np.ndarray], vs: list[np.ndarray],
                  clearance: np.ndarray) -> list[dict[str, Any]]:
        """The envelope supervisor's controlled stop (as :meth:`mobman.TeamController.step`
        runs it: the stop's commands through the safety filter and the compensation with the
        initial estimates, frozen).
        """
        env = self.envelope
        if self._modes is None:
            self._modes = freeze_for_stop(self.rcs)
        mine_q = [qs[i] for i in self.hosted]
        mine_v = [vs[i] for i in self.hosted]
        v_cs = env.stop_commands(dt, mine_q, mine_v)
        held: tuple[int, ...] = ()
        if self.filter is not None:
            v_c_all = self._v_c_all
            for i, v_c in zip(self.hosted, v_cs, strict=True):
                v_c_all[i] = v_c
            self.tip_over.update(qs, vs, dt)
            v_c_all, self.filter_state = self.filter.filter(qs, v_c_all, vs, own=self._own,
                                                            braking=self.tip_over.braking,
                                                            dt=dt, speed=self.tip_over.speed_range)
            held = self.filter_state.robots
        else:
            v_c_all = [None] * self.team.n
            for i, v_c in zip(self.hosted, v_cs, strict=True):
                v_c_all[i] = v_c
        v_c_all = self.tip_over.apply(qs, vs, v_c_all, dt)
        v_cs = [v_c_all[i] for i in self.hosted]
        out = []
        for li, (i, rc) in enumerate(zip(self.hosted, self.rcs, strict=True)):
            comp = rc.compensation
            ss0 = comp.saturated_steps
            v_ref = comp.compute(mine_q[li], mine_v[li], v_cs[li], dt)
            out.append({"v_ref": v_ref, "v_c": v_cs[li], "clearance": float(clearance[li]),
                        "ratio": comp.envelope_ratio, "fallback": False, "guarded": False,
                        "saturated": comp.saturated_steps != ss0, "nonfinite": False,
                        "at_bound": int(comp.at_bound), "held": i in held})
        env.update_rest(t, dt, mine_v)
        return out

    def observe(self, qs: list[np.ndarray], scans: dict[int, Scan | None]) -> np.ndarray:
        """Every hosted robot's scan and nearest team-mate; their clearances [m]."""
        clearance = np.full(len(self.hosted), math.inf)
        if not any(rc.avoidance is not None for rc in self.rcs):
            return clearance
        xy, yaw = self._xy, self._yaw
        for i, q in enumerate(qs):
            xy[i, 0], xy[i, 1], yaw[i] = q[0], q[1], q[2]
        nearest_teammates(xy, yaw, self._radii, self._mi, self._mg, self._ma)
        for li, (i, rc) in enumerate(zip(self.hosted, self.rcs, strict=True)):
            if rc.avoidance is not None:
                mate = (int(self._mi[i]), float(self._mg[i]), float(self._ma[i]))
                clearance[li] = rc.avoidance.observe(scans.get(i), mate)
        return clearance

    def report(self) -> dict[str, Any]:
        """The hosted robots' counters (what a single-process run's summary reports)."""
        dt = self.team.control_dt
        rep = {}
        for li, rc in enumerate(self.rcs):
            comp = rc.compensation
            rep[rc.model.name] = {
                "kinematic_fallbacks": rc.kinematic.fallbacks,
                "v_ref_saturated_steps": comp.saturated_steps,
                "v_ref_envelope_ratio_max": comp.max_envelope_ratio,
                "adaptation": comp.report(dt),
                "stop_steps": int(self.envelope.acted_steps[li]),
            }
        filt = self.filter
        return {"robots": rep, "layer_time_s": dict(self.layer_time_s), "steps": self.steps,
                "safety_filter": None if filt is None else {
                    "active_steps": filt.active_steps, "fallbacks": filt.fallbacks,
                    "max_change": filt.max_change,
                    "min_barrier_m": filt.min_barrier if math.isfinite(filt.min_barrier)
                    else None}}


class RobotNode(Node):
    """Robot node ``index`` of the deployment: hosts ``deployment.robots_per_process`` robots
    (module doc).
    """

    def __init__(self, scenario: Scenario, index: int, listen: Sequence[str] = (),
                 connect: Sequence[str] = ()) -> None:
        cfg = scenario.config
        groups = robot_groups(len(cfg.robots), cfg.deployment.robots_per_process)
        if not 0 <= index < len(groups):
            from mobman.deployment.transport import DeploymentError

            raise DeploymentError(f"--robot {index}: the deployment has robot nodes 0.."
                                  f"{len(groups) - 1} ({cfg.deployment.robots_per_process} "
                                  "robots each, deployment.robots_per_process)")
        super().__init__(scenario, robot_node_name(index), listen, connect)
        self.team = build_team(scenario)
        self.layers = RobotLayers(self.team, groups[index])
        #: later_prisms = "robot": the last hosted later robot (its references computed here)
        self._later = max(groups[index]) if (cfg.deployment.later_prisms == "robot"
                                             and max(groups[index]) >= 3) else 0
        n = self.team.n
        self._P, self._x_d = np.zeros((n, 3)), np.zeros((n, 3))
        self._x_d_dot = np.zeros(3 * n)
        self._q_keys = [f"q{i}" for i in range(n)]
        self._v_keys = [f"v{i}" for i in range(n)]
        #: (the state frame, what :meth:`_observe` took from it) of the step under way
        self._observed: tuple[Message, tuple] | None = None
        self.audience = ROBOTS  # the plant's bundles (state, references) and control frames
        self.out = self.sender("command", self.name)

    def warm_up(self) -> None:
        """Load the compiled kernels (:meth:`Node.warm_up`), the later prisms' controllers'
        too when this node runs them.
        """
        super().warm_up()
        if self._later:
            team = self.team
            x = np.array([m.kinematics(q).h for m, q in
                          zip(team.models, team.initial_configurations(), strict=True)])
            s = team.plan.sample(0.0)
            cmd = team.formation.compute(s.r_d, s.r_d_dot, x)
            later_prism_references(team.formation, self._later, x, s.r_d, s.r_d_dot,
                                   cmd.x_d.reshape(-1, 3).copy(), cmd.x_d_dot.copy())

    def run(self) -> str:
        """The node's loop until the end (module doc); returns why it ended."""
        self.ready()
        cfg = self.config
        if not self.wait_plant(cfg.startup_timeout_s):
            return "the plant node did not appear within deployment.startup_timeout_s"
        self._state = self._ref = None
        self._stop_relayed = False
        if cfg.clock == "wall":
            return self._run_wall()
        inbox = self.inbox
        k_done = -1
        while True:
            why, k, t = self.next_state(k_done)
            if why is not None:
                return why
            new = inbox.take("state", PLANT, self.now(t), k)
            if new is None or new.seq < k:
                inbox.note_late("state", PLANT)
            self.out.send(self._command(k, t, new, k))
            k_done = k

    def _run_wall(self) -> str:
        """The loop on wall time (module doc): a control step when a new measurement arrives,
        but no sooner than ``1 - WALL_SLACK`` control periods after the previous step, and at
        the latest ``1 + WALL_SLACK`` periods after it, from the newest measurement there is
        (a late one: the last one held).
        """
        inbox, dt = self.inbox, self.team.control_dt
        why, _, t = self.next_state(-1)  # the clock starts with the first measurement
        if why is not None:
            return why
        last_seq, last_wall = -1, None
        while True:
            if last_wall is not None:
                earliest = last_wall + (1.0 - WALL_SLACK) * dt
                latest = last_wall + (1.0 + WALL_SLACK) * dt
                while True:  # a new measurement, or the latest time
                    now = time.perf_counter()
                    if now >= latest:
                        break
                    if now >= earliest and inbox.newest_seq("state", PLANT) > last_seq:
                        break
                    wait_until = earliest if now < earliest else latest
                    inbox.wait(lambda s=last_seq, e=earliest: self.should_end() is not None or (
                        inbox.newest_seq("state", PLANT) > s
                        and time.perf_counter() >= e), min(wait_until - now, 0.25))
                    if self.should_end() is not None:
                        break
                with inbox.cond:
                    if self.plant_watch is not None:
                        self.plant_watch.check_silence()
                periods = max(1, round((time.perf_counter() - last_wall) / dt))
                self.missed_ticks += periods - 1
                t += periods * dt
            why = self.should_end()
            if why is not None:
                return why
            last_wall = time.perf_counter()
            new = inbox.take("state", PLANT, time.time(), 2**62)
            if new is None:
                inbox.note_late("state", PLANT)
            else:
                last_seq = new.seq
            self.out.send(self._command(max(last_seq, 0), t, new, 2**62))
            self.ticks += 1

    ticks = 0  #: wall-time control steps taken
    missed_ticks = 0  #: wall-time control steps skipped because the node was late

    def _relay_stop(self, new: Message | None, t: float) -> None:
        """Keep the new ``state`` (None: the last one is held); follow the team stop it
        relays, if any.
        """
        if new is not None:
            self._state = new
        state = self._state
        if state is not None and state.fields.get("stop") and not self._stop_relayed:
            self.layers.request_stop(str(state.fields["stop"]), t)
            self._stop_relayed = True

    def _observe(self, state: Message) -> tuple[list, list, dict, np.ndarray]:
        """What the hosted robots' layers take from a ``state`` frame: every robot's q and v,
        the hosted robots' scans and their clearances (:meth:`RobotLayers.observe`: the
        lasers, the nearest team-mates), once per frame.
        """
        seen = self._observed
        if seen is not None and seen[0] is state:
            return seen[1]
        layers = self.layers
        qs = [state.arrays[k] for k in self._q_keys]
        vs = [state.arrays[k] for k in self._v_keys]
        scans = {i: scan_from_state(state, i) for i in layers.hosted}
        got = (qs, vs, scans, layers.observe(qs, scans))
        self._observed = (state, got)
        return got

    def _command(self, seq: int, t: float, new: Message | None, ref_seq: int) -> Message:
        """The ``command`` message (``seq``: the step of the measurement it uses) of one
        control step at ``t`` [s], from the new ``state`` (None: hold the last), the newest
        reference deliverable (with seq at most ``ref_seq``; otherwise the last one is held).
        """
        inbox, layers = self.inbox, self.layers
        self._relay_stop(new, t)
        state = self._state
        if not layers.envelope.tripped:
            new_ref = inbox.take("reference", FORMATION, self.now(t), ref_seq)
            if new_ref is not None and new_ref.fields.get("hold"):
                new_ref = None  # the formation node had no measurement yet
            if new_ref is not None:
                self._ref = new_ref
            if new_ref is None or (ref_seq < 2**62 and new_ref.seq < ref_seq):
                inbox.note_late("reference", FORMATION)
        ref = self._ref
        msg = Message("command", max(seq, 0), t, self.name)
        if state is None or (ref is None and not layers.envelope.tripped):
            msg.fields["hold"] = True  # no measurement or reference deliverable yet
            return msg
        qs, vs, scans, clearance = self._observe(state)
        self._observed = None  # a held frame is observed again next step, as in one process
        x_d = x_d_dot = None  # None: stopping
        if ref is not None:
            x_d, x_d_dot = ref.arrays["x_d"], ref.arrays["x_d_dot"]
            if self._later:
                x_d, x_d_dot = self._later_prisms(qs, ref)
        sigma = 1.0 if ref is None else float(ref.fields["sigma"])
        out = layers.step(t, qs, vs, scans, x_d, x_d_dot, sigma, observed=clearance)
        _fill_command(msg, layers, out)
        if self._later and x_d is not None:
            for i in layers.hosted:
                if i >= 3:
                    msg.arrays[f"x_d{i}"] = x_d[3 * i: 3 * i + 3].copy()
                    msg.arrays[f"x_d_dot{i}"] = x_d_dot[3 * i: 3 * i + 3].copy()
        return msg

    def _later_prisms(self, qs: list[np.ndarray], ref: Message) -> tuple[np.ndarray, np.ndarray]:
        """Every robot's references up to the last hosted one: the first prism's from the
        formation node, each later prism's from its own controller
        (:func:`mobman.control.formation.controller.later_prism_references`: this node's
        robots', and those of the prisms they chain from, from the same measurements).
        """
        team, upto = self.team, self._later
        P, x_d, x_d_dot = self._P, self._x_d, self._x_d_dot
        for i in range(1, upto + 1):
            P[i] = team.robots[i].model.kinematics(qs[i]).h
        x_d[:3] = ref.arrays["x_d"][:9].reshape(3, 3)
        x_d_dot[:9] = ref.arrays["x_d_dot"][:9]
        later_prism_references(team.formation, upto, P, ref.arrays["r_d"],
                               ref.arrays["r_d_dot"], x_d, x_d_dot)
        return x_d.reshape(-1), x_d_dot

    def report(self) -> Message:
        """The ``report`` message (counters, links) sent at the end."""
        return Message("report", 0, 0.0, self.name, {
            "node": self.name, "hosts": self.layers.hosted, **self.layers.report(),
            "ticks": self.ticks, "missed_ticks": self.missed_ticks,
            "cost_s": self.cost(), "links": self.link_summaries(),
            "senders": self.senders_summary()})


def _fill_command(msg: Message, layers: RobotLayers, out: list[dict[str, Any]]) -> None:
    """The command message's arrays and fields (messages module doc)."""
    st = layers.envelope.state
    f = msg.fields
    f["status"], f["reason"], f["quantity"] = st.status, st.reason, st.quantity
    f["joint"] = st.joint
    f["robot"] = -1 if st.robot < 0 else layers.hosted[st.robot]
    f["t_trip"] = st.t_trip
    fs = layers.filter_state
    if fs is not None:
        f["filter_active"], f["filter_change"] = fs.active, fs.change
        f["filter_min_barrier"], f["filter_barriers"] = fs.min_barrier, fs.barriers
    for i, rc, o in zip(layers.hosted, layers.rcs, out, strict=True):
        msg.arrays[f"v_ref{i}"] = o["v_ref"]
        msg.arrays[f"v_c{i}"] = o["v_c"]
        msg.arrays[f"chi_hat{i}"] = rc.compensation.chi_hat
        av, comp = rc.avoidance, rc.compensation
        near = None if av is None else av.nearest
        msg.arrays[f"diag{i}"] = np.array([  # messages.DIAGNOSTICS
            o["clearance"], o["ratio"], o["fallback"], rc.kinematic.fallbacks, o["guarded"],
            comp.guarded_steps, o["saturated"], comp.saturated_steps, o["nonfinite"],
            o["at_bound"], o["held"], math.nan if near is None else near[0],
            math.nan if near is None else near[1]], dtype=float)
