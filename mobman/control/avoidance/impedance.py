"""The mechanical impedance Z^-1 of the avoidance layer (paper eq. 16-17): a discrete
mass-spring-damper, exact zero-order hold, one filter per channel.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mobman.checks import positive, positive_array

__all__ = ["ImpedanceFilter"]


def _positive(value: float, name: str) -> float:
    return positive(name, value)


def _positive_array(value: float | np.ndarray, name: str, shape: tuple[int, ...]) -> np.ndarray:
    return positive_array(name, value, shape)


class ImpedanceFilter:
    r"""Discrete mechanical impedance :math:`Z^{-1}`, :math:`Z = I s^2 + B s + K`.

    The output ``y`` of ``I y'' + B y' + K y = F`` with F held constant over each step
    (exact ZOH discretisation): with ``x = (y, y')``,
    ``x[k+1] = A_d x[k] + b_d F[k]``, ``[A_d b_d; 0 1] = expm([[A, b], [0, 0]] dt)``,
    ``A = [[0, 1], [-K/I, -B/I]]``, ``b = (0, 1/I)``. The eigenvalues of ``A_d`` are
    ``exp(lambda dt)`` with ``Re lambda < 0``, so it is stable for every dt; the
    steady-state output for a constant F is ``F / K``.

    Args:
        inertia: I > 0 (scalar or one per channel).
        damping: B > 0.
        stiffness: K > 0.
        dt: sample period [s].
        shape: shape of the channel array (``()`` for a single channel, ``(2,)`` for
            (u, omega), ``(2, n)`` for n robots).

    """

    def __init__(
        self,
        inertia: float | np.ndarray,
        damping: float | np.ndarray,
        stiffness: float | np.ndarray,
        dt: float,
        shape: Sequence[int] | int = (),
    ) -> None:
        shape = (int(shape),) if isinstance(shape, (int, np.integer)) else tuple(shape)
        self.shape = shape
        self.dt = _positive(dt, "dt")
        self.inertia = _positive_array(inertia, "inertia", shape)
        self.damping = _positive_array(damping, "damping", shape)
        self.stiffness = _positive_array(stiffness, "stiffness", shape)
        coefficients = np.empty((6,) + shape)
        cache: dict[tuple[float, float, float], np.ndarray] = {}
        for index in np.ndindex(*shape):
            key = (self.inertia[index], self.damping[index], self.stiffness[index])
            if key not in cache:
                cache[key] = self._zoh(*key, self.dt)
            coefficients[(slice(None),) + index] = cache[key]
        # y' = a11 y + a12 v + b1 F ; v' = a21 y + a22 v + b2 F  (v = dy/dt)
        self._a11, self._a12, self._a21, self._a22, self._b1, self._b2 = coefficients
        self._nominal = coefficients
        self._other: tuple[float, np.ndarray] | None = None  # the last other dt and its ZOH
        self._y = np.zeros(shape)
        self._v = np.zeros(shape)
        self._rest = True  # the state is exactly zero (see at_rest)

    def coefficients(self, dt: float) -> np.ndarray:
        """The ZOH coefficients (a11, a12, a21, a22, b1, b2) for a step of ``dt`` [s], (6,) +
        shape: those of the nominal ``dt`` are computed once, another dt's on demand (the last
        one is kept).
        """
        if dt == self.dt:
            return self._nominal
        if self._other is not None and self._other[0] == dt:
            return self._other[1]
        dt = _positive(dt, "dt")
        coefficients = np.empty((6,) + self.shape)
        for index in np.ndindex(*self.shape):
            key = (self.inertia[index], self.damping[index], self.stiffness[index])
            coefficients[(slice(None),) + index] = self._zoh(*key, dt)
        self._other = (dt, coefficients)
        return coefficients

    @staticmethod
    def _zoh(inertia: float, damping: float, stiffness: float, dt: float) -> np.ndarray:
        augmented = np.array(
            [
                [0.0, 1.0, 0.0],
                [-stiffness / inertia, -damping / inertia, 1.0 / inertia],
                [0.0, 0.0, 0.0],
            ]
        )
        from scipy.linalg import expm  # SciPy loads when a filter is built

        e = expm(augmented * dt)
        return np.array([e[0, 0], e[0, 1], e[1, 0], e[1, 1], e[0, 2], e[1, 2]])

    @property
    def transition(self) -> np.ndarray:
        """(2, 2) + shape discrete state matrix A_d (for inspection and tests)."""
        return np.array([[self._a11, self._a12], [self._a21, self._a22]])

    @property
    def output(self) -> np.ndarray:
        """Current output y (a copy)."""
        return self._y.copy()

    @property
    def rate(self) -> np.ndarray:
        """Current output rate y' (a copy)."""
        return self._v.copy()

    @property
    def at_rest(self) -> bool:
        """True when the state (y, y') is known to be exactly zero (after construction or a
        reset, until the first step): a zero force keeps it there.
        """
        return self._rest

    def reset(self) -> None:
        """Set the state (y, y') back to zero."""
        self._y = np.zeros(self.shape)
        self._v = np.zeros(self.shape)
        self._rest = True

    def step(self, force: float | np.ndarray, dt: float | None = None) -> np.ndarray:
        """Advance one period with ``force`` held constant; return the new output y.

        Args:
            force: F, broadcastable to the channel shape.
            dt: the period [s] (None: the nominal ``dt``); the solution is exact for any dt.

        Returns:
            y at the end of the period (a fresh array of the channel shape).

        """
        y, v = self._y, self._v
        if dt is None or dt == self.dt:
            a11, a12, a21, a22, b1, b2 = self._a11, self._a12, self._a21, self._a22, self._b1, \
                self._b2
        else:
            a11, a12, a21, a22, b1, b2 = self.coefficients(dt)
        y_new = a11 * y + a12 * v + b1 * force
        self._v = a21 * y + a22 * v + b2 * force
        self._y = y_new
        self._rest = False
        return np.array(y_new)  # a copy: callers cannot alter the filter state
