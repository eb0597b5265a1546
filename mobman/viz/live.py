"""Live meshcat viewer of a running simulation, served on loopback only by default.

:class:`LiveViewer` draws the team (:class:`mobman.viz.scene.FormationScene`) as it moves,
from a server of its own (:mod:`mobman.viz.server`) that answers only requests naming its own
address and port (:mod:`mobman.viz.host_guard`). It marks the robots and obstacles whose
footprints overlap (:mod:`mobman.viz.collisions`).
"""

from __future__ import annotations

import math
import time
import warnings
import webbrowser
from collections.abc import Sequence
from typing import Any

import numpy as np

from mobman.errors import VizError
from mobman.viz.collisions import CollisionMarks
from mobman.viz.host_guard import _HostGuard as _HostGuard  # kept importable here
from mobman.viz.host_guard import _is_loopback
from mobman.viz.host_guard import _machine_names as _machine_names  # kept importable here
from mobman.viz.scene import COLOR_LASER, FormationScene
from mobman.viz.server import _Server, _ServerWindow
from mobman.viz.transforms import matrix_from_trs
from mobman.viz.viewer_page import CAMERA_TARGET, ROOT, require_meshcat


class LiveViewer:
    """Draw the team in a browser while the simulation runs (meshcat, loopback only).

    Args:
        robots: the robots (``.name``, ``.model``, ``.visual_model``, ``.ee_position``).
        obstacles: obstacle dicts or objects (see :class:`mobman.viz.scene.FormationScene`).
            While a robot's footprint disc (``footprint_radius``) overlaps another's or an
            obstacle, both are marked red (:mod:`mobman.viz.collisions`).
        host: address to serve on; must be a loopback address unless ``allow_remote``.
            The server answers only requests whose ``Host`` (and ``Origin``, if any) name
            it: loopback addresses and ``localhost``, plus, beyond loopback, this host, the
            machine's address the client connected to and its names
            (:mod:`mobman.viz.host_guard`).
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
        self.marks = CollisionMarks(self.scene)
        self.marks.build(self.vis)
        self._visible: dict[str, bool] = dict.fromkeys(self.marks.paths(), False)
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
        platforms = scene.platform_positions(q_rows)
        marked = self.marks.visibility(*(hit[None] for hit in self.marks.overlapping(q_rows)))
        frames.visible.update(marked)
        frames.trs.update((path, trs) for path, trs in self.marks.disc_trs(platforms).items()
                          if marked[path][0])  # a hidden disc is not moved
        for path, trs in frames.trs.items():
            self.vis[path].set_transform(matrix_from_trs(trs)[0])
        for path, vis in frames.visible.items():
            v = bool(vis[0])
            if self._visible.get(path) is not v:
                self.vis[path].set_property("visible", v)
                self._visible[path] = v
        self._set_camera(h_now)
        self._draw_trails(h_now, platforms[0])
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
                mg.LineSegments(geom, mg.LineBasicMaterial(color=COLOR_LASER)))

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
