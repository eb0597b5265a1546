"""What every figure of a run shares: the colours of the paper's Fig. 6, the figure sizes, a new
Agg-rendered figure, and the axes helpers (transient shading, payload line, legend, time axis).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from mobman.viz.scene import DEFAULT_TOL_M

__all__ = [
    "ACTUAL_COLOR",
    "COINCIDE_COLOR",
    "COINCIDE_TOLERANCE_M",
    "DESIRED_COLOR",
    "FIGURE_SIZES_IN",
    "OBSTACLE_COLOR",
    "PAYLOAD_COLOR",
    "ROBOT_COLORS",
    "TRANSIENT_COLOR",
    "legend_outside",
    "mark_payload",
    "mark_transient",
    "new_figure",
    "payload_attached_during",
    "payload_line",
    "robot_color",
    "time_axis",
    "transient_patch",
]

DESIRED_COLOR = "#ff69b4"
"""Desired upper side of a prism: pink (paper, Fig. 6)."""
ACTUAL_COLOR = "#ffd700"
"""Actual upper side (end-effectors): yellow."""
COINCIDE_COLOR = "#ff8c00"
"""Desired and actual coincide within :data:`COINCIDE_TOLERANCE_M`: orange."""
COINCIDE_TOLERANCE_M = DEFAULT_TOL_M
"""Largest per-vertex distance [m] at which desired and actual triangles count as equal
(the replay's, :data:`mobman.viz.scene.DEFAULT_TOL_M`)."""

ROBOT_COLORS = ("tab:blue", "tab:green", "tab:purple", "tab:cyan", "tab:brown", "tab:gray",
                "navy", "darkgreen", "indigo", "teal")
"""Path colours; pink, yellow and orange hues are left to the triangles."""
OBSTACLE_COLOR = "0.45"
"""Obstacles' footprints in the top view: grey."""
TRANSIENT_COLOR = "0.85"
"""Shading of the initial transient on the time axes: light grey."""
PAYLOAD_COLOR = "tab:red"
"""The payload's attachment time on the time axes: red."""

FIGURE_SIZES_IN: dict[str, tuple[float, float]] = {
    "stroboscopic": (9.0, 9.0),  # width and the tallest height (see stroboscopic_size)
    "pose_errors": (10.0, 5.5),
    "shape_errors": (10.0, 5.5),
    "heights": (10.0, 3.6),
    "prism": (10.0, 9.0),
    "velocity_errors": (10.0, 2.3),  # per robot row
    "parameters": (9.0, 6.5),
    "clearance": (10.0, 3.4),
}
"""Figure sizes [in] (width, height); rows of ``velocity_errors`` are stacked (one per robot);
the stroboscopic view's height follows the aspect ratio of the paths, up to the one given."""


def transient_patch(transient_s: float) -> Patch:
    """Legend handle of the shaded transient ``t < transient_s`` [s]."""
    return Patch(facecolor=TRANSIENT_COLOR, alpha=0.6, label=_transient_label(transient_s))


def _transient_label(transient_s: float) -> str:
    return f"transient (t < {transient_s:g} s)"


def mark_transient(ax: Axes, t: np.ndarray, transient_s: float | None) -> None:
    """Shade the transient ``t < transient_s`` [s] of a time axis and mark its end."""
    if transient_s is not None and transient_s > 0.0 and len(t) and transient_s > t[0]:
        ax.axvspan(t[0], transient_s, color=TRANSIENT_COLOR, alpha=0.6, lw=0,
                   label=_transient_label(transient_s))
        ax.axvline(transient_s, color="0.45", lw=0.8, ls=":")


def payload_attached_during(t: np.ndarray, attach_s: float | None) -> bool:
    """Whether the payload was attached after the first sample and by the last one."""
    return bool(attach_s is not None and len(t) and t[0] < attach_s <= t[-1])


def payload_line(label: str, drawn: bool = True) -> Line2D:
    """Legend handle of the payload's attachment line (no line if not ``drawn``)."""
    return Line2D([], [], color=PAYLOAD_COLOR, lw=1.0, ls="-." if drawn else "none",
                  label=label)


def mark_payload(ax: Axes, attach_s: float | None, t: np.ndarray) -> None:
    """Draw a vertical line at the payload's attachment time [s], if within the run."""
    if payload_attached_during(t, attach_s):
        ax.axvline(attach_s, color=PAYLOAD_COLOR, lw=1.0, ls="-.")


def legend_outside(ax: Axes, handles: Sequence[Any] | None = None, fontsize: float = 8,
                   max_rows: int = 12) -> None:
    """Put a legend to the right of the axes (its own handles by default), in columns of at
    most ``max_rows`` entries.
    """
    if handles is None:
        handles, _ = ax.get_legend_handles_labels()
    if not handles:
        return
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0,
              fontsize=fontsize, ncol=math.ceil(len(handles) / max_rows), framealpha=0.9)


def time_axis(ax: Axes, t0: float, t1: float) -> None:
    """Limit a time axis to ``[t0, t1]`` [s] (if not empty) and draw its grid."""
    if t1 > t0:
        ax.set_xlim(t0, t1)
    ax.grid(True, lw=0.4, alpha=0.6)


def robot_color(i: int) -> str:
    """The path colour of robot ``i`` (0-based), :data:`ROBOT_COLORS` in turn."""
    return ROBOT_COLORS[i % len(ROBOT_COLORS)]


def new_figure(key: str, rows: int = 1, height: float | None = None) -> Figure:
    """An empty constrained-layout figure of :data:`FIGURE_SIZES_IN` ``[key]`` (``rows`` of
    ``velocity_errors`` stacked, or of the given ``height`` [in]) on an Agg canvas.
    """
    width, base = FIGURE_SIZES_IN[key]
    if height is None:
        height = base * rows if key == "velocity_errors" else base
    figure = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(figure)
    return figure
