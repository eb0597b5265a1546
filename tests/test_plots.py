"""Tests of mobman.viz.figures on synthetic run directories (3 and 4 robots)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from matplotlib.colors import rgb_to_hsv
from matplotlib.figure import Figure
from matplotlib.image import imread

from mobman.errors import MobmanError
from mobman.viz.figures import (
    FIGURE_SIZES_IN,
    RunDataError,
    clearance_figure,
    clearances,
    default_prisms,
    heights_figure,
    load_obstacles,
    load_run,
    mass_estimate,
    parameters_figure,
    plot_run,
    plot_stroboscopic,
    pose_errors_figure,
    prism_errors_figure,
    prism_variable_names,
    shape_errors_figure,
    stroboscopic_figure,
    stroboscopic_size,
    triangle_pose,
    triangles_coincide,
    velocity_errors_figure,
)
from mobman.world.environment import BoxObstacle, CylinderObstacle, Environment, obstacle_from_dict
from mobman.world.safety import footprint_gaps

DPI = 40
N_SAMPLES = 121
TRANSIENT_S = 10.0
RADIUS_M = 0.3
NV = 5  # u, omega and three arm joints
OBSTACLES = [
    {"kind": "cylinder", "center": [8.0, 1.5], "radius": 0.3, "height": 0.15},
    {"kind": "box", "center": [12.0, 4.5], "size": [0.6, 0.4, 0.2], "yaw": 0.5},
]


def _variable_names(n: int) -> list[str]:
    names = ["x", "y", "psi", "p", "q", "beta", "z1", "z2", "z3"]
    for k in range(4, n + 1):
        names += [f"q{k - 2}", f"beta{k - 2}", f"z{k}"]
    return names


def _desired_h(t: np.ndarray, n: int) -> np.ndarray:
    """Paper's experiment 1 (section 7), R1R2R3 handedness; further robots extend a strip."""
    x_f, y_f = 0.2 * t + 3.56, 3.0 * np.cos(0.1 * t) + 3.0
    psi = np.pi / 2 + np.arctan2(-0.3 * np.sin(0.1 * t), 0.2)
    p, q, beta = 1.75, 1.2, 1.4
    r = math.sqrt(p * p + q * q - 2 * p * q * math.cos(beta))
    median = math.sqrt((p * p + q * q - r * r / 2) / 2)
    alpha = math.acos((p * p + median * median - r * r / 4) / (2 * p * median))
    h = np.zeros((len(t), n, 3))
    h[:, 0, 0] = x_f + 2 / 3 * median * np.sin(psi)
    h[:, 0, 1] = y_f + 2 / 3 * median * np.cos(psi)
    h[:, 1, 0] = h[:, 0, 0] - p * np.sin(alpha + psi)
    h[:, 1, 1] = h[:, 0, 1] - p * np.cos(alpha + psi)
    h[:, 2, 0] = h[:, 0, 0] + q * np.sin(beta - alpha - psi)
    h[:, 2, 1] = h[:, 0, 1] - q * np.cos(beta - alpha - psi)
    for k in range(3, n):  # parallelogram: h_k = h_{k-1} + h_{k-2} - h_{k-3}
        h[:, k, 0:2] = h[:, k - 1, 0:2] + h[:, k - 2, 0:2] - h[:, k - 3, 0:2]
    h[:, :, 2] = [0.4] + [0.3] * (n - 1)
    return h


def _structure(h: np.ndarray) -> np.ndarray:
    """Structure variables of section 4 (leader) and section 5 (further robots)."""
    pose = triangle_pose(h[:, 0:3])
    d12 = np.linalg.norm(h[:, 0, :2] - h[:, 1, :2], axis=1)
    d13 = np.linalg.norm(h[:, 0, :2] - h[:, 2, :2], axis=1)
    d23 = np.linalg.norm(h[:, 1, :2] - h[:, 2, :2], axis=1)
    beta = np.arccos(np.clip((d12**2 + d13**2 - d23**2) / (2 * d12 * d13), -1, 1))
    columns = [pose, np.column_stack([d12, d13, beta]), h[:, 0:3, 2]]
    for k in range(3, h.shape[1]):
        apex, a, b = h[:, k - 2, :2], h[:, k - 1, :2], h[:, k, :2]
        u, w = a - apex, b - apex
        angle = np.arccos(np.clip(np.sum(u * w, axis=1) / (np.linalg.norm(u, axis=1)
                                                           * np.linalg.norm(w, axis=1)), -1, 1))
        columns.append(np.column_stack([np.linalg.norm(w, axis=1), angle, h[:, k, 2]]))
    return np.column_stack(columns)


def _write_run(run_dir: Path, n: int, *, obstacles: bool = True, drop: str | None = None,
               n_samples: int = N_SAMPLES, clearance: str = "footprints",
               radii_in_scene: bool = False, payload: bool = True,
               h_desired: np.ndarray | None = None) -> Path:
    """Synthetic run: actual end-effectors start 0.5 m off and converge to the desired ones.

    ``clearance``: ``"footprints"`` records the true smallest gap of discs of RADIUS_M
    (robots and obstacles), ``"arbitrary"`` a series no common radius reproduces.
    Without ``obstacles`` there is no scene.json (and no summary.json).
    """
    run_dir.mkdir(parents=True, exist_ok=True)
    t = np.linspace(0.0, 60.0, n_samples)
    h_d = _desired_h(t, n) if h_desired is None else h_desired
    rng = np.random.default_rng(n)
    offsets = rng.uniform(-0.5, 0.5, size=(n, 3)) * np.array([1.0, 1.0, 0.3])
    h = h_d + np.exp(-t / 6.0)[:, None, None] * offsets
    r_d, r = _structure(h_d), _structure(h)
    r_tilde = r_d - r
    angles = [i for i, name in enumerate(_variable_names(n)) if name.startswith(("psi", "beta"))]
    r_tilde[:, angles] = (r_tilde[:, angles] + np.pi) % (2 * np.pi) - np.pi
    data = {
        "t": t,
        "variable_names": np.array(_variable_names(n)),
        "r": r, "r_desired": r_d, "r_tilde": r_tilde, "h": h, "h_desired": h_d,
        "robot_names": np.array([f"robot_{i + 1}" for i in range(n)]),
        "transient_s": np.float64(TRANSIENT_S),
    }
    for i in range(n):
        heading = np.unwrap(np.arctan2(np.gradient(h[:, i, 1]), np.gradient(h[:, i, 0])))
        platform = h[:, i, 0:2] - 0.3 * np.column_stack([np.cos(heading), np.sin(heading)])
        arm = 0.1 * np.sin(np.outer(t, [1.0, 2.0, 3.0]) / 10.0)
        data[f"robot{i}_q"] = np.column_stack([platform, heading, arm])
        v = np.column_stack([np.full(n_samples, 0.25), np.gradient(heading, t),
                             np.gradient(arm, t, axis=0)])
        data[f"robot{i}_v"] = v
        data[f"robot{i}_v_c"] = v + 0.05 * np.exp(-t / 5.0)[:, None]
        data[f"robot{i}_v_ref"] = v + 0.1 * np.exp(-t / 5.0)[:, None]
        # two bodies (10 inertial parameters each, the mass first), then D and P (NV each)
        chi_0 = np.concatenate([[18.0], np.full(9, 0.1), [2.0], np.full(9, 0.01),
                                np.full(2 * NV, 0.5)])
        data[f"robot{i}_chi_hat"] = chi_0 * (1.0 + 0.3 * (1 - np.exp(-t / 20.0)))[:, None]
    q = [data[f"robot{i}_q"] for i in range(n)]
    environment = Environment(tuple(obstacle_from_dict(o) for o in OBSTACLES)
                              if obstacles else ())
    _, gaps = footprint_gaps(q, np.full(n, RADIUS_M), environment)
    data["min_clearance"] = (gaps.min(axis=1) if clearance == "footprints"
                             else 1.0 + 0.5 * np.cos(0.2 * t))
    if drop is not None:
        del data[drop]
    np.savez(run_dir / "timeseries.npz", **data)
    if obstacles:
        robots = [{"name": f"robot_{i + 1}", "nv": NV, "platform": "unicycle",
                   "arm_joints": ["j1", "j2", "j3"], "mass_kg": 20.0} for i in range(n)]
        if radii_in_scene:
            for robot in robots:
                robot["footprint_radius"] = RADIUS_M
        scene = {"obstacles": OBSTACLES, "robots": robots}
        (run_dir / "scene.json").write_text(json.dumps(scene))
        summary = {"transient_s": TRANSIENT_S, "faults": {"payload": {
            "mass_kg": 3.0 * n if payload else 0.0, "attach_time_s": 30.0,
            "attached": payload}}}
        (run_dir / "summary.json").write_text(json.dumps(summary))
    return run_dir


def _hsv(path: Path) -> np.ndarray:
    return rgb_to_hsv(imread(path)[..., :3])


def _top_view(image: np.ndarray, run_dir: Path) -> np.ndarray:
    """The pixels of the stroboscopic figure's top-view axes."""
    figure = stroboscopic_figure(load_run(run_dir))
    figure.draw_without_rendering()
    (box,) = [ax.get_position() for ax in figure.axes if ax.get_label() == "top view"]
    rows, cols = image.shape[:2]
    return image[round((1 - box.y1) * rows):round((1 - box.y0) * rows),
                 round(box.x0 * cols):round(box.x1 * cols)]


def _hue_fraction(hsv: np.ndarray, hue_deg: float, width_deg: float = 8.0) -> float:
    hue = hsv[..., 0] * 360.0
    distance = np.abs((hue - hue_deg + 180.0) % 360.0 - 180.0)
    mask = (distance < width_deg) & (hsv[..., 1] > 0.3) & (hsv[..., 2] > 0.8)
    return float(mask.mean())


def _expected_names(n: int) -> set[str]:
    names = {"stroboscopic", "pose_errors", "shape_errors", "heights", "velocity_errors",
             "parameters", "clearance"}
    return names | {f"prism{j}_errors" for j in range(1, n - 2)}


def _expected_size(name: str, n: int, run_dir: Path) -> tuple[int, int]:
    key = "prism" if name.startswith("prism") else name
    width, height = FIGURE_SIZES_IN[key]
    if key == "velocity_errors":
        height *= n
    if key == "stroboscopic":  # its height follows the paths' aspect ratio
        width, height = stroboscopic_size(load_run(run_dir))
        assert width == FIGURE_SIZES_IN[key][0] and height <= FIGURE_SIZES_IN[key][1]
    return round(height * DPI), round(width * DPI)


@pytest.mark.parametrize("n", [3, 4])
def test_plot_run_writes_every_figure(tmp_path: Path, n: int) -> None:
    """Every expected PNG is written, valid, of the expected size and not blank."""
    run_dir = _write_run(tmp_path / f"run{n}", n)
    out = tmp_path / "figures"
    paths = plot_run(run_dir, out, dpi=DPI, n_snapshots=6)
    assert {p.stem for p in paths} == _expected_names(n)
    for path in paths:
        assert path.parent == out
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        image = imread(path)
        assert image.shape[:2] == _expected_size(path.stem, n, run_dir)
        rgb = image[..., :3]
        dark = (rgb.max(axis=2) < 0.5).mean()
        assert dark > 0.005, f"{path.name} looks blank"
        assert rgb.std() > 0.05
    hsv = _top_view(_hsv(out / "stroboscopic.png"), run_dir)
    assert _hue_fraction(hsv, 330.0) > 1e-3  # pink: desired triangles, early snapshots
    assert _hue_fraction(hsv, 51.0) > 1e-3  # yellow: actual triangles, early snapshots
    assert _hue_fraction(hsv, 33.0) > 1e-3  # orange: coincide at the late snapshots


def test_plot_run_defaults_to_run_dir_without_scene(tmp_path: Path) -> None:
    """Without out_dir the PNGs go into the run directory; scene.json is optional."""
    run_dir = _write_run(tmp_path / "run", 3, obstacles=False, n_samples=20)
    paths = plot_run(run_dir, dpi=20, n_snapshots=2)
    assert all(p.parent == run_dir and p.is_file() for p in paths)
    assert load_run(run_dir).obstacles == ()


@pytest.mark.parametrize("key", ["r_tilde", "robot_names", "h", "robot2_chi_hat", "t"])
def test_missing_key_names_file_and_key(tmp_path: Path, key: str) -> None:
    run_dir = _write_run(tmp_path / "run", 3, drop=key, n_samples=10)
    with pytest.raises(RunDataError) as info:
        plot_run(run_dir, dpi=20)
    assert isinstance(info.value, MobmanError)
    assert info.value.key == key
    assert "timeseries.npz" in str(info.value) and key in str(info.value)


def test_malformed_inputs_raise(tmp_path: Path) -> None:
    with pytest.raises(RunDataError, match="file not found"):
        load_run(tmp_path)
    (tmp_path / "timeseries.npz").write_text("not an npz")
    with pytest.raises(RunDataError, match="timeseries.npz"):
        load_run(tmp_path)
    run_dir = _write_run(tmp_path / "run", 3, n_samples=10)
    with np.load(run_dir / "timeseries.npz") as data:
        arrays = dict(data)
    arrays["h"] = arrays["h"][:, :2]
    np.savez(run_dir / "timeseries.npz", **arrays)
    with pytest.raises(RunDataError, match=r"\[h\] expected shape \(10, 3, 3\)"):
        load_run(run_dir)


@pytest.mark.parametrize(
    ("entry", "field"),
    [
        ({"kind": "cone", "center": [0, 0]}, "obstacles[0].kind"),
        ({"kind": "cylinder", "center": [0, 0], "height": 1.0}, "obstacles[0].radius"),
        ({"kind": "cylinder", "center": [0], "radius": 1, "height": 1}, "obstacles[0].center"),
        ({"kind": "box", "center": [0, 0], "size": [1, -1, 1]}, "obstacles[0].size[1]"),
        ({"kind": "box", "center": [0, 0], "size": [1, 1, 1], "yaw": "x"}, "obstacles[0].yaw"),
    ],
)
def test_bad_scene_names_field(tmp_path: Path, entry: dict, field: str) -> None:
    path = tmp_path / "scene.json"
    path.write_text(json.dumps({"obstacles": [entry]}))
    with pytest.raises(RunDataError) as info:
        load_obstacles(path)
    assert info.value.key == field and "scene.json" in str(info.value)


def test_load_obstacles_box_and_cylinder(tmp_path: Path) -> None:
    path = tmp_path / "scene.json"
    path.write_text(json.dumps({"obstacles": [
        {"kind": "cylinder", "center": [1, 2], "radius": 0.5, "height": 0.2},
        {"kind": "box", "center": [3, 4], "size": [1, 2, 0.3]}]}))
    cylinder, box = load_obstacles(path)
    assert isinstance(cylinder, CylinderObstacle) and isinstance(box, BoxObstacle)
    assert cylinder.radius == 0.5 and cylinder.height == 0.2
    assert box.size == (1.0, 2.0, 0.3) and box.height == 0.3 and box.yaw == 0.0


def test_triangles_coincide_tolerance() -> None:
    """Coincidence is a per-vertex Euclidean test at 2 cm; NaN never coincides."""
    desired = np.array([[0.0, 0.0, 0.3], [1.0, 0.0, 0.3], [0.0, 1.0, 0.4]])
    shift = np.zeros((3, 3))
    shift[1] = [0.012, 0.0155, 0.0]  # 0.0196 m
    assert triangles_coincide(desired + shift, desired)
    shift[1] = [0.012, 0.0165, 0.0]  # 0.0204 m
    assert not triangles_coincide(desired + shift, desired)
    assert not triangles_coincide(np.full((3, 3), np.nan), desired)
    batch = np.stack([desired, desired + 0.1])
    np.testing.assert_array_equal(triangles_coincide(batch, np.stack([desired] * 2)),
                                  [True, False])


def test_triangle_pose_convention() -> None:
    """psi is measured from +Y toward +X: h1 ahead of the centroid along +X gives pi/2."""
    h = np.array([[[1.0, 0.0, 0.0], [-0.5, 0.5, 0.0], [-0.5, -0.5, 0.0]]])
    np.testing.assert_allclose(triangle_pose(h), [[0.0, 0.0, np.pi / 2]], atol=1e-15)


def test_prism_bookkeeping_matches_timeseries_names() -> None:
    """The variables of prism j >= 1 are the ones the simulator adds for robot j + 3."""
    n = 6
    names = _variable_names(n)
    assert default_prisms(n) == [(0, 1, 2), (1, 2, 3), (2, 3, 4), (3, 4, 5)]
    assert prism_variable_names(0) == names[:9]
    for j in range(1, n - 2):
        assert prism_variable_names(j) == names[9 + 3 * (j - 1): 12 + 3 * (j - 1)]
    with pytest.raises(MobmanError):
        default_prisms(2)


def test_plot_stroboscopic_reports_colours() -> None:
    """Snapshots far from convergence are pink/yellow, converged ones orange."""
    t = np.linspace(0.0, 10.0, 11)
    h_d = _desired_h(t, 3)
    h = h_d.copy()
    h[:5] += 0.3
    figure = Figure()
    ax = figure.add_subplot()
    snaps = plot_stroboscopic(ax, t, h, h_d, h[:, :, :2] - 0.2, n_snapshots=3)
    np.testing.assert_array_equal(snaps.indices, [0, 5, 10])
    np.testing.assert_array_equal(snaps.coincide[:, 0], [False, True, True])
    assert ax.get_aspect() == 1.0
    with pytest.raises(MobmanError):
        plot_stroboscopic(ax, t, h, h_d[:, :2], h[:, :, :2])


# --------------------------------------------------------------------------- the figures' panels


def _axes(figure: Figure, label: str) -> list:
    return [ax for ax in figure.axes if ax.get_label() == label]


def _data_lines(ax) -> list:
    """The curves of an axes (not its zero line, transient or payload markers)."""
    return [line for line in ax.get_lines() if len(line.get_xdata()) > 2]


def _disjoint(a, b) -> bool:
    return a.x1 <= b.x0 or b.x1 <= a.x0 or a.y1 <= b.y0 or b.y1 <= a.y0


def _legends_outside_axes(figure: Figure) -> None:
    """No legend overlaps the data area of any axes."""
    renderer = figure.canvas.get_renderer()
    figure.draw(renderer)
    legends = [ax.get_legend() for ax in figure.axes if ax.get_legend() is not None]
    legends += list(figure.legends)
    assert legends
    for legend in legends:
        box = legend.get_window_extent(renderer)
        for ax in figure.axes:
            assert _disjoint(box, ax.get_window_extent(renderer)), (legend, ax.get_label())


def test_stroboscopic_is_an_equal_scale_top_view_with_heights(tmp_path: Path) -> None:
    run = load_run(_write_run(tmp_path / "run", 4))
    figure = stroboscopic_figure(run, n_snapshots=6)
    assert len(figure.axes) == 2
    (top,), (heights,) = _axes(figure, "top view"), _axes(figure, "heights")
    assert top.name == "rectilinear" and top.get_aspect() == 1.0
    assert top.get_xlabel() == "X [m]" and top.get_ylabel() == "Y [m]"
    assert heights.get_xlabel() == "time [s]" and "[m]" in heights.get_ylabel()
    # one actual and one desired height curve per robot, against time
    curves = _data_lines(heights)
    assert len(curves) == 2 * run.n_robots
    np.testing.assert_array_equal(curves[1].get_xdata(), run.t)
    np.testing.assert_allclose(curves[1].get_ydata(), run.h[:, 0, 2])
    # everything drawn is inside the view
    x0, x1 = top.get_xlim()
    y0, y1 = top.get_ylim()
    xy = run.platform_xy.reshape(-1, 2)
    assert x0 < xy[:, 0].min() and xy[:, 0].max() < x1
    assert y0 < xy[:, 1].min() and xy[:, 1].max() < y1
    _legends_outside_axes(figure)


@pytest.mark.parametrize("kind", ["lemniscate", "long line"])
def test_stroboscopic_tick_labels_do_not_collide(tmp_path: Path, kind: str) -> None:
    """A figure eight and a 40 m straight run: equal scale, and readable tick labels."""
    t = np.linspace(0.0, 60.0, N_SAMPLES)
    if kind == "lemniscate":
        w = 2 * np.pi / 60.0
        centroid = np.column_stack([4.0 * np.sin(w * t), 2.0 * np.sin(2 * w * t)])
    else:
        centroid = np.column_stack([40.0 * t / 60.0, np.zeros_like(t)])
    layout = np.array([[0.6, 0.0], [-0.4, 0.7], [-0.4, -0.7]])
    h_d = np.zeros((len(t), 3, 3))
    h_d[:, :, 0:2] = centroid[:, None, :] + layout[None]
    h_d[:, :, 2] = 0.35
    run = load_run(_write_run(tmp_path / "run", 3, h_desired=h_d))
    figure = stroboscopic_figure(run)
    renderer = figure.canvas.get_renderer()
    figure.draw(renderer)
    (top,) = _axes(figure, "top view")
    assert top.get_aspect() == 1.0
    box = top.get_window_extent(renderer)
    # equal scale: one metre is as long on X as on Y
    (x0, x1), (y0, y1) = top.get_xlim(), top.get_ylim()
    assert box.width / (x1 - x0) == pytest.approx(box.height / (y1 - y0), rel=0.02)
    for labels in (top.get_xticklabels(), top.get_yticklabels()):
        boxes = [label.get_window_extent(renderer) for label in labels if label.get_text()]
        assert len(boxes) >= 3
        for a, b in zip(boxes, boxes[1:], strict=False):
            assert _disjoint(a, b)


def test_error_figures_zoom_after_the_transient(tmp_path: Path) -> None:
    """Whole run | after the transient: the zoom starts at the transient and its y range
    bounds the post-transient errors, not the transient's."""
    run = load_run(_write_run(tmp_path / "run", 4))
    for build in (pose_errors_figure, shape_errors_figure, heights_figure,
                  velocity_errors_figure, lambda r: prism_errors_figure(r, 1)):
        figure = build(run)
        full, zoom = _axes(figure, "full"), _axes(figure, "zoom")
        assert len(full) == len(zoom) >= 1
        assert len(figure.axes) == 2 * len(full)
        for whole, ax in zip(full, zoom, strict=True):
            assert ax.get_xlim()[0] == pytest.approx(TRANSIENT_S)
            assert ax.get_xlim()[1] == pytest.approx(run.t[-1])
            assert ax.get_xlabel() in ("", "time [s]") and "[" in ax.get_ylabel()
            low, high = ax.get_ylim()
            x = np.concatenate([line.get_xdata() for line in _data_lines(ax)])
            y = np.concatenate([line.get_ydata() for line in _data_lines(ax)])
            assert x.min() >= TRANSIENT_S - 1e-9
            assert low <= y.min() and y.max() <= high
            assert (high - low) <= 1.2 * (y.max() - y.min()) + 1e-9
            # the whole-run panel holds the same curves (on its own unit scale), and their
            # transient peak lies outside the zoom's y range
            tx = np.concatenate([line.get_xdata() for line in _data_lines(whole)])
            ty = np.concatenate([line.get_ydata() for line in _data_lines(whole)])
            after = tx >= TRANSIENT_S - 1e-9
            factor = float(np.abs(y).max() / np.abs(ty[after]).max())
            assert factor == pytest.approx(1.0) or factor == pytest.approx(1e3)
            np.testing.assert_allclose(y, factor * ty[after], rtol=1e-9, atol=1e-12)
            peak = ty[~after][np.argmax(np.abs(ty[~after]))] * factor
            assert not low <= peak <= high
            assert whole.get_xlim()[0] == pytest.approx(run.t[0])
        _legends_outside_axes(figure)


def test_no_zoom_without_a_transient(tmp_path: Path) -> None:
    run_dir = _write_run(tmp_path / "run", 3, n_samples=30)
    with np.load(run_dir / "timeseries.npz") as data:
        arrays = dict(data)
    arrays["transient_s"] = np.float64(0.0)
    np.savez(run_dir / "timeseries.npz", **arrays)
    figure = pose_errors_figure(load_run(run_dir))
    assert len(_axes(figure, "zoom")) == 0 and len(_axes(figure, "full")) == 2


def test_clearance_both_curves_when_the_radius_is_inferred(tmp_path: Path) -> None:
    """Recorded min_clearance of discs of one radius: that radius is found, both curves drawn."""
    run = load_run(_write_run(tmp_path / "run", 3))
    split = clearances(run)
    assert split.radii_source == "min_clearance"
    np.testing.assert_allclose(np.minimum(split.robots, split.obstacles), run.min_clearance,
                               atol=1e-12)
    figure = clearance_figure(run)
    assert "robots and obstacles" in figure.get_suptitle()
    for ax in figure.axes:
        labels = [line.get_label() for line in _data_lines(ax)]
        assert [label.split("\n")[0] for label in labels] == ["platform - platform",
                                                              "platform - obstacle"]
        assert ax.get_ylabel() == "footprint gap [m]"
    legend = _axes(figure, "zoom")[0].get_legend()
    assert sum("(min " in text.get_text() for text in legend.get_texts()) == 2
    _legends_outside_axes(figure)


def test_clearance_radii_from_scene_json(tmp_path: Path) -> None:
    run = load_run(_write_run(tmp_path / "run", 4, clearance="arbitrary", radii_in_scene=True))
    split = clearances(run)
    assert split.radii_source == "scene.json"
    _, gaps = footprint_gaps([r.q for r in run.robots], np.full(4, RADIUS_M),
                             Environment(tuple(run.obstacles)))
    np.testing.assert_allclose(split.robots, gaps[:, :6].min(axis=1))
    np.testing.assert_allclose(split.obstacles, gaps[:, 6:].min(axis=1))
    assert len(_data_lines(clearance_figure(run).axes[0])) == 2


def test_clearance_one_curve_when_not_separable(tmp_path: Path) -> None:
    """No common radius reproduces the record: one curve, named for what it is."""
    run = load_run(_write_run(tmp_path / "run", 3, clearance="arbitrary"))
    split = clearances(run)
    assert split.robots is None and split.obstacles is None and split.radii_source is None
    figure = clearance_figure(run)
    assert figure.get_suptitle() == "Smallest platform clearance (robots and obstacles)"
    assert len(_data_lines(figure.axes[0])) == 1


def test_parameters_few_labelled_curves_and_the_payload_step(tmp_path: Path) -> None:
    n = 3
    run = load_run(_write_run(tmp_path / "run", n))
    assert run.payload_mass_kg == 3.0 * n and run.payload_attach_s == 30.0
    figure = parameters_figure(run)
    assert len(figure.axes) == 2
    (change,), (mass,) = _axes(figure, "relative change"), _axes(figure, "mass")
    assert "[%]" in change.get_ylabel() and mass.get_ylabel() == "total mass [kg]"
    for ax in (change, mass):
        assert len(_data_lines(ax)) <= 2 * n
    names = [robot.name for robot in run.robots]
    assert [line.get_label() for line in _data_lines(change)] == names
    assert [t.get_text() for t in change.get_legend().get_texts()][1:1 + n] == names
    estimates = [line for line in _data_lines(mass) if line.get_label() in names]
    assert len(estimates) == n
    chi = run.robots[0].chi_hat
    np.testing.assert_allclose(estimates[0].get_ydata(), chi[:, 0] + chi[:, 10])
    # the model's mass, plus each robot's share of the payload once it is attached
    models = [line for line in _data_lines(mass) if line not in estimates]
    assert len(models) == n
    y, t = models[0].get_ydata(), models[0].get_xdata()
    np.testing.assert_allclose(y[t < 30.0], 20.0)
    np.testing.assert_allclose(y[t >= 30.0], 23.0)
    payload = [line for line in mass.get_lines() if list(line.get_xdata()) == [30.0, 30.0]]
    assert payload, "the attach time is marked"


def test_mass_estimate_layout() -> None:
    chi = np.arange(2 * (30 + 2 * NV), dtype=float).reshape(2, -1)
    np.testing.assert_allclose(mass_estimate(chi, NV), chi[:, 0] + chi[:, 10] + chi[:, 20])
    assert mass_estimate(chi[:, :8], NV) is None
    assert mass_estimate(chi[:, :35], NV) is None


def test_load_run_reads_scene_robots_and_payload(tmp_path: Path) -> None:
    run = load_run(_write_run(tmp_path / "run", 3, radii_in_scene=True, payload=False))
    assert run.payload_mass_kg == 0.0 and run.payload_attach_s is None
    assert run.has_scene and len(run.obstacles) == 2
    np.testing.assert_array_equal(run.footprint_radii, [RADIUS_M] * 3)
    assert run.robots[0].mass_kg == 20.0
    assert run.robots[0].velocity_names == ("u", "omega", "j1", "j2", "j3")
    bare = load_run(_write_run(tmp_path / "bare", 3, obstacles=False))
    assert not bare.has_scene and bare.footprint_radii is None
    assert bare.robots[0].mass_kg is None and bare.robots[0].velocity_names is None
