"""Error-versus-time figures (Figs. 7-9, 11-14 and the velocity errors of section 6.3): the
formation errors ``r_tilde = r_desired - r`` (eq. 13) and ``v_tilde = v_c - v``, each row the
whole run and, after the transient, a zoom on its own scale.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from mobman.control.formation import wrap_angle
from mobman.errors import MobmanError
from mobman.viz.figures.load import RobotSeries, RunData
from mobman.viz.figures.prisms import default_prisms, prism_variable_names, triangle_pose
from mobman.viz.figures.style import (
    legend_outside,
    mark_payload,
    mark_transient,
    new_figure,
    payload_attached_during,
    payload_line,
    time_axis,
)

__all__ = [
    "error_grid",
    "heights_figure",
    "plot_error_curves",
    "pose_errors_figure",
    "prism_errors_figure",
    "shape_errors_figure",
    "velocity_errors_figure",
]

_ANGLE_NAMES = ("psi", "beta")
_PREFIXES = ((1.0, ""), (1e3, "m"), (1e6, "\u00b5"))


def _scale_for(values: np.ndarray) -> tuple[float, str]:
    """(factor, SI prefix) that shows ``values`` with 1-3 significant integer digits."""
    finite = np.abs(values[np.isfinite(values)])
    largest = float(finite.max()) if finite.size else 0.0
    if largest >= 0.1 or largest == 0.0:
        return _PREFIXES[0]
    if largest >= 1e-4:
        return _PREFIXES[1]
    return _PREFIXES[2]


def _unit_label(quantity: str, units: str | Sequence[str], prefix: str) -> str:
    units = (units,) if isinstance(units, str) else tuple(units)
    return f"{quantity} [{' or '.join(prefix + u for u in units)}]"


def _after(t: np.ndarray, transient_s: float | None) -> int | None:
    """Index of the first sample at or after the transient, if a zoom panel makes sense."""
    if transient_s is None or transient_s <= 0.0 or len(t) < 3:
        return None
    k = int(np.searchsorted(t, transient_s - 1e-12, side="left"))
    return k if k < len(t) - 1 and k > 0 else None


def _padded_limits(values: np.ndarray) -> tuple[float, float] | None:
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return None
    low, high = float(finite.min()), float(finite.max())
    pad = 0.08 * (high - low) if high > low else max(0.1 * abs(high), 1e-9)
    return low - pad, high + pad


def plot_error_curves(
    ax: Axes,
    t: np.ndarray,
    values: np.ndarray,
    labels: Sequence[str],
    ylabel: str,
    transient_s: float | None = None,
    title: str | None = None,
    *,
    units: str | Sequence[str] | None = None,
    t_from: float | None = None,
    legend: bool = True,
) -> float:
    """Draw error-versus-time curves (Figs. 7-9, 11-14) with a zero line.

    Args:
        ax: a 2-D axes.
        t: sample times [s], (N,).
        values: (N, k) curves, one per label, in SI units.
        labels: legend labels (Matplotlib mathtext allowed).
        ylabel: y-axis label; with ``units`` the quantity only (the unit is appended, with
            the prefix chosen), without it the whole label.
        transient_s: end of the transient [s]: shaded if the drawn window includes it.
        title: axes title.
        units: SI unit(s) of the curves (``"m"``, ``("m/s", "rad/s")``): the curves are then
            drawn in m-, u- or plain units, whichever gives 1-3 integer digits.
        t_from: draw only ``t >= t_from`` (a zoom after the transient), on a y range of its
            own that bounds those samples.
        legend: put a legend to the right of the axes.

    Returns:
        The factor the curves were multiplied by (1, 1e3 or 1e6).

    """
    t = np.asarray(t, dtype=float)
    values = np.asarray(values, dtype=float).reshape(len(t), -1)
    if values.shape[1] != len(labels):
        raise MobmanError(f"{values.shape[1]} curves but {len(labels)} labels")
    if t_from is not None:
        keep = t >= t_from - 1e-12
        t, values = t[keep], values[keep]
    factor, prefix = _scale_for(values) if units is not None else (1.0, "")
    if t_from is None:
        mark_transient(ax, t, transient_s)
    ax.axhline(0.0, color="0.5", lw=0.6)
    for k, label in enumerate(labels):
        ax.plot(t, factor * values[:, k], lw=1.1, label=label)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel if units is None else _unit_label(ylabel, units, prefix))
    if len(t):
        time_axis(ax, float(t[0]) if t_from is None else float(t_from), float(t[-1]))
    if t_from is not None:
        limits = _padded_limits(factor * values)
        if limits is not None:
            ax.set_ylim(*limits)
    if title:
        ax.set_title(title, fontsize=9)
    if legend:
        legend_outside(ax)
    return factor


def error_grid(figure: Figure, run: RunData,
               rows: Sequence[tuple[np.ndarray, Sequence[str], str, Any]],
               row_titles: Sequence[str | None] | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """Draw rows of (values, labels, quantity, units) with :func:`plot_error_curves`: the whole
    run and, if the run has a transient, the part after it on its own scale.

    The transient and the payload are named once, in the first row's legend.

    Returns:
        The (rows, columns) axes (labelled ``"full"`` and ``"zoom"``) and the factor each
        one's curves were drawn with.

    """
    k0 = _after(run.t, run.transient_s)
    n_cols = 1 if k0 is None else 2
    axes = figure.subplots(len(rows), n_cols, squeeze=False, sharex="col")
    factors = np.ones(axes.shape)
    for r, (values, labels, quantity, units) in enumerate(rows):
        full = axes[r, 0]
        full.set_label("full")
        factors[r, 0] = plot_error_curves(full, run.t, values, labels, quantity,
                                          run.transient_s, units=units, legend=False)
        mark_payload(full, run.payload_attach_s, run.t)
        if n_cols == 2:
            zoom = axes[r, 1]
            zoom.set_label("zoom")
            factors[r, 1] = plot_error_curves(zoom, run.t, values, labels, quantity,
                                              units=units, t_from=run.transient_s,
                                              legend=False)
            mark_payload(zoom, run.payload_attach_s, run.t)
        handles, labels_ = full.get_legend_handles_labels()
        if r > 0:  # the transient and the payload are named once, in the first row
            handles = [hd for hd, lb in zip(handles, labels_, strict=True)
                       if not lb.startswith("transient")]
        elif payload_attached_during(run.t, run.payload_attach_s):
            handles.append(payload_line(f"payload attached ({run.payload_attach_s:g} s)"))
        legend_outside(axes[r, -1], handles)
        if row_titles is not None and row_titles[r]:
            full.set_title(row_titles[r], fontsize=9, loc="left", fontweight="bold")
    if n_cols == 2:
        axes[0, 0].set_title("whole run", fontsize=9, loc="right")
        axes[0, 1].set_title(f"after the transient (t \u2265 {run.transient_s:g} s), own scale",
                             fontsize=9)
    for ax in axes[:-1].ravel():
        ax.set_xlabel("")
    return axes, factors


def _tex(name: str, prefix: str = r"\tilde") -> str:
    r"""Mathtext label of a structure variable, e.g. ``'beta2'`` -> ``$\tilde\beta_{F,2}$``."""
    match = re.fullmatch(r"([a-z]+)(\d*)", name)
    if match is None:
        return name
    base, index = match.groups()
    symbol = f"\\{base}" if base in _ANGLE_NAMES else base
    if not index:
        sub = "F"
    elif base == "z":
        sub = f"{index}F"
    else:
        sub = f"F,{index}"
    return f"${prefix}{{{symbol}}}_{{{sub}}}$"


def _structure_rows(run: RunData, groups: Sequence[tuple[Sequence[str], str, str]]
                    ) -> list[tuple[np.ndarray, list[str], str, str]]:
    return [(run.r_tilde[:, run.columns(names)], [_tex(name) for name in names], quantity,
             unit) for names, quantity, unit in groups]


def pose_errors_figure(run: RunData) -> Figure:
    """Fig. 7 / Fig. 11: position and orientation errors of the (leader) structure."""
    figure = new_figure("pose_errors")
    error_grid(figure, run, _structure_rows(run, [(["x", "y"], "position error", "m"),
                                                  (["psi"], "orientation error", "rad")]))
    figure.suptitle("Position and orientation errors of the virtual structure "
                    r"($\tilde r = r_d - r$, leader prism)")
    return figure


def shape_errors_figure(run: RunData) -> Figure:
    """Fig. 8 / Fig. 12: shape errors (distances and angle) of the leader prism."""
    figure = new_figure("shape_errors")
    error_grid(figure, run, _structure_rows(run, [(["p", "q"], "distance error", "m"),
                                                  (["beta"], "angle error", "rad")]))
    figure.suptitle(r"Shape errors of the leader prism (side lengths $p$, $q$ and angle $\beta$)")
    return figure


def heights_figure(run: RunData) -> Figure:
    """Fig. 9: height errors of every end-effector."""
    names = [name for name in run.variable_names if re.fullmatch(r"z\d+", name)]
    figure = new_figure("heights")
    error_grid(figure, run, _structure_rows(run, [(names, "height error", "m")]))
    figure.suptitle("Height errors of the end-effectors (structure variables z)")
    return figure


def prism_errors_figure(run: RunData, j: int) -> Figure:
    """Figs. 13-14 for prism j >= 1: its triangle's pose errors and its shape errors.

    The first two rows show the pose of the triangle of robots (j, j+1, j+2), computed from
    ``h`` and ``h_desired`` with :func:`mobman.viz.figures.prisms.triangle_pose` (it is not a
    variable of ``r``); the last two the errors of the three variables the prism adds to ``r``.
    """
    if not 1 <= j <= run.n_robots - 3:
        raise MobmanError(f"prism index must be in [1, {run.n_robots - 3}], got {j}")
    robots = list(default_prisms(run.n_robots)[j])
    pose_error = triangle_pose(run.h_desired[:, robots]) - triangle_pose(run.h[:, robots])
    pose_error[:, 2] = wrap_angle(pose_error[:, 2])
    q_name, beta_name, z_name = prism_variable_names(j)
    figure = new_figure("prism")
    rows = [
        (pose_error[:, 0:2], [r"$\tilde{x}$ (centroid)", r"$\tilde{y}$ (centroid)"],
         "position error", "m"),
        (pose_error[:, 2:3], [r"$\tilde\psi$"], "orientation error", "rad"),
        (run.r_tilde[:, run.columns([q_name, z_name])], [_tex(q_name), _tex(z_name)],
         "distance / height error", "m"),
        (run.r_tilde[:, run.columns([beta_name])], [_tex(beta_name)], "angle error", "rad"),
    ]
    error_grid(figure, run, rows, ["triangle pose (from h)", None,
                                   "prism variables (from r)", None])
    names = ", ".join(run.robots[i].name for i in robots)
    figure.suptitle(f"Errors of triangle {j + 1} (robots {names})")
    return figure


def _velocity_labels(robot: RobotSeries) -> list[str]:
    nv = robot.v.shape[1]
    if robot.velocity_names is None:
        return [rf"$\tilde v_{{{k}}}$" for k in range(nv)]
    symbols = {"omega": r"$\omega$"}
    return [rf"$\tilde v$ {symbols.get(name, name)}" for name in robot.velocity_names]


def velocity_errors_figure(run: RunData) -> Figure:
    """Velocity errors ``v_tilde = v_c - v`` of every robot (section 6.3)."""
    figure = new_figure("velocity_errors", rows=run.n_robots)
    rows = [(robot.v_c - robot.v, _velocity_labels(robot), "error", ("m/s", "rad/s"))
            for robot in run.robots]
    error_grid(figure, run, rows, [robot.name for robot in run.robots])
    figure.suptitle(r"Velocity errors $\tilde v = v_c - v$ of every robot (platform inputs, "
                    "then arm joints)")
    return figure
