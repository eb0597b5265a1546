"""Off-line planning layer: desired centroid trajectory and desired shape (paper §3, §7).

A :class:`FormationPlan` combines a :class:`mobman.control.trajectories.CentroidTrajectory`
(the pose ``(x, y, psi)`` of the prism's centroid and its rates) and a
:class:`mobman.control.shapes.ShapeSchedule` (the 3n - 3 remaining structure variables
``p, q, beta, z1, z2, z3, q2, beta2, z4, ...`` and their rates) into the references
``r_d, r_d_dot`` of the formation controller (eq. 7). Conventions of r are those of
:mod:`mobman.control.formation.kinematics`. The trajectories (:mod:`mobman.control.trajectories`)
and shape schedules (:mod:`mobman.control.shapes`) are re-exported here.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from mobman._annotations import resolved_fields
from mobman.checks import own_method
from mobman.control.shapes import (
    PAPER_SHAPE,
    ConstantShape,
    InterpolatedShape,
    ShapeSample,
    ShapeSchedule,
    shape_names,
    shape_vector,
)
from mobman.control.trajectories import (
    CentroidSample,
    CentroidTrajectory,
    CircleTrajectory,
    LemniscateTrajectory,
    LineTrajectory,
    PaperTrajectory,
    WaypointSpline,
    _numbers_of,
    pose_rate_impl,
)
from mobman.errors import ScenarioError, did_you_mean

__all__ = [
    "PAPER_SHAPE",
    "TRAJECTORY_KINDS",
    "CentroidSample",
    "CentroidTrajectory",
    "CircleTrajectory",
    "ConstantShape",
    "FormationPlan",
    "InterpolatedShape",
    "LemniscateTrajectory",
    "LineTrajectory",
    "PaperTrajectory",
    "PlanSample",
    "ShapeSample",
    "ShapeSchedule",
    "WaypointSpline",
    "make_trajectory",
    "paper_plan",
    "shape_names",
    "shape_vector",
]


@resolved_fields
class PlanSample(NamedTuple):
    """Desired structure variables r_d and rates r_d_dot, shape (3n,).

    Attributes:
        r_d: the desired structure variables (3n,) [m, rad] (eq. 5).
        r_d_dot: their rates (3n,) [m/s, rad/s].

    """

    r_d: np.ndarray
    r_d_dot: np.ndarray


TRAJECTORY_KINDS: dict[str, Callable[..., CentroidTrajectory]] = {
    "paper": PaperTrajectory,
    "line": LineTrajectory,
    "circle": CircleTrajectory,
    "lemniscate": LemniscateTrajectory,
    "spline": WaypointSpline,
}


def make_trajectory(kind: str, **params: Any) -> CentroidTrajectory:
    """Build a centroid trajectory by name.

    Args:
        kind: one of ``TRAJECTORY_KINDS``: 'paper', 'line', 'circle', 'lemniscate', 'spline'.
        **params: keyword arguments of that class.

    Raises:
        ScenarioError: unknown kind (lists the valid ones), unknown or missing parameter
            (lists the accepted ones), invalid value.

    """
    if kind not in TRAJECTORY_KINDS:
        raise ScenarioError(
            "trajectory.kind", f"unknown kind {kind!r}{did_you_mean(kind, TRAJECTORY_KINDS)}; "
            f"valid: {', '.join(TRAJECTORY_KINDS)}"
        )
    cls = TRAJECTORY_KINDS[kind]
    sig = inspect.signature(cls)
    unknown = [k for k in params if k not in sig.parameters]
    if unknown:
        raise ScenarioError(
            "trajectory", f"unknown parameter {unknown[0]!r} of a {kind} trajectory"
            f"{did_you_mean(unknown[0], sig.parameters)}; accepted: "
            f"{', '.join(sig.parameters)}"
        )
    try:
        sig.bind(**params)
    except TypeError as exc:
        raise ScenarioError(
            "trajectory", f"{kind}: {exc}; accepted: {', '.join(sig.parameters)}"
        ) from None
    return cls(**params)


# ---------------------------------------------------------------------------- plan
class FormationPlan:
    """Desired formation r_d(t) = [centroid pose, shape] and its rate (paper §3).

    Args:
        centroid: desired centroid trajectory.
        shape: desired shape schedule.

    """

    def __init__(self, centroid: CentroidTrajectory, shape: ShapeSchedule) -> None:
        if not isinstance(centroid, CentroidTrajectory):
            raise ScenarioError("trajectory", f"must be a CentroidTrajectory, got {centroid!r}")
        if not isinstance(shape, ShapeSchedule):
            raise ScenarioError("shape", f"must be a ShapeSchedule, got {shape!r}")
        self.centroid = centroid
        self.shape = shape
        self.n_robots = shape.n_robots
        self._rows: tuple | None = None  # (shape entries, r_d's and r_d_dot's rows with them)

    def sample(self, t: float) -> PlanSample:
        """r_d and r_d_dot at time t [s], shape (3n,)."""
        terms = self._kernel_terms()
        if terms is not None:
            # a built-in line or paper trajectory and a constant shape (neither patched): the
            # same numbers written straight into the two rows of one block
            rows, numbers = terms
            r_d, r_d_dot = rows[0].copy(), rows[1].copy()
            pose_rate_impl(numbers, float(t), r_d, r_d_dot)
            return _named(PlanSample, (r_d, r_d_dot))
        c = self.centroid.sample(t)
        s = self.shape.sample(t)
        return PlanSample(np.concatenate((c.pose, s.values)), np.concatenate((c.velocity, s.rates)))

    def _kernel_terms(self) -> tuple[np.ndarray, np.ndarray] | None:
        """For a built-in line or paper trajectory and a constant shape (neither's ``sample``
        patched): the (2, 3n) rows of r_d and r_d_dot with the shape's entries (the centroid's
        zero) and the trajectory's numbers
        (:func:`mobman.control.trajectories.pose_rate_impl`); None otherwise.
        """
        c, shape = self.centroid, self.shape
        own = _POSE_RATE.get(type(c))
        if own is None or type(shape) is not ConstantShape \
                or not own_method(c, c.sample, own) \
                or not own_method(shape, shape.sample, _CONSTANT_SAMPLE):
            return None
        try:
            rows = self._rows
        except AttributeError:  # a subclass that did not run this class's __init__
            rows = None
        if rows is None or rows[0] is not shape._values or rows[1] is not shape._rates:
            block = np.zeros((2, 3 + shape._values.shape[0]))  # the shape's entries, once
            block[0, 3:], block[1, 3:] = shape._values, shape._rates
            rows = self._rows = (shape._values, shape._rates, block)
        try:
            return rows[2], c._numbers
        except AttributeError:  # the trajectory's first use of its numbers
            return rows[2], _numbers_of(c)


#: the trajectories whose numbers :meth:`FormationPlan.sample` takes without their arrays,
#: with their own ``sample`` (which a patched one replaces)
_POSE_RATE = {PaperTrajectory: PaperTrajectory.sample, LineTrajectory: LineTrajectory.sample}
_CONSTANT_SAMPLE = ConstantShape.sample
#: a named tuple from a tuple of its fields, without the constructor's Python frame
_named = tuple.__new__


def paper_plan() -> FormationPlan:
    """Return the desired formation of the paper's first experiment (§7): 3 robots."""
    return FormationPlan(PaperTrajectory(), ConstantShape.from_names(3, **PAPER_SHAPE))
