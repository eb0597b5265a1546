"""The formation controller (paper §6.1, eq. 7): end-effector references from the prism error.

``x_d_dot = J_F^-1 (r_d_dot + K1 tanh(K2 r_tilde))`` with ``r_tilde = r_d - r``, ``r = f(x)``
and ``x_d = f^-1(r_d)``; the maps are those of :mod:`mobman.control.formation.kinematics`,
evaluated for a :class:`mobman.control.formation.virtual_structure.Formation` in one compiled
kernel.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from mobman._annotations import resolved_fields
from mobman.checks import F64
from mobman.control.formation.kinematics import (
    end_effector_positions_impl,
    end_effector_velocities_impl,
    later_point_impl,
    shape_violation,
    structure_variables_impl,
    wrap_angle_impl,
)
from mobman.control.formation.virtual_structure import Formation
from mobman.errors import FormationError
from mobman.jit import jit

__all__ = ["FormationCommand", "FormationController", "later_prism_references"]

_JACOBIAN_POINTS = ("actual", "desired")
#: a named tuple from a tuple of its fields, without the constructor's Python frame
_named = tuple.__new__

#: statuses of :func:`compute_impl`
_OK, _BAD_RATE, _BAD_ACTUAL, _MIRRORED, _BAD_DESIRED = 0, 1, 2, 3, 4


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
        nv = F.n_vars
        nd, shape = np.ndarray, (nv,)
        if not (type(r_d) is nd and r_d.dtype is F64 and r_d.shape == shape):
            r_d = F._vector(r_d, "r_d")
        if not (type(r_d_dot) is nd and r_d_dot.dtype is F64 and r_d_dot.shape == shape):
            r_d_dot = F._vector(r_d_dot, "r_d_dot")
        if type(x) is nd and x.dtype is F64 and x.shape == shape and x.flags.c_contiguous:
            P = x.reshape(F.n_robots, 3)
        else:
            P = np.asarray(x, dtype=float)
            if P.shape not in ((F.n_vars,), (F.n_robots, 3)):
                F._positions(x)  # raises, naming the shape
            P = np.ascontiguousarray(P).reshape(F.n_robots, 3)
        out = np.empty((5, nv))  # r, r_tilde, r_dot_ref, x_d, x_d_dot
        signs = np.empty(F.n_robots - 2, dtype=np.int64)
        code = compute_impl(P, r_d, r_d_dot, self.k1, self.k2, F._kernel_ints,
                            self.jacobian_at == "actual", self.check_handedness, F.min_length,
                            F.angle_margin, signs, out)
        if code != _OK:
            self._raise(code, r_d, P, signs)
        return _named(FormationCommand, (out[0], out[1], out[2], out[3], out[4]))

    def _raise(self, code: int, r_d: np.ndarray, P: np.ndarray, signs: np.ndarray) -> None:
        """Raise the error that :func:`compute_impl` reported, with its message."""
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


@jit
def compute_impl(P, r_d, r_d_dot, k1, k2, ints, jac_actual, check_hand, lmin, margin, signs,
                 out) -> int:
    """Kernel of :meth:`FormationController.compute` (eq. 7) into the rows of ``out`` (5, 3n):
    ``r = f(x)``, ``r~ = r_d - r`` (angles wrapped), ``r_dot_ref = r_d_dot + K1 tanh(K2 r~)``,
    ``x_d = f^-1(r_d)``, ``x_d_dot = J_F^-1 r_dot_ref``; ``ints``: the formation's angle mask,
    handedness, lengths' and betas' indices (``Formation._kernel_ints``).
    Returns a status (``_OK`` or the first failed check, in the order of the Python API).
    """
    nv = r_d.shape[0]
    n = P.shape[0]
    angle_mask = ints[:nv]
    hand = ints[nv : nv + n - 2]
    length_idx = ints[nv + n - 2 : nv + 2 * n - 3]
    beta_idx = ints[nv + 2 * n - 3 :]
    r, e, r_dot_ref, x_d_dot = out[0], out[1], out[2], out[4]
    pts_d = out[3].reshape(n, 3)
    for i in range(r_d_dot.shape[0]):
        if not math.isfinite(r_d_dot[i]):
            return _BAD_RATE
    for i in range(P.shape[0]):
        for c in range(3):
            if not math.isfinite(P[i, c]):
                return _BAD_ACTUAL
    structure_variables_impl(P, r, signs)
    if shape_violation(r, length_idx, beta_idx, lmin, margin) >= 0:
        return _BAD_ACTUAL
    if check_hand:
        for j in range(hand.shape[0]):
            if signs[j] != hand[j]:
                return _MIRRORED
    if shape_violation(r_d, length_idx, beta_idx, lmin, margin) >= 0:
        return _BAD_DESIRED
    for i in range(r.shape[0]):
        ei = r_d[i] - r[i]
        e[i] = wrap_angle_impl(ei) if angle_mask[i] else ei
        r_dot_ref[i] = r_d_dot[i] + k1[i] * math.tanh(k2[i] * e[i])
    end_effector_positions_impl(r_d, hand, pts_d)
    if jac_actual:  # J_F^-1 at the measured positions (their own handedness)
        end_effector_velocities_impl(r, r_dot_ref, P, signs, x_d_dot)
    else:
        end_effector_velocities_impl(r_d, r_dot_ref, pts_d, hand, x_d_dot)
    return _OK


def later_prism_references(controller: FormationController, upto: int, P: np.ndarray,
                           r_d: np.ndarray, r_d_dot: np.ndarray, x_d: np.ndarray,
                           x_d_dot: np.ndarray) -> None:
    """The later prisms' controllers (eq. 7 per prism, Remark 6) of robots 3 .. ``upto``
    (0-based), each from its own prism's structure variables and the references of its apex
    and base robots: a robot's controller, run on its own node.

    Robot k >= 3 closes prism k - 2 with apex R_{k-2} and base R_{k-1}: its desired position
    is f^-1 of the prism's desired ``q``, ``beta``, ``z`` on its apex's and base's desired
    positions, its velocity reference the prism's row of J_F^-1 (eq. 5) applied to
    ``r_d_dot + K1 tanh(K2 r~)`` of its prism's entries and to its apex's and base's velocity
    references. The same arithmetic as :meth:`FormationController.compute` (which the checks
    of degenerate or mirrored prisms stay with).

    Args:
        controller: the team's formation controller (gains, handedness, Jacobian point).
        upto: the last robot (0-based, >= 3) whose references to compute.
        P: actual end-effector positions [m], (n, 3); rows 1 .. ``upto`` are used.
        r_d: desired structure variables (3n,).
        r_d_dot: their rates (3n,).
        x_d: desired end-effector positions [m], (n, 3): rows 0-2 given (the first prism's,
            from the formation node), rows 3 .. ``upto`` written.
        x_d_dot: velocity references [m/s], (3n,): entries of robots 0-2 given, those of
            robots 3 .. ``upto`` written.

    """
    F = controller.formation
    _later_prisms_impl(upto, np.ascontiguousarray(P, dtype=float), r_d, r_d_dot, controller.k1,
                       controller.k2, F._hand_arr, controller.jacobian_at == "actual", x_d,
                       x_d_dot)


@jit
def _later_prisms_impl(upto, P, r_d, r_d_dot, k1, k2, hand, jac_actual, pts_d, x_d_dot):
    """Kernel of :func:`later_prism_references` (the per-robot loops of
    :func:`structure_variables_impl`, :func:`end_effector_positions_impl` and
    :func:`end_effector_velocities_impl`, in their order of operations).
    """
    for i in range(3, upto + 1):
        k = 3 * i
        # the prism's actual structure variables and handedness (r = f(x))
        ax, ay = P[i - 2, 0], P[i - 2, 1]
        bx, by = P[i - 1, 0] - ax, P[i - 1, 1] - ay
        dx, dy = P[i, 0] - ax, P[i, 1] - ay
        cr = bx * dy - by * dx
        rq = math.hypot(dx, dy)
        rb = math.atan2(abs(cr), bx * dx + by * dy)
        sign = 1 if cr >= 0.0 else -1
        # the prism's rates: r_d_dot + K1 tanh(K2 r~)
        e0 = r_d[k] - rq
        e1 = wrap_angle_impl(r_d[k + 1] - rb)
        e2 = r_d[k + 2] - P[i, 2]
        d0 = r_d_dot[k] + k1[k] * math.tanh(k2[k] * e0)
        d1 = r_d_dot[k + 1] + k1[k + 1] * math.tanh(k2[k + 1] * e1)
        d2 = r_d_dot[k + 2] + k1[k + 2] * math.tanh(k2[k + 2] * e2)
        # the desired position f^-1(r_d) on the apex's and base's desired positions
        qj = r_d[k]
        later_point_impl(pts_d, i, qj, r_d[k + 1], r_d[k + 2], hand[i - 2])
        pax, pay = pts_d[i - 2, 0], pts_d[i - 2, 1]
        ux, uy = pts_d[i - 1, 0] - pax, pts_d[i - 1, 1] - pay
        # the velocity reference: J_F^-1's row of the prism (at the actual or desired points)
        if jac_actual:
            q_, s_ = rq, sign
            ax_, ay_ = ax, ay
            ux_, uy_ = bx, by
            wx, wy = (P[i, 0] - ax_) / q_, (P[i, 1] - ay_) / q_
        else:
            q_, s_ = qj, hand[i - 2]
            ax_, ay_ = pax, pay
            ux_, uy_ = ux, uy
            wx, wy = (pts_d[i, 0] - ax_) / q_, (pts_d[i, 1] - ay_) / q_
        L2 = ux_ * ux_ + uy_ * uy_
        a0, a1 = 3 * (i - 2), 3 * (i - 1)
        dax, day = x_d_dot[a0], x_d_dot[a0 + 1]
        dbx, dby = x_d_dot[a1] - dax, x_d_dot[a1 + 1] - day
        omega = (ux_ * dby - uy_ * dbx) / L2 + s_ * d1
        x_d_dot[k] = dax + d0 * wx - q_ * omega * wy
        x_d_dot[k + 1] = day + d0 * wy + q_ * omega * wx
        x_d_dot[k + 2] = d2
