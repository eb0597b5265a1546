"""The smallest platform clearance of a run over time, split into robot-robot and
robot-obstacle gaps when the footprint radii are known (recorded or inferred).
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Mapping
from pathlib import Path
from typing import NamedTuple

import numpy as np
from matplotlib.figure import Figure

from mobman._annotations import resolved_fields
from mobman.errors import MobmanError
from mobman.viz.figures.errors import error_grid
from mobman.viz.figures.load import RunData
from mobman.viz.figures.style import new_figure
from mobman.world.environment import Environment
from mobman.world.safety import footprint_gaps

__all__ = ["MIN_SHOWN_M", "Clearances", "clearance_figure", "clearances",
           "inferred_footprint_radii", "safety_distances"]

_MATCH_TOL_M = 1e-6  # inferred footprint radii must reproduce min_clearance to this


@resolved_fields
class Clearances(NamedTuple):
    """The smallest platform clearances of a run over time, as :func:`clearances` found them.

    Attributes:
        robots: smallest platform-platform gap [m], (N,), or None if not known separately.
        obstacles: smallest platform-obstacle gap [m], (N,), or None (no obstacles, or not
            known separately).
        combined: the recorded ``min_clearance`` [m], (N,): the smaller of the two.
        radii_source: where the footprint radii came from: ``"scene.json"``,
            ``"min_clearance"`` (the one radius that reproduces the recorded series), or
            ``None`` when the split is unknown.

    """

    robots: np.ndarray | None
    obstacles: np.ndarray | None
    combined: np.ndarray
    radii_source: str | None


def clearances(run: RunData) -> Clearances | None:
    """The smallest platform-platform and platform-obstacle gaps of a run over time.

    The gaps are :func:`mobman.world.safety.footprint_gaps` of the recorded platform positions. The
    footprint radii come from ``scene.json`` when it records them; otherwise, when every robot
    has the same radius, that radius is the one that reproduces the recorded
    ``min_clearance`` (within 1 um at every sample); otherwise only the recorded combined
    series is known (``robots`` and ``obstacles`` None), except that without obstacles in
    ``scene.json`` it is the platform-platform one.

    Returns:
        The clearances, or None if the run did not record ``min_clearance``.

    """
    if run.min_clearance is None:
        return None
    combined = run.min_clearance
    radii, source = inferred_footprint_radii(run)
    if radii is None:
        if run.has_scene and not run.obstacles:
            return Clearances(combined, None, combined, None)
        return Clearances(None, None, combined, None)
    robots, obstacles = _smallest_gaps(run, radii)
    return Clearances(robots, obstacles, combined, source)


def _smallest_gaps(run: RunData, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Smallest platform-platform and platform-obstacle footprint gaps [m] at every sample
    (None without obstacles), for footprint discs of ``radii`` [m].
    """
    pairs, gaps = footprint_gaps([robot.q for robot in run.robots], radii,
                                 Environment(tuple(run.obstacles)))
    robot_cols = [k for k, (_, j) in enumerate(pairs) if isinstance(j, int)]
    obstacle_cols = [k for k, (_, j) in enumerate(pairs) if not isinstance(j, int)]
    obstacles = gaps[:, obstacle_cols].min(axis=1) if obstacle_cols else None
    return gaps[:, robot_cols].min(axis=1), obstacles


def inferred_footprint_radii(run: RunData) -> tuple[np.ndarray | None, str | None]:
    """Footprint radii [m] of the robots and where they came from: ``"scene.json"`` when it
    records them, else ``"min_clearance"`` when one common radius reproduces the recorded
    series, else ``(None, None)`` (see :func:`clearances`).
    """
    if run.footprint_radii is not None:
        return run.footprint_radii, "scene.json"
    if run.min_clearance is None:
        return None, None
    radii = _common_radius(run)
    return (radii, "min_clearance") if radii is not None else (None, None)


def _common_radius(run: RunData) -> np.ndarray | None:
    """The footprint radius shared by every robot that reproduces ``min_clearance``, or None.

    With radius 0 the gaps are the centre distances; a common radius r lowers a robot pair's
    by 2 r and a robot-obstacle one by r, so at each sample
    ``r = min((robots_0 - c) / 2, obstacles_0 - c)`` solves ``min(gaps(r)) = c``.
    """
    n = run.n_robots
    with np.errstate(invalid="ignore"):
        robots0, obstacles0 = _smallest_gaps(run, np.zeros(n))
        candidates = 0.5 * (robots0 - run.min_clearance)
        if obstacles0 is not None:
            candidates = np.minimum(candidates, obstacles0 - run.min_clearance)
    candidates = candidates[np.isfinite(candidates)]
    if candidates.size == 0:
        return None
    radius = float(np.median(candidates))
    if radius < 0.0 or float(np.abs(candidates - radius).max()) > _MATCH_TOL_M:
        return None
    return np.full(n, radius)


#: the y axis shows at least this clearance [m]
MIN_SHOWN_M = 0.25


def clearance_figure(run: RunData, distances: Mapping[str, float] | None = None) -> Figure:
    """Smallest platform clearance over time (robots and obstacles), split when known.

    The y axis runs from just below 0 to a few times the smallest clearance and the largest
    of ``distances`` (at least :data:`MIN_SHOWN_M`), so the minimum can be read; larger
    clearances (the start, far from everything) leave the top of the plot.

    Args:
        run: the run.
        distances: clearances [m] drawn as dashed lines, label -> value (e.g. the safety
            governor's ``slow_distance`` and ``stop_distance``); see
            :func:`safety_distances`.

    """
    split = clearances(run)
    if split is None:
        raise MobmanError("the run has no min_clearance")
    if split.robots is not None and split.obstacles is not None:
        values = np.column_stack([split.robots, split.obstacles])
        labels = ["platform - platform", "platform - obstacle"]
        title = "Smallest platform clearance (robots and obstacles), each separately"
    elif split.robots is not None:
        values, labels = split.robots[:, None], ["platform - platform"]
        title = "Smallest platform-platform clearance (no obstacles)"
    else:
        values, labels = split.combined[:, None], ["smallest of both"]
        title = "Smallest platform clearance (robots and obstacles)"
    for k in range(values.shape[1]):
        column = values[:, k]
        if np.isfinite(column).any():
            m = int(np.nanargmin(column))
            labels[k] += f"\n(min {column[m]:.3f} m at {run.t[m]:.1f} s)"
    figure = new_figure("clearance")
    axes, factors = error_grid(figure, run, [(values, labels, "footprint gap", "m")])
    drawn = {k: float(v) for k, v in (distances or {}).items() if math.isfinite(v) and v > 0}
    for c, ax in enumerate(axes[0]):
        ax.axhline(0.0, color="tab:red", lw=0.8)
        shown = run.t >= (run.transient_s if ax.get_label() == "zoom" else -math.inf) - 1e-12
        lowest = math.inf
        for k, color in enumerate(_curve_colors(values.shape[1])):
            column = np.where(shown, values[:, k], np.nan)
            if np.isfinite(column).any():
                m = int(np.nanargmin(column))
                lowest = min(lowest, float(column[m]))
                ax.plot(run.t[m], factors[0, c] * column[m], "v", color=color, ms=6)
        f = factors[0, c]
        for j, (label, d) in enumerate(sorted(drawn.items(), key=lambda kv: kv[1])):
            ax.axhline(f * d, color="0.35", lw=0.8, ls=(0, (4, 2 + 2 * j)),
                       gid="safety_distance")
            ax.annotate(f"{label} {d:g} m", (1.0, f * d), xycoords=("axes fraction", "data"),
                        ha="right", va="bottom", fontsize=7, color="0.25")
        if math.isfinite(lowest):
            top = max(MIN_SHOWN_M, 3.0 * max(lowest, 0.0), 1.5 * max(drawn.values(), default=0.0))
            bottom = min(-0.05 * top, 1.1 * lowest)
            ax.set_ylim(f * bottom, f * top)
    if split.radii_source == "scene.json":
        note = "footprint discs of scene.json"
    elif split.radii_source is not None:
        note = "footprint radius: the one that reproduces the recorded min_clearance"
    elif split.robots is None:
        note = "footprint radii not recorded: robots and obstacles not separable"
    else:
        note = "footprint radii not recorded; the scene has no obstacles"
    legend = axes[0, -1].get_legend()
    if legend is not None:
        legend.set_title(textwrap.fill(note + "; red line: contact (0 m)"
                                       + ("; dashed: the safety governor's distances"
                                          if drawn else ""), 34),
                         prop={"size": 7})
        legend._legend_box.align = "left"
    figure.suptitle(title)
    return figure


def safety_distances(run_dir: str | Path) -> dict[str, float]:
    """The safety governor's clearances of a run folder's ``scenario.toml`` [m]:
    ``{"slow": slow_distance, "stop": stop_distance}`` when the governor was on, else ``{}``
    (also when the file is missing or unreadable: the figure is drawn without them).
    """
    try:
        import tomllib
    except ModuleNotFoundError:  # pragma: no cover - Python 3.10
        import tomli as tomllib

    from mobman.files import UnsafeFileError, read_regular

    try:
        data = tomllib.loads(read_regular(Path(run_dir) / "scenario.toml", 1 << 20).decode())
    except (UnsafeFileError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return {}
    safety = data.get("safety")
    if not isinstance(safety, dict) or safety.get("governor") is not True:
        return {}
    out = {}
    for key, label in (("slow_distance", "slow"), ("stop_distance", "stop")):
        v = safety.get(key)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
            out[label] = float(v)
    return out


def _curve_colors(n: int) -> list[str]:
    """The colours Matplotlib's default cycle gives the first n curves of an axes."""
    from matplotlib import rcParams

    cycle = rcParams["axes.prop_cycle"].by_key().get("color", ["C0"])
    return [cycle[k % len(cycle)] for k in range(n)]
