"""The virtual structure (prism) of a team of n >= 3 robots, with its checks (paper §4-§5).

:class:`Formation` fixes the number of robots and the handedness of every prism and gives the
checked forward/inverse maps and Jacobians (eq. 4-5); the conventions of x and r and the
formulas are those of :mod:`mobman.control.formation.kinematics`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from mobman.control.formation.kinematics import (
    end_effector_positions,
    end_effector_velocities,
    formation_jacobian,
    inverse_formation_jacobian,
    shape_violation,
    structure_variable_names,
    structure_variables,
    wrap_angle,
)
from mobman.errors import FormationError

__all__ = ["Formation"]


class Formation:
    """Virtual-structure prism of n >= 3 robots: forward/inverse maps and Jacobians (eq. 4-5).

    Attributes:
        n_robots: number of robots n.
        n_vars: number of structure variables, 3n.
        handedness: handedness (+1 / -1) of each of the n - 2 prisms, leader first.
        variable_names: names of the entries of r.
        angle_mask: True for psi and every beta (entries wrapped by :meth:`error`).
        prism_slices: for each prism, the slice of r holding its variables (leader: first 9).
        min_length: smallest valid distance p, q, q_j [m].
        angle_margin: beta, beta_j must lie in (angle_margin, pi - angle_margin) [rad].

    """

    def __init__(
        self,
        n_robots: int,
        handedness: int | Sequence[int] = 1,
        *,
        min_length: float = 1e-6,
        angle_margin: float = 1e-3,
    ) -> None:
        if isinstance(n_robots, bool) or not isinstance(n_robots, (int, np.integer)):
            raise FormationError(f"n_robots must be an integer, got {n_robots!r}")
        if n_robots < 3:
            raise FormationError(f"a formation needs at least 3 robots, got n_robots={n_robots}")
        n = int(n_robots)
        if isinstance(handedness, (int, np.integer)) and not isinstance(handedness, bool):
            signs = (int(handedness),) * (n - 2)
        else:
            signs = tuple(int(s) for s in handedness)
            if len(signs) != n - 2:
                raise FormationError(
                    f"handedness needs n_robots - 2 = {n - 2} entries (one per prism), "
                    f"got {len(signs)}"
                )
        for j, s in enumerate(signs):
            if s not in (1, -1):
                raise FormationError(f"handedness of prism {j + 1} must be +1 or -1, got {s!r}")
        if not (math.isfinite(min_length) and min_length > 0.0):
            raise FormationError(f"min_length must be positive, got {min_length!r}")
        if not (math.isfinite(angle_margin) and 0.0 <= angle_margin < math.pi / 4):
            raise FormationError(f"angle_margin must be in [0, pi/4), got {angle_margin!r}")

        self.n_robots = n
        self.n_vars = 3 * n
        self.handedness = signs
        self.min_length = float(min_length)
        self.angle_margin = float(angle_margin)
        self.variable_names = structure_variable_names(n)
        self.angle_mask = np.array(
            [nm == "psi" or nm.startswith("beta") for nm in self.variable_names]
        )
        self.prism_slices = [slice(0, 9)] + [slice(3 * i, 3 * i + 3) for i in range(3, n)]
        self._angle_idx = np.flatnonzero(self.angle_mask)
        self._beta_idx = [5] + [3 * i + 1 for i in range(3, n)]
        self._length_idx = [3, 4] + [3 * i for i in range(3, n)]
        self._length_arr = np.array(self._length_idx, dtype=np.int64)
        self._beta_arr = np.array(self._beta_idx, dtype=np.int64)
        self._hand_arr = np.array(signs, dtype=np.int64)
        #: the formation controller's kernel reads these four as one array: the angle mask
        #: (3n), the handedness (n - 2), the lengths' (n - 1) and the betas' (n - 2) indices
        self._kernel_ints = np.concatenate([self.angle_mask.astype(np.int64), self._hand_arr,
                                            self._length_arr, self._beta_arr])

    def __repr__(self) -> str:
        return f"Formation(n_robots={self.n_robots}, handedness={self.handedness})"

    # ------------------------------------------------------------------ helpers
    def _positions(self, x: np.ndarray | Sequence[float]) -> np.ndarray:
        P = np.asarray(x, dtype=float)
        if P.shape == (self.n_vars,):
            P = P.reshape(self.n_robots, 3)
        elif P.shape != (self.n_robots, 3):
            raise FormationError(
                f"x must have shape ({self.n_vars},) or ({self.n_robots}, 3), got {P.shape}"
            )
        if not np.isfinite(P).all():
            raise FormationError("x (end-effector positions) contains non-finite values")
        return P

    def _vector(self, r: np.ndarray | Sequence[float], what: str) -> np.ndarray:
        v = np.asarray(r, dtype=float)
        if v.shape != (self.n_vars,):
            raise FormationError(f"{what} must have shape ({self.n_vars},), got {v.shape}")
        return v

    def _prism_of(self, index: int) -> str:
        return "leader prism" if index < 9 else f"prism {index // 3 - 1}"

    def _check_shape(self, r: list[float]) -> None:
        """Raise on a degenerate shape; r is the (finite) structure vector as a list."""
        lmin = self.min_length
        for i in self._length_idx:
            if not r[i] > lmin:
                raise FormationError(
                    f"degenerate formation ({self._prism_of(i)}): {self.variable_names[i]} = "
                    f"{r[i]:.6g} m must exceed {lmin:g} m"
                )
        lo, hi = self.angle_margin, math.pi - self.angle_margin
        for i in self._beta_idx:
            if not lo < r[i] < hi:
                raise FormationError(
                    f"degenerate formation ({self._prism_of(i)}): {self.variable_names[i]} = "
                    f"{r[i]:.6g} rad must lie in ({lo:.6g}, {hi:.6g})"
                )

    def validate(self, r: np.ndarray | Sequence[float]) -> None:
        """Check that r describes a valid, non-degenerate formation.

        Args:
            r: structure variables, shape (3n,).

        Raises:
            FormationError: wrong shape, non-finite entries, a distance p, q, q_j not above
                ``min_length``, or an angle beta, beta_j outside
                (angle_margin, pi - angle_margin); the message names the variable and value.

        """
        r = self._vector(r, "r")
        if not np.isfinite(r).all():
            i = int(np.argmin(np.isfinite(r)))
            raise FormationError(f"{self.variable_names[i]} = {r[i]} is not finite")
        self._check_shape(r.tolist())

    # ------------------------------------------------------------------ forward
    def _forward(self, P: np.ndarray) -> tuple[np.ndarray, list[int]]:
        """Structure variables and actual handedness of positions P (n, 3), validated."""
        r, signs = structure_variables(P)
        if shape_violation(r, self._length_arr, self._beta_arr, self.min_length,
                              self.angle_margin) >= 0:
            self._check_shape(r.tolist())  # raises, naming the variable
        return r, signs.tolist()

    def forward(self, x: np.ndarray | Sequence[float]) -> np.ndarray:
        """Forward kinematic transformation r = f(x) (paper §4).

        Args:
            x: stacked end-effector positions [m], shape (3n,) or (n, 3).

        Returns:
            Structure variables r, shape (3n,); psi in (-pi, pi].

        Raises:
            FormationError: non-finite input or a degenerate (flat) prism.

        """
        return self._forward(self._positions(x))[0]

    def handedness_of(self, x: np.ndarray | Sequence[float]) -> tuple[int, ...]:
        """Actual handedness of each prism: sign of cross(B - A, C - A)_z, 0 if collinear.

        Args:
            x: stacked end-effector positions [m], shape (3n,) or (n, 3).

        """
        P = self._positions(x)
        A = P[:-2, :2]
        b = P[1:-1, :2] - A
        d = P[2:, :2] - A
        # Leader apex is R1 (A = h1, B = h2, C = h3); chained apex is R_{k-2}: the same rows.
        cr = b[:, 0] * d[:, 1] - b[:, 1] * d[:, 0]
        return tuple(int(v) for v in np.sign(cr))

    # ------------------------------------------------------------------ inverse
    def inverse(self, r: np.ndarray | Sequence[float]) -> np.ndarray:
        """Inverse kinematic transformation x = f^-1(r) for this formation's handedness.

        Args:
            r: structure variables, shape (3n,).

        Returns:
            Stacked end-effector positions [m], shape (3n,).

        Raises:
            FormationError: r is invalid (see :meth:`validate`).

        """
        r = self._vector(r, "r")
        self.validate(r)
        return end_effector_positions(r, self.handedness).reshape(-1)

    # ------------------------------------------------------------------ Jacobians
    def jacobian(self, x: np.ndarray | Sequence[float]) -> np.ndarray:
        """Compute the formation Jacobian J_F(x) = dr/dx (eq. 4), analytically.

        Args:
            x: stacked end-effector positions [m], shape (3n,) or (n, 3).

        Returns:
            J_F, shape (3n, 3n).

        Raises:
            FormationError: degenerate formation.

        """
        P = self._positions(x)
        r, signs = self._forward(P)
        return formation_jacobian(P, r, signs)

    def inverse_velocity(
        self, r: np.ndarray | Sequence[float], r_dot: np.ndarray | Sequence[float]
    ) -> np.ndarray:
        """End-effector velocities x_dot = J_F^-1(r) r_dot (eq. 5), O(n), no 3n x 3n matrix.

        Args:
            r: structure variables, shape (3n,).
            r_dot: their rates (units of r per second), shape (3n,).

        Returns:
            x_dot [m/s], shape (3n,).

        """
        r = self._vector(r, "r")
        r_dot = self._vector(r_dot, "r_dot")
        self.validate(r)
        if not np.isfinite(r_dot).all():
            raise FormationError("r_dot contains non-finite values")
        pts = end_effector_positions(r, self.handedness)
        return end_effector_velocities(r, r_dot, pts, self.handedness)

    def inverse_jacobian(self, r: np.ndarray | Sequence[float]) -> np.ndarray:
        """Inverse formation Jacobian J_F^-1(r) = dx/dr (eq. 5), analytic.

        Args:
            r: structure variables, shape (3n,).

        Returns:
            J_F^-1, shape (3n, 3n), block lower triangular in robot order.

        """
        r = self._vector(r, "r")
        self.validate(r)
        pts = end_effector_positions(r, self.handedness)
        return inverse_formation_jacobian(r, pts, self.handedness)

    # ------------------------------------------------------------------ errors
    def error(
        self, r_d: np.ndarray | Sequence[float], r: np.ndarray | Sequence[float]
    ) -> np.ndarray:
        """Return the formation error r_tilde = r_d - r, psi and every beta wrapped to (-pi, pi].

        Args:
            r_d: desired structure variables, shape (3n,).
            r: actual structure variables, shape (3n,).

        """
        e = self._vector(r_d, "r_d") - self._vector(r, "r")
        e[self._angle_idx] = wrap_angle(e[self._angle_idx])
        return e

    def prism_errors(self, r_tilde: np.ndarray | Sequence[float]) -> np.ndarray:
        """Euclidean norm of the error of each prism (leader first), shape (n - 2,)."""
        e = self._vector(r_tilde, "r_tilde")
        return np.array([np.linalg.norm(e[sl]) for sl in self.prism_slices])
