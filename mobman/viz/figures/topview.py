"""The stroboscopic view of Fig. 6 / Fig. 10: a top view at equal X-Y scale (paths, obstacles,
footprints, the prisms' upper sides at a few instants) over the end-effectors' heights z(t).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Polygon

from mobman._annotations import resolved_fields
from mobman.errors import MobmanError
from mobman.viz.figures.clearance import inferred_footprint_radii
from mobman.viz.figures.load import RunData
from mobman.viz.figures.prisms import default_prisms, triangles_coincide
from mobman.viz.figures.style import (
    ACTUAL_COLOR,
    COINCIDE_COLOR,
    COINCIDE_TOLERANCE_M,
    DESIRED_COLOR,
    FIGURE_SIZES_IN,
    OBSTACLE_COLOR,
    legend_outside,
    mark_transient,
    new_figure,
    robot_color,
    time_axis,
    transient_patch,
)
from mobman.world.environment import BoxObstacle, CylinderObstacle, Obstacle

__all__ = ["Snapshots", "plot_heights", "plot_stroboscopic", "stroboscopic_figure",
           "stroboscopic_size"]

_MAX_PATH_POINTS = 2000
_STROBE_AXES_WIDTH_IN = 8.2  # width of the top view's data area (figure minus labels)
_STROBE_TOP_IN = (1.4, 5.0)  # smallest and largest height of the top view's data area
_STROBE_HEIGHTS_IN = 1.55  # height of the heights panel's data area
_STROBE_OVERHEAD_IN = 1.75  # titles, tick and axis labels of both panels
_STROBE_ASPECT = (_STROBE_TOP_IN[0] / _STROBE_AXES_WIDTH_IN,
                  _STROBE_TOP_IN[1] / _STROBE_AXES_WIDTH_IN)
_FILL_ALPHA = 0.65  # prisms' upper sides: the paths and earlier instants show through


@resolved_fields
class Snapshots(NamedTuple):
    """What :func:`plot_stroboscopic` drew.

    Attributes:
        indices: sample indices of the snapshots, (n_snapshots,).
        coincide: per snapshot and prism, whether desired and actual coincide (orange).

    """

    indices: np.ndarray
    coincide: np.ndarray


def _obstacle_patch(obstacle: Obstacle, **style: Any) -> Any:
    if isinstance(obstacle, CylinderObstacle):
        return Circle(obstacle.center, obstacle.radius, **style)
    if isinstance(obstacle, BoxObstacle):
        sx, sy = 0.5 * obstacle.size[0], 0.5 * obstacle.size[1]
        c, s = math.cos(obstacle.yaw), math.sin(obstacle.yaw)
        local = np.array([[-sx, -sy], [sx, -sy], [sx, sy], [-sx, sy]])
        corners = np.asarray(obstacle.center) + local @ np.array([[c, s], [-s, c]])
        return Polygon(corners, closed=True, **style)
    raise MobmanError(f"unknown obstacle {obstacle!r}; expected a cylinder or a box")


def _obstacle_extent(obstacle: Obstacle) -> np.ndarray:
    if isinstance(obstacle, CylinderObstacle):
        radius = obstacle.radius
    else:
        radius = 0.5 * float(np.hypot(obstacle.size[0], obstacle.size[1]))
    center = np.asarray(obstacle.center)
    return np.array([center - radius, center + radius])


def _snapshot_indices(t: np.ndarray, n_snapshots: int) -> np.ndarray:
    if n_snapshots < 1:
        raise MobmanError(f"n_snapshots must be >= 1, got {n_snapshots}")
    n_samples = len(t)
    return np.unique(np.round(np.linspace(0, n_samples - 1, n_snapshots)).astype(int))


def _xy_bounds(h: np.ndarray, h_desired: np.ndarray, platform_xy: np.ndarray,
               obstacles: Sequence[Obstacle], pad_m: float = 0.0,
               aspect: tuple[float, float] = _STROBE_ASPECT) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper X-Y corners of the top view: everything drawn, a margin, and the
    shorter side widened so that its height / width ratio is within ``aspect``.
    """
    points = [h[..., 0:2].reshape(-1, 2), h_desired[..., 0:2].reshape(-1, 2),
              platform_xy.reshape(-1, 2) - pad_m, platform_xy.reshape(-1, 2) + pad_m]
    points += [_obstacle_extent(o) for o in obstacles]
    points = np.concatenate(points)
    points = points[np.all(np.isfinite(points), axis=1)]
    if len(points) == 0:
        points = np.zeros((1, 2))
    low, high = points.min(axis=0), points.max(axis=0)
    center, span = 0.5 * (low + high), np.maximum(high - low, 0.5)
    span = span + 0.08 * span.max()
    span[1] = max(span[1], aspect[0] * span[0])
    span[0] = max(span[0], span[1] / aspect[1])
    return center - 0.5 * span, center + 0.5 * span


def _legend_names(robot_names: Sequence[str] | None, n: int) -> list[str]:
    """The robots' legend names: those given, else R1 .. Rn."""
    return list(robot_names) if robot_names is not None else [f"R{i + 1}" for i in range(n)]


def _time_text(value: float, duration: float) -> str:
    return f"{value:.0f} s" if duration >= 20.0 else f"{value:.1f} s"


def plot_stroboscopic(
    ax: Axes,
    t: np.ndarray,
    h: np.ndarray,
    h_desired: np.ndarray,
    platform_xy: np.ndarray,
    n_snapshots: int = 8,
    prisms: Sequence[Sequence[int]] | None = None,
    obstacles: Sequence[Obstacle] = (),
    tolerance_m: float = COINCIDE_TOLERANCE_M,
    robot_names: Sequence[str] | None = None,
    footprint_radii: Sequence[float] | None = None,
    legend: bool = True,
) -> Snapshots:
    """Draw the stroboscopic view of Fig. 6 / Fig. 10 as a top view at equal X-Y scale.

    The platforms' paths are solid, the end-effectors' dashed (one colour per robot). At
    ``n_snapshots`` evenly spaced instants the upper side of every prism is drawn: desired
    pink, actual yellow, a single orange triangle where every vertex of the actual one is
    within ``tolerance_m`` of the desired one; a thin line joins each platform to its
    end-effector, the platform's footprint disc is drawn if its radius is given, and the
    instant is written next to the leader prism. Obstacles are grey.

    Args:
        ax: a 2-D axes.
        t: sample times [s], (N,).
        h: end-effector positions [m], (N, n, 3).
        h_desired: desired end-effector positions [m], (N, n, 3).
        platform_xy: platform positions [m], (N, n, 2).
        n_snapshots: number of instants drawn (evenly spaced, first and last included).
        prisms: robot index triples; default :func:`mobman.viz.figures.prisms.default_prisms`.
        obstacles: obstacles (:mod:`mobman.world.environment`), drawn as grey footprints.
        tolerance_m: per-vertex tolerance [m] for the orange "coincide" colour.
        robot_names: legend names of the robots.
        footprint_radii: platform footprint radii [m], (n,), or None (not drawn).
        legend: put a legend to the right of the axes.

    Returns:
        The snapshot indices and, per snapshot and prism, whether it was drawn orange.

    """
    t = np.asarray(t, dtype=float)
    h = np.asarray(h, dtype=float)
    h_desired = np.asarray(h_desired, dtype=float)
    platform_xy = np.asarray(platform_xy, dtype=float)
    n_samples, n = h.shape[0], h.shape[1]
    if h.shape != (len(t), n, 3) or h_desired.shape != h.shape:
        raise MobmanError(f"h and h_desired must be (N, n, 3) with N = len(t) = {len(t)}, "
                          f"got {h.shape} and {h_desired.shape}")
    if platform_xy.shape != (n_samples, n, 2):
        raise MobmanError(f"platform_xy must be {(n_samples, n, 2)}, got {platform_xy.shape}")
    prisms = default_prisms(n) if prisms is None else [tuple(p) for p in prisms]
    for prism in prisms:
        if len(prism) != 3 or not all(0 <= i < n for i in prism):
            raise MobmanError(f"a prism is 3 robot indices in [0, {n}), got {prism}")
    names = _legend_names(robot_names, n)
    radii = None if footprint_radii is None else np.asarray(footprint_radii, dtype=float)

    for obstacle in obstacles:
        ax.add_patch(_obstacle_patch(obstacle, facecolor=OBSTACLE_COLOR, edgecolor="0.1",
                                     lw=0.8, alpha=0.8, zorder=7))
    stride = max(1, n_samples // _MAX_PATH_POINTS)
    for i in range(n):
        color = robot_color(i)
        xy, ee = platform_xy[::stride, i], h[::stride, i]
        ax.plot(xy[:, 0], xy[:, 1], color=color, lw=1.1, zorder=2)
        ax.plot(ee[:, 0], ee[:, 1], color=color, lw=0.8, ls=(0, (4, 2)), alpha=0.8, zorder=2)

    indices = _snapshot_indices(t, n_snapshots)
    coincide = np.zeros((len(indices), len(prisms)), dtype=bool)
    duration = float(t[-1] - t[0]) if len(t) else 0.0
    labels: list[tuple[np.ndarray, list[str]]] = []
    low, high = _xy_bounds(h, h_desired, platform_xy, obstacles,
                           0.0 if radii is None else float(np.max(radii)))
    near = 0.04 * float(np.hypot(*(high - low)))
    for s, k in enumerate(indices):
        for i in range(n):
            if np.all(np.isfinite(h[k, i, :2])) and np.all(np.isfinite(platform_xy[k, i])):
                color = robot_color(i)
                ax.plot([platform_xy[k, i, 0], h[k, i, 0]], [platform_xy[k, i, 1], h[k, i, 1]],
                        color=color, lw=0.7, zorder=4)
                ax.plot(platform_xy[k, i, 0], platform_xy[k, i, 1], "o", color=color, ms=2.5,
                        zorder=4)
                if radii is not None:
                    ax.add_patch(Circle(platform_xy[k, i], radii[i], fill=False, ec=color,
                                        lw=0.5, alpha=0.6, zorder=3))
        for p, prism in enumerate(prisms):
            actual, desired = h[k, list(prism)], h_desired[k, list(prism)]
            coincide[s, p] = bool(triangles_coincide(actual, desired, tolerance_m))
            # (vertices, colour, fill alpha, z order): the actual side covers the desired one
            # nearly opaquely (a translucent yellow over pink would read as orange), and the
            # desired outline is drawn on top of both
            if coincide[s, p]:
                layers = [(actual, COINCIDE_COLOR, _FILL_ALPHA, 5.0)]
            else:
                layers = [(desired, DESIRED_COLOR, _FILL_ALPHA, 5.0),
                          (actual, ACTUAL_COLOR, 0.9, 5.1)]
            for vertices, color, alpha, z in layers:
                if np.all(np.isfinite(vertices[:, :2])):
                    ax.add_patch(Polygon(vertices[:, :2], closed=True, facecolor=color,
                                         edgecolor="none", alpha=alpha, zorder=z))
                    ax.add_patch(Polygon(vertices[:, :2], closed=True, fill=False,
                                         edgecolor=color, lw=1.2, zorder=z + 0.2))
        top = h_desired[k, list(prisms[0])]
        if np.all(np.isfinite(top[:, :2])):
            anchor = np.array([top[:, 0].mean(), top[:, 1].max()])
            text = _time_text(float(t[k]), duration)
            for other in labels:  # instants drawn at the same place share one label
                if np.linalg.norm(other[0] - anchor) < near:
                    other[1].append(text)
                    break
            else:
                labels.append((anchor, [text]))
    for anchor, texts in labels:
        ax.annotate(" / ".join(texts), anchor, xytext=(0, 4), textcoords="offset points",
                    ha="center", va="bottom", fontsize=7, color="0.15", zorder=6,
                    bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none",
                          "alpha": 0.75})

    ax.set_xlim(low[0], high[0])
    ax.set_ylim(low[1], high[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    ax.grid(True, lw=0.4, alpha=0.5)
    if legend:
        legend_outside(ax, _stroboscopic_handles(names, tolerance_m, bool(len(obstacles)),
                                                 radii is not None))
    return Snapshots(indices, coincide)


def _stroboscopic_handles(names: Sequence[str], tolerance_m: float, obstacles: bool,
                          footprints: bool, heights: bool = False) -> list[Any]:
    handles: list[Any] = [
        Patch(facecolor=DESIRED_COLOR, edgecolor=DESIRED_COLOR, alpha=_FILL_ALPHA,
              label="desired upper side"),
        Patch(facecolor=ACTUAL_COLOR, edgecolor=ACTUAL_COLOR, alpha=_FILL_ALPHA,
              label="actual upper side"),
        Patch(facecolor=COINCIDE_COLOR, edgecolor=COINCIDE_COLOR, alpha=_FILL_ALPHA,
              label=f"desired = actual (within {100 * tolerance_m:.0f} cm)"),
    ]
    if obstacles:
        handles.append(Patch(facecolor=OBSTACLE_COLOR, edgecolor="0.1", alpha=0.8,
                             label="obstacles (footprints)"))
    handles += [Line2D([], [], color="0.3", lw=1.1,
                       label="platform path" + (" (top), z (bottom)" if heights else "")),
                Line2D([], [], color="0.3", lw=0.8, ls=(0, (4, 2)),
                       label="end-effector path" + (" (top), desired z (bottom)" if heights
                                                    else ""))]
    if footprints:
        handles.append(Line2D([], [], color="0.3", lw=0.5, marker="o", ms=6, mfc="none",
                              ls="none", label="platform footprint"))
    handles += [Line2D([], [], color=robot_color(i), lw=2.5, label=name)
                for i, name in enumerate(names)]
    return handles


def plot_heights(
    ax: Axes,
    t: np.ndarray,
    h: np.ndarray,
    h_desired: np.ndarray,
    snapshot_indices: Sequence[int] = (),
    robot_names: Sequence[str] | None = None,
    transient_s: float | None = None,
    legend: bool = True,
) -> None:
    """Draw every end-effector's height z(t) (solid) and its desired height (dashed).

    Args:
        ax: a 2-D axes.
        t: sample times [s], (N,).
        h: end-effector positions [m], (N, n, 3).
        h_desired: desired end-effector positions [m], (N, n, 3).
        snapshot_indices: samples marked by thin vertical lines (the stroboscopic instants).
        robot_names: legend names of the robots.
        transient_s: if given, the transient is shaded.
        legend: put a legend to the right of the axes.

    """
    t = np.asarray(t, dtype=float)
    n = h.shape[1]
    names = _legend_names(robot_names, n)
    mark_transient(ax, t, transient_s)
    for k in snapshot_indices:
        ax.axvline(t[k], color="0.6", lw=0.6, ls=(0, (1, 2)))
    stride = max(1, len(t) // (4 * _MAX_PATH_POINTS))
    for i in range(n):
        color = robot_color(i)
        ax.plot(t[::stride], h_desired[::stride, i, 2], color=color, lw=0.8, ls=(0, (4, 2)))
        ax.plot(t[::stride], h[::stride, i, 2], color=color, lw=1.2, label=names[i])
    ax.set_xlabel("time [s]")
    ax.set_ylabel("end-effector height z [m]")
    time_axis(ax, float(t[0]), float(t[-1]))
    if legend:
        legend_outside(ax)


def stroboscopic_size(run: RunData) -> tuple[float, float]:
    """Size [in] of the stroboscopic figure: the top view's height follows the paths' aspect
    ratio (equal X-Y scale), between 1.4 and 5 in, plus the heights panel and the legend.
    """
    width, height, _ = _stroboscopic_layout(run, inferred_footprint_radii(run)[0])
    return width, height


def _stroboscopic_layout(run: RunData, radii: np.ndarray | None) -> tuple[float, float, float]:
    """(figure width, figure height, top view height) [in]."""
    width, tallest = FIGURE_SIZES_IN["stroboscopic"]
    low, high = _xy_bounds(run.h, run.h_desired, run.platform_xy, run.obstacles,
                           0.0 if radii is None else float(radii.max()))
    span = high - low
    top = float(np.clip(_STROBE_AXES_WIDTH_IN * span[1] / span[0], *_STROBE_TOP_IN))
    rest = _STROBE_HEIGHTS_IN + _STROBE_OVERHEAD_IN + 0.17 * math.ceil((run.n_robots + 8) / 5)
    height = min(tallest, top + rest)
    return width, height, height - rest


def _snapshot_count(run: RunData, n_snapshots: int) -> int:
    """At most ``n_snapshots`` instants, fewer when the formation would overlap itself: about
    one per formation length travelled by the desired centroid (at least 2).
    """
    if n_snapshots <= 2:
        return n_snapshots
    centroid = run.h_desired[:, :, 0:2].mean(axis=1)
    steps = np.linalg.norm(np.diff(centroid, axis=0), axis=1)
    travelled = float(steps[np.isfinite(steps)].sum())
    spans = [np.ptp(run.h_desired[k, :, 0:2], axis=0) for k in (0, len(run.t) // 2, -1)]
    spans = [float(np.hypot(*span)) for span in spans if np.all(np.isfinite(span))]
    size = max(spans) if spans else 0.0
    if size <= 0.0:
        return n_snapshots
    return int(np.clip(math.floor(travelled / (0.9 * size)) + 1, 2, n_snapshots))


def stroboscopic_figure(run: RunData, n_snapshots: int = 8) -> Figure:
    """Fig. 6 / Fig. 10 of a run: top view at equal scale, and the heights below it."""
    radii, _ = inferred_footprint_radii(run)
    _, height, top_in = _stroboscopic_layout(run, radii)
    figure = new_figure("stroboscopic", height=height)
    top, bottom = figure.subplots(2, 1, height_ratios=[top_in, _STROBE_HEIGHTS_IN])
    top.set_label("top view")
    bottom.set_label("heights")
    names = [robot.name for robot in run.robots]
    snaps = plot_stroboscopic(top, run.t, run.h, run.h_desired, run.platform_xy,
                              _snapshot_count(run, n_snapshots),
                              obstacles=run.obstacles, robot_names=names,
                              footprint_radii=radii, legend=False)
    top.set_title(f"top view at equal X-Y scale, prisms' upper sides at {len(snaps.indices)} "
                  "instants", fontsize=9)
    plot_heights(bottom, run.t, run.h, run.h_desired, snaps.indices, names, run.transient_s,
                 legend=False)
    bottom.set_title("end-effector heights (dotted: the instants above)", fontsize=9)
    handles = _stroboscopic_handles(names, COINCIDE_TOLERANCE_M, bool(len(run.obstacles)),
                                    radii is not None, heights=True)
    if run.transient_s:
        handles.append(transient_patch(run.transient_s))
    figure.legend(handles=handles, loc="outside lower center", ncol=5, fontsize=7.5,
                  frameon=False)
    figure.suptitle(f"Cooperative coordinated control of {run.n_robots} mobile manipulators: "
                    "paths, prisms and heights")
    return figure
