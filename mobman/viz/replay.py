"""A whole run as one self-contained HTML file: meshcat's viewer, the scene and an animation.

The file embeds meshcat's three.js viewer (``main.min.js``) and every drawing command, so it
plays offline in any browser, with no server. It is written without a meshcat server: the
commands go to an in-memory :class:`RecordingWindow`. Sizes are kept down by sending only the
visual model, embedding every distinct mesh once (robots sharing a mesh reuse it), packing
meshes and animation tracks as float32 binary arrays, and sub-sampling frames to ``fps``.

The page loops the animation; ``replay.html#t=3.5`` opens it paused at t = 3.5 s (seconds
from the start of the run), ``#t=3.5&play`` starts playing from there. Given the run's
collisions (summary.json's ``safety.collisions``), it marks the robots and obstacles in
contact during each interval (:mod:`mobman.viz.collisions`).
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from mobman._annotations import resolved_fields
from mobman.errors import VizError
from mobman.files import write_new
from mobman.viz.collisions import CollisionMarks
from mobman.viz.inputs import as_trajectories
from mobman.viz.scene import COLOR_LASER, FormationScene, Frames
from mobman.viz.transforms import TRS, segments_trs
from mobman.viz.viewer_page import CAMERA_TARGET, ROOT, camera_js, viewer_root

_EXT_FLOAT32 = 0x17


@resolved_fields
class ReplayInfo(NamedTuple):
    """What :func:`write_replay_info` wrote.

    Attributes:
        path: the HTML file.
        size_bytes: its size [bytes].
        n_frames: animation key frames after sub-sampling.
        duration_s: animated duration [s].
        n_meshes: distinct embedded objects.

    """

    path: Path
    size_bytes: int
    n_frames: int
    duration_s: float
    n_meshes: int


class _Raw:
    """A command given as its lowered dict (for payloads meshcat's classes cannot build)."""

    __slots__ = ("data",)

    def __init__(self, data: dict[str, Any]) -> None:
        self.data = data

    def lower(self) -> dict[str, Any]:
        return self.data


class RecordingWindow:
    """A meshcat ``ViewerWindow`` stand-in that keeps the commands in memory.

    ``set_object`` payloads are stored once per distinct content (path aside), so an object
    sent to several paths is embedded once.
    """

    def __init__(self) -> None:
        self.templates: list[bytes] = []
        self._template_ids: dict[bytes, int] = {}
        self.commands: list[tuple[str, Any]] = []  # ("object", (tid, path)) | ("raw", bytes)
        self.web_url = None

    def send(self, command: Any) -> None:
        """Record one command (meshcat command object with ``lower()``)."""
        import umsgpack

        data = command.lower()
        if data.get("type") == "set_object":
            path = data["path"]
            blob = umsgpack.packb({**data, "path": ""})
            digest = hashlib.sha1(blob).digest()
            tid = self._template_ids.get(digest)
            if tid is None:
                tid = len(self.templates)
                self._template_ids[digest] = tid
                self.templates.append(blob)
            self.commands.append(("object", (tid, path)))
        else:
            self.commands.append(("raw", umsgpack.packb(data)))

    def paths(self, kind: str = "set_object") -> list[str]:
        """Paths of the recorded ``set_object`` commands (or of every command)."""
        import umsgpack

        out = []
        for k, payload in self.commands:
            if k == "object":
                out.append(payload[1])
            elif kind != "set_object":
                out.append(umsgpack.unpackb(payload)["path"])
        return out


def _f32(x: np.ndarray) -> Any:
    import umsgpack

    return umsgpack.Ext(_EXT_FLOAT32, np.ascontiguousarray(x, dtype=np.float32).tobytes())


def _keep_keys(values: np.ndarray, atol: float) -> np.ndarray:
    """Pick the key frames to keep: drop interior keys inside constant runs."""
    n = values.shape[0]
    if n <= 2:
        return np.arange(n)
    flat = values.reshape(n, -1)
    same_prev = np.all(np.abs(flat[1:-1] - flat[:-2]) <= atol, axis=1)
    same_next = np.all(np.abs(flat[1:-1] - flat[2:]) <= atol, axis=1)
    keep = np.ones(n, dtype=bool)
    keep[1:-1] = ~(same_prev & same_next)
    return np.flatnonzero(keep)


def animation_command(
    frames: Frames, times_s: np.ndarray, repetitions: float = float("inf")
) -> _Raw:
    """Build a meshcat ``set_animation`` command with binary float32 tracks (three.js JSON form).

    Args:
        frames: per-node motions and visibilities, one entry per time in ``times_s``.
        times_s: (T,) key times [s] from 0.
        repetitions: number of loops (inf: forever).

    """
    times_s = np.asarray(times_s, dtype=float)
    animations = []
    for path, trs in frames.trs.items():
        tracks = []
        for name, jstype, values, atol in (
            (".position", "vector3", trs.position, 1e-6),
            (".quaternion", "quaternion", trs.quaternion, 1e-7),
            (".scale", "vector3", trs.scale, 1e-6),
        ):
            values = np.asarray(values, dtype=float)
            if name == ".scale" and np.all(np.abs(values - 1.0) <= atol):
                continue
            idx = _keep_keys(values, atol)
            tracks.append({"name": name, "type": jstype, "times": _f32(times_s[idx]),
                           "values": _f32(values[idx].ravel())})
        animations.append({"path": path, "clip": {"fps": 1, "name": "default",
                                                  "tracks": tracks}})
    for path, vis in frames.visible.items():
        vis = np.asarray(vis, dtype=bool)
        change = np.flatnonzero(vis[1:] != vis[:-1]) + 1
        idx = np.unique(np.concatenate([[0], change, [len(vis) - 1]]))
        # a discrete track holds each value until the next key
        track = {"name": ".visible", "type": "boolean",
                 "times": _f32(times_s[idx]), "values": [bool(v) for v in vis[idx]]}
        animations.append({"path": path, "clip": {"fps": 1, "name": "default",
                                                  "tracks": [track]}})
    return _Raw({"type": "set_animation", "path": "", "animations": animations,
                 "options": {"play": True, "repetitions": repetitions}})


_HTML = """<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>{title}</title>
<style>body {{ margin: 0; }} #meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
</style></head>
<body>
<div id="meshcat-pane"></div>
<script>
{mainjs}
</script>
<script>
(function () {{
  "use strict";
  var TEMPLATES = {templates};
  var COMMANDS = {commands};
  function bytes(b64) {{
    var s = atob(b64), a = new Uint8Array(s.length);
    for (var i = 0; i < s.length; i++) a[i] = s.charCodeAt(i);
    return a;
  }}
  var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
  window.viewer = viewer;
{camera}
  var decoded = TEMPLATES.map(bytes);
  var original = viewer.handle_command;
  COMMANDS.forEach(function (c) {{
    if (typeof c === "string") {{ viewer.handle_command_bytearray(bytes(c)); return; }}
    viewer.handle_command = function (cmd) {{ cmd.path = c[1]; original.call(viewer, cmd); }};
    try {{ viewer.handle_command_bytearray(decoded[c[0]]); }}
    finally {{ delete viewer.handle_command; }}
  }});
  mobmanFollowCamera(viewer, MeshCat.THREE);
  var m = /[#&]t=([-+0-9.eE]+)/.exec(window.location.hash);
  if (m) {{
    var play = /[#&]play\\b/.test(window.location.hash);
    viewer.animator.pause();
    viewer.animator.seek(parseFloat(m[1]));
    if (play) viewer.animator.play();
  }}
  window.mobmanReplay = {{duration: {duration}, frames: {n_frames}}};
}})();
</script>
</body>
</html>
"""


def _viewer_js() -> str:
    js_path = os.path.join(viewer_root(), "main.min.js")
    with open(js_path, encoding="utf-8") as f:
        js = f.read()
    if "</script" in js.lower():  # never true for meshcat 0.3.2; guard the embedding
        raise VizError("meshcat's viewer script cannot be embedded inline")
    return js


def render_html(window: RecordingWindow, title: str, duration_s: float, n_frames: int) -> str:
    """Render the standalone HTML page replaying the commands recorded in ``window``."""
    templates = [base64.b64encode(t).decode("ascii") for t in window.templates]
    commands = [
        base64.b64encode(p).decode("ascii") if k == "raw" else [p[0], p[1]]
        for k, p in window.commands
    ]
    return _HTML.format(
        title=title.replace("<", "&lt;"),
        mainjs=_viewer_js(),
        camera=camera_js(),
        templates=json.dumps(templates),
        commands=json.dumps(commands, separators=(",", ":")),
        duration=f"{duration_s:.6g}",
        n_frames=n_frames,
    )


def _subsample(t: np.ndarray, fps: float, max_frames: int) -> np.ndarray:
    """Pick indices of samples of ``t`` roughly 1/fps apart, at most max_frames, ends kept."""
    duration = float(t[-1] - t[0])
    n_target = int(min(max_frames, max(2, np.floor(duration * fps) + 1)))
    if len(t) <= n_target:
        return np.arange(len(t))
    wanted = np.linspace(t[0], t[-1], n_target)
    idx = np.searchsorted(t, wanted)
    idx = np.clip(idx, 0, len(t) - 1)
    return np.unique(idx)


def _trail_chunks(points: np.ndarray, times: np.ndarray, n_chunks: int):
    """Split a (T, 3) polyline into consecutive chunks with their start times."""
    n = len(points)
    bounds = np.unique(np.linspace(0, n - 1, min(n_chunks, max(n - 1, 1)) + 1).astype(int))
    for a, b in zip(bounds[:-1], bounds[1:], strict=False):
        yield points[a : b + 1], times[a]


def write_replay_info(
    path: str | os.PathLike,
    robots: Sequence[Any],
    t: np.ndarray,
    qs: Any,
    h: np.ndarray | None = None,
    h_desired: np.ndarray | None = None,
    obstacles: Sequence[Any] = (),
    fps: float = 25.0,
    max_frames: int = 1500,
    lasers: Sequence[np.ndarray] | None = None,
    *,
    tol: float = 0.02,
    title: str = "mobman replay",
    trail_chunks: int = 60,
    max_rays: int = 16,
    follow: bool = True,
    collisions: Sequence[Mapping[str, Any]] = (),
) -> ReplayInfo:
    """Write the replay file; see :func:`write_replay`. Returns sizes and counts."""
    scene = FormationScene(robots, obstacles, tol=tol)  # imports meshcat, quietly
    import meshcat
    import meshcat.geometry as mg
    from meshcat.path import Path as MPath

    n = len(scene.robots)
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or len(t) < 1 or not np.all(np.isfinite(t)):
        raise VizError("t must be a non-empty 1-D array of finite times [s]")
    if np.any(np.diff(t) < 0):
        raise VizError("t must be non-decreasing")
    if not (fps > 0 and max_frames >= 2):
        raise VizError(f"need fps > 0 and max_frames >= 2, got {fps}, {max_frames}")
    trajs = as_trajectories(qs, n, len(t))
    for i, q in enumerate(trajs):
        if q.ndim != 2 or q.shape[0] != len(t):
            raise VizError(f"robot {scene.names[i]}: q must be (T={len(t)}, nq), got {q.shape}")
    idx = _subsample(t, fps, max_frames)
    times = t[idx] - t[0]
    sub_q = [q[idx] for q in trajs]
    h_all = scene.ee_positions(trajs) if h is None else np.asarray(h, dtype=float)
    if h_all.shape != (len(t), n, 3):
        raise VizError(f"h must be (T={len(t)}, {n}, 3), got {h_all.shape}")
    hd_all = None if h_desired is None else np.asarray(h_desired, dtype=float)
    if hd_all is not None and hd_all.shape != h_all.shape:
        raise VizError(f"h_desired must be {h_all.shape}, got {hd_all.shape}")

    window = RecordingWindow()
    vis = meshcat.Visualizer(window=window)
    vis.path = MPath(())
    scene.build(vis)

    frames = scene.joint_frames(sub_q)
    formation = scene.formation_frames(h_all[idx], None if hd_all is None else hd_all[idx])
    frames.trs.update(formation.trs)
    frames.visible.update(formation.visible)

    # trails: static polylines revealed chunk by chunk
    platforms = scene.platform_positions(trajs)
    for i in range(n):
        for which, pts, color in (("ee", h_all[:, i], scene.robot_color(i)),
                                  ("platform", platforms[:, i] + [0, 0, 0.005],
                                   scene.robot_color(i))):
            for c, (chunk, t0) in enumerate(_trail_chunks(pts, t - t[0], trail_chunks)):
                node = f"{scene.trail_path(i, which)}/{c}"
                vis[node].set_object(mg.Line(mg.PointsGeometry(chunk.T.astype(np.float32)),
                                             mg.LineBasicMaterial(color=color)))
                frames.visible[node] = times >= t0 - 1e-9
    # collisions: red marks, shown on the key frames inside each interval
    collisions = list(collisions)
    if collisions:
        marks = CollisionMarks.of(scene, collisions)
        marks.build(vis)
        frames.trs.update(marks.disc_trs(platforms[idx]))
        frames.visible.update(marks.visibility(*marks.during(collisions, t[idx])))
    # laser rays: unit segments moved onto each ray
    if lasers is not None:
        if len(lasers) != n:
            raise VizError(f"lasers needs one (T, n_rays, 2, 3) array per robot, got {len(lasers)}")
        unit = mg.Line(mg.PointsGeometry(np.array([[0, 0, 0], [1, 0, 0]], np.float32).T),
                       mg.LineBasicMaterial(color=COLOR_LASER))
        for i, rays in enumerate(lasers):
            rays = np.asarray(rays, dtype=float)
            if rays.ndim != 4 or rays.shape[0] != len(t) or rays.shape[2:] != (2, 3):
                raise VizError(f"lasers[{i}] must be (T, n_rays, 2, 3), got {rays.shape}")
            pick = np.unique(np.linspace(0, rays.shape[1] - 1, min(max_rays, rays.shape[1]))
                             .astype(int))
            seg = rays[idx][:, pick]
            trs = segments_trs(seg[..., 0, :], seg[..., 1, :])
            for r in range(len(pick)):
                node = f"{scene.laser_path(i)}/{r}"
                vis[node].set_object(unit)
                frames.trs[node] = TRS(trs.position[:, r], trs.quaternion[:, r],
                                       trs.scale[:, r])
    # camera: orbit target follows the formation centroid (or sits at its mean)
    centroid = h_all[idx].mean(axis=1)
    centroid[:, 2] = 0.3
    if not follow:
        centroid[:] = centroid.mean(axis=0)
    offset = scene.camera_offset(h_all[idx])
    scene.set_camera(vis, centroid[0], offset)
    if follow and len(idx) > 1:
        frames.trs[CAMERA_TARGET] = TRS(centroid, np.tile([0, 0, 0, 1.0], (len(idx), 1)),
                                             np.ones_like(centroid))
    window.send(animation_command(frames, times))
    html = render_html(window, title, float(times[-1]), len(idx))
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_new(out, html.encode("utf-8"))  # never through a link planted in the folder
    return ReplayInfo(out, out.stat().st_size, len(idx), float(times[-1]),
                      len(window.templates))


def write_replay(
    path: str | os.PathLike,
    robots: Sequence[Any],
    t: np.ndarray,
    qs: Any,
    h: np.ndarray | None = None,
    h_desired: np.ndarray | None = None,
    obstacles: Sequence[Any] = (),
    fps: float = 25.0,
    max_frames: int = 1500,
    lasers: Sequence[np.ndarray] | None = None,
    *,
    collisions: Sequence[Mapping[str, Any]] = (),
    **options: Any,
) -> Path:
    """Write a self-contained HTML file that plays the run in a browser, offline.

    Args:
        path: output file (``.html``).
        robots: the robots (``.name``, ``.model``, ``.visual_model``, ``.ee_position``).
        t: (T,) simulation times [s], non-decreasing.
        qs: one (T, nq_i) configuration array per robot, or a (T, n, nq) array.
        h: (T, n, 3) actual end-effector positions [m]; None: from ``ee_position(q)``.
        h_desired: (T, n, 3) desired end-effector positions [m]; None: no desired prism.
        obstacles: obstacle dicts or objects (see :class:`mobman.viz.scene.FormationScene`).
        fps: key frames per second of simulated time after sub-sampling [1/s].
        max_frames: upper bound on the number of key frames.
        lasers: optional, per robot a (T, n_rays, 2, 3) array of ray start/end points [m]
            (world frame); at most ``max_rays`` (default 16) rays per robot are drawn.
        collisions: the run's collision intervals, as summary.json's ``safety.collisions``:
            ``{"between": [label, label], "t_start": s, "t_end": s, ...}``, times [s] on the
            clock of ``t``; a label is a robot's ``.name`` or ``"obstacle <k>"`` (others are
            ignored). On the key frames inside an interval, a red disc of each robot's
            ``footprint_radius`` follows its platform and an obstacle in it is covered in red.
        options: ``tol`` [m], ``title``, ``trail_chunks``, ``max_rays``, ``follow``
            (camera follows the formation, default True).

    Returns:
        The path written. Its size is ``path.stat().st_size``; :func:`write_replay_info`
        also returns frame and mesh counts.

    """
    return write_replay_info(path, robots, t, qs, h, h_desired, obstacles, fps, max_frames,
                             lasers, collisions=collisions, **options).path


__all__ = ["RecordingWindow", "ReplayInfo", "animation_command", "render_html", "write_replay",
           "write_replay_info", "ROOT"]
