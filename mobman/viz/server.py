"""The live viewer's web server: meshcat's viewer files and websocket on one address.

meshcat's own ``ZMQWebSocketBridge`` binds its web server to every interface
(``app.listen(port)`` without an address) and takes fixed default ports. ``_Server``
serves the same viewer files and websocket protocol itself, from a tornado server in a
background thread bound to the given address on a free port; drawing commands are packed in
the caller's thread (``_ServerWindow``) and handed to the server loop without a ZMQ
round trip. A browser that connects late gets the current scene (the server keeps meshcat's
scene tree). Every request passes the checks of :mod:`mobman.viz.host_guard` before it is
routed.
"""

from __future__ import annotations

import contextlib
import threading
import webbrowser
from typing import Any

from mobman.errors import VizError
from mobman.viz.host_guard import _HostGuard, _is_loopback, _local_ip, _machine_names
from mobman.viz.viewer_page import camera_js, viewer_root

_COMMANDS = ("set_transform", "set_object", "delete", "set_property", "set_animation")
#: commands a slow client may miss: the next one of the same kind supersedes them
_DROPPABLE = frozenset({"set_transform", "set_property", "set_animation"})
#: bytes queued for one browser beyond which its frames are dropped (it does not read fast
#: enough), and beyond which it is disconnected (it does not read at all)
MAX_CLIENT_BUFFER_BYTES = 4 << 20
MAX_CLIENT_BACKLOG_BYTES = 32 << 20
#: the most browsers (websockets) and TCP connections served at once
MAX_VIEWERS = 16
MAX_CONNECTIONS = 64
#: the longest wait for a request's headers (or an idle keep-alive connection) [s]
HEADER_TIMEOUT_S = 10.0
#: the largest request header accepted [bytes]
MAX_HEADER_BYTES = 16 << 10

_PAGE = """<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>mobman live</title>
<style>body { margin: 0; } #meshcat-pane { width: 100vw; height: 100vh; overflow: hidden; }
</style></head>
<body>
<div id="meshcat-pane"></div>
<script src="main.min.js"></script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
%(camera)s
mobmanFollowCamera(viewer, MeshCat.THREE);
viewer.connect();
</script>
</body>
</html>
"""


def _quiet_disconnects(loop: Any, context: dict) -> None:
    """The event loop's handler of unretrieved errors: a browser that closed its connection
    early (a closed stream or websocket) is normal, everything else is reported as usual.
    """
    exc = context.get("exception")
    names = {type(exc).__name__} if exc is not None else set()
    if names & {"StreamClosedError", "WebSocketClosedError", "ConnectionResetError",
                "BrokenPipeError"}:
        return
    loop.default_exception_handler(context)


class _Server:
    """meshcat's viewer (static files + websocket) on one address, in a daemon thread."""

    def __init__(self, host: str, port: int = 0, timeout_s: float = 10.0) -> None:
        self.host = host
        self.port = 0
        self._lock = threading.Lock()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._loop: Any = None
        self._sockets: set[Any] = set()
        self.refused_connections = 0  #: TCP connections closed at once (over the limit)
        self.dropped_frames = 0  #: frames not sent to a slow browser
        self.guard = _HostGuard(host, 0)
        self._names = sorted(_machine_names()) if not _is_loopback(host) else []
        from meshcat.servers.tree import SceneTree

        self.tree = SceneTree()
        self._thread = threading.Thread(target=self._run, args=(port,), daemon=True,
                                        name="mobman-meshcat-server")
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise VizError("the meshcat server thread did not start")
        if self._error is not None:
            raise VizError(f"cannot serve meshcat on {host}: {self._error}") from self._error

    # server thread --------------------------------------------------------
    def _run(self, port: int) -> None:
        import asyncio

        import tornado.httpserver
        import tornado.netutil
        import tornado.web
        import tornado.websocket

        server = self

        class WebSocket(tornado.websocket.WebSocketHandler):
            def check_origin(self, origin: str) -> bool:  # noqa: D102
                # tornado calls this only for origins it sees as cross-origin; the guard
                # has already checked every request in Guarded.find_handler
                return server.guard.origin_ok(origin, _local_ip(self.request))

            def open(self) -> None:  # noqa: D102
                if len(server._sockets) >= MAX_VIEWERS:
                    self.close(1013, f"mobman viewer: at most {MAX_VIEWERS} viewers at once")
                    return
                self.pending_bytes = 0
                self.dropped_frames = 0
                server._sockets.add(self)
                server._send_scene(self)

            def on_message(self, message: Any) -> None:  # noqa: D102
                pass  # image capture replies are not used

            def on_close(self) -> None:  # noqa: D102
                server._sockets.discard(self)

        page = (_PAGE % {"camera": camera_js()}).encode("utf-8")

        class Page(tornado.web.RequestHandler):
            def get(self) -> None:  # noqa: D102
                self.set_header("Content-Type", "text/html; charset=utf-8")
                self.set_header("Cache-Control", "no-store")
                self.write(page)

        class NoCache(tornado.web.StaticFileHandler):
            def set_extra_headers(self, path: str) -> None:  # noqa: D102
                self.set_header("Cache-Control", "no-store, no-cache, must-revalidate, max-age=0")

        class Refused(tornado.web.RequestHandler):
            def prepare(self) -> None:  # noqa: D102
                self.set_status(403)
                self.set_header("Content-Type", "text/plain; charset=utf-8")
                self.set_header("Cache-Control", "no-store")
                self.finish("403 Forbidden: the mobman viewer answers only requests whose "
                            "Host and Origin name its own address and port\n")

        class Guarded(tornado.web.Application):
            """Routes a request whose Host or Origin is not accepted to ``Refused``."""

            def find_handler(self, request: Any, **kwargs: Any) -> Any:  # noqa: D102
                if not server.guard.request_ok(request):
                    return self.get_handler_delegate(request, Refused)
                return super().find_handler(request, **kwargs)

        try:
            loop = asyncio.new_event_loop()
            asyncio.set_event_loop(loop)
            app = Guarded([
                (r"/static/(?:index.html)?", Page),
                (r"/static/(.*)", NoCache, {"path": viewer_root()}),
                (r"/", WebSocket),
            ], log_function=lambda handler: None)
            socks = tornado.netutil.bind_sockets(port, address=self.host)
            class Limited(tornado.httpserver.HTTPServer):
                """At most MAX_CONNECTIONS connections (the rest closed at once), headers
                within HEADER_TIMEOUT_S: half-sent requests cannot exhaust the descriptors.
                """

                def handle_stream(self, stream: Any, address: Any) -> None:  # noqa: D102
                    if len(getattr(self, "_connections", ())) >= MAX_CONNECTIONS:
                        server.refused_connections += 1
                        stream.close()
                        return
                    super().handle_stream(stream, address)

            http = Limited(app, idle_connection_timeout=HEADER_TIMEOUT_S,
                           body_timeout=HEADER_TIMEOUT_S, max_header_size=MAX_HEADER_BYTES)
            loop.set_exception_handler(_quiet_disconnects)
            http.add_sockets(socks)
            self.port = socks[0].getsockname()[1]
            self.guard = _HostGuard(self.host, self.port, self._names)
            self._loop = loop
        except BaseException as err:  # reported to the constructor
            self._error = err
            self._ready.set()
            return
        self._ready.set()
        try:
            loop.run_forever()
        finally:
            http.stop()
            for ws in list(self._sockets):
                ws.close()
            loop.run_until_complete(asyncio.sleep(0))
            loop.close()

    def _send_scene(self, ws: Any) -> None:
        from meshcat.servers.tree import walk

        with self._lock:
            blobs = []
            for node in walk(self.tree):
                if node.object is not None:
                    blobs.append(node.object)
                props = node.properties
                blobs.extend(props.values() if isinstance(props, dict) else props)
                if node.transform is not None:
                    blobs.append(node.transform)
                if node.animation is not None:
                    blobs.append(node.animation)
        for blob in blobs:
            if not self._send(ws, blob, droppable=False):
                return

    def _send(self, ws: Any, data: bytes, droppable: bool) -> bool:
        """Queue ``data`` for one browser, within its buffer bound: a droppable frame is left
        out while the browser is behind, and a browser that stops reading is disconnected.
        A browser that has gone is forgotten quietly. False when ``ws`` is gone.
        """
        pending = getattr(ws, "pending_bytes", 0)
        if droppable and pending > MAX_CLIENT_BUFFER_BYTES:
            ws.dropped_frames = getattr(ws, "dropped_frames", 0) + 1
            self.dropped_frames += 1
            return True
        if pending > MAX_CLIENT_BACKLOG_BYTES:
            self._sockets.discard(ws)
            with contextlib.suppress(Exception):
                ws.close(1008, "mobman viewer: the browser does not read its updates")
            return False
        try:
            future = ws.write_message(data, binary=True)
        except Exception:  # noqa: BLE001 - closed meanwhile: on_close removes it
            self._sockets.discard(ws)
            return False
        ws.pending_bytes = pending + len(data)

        def sent(f: Any, n: int = len(data)) -> None:
            ws.pending_bytes = max(getattr(ws, "pending_bytes", n) - n, 0)
            if not f.cancelled():
                f.exception()  # retrieved: a closed socket is not an error to report

        future.add_done_callback(sent)
        return True

    def _handle(self, cmd: str, path_str: str, key: str, data: bytes) -> None:
        from meshcat.servers.tree import SceneTree, find_node

        path = [p for p in path_str.split("/") if p]
        with self._lock:
            if cmd == "delete":
                if path:
                    parent = find_node(self.tree, path[:-1])
                    parent.pop(path[-1], None)
                else:
                    self.tree = SceneTree()
            else:
                node = find_node(self.tree, path)
                if cmd == "set_object":
                    node.object = data
                    node.properties = {}
                elif cmd == "set_transform":
                    node.transform = data
                elif cmd == "set_property":
                    if not isinstance(node.properties, dict):
                        node.properties = {}
                    node.properties[key] = data
                elif cmd == "set_animation":
                    node.animation = data
        droppable = cmd in _DROPPABLE
        for ws in list(self._sockets):
            self._send(ws, data, droppable)

    # caller thread --------------------------------------------------------
    def submit(self, cmd: str, path: str, key: str, data: bytes) -> None:
        """Queue one packed command for the server loop (thread-safe)."""
        if cmd not in _COMMANDS:
            raise VizError(f"unknown meshcat command {cmd!r}")
        loop = self._loop
        if loop is None or loop.is_closed():
            raise VizError("the viewer is closed")
        loop.call_soon_threadsafe(self._handle, cmd, path, key, data)

    def object_paths(self) -> list[str]:
        """Paths of every node holding an object in the server's scene tree."""
        out: list[str] = []

        def visit(node: Any, prefix: str) -> None:
            if node.object is not None:
                out.append(prefix or "/")
            for name, child in list(node.items()):
                visit(child, f"{prefix}/{name}")

        with self._lock:
            visit(self.tree, "")
        return out

    def flush(self, timeout_s: float = 5.0) -> None:
        """Wait until the server loop has handled every command queued so far."""
        done = threading.Event()
        self._loop.call_soon_threadsafe(done.set)
        if not done.wait(timeout_s):
            raise VizError("the meshcat server loop is not responding")

    def close(self) -> None:
        """Stop the loop and the thread (idempotent)."""
        loop = self._loop
        if loop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(loop.stop)
            self._thread.join(5.0)
        self._loop = None


class _ServerWindow:
    """A meshcat ``ViewerWindow`` stand-in that hands packed commands to a ``_Server``."""

    def __init__(self, server: _Server, web_url: str) -> None:
        self.server = server
        self.web_url = web_url

    def send(self, command: Any) -> None:
        import umsgpack

        data = command.lower()
        self.server.submit(data["type"], data.get("path", ""), str(data.get("property", "")),
                           umsgpack.packb(data))

    def open(self) -> _ServerWindow:
        webbrowser.open(self.web_url, new=2)
        return self
