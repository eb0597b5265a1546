"""Which requests the live viewer's server answers: its ``Host`` and ``Origin`` checks.

Every request is checked against the address and port the viewer serves on, before it is
routed (against DNS rebinding: a web page whose own name the attacker points at 127.0.0.1
would otherwise reach the viewer from the user's browser). The ``Host`` header must name
port :attr:`mobman.viz.live.LiveViewer.port` and one of the accepted hosts; an ``Origin``
header, when the request has one (always on a browser's WebSocket upgrade), must be
``http://`` with one of the accepted hosts and the same port; ``Origin: null`` is refused.
Anything else gets ``403 Forbidden`` (for the WebSocket: the upgrade is refused). Accepted
hosts:

* always: every loopback address (``127.0.0.1``, any ``127.x.y.z``, ``[::1]``, IPv4-mapped
  ``[::ffff:127.x.y.z]``), the name ``localhost``, and the host the viewer was given (e.g. a
  name that resolves to loopback only);
* when serving beyond loopback (``allow_remote``): also the address or name it serves on
  (not ``0.0.0.0`` / ``::`` themselves), the address of this machine that the connection
  came in on (what a browser on another machine sends for ``http://<that address>:PORT/``),
  and this machine's own names (``socket.gethostname()`` and ``socket.getfqdn()``). To
  browse under another name, serve on it: ``host=<name>`` with ``allow_remote``.

Names are compared case-insensitively and exactly (no trailing dot, no sub-domains);
IP literals are compared as addresses (browsers send them in canonical form).
"""

from __future__ import annotations

import ipaddress
import socket
from collections.abc import Sequence
from typing import Any


def _loopback_ip(ip: ipaddress.IPv4Address | ipaddress.IPv6Address) -> bool:
    """A loopback address of either family (``127.0.0.0/8``, ``::1``, ``::ffff:127.x.y.z``)."""
    mapped = getattr(ip, "ipv4_mapped", None)
    return ip.is_loopback or (mapped is not None and mapped.is_loopback)


def _is_loopback(host: str) -> bool:
    """Whether every address ``host`` resolves to (it is bound to all of them) is loopback."""
    name = host.strip()
    if name.startswith("[") and name.endswith("]"):
        name = name[1:-1]
    if not name:
        return False
    try:
        infos = socket.getaddrinfo(name, None, type=socket.SOCK_STREAM)
        ips = {ipaddress.ip_address(str(info[4][0]).split("%")[0]) for info in infos}
    except (OSError, UnicodeError, ValueError):
        return False
    return bool(ips) and all(_loopback_ip(ip) for ip in ips)


def _split_authority(value: str, default_port: int) -> tuple[str, int] | None:
    """``host[:port]`` or ``[v6][:port]`` -> (lower-case host, no brackets; port), or None."""
    if value.startswith("["):
        end = value.find("]")
        if end < 0:
            return None
        host, rest = value[1:end], value[end + 1:]
        try:
            ipaddress.IPv6Address(host)
        except ValueError:
            return None
    else:
        host, colon, port = value.partition(":")
        rest = colon + port
    if not host:
        return None
    if not rest:
        return host.lower(), default_port
    digits = rest[1:]
    if rest[0] != ":" or not (digits.isascii() and digits.isdigit()) or len(digits) > 5:
        return None
    return host.lower(), int(digits)


def _machine_names() -> set[str]:
    """The names of this machine (lower case)."""
    names = set()
    for get in (socket.gethostname, socket.getfqdn):
        try:
            names.add(get().strip().lower())
        except OSError:
            pass
    names.discard("")
    return names


class _HostGuard:
    """Which ``Host`` and ``Origin`` headers the viewer answers (see the module docstring).

    Args:
        host: the address or name the server is bound to.
        port: the port it listens on.
        names: further accepted host names (this machine's, when serving beyond loopback).

    """

    def __init__(self, host: str, port: int, names: Sequence[str] = ()) -> None:
        self.port = int(port)
        served = host.strip().strip("[]").lower()
        self.names = {"localhost", *(n.lower() for n in names)}
        self.ips: set[ipaddress.IPv4Address | ipaddress.IPv6Address] = set()
        try:
            ip = ipaddress.ip_address(served)
        except ValueError:
            if served:
                self.names.add(served)
        else:
            if not ip.is_unspecified:
                self.ips.add(ip)

    def _host_ok(self, host: str, local_ip: str | None) -> bool:
        try:
            ip = ipaddress.ip_address(host)
        except ValueError:
            return host in self.names
        if _loopback_ip(ip) or ip in self.ips:
            return True
        if local_ip is None or ip.is_unspecified:
            return False
        try:
            return ip == ipaddress.ip_address(local_ip.split("%")[0])
        except ValueError:
            return False

    def host_ok(self, value: str | None, local_ip: str | None = None) -> bool:
        """Whether a ``Host`` header names this server (``local_ip``: the connection's)."""
        if not value:
            return False
        parsed = _split_authority(value.strip(), 80)
        return (parsed is not None and parsed[1] == self.port
                and self._host_ok(parsed[0], local_ip))

    def origin_ok(self, value: str | None, local_ip: str | None = None) -> bool:
        """Whether an ``Origin`` header is a page of this server (absent: None, accepted)."""
        if value is None:
            return True
        value = value.strip()
        if value[:7].lower() != "http://":
            return False  # also "null" (sandboxed frames, file: pages) and https
        authority = value[7:]
        if not authority or any(c in authority for c in "/?#@\\ \t"):
            return False
        parsed = _split_authority(authority, 80)
        return (parsed is not None and parsed[1] == self.port
                and self._host_ok(parsed[0], local_ip))

    def request_ok(self, request: Any) -> bool:
        """Check a tornado ``HTTPServerRequest``: its ``Host`` and (if any) ``Origin``."""
        local_ip = _local_ip(request)
        headers = request.headers
        return (self.host_ok(headers.get("Host"), local_ip)
                and self.origin_ok(headers.get("Origin"), local_ip))


def _local_ip(request: Any) -> str | None:
    """The local address a tornado request came in on, or None if unknown."""
    try:
        return str(request.connection.stream.socket.getsockname()[0])
    except (AttributeError, OSError, IndexError, TypeError):
        return None
