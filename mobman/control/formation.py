"""Virtual structure (prism) of a team of n >= 3 robots and its controller (paper §4-§6.1).

Conventions (paper §4, §5; README reading notes §1, §2)
--------------------------------------------------------------
Robots are labelled R1..Rn; ``h_k = (x_k, y_k, z_k)`` is the end-effector position of R_k in
the world frame [m], and ``x = [h1, h2, ..., hn]`` (3n entries). The structure variables are

``r = [x, y, psi, p, q, beta, z1, z2, z3, q2, beta2, z4, q3, beta3, z5, ...]`` (3n entries).

Leader prism (R1, R2, R3), first 9 entries:

- ``x, y``: centroid of the planar projections of h1, h2, h3 [m].
- ``psi``: orientation [rad], measured from the world +Y axis toward +X:
  ``psi = atan2(x1 - x, y1 - y)``, in (-pi, pi]. With ``psi = pi/2`` h1 lies ahead of the
  centroid along +X.
- ``p = |h1 - h2|``, ``q = |h1 - h3|``: planar distances [m].
- ``beta``: angle at h1 between (h2 - h1) and (h3 - h1), in (0, pi) [rad] (law of cosines).
- ``z1, z2, z3``: heights of h1, h2, h3 [m].

Chained prisms (paper §5, README reading note §2): robot R_k, k >= 4, forms prism
``j = k - 2`` with apex R_{k-2} and base robot R_{k-1} (the shared edge of the previous prism)
and adds

- ``q{j} = |h_k - h_{k-2}|`` (planar) [m],
- ``beta{j}``: angle at the apex R_{k-2} between (h_{k-1} - h_{k-2}) and (h_k - h_{k-2}),
  in (0, pi) [rad],
- ``z{k}``: height of h_k [m].

Handedness: every prism (apex A, base robot B, new robot C) = (R1, R2, R3) for the leader and
(R_{k-2}, R_{k-1}, R_k) for prism j has a handedness ``s = sign(cross(B - A, C - A)_z)``:

- ``s = +1`` ("R1R2R3"): C is to the left of the line A -> B (A, B, C counter-clockwise seen
  from +Z);
- ``s = -1`` ("R1R3R2"): the mirror image.

Forward kinematics cannot tell the two apart, so the handedness is fixed per prism when the
:class:`Formation` is built and used by the inverse map. A flat strip of non-overlapping
triangles alternates: ``(+1, -1, +1, ...)`` (see :func:`strip_handedness`).

Inverse map (README reading note §1), with ``e(a) = (sin a, cos a)`` a unit vector at angle
``a`` from +Y toward +X:

    hF    = sqrt(p^2 + q^2 + 2 p q cos(beta)) / 2      (median from h1)
    alpha = atan2(q sin(beta), p + q cos(beta))          (angle median / side h1-h2)
    h1    = (x, y) + (2/3) hF e(psi)
    h2    = h1 - p e(psi + s alpha)
    h3    = h1 - q e(psi + s (alpha - beta))
    h_k   = h_{k-2} + q_j Rot(s_j beta_j) (h_{k-1} - h_{k-2}) / |h_{k-1} - h_{k-2}|

where Rot is the counter-clockwise planar rotation. For ``s = +1`` these are exactly the
paper's R1R2R3 formulas, for ``s = -1`` its (corrected) R1R3R2 formulas.

``J_F = dr/dx`` (eq. 4) and ``J_F^-1 = dx/dr`` (eq. 5) are analytic. Both are block lower
triangular in the robot order: robot R_k only depends on the prisms 1..k-2, so
``x_dot = J_F^-1 r_dot`` is evaluated by forward substitution in O(n)
(:meth:`Formation.inverse_velocity`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from mobman._annotations import resolved_fields
from mobman.errors import FormationError
from mobman.jit import jit

_TWO_THIRDS = 2.0 / 3.0
_JACOBIAN_POINTS = ("actual", "desired")


def structure_variable_names(n_robots: int) -> list[str]:
    """Names of the 3n structure variables of an n-robot formation.

    Args:
        n_robots: number of robots, n >= 3.

    Returns:
        ``['x', 'y', 'psi', 'p', 'q', 'beta', 'z1', 'z2', 'z3', 'q2', 'beta2', 'z4', ...]``.

    """
    names = ["x", "y", "psi", "p", "q", "beta", "z1", "z2", "z3"]
    for k in range(4, n_robots + 1):
        names += [f"q{k - 2}", f"beta{k - 2}", f"z{k}"]
    return names


def strip_handedness(n_robots: int, leader: int = 1) -> tuple[int, ...]:
    """Handedness of a flat strip of non-overlapping prisms (each new robot across the edge).

    Args:
        n_robots: number of robots, n >= 3.
        leader: handedness of the leader prism, +1 or -1.

    Returns:
        ``(leader, -leader, leader, ...)`` with n - 2 entries.

    """
    return tuple(leader if j % 2 == 0 else -leader for j in range(n_robots - 2))


def wrap_angle(angle: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles [rad] to (-pi, pi]; angles already in that range are returned unchanged."""
    w = np.remainder(angle - np.pi, -2.0 * np.pi) + np.pi
    # the sum rounds to -pi for an angle within an ulp above an odd multiple of pi
    return np.where(w <= -np.pi, np.pi, w) if np.ndim(w) else (np.pi if w <= -np.pi else w)


@resolved_fields
class FormationCommand(NamedTuple):
    """Output of :meth:`FormationController.compute` (eq. 7).

    Attributes:
        r: actual structure variables f(x), shape (3n,).
        r_tilde: formation error r_d - r, angles wrapped to (-pi, pi], shape (3n,).
        r_dot_ref: reference rate r_d_dot + K1 tanh(K2 r_tilde), shape (3n,).
        x_d: desired end-effector positions f^-1(r_d) [m], shape (3n,).
        x_d_dot: desired end-effector velocities J_F^-1 r_dot_ref [m/s], shape (3n,).

    """

    r: np.ndarray
    r_tilde: np.ndarray
    r_dot_ref: np.ndarray
    x_d: np.ndarray
    x_d_dot: np.ndarray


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
        r = np.empty(self.n_vars)
        signs = np.empty(self.n_robots - 2, dtype=np.int64)
        _forward_kernel(P, r, signs)
        if _shape_violation(r, self._length_arr, self._beta_arr, self.min_length,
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
    def _inverse(self, r: np.ndarray, signs: Sequence[int]) -> np.ndarray:
        """Positions f^-1(r), (n, 3), for a validated r."""
        pts = np.empty((self.n_robots, 3))
        _inverse_kernel(r, np.asarray(signs, dtype=np.int64), pts)
        return pts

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
        return self._inverse(r, self.handedness).reshape(-1)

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
        n = self.n_robots
        J = np.zeros((self.n_vars, self.n_vars))
        third = 1.0 / 3.0
        J[0, [0, 3, 6]] = third
        J[1, [1, 4, 7]] = third
        a, b = P[0, 0] - r[0], P[0, 1] - r[1]
        n2 = a * a + b * b
        ga, gb = b / n2, -a / n2
        J[2, [0, 3, 6]] = [_TWO_THIRDS * ga, -third * ga, -third * ga]
        J[2, [1, 4, 7]] = [_TWO_THIRDS * gb, -third * gb, -third * gb]
        p, q = r[3], r[4]
        d2 = P[1, :2] - P[0, :2]
        d3 = P[2, :2] - P[0, :2]
        J[3, 3:5] = d2 / p
        J[3, 0:2] = -d2 / p
        J[4, 6:8] = d3 / q
        J[4, 0:2] = -d3 / q
        s = signs[0]
        g2 = -s * np.array([-d2[1], d2[0]]) / (p * p)
        g3 = s * np.array([-d3[1], d3[0]]) / (q * q)
        J[5, 3:5] = g2
        J[5, 6:8] = g3
        J[5, 0:2] = -(g2 + g3)
        J[6, 2] = J[7, 5] = J[8, 8] = 1.0
        for i in range(3, n):
            o, ia, ib = 3 * i, 3 * (i - 2), 3 * (i - 1)
            A = P[i - 2, :2]
            bv = P[i - 1, :2] - A
            d = P[i, :2] - A
            qj = r[o]
            L2 = bv @ bv
            sj = signs[i - 2]
            J[o, o : o + 2] = d / qj
            J[o, ia : ia + 2] = -d / qj
            gd = sj * np.array([-d[1], d[0]]) / (qj * qj)
            gbv = -sj * np.array([-bv[1], bv[0]]) / L2
            J[o + 1, o : o + 2] = gd
            J[o + 1, ib : ib + 2] = gbv
            J[o + 1, ia : ia + 2] = -(gd + gbv)
            J[o + 2, o + 2] = 1.0
        return J

    def _inverse_velocity(
        self,
        r: np.ndarray,
        r_dot: np.ndarray,
        pts: np.ndarray,
        signs: Sequence[int],
    ) -> np.ndarray:
        """x_dot = J_F^-1(r) r_dot by forward substitution; pts = f^-1(r) for these signs."""
        out = np.empty(self.n_vars)
        _inverse_velocity_kernel(r, r_dot, pts, np.asarray(signs, dtype=np.int64), out)
        return out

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
        pts = self._inverse(r, self.handedness)
        return self._inverse_velocity(r, r_dot, pts, self.handedness)

    def inverse_jacobian(self, r: np.ndarray | Sequence[float]) -> np.ndarray:
        """Inverse formation Jacobian J_F^-1(r) = dx/dr (eq. 5), analytic.

        Args:
            r: structure variables, shape (3n,).

        Returns:
            J_F^-1, shape (3n, 3n), block lower triangular in robot order.

        """
        r = self._vector(r, "r")
        self.validate(r)
        signs = self.handedness
        pts = self._inverse(r, signs)
        n = self.n_robots
        Jinv = np.zeros((self.n_vars, self.n_vars))
        # Leader block: columns are the analytic directional derivatives along e_k.
        r3 = r.copy()
        r3_dot = np.zeros(self.n_vars)
        for k in range(9):
            r3_dot[k] = 1.0
            Jinv[:9, k] = self._inverse_velocity(r3, r3_dot, pts, signs)[:9]
            r3_dot[k] = 0.0
        for i in range(3, n):
            o, ia, ib = 3 * i, 3 * (i - 2), 3 * (i - 1)
            A = np.asarray(pts[i - 2][:2])
            u = np.asarray(pts[i - 1][:2]) - A
            qj = r[o]
            w = (np.asarray(pts[i][:2]) - A) / qj
            Jw = np.array([-w[1], w[0]])
            uperp = np.array([-u[1], u[0]]) / (u @ u)
            omega_row = uperp @ (Jinv[ib : ib + 2] - Jinv[ia : ia + 2])
            Jinv[o : o + 2] = Jinv[ia : ia + 2] + qj * np.outer(Jw, omega_row)
            Jinv[o : o + 2, o] += w
            Jinv[o : o + 2, o + 1] += qj * signs[i - 2] * Jw
            Jinv[o + 2, o + 2] = 1.0
        return Jinv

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


def _gain(name: str, value: float | Sequence[float] | np.ndarray, size: int) -> np.ndarray:
    g = np.asarray(value, dtype=float)
    if g.ndim == 0:
        g = np.full(size, float(g))
    if g.shape != (size,):
        raise FormationError(f"{name} must be a scalar or have shape ({size},), got {g.shape}")
    if not np.all(np.isfinite(g)) or np.any(g <= 0.0):
        raise FormationError(f"{name} must be finite and positive, got {g.tolist()}")
    return g


class FormationController:
    """Formation controller, eq. 7: ``x_d_dot = J_F^-1 (r_d_dot + K1 tanh(K2 r_tilde))``.

    With perfect velocity tracking it gives ``V_dot = -r_tilde^T K1 tanh(K2 r_tilde) < 0``
    (eq. 8) for ``V = |r_tilde|^2 / 2``.

    Args:
        formation: the formation.
        k1: K1 diagonal (saturation level [units of r / s]), scalar or shape (3n,), positive.
        k2: K2 diagonal (slope [1 / units of r]), scalar or shape (3n,), positive.
        jacobian_at: "actual" evaluates J_F^-1 at the actual r = f(x) (eq. 5, with the
            actual handedness, i.e. exactly J_F(x)^-1); "desired" at r_d (this formation's
            handedness).
        check_handedness: raise if the actual robots form the mirror image of a prism
            (f^-1 would then place the desired positions on the other side).

    """

    def __init__(
        self,
        formation: Formation,
        k1: float | Sequence[float] | np.ndarray,
        k2: float | Sequence[float] | np.ndarray,
        jacobian_at: str = "actual",
        *,
        check_handedness: bool = True,
    ) -> None:
        if not isinstance(formation, Formation):
            raise FormationError(f"formation must be a Formation, got {type(formation)!r}")
        if jacobian_at not in _JACOBIAN_POINTS:
            raise FormationError(
                f"jacobian_at must be one of {list(_JACOBIAN_POINTS)}, got {jacobian_at!r}"
            )
        self.formation = formation
        self.k1 = _gain("k1", k1, formation.n_vars)
        self.k2 = _gain("k2", k2, formation.n_vars)
        self.jacobian_at = jacobian_at
        self.check_handedness = check_handedness

    def compute(
        self,
        r_d: np.ndarray | Sequence[float],
        r_d_dot: np.ndarray | Sequence[float],
        x: np.ndarray | Sequence[float],
    ) -> FormationCommand:
        """One step of the formation controller (eq. 7).

        Args:
            r_d: desired structure variables, shape (3n,).
            r_d_dot: their time derivatives, shape (3n,).
            x: actual end-effector positions [m], shape (3n,) or (n, 3).

        Returns:
            The command; ``x_d_dot`` is the velocity reference of every end-effector.

        Raises:
            FormationError: degenerate actual or desired formation, mirrored handedness.

        """
        F = self.formation
        r_d = F._vector(r_d, "r_d")
        r_d_dot = F._vector(r_d_dot, "r_d_dot")
        P = np.asarray(x, dtype=float)
        if P.shape not in ((F.n_vars,), (F.n_robots, 3)):
            F._positions(x)  # raises, naming the shape
        P = np.ascontiguousarray(P).reshape(F.n_robots, 3)
        nv = F.n_vars
        r, e, r_dot_ref, x_d, x_d_dot = (np.empty(nv) for _ in range(5))
        signs = np.empty(F.n_robots - 2, dtype=np.int64)
        code = _control_kernel(
            P, r_d, r_d_dot, self.k1, self.k2, F.angle_mask,
            F._hand_arr, self.jacobian_at == "actual", self.check_handedness, F._length_arr,
            F._beta_arr, F.min_length, F.angle_margin, r, signs, e, r_dot_ref,
            x_d.reshape(F.n_robots, 3), x_d_dot,
        )
        if code != _OK:
            self._raise(code, r_d, P, signs)
        return FormationCommand(r, e, r_dot_ref, x_d, x_d_dot)

    def _raise(self, code: int, r_d: np.ndarray, P: np.ndarray, signs: np.ndarray) -> None:
        """Raise the error that :func:`_control_kernel` reported, with its message."""
        F = self.formation
        if code == _BAD_RATE:
            raise FormationError("r_d_dot contains non-finite values")
        if code == _MIRRORED:
            j = next(k for k, (a, b) in enumerate(zip(signs, F.handedness, strict=True))
                     if a != b)
            raise FormationError(
                f"prism {j + 1} of the actual formation has handedness {int(signs[j]):+d}, the "
                f"formation expects {F.handedness[j]:+d} (robots in the mirror arrangement)"
            )
        F._forward(F._positions(P))  # non-finite or degenerate actual formation
        F.validate(r_d)  # degenerate desired formation
        raise FormationError(f"formation controller: unexpected kernel status {code}")


# ---------------------------------------------------------------------------- kernels
#: statuses of :func:`_control_kernel`
_OK, _BAD_RATE, _BAD_ACTUAL, _MIRRORED, _BAD_DESIRED = 0, 1, 2, 3, 4


@jit
def _wrap(a: float) -> float:
    """:func:`wrap_angle` of one angle."""
    w = np.remainder(a - np.pi, -2.0 * np.pi) + np.pi
    return np.pi if w <= -np.pi else w


@jit
def _shape_violation(r, length_idx, beta_idx, lmin, margin) -> int:
    """Index of the first distance not above lmin or angle outside (margin, pi - margin), or
    -1 (:meth:`Formation._check_shape`); also -1 only when every entry is finite.
    """
    for i in range(r.shape[0]):
        if not math.isfinite(r[i]):
            return i
    for i in length_idx:
        if not r[i] > lmin:
            return i
    for i in beta_idx:
        if not margin < r[i] < math.pi - margin:
            return i
    return -1


@jit
def _forward_kernel(P, r, signs) -> None:
    """Structure variables r = f(x) (paper §4; chained prisms: README reading note §2).

    Also the prisms' handedness into ``signs``.
    """
    n = P.shape[0]
    x1, y1, z1 = P[0, 0], P[0, 1], P[0, 2]
    x2, y2, z2 = P[1, 0], P[1, 1], P[1, 2]
    x3, y3, z3 = P[2, 0], P[2, 1], P[2, 2]
    xF = (x1 + x2 + x3) / 3.0
    yF = (y1 + y2 + y3) / 3.0
    d2x, d2y = x2 - x1, y2 - y1
    d3x, d3y = x3 - x1, y3 - y1
    cross = d2x * d3y - d2y * d3x
    r[0] = xF
    r[1] = yF
    r[2] = math.atan2(x1 - xF, y1 - yF)
    r[3] = math.hypot(d2x, d2y)
    r[4] = math.hypot(d3x, d3y)
    r[5] = math.atan2(abs(cross), d2x * d3x + d2y * d3y)
    r[6] = z1
    r[7] = z2
    r[8] = z3
    signs[0] = 1 if cross >= 0.0 else -1
    for k in range(3, n):  # prism k - 2: apex R_{k-2}, base R_{k-1}, new robot R_k
        ax, ay = P[k - 2, 0], P[k - 2, 1]
        bx, by = P[k - 1, 0] - ax, P[k - 1, 1] - ay
        dx, dy = P[k, 0] - ax, P[k, 1] - ay
        cr = bx * dy - by * dx
        r[3 * k] = math.hypot(dx, dy)
        r[3 * k + 1] = math.atan2(abs(cr), bx * dx + by * dy)
        r[3 * k + 2] = P[k, 2]
        signs[k - 2] = 1 if cr >= 0.0 else -1


@jit
def _inverse_kernel(r, signs, pts) -> None:
    """Positions f^-1(r) (README reading notes §1, §2) into pts, (n, 3), for a handedness."""
    n = pts.shape[0]
    xF, yF, psi, p, q, beta = r[0], r[1], r[2], r[3], r[4], r[5]
    s = signs[0]
    cb, sb = math.cos(beta), math.sin(beta)
    m = math.sqrt(p * p + q * q + 2.0 * p * q * cb)
    alpha = math.atan2(q * sb, p + q * cb)
    c = _TWO_THIRDS * 0.5 * m
    x1 = xF + c * math.sin(psi)
    y1 = yF + c * math.cos(psi)
    th2 = psi + s * alpha
    th3 = psi + s * (alpha - beta)
    pts[0, 0], pts[0, 1], pts[0, 2] = x1, y1, r[6]
    pts[1, 0], pts[1, 1], pts[1, 2] = x1 - p * math.sin(th2), y1 - p * math.cos(th2), r[7]
    pts[2, 0], pts[2, 1], pts[2, 2] = x1 - q * math.sin(th3), y1 - q * math.cos(th3), r[8]
    for i in range(3, n):
        qj, bj, zk = r[3 * i], r[3 * i + 1], r[3 * i + 2]
        ax, ay = pts[i - 2, 0], pts[i - 2, 1]
        ux, uy = pts[i - 1, 0] - ax, pts[i - 1, 1] - ay
        f = qj / math.hypot(ux, uy)
        th = signs[i - 2] * bj
        ct, st = math.cos(th), math.sin(th)
        pts[i, 0] = ax + f * (ct * ux - st * uy)
        pts[i, 1] = ay + f * (st * ux + ct * uy)
        pts[i, 2] = zk


@jit
def _inverse_velocity_kernel(r, r_dot, pts, signs, out) -> None:
    """x_dot = J_F^-1(r) r_dot (eq. 5) by forward substitution, O(n); pts = f^-1(r)."""
    n = pts.shape[0]
    psi, p, q, beta = r[2], r[3], r[4], r[5]
    vx, vy, wpsi, dp, dq, dbeta = r_dot[0], r_dot[1], r_dot[2], r_dot[3], r_dot[4], r_dot[5]
    s = signs[0]
    cb, sb = math.cos(beta), math.sin(beta)
    m2 = p * p + q * q + 2.0 * p * q * cb
    hF = 0.5 * math.sqrt(m2)
    alpha = math.atan2(q * sb, p + q * cb)
    dhF = ((p + q * cb) * dp + (q + p * cb) * dq - p * q * sb * dbeta) / (4.0 * hF)
    dalpha = (-q * sb * dp + p * sb * dq + q * (p * cb + q) * dbeta) / m2
    sp, cp = math.sin(psi), math.cos(psi)
    v1x = vx + _TWO_THIRDS * (dhF * sp + hF * cp * wpsi)
    v1y = vy + _TWO_THIRDS * (dhF * cp - hF * sp * wpsi)
    th2 = psi + s * alpha
    w2 = wpsi + s * dalpha
    s2, c2 = math.sin(th2), math.cos(th2)
    th3 = psi + s * (alpha - beta)
    w3 = wpsi + s * (dalpha - dbeta)
    s3, c3 = math.sin(th3), math.cos(th3)
    out[0], out[1], out[2] = v1x, v1y, r_dot[6]
    out[3], out[4], out[5] = v1x - dp * s2 - p * w2 * c2, v1y - dp * c2 + p * w2 * s2, r_dot[7]
    out[6], out[7], out[8] = v1x - dq * s3 - q * w3 * c3, v1y - dq * c3 + q * w3 * s3, r_dot[8]
    for i in range(3, n):
        k = 3 * i
        qj, dqj, dbj = r[k], r_dot[k], r_dot[k + 1]
        ax, ay = pts[i - 2, 0], pts[i - 2, 1]
        ux, uy = pts[i - 1, 0] - ax, pts[i - 1, 1] - ay
        L2 = ux * ux + uy * uy
        wx, wy = (pts[i, 0] - ax) / qj, (pts[i, 1] - ay) / qj
        a0, a1 = 3 * (i - 2), 3 * (i - 1)
        dax, day = out[a0], out[a0 + 1]
        dbx, dby = out[a1] - dax, out[a1 + 1] - day
        # rate of the base line (B - A) [rad/s] plus the prism's own angle rate
        omega = (ux * dby - uy * dbx) / L2 + signs[i - 2] * dbj
        out[k] = dax + dqj * wx - qj * omega * wy
        out[k + 1] = day + dqj * wy + qj * omega * wx
        out[k + 2] = r_dot[k + 2]


@jit
def _control_kernel(P, r_d, r_d_dot, k1, k2, angle_mask, hand, jac_actual, check_hand,
                    length_idx, beta_idx, lmin, margin, r, signs, e, r_dot_ref, pts_d,
                    x_d_dot) -> int:
    """Eq. 7 into the outputs: ``r = f(x)``, ``r~ = r_d - r`` (angles wrapped),
    ``r_dot_ref = r_d_dot + K1 tanh(K2 r~)``, ``x_d = f^-1(r_d)``, ``x_d_dot = J_F^-1 r_dot_ref``.
    Returns a status (``_OK`` or the first failed check, in the order of the Python API).
    """
    for i in range(r_d_dot.shape[0]):
        if not math.isfinite(r_d_dot[i]):
            return _BAD_RATE
    for i in range(P.shape[0]):
        for c in range(3):
            if not math.isfinite(P[i, c]):
                return _BAD_ACTUAL
    _forward_kernel(P, r, signs)
    if _shape_violation(r, length_idx, beta_idx, lmin, margin) >= 0:
        return _BAD_ACTUAL
    if check_hand:
        for j in range(hand.shape[0]):
            if signs[j] != hand[j]:
                return _MIRRORED
    if _shape_violation(r_d, length_idx, beta_idx, lmin, margin) >= 0:
        return _BAD_DESIRED
    for i in range(r.shape[0]):
        ei = r_d[i] - r[i]
        e[i] = _wrap(ei) if angle_mask[i] else ei
        r_dot_ref[i] = r_d_dot[i] + k1[i] * math.tanh(k2[i] * e[i])
    _inverse_kernel(r_d, hand, pts_d)
    if jac_actual:  # J_F^-1 at the measured positions (their own handedness)
        _inverse_velocity_kernel(r, r_dot_ref, P, signs, x_d_dot)
    else:
        _inverse_velocity_kernel(r_d, r_dot_ref, pts_d, hand, x_d_dot)
    return _OK
