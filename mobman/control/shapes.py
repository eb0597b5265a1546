"""Desired shape of the prism: every structure variable but the centroid pose (paper §3, §7).

A :class:`ShapeSchedule` gives the 3n - 3 entries ``p, q, beta, z1, z2, z3, q2, beta2, z4, ...``
of r after ``x, y, psi`` (conventions of :mod:`mobman.control.formation.kinematics`) and their
rates as functions of time: constant (:class:`ConstantShape`) or through keyframes
(:class:`InterpolatedShape`).
"""

from __future__ import annotations

import abc
import bisect
import math
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np

from mobman._annotations import resolved_fields
from mobman.checks import finite, finite_array
from mobman.control.formation.kinematics import structure_variable_names
from mobman.control.trajectories import increasing_times
from mobman.errors import ScenarioError

__all__ = [
    "PAPER_SHAPE",
    "ConstantShape",
    "InterpolatedShape",
    "ShapeSample",
    "ShapeSchedule",
    "shape_names",
    "shape_vector",
]

#: Desired shape of the paper's first experiment (§7) [m, m, rad, m, m, m].
PAPER_SHAPE: dict[str, float] = {
    "p": 1.75,
    "q": 1.2,
    "beta": 1.4,
    "z1": 0.4,
    "z2": 0.3,
    "z3": 0.3,
}


@resolved_fields
class ShapeSample(NamedTuple):
    """Shape entries of r (everything after x, y, psi) and their rates, shape (3n - 3,).

    Attributes:
        values: the shape entries p, q, beta, z1, ... (3n - 3,) [m, rad].
        rates: their rates (3n - 3,) [m/s, rad/s].

    """

    values: np.ndarray
    rates: np.ndarray


def shape_names(n_robots: int) -> list[str]:
    """Names of the shape entries of an n-robot formation (r without x, y, psi)."""
    if isinstance(n_robots, bool) or not isinstance(n_robots, (int, np.integer)) or n_robots < 3:
        raise ScenarioError("shape.n_robots", f"must be an integer >= 3, got {n_robots!r}")
    return structure_variable_names(int(n_robots))[3:]


def shape_vector(n_robots: int, values: Mapping[str, float]) -> np.ndarray:
    """Shape vector (3n - 3,) from named values such as p, q, beta, z1, z2, z3, q2, beta2, z4.

    Raises:
        ScenarioError: a name is missing or unknown (lists the expected names).

    """
    names = shape_names(n_robots)
    unknown = sorted(set(values) - set(names))
    if unknown:
        raise ScenarioError(
            f"shape.{unknown[0]}", f"unknown shape variable; expected: {', '.join(names)}"
        )
    missing = [nm for nm in names if nm not in values]
    if missing:
        raise ScenarioError(f"shape.{missing[0]}", f"missing (need: {', '.join(names)})")
    return np.array([finite(f"shape.{nm}", values[nm]) for nm in names])


def _check_shape_values(field: str, values: np.ndarray) -> None:
    names = shape_names(values.size // 3 + 1)
    for nm, v in zip(names, values.tolist(), strict=True):
        if not math.isfinite(v):
            raise ScenarioError(f"{field}.{nm}", f"must be finite, got {v!r}")
        if nm.startswith("beta"):
            if not 0.0 < v < math.pi:
                raise ScenarioError(f"{field}.{nm}", f"must lie in (0, pi) rad, got {v!r}")
        elif nm.startswith(("p", "q")) and v <= 0.0:
            raise ScenarioError(f"{field}.{nm}", f"must be a positive distance, got {v!r}")


def _shape_length(field: str, size: int) -> None:
    if size < 6 or size % 3 != 0:
        raise ScenarioError(field, f"needs 3n - 3 entries (n >= 3 robots), got {size}")


class ShapeSchedule(abc.ABC):
    """Desired shape (p, q, beta, z1, z2, z3, q2, beta2, z4, ...) as a function of time."""

    n_robots: int

    @abc.abstractmethod
    def sample(self, t: float) -> ShapeSample:
        """Shape entries and their rates at time t [s], shape (3n - 3,)."""


class ConstantShape(ShapeSchedule):
    """Constant desired shape.

    Args:
        values: shape entries (3n - 3,), order of :func:`shape_names`.

    """

    def __init__(self, values: Sequence[float] | np.ndarray) -> None:
        v = finite_array("shape.values", values, (None,))
        _shape_length("shape.values", v.size)
        _check_shape_values("shape", v)
        self.n_robots = v.size // 3 + 1
        self._values = v
        self._rates = np.zeros_like(v)

    @classmethod
    def from_names(cls, n_robots: int, **values: float) -> ConstantShape:
        """Build from named values, e.g. ``from_names(3, **PAPER_SHAPE)``."""
        return cls(shape_vector(n_robots, values))

    def sample(self, t: float) -> ShapeSample:
        """Shape entries and zero rates (copies)."""
        return ShapeSample(self._values.copy(), self._rates.copy())


class InterpolatedShape(ShapeSchedule):
    """Time-varying shape through keyframes, C2: quintic rest-to-rest blends between keys.

    Between ``times[i]`` and ``times[i+1]`` every entry follows
    ``v_i + (v_{i+1} - v_i) (10 tau^3 - 15 tau^4 + 6 tau^5)``; rates and accelerations vanish
    at the keys, values never overshoot (distances stay positive, angles in (0, pi)); the
    first / last key is held outside the time range.

    Args:
        times: strictly increasing key times [s], N >= 1.
        values: key shapes, shape (N, 3n - 3).

    """

    def __init__(self, times: Sequence[float], values: Sequence[Sequence[float]]) -> None:
        t = increasing_times("shape.times", times, 1)
        v = finite_array("shape.values", values, (t.size, None))
        _shape_length("shape.values", v.shape[1])
        for i, row in enumerate(v):
            _check_shape_values(f"shape.values[{i}]", row)
        self.n_robots = v.shape[1] // 3 + 1
        self.times = t
        self.values = v
        self._knots = t.tolist()

    @classmethod
    def from_names(
        cls, n_robots: int, times: Sequence[float], keys: Sequence[Mapping[str, float]]
    ) -> InterpolatedShape:
        """Build from one mapping of named values per key time."""
        return cls(times, [shape_vector(n_robots, k) for k in keys])

    def sample(self, t: float) -> ShapeSample:
        """Shape entries and their rates at time t [s]."""
        k = self._knots
        if t <= k[0] or len(k) == 1:
            return ShapeSample(self.values[0].copy(), np.zeros(self.values.shape[1]))
        if t >= k[-1]:
            return ShapeSample(self.values[-1].copy(), np.zeros(self.values.shape[1]))
        i = bisect.bisect_right(k, t) - 1
        T = k[i + 1] - k[i]
        tau = (t - k[i]) / T
        blend = tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
        blend_dot = 30.0 * tau * tau * (1.0 - tau) * (1.0 - tau) / T
        d = self.values[i + 1] - self.values[i]
        return ShapeSample(self.values[i] + blend * d, blend_dot * d)

