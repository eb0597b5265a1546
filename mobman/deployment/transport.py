"""Zenoh sessions of the deployed team: endpoints, loopback by default, more settings passed
through.

Every node opens one session with multicast scouting off (no multicast in sandboxes, CI, many
robot networks). The plant node is a Zenoh router and listens; the other nodes are Zenoh
clients and connect to it, so every message goes through the plant's router (a star: each node
needs to reach the plant's endpoint only). Endpoints are Zenoh's (``tcp/127.0.0.1:7447``,
``tls/host:7447``, ...). ``deployment.zenoh`` passes any other Zenoh
setting through, by its configuration path: TLS (``transport/link/tls/...``), access control
(``access_control/...``), the lease (``transport/link/tx/lease``), and so on (Zenoh's
configuration reference).
"""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Mapping, Sequence
from typing import Any

from mobman.errors import MobmanError

__all__ = ["LOOPBACK", "DeploymentError", "free_port", "open_session", "session_config"]

#: the address nodes bind to unless configured otherwise
LOOPBACK = "127.0.0.1"
#: Zenoh's runtimes (``ZENOH_RUNTIME``, unless the environment sets it): one worker thread
#: each. A node has a handful of links and one frame or two per control step on each: with
#: two receiving workers (Zenoh's default) every frame also wakes the idle one, twice the
#: thread switches for nothing (measured: docs/deployment.md)
ZENOH_RUNTIME = ("(app: (worker_threads: 1), acc: (worker_threads: 1), "
                 "tx: (worker_threads: 1), rx: (worker_threads: 1), net: (worker_threads: 1))")


class DeploymentError(MobmanError):
    """A node could not start, connect or be reached (the message names the node)."""


def free_port(host: str = LOOPBACK) -> int:
    """A TCP port free on ``host`` now (bound to port 0, read, released): Zenoh does not say
    which port ``:0`` gave it, so the launcher picks one and passes it to every node.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def session_config(listen: Sequence[str] = (), connect: Sequence[str] = (),
                   extra: Mapping[str, Any] | None = None, mode: str = "client") -> Any:
    """A ``zenoh.Config``: ``mode`` (``"router"``, ``"client"``, ``"peer"``), no multicast
    scouting, the endpoints, ``extra`` (configuration path -> JSON value, applied last).
    """
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    for path, value in (extra or {}).items():
        try:
            c.insert_json5(str(path), json.dumps(_plain(value)))
        except Exception as exc:  # noqa: BLE001 - Zenoh's own error type, reported plainly
            raise DeploymentError(f"deployment.zenoh: {path!r} = {value!r}: {exc}") from None
    return c


def open_session(listen: Sequence[str] = (), connect: Sequence[str] = (),
                 extra: Mapping[str, Any] | None = None, mode: str = "client",
                 retry_s: float = 0.0) -> Any:
    """An open Zenoh session (:func:`session_config`); :class:`DeploymentError` if it fails
    (e.g. the listening port is taken). A client retries for ``retry_s`` [s wall] while
    nothing listens at its endpoints yet (nodes may start before the plant node).
    """
    import os

    import zenoh

    os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)  # read when the first session opens
    end = time.perf_counter() + retry_s
    while True:
        try:
            return zenoh.open(session_config(listen, connect, extra, mode))
        except DeploymentError:
            raise
        except Exception as exc:  # noqa: BLE001
            if time.perf_counter() < end:
                time.sleep(0.2)
                continue
            raise DeploymentError(f"could not open a Zenoh session (listen {list(listen)}, "
                                  f"connect {list(connect)}): {exc}") from None


def _plain(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value
