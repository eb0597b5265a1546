"""The adaptive parameter estimates ``chi_hat`` (update law, eq. 25): one relative change per
robot, and the estimated total mass of every robot against its model's (plus the payload's
share once attached).
"""

from __future__ import annotations

import math
import textwrap

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from mobman.viz.figures.load import RobotSeries, RunData
from mobman.viz.figures.style import (
    legend_outside,
    mark_payload,
    mark_transient,
    new_figure,
    payload_attached_during,
    payload_line,
    robot_color,
    time_axis,
    transient_patch,
)

__all__ = ["mass_estimate", "parameters_figure", "plot_parameter_estimates"]


def mass_estimate(chi_hat: np.ndarray, nv: int) -> np.ndarray | None:
    """Total mass [kg] in parameter estimates laid out as
    :meth:`mobman.robots.model.MobileManipulator.parameters`.

    chi is 10 inertial parameters per body (the first of each is its mass) followed by the
    servo parameters D and P (nv each), so the mass is the sum of every 10th entry of the
    first ``l - 2 nv``.

    Args:
        chi_hat: estimates, (N, l).
        nv: number of mobility velocities of the robot.

    Returns:
        (N,) the estimated total mass, or None if ``l`` does not fit that layout.

    """
    chi_hat = np.asarray(chi_hat, dtype=float)
    inertial = chi_hat.shape[-1] - 2 * nv
    if inertial < 10 or inertial % 10:
        return None
    return chi_hat[..., 0:inertial:10].sum(axis=-1)


def plot_parameter_estimates(
    ax: Axes,
    t: np.ndarray,
    chi_hat: np.ndarray,
    title: str | None = None,
    transient_s: float | None = None,
    *,
    label: str | None = None,
    color: str | None = None,
) -> np.ndarray | None:
    r"""Draw the relative change of one robot's estimates, ``||chi_hat(t) - chi_hat(0)|| /
    ||chi_hat(0)||`` [%] (update law, eq. 25).

    The true parameters are not recorded, so this is how far adaptation moved the estimates
    from the first recorded ones (the initial, perturbed model), in one curve.

    Args:
        ax: a 2-D axes.
        t: sample times [s], (N,).
        chi_hat: estimates, (N, l) in their SI units.
        title: axes title.
        transient_s: if given, the initial transient is shaded.
        label: legend label of the curve.
        color: colour of the curve.

    Returns:
        The drawn relative change [%], (N,), or None if there are no adapted parameters.

    """
    t = np.asarray(t, dtype=float)
    chi_hat = np.asarray(chi_hat, dtype=float).reshape(len(t), -1)
    if transient_s is not None:
        mark_transient(ax, t, transient_s)
    change = None
    if chi_hat.shape[1] == 0 or not len(t):
        ax.text(0.5, 0.5, "no adapted parameters", transform=ax.transAxes, ha="center")
    else:
        reference = float(np.linalg.norm(chi_hat[0]))
        if reference > 0.0 and math.isfinite(reference):
            change = 100.0 * np.linalg.norm(chi_hat - chi_hat[0], axis=1) / reference
            ax.plot(t, change, lw=1.3, label=label, color=color)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("relative change [%]")
    if len(t):
        time_axis(ax, float(t[0]), float(t[-1]))
    if title:
        ax.set_title(title, fontsize=9)
    return change


def _true_mass(robot: RobotSeries, run: RunData) -> np.ndarray | None:
    if robot.mass_kg is None:
        return None
    mass = np.full(len(run.t), robot.mass_kg)
    if run.payload_attach_s is not None:
        mass[run.t >= run.payload_attach_s - 1e-12] += run.payload_mass_kg / run.n_robots
    return mass


def parameters_figure(run: RunData) -> Figure:
    """Parameter estimates of every robot (eq. 25): relative change and total mass."""
    figure = new_figure("parameters")
    change_ax, mass_ax = figure.subplots(2, 1, sharex=True)
    change_ax.set_label("relative change")
    mass_ax.set_label("mass")
    mark_transient(mass_ax, run.t, run.transient_s)
    any_mass = any_true = False
    for i, robot in enumerate(run.robots):
        color = robot_color(i)
        plot_parameter_estimates(change_ax, run.t, robot.chi_hat, transient_s=(
            run.transient_s if i == 0 else None), label=robot.name, color=color)
        mass = mass_estimate(robot.chi_hat, robot.v.shape[1])
        if mass is not None:
            any_mass = True
            mass_ax.plot(run.t, mass, color=color, lw=1.3, label=robot.name)
        true = _true_mass(robot, run)
        if true is not None and mass is not None:
            any_true = True
            mass_ax.plot(run.t, true, color=color, lw=0.9, ls=(0, (4, 2)))
    payload = None
    if run.payload_attach_s is not None:
        share = run.payload_mass_kg / run.n_robots
        when = (f"attached at {run.payload_attach_s:g} s" if run.payload_attach_s > run.t[0]
                else "carried from the start")
        payload = f"payload {run.payload_mass_kg:g} kg ({share:g} kg per robot), {when}"
        for ax in (change_ax, mass_ax):
            mark_payload(ax, run.payload_attach_s, run.t)
    change_ax.set_xlabel("")
    change_ax.set_ylabel(r"$\|\hat\chi(t)-\hat\chi(0)\| / \|\hat\chi(0)\|$ [%]")
    change_ax.set_title("(a) how far adaptation moved each robot's estimates from the first "
                        "recorded ones (true parameters not recorded)", fontsize=9, loc="left")
    change_ax.set_ylim(bottom=0.0)
    handles, _ = change_ax.get_legend_handles_labels()
    if payload_attached_during(run.t, run.payload_attach_s):
        handles.append(payload_line("payload attached"))
    legend_outside(change_ax, handles)
    mass_ax.set_ylabel("total mass [kg]")
    mass_ax.set_xlabel("time [s]")
    time_axis(mass_ax, float(run.t[0]), float(run.t[-1]))
    if any_mass:
        mass_ax.set_title("(b) estimated total mass (sum of the bodies' mass entries of "
                          r"$\hat\chi$, solid) and the model's" + (" + payload share" if
                                                                    payload else "")
                          + (" (dashed)" if any_true else " (not recorded)"), fontsize=9,
                          loc="left")
        style = [Line2D([], [], color="0.3", lw=1.3, label=r"estimate $\hat m$")]
        if any_true:
            style.append(Line2D([], [], color="0.3", lw=0.9, ls=(0, (4, 2)),
                                label="model" + (" + payload share" if payload else "")))
        if run.transient_s:
            style.append(transient_patch(run.transient_s))
        if payload is not None:
            style.append(payload_line(textwrap.fill(payload, 28),
                                      payload_attached_during(run.t, run.payload_attach_s)))
        legend_outside(mass_ax, style)
    else:
        mass_ax.text(0.5, 0.5, "the estimates do not have the layout of "
                     "MobileManipulator.parameters(): no mass to show", ha="center",
                     va="center", transform=mass_ax.transAxes, fontsize=9)
    figure.suptitle(r"Adaptive parameter estimates $\hat\chi$ (update law, eq. 25)")
    return figure
