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

import threading
import webbrowser
from typing import Any

from mobman.errors import VizError
from mobman.viz.host_guard import _HostGuard, _is_loopback, _local_ip, _machine_names
from mobman.viz.viewer_page import camera_js, viewer_root

_COMMANDS = ("set_transform", "set_object", "delete", "set_property", "set_animation")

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
            http = tornado.httpserver.HTTPServer(app)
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
            ws.write_message(blob, binary=True)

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
        for ws in list(self._sockets):
            try:
                ws.write_message(data, binary=True)
            except Exception:  # a closing socket; on_close removes it  # noqa: BLE001
                self._sockets.discard(ws)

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
