"""Tests of mobman.plots on synthetic run directories (3 and 4 robots)."""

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
from mobman.plots import (
    FIGURE_SIZES_IN,
    RunDataError,
    default_prisms,
    load_obstacles,
    load_run,
    plot_run,
    plot_stroboscopic,
    prism_variable_names,
    triangle_pose,
    triangles_coincide,
)

DPI = 40
N_SAMPLES = 121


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
               n_samples: int = N_SAMPLES) -> Path:
    """Synthetic run: actual end-effectors start 0.5 m off and converge to the desired ones."""
    run_dir.mkdir(parents=True, exist_ok=True)
    t = np.linspace(0.0, 60.0, n_samples)
    h_d = _desired_h(t, n)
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
        "min_clearance": 1.0 + 0.5 * np.cos(0.2 * t),
        "transient_s": np.float64(10.0),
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
        chi_0 = np.array([5.0, 0.1, 0.02, 3.0, 0.3, 1e-3, 0.8, 0.6])
        data[f"robot{i}_chi_hat"] = chi_0 * (1.0 + 0.3 * (1 - np.exp(-t / 20.0)))[:, None]
    if drop is not None:
        del data[drop]
    np.savez(run_dir / "timeseries.npz", **data)
    if obstacles:
        scene = {"obstacles": [
            {"kind": "cylinder", "center": [8.0, 1.5], "radius": 0.3, "height": 0.15},
            {"kind": "box", "center": [12.0, 4.5], "size": [0.6, 0.4, 0.2], "yaw": 0.5},
        ]}
        (run_dir / "scene.json").write_text(json.dumps(scene))
    return run_dir


def _hsv(path: Path) -> np.ndarray:
    return rgb_to_hsv(imread(path)[..., :3])


def _hue_fraction(hsv: np.ndarray, hue_deg: float, width_deg: float = 8.0) -> float:
    hue = hsv[..., 0] * 360.0
    distance = np.abs((hue - hue_deg + 180.0) % 360.0 - 180.0)
    mask = (distance < width_deg) & (hsv[..., 1] > 0.3) & (hsv[..., 2] > 0.8)
    return float(mask.mean())


def _expected_names(n: int) -> set[str]:
    names = {"stroboscopic", "pose_errors", "shape_errors", "heights", "velocity_errors",
             "parameters", "clearance"}
    return names | {f"prism{j}_errors" for j in range(1, n - 2)}


def _expected_size(name: str, n: int) -> tuple[int, int]:
    key = "prism" if name.startswith("prism") else name
    width, height = FIGURE_SIZES_IN[key]
    if key in ("velocity_errors", "parameters"):
        height *= n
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
        assert image.shape[:2] == _expected_size(path.stem, n)
        rgb = image[..., :3]
        dark = (rgb.max(axis=2) < 0.5).mean()
        assert dark > 0.005, f"{path.name} looks blank"
        assert rgb.std() > 0.05
    hsv = _hsv(out / "stroboscopic.png")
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
        ({"kind": "box", "center": [0, 0], "size": [1, -1, 1]}, "obstacles[0].size"),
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
    assert cylinder.radius_m == 0.5 and cylinder.height_m == 0.2
    np.testing.assert_array_equal(box.size_xy_m, [1.0, 2.0])
    assert box.height_m == 0.3 and box.yaw_rad == 0.0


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
    ax = figure.add_subplot(projection="3d")
    snaps = plot_stroboscopic(ax, t, h, h_d, h[:, :, :2] - 0.2, n_snapshots=3)
    np.testing.assert_array_equal(snaps.indices, [0, 5, 10])
    np.testing.assert_array_equal(snaps.coincide[:, 0], [False, True, True])
    with pytest.raises(MobmanError):
        plot_stroboscopic(ax, t, h, h_d[:, :2], h[:, :, :2])
