"""The live viewer answers only requests whose Host (and Origin) name its own address: a web
page that points its own name at 127.0.0.1 (DNS rebinding) gets 403, its websocket no upgrade.
Every server here listens on loopback only and is closed by its fixture or ``with`` block."""

from __future__ import annotations

import asyncio
import base64
import http.client
import os
import socket

import pytest

pytest.importorskip("meshcat")
pytest.importorskip("tornado")

from mobman.viz.live import _HostGuard, _is_loopback, _machine_names, _Server  # noqa: E402
from mobman.viz.scene import VizError  # noqa: E402

TIMEOUT_S = 5.0


def _request(port: int, host_header: str | None, path: str = "/static/",
             headers: dict[str, str] | None = None, addr: str = "127.0.0.1") -> int:
    """Status of one GET with exactly this Host header (None: no Host header)."""
    conn = http.client.HTTPConnection(addr, port, timeout=TIMEOUT_S)
    try:
        conn.putrequest("GET", path, skip_host=True, skip_accept_encoding=True)
        if host_header is not None:
            conn.putheader("Host", host_header)
        for key, value in (headers or {}).items():
            conn.putheader(key, value)
        conn.endheaders()
        resp = conn.getresponse()
        if resp.status != 101:  # a switched connection has no body to read
            resp.read()
        return resp.status
    finally:
        conn.close()


def _upgrade(port: int, host_header: str, origin: str | None, addr: str = "127.0.0.1",
             **extra: str) -> int:
    """Status of a browser-like WebSocket handshake on ``/`` (101: upgraded)."""
    headers = {"Upgrade": "websocket", "Connection": "Upgrade",
               "Sec-WebSocket-Key": base64.b64encode(os.urandom(16)).decode(),
               "Sec-WebSocket-Version": "13"}
    if origin is not None:
        headers["Origin"] = origin
    headers.update({k.replace("_", "-"): v for k, v in extra.items()})
    return _request(port, host_header, "/", headers, addr)


def _tiny_robot():
    """One prismatic joint carrying a box: enough for the viewer to draw (no URDF)."""
    from types import SimpleNamespace

    import coal
    import numpy as np
    import pinocchio as pin

    model = pin.Model()
    jid = model.addJoint(0, pin.JointModelPX(), pin.SE3.Identity(), "base_x")
    model.appendBodyToJoint(jid, pin.Inertia.Random(), pin.SE3.Identity())
    geom = pin.GeometryModel()
    box = pin.GeometryObject("platform", jid, pin.SE3.Identity(), coal.Box(0.6, 0.5, 0.4))
    box.meshColor = np.array([0.35, 0.35, 0.4, 1.0])
    geom.addGeometryObject(box)
    return SimpleNamespace(name="tiny", model=model, visual_model=geom,
                           ee_position=lambda q: np.array([q[0], 0.0, 0.5]))


def _ipv6_loopback() -> bool:
    if not socket.has_ipv6:
        return False
    try:
        with socket.socket(socket.AF_INET6, socket.SOCK_STREAM) as s:
            s.bind(("::1", 0))
        return True
    except OSError:
        return False


@pytest.fixture(scope="module")
def server():
    srv = _Server("127.0.0.1")
    try:
        yield srv
    finally:
        srv.close()


# ----------------------------------------------------------------------------- Host
@pytest.mark.parametrize("host, status", [
    ("127.0.0.1:{port}", 200),
    ("localhost:{port}", 200),
    ("LocalHost:{port}", 200),
    ("127.4.5.6:{port}", 200),
    ("[::1]:{port}", 200),
    ("[::ffff:127.0.0.1]:{port}", 200),
    ("evil.example:{port}", 403),
    ("localhost.evil.example:{port}", 403),
    ("127.0.0.1.evil.example:{port}", 403),
    ("0.0.0.0:{port}", 403),
    ("192.168.1.5:{port}", 403),
    ("127.0.0.1", 403),  # no port: port 80
    ("127.0.0.1:{other}", 403),
    ("127.0.0.1:{port}:1", 403),
    ("[::1:{port}", 403),
])
def test_host_header(server, host, status):
    port = server.port
    assert _request(port, host.format(port=port, other=port + 1)) == status


def test_refused_on_every_path(server):
    """The check sits before routing: the static files and unknown paths are guarded too."""
    for path in ("/static/main.min.js", "/static/index.html", "/nowhere"):
        assert _request(server.port, f"evil.example:{server.port}", path) == 403
    assert _request(server.port, f"127.0.0.1:{server.port}", "/static/main.min.js") == 200


def test_origin_on_plain_requests(server):
    port = server.port
    ok = f"127.0.0.1:{port}"
    assert _request(port, ok, headers={"Origin": f"http://127.0.0.1:{port}"}) == 200
    assert _request(port, ok, headers={"Origin": f"http://localhost:{port}"}) == 200
    for origin in ("http://evil.example", f"http://evil.example:{port}", "null",
                   f"https://127.0.0.1:{port}", f"http://127.0.0.1:{port}/x",
                   f"http://user@127.0.0.1:{port}", "http://127.0.0.1"):
        assert _request(port, ok, headers={"Origin": origin}) == 403, origin


# ----------------------------------------------------------------------------- WebSocket
def test_websocket_origin(server):
    port = server.port
    ok = f"127.0.0.1:{port}"
    assert _upgrade(port, ok, "http://evil.example") == 403
    assert _upgrade(port, ok, f"http://127.0.0.1:{port}") == 101
    assert _upgrade(port, ok, None) == 101  # a non-browser client (browsers send Origin)
    # full DNS rebinding: the page's own name in Host and Origin, even "same-origin"
    evil = f"evil.example:{port}"
    assert _upgrade(port, evil, f"http://{evil}") == 403
    assert _upgrade(port, evil, f"http://{evil}", Sec_Fetch_Site="same-origin") == 403
    assert _upgrade(port, ok, "http://evil.example", Sec_Fetch_Site="same-origin") == 403


async def _first_messages(url: str, origin: str, n: int) -> list[bytes]:
    import tornado.httpclient
    import tornado.websocket

    request = tornado.httpclient.HTTPRequest(url, headers={"Origin": origin},
                                             connect_timeout=TIMEOUT_S,
                                             request_timeout=TIMEOUT_S)
    ws = await asyncio.wait_for(tornado.websocket.websocket_connect(request), TIMEOUT_S)
    try:
        return [await asyncio.wait_for(ws.read_message(), TIMEOUT_S) for _ in range(n)]
    finally:
        ws.close()


def test_live_viewer_browser_case():
    """A browser on http://127.0.0.1:PORT/static/ gets the page and the scene over its
    websocket; the same websocket from another origin is refused."""
    import tornado.httpclient

    from mobman.viz import LiveViewer

    robot = _tiny_robot()
    with LiveViewer([robot], speed=float("inf")) as viewer:
        port = viewer.port
        assert viewer.url == f"http://127.0.0.1:{port}/static/"
        assert _request(port, f"127.0.0.1:{port}") == 200
        assert _request(port, f"localhost:{port}") == 200
        assert _request(port, f"evil.example:{port}") == 403
        ws_url = f"ws://127.0.0.1:{port}/"
        messages = asyncio.run(_first_messages(ws_url, f"http://127.0.0.1:{port}", 2))
        assert all(isinstance(m, bytes) and m for m in messages)
        with pytest.raises(tornado.httpclient.HTTPClientError) as err:
            asyncio.run(_first_messages(ws_url, "http://evil.example", 1))
        assert err.value.code == 403


# ----------------------------------------------------------------------------- IPv6
@pytest.mark.skipif(not _ipv6_loopback(), reason="no IPv6 loopback on this machine")
def test_ipv6_loopback_viewer():
    """host="::1" is loopback (no allow_remote needed) and answers to [::1]:PORT."""
    from mobman.viz import LiveViewer

    robot = _tiny_robot()
    with LiveViewer([robot], host="::1", speed=float("inf")) as viewer:
        port = viewer.port
        assert viewer.url == f"http://[::1]:{port}/static/"
        assert _request(port, f"[::1]:{port}", addr="::1") == 200
        assert _request(port, f"localhost:{port}", addr="::1") == 200
        assert _request(port, f"evil.example:{port}", addr="::1") == 403
        assert _upgrade(port, f"[::1]:{port}", f"http://[::1]:{port}", addr="::1") == 101
        assert _upgrade(port, f"[::1]:{port}", "http://evil.example", addr="::1") == 403


# ----------------------------------------------------------------------------- rules
def test_loopback_hosts():
    for host in ("127.0.0.1", "127.0.0.2", "localhost", "::1", "[::1]"):
        assert _is_loopback(host), host
    for host in ("0.0.0.0", "::", "", "192.0.2.1"):
        assert not _is_loopback(host), host
    with pytest.raises(VizError):
        from mobman.viz import LiveViewer

        LiveViewer([object()], host="192.0.2.1")


def test_guard_beyond_loopback():
    """With allow_remote: the served address/name, the connection's local address and the
    machine's names; never the wildcard itself or another name."""
    wild = _HostGuard("0.0.0.0", 8000, ["mybox", "mybox.lan"])
    assert wild.host_ok("mybox:8000") and wild.host_ok("MyBox.LAN:8000")
    assert wild.host_ok("127.0.0.1:8000") and wild.host_ok("localhost:8000")
    assert wild.host_ok("192.168.1.5:8000", local_ip="192.168.1.5")
    assert not wild.host_ok("192.168.1.5:8000", local_ip="10.0.0.1")
    assert not wild.host_ok("192.168.1.5:8000")
    assert not wild.host_ok("0.0.0.0:8000", local_ip="0.0.0.0")
    assert not wild.host_ok("evil.example:8000") and not wild.host_ok("mybox:8001")
    assert wild.origin_ok("http://mybox:8000") and not wild.origin_ok("http://evil.example")
    assert wild.origin_ok("http://[fe80::1]:8000", local_ip="fe80::1%eth0")
    named = _HostGuard("viewer.lab", 8000)
    assert named.host_ok("viewer.lab:8000") and not named.host_ok("other.lab:8000")
    fixed = _HostGuard("192.168.1.5", 8000)
    assert fixed.host_ok("192.168.1.5:8000") and not fixed.host_ok("192.168.1.6:8000")
    assert socket.gethostname().lower() in _machine_names()
