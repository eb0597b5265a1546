"""Figures of a run: the paper's stroboscopic view and error-versus-time curves (section 7).

``plot_run`` reads a run directory (``timeseries.npz`` and, if present, ``scene.json`` and
``summary.json``) and writes the paper's figures as PNG files:

- ``stroboscopic.png``: Fig. 6 / Fig. 10 as a top view at equal X-Y scale: the platforms'
  (solid) and end-effectors' (dashed) paths, the obstacles, and at a few instants the upper
  side of every prism, desired pink, actual yellow, orange where both coincide; below it the
  end-effectors' heights z(t), the third dimension the top view cannot show;
- ``pose_errors.png`` (Fig. 7 / 11), ``shape_errors.png`` (Fig. 8 / 12), ``heights.png``
  (Fig. 9): the formation errors ``r_tilde = r_desired - r`` (eq. 13);
- ``prism{j}_errors.png`` for every further prism ``j >= 1`` when ``n > 3`` (Figs. 13-14);
- ``velocity_errors.png``: ``v_tilde = v_c - v`` of every robot (section 6.3);
- ``parameters.png``: the adaptive estimates ``chi_hat`` (update law, eq. 25) as one relative
  change per robot and the estimated total mass of every robot against its model's (plus the
  payload's share once attached);
- ``clearance.png`` when the run recorded ``min_clearance``: the smallest platform clearance,
  split into robot-robot and robot-obstacle curves when the footprint radii are known.

Every error figure has two columns when the run has a transient (``transient_s``): the whole
run with the transient shaded, and the part after it on its own y scale (millimetres and
milliradians where the errors are that small), so that the errors the summary reports after
the transient can be read.

The lower-level functions take arrays and a Matplotlib ``Axes``, so other code can draw
the same figures without files. Figures are built with ``matplotlib.figure.Figure`` and
rendered by the Agg canvas: no pyplot, no display, no global backend state. The modules:
:mod:`mobman.viz.figures.load` (reading a run folder), :mod:`mobman.viz.figures.topview`,
:mod:`mobman.viz.figures.errors`, :mod:`mobman.viz.figures.estimates`,
:mod:`mobman.viz.figures.clearance` (the figures), :mod:`mobman.viz.figures.prisms` (the
prisms' geometry) and :mod:`mobman.viz.figures.style` (what the figures share); every public
name is also importable from here.
"""

from __future__ import annotations

import io
from collections.abc import Callable
from pathlib import Path

from matplotlib.figure import Figure

from mobman.errors import MobmanError
from mobman.files import write_new
from mobman.viz.figures.clearance import (
    Clearances,
    clearance_figure,
    clearances,
    safety_distances,
)
from mobman.viz.figures.errors import (
    heights_figure,
    plot_error_curves,
    pose_errors_figure,
    prism_errors_figure,
    shape_errors_figure,
    velocity_errors_figure,
)
from mobman.viz.figures.estimates import mass_estimate, parameters_figure, plot_parameter_estimates
from mobman.viz.figures.load import (
    MAX_JSON_BYTES,
    RobotSeries,
    RunData,
    RunDataError,
    load_obstacles,
    load_run,
    plain_text,
)
from mobman.viz.figures.prisms import (
    default_prisms,
    prism_variable_names,
    triangle_pose,
    triangles_coincide,
)
from mobman.viz.figures.style import (
    ACTUAL_COLOR,
    COINCIDE_COLOR,
    COINCIDE_TOLERANCE_M,
    DESIRED_COLOR,
    FIGURE_SIZES_IN,
    OBSTACLE_COLOR,
    PAYLOAD_COLOR,
    ROBOT_COLORS,
    TRANSIENT_COLOR,
)
from mobman.viz.figures.topview import (
    Snapshots,
    plot_heights,
    plot_stroboscopic,
    stroboscopic_figure,
    stroboscopic_size,
)
from mobman.world.environment import Obstacle

__all__ = [
    "ACTUAL_COLOR",
    "COINCIDE_COLOR",
    "COINCIDE_TOLERANCE_M",
    "DESIRED_COLOR",
    "FIGURE_SIZES_IN",
    "MAX_JSON_BYTES",
    "OBSTACLE_COLOR",
    "PAYLOAD_COLOR",
    "ROBOT_COLORS",
    "TRANSIENT_COLOR",
    "Clearances",
    "Obstacle",
    "RobotSeries",
    "RunData",
    "RunDataError",
    "Snapshots",
    "clearance_figure",
    "safety_distances",
    "clearances",
    "default_prisms",
    "heights_figure",
    "load_obstacles",
    "load_run",
    "mass_estimate",
    "parameters_figure",
    "plain_text",
    "plot_error_curves",
    "plot_heights",
    "plot_parameter_estimates",
    "plot_run",
    "plot_stroboscopic",
    "pose_errors_figure",
    "prism_errors_figure",
    "prism_variable_names",
    "shape_errors_figure",
    "stroboscopic_figure",
    "stroboscopic_size",
    "triangle_pose",
    "triangles_coincide",
    "velocity_errors_figure",
]


def plot_run(run_dir: str | Path, out_dir: str | Path | None = None, *, dpi: float = 100.0,
             n_snapshots: int = 8, note: Callable[[str], object] | None = None) -> list[Path]:
    """Write the figures of a run directory as PNG files.

    Args:
        run_dir: directory holding ``timeseries.npz`` (and optionally ``scene.json`` and
            ``summary.json``).
        out_dir: where the PNGs go (created if needed); default ``run_dir``.
        dpi: resolution [dots per inch]; a figure of size (w, h) [in] is
            ``round(w * dpi) x round(h * dpi)`` pixels (see :data:`FIGURE_SIZES_IN`).
        n_snapshots: instants drawn in the stroboscopic view.
        note: called with each file's name before it is written (``mobman plot`` lists it
            in the run folder's manifest: the next run into the folder then replaces the
            figures rather than refusing them).

    Returns:
        Paths of the written files: ``stroboscopic.png``, ``pose_errors.png``,
        ``shape_errors.png``, ``heights.png``, ``velocity_errors.png``, ``parameters.png``,
        ``prism{j}_errors.png`` for j = 1 .. n - 3, and ``clearance.png`` if the run
        recorded ``min_clearance``.

    Raises:
        RunDataError: the run files are missing or malformed.

    """
    if not dpi > 0:
        raise MobmanError(f"dpi must be > 0, got {dpi}")
    run = load_run(run_dir)
    out = Path(run_dir if out_dir is None else out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures: list[tuple[str, Callable[[], Figure]]] = [
        ("stroboscopic", lambda: stroboscopic_figure(run, n_snapshots)),
        ("pose_errors", lambda: pose_errors_figure(run)),
        ("shape_errors", lambda: shape_errors_figure(run)),
        ("heights", lambda: heights_figure(run)),
        ("velocity_errors", lambda: velocity_errors_figure(run)),
        ("parameters", lambda: parameters_figure(run)),
    ]
    for j in range(1, run.n_robots - 2):
        figures.append((f"prism{j}_errors", lambda j=j: prism_errors_figure(run, j)))
    if run.min_clearance is not None:
        distances = safety_distances(run_dir)
        figures.append(("clearance", lambda: clearance_figure(run, distances)))
    paths = []
    for name, build in figures:
        path = out / f"{name}.png"
        if note is not None:
            note(path.name)
        buf = io.BytesIO()
        build().savefig(buf, dpi=dpi, format="png")
        write_new(path, buf.getvalue())  # never through a link planted in the folder
        paths.append(path)
    return paths
