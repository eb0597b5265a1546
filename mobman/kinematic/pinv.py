"""The paper's kinematic controller, eq. 13 (weighted, damped pseudo-inverse).

``v_c = J# (h_d_dot + L_K tanh(L_K^-1 K h~)) + (I - J# J) L_D tanh(L_D^-1 D Lambda)``
with ``J# = W^-1 J^T (J W^-1 J^T + lambda^2 I)^-1`` (eq. 12). ``lambda^2`` is zero away from
singular configurations and grows as the manipulability w (eq. 15) falls below
``w_threshold``: ``lambda^2 = damping (1 - (w / w_threshold)^2)`` (NOTES §3, guarded inverse).
"""

from __future__ import annotations

import numpy as np

from ..robot import KinematicState
from .base import KinematicController, KinematicTask, PlatformConstraint


def inv3_sym(A: np.ndarray) -> np.ndarray:
    """Closed-form inverse of a symmetric positive definite 3x3 matrix."""
    a, b, c = A[0, 0], A[0, 1], A[0, 2]
    d, e, f = A[1, 1], A[1, 2], A[2, 2]
    c00 = d * f - e * e
    c01 = c * e - b * f
    c02 = b * e - c * d
    det = a * c00 + b * c01 + c * c02
    inv = np.empty((3, 3))
    inv[0, 0] = c00
    inv[0, 1] = inv[1, 0] = c01
    inv[0, 2] = inv[2, 0] = c02
    inv[1, 1] = a * f - c * c
    inv[1, 2] = inv[2, 1] = b * c - a * e
    inv[2, 2] = a * d - b * b
    inv /= det
    return inv


class PseudoInverseController(KinematicController):
    """Eq. 13 with a weighted, damped pseudo-inverse; the null-space term carries Lambda."""

    name = "pinv"

    def __init__(self, robot, gains) -> None:
        super().__init__(robot, gains)
        self._Winv = 1.0 / gains.W

    def pseudo_inverse(self, ks: KinematicState) -> np.ndarray:
        """``J# = W^-1 J^T (J W^-1 J^T + lambda^2 I)^-1``, (nv, 3)."""
        g = self.gains
        JW = ks.J * self._Winv  # J W^-1
        A = JW @ ks.J.T
        if ks.w < g.w_threshold:
            lam2 = g.damping * (1.0 - (ks.w / g.w_threshold) ** 2)
            A[0, 0] += lam2
            A[1, 1] += lam2
            A[2, 2] += lam2
        return JW.T @ inv3_sym(A)

    def compute(
        self, ks: KinematicState, q: np.ndarray, v: np.ndarray, task: KinematicTask,
        dt: float, constraints: tuple[PlatformConstraint, ...] = (),
    ) -> np.ndarray:
        """Eq. 13.

        ``J# (p - J s) = W^-1 J^T y`` with ``(J W^-1 J^T + lambda^2 I) y = p - J s``, the 3x3
        symmetric system solved in closed form (no inverse, no ``np.linalg`` call).
        """
        g = self.gains
        J = ks.J
        JW = J * self._Winv  # J W^-1
        (a, b, c), (_, d, e), (_, _, f) = (JW @ J.T).tolist()
        if ks.w < g.w_threshold:
            lam2 = g.damping * (1.0 - (ks.w / g.w_threshold) ** 2)
            a += lam2
            d += lam2
            f += lam2
        primary = self.primary_velocity(ks, task)
        sec = self.secondary_velocity(task)
        r0, r1, r2 = (primary - J @ sec).tolist()
        # adjugate of the symmetric matrix [[a, b, c], [b, d, e], [c, e, f]]
        c00 = d * f - e * e
        c01 = c * e - b * f
        c02 = b * e - c * d
        det = a * c00 + b * c01 + c * c02
        y = np.array((
            (c00 * r0 + c01 * r1 + c02 * r2) / det,
            (c01 * r0 + (a * f - c * c) * r1 + (b * c - a * e) * r2) / det,
            (c02 * r0 + (b * c - a * e) * r1 + (a * d - b * b) * r2) / det,
        ))
        # (I - J# J) sec + J# primary  =  sec + J# (primary - J sec)
        v_c = y @ JW
        v_c += sec
        return v_c
