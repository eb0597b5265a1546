"""Joint position limits kept by eq. 13 by construction: saturation in the null space.

Every position-limited coordinate moved 1:1 by one input (the arm joints, the car-like
steering angle) gets velocity bounds from its position limits and a time constant ``tau`` [s]:

    (lower - q) / tau  <=  v  <=  (upper - q) / tau

(when q is already outside, the bound that brings it back is capped at the velocity limit). A
command inside every bound lets a joint at most reach its limit within ``tau``, and approach it
no faster than exponentially with that time constant; with ``tau`` at least the control period,
no command takes a joint past its limit in one step.

When eq. 13's command ``v_c`` keeps every bound it is returned unchanged (bitwise). Otherwise,
as in the saturation in the null space of Flacco, De Luca & Khatib (ICRA 2012), the joint that
exceeds its bound most (relative to its velocity limit) is fixed at that bound and eq. 13 is
solved again over the inputs left free (F fixed at ``b_F``, R free):

    v_F = b_F,
    v_R = s_R + W_R^-1 J_R^T (J_R W_R^-1 J_R^T + lambda_R^2 I)^-1 (p - J_F b_F - J_R s_R)

with p and s the two vectors of eq. 13; that is eq. 13 with ``W^-1`` zero and the secondary
term ``b`` on the fixed inputs, so the platform and the other joints take over the task and the
secondary objectives act in what is left of the null space. This repeats until no free joint
exceeds its bound (at most once per limited joint), so every position-limited joint ends inside
its bounds. ``lambda_R^2`` follows eq. 12's damping rule on the manipulability of ``J_R``
(eq. 15; never above that of ``J``): when the free inputs cannot do the task, the command is the
damped least-squares compromise, and the task, not the limit, gives way.
"""

from __future__ import annotations

import math

import numpy as np

from mobman.control.kinematic.base import (
    damping_lambda2,
    primary_velocity_impl,
    secondary_velocity_impl,
)
from mobman.jit import jit
from mobman.robots.model import MobileManipulator

__all__ = ["DEFAULT_TIME_S", "limited_coordinates", "within_position_limits"]

#: the default time constant tau [s] of the velocity bounds (several servo time constants, so
#: that a joint braking toward its limit is not carried past it by the servo's lag)
DEFAULT_TIME_S = 0.5


def limited_coordinates(robot: MobileManipulator) -> tuple[np.ndarray, np.ndarray]:
    """The position-limited coordinates moved 1:1 by one input (arm joints, car-like
    steering angle) of ``robot``.

    Returns:
        ``(indices, bounds)``: (2, k) int64 rows ``[q index, v index]`` and (3, k) float64 rows
        ``[lower, upper, velocity limit]`` [rad or m, rad/s or m/s].

    """
    pairs = [(robot.nq_p + j, robot.nv_p + j) for j in range(robot.n_arm)]
    if robot.platform.kind == "carlike":
        pairs.append((3, 1))
    pairs = [(iq, iv) for iq, iv in pairs if robot.position_limited[iq]]
    indices = np.array([[p[0] for p in pairs], [p[1] for p in pairs]],
                       dtype=np.int64).reshape(2, len(pairs))
    bounds = np.array([robot.lower[indices[0]], robot.upper[indices[0]],
                       robot.velocity_limit[indices[1]]], dtype=np.float64).reshape(3, len(pairs))
    return indices, bounds


@jit
def within_position_limits(J, h, w, h_d, h_d_dot, Lam, G, q, lim, bounds, tau, v_c) -> int:
    """Keep eq. 13's command ``v_c`` (nv,) inside the joints' position-derived velocity bounds
    (module doc), in place; returns how many joints were fixed at their bounds (0: ``v_c``
    untouched).

    ``J, h, w, h_d, h_d_dot, Lam, G`` as eq. 13's kernel took them
    (:func:`mobman.control.kinematic.pinv._eq13_packed`), ``q`` (nq,) the measured
    configuration, ``lim`` and ``bounds`` from :func:`limited_coordinates`, ``tau`` [s] > 0.
    """
    k = lim.shape[1]
    for i in range(k):
        x = v_c[lim[1, i]]
        lo, hi = _bounds(q[lim[0, i]], bounds[0, i], bounds[1, i], bounds[2, i], tau)
        if x > hi or x < lo:
            return _saturate_in_null_space(J, h, w, h_d, h_d_dot, Lam, G, q, lim, bounds, tau,
                                           v_c)
    return 0


@jit
def _bounds(q, lower, upper, vmax, tau):
    """The velocity bounds of one coordinate at q: ``(lower - q) / tau, (upper - q) / tau``,
    the one that brings an outside q back capped at the velocity limit ``vmax``.
    """
    lo = (lower - q) / tau
    hi = (upper - q) / tau
    if hi < -vmax:
        hi = -vmax
    if lo > vmax:
        lo = vmax
    return lo, hi


@jit
def _saturate_in_null_space(J, h, w, h_d, h_d_dot, Lam, G, q, lim, bounds, tau, v_c) -> int:
    """The active path of :func:`within_position_limits`: fix the worst joint, re-solve eq. 13
    over the free inputs, until no free joint exceeds its bound.
    """
    nv = J.shape[1]
    k = lim.shape[1]
    Winv = G[4, :nv]
    p = np.empty(3)
    primary_velocity_impl(h, h_d, h_d_dot, G[0, :3], G[1, :3], p)
    s = np.empty(nv)  # eq. 13's secondary term, then the bounds of the fixed inputs
    secondary_velocity_impl(Lam, G[2, :nv], G[3, :nv], s)
    free = np.ones(nv, dtype=np.bool_)
    lo = np.empty(k)
    hi = np.empty(k)
    for i in range(k):
        lo[i], hi[i] = _bounds(q[lim[0, i]], bounds[0, i], bounds[1, i], bounds[2, i], tau)
    fixed = 0
    A = np.empty((3, 3))
    B = np.empty((3, 3))
    r = np.empty(3)
    for _ in range(k):
        worst, excess, bound = -1, 0.0, 0.0
        for i in range(k):
            a = lim[1, i]
            if not free[a]:
                continue
            x = v_c[a]
            scale = bounds[2, i] if bounds[2, i] > 0.0 else 1.0
            if x > hi[i] and (x - hi[i]) / scale > excess:
                worst, excess, bound = i, (x - hi[i]) / scale, hi[i]
            elif x < lo[i] and (lo[i] - x) / scale > excess:
                worst, excess, bound = i, (lo[i] - x) / scale, lo[i]
        if worst < 0:
            break
        a = lim[1, worst]
        s[a] = bound
        free[a] = False
        fixed += 1
        # eq. 13 over the free inputs R: v = s + W_R^-1 J^T y,
        # (J_R W_R^-1 J_R^T + lambda_R^2 I) y = p - J s
        for i in range(3):
            for m in range(i, 3):
                acc = 0.0
                acc_u = 0.0  # J_R J_R^T: the manipulability of the free inputs (eq. 15)
                for b in range(nv):
                    if free[b]:
                        acc += J[i, b] * Winv[b] * J[m, b]
                        acc_u += J[i, b] * J[m, b]
                A[i, m] = A[m, i] = acc
                B[i, m] = B[m, i] = acc_u
            js = 0.0
            for b in range(nv):
                js += J[i, b] * s[b]
            r[i] = p[i] - js
        # never less damping than the full law had (w_R <= w, up to round-off)
        lam2 = damping_lambda2(min(w, math.sqrt(max(_det3(B), 0.0))), G[5, 0], G[5, 1])
        for i in range(3):
            A[i, i] += lam2
        y = _solve3_sym(A, r)
        for b in range(nv):
            v_c[b] = s[b]
            if free[b]:
                v_c[b] += Winv[b] * (J[0, b] * y[0] + J[1, b] * y[1] + J[2, b] * y[2])
    return fixed


@jit
def _det3(A) -> float:
    """Determinant of a 3x3 matrix."""
    return (A[0, 0] * (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1])
            - A[0, 1] * (A[1, 0] * A[2, 2] - A[1, 2] * A[2, 0])
            + A[0, 2] * (A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]))


@jit
def _solve3_sym(A, r):
    """``A^-1 r`` for a symmetric positive definite 3x3 A (its adjugate over its
    determinant).
    """
    c00 = A[1, 1] * A[2, 2] - A[1, 2] * A[1, 2]
    c01 = A[0, 2] * A[1, 2] - A[0, 1] * A[2, 2]
    c02 = A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]
    c11 = A[0, 0] * A[2, 2] - A[0, 2] * A[0, 2]
    c12 = A[0, 1] * A[0, 2] - A[0, 0] * A[1, 2]
    c22 = A[0, 0] * A[1, 1] - A[0, 1] * A[0, 1]
    det = A[0, 0] * c00 + A[0, 1] * c01 + A[0, 2] * c02
    y = np.empty(3)
    y[0] = (c00 * r[0] + c01 * r[1] + c02 * r[2]) / det
    y[1] = (c01 * r[0] + c11 * r[1] + c12 * r[2]) / det
    y[2] = (c02 * r[0] + c12 * r[1] + c22 * r[2]) / det
    return y
