"""Tests of mobman.viz: scene geometry, the HTML replay (in a real headless Chromium) and
the live meshcat server (its websocket and its listening sockets)."""

from __future__ import annotations

import asyncio
import os
import re
import shutil
import subprocess
import sys
import time
import urllib.request
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mobman.errors import ScenarioError
from mobman.viz import scene as sc
from mobman.viz.scene import (
    FormationScene,
    VizError,
    matrix_from_trs,
    prism_triples,
    quaternion_xyzw,
    triangle_halves,
)

ROOT_DIR = Path(__file__).resolve().parents[1]
OBSTACLES = [
    {"kind": "cylinder", "center": [3.0, 1.8], "radius": 0.3, "height": 1.0},
    {"kind": "box", "center": [2.0, -2.0], "size": [0.6, 0.4, 0.8], "yaw": 0.5},
]


# ----------------------------------------------------------------------------- robots
def _stand_in_robot(name: str):
    """UR5 on prismatic x, prismatic y, revolute yaw joints and a box platform."""
    import example_robot_data as erd
    import pinocchio as pin

    arm = erd.load("ur5")
    base = pin.Model()
    jid = 0
    for jname, joint in (("base_x", pin.JointModelPX()), ("base_y", pin.JointModelPY()),
                         ("base_yaw", pin.JointModelRZ())):
        jid = base.addJoint(jid, joint, pin.SE3.Identity(), jname)
        base.appendBodyToJoint(jid, pin.Inertia.Random(), pin.SE3.Identity())
    frame = base.addFrame(pin.Frame("platform", jid, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
    base_geom = pin.GeometryModel()
    box = pin.GeometryObject("platform", jid, pin.SE3(np.eye(3), np.array([0, 0, 0.2])),
                             __import__("coal").Box(0.6, 0.5, 0.4))
    box.meshColor = np.array([0.35, 0.35, 0.4, 1.0])
    base_geom.addGeometryObject(box)
    model, geom = pin.appendModel(base, arm.model, base_geom, arm.visual_model, frame,
                                  pin.SE3(np.eye(3), np.array([0, 0, 0.4])))
    data = model.createData()
    ee = model.getFrameId("tool0")

    def ee_position(q):
        pin.framesForwardKinematics(model, data, q)
        return data.oMf[ee].translation.copy()

    return SimpleNamespace(name=name, model=model, visual_model=geom, ee_position=ee_position,
                           neutral=lambda: pin.neutral(model))


def make_robots(n: int):
    try:
        import mobman

        return [mobman.load_robot("ur5-unicycle") for _ in range(n)]
    except Exception:  # the real robot class is optional for these tests  # noqa: BLE001
        return [_stand_in_robot(f"ur5_{i}") for i in range(n)]


@pytest.fixture(scope="module")
def robots3():
    return make_robots(3)


def run_of(robots, T=200, duration=8.0):
    """Platforms drive along +x while the desired prism converges onto the actual one."""
    t = np.linspace(0.0, duration, T)
    starts = [(0.0, 0.8), (0.0, -0.8), (-1.5, 0.0), (-1.5, 1.6), (-3.0, 0.0)]
    qs = []
    for i, robot in enumerate(robots):
        q = np.tile(robot.neutral(), (T, 1))
        q[:, 0] = starts[i][0] + 0.4 * t
        q[:, 1] = starts[i][1] + 0.3 * np.sin(0.4 * t)
        q[:, 2] = 0.1 * np.cos(0.4 * t)
        q[:, 4] = -0.8 + 0.2 * np.sin(0.5 * t)
        q[:, 5] = 1.2
        qs.append(q)
    h = np.stack([np.array([r.ee_position(x) for x in q])
                  for r, q in zip(robots, qs, strict=True)], 1)
    # far off for the first half (pink + yellow), exactly on it at the end (orange)
    gap = np.clip(1.0 - t / (0.6 * duration), 0.0, None)
    hd = h + gap[:, None, None] * np.array([0.3, -0.2, 0.15])
    return t, qs, h, hd


# ----------------------------------------------------------------------------- import
def test_import_mobman_does_not_import_meshcat():
    """`import mobman` (and even `import mobman.viz`) loads neither meshcat nor tornado."""
    code = ("import sys, mobman, mobman.viz; "
            "bad = [m for m in ('meshcat', 'tornado', 'zmq') if m in sys.modules]; "
            "sys.exit(1 if bad else 0)")
    env = dict(os.environ, PYTHONPATH=str(ROOT_DIR))
    assert subprocess.run([sys.executable, "-c", code], env=env).returncode == 0


# ----------------------------------------------------------------------------- geometry
def test_prism_triples_chain():
    """Prism j joins robots (j, j+1, j+2); n robots give n - 2 prisms."""
    assert prism_triples(2) == []
    assert prism_triples(3) == [(0, 1, 2)]
    assert prism_triples(5) == [(0, 1, 2), (1, 2, 3), (2, 3, 4)]
    with pytest.raises(VizError):
        prism_triples(-1)


UNIT = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
coord = st.floats(-5.0, 5.0, allow_nan=False)
point = st.tuples(coord, coord, coord)


def _mapped(trs, k):
    T = matrix_from_trs(sc.TRS(trs.position[k], trs.quaternion[k], trs.scale[k]))
    return UNIT @ T[:3, :3].T + T[:3, 3]


@settings(max_examples=200, deadline=None)
@given(point, point, point)
def test_triangle_halves_tile_the_triangle(p0, p1, p2):
    """The two moved unit right triangles cover exactly the triangle: same area, corners on
    its vertices and on its longest side, upward normal, right angle preserved."""
    P = np.array([p0, p1, p2])
    area = 0.5 * np.linalg.norm(np.cross(P[1] - P[0], P[2] - P[0]))
    halves = triangle_halves(P[0], P[1], P[2])
    assert all(np.all(np.isfinite(a)) for a in halves)
    if area < 1e-3:
        return
    corners = [_mapped(halves, k) for k in range(2)]
    areas = [0.5 * np.linalg.norm(np.cross(c[1] - c[0], c[2] - c[0])) for c in corners]
    assert np.isclose(sum(areas), area, rtol=1e-7, atol=1e-9)
    pts = np.vstack(corners)
    for v in P:  # every vertex is a corner of a half
        assert np.min(np.linalg.norm(pts - v, axis=1)) < 1e-7
    foot = corners[0][0]
    assert np.allclose(corners[1][0], foot)
    for c in corners:  # the apex-side corners are triangle vertices; normals point up
        n = np.cross(c[1] - c[0], c[2] - c[0])
        assert n[2] >= -1e-9 * np.linalg.norm(n)
        assert abs(np.dot(c[1] - c[0], c[2] - c[0])) < 1e-6 * (1 + np.linalg.norm(pts) ** 2)


def test_triangle_halves_degenerate_is_finite():
    """Coincident or collinear vertices give a vanishing, finite triangle, never NaN."""
    for P in (np.zeros((3, 3)), np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]])):
        halves = triangle_halves(*P)
        assert all(np.all(np.isfinite(a)) for a in halves)
        assert np.min(np.prod(halves.scale, axis=-1)) < 1e-6


@settings(max_examples=100, deadline=None)
@given(st.tuples(coord, coord, coord))
def test_quaternion_round_trip(w):
    """quaternion_xyzw inverts the rotation part of matrix_from_trs (Shepperd, all branches)."""
    import pinocchio as pin

    R = pin.exp3(np.array(w))
    q = quaternion_xyzw(R)
    T = matrix_from_trs(sc.TRS(np.zeros(3), q, np.ones(3)))
    assert np.allclose(T[:3, :3], R, atol=1e-10)
    assert np.isclose(np.linalg.norm(q), 1.0)


def test_vertical_edges_and_segments():
    """Edges run from the ground to the point; segments from start to end."""
    pts = np.array([[1.0, 2.0, 0.7], [-1.0, 0.5, 0.3]])
    trs = sc.vertical_edges(pts)
    for k in range(2):
        T = matrix_from_trs(sc.TRS(trs.position[k], trs.quaternion[k], trs.scale[k]))
        assert np.allclose(T @ [0, 0, 0, 1], [*pts[k, :2], 0, 1])
        assert np.allclose(T @ [0, 0, 1, 1], [*pts[k], 1])
    a, b = np.array([0.2, -0.1, 0.3]), np.array([1.5, 0.7, 0.3])
    trs = sc.segments_trs(a, b)
    assert np.allclose((matrix_from_trs(trs) @ [1, 0, 0, 1])[:3], b)


def test_orange_when_every_vertex_within_tol(robots3):
    """A triangle is orange (desired and actual hidden) iff all 3 vertices are within tol."""
    scene = FormationScene(robots3, tol=0.02)
    h = np.array([[[0, 0, 0.5], [1, 0, 0.5], [0, 1, 0.5]]] * 3, dtype=float)
    hd = h.copy()
    hd[1, 2, 0] += 0.019  # within tol
    hd[2, 2, 0] += 0.021  # beyond tol on one vertex
    f = scene.formation_frames(h, hd)
    match = f.visible[scene.triangle_path(0, "match")]
    assert match.tolist() == [True, True, False]
    assert f.visible[scene.triangle_path(0, "desired")].tolist() == [False, False, True]
    assert f.visible[scene.triangle_path(0, "actual")].tolist() == [False, False, True]
    assert f.visible[scene.edge_path(2, "match")].tolist() == [True, True, False]
    assert f.visible[scene.edge_path(0, "match")].tolist() == [True, True, True]
    with pytest.raises(VizError):
        scene.formation_frames(h[:, :2], None)


def test_obstacles_validated(robots3):
    """Malformed obstacles raise ScenarioError naming the field; objects with to_dict work."""
    for bad in ({"kind": "cone", "center": [0, 0]},
                {"kind": "cylinder", "center": [0, 0], "radius": -1, "height": 1},
                {"kind": "box", "center": [0, 0, 0], "size": [1, 1, 1]},
                {"kind": "box", "center": [0, 0]}):
        with pytest.raises(ScenarioError):
            FormationScene(robots3, [bad])
    obj = SimpleNamespace(to_dict=lambda: dict(OBSTACLES[0]))
    assert FormationScene(robots3, [obj]).obstacles[0]["radius"] == 0.3


# ----------------------------------------------------------------------------- replay
@pytest.fixture(scope="module")
def replay3(robots3, tmp_path_factory):
    from mobman.viz import write_replay_info

    t, qs, h, hd = run_of(robots3)
    out = tmp_path_factory.mktemp("replay") / "replay.html"
    t0 = time.perf_counter()
    info = write_replay_info(out, robots3, t, qs, h, hd, OBSTACLES, fps=25)
    info_elapsed = time.perf_counter() - t0
    print(f"replay: {info.size_bytes / 1e6:.2f} MB, {info.n_frames} frames, "
          f"{info.n_meshes} objects, written in {info_elapsed:.2f} s")
    return info, (t, qs, h, hd)


def test_replay_is_self_contained(replay3):
    """The HTML embeds meshcat's viewer and every command; it references nothing remote,
    embeds each mesh once and stays small."""
    info, _ = replay3
    html = info.path.read_text(encoding="utf-8")
    assert "MeshCat.Viewer" in html and "handle_command_bytearray" in html
    assert len(html) > 800_000  # three.js + meshcat viewer inline
    assert not re.search(r"<script[^>]+src=", html)
    assert not re.search(r"""(src|href)\s*=\s*["']?https?:""", html)
    assert "fetch(" not in html.split("</script>", 1)[1]  # commands are decoded inline
    assert info.size_bytes < 8_000_000
    assert info.n_frames == 200  # 8 s at 25 fps would be 201; capped by the 200 samples


def test_replay_embeds_each_mesh_once(robots3):
    """Three robots sharing the UR5 meshes embed each mesh payload once."""
    import meshcat
    from meshcat.path import Path as MPath

    from mobman.viz.replay import RecordingWindow

    window = RecordingWindow()
    vis = meshcat.Visualizer(window=window)
    vis.path = MPath(())
    FormationScene(robots3, OBSTACLES).build(vis)
    paths = window.paths()
    n_geoms = sum(len(r.visual_model.geometryObjects) for r in robots3)
    robot_objects = [p for p in paths if p.startswith("/mobman/robots/")]
    assert len(robot_objects) == n_geoms
    assert len({p.split("/")[3] for p in robot_objects}) == 3  # one subtree per robot
    big = [b for b in window.templates if len(b) > 20_000]
    assert len(big) == len(robots3[0].visual_model.geometryObjects) - 1  # platform is a box


def test_replay_four_robots_two_triangles(tmp_path):
    """Four robots: two prisms (0,1,2) and (1,2,3), both drawn and animated."""
    from mobman.viz import write_replay_info

    robots = make_robots(4)
    t, qs, h, hd = run_of(robots, T=30, duration=2.0)
    info = write_replay_info(tmp_path / "r4.html", robots, t, qs, h, hd, fps=10)
    html = info.path.read_text(encoding="utf-8")
    for j in range(2):
        for s in ("desired", "actual", "match"):
            assert f"/mobman/formation/prism_{j}/{s}/half_0" in html
    assert "/mobman/formation/prism_2/" not in html
    assert info.n_frames == 21
    with pytest.raises(VizError):
        write_replay_info(tmp_path / "bad.html", robots, t, qs[:3], h, hd)


CHROMIUM = next((p for p in (shutil.which("chromium"), shutil.which("chromium-browser"),
                             "/usr/bin/chromium") if p and os.path.exists(p)), None)


def _screenshots(html: Path, moments: list[float], tmp: Path, size=(800, 600)) -> list[Path]:
    """Screenshots of the replay paused at each moment [s]."""
    outs = []
    for k, when in enumerate(moments):
        png = tmp / f"shot_{k}.png"
        cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--use-gl=angle",
               "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--disable-quic",
               "--no-first-run", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--disable-extensions",
               "--host-resolver-rules=MAP * ~NOTFOUND",  # offline: no name resolves
               f"--user-data-dir={tmp / f'profile_{k}'}", f"--window-size={size[0]},{size[1]}",
               "--virtual-time-budget=500", f"--screenshot={png}",
               f"{html.as_uri()}#t={when:.3f}"]
        # one after the other: on 2 cores, concurrent software-GL browsers are slower
        subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=300)
        outs.append(png)
    return outs


def _color_counts(png: Path) -> dict[str, int]:
    from PIL import Image

    a = np.asarray(Image.open(png).convert("RGB")).astype(int)
    r, g, b = a[..., 0], a[..., 1], a[..., 2]
    return {
        "pink": int(np.sum((r > 200) & (g > 80) & (g < 175) & (b > 150) & (b - g > 25))),
        "yellow": int(np.sum((r > 200) & (g > 180) & (b < 100))),
        "orange": int(np.sum((r > 200) & (g > 100) & (g < 170) & (b < 80))),
        # platforms (dark blue-grey boxes) and UR5 links (light grey meshes)
        "robot": int(np.sum((np.abs(r - g) < 12) & (b - r >= 0) & (b - r < 30) & (r > 40)
                            & (r < 120))),
    }


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium binary found (apt-get install "
                    "chromium) to render the replay")
def test_replay_renders_in_headless_chromium(replay3, tmp_path):
    """In a real browser, offline: robots and pink/yellow triangles early, orange late, and
    the picture changes between the two moments."""
    info, (t, *_rest) = replay3
    start = time.perf_counter()
    early, late = _screenshots(info.path, [0.0, float(t[-1] - t[0]) - 0.05], tmp_path)
    elapsed = time.perf_counter() - start
    c0, c1 = _color_counts(early), _color_counts(late)
    print(f"chromium: {elapsed:.1f} s; early {c0}; late {c1}")
    assert c0["pink"] > 2000 and c0["yellow"] > 200 and c0["orange"] < 200
    assert c1["orange"] > 2000 and c1["pink"] < 200
    assert c0["robot"] > 1500 and c1["robot"] > 1500
    from PIL import Image

    a = np.asarray(Image.open(early).convert("L"), dtype=float)
    b = np.asarray(Image.open(late).convert("L"), dtype=float)
    assert np.mean(np.abs(a - b) > 20) > 0.02
    keep = os.environ.get("MOBMAN_VIZ_SHOTS")
    if keep:
        for p in (early, late):
            shutil.copy(p, Path(keep) / p.name)


# ----------------------------------------------------------------------------- live
def _listening_sockets(pid: int) -> list[tuple[str, int]]:
    """(ip, port) of every listening TCP socket of a process (psutil, else /proc)."""
    try:
        import psutil

        return [(c.laddr.ip, c.laddr.port) for c in psutil.Process(pid).net_connections("inet")
                if c.status == psutil.CONN_LISTEN]
    except ImportError:
        pass
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            link = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    out = []
    for table, v6 in (("/proc/net/tcp", False), ("/proc/net/tcp6", True)):
        if not os.path.exists(table):
            continue
        for line in open(table).read().splitlines()[1:]:
            f = line.split()
            if f[3] != "0A" or f[9] not in inodes:  # 0A = LISTEN
                continue
            ip_hex, port_hex = f[1].split(":")
            raw = bytes.fromhex(ip_hex)
            if v6:
                import ipaddress

                ip = str(ipaddress.IPv6Address(b"".join(raw[i:i + 4][::-1]
                                                        for i in range(0, 16, 4))))
            else:
                ip = ".".join(str(x) for x in raw[::-1])
            out.append((ip, int(port_hex, 16)))
    return out


async def _scene_messages(url: str, quiet_s: float = 0.4, limit_s: float = 10.0) -> list[dict]:
    import tornado.websocket
    import umsgpack

    ws = await tornado.websocket.websocket_connect(url)
    out, deadline = [], time.monotonic() + limit_s
    try:
        while time.monotonic() < deadline:
            try:
                msg = await asyncio.wait_for(ws.read_message(), quiet_s)
            except asyncio.TimeoutError:
                break
            if msg is None:
                break
            out.append(umsgpack.unpackb(msg))
    finally:
        ws.close()
    return out


def test_live_viewer_serves_scene_on_loopback_only(robots3):
    """The live server holds every robot, both triangles and every obstacle, sends them to a
    websocket client, serves the page, and listens on 127.0.0.1 only."""
    from mobman.viz import LiveViewer

    t, qs, h, hd = run_of(robots3, T=5)
    with LiveViewer(robots3, OBSTACLES, speed=float("inf")) as viewer:
        assert viewer.url.startswith("http://127.0.0.1:")
        assert viewer.update(t[0], [q[0] for q in qs], h[0], hd[0])
        listening = _listening_sockets(os.getpid())
        print("listening while the viewer runs:", listening)
        assert (viewer.host, viewer.port) in listening
        assert all(ip == "127.0.0.1" for ip, _ in listening), listening
        page = urllib.request.urlopen(viewer.url, timeout=5).read().decode()
        assert "mobmanFollowCamera" in page and 'src="main.min.js"' in page
        js = urllib.request.urlopen(viewer.url + "main.min.js", timeout=5).read()
        assert len(js) > 800_000
        paths = viewer.scene_paths()
        messages = asyncio.run(_scene_messages(f"ws://127.0.0.1:{viewer.port}/"))
    objects = {m["path"] for m in messages if m["type"] == "set_object"}
    assert objects == set(paths)
    scene = viewer.scene
    for i, robot in enumerate(robots3):
        mine = [p for p in objects if p.startswith(scene.robot_path(i) + "/")]
        assert len(mine) == len(robot.visual_model.geometryObjects)
    for s in ("desired", "actual", "match"):
        assert f"{scene.triangle_path(0, s)}/half_0" in objects
    for k in range(len(OBSTACLES)):
        assert scene.obstacle_path(k) in objects
    transforms = {m["path"] for m in messages if m["type"] == "set_transform"}
    assert scene.joint_path(0, 3) in transforms  # the platform yaw joint moved
    visible = {m["path"]: m["value"] for m in messages
               if m["type"] == "set_property" and m["property"] == "visible"}
    assert visible[scene.triangle_path(0, "desired")] is True  # far apart at t = 0
    assert visible[scene.triangle_path(0, "match")] is False
    with pytest.raises(VizError):
        viewer.update(t[1], [q[1] for q in qs], h[1], hd[1])  # closed


def test_live_viewer_paces_and_rate_limits(robots3):
    """speed=1 makes 0.5 s of simulation take ~0.5 s of wall time at <= max_fps frames;
    speed=inf does not sleep but still draws at most max_fps frames per second."""
    from mobman.viz import LiveViewer

    t, qs, h, hd = run_of(robots3, T=51, duration=0.5)
    with LiveViewer(robots3, speed=1.0, max_fps=20.0) as viewer:
        start = time.perf_counter()
        for k in range(len(t)):
            viewer.update(t[k], [q[k] for q in qs], h[k], hd[k])
        elapsed = time.perf_counter() - start
        assert 0.45 < elapsed < 1.5
        assert 9 <= viewer.frames_drawn <= 12
    with LiveViewer(robots3, speed=float("inf"), max_fps=20.0) as viewer:
        start = time.perf_counter()
        for k in range(len(t)):
            viewer.update(t[k], [q[k] for q in qs], h[k], hd[k])
        elapsed = time.perf_counter() - start
        assert viewer.frames_drawn <= 1 + 20.0 * elapsed + 1
        assert elapsed < 0.45


def test_live_viewer_refuses_remote_host_without_opt_in(robots3):
    """A non-loopback host needs allow_remote=True, which warns."""
    from mobman.viz import LiveViewer

    with pytest.raises(VizError):
        LiveViewer(robots3, host="0.0.0.0")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with LiveViewer(robots3, host="localhost", allow_remote=True) as viewer:
            assert viewer.port > 0
    assert any("anyone" in str(w.message) for w in caught)


# ----------------------------------------------------------------------------- collisions
@pytest.fixture(scope="module")
def named3():
    """Three robots with distinct names (the labels of summary.json's collisions)."""
    robots = make_robots(3)
    for i, robot in enumerate(robots):
        robot.name = f"r{i}"
        if not hasattr(robot, "footprint_radius"):  # the stand-in robot
            robot.footprint_radius = 0.39
    return robots


def _replay_commands(html: str) -> tuple[set[str], dict[str, dict[str, tuple]]]:
    """The set_object paths of a replay file and its animation: path -> track name ->
    (key times [s], values)."""
    import base64
    import json

    import umsgpack

    def unpack(v):
        return np.frombuffer(v.data, np.float32) if isinstance(v, umsgpack.Ext) else np.asarray(v)

    commands = json.loads(re.search(r"var COMMANDS = (.*);\n", html).group(1))
    objects, tracks = set(), {}
    for c in commands:
        if isinstance(c, list):
            objects.add(c[1])
            continue
        cmd = umsgpack.unpackb(base64.b64decode(c))
        for anim in cmd.get("animations", ()) if cmd["type"] == "set_animation" else ():
            for track in anim["clip"]["tracks"]:
                tracks.setdefault(anim["path"], {})[track["name"]] = (
                    unpack(track["times"]), unpack(track["values"]))
    return objects, tracks


def _held(track: tuple, when: np.ndarray) -> np.ndarray:
    """Values of a discrete (step) track at the times ``when``."""
    times, values = track
    k = np.searchsorted(times, np.asarray(when, np.float32) + 1e-6, side="right") - 1
    return values[k]


def test_replay_marks_collision_intervals(named3, tmp_path):
    """Robots in a collision interval show a red disc that follows the platform, an obstacle
    in one a red overlay; each visible exactly on the key frames inside its intervals.
    Unknown labels mark nothing; malformed collisions are refused."""
    from mobman.viz import write_replay_info
    from mobman.viz.collisions import CollisionMarks

    t, qs, h, hd = run_of(named3, T=50, duration=4.0)
    collisions = [
        {"between": ["r0", "r1"], "t_start": 1.0, "t_end": 2.0, "max_penetration_m": 0.05},
        {"between": ["r2", "obstacle 1"], "t_start": 2.5, "t_end": 3.0,
         "max_penetration_m": 0.01},
        {"between": ["r1", "floor"], "t_start": 3.5, "t_end": 3.6, "max_penetration_m": 0.0},
        {"between": ["nobody", "obstacle 7"], "t_start": 0.0, "t_end": 4.0,
         "max_penetration_m": 0.2},
    ]
    info = write_replay_info(tmp_path / "c.html", named3, t, qs, h, hd, OBSTACLES, fps=25,
                             collisions=collisions)
    assert info.n_frames == len(t)  # every sample is a key frame
    objects, tracks = _replay_commands(info.path.read_text(encoding="utf-8"))
    disc = [f"/mobman/collisions/robots/r{i}" for i in range(3)]
    overlay = "/mobman/collisions/obstacles/1"
    assert {p for p in objects if p.startswith("/mobman/collisions/")} == {*disc, overlay}
    expected = {
        disc[0]: (t >= 1.0) & (t <= 2.0),
        disc[1]: ((t >= 1.0) & (t <= 2.0)) | ((t >= 3.5) & (t <= 3.6)),
        disc[2]: (t >= 2.5) & (t <= 3.0),
        overlay: (t >= 2.5) & (t <= 3.0),
    }
    for path, inside in expected.items():
        assert inside.any()
        assert _held(tracks[path][".visible"], t).tolist() == inside.tolist(), path
    for i, path in enumerate(disc):  # the disc follows the platform
        times, values = tracks[path][".position"]
        assert np.allclose(times, t, atol=1e-5)
        assert np.allclose(values.reshape(-1, 3)[:, :2], qs[i][:, :2], atol=1e-5)
    scene = FormationScene(named3, OBSTACLES)
    assert CollisionMarks.of(scene, collisions[3:]).paths() == []
    with pytest.raises(VizError):
        write_replay_info(tmp_path / "bad.html", named3, t, qs, h, hd,
                          collisions=[{"between": ["r0", "r1"], "t_start": 1.0}])


def test_replay_without_collisions_has_no_mark(replay3, named3, tmp_path):
    """No collisions, or only unknown labels: no collision node at all."""
    from mobman.viz import write_replay

    info, _ = replay3
    assert "/mobman/collisions" not in info.path.read_text(encoding="utf-8")
    t, qs, h, hd = run_of(named3, T=10, duration=1.0)
    out = write_replay(tmp_path / "u.html", named3, t, qs, h, hd, collisions=[
        {"between": ["somebody", "floor"], "t_start": 0.0, "t_end": 1.0}])
    assert "/mobman/collisions" not in out.read_text(encoding="utf-8")


def test_live_viewer_marks_overlapping_footprints(named3):
    """The live view shows a robot's disc while its footprint overlaps another's or an
    obstacle (and the obstacle's overlay), hides it when they part, and sends a visibility
    command only when it changes."""
    from mobman.viz import LiveViewer

    robots = named3[:2]
    r = robots[0].footprint_radius + robots[1].footprint_radius
    x1 = [3.0, 0.9 * r, 0.8 * r, 3.0, 3.0, 3.0]  # apart, overlap twice, apart, ...
    y1 = [0.0, 0.0, 0.0, 0.0, 1.8 - 0.3 - 0.5 * robots[1].footprint_radius, 0.0]
    with LiveViewer(robots, OBSTACLES, speed=float("inf"), max_fps=1e9) as viewer:
        disc = [viewer.marks.robot_path(i) for i in range(2)]
        overlay = [viewer.marks.obstacle_path(k) for k in range(2)]
        assert set(disc + overlay) <= set(viewer.scene_paths())
        sent: list[list[dict]] = []
        window = viewer.vis.window
        forward = window.send

        def record(command):
            sent[-1].append(command.lower())
            forward(command)

        window.send = record
        for k, (x, y) in enumerate(zip(x1, y1, strict=True)):
            sent.append([])
            qs = [robot.neutral() for robot in robots]
            qs[1][:2] = (x, y)
            assert viewer.update(0.1 * k, qs)
    visible = [{c["path"]: c["value"] for c in frame
                if c["type"] == "set_property" and c["path"] in disc + overlay}
               for frame in sent]
    assert visible == [
        {},
        {disc[0]: True, disc[1]: True},
        {},  # still overlapping: nothing sent
        {disc[0]: False, disc[1]: False},
        {disc[1]: True, overlay[0]: True},
        {disc[1]: False, overlay[0]: False},
    ]
    moved = [{c["path"]: c["matrix"] for c in frame if c["type"] == "set_transform"
              and c["path"] in disc} for frame in sent]
    assert [sorted(m) for m in moved] == [[], disc, disc, [], [disc[1]], []]
    assert np.allclose(moved[2][disc[1]][12:14], (0.8 * r, 0.0), atol=1e-6)
