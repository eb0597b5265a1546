"""Live meshcat viewer of a running simulation, served on loopback only by default.

meshcat's own ``ZMQWebSocketBridge`` binds its web server to every interface
(``app.listen(port)`` without an address) and takes fixed default ports. This module serves
the same viewer files and websocket protocol itself, from a tornado server in a background
thread bound to ``127.0.0.1`` on a free port; drawing commands are packed in the caller's
thread and handed to the server loop without a ZMQ round trip. A browser that connects late
gets the current scene (the server keeps meshcat's scene tree).

Every request is checked against the address and port the viewer serves on, before it is
routed (against DNS rebinding: a web page whose own name the attacker points at 127.0.0.1
would otherwise reach the viewer from the user's browser). The ``Host`` header must name
port :attr:`LiveViewer.port` and one of the accepted hosts; an ``Origin`` header, when the
request has one (always on a browser's WebSocket upgrade), must be ``http://`` with one of
the accepted hosts and the same port; ``Origin: null`` is refused. Anything else gets
``403 Forbidden`` (for the WebSocket: the upgrade is refused). Accepted hosts:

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
import math
import socket
import threading
import time
import warnings
import webbrowser
from collections.abc import Sequence
from typing import Any

import numpy as np

from mobman.viz.scene import (
    CAMERA_TARGET,
    ROOT,
    FormationScene,
    VizError,
    camera_js,
    matrix_from_trs,
)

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

        from mobman.viz.scene import viewer_root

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
    """A meshcat ``ViewerWindow`` stand-in that hands packed commands to a :class:`_Server`."""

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


class LiveViewer:
    """Draw the team in a browser while the simulation runs (meshcat, loopback only).

    Args:
        robots: the robots (``.name``, ``.model``, ``.visual_model``, ``.ee_position``).
        obstacles: obstacle dicts or objects (see :class:`mobman.viz.scene.FormationScene`).
        host: address to serve on; must be a loopback address unless ``allow_remote``.
            The server answers only requests whose ``Host`` (and ``Origin``, if any) name
            it: loopback addresses and ``localhost``, plus, beyond loopback, this host, the
            machine's address the client connected to and its names (module docstring).
        open_browser: open the viewer page in the default browser.
        speed: playback speed, simulated seconds per wall-clock second; ``update`` sleeps so
            that simulated time tracks wall time times ``speed``. ``inf`` or 0: no pacing.
        max_fps: at most this many drawn frames per second (of wall time) [1/s].
        allow_remote: allow a non-loopback ``host``; with the default host it serves on every
            interface (``0.0.0.0``). Emits a warning: anyone who can reach the port sees it.
        tol: distance [m] under which an actual prism vertex counts as on its desired one.
        trail_points: points kept per trail (older ones are thinned out).
        trail_period_s: trails are re-sent at most this often [s of wall time].

    Use as a context manager, or call :meth:`close`.

    """

    def __init__(
        self,
        robots: Sequence[Any],
        obstacles: Sequence[Any] = (),
        host: str = "127.0.0.1",
        open_browser: bool = False,
        speed: float = 1.0,
        max_fps: float = 30.0,
        allow_remote: bool = False,
        *,
        tol: float = 0.02,
        trail_points: int = 2000,
        trail_period_s: float = 0.5,
    ) -> None:
        from mobman.viz.scene import require_meshcat

        require_meshcat()
        import meshcat
        from meshcat.path import Path as MPath

        if not (max_fps > 0):
            raise VizError(f"max_fps must be positive, got {max_fps}")
        if not (speed >= 0):
            raise VizError(f"speed must be >= 0 (0 or inf: no pacing), got {speed}")
        host = host.strip()
        if host.startswith("[") and host.endswith("]"):
            host = host[1:-1]  # "[::1]" as in a URL
        if not _is_loopback(host):
            if not allow_remote:
                raise VizError(
                    f"host {host!r} is not a loopback address; pass allow_remote=True "
                    "(CLI: --allow-remote) to serve the viewer to other machines")
        elif allow_remote and host == "127.0.0.1":
            host = "0.0.0.0"
        if allow_remote:
            warnings.warn(
                f"mobman LiveViewer serves on {host}: anyone who can reach this port can see "
                "the scene", stacklevel=2)
        self.scene = FormationScene(robots, obstacles, tol=tol)
        self.speed = float(speed)
        self.max_fps = float(max_fps)
        self.trail_points = int(trail_points)
        self.trail_period_s = float(trail_period_s)
        self._server = _Server(host)
        url_host = "127.0.0.1" if host in ("0.0.0.0", "") else host
        if ":" in url_host:
            url_host = f"[{url_host}]"
        self._url = f"http://{url_host}:{self._server.port}/static/"
        self.vis = meshcat.Visualizer(window=_ServerWindow(self._server, self._url))
        self.vis.path = MPath(())
        self.scene.build(self.vis)
        self._visible: dict[str, bool] = {}
        self._trails: dict[str, list[np.ndarray]] = {}
        self._t0: float | None = None
        self._wall0 = 0.0
        self._last_t: float | None = None
        self._last_wall = -math.inf
        self._last_trail_wall = -math.inf
        self._camera_set = False
        self.frames_drawn = 0
        if open_browser:
            webbrowser.open(self._url, new=2)

    @property
    def url(self) -> str:
        """Address of the viewer page."""
        return self._url

    @property
    def host(self) -> str:
        """Address the server listens on."""
        return self._server.host

    @property
    def port(self) -> int:
        """TCP port the server listens on."""
        return self._server.port

    def scene_paths(self) -> list[str]:
        """Paths of every object in the server's scene tree (after queued commands ran)."""
        self._server.flush()
        return self._server.object_paths()

    # ----------------------------------------------------------------- drawing
    def _due(self, t: float) -> bool:
        """Rate limit to ``max_fps`` and pace simulated time to wall time times ``speed``."""
        now = time.perf_counter()
        paced = 0.0 < self.speed < math.inf
        if self._t0 is None or (self._last_t is not None and t < self._last_t):
            self._t0, self._wall0 = t, now  # first frame, or a new run
            return True
        if paced:
            if self._last_t is not None and t - self._last_t < self.speed / self.max_fps:
                return False
            target = self._wall0 + (t - self._t0) / self.speed
            if target > now:
                time.sleep(target - now)
            elif now - target > 0.25:  # fell behind: re-anchor rather than rush later
                self._t0, self._wall0 = t, now
            return True
        return now - self._last_wall >= 1.0 / self.max_fps

    def update(
        self,
        t: float,
        qs: Sequence[np.ndarray],
        h: np.ndarray | None = None,
        h_desired: np.ndarray | None = None,
        lasers: Sequence[np.ndarray] | None = None,
    ) -> bool:
        """Draw the state at simulated time ``t`` [s] if a frame is due.

        Args:
            t: simulated time [s].
            qs: one configuration (nq_i,) per robot.
            h: (n, 3) actual end-effector positions [m]; None: from ``ee_position(q)``.
            h_desired: (n, 3) desired end-effector positions [m]; None: no desired prism.
            lasers: optional, per robot an (n_rays, 2, 3) array of ray start/end points [m].

        Returns:
            True if a frame was drawn, False if it was skipped by the rate limit.

        """
        t = float(t)
        if not math.isfinite(t):
            raise VizError(f"t must be finite, got {t}")
        if not self._due(t):
            return False
        scene = self.scene
        n = len(scene.robots)
        if len(qs) != n:
            raise VizError(f"expected {n} configurations, got {len(qs)}")
        q_rows = [np.asarray(q, dtype=float).reshape(1, -1) for q in qs]
        h_now = scene.ee_positions(q_rows)[0] if h is None else np.asarray(h, dtype=float)
        frames = scene.joint_frames(q_rows)
        formation = scene.formation_frames(
            h_now[None], None if h_desired is None else np.asarray(h_desired, float)[None])
        frames.trs.update(formation.trs)
        frames.visible.update(formation.visible)
        for path, trs in frames.trs.items():
            self.vis[path].set_transform(matrix_from_trs(trs)[0])
        for path, vis in frames.visible.items():
            v = bool(vis[0])
            if self._visible.get(path) is not v:
                self.vis[path].set_property("visible", v)
                self._visible[path] = v
        self._set_camera(h_now)
        self._draw_trails(h_now, scene.platform_positions(q_rows)[0])
        if lasers is not None:
            self._draw_lasers(lasers)
        self._last_t = t
        self._last_wall = time.perf_counter()
        self.frames_drawn += 1
        return True

    def _set_camera(self, h_now: np.ndarray) -> None:
        """Aim at the formation once; then move only the orbit target (the camera follows)."""
        target = np.array([*h_now[:, :2].mean(axis=0), 0.3])
        if not self._camera_set:
            self.scene.set_camera(self.vis, target, self.scene.camera_offset(h_now[None]))
            self._camera_set = True
        else:
            T = np.eye(4)
            T[:3, 3] = target
            self.vis[CAMERA_TARGET].set_transform(T)

    def _draw_trails(self, h_now: np.ndarray, platforms: np.ndarray) -> None:
        import meshcat.geometry as mg

        scene = self.scene
        for i in range(len(scene.robots)):
            for which, p in (("ee", h_now[i]), ("platform", platforms[i] + [0, 0, 0.005])):
                pts = self._trails.setdefault(scene.trail_path(i, which), [])
                pts.append(np.array(p, dtype=float))
                if len(pts) > self.trail_points:
                    del pts[1 : len(pts) // 2 : 2]  # thin out the older half
        now = time.perf_counter()
        if now - self._last_trail_wall < self.trail_period_s:
            return
        self._last_trail_wall = now
        for i in range(len(scene.robots)):
            for which in ("ee", "platform"):
                path = scene.trail_path(i, which)
                pts = self._trails[path]
                if len(pts) < 2:
                    continue
                geom = mg.PointsGeometry(np.array(pts, dtype=np.float32).T)
                self.vis[path].set_object(
                    mg.Line(geom, mg.LineBasicMaterial(color=scene.robot_color(i))))

    def _draw_lasers(self, lasers: Sequence[np.ndarray]) -> None:
        import meshcat.geometry as mg

        scene = self.scene
        if len(lasers) != len(scene.robots):
            raise VizError(f"lasers needs one (n_rays, 2, 3) array per robot, got {len(lasers)}")
        for i, rays in enumerate(lasers):
            rays = np.asarray(rays, dtype=float)
            if rays.ndim != 3 or rays.shape[1:] != (2, 3):
                raise VizError(f"lasers[{i}] must be (n_rays, 2, 3), got {rays.shape}")
            if len(rays) == 0:
                continue
            geom = mg.PointsGeometry(rays.reshape(-1, 3).astype(np.float32).T)
            self.vis[scene.laser_path(i)].set_object(
                mg.LineSegments(geom, mg.LineBasicMaterial(color=0xE02020)))

    # ---------------------------------------------------------------- lifetime
    def close(self) -> None:
        """Stop the server (idempotent)."""
        self._server.close()

    def __enter__(self) -> LiveViewer:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __del__(self) -> None:
        server = getattr(self, "_server", None)
        if server is not None:
            server.close()

    def __repr__(self) -> str:
        return f"LiveViewer({len(self.scene.robots)} robots at {self._url})"


__all__ = ["LiveViewer", "ROOT"]
