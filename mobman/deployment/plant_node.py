"""The plant node: the simulated robots (the reduced Pinocchio plant or MuJoCo) standing in for
the robots' drivers, the clock of the lock-step, the recorder and the fail-safe.

Every control step k it publishes one ``state`` frame to the formation node (every robot's
measured q, v, the lasers' scans, the clearances the robot nodes reported in step k-1, and a
team stop to relay, if any), waits for the formation node's ``reference`` of step k up to
``deployment.deadline_s`` of wall time, publishes its bundle to the robot nodes (the same
state frame and the reference frames that came since the last bundle, relayed unchanged: a
robot node gets one frame per step), then waits for the ``command`` of step k of every robot
node up to ``deployment.deadline_s`` from the bundle's publication (the nodes load their
compiled kernels before they declare themselves ready, so the first step is no slower). A
command that is not there in time, or not yet deliverable after the link's latency, is counted
late and the robot's last command is held; then the plant integrates one control period. The run is
recorded and summarized exactly as a single-process run (:class:`DeployedSimulation` is a
:class:`mobman.world.simulation.Simulation` whose team is :class:`RemoteTeam`).

On wall time (``deployment.clock = "wall"``, the nodes standing in for real robots' computers)
the plant keeps pace with the wall clock: it publishes the ``state`` of step k at k control
periods of wall time after the first, takes the newest command of every robot node that arrived
by the end of the period (the robot nodes step on their own timers, :mod:`.robot_node`), holds
the last one of a node that sent none computed from this step's measurement (counted in
``held_commands``), and integrates the period. Steps that began more than a period late (the
machine could not keep up) are counted in ``network.clock.overrun_steps``.

The fail-safe: a node lost (:mod:`mobman.deployment.liveness`) or an envelope trip reported
by a node makes the plant relay a team stop in its next ``state`` frame: every remaining robot
node follows the envelope supervisor's controlled stop (:mod:`mobman.control.envelope`). The
robots of a lost robot node get no more commands: their drivers (this node) ramp the last
servo reference to zero at ``limit / envelope.stop_time_s``, as a driver's watchdog would. The
run ends once every robot is stopped, with a ``stop_reason`` naming the lost node.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from mobman.control.envelope import EnvelopeState
from mobman.control.governor import GovernorState
from mobman.control.safety_filter import FilterState
from mobman.control.team import RobotDiagnostics, TeamCommand, TeamController
from mobman.deployment.liveness import Watch
from mobman.deployment.messages import Message
from mobman.deployment.node import (
    FORMATION,
    PLANT,
    ROBOTS,
    Node,
    robot_groups,
    robot_node_name,
)
from mobman.deployment.transport import DeploymentError
from mobman.experiments.scenario import Scenario
from mobman.world.simulation import Simulation

__all__ = ["DeployedSimulation", "PlantLink", "RemoteTeam"]

#: wall time the plant waits for the nodes' reports at the end [s]
REPORT_TIMEOUT_S = 10.0
#: slice of a wait after which the silence of the nodes is checked [s]
WAIT_SLICE_S = 0.05


class PlantLink(Node):
    """The plant node's session: it listens, publishes ``state``, receives the rest."""

    def __init__(self, scenario: Scenario, n_robots: int, listen: Sequence[str] = (),
                 connect: Sequence[str] = ()) -> None:
        super().__init__(scenario, PLANT, listen, connect, mode="router")
        dep = scenario.config.deployment
        self.groups = robot_groups(n_robots, dep.robots_per_process)
        self.robot_nodes = [robot_node_name(j) for j in range(len(self.groups))]
        self.nodes = [FORMATION, *self.robot_nodes]
        self.watch = Watch(self.session, self.prefix, self.nodes, dep.lost_after_s, self.inbox)
        self.inbox.relay = frozenset(("reference",))  # to the robot nodes, in the bundles
        self.listen(None)  # every frame of the team: references, commands, reports, beats
        self.out = self.sender("state", to=FORMATION)
        self.to_robots = self.sender("state", faults=False, to=ROBOTS)
        self.controls = [self.sender("control", faults=False, to=to)
                         for to in (FORMATION, ROBOTS)]
        self.liveness_up = False

    def _seen(self, msg: Message) -> None:
        w = getattr(self, "watch", None)
        if w is not None:
            w.seen(msg)

    def wait_ready(self, timeout_s: float, alive: Callable[[], str | None]) -> None:
        """Declare the plant's token, then wait until every node's token is seen;
        :class:`mobman.deployment.transport.DeploymentError` naming the missing nodes after
        ``timeout_s`` [s wall], or at once if ``alive()`` says a launched process died.
        """
        from mobman.deployment.liveness import Liveness

        self.liveness = Liveness(self.session, self.prefix, PLANT, self.config.heartbeat_s,
                                 self._senders, audiences=(FORMATION, ROBOTS))
        self.watch.lost_after_s = timeout_s  # until the first step is done (kernels load)
        end = time.perf_counter() + timeout_s
        w = self.watch
        while True:
            if self.inbox.wait(lambda: set(self.nodes) <= w.alive, 0.2):
                return
            dead = alive()
            if dead:
                raise DeploymentError(dead)
            if time.perf_counter() > end:
                missing = sorted(set(self.nodes) - w.alive)
                raise DeploymentError(
                    f"node(s) {', '.join(missing)} did not come up within "
                    f"{timeout_s:g} s (deployment.startup_timeout_s); the plant node listens "
                    f"on {self.config.listen or 'its launcher-chosen endpoint'}")

    def end(self) -> dict[str, dict[str, Any]]:
        """Tell every node to end; their reports (node -> fields), waited for up to
        ``REPORT_TIMEOUT_S`` for the nodes still alive.
        """
        for control in self.controls:
            control.send(Message("control", 0, 0.0, PLANT, {"command": "end"}))
        inbox, w = self.inbox, self.watch

        def done() -> bool:
            return all(inbox.newest_seq("report", n) >= 0 for n in self.nodes
                       if n in w.alive and n not in w.lost)

        inbox.wait(done, REPORT_TIMEOUT_S)
        out = {}
        for n in self.nodes:
            m = inbox.take("report", n, math.inf, 2**62)
            if m is not None:
                out[n] = m.fields
        return out


class RemoteTeam:
    """A :class:`mobman.TeamController` whose layers run in other processes (module doc).

    Attributes it does not override come from ``local``, the team built from the same
    scenario (models, formation, labels...), whose states are not stepped here.
    """

    def __init__(self, local: TeamController, link: PlantLink) -> None:
        self.local = local
        self.link = link
        cfg = link.config
        self.deadline_s = cfg.deadline_s
        n = local.n
        self.k = 0
        self._t_prev: float | None = None
        self._v_ref = [np.zeros(m.nv) for m in local.models]
        self._v_c = [np.zeros(m.nv) for m in local.models]
        self._diag = [RobotDiagnostics(False, 0, False, 0, 0.0, None, math.inf, False, 0)
                      for _ in range(n)]
        self._clearance = np.full(n, math.inf)
        self._held = np.zeros(n)  # the robots the safety filter held back last step (1.0)
        #: the safety filter over the team: steps in which a node's filter acted, the largest
        #: change, the smallest barrier (the fallbacks come with the nodes' reports)
        self.filter_active_steps = 0
        self.filter_max_change = 0.0
        self.filter_min_barrier = math.inf
        self._filter_state: FilterState | None = None
        x0 = np.concatenate([m.kinematics(q).h for m, q in
                             zip(local.models, local.initial_configurations(), strict=True)])
        nv = local.formation.formation.n_vars
        self._ref = {"x": x0, "x_d": x0.copy(), "x_d_dot": np.zeros(3 * n),
                     "r": np.zeros(nv), "r_d": np.zeros(nv), "r_d_dot": np.zeros(nv),
                     "r_tilde": np.zeros(nv)}
        self._ref_fields: dict[str, Any] = {"sigma": 1.0}
        self._status = {node: "ok" for node in link.robot_nodes}
        self.trip: EnvelopeState | None = None
        self.stop_relay = ""
        self.lost: dict[str, dict[str, Any]] = {}
        self.lost_robots: set[int] = set()
        self.held_commands = {m.name: 0 for m in local.models}
        self.wait_s: list[float] = []
        self.wall = cfg.clock == "wall"
        self._wall0: float | None = None
        #: on wall time: steps that began more than a control period behind the wall clock,
        #: and the largest lag [s]
        self.overrun_steps = 0
        self.max_lag_s = 0.0

    def __getattr__(self, name: str) -> Any:
        return getattr(self.local, name)

    # ------------------------------------------------------------------ the step
    def step(self, t: float, q: Sequence[np.ndarray], v: Sequence[np.ndarray],
             scans: Sequence[Any] | None = None) -> TeamCommand:
        """Publish the state of step k, wait for the nodes' answers, assemble the command."""
        link, local, k = self.link, self.local, self.k
        dt = local.control_dt if self._t_prev is None else t - self._t_prev
        msg = Message("state", k, t, PLANT, {"stop": self.stop_relay})
        for i in range(local.n):
            msg.arrays[f"q{i}"] = q[i]
            msg.arrays[f"v{i}"] = v[i]
        msg.arrays["clearance"] = self._clearance
        if local.safety_filter is not None:
            msg.arrays["filter_held"] = self._held
        for i, s in enumerate(scans or ()):
            if s is not None:
                msg.arrays[f"ranges{i}"] = s.ranges
                msg.arrays[f"angles{i}"] = s.angles
                msg.arrays[f"laser{i}"] = np.array([s.max_range, s.mount_xy[0],
                                                    s.mount_xy[1]], dtype=float)
        limit = self.deadline_s
        if self.wall:  # publish on the wall clock's grid; answers up to the period's end
            now = time.perf_counter()
            if self._wall0 is None:
                self._wall0 = now - t
            lag = now - (self._wall0 + t)
            if lag < 0:
                time.sleep(-lag)
            elif lag > local.control_dt:  # behind: on the grid again from here (no burst)
                self.overrun_steps += 1
                self._wall0 += lag
            self.max_lag_s = max(self.max_lag_s, lag)
            limit = self._wall0 + t + local.control_dt - time.perf_counter()
            if k == 0:  # the nodes' first answers: up to the deadline (the clock goes on after)
                limit = self.deadline_s
        t0 = time.perf_counter()
        end = t0 + limit
        frame = link.out.send(msg)  # to the formation node
        self._wait(k, end, commands=False)
        frames = ([] if frame is None else [frame]) + link.inbox.take_relayed()
        if frames:  # to the robot nodes: the state and the references, one bundle
            link.to_robots.send_frames(frames)
        if not self.wall:  # the robot nodes' deadline starts with their frame
            end = time.perf_counter() + self.deadline_s
        self._wait(k, end, commands=True)
        self.wait_s.append(time.perf_counter() - t0)
        if k == 0:  # the nodes have loaded their kernels: silence counts from now on
            link.watch.lost_after_s = link.config.lost_after_s
            link.start_costs()
        self._collect(t, k)
        self._note_losses(t)
        self._ramp_lost(dt)
        env = self._envelope(t)
        local.envelope.state = env  # what the run's report reads
        ref, rf = self._ref, self._ref_fields
        gov = None
        if local.governor is not None and "tau" in rf:
            gov = GovernorState(float(rf["sigma"]), float(rf["tau"]), float(rf["clearance"]),
                                int(rf["clearance_robot"]), float(rf["stopped_s"]),
                                bool(rf["blocked"]), bool(rf.get("filter_held", False)))
        self._t_prev = t
        self.k += 1
        return TeamCommand(t, dt, [a.copy() for a in self._v_ref],
                           [a.copy() for a in self._v_c], ref["x"].copy(), ref["x_d"].copy(),
                           ref["x_d_dot"].copy(), ref["r"].copy(), ref["r_d"].copy(),
                           ref["r_d_dot"].copy(), ref["r_tilde"].copy(), list(self._diag),
                           gov, env, self._filter_state)

    def _wait(self, k: int, end: float, commands: bool) -> None:
        """Wait until ``end`` [``time.perf_counter()`` s] for the reference of step k and,
        with ``commands``, every robot node's command of step k (or a node lost).
        """
        link, inbox, w = self.link, self.link.inbox, self.link.watch
        n_lost = len(w.lost)

        def ready() -> bool:
            if len(w.lost) != n_lost:
                return True
            if FORMATION not in w.lost and inbox.newest_seq("reference", FORMATION) < k:
                return False
            return not commands or all(inbox.newest_seq("command", node) >= k
                                       for node in link.robot_nodes if node not in w.lost)

        while True:
            left = end - time.perf_counter()
            if inbox.wait(ready, min(WAIT_SLICE_S, max(left, 0.0))) or left <= 0:
                return
            with inbox.cond:
                w.check_silence()

    def _collect(self, t: float, k: int) -> None:
        inbox, link = self.link.inbox, self.link
        now = link.now(t)
        ref = inbox.take("reference", FORMATION, now, k)
        if ref is not None and not ref.fields.get("hold"):
            arrays = ref.arrays
            if arrays["x_d"].shape[0] < self._ref["x_d"].shape[0]:  # the later prisms' come
                for name in ("x_d", "x_d_dot"):                    # from their robot nodes
                    full = self._ref[name].copy()
                    full[:9] = arrays[name]
                    arrays[name] = full
            self._ref = arrays
            self._ref_fields = ref.fields
        if ref is None or ref.seq < k:
            inbox.note_late("reference", FORMATION)
        filt = self.local.safety_filter is not None
        active, barriers, change, hmin, held_robots = False, 0, 0.0, math.inf, []
        for node, hosted in zip(link.robot_nodes, link.groups, strict=True):
            if node in self.lost:
                continue
            cmd = inbox.take("command", node, now, k)
            if cmd is None or cmd.seq < k or cmd.fields.get("hold"):
                inbox.note_late("command", node)
                if not self.wall or cmd is None or cmd.fields.get("hold"):
                    for i in hosted:  # on wall time: no new command in the period
                        self.held_commands[self.local.models[i].name] += 1
            if cmd is None or cmd.fields.get("hold"):
                continue
            f = cmd.fields
            if filt and "filter_active" in f:
                active = active or bool(f["filter_active"])
                barriers += int(f["filter_barriers"])
                change = max(change, float(f["filter_change"]))
                hmin = min(hmin, float(f["filter_min_barrier"]))
            self._status[node] = f["status"]
            if f["status"] != "ok" and f["quantity"] != "requested" and self.trip is None:
                self.trip = EnvelopeState("stopping", f["reason"], int(f["robot"]),
                                          f["joint"], f["quantity"], float(f["t_trip"]))
            for i in hosted:
                if f"x_d{i}" in cmd.arrays:  # a later prism's references, from its robot
                    self._ref["x_d"][3 * i: 3 * i + 3] = cmd.arrays[f"x_d{i}"]
                    self._ref["x_d_dot"][3 * i: 3 * i + 3] = cmd.arrays[f"x_d_dot{i}"]
                self._v_ref[i] = cmd.arrays[f"v_ref{i}"]
                self._v_c[i] = cmd.arrays[f"v_c{i}"]
                self.local.robots[i].compensation.chi_hat[:] = cmd.arrays[f"chi_hat{i}"]
                (clearance, ratio, fallback, fallbacks, guarded, guarded_steps, saturated,
                 saturated_steps, _, _, held, near_d, near_a) = cmd.arrays[f"diag{i}"].tolist()
                self._clearance[i] = clearance
                self._held[i] = held
                if held:
                    held_robots.append(i)
                self._diag[i] = RobotDiagnostics(
                    bool(fallback), int(fallbacks), bool(guarded), int(guarded_steps), ratio,
                    None if math.isnan(near_d) else (near_d, near_a), clearance,
                    bool(saturated), int(saturated_steps))
        if filt:
            self._filter_state = FilterState(active, barriers, hmin, change,
                                             tuple(sorted(held_robots)))
            self.filter_active_steps += active
            self.filter_max_change = max(self.filter_max_change, change)
            self.filter_min_barrier = min(self.filter_min_barrier, hmin)
        rf = self._ref_fields
        if self.trip is None and rf.get("status", "ok") != "ok":
            self.trip = EnvelopeState("stopping", rf["reason"], int(rf["robot"]), "",
                                      rf["quantity"], float(rf["t_trip"]))

    def _note_losses(self, t: float) -> None:
        link, w = self.link, self.link.watch
        with link.inbox.cond:
            lost = dict(w.lost)
        for node, (how, when) in lost.items():
            if node in self.lost:
                continue
            hosted = link.groups[link.robot_nodes.index(node)] if node != FORMATION else []
            labels = [self.local.models[i].name for i in hosted]
            what = f"node {node}" + (f" ({', '.join(labels)})" if labels else "")
            self.lost[node] = {"how": how, "t_detected": t, "robots": labels,
                               "detected_unix_s": when}
            self.lost_robots.update(hosted)
            reason = f"{what} lost: {how}; detected at t = {t:.3f} s"
            if self.trip is None:
                self.trip = EnvelopeState("stopping", f"stop requested: {reason}", -1, "",
                                          "requested", t)
        if self.trip is not None and not self.stop_relay:
            self.stop_relay = self.trip.reason

    def _ramp_lost(self, dt: float) -> None:
        stop_s = self.local.envelope.settings.stop_time_s
        for i in self.lost_robots:
            lim = self.local.models[i].velocity_limit
            v = self._v_ref[i].copy()
            step = lim * dt / stop_s
            self._v_ref[i] = np.where(np.abs(v) <= step, 0.0, v - np.sign(v) * step)
            self._v_c[i] = self._v_ref[i].copy()

    def _envelope(self, t: float) -> EnvelopeState:
        trip = self.trip
        if trip is None:
            return EnvelopeState("ok", "", -1, "", "", math.nan)
        alive = [n for n in self.link.robot_nodes if n not in self.lost]
        ramps_done = all(not np.any(self._v_ref[i]) for i in self.lost_robots)
        t_trip = trip.t_trip if math.isfinite(trip.t_trip) else t
        if ramps_done and all(self._status[n] == "stopped" for n in alive):
            return trip._replace(status="stopped", t_trip=t_trip, reason=(
                f"{trip.reason} (the team at rest {t - t_trip:.2f} s after the trip)"))
        if t - t_trip > 3.0 * self.local.envelope.settings.stop_time_s + 1.0:
            # the nodes stop on their own within 3 stop_time_s: one that has not is gone
            return trip._replace(status="stopped", t_trip=t_trip, reason=(
                f"{trip.reason} (not every node reported its robots at rest "
                f"{t - t_trip:.2f} s after the trip)"))
        return trip._replace(t_trip=t_trip)


class DeployedSimulation(Simulation):
    """A :class:`mobman.world.simulation.Simulation` whose layers run in other processes.

    Args:
        scenario: the validated scenario (``deployment``, ``network``).
        sim: the single-process simulation of the same scenario (its team, plant, faults).
        listen: the plant node's Zenoh endpoints to listen on.
        connect: the plant node's Zenoh endpoints to connect to.
        launch: called once the plant node listens, to start the other nodes; returns a
            callable that says whether one of them died (its message) and one that stops them.

    """

    def __init__(self, scenario: Scenario, sim: Simulation, listen: Sequence[str] = (),
                 connect: Sequence[str] = (),
                 launch: Callable[[], tuple[Callable[[], str | None], Callable[[], dict]]]
                 | None = None) -> None:
        self.__dict__.update(sim.__dict__)
        self.local_team = sim.team
        self.scenario = scenario
        self._listen, self._connect, self._launch = list(listen), list(connect), launch
        self.reports: dict[str, dict[str, Any]] = {}
        self.processes: dict[str, Any] = {}

    def run(self, *args: Any, **kwargs: Any) -> Any:
        """Start the plant's session, the nodes, run the lock-step loop, end the nodes."""
        link = PlantLink(self.scenario, self.local_team.n, self._listen, self._connect)
        stop_nodes: Callable[[], dict] | None = None
        try:
            dead: Callable[[], str | None] = lambda: None  # noqa: E731
            if self._launch is not None:
                dead, stop_nodes = self._launch()
            else:  # the nodes are started by hand (mobman node)
                print(f"plant node listening on {', '.join(self._listen) or 'Zenoh defaults'}"
                      f" (key prefix {link.prefix!r}); waiting for {', '.join(link.nodes)}",
                      file=sys.stderr, flush=True)
            wall0 = time.perf_counter()
            link.wait_ready(self.scenario.config.deployment.startup_timeout_s, dead)
            self.startup_s = time.perf_counter() - wall0
            self.team = RemoteTeam(self.local_team, link)
            res = super().run(*args, **kwargs)
            self.reports = link.end()
            self._network(res, link)
            return res
        finally:
            if stop_nodes is not None:
                self.processes = stop_nodes()
                net = getattr(self, "_network_block", None)
                if net is not None:
                    net["processes"] = self.processes
            link.close()
            self.team = self.local_team

    def _network(self, res: Any, link: PlantLink) -> None:
        """The nodes' counters into ``res.info`` (as a single-process run reports them) and
        the ``network`` block.
        """
        info, team = res.info, self.team
        steps = max(len(res.t), 1) * self.n
        layer = {"kinematic": 0.0, "dynamic_compensation": 0.0}
        links: dict[str, Any] = {}
        senders: dict[str, Any] = {}
        filt_fallbacks = 0
        for rep in self.reports.values():
            for name, r in rep.get("robots", {}).items():
                info["kinematic_fallbacks"][name] = r["kinematic_fallbacks"]
                info["v_ref_saturated_steps"][name] = r["v_ref_saturated_steps"]
                info["v_ref_envelope_ratio_max"][name] = r["v_ref_envelope_ratio_max"]
                info["adaptation"][name] = r["adaptation"]
                info["envelope"]["stop_steps"][name] = r["stop_steps"]
            for k2, s in rep.get("layer_time_s", {}).items():
                layer[k2] = layer.get(k2, 0.0) + s
            if rep.get("governor") is not None:
                info["governor"] = rep["governor"]
            if "acquisition_time_s" in rep:
                info["acquisition_time_s"] = rep["acquisition_time_s"]
            if rep.get("safety_filter") is not None:
                filt_fallbacks += rep["safety_filter"]["fallbacks"]
            links.update(rep.get("links", {}))
            senders.update(rep.get("senders", {}))
        info["layer_time_us"] = {k2: 1e6 * s / steps for k2, s in layer.items()}
        if info.get("safety_filter") is not None:  # the whole team's, from the nodes
            hmin = team.filter_min_barrier
            info["safety_filter"] = {
                "active_steps": team.filter_active_steps,
                "active_s": team.filter_active_steps * self.control_dt,
                "max_change": team.filter_max_change,
                "min_barrier_m": hmin if hmin < math.inf else None,
                "fallbacks": filt_fallbacks}
        links.update(link.link_summaries())
        senders.update(link.senders_summary())
        cfg = self.scenario.config
        lost = [{"node": n, **d} for n, d in team.lost.items()]
        wait = np.asarray(team.wait_s) * 1e3
        info["network"] = self._network_block = {
            "mode": "zenoh",
            "nodes": {PLANT: "this process", FORMATION: "formation layer",
                      **{n: [self.local_team.labels[i] for i in g]
                         for n, g in zip(link.robot_nodes, link.groups, strict=True)}},
            "robots_per_process": cfg.deployment.robots_per_process,
            "later_prisms": cfg.deployment.later_prisms,
            "configured": {"latency_s": cfg.network.latency_s, "jitter_s": cfg.network.jitter_s,
                           "loss": cfg.network.loss, "deadline_s": cfg.deployment.deadline_s,
                           "lost_after_s": cfg.deployment.lost_after_s},
            "links": links,
            "senders": senders,
            "held_commands": dict(team.held_commands),
            "clock": {"mode": cfg.deployment.clock, **({
                "overrun_steps": team.overrun_steps, "max_lag_ms": 1e3 * team.max_lag_s,
                "node_ticks": {n: r.get("ticks") for n, r in self.reports.items()
                               if "ticks" in r},
                "node_missed_ticks": {n: r.get("missed_ticks") for n, r in
                                      self.reports.items() if "ticks" in r}}
                if team.wall else {})},
            "cost_ms_per_round": _costs(self.reports, link, max(len(res.t), 1)),
            "round_ms": {"median": float(np.median(wait)), "p99": float(np.percentile(wait, 99)),
                         "max": float(wait.max())} if wait.size else None,
            "startup_s": getattr(self, "startup_s", None),
            "lost_nodes": lost,
            "reports_missing": sorted(set(link.nodes) - set(self.reports)),
        }


def _costs(reports: dict[str, dict[str, Any]], link: PlantLink, rounds: int) -> dict[str, Any]:
    """Per node and in total, milliseconds per lock-step round: ``cpu`` (the process's CPU
    time, every thread; the plant node's includes the simulated robots and the recorder),
    ``decode``, ``encode``, ``put`` (wall time in each), ``step`` (a robot node's layers);
    ``switches``: thread switches per round (a count, :func:`.node.thread_switches`).
    """
    per: dict[str, dict[str, float]] = {}
    for name, rep in [(PLANT, {"cost_s": link.cost()}), *reports.items()]:
        c = dict(rep.get("cost_s") or {})
        if "layer_time_s" in rep:
            c["step"] = float(sum(rep["layer_time_s"].values()))
        per[name] = {k: (1.0 if k == "switches" else 1e3) * v / rounds for k, v in c.items()}
    total = {k: sum(p.get(k, 0.0) for p in per.values())
             for k in ("cpu", "decode", "encode", "put", "step", "switches")}
    return {"nodes": per, "total": total}
