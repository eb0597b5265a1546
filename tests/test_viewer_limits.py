"""The live viewer's resource limits: a browser that does not read gets frames dropped
(then is disconnected), never an unbounded buffer; at most MAX_CONNECTIONS connections and
headers within a timeout, so half-sent requests cannot exhaust the descriptors; a browser
that leaves early is forgotten quietly.
"""

from __future__ import annotations

import base64
import logging
import os
import socket
import time

import pytest

import mobman.viz.server as srv
from mobman.viz.server import _Server


def _handshake(port: int, read: bool = True) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port), timeout=5)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
               f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
               f"Sec-WebSocket-Version: 13\r\nOrigin: http://127.0.0.1:{port}\r\n\r\n"
               ).encode())
    if read:
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = s.recv(1)
            if not chunk:
                break
            head += chunk
        assert b"101" in head.split(b"\r\n")[0], head
    return s


def _wait(predicate, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.05)
    return False


@pytest.fixture
def server(monkeypatch):
    monkeypatch.setattr(srv, "HEADER_TIMEOUT_S", 1.0)
    monkeypatch.setattr(srv, "MAX_CONNECTIONS", 20)
    s = _Server("127.0.0.1")
    yield s
    s.close()


def test_slow_browsers_get_bounded_buffers(server):
    clients = [_handshake(server.port) for _ in range(4)]  # they never read again
    assert _wait(lambda: len(server._sockets) == 4)
    frame = os.urandom(256 << 10)
    for k in range(400):  # 100 MB per client if nothing were dropped
        server.submit("set_transform", f"/robot/{k % 3}", "", frame)
    server.flush(30)
    pending = [getattr(ws, "pending_bytes", 0) for ws in list(server._sockets)]
    assert all(p <= srv.MAX_CLIENT_BACKLOG_BYTES + len(frame) for p in pending), pending
    assert server.dropped_frames > 0
    for c in clients:
        c.close()


def test_a_browser_that_never_reads_the_scene_is_disconnected(server):
    blob = os.urandom(1 << 20)
    for k in range(40):  # scene objects are never dropped, so the backlog bound applies
        server.submit("set_object", f"/obj/{k}", "", blob)
    server.flush(30)
    client = _handshake(server.port)
    for k in range(40):
        server.submit("set_object", f"/more/{k}", "", blob)
    server.flush(30)
    assert _wait(lambda: len(server._sockets) == 0, 20)
    client.close()


def test_the_number_of_viewers_is_bounded(server, monkeypatch):
    monkeypatch.setattr(srv, "MAX_VIEWERS", 3)
    clients = [_handshake(server.port) for _ in range(5)]
    assert _wait(lambda: len(server._sockets) == 3)
    time.sleep(0.3)
    assert len(server._sockets) == 3
    for c in clients:
        c.close()


def test_half_sent_requests_neither_pile_up_nor_block(server):
    port = server.port
    half = []
    for _ in range(60):
        s = socket.create_connection(("127.0.0.1", port), timeout=5)
        s.sendall(b"GET /static/ HTTP/1.1\r\nHost: 127.0.0.1")  # never finished
        half.append(s)
    assert _wait(lambda: server.refused_connections > 0)
    # the header timeout closes the half-sent ones: the server answers again
    time.sleep(srv.HEADER_TIMEOUT_S + 1.0)
    closed = 0
    for s in half:
        s.settimeout(2)
        try:
            closed += s.recv(1) == b""
        except (TimeoutError, ConnectionResetError):
            closed += 1
        s.close()
    assert closed == len(half)
    ok = socket.create_connection(("127.0.0.1", port), timeout=5)
    ok.sendall(f"GET /static/ HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n".encode())
    assert ok.recv(12).startswith(b"HTTP/1.1 200")
    ok.close()


def test_a_browser_closing_early_is_quiet(server, caplog, capfd):
    blob = os.urandom(64 << 10)
    for k in range(50):
        server.submit("set_object", f"/obj/{k}", "", blob)
    server.flush(10)
    with caplog.at_level(logging.DEBUG):
        for _ in range(10):
            c = _handshake(server.port, read=False)
            c.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
            c.close()  # reset while the scene is being sent
        for k in range(50):
            server.submit("set_transform", f"/obj/{k}", "", blob)
        server.flush(10)
        time.sleep(0.5)
        server.flush(10)
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert not errors, [r.getMessage() for r in errors]
    assert "Traceback" not in capfd.readouterr().err
    assert _wait(lambda: len(server._sockets) == 0)
