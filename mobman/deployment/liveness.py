"""Liveness of the deployed team's nodes: Zenoh liveliness tokens and heartbeats.

Every node declares the token ``<prefix>/alive/<node>`` once it is ready and publishes a
``heartbeat`` whenever it sent nothing else for ``deployment.heartbeat_s`` of wall time (any
message it sends is a sign of life: in lock-step a node that answers every control step sends
no heartbeat while the run goes on). A node is lost when

- its token goes away (a clean exit, or a killed process: the TCP connection resets; measured
  on loopback about 3 ms after a SIGKILL) and nothing comes from it for ``TOKEN_GRACE_S``
  after that (when peers connect to each other Zenoh may withdraw a token on one route and
  declare it again on another: a node whose heartbeats still arrive is not lost), or
- nothing came from it (heartbeat or any message) for ``deployment.lost_after_s`` of wall time
  (a link cut without a reset, a hung process): the bound that holds on any network.

:class:`Watch` sees both, on Zenoh's threads, and wakes whoever waits on the inbox.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from typing import Any

from mobman.deployment.messages import Message, key
from mobman.deployment.network import Inbox, Sender

__all__ = ["TOKEN_GRACE_S", "Liveness", "Watch"]

#: after its token went away, a node silent this long is lost [s wall]
TOKEN_GRACE_S = 0.15


class Liveness:
    """A node's liveliness token and heartbeat thread (module doc).

    Args:
        senders: the node's other senders: no heartbeat while one of them sent within the
            period.
        audiences: the readers the heartbeat is addressed to (``<prefix>/heartbeat/<a>``, the
            plant node's: the formation and robot nodes read only the frames sent to them),
            or none: on ``<prefix>/heartbeat/<node>``, which the plant node reads.

    """

    def __init__(self, session: Any, prefix: str, node: str, period_s: float,
                 senders: Sequence[Sender] = (), audiences: Sequence[str] = ()) -> None:
        self.node = node
        self._senders = senders
        self._token = session.liveliness().declare_token(key(prefix, "alive", node))
        # on <prefix>/heartbeat/<node>, or on <prefix>/heartbeat/<audience> for each of
        # ``audiences``: where nodes that read only the frames sent to them hear it
        self._hbs = [Sender(session, key(prefix, "heartbeat", to))
                     for to in (audiences or (node,))]
        self._stop = threading.Event()
        self._period = float(period_s)
        self._thread = threading.Thread(target=self._beat, name=f"{node}-heartbeat",
                                        daemon=True)
        self._thread.start()

    def _beat(self) -> None:
        seq, period = 0, self._period
        wait = period
        while not self._stop.wait(wait):
            last = max((s.last_put for s in self._senders), default=-math.inf)
            quiet = time.perf_counter() - last
            if quiet < period:  # something else went out: wait for the rest of the period
                wait = period - quiet
                continue
            wait = period
            try:
                for hb in self._hbs:
                    hb.send(Message("heartbeat", seq, 0.0, self.node,
                                    {"node": self.node, "period_s": self._period}))
            except Exception:  # noqa: BLE001 - the session is closing
                return
            seq += 1

    def close(self) -> None:
        """Stop the heartbeat and withdraw the token."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        for undeclare in (*(hb.undeclare for hb in self._hbs), self._token.undeclare):
            try:
                undeclare()
            except Exception:  # noqa: BLE001 - the session may be closed already
                pass


class Watch:
    """Which of ``nodes`` are alive, and which were lost, how and when (module doc).

    Call :meth:`seen` with every message (the inbox's ``on_message``).
    """

    def __init__(self, session: Any, prefix: str, nodes: Sequence[str], lost_after_s: float,
                 inbox: Inbox) -> None:
        self.nodes = list(nodes)
        self.lost_after_s = float(lost_after_s)
        self.inbox = inbox
        self.alive: set[str] = set()
        self.last_seen: dict[str, float] = {}
        #: node -> (how, wall clock [s since the epoch]) of its loss
        self.lost: dict[str, tuple[str, float]] = {}
        self._suspect: dict[str, float] = {}  # node -> when its token went away [perf s]
        self._prefix = prefix
        self._sub = session.liveliness().declare_subscriber(
            f"{prefix}/alive/**", self._on_token, history=True)

    def _on_token(self, sample: Any) -> None:
        import zenoh

        node = str(sample.key_expr).rsplit("/", 1)[-1]
        if node not in self.nodes:
            return
        with self.inbox.cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(node)
                self.last_seen[node] = time.perf_counter()
                self._suspect.pop(node, None)
            elif node in self.alive and node not in self.lost:
                self._suspect[node] = time.perf_counter()
        self.inbox.notify()

    def seen(self, msg: Message) -> None:
        """Note that ``msg.sender`` is alive now (called under the inbox's lock)."""
        if msg.sender in self.alive:
            self.last_seen[msg.sender] = time.perf_counter()
            self._suspect.pop(msg.sender, None)

    def check_silence(self) -> None:
        """Mark lost every alive node silent for ``lost_after_s``; call under the lock."""
        now = time.perf_counter()
        for node, since in list(self._suspect.items()):
            if node not in self.lost and now - since > TOKEN_GRACE_S:
                self.lost[node] = ("its liveliness token went away and nothing came from it "
                                   f"for {TOKEN_GRACE_S:g} s", time.time())
        for node in self.alive:
            if node not in self.lost and now - self.last_seen.get(node, now) > self.lost_after_s:
                self.lost[node] = (f"silent for more than {self.lost_after_s:g} s "
                                   "(deployment.lost_after_s)", time.time())

    def close(self) -> None:
        """Release the subscriber."""
        try:
            self._sub.undeclare()
        except Exception:  # noqa: BLE001
            pass
