"""The links of the deployed team: network faults at the sending side, delivery in simulated
time, and the per-link statistics of the ``network`` summary block.

A :class:`Sender` publishes a node's messages on one key. ``[network]`` acts there, on the real
Zenoh link: a message is dropped with probability ``loss`` (seeded: a run is reproducible), and
its ``deliver_t`` is set to its time plus ``latency_s`` plus a uniform ``[0, jitter_s]``. The
frame itself travels at once; in lock-step the receiver uses its content only from the control
step whose simulated time reaches ``deliver_t`` (the newest such message; older ones are
superseded), so an added latency delays the content by whole control periods, as a real link
with that latency would, while the run stays reproducible and as fast as the machine allows.
On wall time (``deployment.clock = "wall"``) ``deliver_t`` is the sender's wall clock plus the
delay [s since the epoch], and the receiver uses the content once its own wall clock reaches
it (across machines: with synchronized clocks).

An :class:`Inbox` keeps per link (kind, sender) the frames not yet used and the statistics:
messages, lost (gaps in the sequence numbers), latency (the receiver's wall clock minus the
sender's ``sent_ns``: meaningful across machines only with synchronized clocks), late (a step
that had to use an older message or none). A node's inbox receives on the node's own loop
(:meth:`Inbox.listen`): one Zenoh subscriber with a FIFO channel, read by the thread that
waits, so that a frame costs one wake-up of that thread and no hand-off through a thread of
the subscriber's; the waits' timeouts come from an alarm thread that wakes the loop through
the same channel (an empty sample published to this session only), and only when a timeout
passes.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mobman.deployment.messages import (
    BUNDLE_MAGIC,
    Message,
    MessageError,
    bundle,
    decode,
    encode,
    unbundle,
)

__all__ = ["Inbox", "LinkFaults", "LinkStats", "Sender"]

#: slack of the delivery-time comparison [s] (round-off of t + 0)
DELIVER_EPS = 1e-9
#: frames a node's FIFO channel holds before Zenoh's receiving thread waits for the loop
FIFO_CAPACITY = 1024


@dataclass(frozen=True)
class LinkFaults:
    """``[network]``: added latency [s], uniform jitter [s], loss probability."""

    latency_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0


class Sender:
    """Publishes one node's messages on one key, with the link's faults (module doc)."""

    def __init__(self, session: Any, key_expr: str, faults: LinkFaults | None = None,
                 seed: int = 0, wall: bool = False) -> None:
        self.key_expr = key_expr
        self.wall = wall  #: deliver_t on the wall clock [s since the epoch] (wall-time mode)
        self.faults = faults or LinkFaults()
        self._pub = _publisher(session, key_expr)
        self._rng = np.random.default_rng(seed)
        self.sent = 0  #: messages put on the link
        self.dropped = 0  #: messages the loss model dropped
        self.encode_s = 0.0  #: wall time spent encoding frames [s]
        self.put_s = 0.0  #: wall time spent in Zenoh's put [s]
        self.last_put = -math.inf  #: ``time.perf_counter()`` of the last frame put [s]

    def send(self, msg: Message) -> bytes | None:
        """Publish ``msg`` (its ``deliver_t`` set from the faults): its frame, None if
        dropped.
        """
        f = self.faults
        if f.loss > 0.0 and self._rng.random() < f.loss:
            self.dropped += 1
            return None
        delay = f.latency_s + (f.jitter_s * self._rng.random() if f.jitter_s > 0 else 0.0)
        msg.deliver_t = (time.time() if self.wall else msg.t) + delay
        t0 = time.perf_counter()
        frame = encode(msg, time.time_ns())
        t1 = time.perf_counter()
        self._pub.put(frame)
        self.last_put = t2 = time.perf_counter()
        self.encode_s += t1 - t0
        self.put_s += t2 - t1
        self.sent += 1
        return frame

    def send_frames(self, frames: list[bytes]) -> None:
        """Publish frames already sent on their own links (their faults applied there), as
        one bundle (:func:`mobman.deployment.messages.bundle`).
        """
        t0 = time.perf_counter()
        payload = bundle(frames)
        t1 = time.perf_counter()
        self._pub.put(payload)
        self.last_put = t2 = time.perf_counter()
        self.encode_s += t1 - t0
        self.put_s += t2 - t1
        self.sent += 1

    def undeclare(self) -> None:
        """Release the publisher (errors of a closing session ignored)."""
        try:
            self._pub.undeclare()
        except Exception:  # noqa: BLE001 - the session may already be closed
            pass


def _publisher(session: Any, key_expr: str) -> Any:
    """A publisher whose frames go to the other sessions only (a node never reads its own)."""
    try:
        import zenoh
    except ImportError:  # pragma: no cover - zenoh is a dependency
        return session.declare_publisher(key_expr)
    return session.declare_publisher(key_expr, allowed_destination=zenoh.Locality.REMOTE)


class _Alarm:
    """Wakes a loop blocked on its FIFO channel once the time it asked for has passed (an
    empty sample published to the loop's own session). Asking for a later time than the one
    it sleeps until costs no wake-up: it sleeps on until then.
    """

    def __init__(self, publisher: Any) -> None:
        self._pub = publisher
        self._cond = threading.Condition()
        self._at = math.inf  # when the loop wants to be woken [perf_counter s]
        self._planned = math.inf  # when this thread wakes next [perf_counter s]
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="inbox-alarm", daemon=True)
        self._thread.start()

    def at(self, when: float) -> None:
        """Wake the loop at ``when`` [``time.perf_counter()`` s] unless it asks again first."""
        with self._cond:
            self._at = when
            if when < self._planned:
                self._cond.notify()

    def wake(self) -> None:
        """Wake the loop now (from any thread)."""
        try:
            self._pub.put(b"")
        except Exception:  # noqa: BLE001 - the session is closing
            pass

    def _run(self) -> None:
        with self._cond:
            while not self._stop:
                now = time.perf_counter()
                if self._at <= now:
                    self._at = self._planned = math.inf
                    self._cond.release()
                    try:
                        self.wake()
                    finally:
                        self._cond.acquire()
                    continue
                self._planned = self._at
                self._cond.wait(None if math.isinf(self._at) else self._at - now)

    def close(self) -> None:
        """Stop the thread and release the publisher."""
        with self._cond:
            self._stop = True
            self._cond.notify()
        self._thread.join(timeout=2.0)
        try:
            self._pub.undeclare()
        except Exception:  # noqa: BLE001 - the session may be closed already
            pass


@dataclass
class LinkStats:
    """What a receiver saw on one link (kind, sender)."""

    messages: int = 0
    first_seq: int = -1
    last_seq: int = -1
    last_t: float = 0.0  #: simulated time of the frame with the highest seq [s]
    late: int = 0
    latencies_ns: list[int] = field(default_factory=list)
    _seen: set[int] = field(default_factory=set)

    def add(self, msg: Message, now_ns: int) -> None:
        """Count ``msg``, received at ``now_ns`` [ns since the epoch]."""
        self.messages += 1
        self._seen.add(msg.seq)
        self.first_seq = msg.seq if self.first_seq < 0 else min(self.first_seq, msg.seq)
        if msg.seq >= self.last_seq:
            self.last_seq, self.last_t = msg.seq, msg.t
        self.latencies_ns.append(now_ns - msg.sent_ns)

    def summary(self, expected_last: int | None = None) -> dict[str, Any]:
        """``{messages, lost, latency_ms: {median, p99, max}, late}``; ``expected_last``: the
        last sequence number the sender sent (gaps at the end count as lost).
        """
        last = self.last_seq if expected_last is None else max(self.last_seq, expected_last)
        lost = (last + 1 - len(self._seen)) if last >= 0 else 0
        lat = np.asarray(self.latencies_ns, dtype=float) / 1e6
        return {"messages": self.messages, "lost": int(max(lost, 0)), "late": self.late,
                "latency_ms": {"median": float(np.median(lat)),
                               "p99": float(np.percentile(lat, 99)),
                               "max": float(lat.max())} if lat.size else None}


class Inbox:
    """The frames a node received, per link, and a condition to wait on (module doc).

    Args:
        on_message: called (on Zenoh's thread, under the inbox's lock) with every message,
            e.g. to note that its sender is alive.

    """

    #: the kinds a receiver waits for (kept until taken); the others (heartbeats) only count
    KEPT = frozenset(("state", "reference", "command", "report", "control"))

    def __init__(self, on_message: Callable[[Message], None] | None = None) -> None:
        self.cond = threading.Condition()
        self._pending: dict[tuple[str, str], list[Message]] = {}
        self.stats: dict[tuple[str, str], LinkStats] = {}
        self.errors: list[str] = []
        self._on_message = on_message
        #: the predicate the loop waits for (None: nobody waits): a message wakes the loop
        #: only once it holds, so that a plant waiting for n commands wakes once, not n times
        self._waiting: Callable[[], bool] | None = None
        self.decode_s = 0.0  #: wall time spent decoding frames [s]
        #: the kinds whose frames are also kept as received, to relay (:meth:`take_relayed`)
        self.relay: frozenset[str] = frozenset()
        self._relayed: list[bytes] = []
        self._sub: Any = None  # the FIFO subscriber read by the waiting loop (listen)
        self._alarm: _Alarm | None = None

    def listen(self, session: Any, key_expr: str, wake_key: str) -> None:
        """Receive the frames of ``key_expr`` on the waiting thread (module doc): one
        subscriber with a FIFO channel; ``wake_key``: a key the subscriber matches, on which
        the alarm wakes the loop with an empty sample seen by this session only.
        """
        import zenoh

        self._sub = session.declare_subscriber(key_expr,
                                               zenoh.handlers.FifoChannel(FIFO_CAPACITY))
        self._alarm = _Alarm(session.declare_publisher(
            wake_key, allowed_destination=zenoh.Locality.SESSION_LOCAL))

    def notify(self) -> None:
        """Wake the waiting loop to evaluate its predicate again (from any thread: e.g. a
        liveliness callback that changed what the predicate reads).
        """
        with self.cond:
            self.cond.notify_all()
        if self._alarm is not None:
            self._alarm.wake()

    def close(self) -> None:
        """Stop the alarm and release the subscriber (errors of a closing session ignored)."""
        if self._alarm is not None:
            self._alarm.close()
        if self._sub is not None:
            try:
                self._sub.undeclare()
            except Exception:  # noqa: BLE001
                pass

    def callback(self, sample: Any) -> None:
        """Take one sample: decode, count, store, wake the waiters (an empty sample is the
        alarm's wake-up: nothing to take).
        """
        now = time.time_ns()
        t0 = time.perf_counter()
        payload = sample.payload.to_bytes()
        if not payload:
            return
        try:
            if payload[:2] == BUNDLE_MAGIC:
                frames: list[Any] = unbundle(payload)
                msgs = [decode(f) for f in frames]
            else:
                frames, msgs = [payload], [decode(payload)]
            self.decode_s += time.perf_counter() - t0  # (a float add: atomic enough)
        except MessageError as exc:
            with self.cond:
                self.errors.append(f"{sample.key_expr}: {exc}")
                self.cond.notify_all()
            return
        for msg, frame in zip(msgs, frames, strict=True):
            if msg.kind in self.relay:
                self._relayed.append(bytes(frame))
            self.put(msg, now)

    def take_relayed(self) -> list[bytes]:
        """The frames of the :attr:`relay` kinds received since the last call, as received."""
        with self.cond:
            out, self._relayed = self._relayed, []
        return out

    def put(self, msg: Message, now_ns: int | None = None) -> None:
        """Store a decoded message (what :meth:`callback` does)."""
        link = (msg.kind, msg.sender)
        with self.cond:
            st = self.stats.get(link)
            if st is None:
                st = self.stats[link] = LinkStats()
            st.add(msg, time.time_ns() if now_ns is None else now_ns)
            if self._on_message is not None:
                self._on_message(msg)
            if msg.kind in self.KEPT:  # a heartbeat wakes nobody: silence is checked on time
                self._pending.setdefault(link, []).append(msg)
                if self._sub is None:  # received on another thread: wake the waiter
                    waiting = self._waiting
                    if waiting is None or waiting():
                        self.cond.notify_all()

    def newest_seq(self, kind: str, sender: str) -> int:
        """The highest sequence number received on the link (-1: none); call under ``cond``."""
        st = self.stats.get((kind, sender))
        return -1 if st is None else st.last_seq

    def wait(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Wait until ``predicate()`` (evaluated under the lock, also by the receiving thread
        to decide whether to wake the waiter) or the timeout [s wall]; one waiting thread.
        With :meth:`listen`, the waiting thread takes the frames from the channel itself.
        """
        if self._sub is not None:
            return self._pull(predicate, timeout_s)
        with self.cond:
            self._waiting = predicate
            try:
                return self.cond.wait_for(predicate, timeout=max(timeout_s, 0.0))
            finally:
                self._waiting = None

    def _pull(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """:meth:`wait` reading the FIFO channel on this thread."""
        sub, alarm = self._sub, self._alarm
        end = time.perf_counter() + max(timeout_s, 0.0)
        while True:
            sample = sub.try_recv()
            while sample is not None:  # every frame already there, before the predicate
                self.callback(sample)
                sample = sub.try_recv()
            with self.cond:
                if predicate():
                    return True
            if time.perf_counter() >= end:
                return False
            alarm.at(end)
            self.callback(sub.recv())

    def take(self, kind: str, sender: str, t: float, seq: int) -> Message | None:
        """The newest message on the link with ``seq`` at most ``seq`` whose content is
        deliverable at simulated time ``t`` (``deliver_t <= t``; of several with the same seq,
        the last one received); older ones are dropped.
        None if there is none (the caller holds what it had).
        """
        with self.cond:
            pending = self._pending.get((kind, sender))
            if not pending:
                return None
            best, keep = None, []
            for m in pending:
                if m.seq <= seq and m.deliver_t <= t + DELIVER_EPS:
                    if best is None or m.seq >= best.seq:  # of equal seqs: the last one
                        best = m
                else:
                    keep.append(m)
            if best is not None:
                keep = [m for m in keep if m.seq > best.seq]
            self._pending[(kind, sender)] = keep
            return best

    def note_late(self, kind: str, sender: str) -> None:
        """Count a step that used an older message of the link (or none)."""
        with self.cond:
            st = self.stats.get((kind, sender))
            if st is None:
                st = self.stats[(kind, sender)] = LinkStats()
            st.late += 1
