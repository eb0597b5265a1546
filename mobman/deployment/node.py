"""What every node of the deployed team shares: its session, inbox, senders, liveness, the end.

A node is built from the scenario (the same file on every machine: every node builds the
layers it runs from it, deterministically from its seed), opens a Zenoh session
(:mod:`mobman.deployment.transport`), subscribes to the keys it reads, declares its liveliness
token once ready (:mod:`mobman.deployment.liveness`) and ends when the plant node sends
``control: end`` (it answers with its ``report``), when the plant node is lost, or when the
process that launched it is gone.
"""

from __future__ import annotations

import os
import time
import zlib
from collections.abc import Sequence
from typing import Any

import numpy as np

from mobman.deployment.liveness import Liveness, Watch
from mobman.deployment.messages import Message, key
from mobman.deployment.network import Inbox, LinkFaults, Sender
from mobman.deployment.transport import open_session
from mobman.experiments.scenario import Scenario

__all__ = ["PLANT", "FORMATION", "ROBOTS", "Node", "robot_node_name", "robot_groups"]

#: the plant node's and the formation node's names
PLANT = "plant"
FORMATION = "formation"
#: the key segment of the frames sent to every robot node
ROBOTS = "robots"
#: environment variable: the launcher's pid, which a launched node exits without
PARENT_ENV = "MOBMAN_NODE_PARENT"


def robot_groups(n_robots: int, per_process: int) -> list[list[int]]:
    """The robots (0-based, formation order) each robot node hosts."""
    return [list(range(s, min(s + per_process, n_robots)))
            for s in range(0, n_robots, per_process)]


def robot_node_name(j: int) -> str:
    """The name of robot node ``j`` (its key segment and its name in reports)."""
    return f"robot-{j}"


class Node:
    """A node's plumbing (module doc).

    Args:
        scenario: the validated scenario.
        name: the node's name.
        listen: Zenoh endpoints to listen on.
        connect: Zenoh endpoints to connect to.
        mode: the session's Zenoh mode (the plant node: ``"router"``).

    """

    def __init__(self, scenario: Scenario, name: str, listen: Sequence[str] = (),
                 connect: Sequence[str] = (), mode: str = "client") -> None:
        cfg = scenario.config
        self.scenario = scenario
        self.config = cfg.deployment
        self.name = name
        self.prefix = cfg.deployment.key_prefix
        net = cfg.network
        self.faults = LinkFaults(net.latency_s, net.jitter_s, net.loss)
        self.seed = int(cfg.seed)
        #: on wall time (``deployment.clock = "wall"``): deliver_t is on the wall clock
        self.wall = cfg.deployment.clock == "wall"
        self.session = open_session(listen, connect, cfg.deployment.zenoh, mode,
                                    retry_s=cfg.deployment.startup_timeout_s
                                    if mode == "client" else 0.0)
        self.inbox = Inbox(self._seen)
        #: the frames this node reads: ``<prefix>/*/<audience>`` (:meth:`listen`)
        self.audience: str | None = None
        self._senders: list[Sender] = []
        self.liveness: Liveness | None = None
        self.plant_watch: Watch | None = None
        parent = os.environ.get(PARENT_ENV)
        self._parent = int(parent) if parent and parent.isdigit() else None
        self.ended = False
        self._cpu0: float | None = None  # process CPU time at the first step [s]
        self._switches0 = 0  # the process's thread switches at the first step

    def _seen(self, msg: Message) -> None:
        if self.plant_watch is not None:
            self.plant_watch.seen(msg)
        if msg.kind == "control" and msg.fields.get("command") == "end":
            self.ended = True

    def listen(self, audience: str | None) -> None:
        """Start receiving, on the node's loop
        (:meth:`mobman.deployment.network.Inbox.listen`): one subscriber, on
        ``<prefix>/*/<audience>`` (the frames sent to this node: ``formation``, ``robots``),
        or on ``<prefix>/**`` (``None``: every frame of the team, the plant node's). A node's
        own frames never come back to it.
        """
        wide = audience is None
        self.inbox.listen(self.session, f"{self.prefix}/{'**' if wide else '*/' + audience}",
                          key(self.prefix, "control", self.name if wide else audience))

    def sender(self, kind: str, node: str | None = None, faults: bool = True,
               to: str | None = None) -> Sender:
        """A :class:`mobman.deployment.network.Sender` on ``<prefix>/<kind>[/<node>]`` (the
        sending node, as in ``command/robot-J``), or on ``<prefix>/<kind>/<to>`` (a frame
        sent to a node), with ``[network]``'s faults, its loss drawn from a generator seeded
        by the scenario's seed and the link's name ``<prefix>/<kind>[/<node>]``.
        """
        link = key(self.prefix, kind, node)
        s = Sender(self.session, link if to is None else key(self.prefix, kind, to),
                   self.faults if faults else None,
                   seed=(self.seed * 1_000_003 + zlib.crc32(link.encode())) % 2**63,
                   wall=self.wall)
        self._senders.append(s)
        return s

    def now(self, t: float) -> float:
        """The time a message's ``deliver_t`` is compared with: the step's simulated time
        ``t`` [s] in lock-step, the wall clock [s since the epoch] on wall time.
        """
        return time.time() if self.wall else t

    def warm_up(self) -> None:
        """Load the compiled kernels of every layer (one step of a throwaway team built from
        the same scenario: a reset team still carries statistics of its steps), so that the
        first real step is as fast as the others.
        """
        from mobman.experiments.build import build_team

        team = build_team(self.scenario)
        q0 = team.initial_configurations()
        team.step(0.0, q0, [np.zeros(m.nv) for m in team.models])

    def ready(self, watch_plant: bool = True) -> None:
        """Load the kernels, declare the liveliness token (the node is ready) and watch the
        plant node.
        """
        self.warm_up()
        self.listen(self.audience)
        self.liveness = Liveness(self.session, self.prefix, self.name,
                                 self.config.heartbeat_s, self._senders)
        if watch_plant:  # silence counts once the first state came (the plant starts first)
            self.plant_watch = Watch(self.session, self.prefix, [PLANT],
                                     self.config.startup_timeout_s, self.inbox)

    def should_end(self) -> str | None:
        """Why the node should end now (None: it should not); call under the inbox's lock
        or from the loop.
        """
        if self.ended:
            return "end"
        if self._parent is not None and os.getppid() != self._parent:
            return "the process that launched it is gone"
        w = self.plant_watch
        if w is not None and PLANT in w.lost:
            return f"the plant node was lost ({w.lost[PLANT][0]})"
        return None

    def next_state(self, k_done: int) -> tuple[str | None, int, float]:
        """Wait for a ``state`` frame newer than step ``k_done`` (the lock-step's tick):
        ``(why the node should end or None, its step k, its time t [s])``.
        """
        inbox, why = self.inbox, None

        def tick() -> bool:
            nonlocal why
            why = self.should_end()
            return why is not None or inbox.newest_seq("state", PLANT) > k_done

        while not inbox.wait(tick, 0.25):
            with inbox.cond:
                if self.plant_watch is not None:
                    self.plant_watch.check_silence()
        if self._cpu0 is None:
            self.start_costs()
        with inbox.cond:
            st = inbox.stats.get(("state", PLANT))
            if self.plant_watch is not None and st is not None and st.last_seq >= 1:
                self.plant_watch.lost_after_s = self.config.lost_after_s
            return why, inbox.newest_seq("state", PLANT), 0.0 if st is None else st.last_t

    def wait_plant(self, timeout_s: float) -> bool:
        """Wait until the plant node's token is seen (True) or the timeout [s wall]."""
        w = self.plant_watch
        return w is not None and self.inbox.wait(lambda: PLANT in w.alive or self.ended,
                                                 timeout_s)

    def link_summaries(self) -> dict[str, Any]:
        """Per link this node received: ``"<kind> <sender> -> <me>"`` -> its statistics."""
        with self.inbox.cond:
            return {f"{kind} {sender} -> {self.name}": st.summary()
                    for (kind, sender), st in self.inbox.stats.items()
                    if kind in ("state", "reference", "command")}

    def start_costs(self) -> None:
        """Count :meth:`cost` from now (the first step)."""
        self._cpu0 = time.process_time()
        self._switches0 = thread_switches()

    def cost(self) -> dict[str, float]:
        """Where this node's time went since its first step [s]: ``cpu`` (the process's CPU
        time, every thread), ``decode``, ``encode``, ``put`` (wall time in each);
        ``switches``: the times one of its threads gave up the processor to wait (a count;
        where ``/proc`` says).
        """
        cpu = 0.0 if self._cpu0 is None else time.process_time() - self._cpu0
        return {"cpu": cpu, "decode": self.inbox.decode_s,
                "encode": sum(s.encode_s for s in self._senders),
                "put": sum(s.put_s for s in self._senders),
                "switches": 0 if self._cpu0 is None else thread_switches() - self._switches0}

    def senders_summary(self) -> dict[str, Any]:
        """Per key this node sent on: ``{sent, dropped}`` (the loss model's drops)."""
        return {s.key_expr: {"sent": s.sent, "dropped": s.dropped} for s in self._senders
                if s.sent or s.dropped}

    def close(self) -> None:
        """Release everything and close the session (bounded: never hangs the exit)."""
        if self.liveness is not None:
            self.liveness.close()
        if self.plant_watch is not None:
            self.plant_watch.close()
        for s in self._senders:
            s.undeclare()
        self.inbox.close()
        try:
            self.session.close()
        except Exception:  # noqa: BLE001
            pass


def thread_switches() -> int:
    """Voluntary context switches of every thread of this process so far (Linux ``/proc``;
    0 where there is none): one per wake-up, the measure of a node's waiting that the
    machine's load changes least.
    """
    n = 0
    try:
        tasks = os.listdir("/proc/self/task")
    except OSError:
        return 0
    for tid in tasks:
        try:
            with open(f"/proc/self/task/{tid}/status", encoding="ascii") as fh:
                for line in fh:
                    if line.startswith("voluntary_ctxt_switches"):
                        n += int(line.split()[1])
        except (OSError, ValueError):
            continue
    return n


def wall_deadline(seconds: float) -> float:
    """``time.perf_counter()`` + seconds."""
    return time.perf_counter() + seconds
