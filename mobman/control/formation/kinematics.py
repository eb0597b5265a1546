"""Kinematics of the virtual structure (prism): r = f(x), x = f^-1(r) and J_F (paper §4-§5).

Conventions (paper §4, §5; reading notes §1, §2)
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

Chained prisms (paper §5, reading note §2): robot R_k, k >= 4, forms prism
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
:class:`mobman.control.formation.virtual_structure.Formation` is built and used by the inverse
map. A flat strip of non-overlapping triangles alternates: ``(+1, -1, +1, ...)`` (see
:func:`strip_handedness`).

Inverse map (reading note §1), with ``e(a) = (sin a, cos a)`` a unit vector at angle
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
(:func:`end_effector_velocities`).

The functions here take positions ``P`` of shape (n, 3) and check nothing; the checked API is
:class:`mobman.control.formation.virtual_structure.Formation`. Each compiled kernel
``<name>_impl`` comes with its NumPy-facing function ``<name>``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from mobman.jit import jit

__all__ = [
    "end_effector_positions",
    "end_effector_positions_impl",
    "end_effector_velocities",
    "end_effector_velocities_impl",
    "formation_jacobian",
    "inverse_formation_jacobian",
    "shape_violation",
    "strip_handedness",
    "structure_variable_names",
    "structure_variables",
    "structure_variables_impl",
    "wrap_angle",
    "wrap_angle_impl",
]

_TWO_THIRDS = 2.0 / 3.0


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


@jit
def wrap_angle_impl(a: float) -> float:
    """Kernel of :func:`wrap_angle`, for one angle (bit for bit the same)."""
    w = np.remainder(a - np.pi, -2.0 * np.pi) + np.pi
    return np.pi if w <= -np.pi else w


@jit
def shape_violation(r, length_idx, beta_idx, lmin, margin) -> int:
    """Index of the first non-finite entry of r, distance not above lmin or angle outside
    (margin, pi - margin); -1 if there is none (the check of
    :meth:`mobman.control.formation.virtual_structure.Formation.validate`).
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


# ---------------------------------------------------------------------------- forward
def structure_variables(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Structure variables r = f(x) (paper §4) and the actual handedness of every prism.

    Args:
        P: end-effector positions [m], shape (n, 3).

    Returns:
        r, shape (3n,), and the handedness (+1 / -1, int64), shape (n - 2,).

    """
    r = np.empty(3 * P.shape[0])
    signs = np.empty(P.shape[0] - 2, dtype=np.int64)
    structure_variables_impl(P, r, signs)
    return r, signs


@jit
def structure_variables_impl(P, r, signs) -> None:
    """Kernel of :func:`structure_variables`: r and the handedness into ``r``, ``signs``."""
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


# ---------------------------------------------------------------------------- inverse
def end_effector_positions(r: np.ndarray, signs: Sequence[int]) -> np.ndarray:
    """Positions x = f^-1(r) (reading notes §1, §2) for a handedness per prism.

    Args:
        r: structure variables, shape (3n,).
        signs: handedness of each prism, n - 2 entries.

    Returns:
        End-effector positions [m], shape (n, 3).

    """
    pts = np.empty((r.shape[0] // 3, 3))
    end_effector_positions_impl(r, np.asarray(signs, dtype=np.int64), pts)
    return pts


@jit
def end_effector_positions_impl(r, signs, pts) -> None:
    """Kernel of :func:`end_effector_positions`: the positions into ``pts``, (n, 3)."""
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
        later_point_impl(pts, i, r[3 * i], r[3 * i + 1], r[3 * i + 2], signs[i - 2])


@jit
def later_point_impl(pts, i, qj, bj, zk, sign) -> None:
    """Row i >= 3 of f^-1: robot i's position from its prism's ``q``, ``beta``, ``z`` and the
    positions of its apex (row i - 2) and base (row i - 1), for the prism's handedness
    ``sign`` (reading notes §2).
    """
    ax, ay = pts[i - 2, 0], pts[i - 2, 1]
    ux, uy = pts[i - 1, 0] - ax, pts[i - 1, 1] - ay
    f = qj / math.hypot(ux, uy)
    th = sign * bj
    ct, st = math.cos(th), math.sin(th)
    pts[i, 0] = ax + f * (ct * ux - st * uy)
    pts[i, 1] = ay + f * (st * ux + ct * uy)
    pts[i, 2] = zk


def end_effector_velocities(
    r: np.ndarray, r_dot: np.ndarray, pts: np.ndarray, signs: Sequence[int]
) -> np.ndarray:
    """End-effector velocities x_dot = J_F^-1(r) r_dot (eq. 5) by forward substitution, O(n).

    Args:
        r: structure variables, shape (3n,).
        r_dot: their rates, shape (3n,).
        pts: positions f^-1(r) for the same handedness [m], shape (n, 3).
        signs: handedness of each prism, n - 2 entries.

    Returns:
        x_dot [m/s], shape (3n,).

    """
    out = np.empty(r.shape[0])
    end_effector_velocities_impl(r, r_dot, pts, np.asarray(signs, dtype=np.int64), out)
    return out


@jit
def end_effector_velocities_impl(r, r_dot, pts, signs, out) -> None:
    """Kernel of :func:`end_effector_velocities`: x_dot into ``out``."""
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


# ---------------------------------------------------------------------------- Jacobians
def formation_jacobian(P: np.ndarray, r: np.ndarray, signs: Sequence[int]) -> np.ndarray:
    """Formation Jacobian J_F(x) = dr/dx (eq. 4), analytic.

    Args:
        P: end-effector positions [m], shape (n, 3).
        r: their structure variables f(x), shape (3n,).
        signs: their actual handedness (:func:`structure_variables`), n - 2 entries.

    Returns:
        J_F, shape (3n, 3n).

    """
    n = P.shape[0]
    J = np.zeros((3 * n, 3 * n))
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


def inverse_formation_jacobian(
    r: np.ndarray, pts: np.ndarray, signs: Sequence[int]
) -> np.ndarray:
    """Inverse formation Jacobian J_F^-1(r) = dx/dr (eq. 5), analytic.

    Args:
        r: structure variables, shape (3n,).
        pts: positions f^-1(r) for the same handedness [m], shape (n, 3).
        signs: handedness of each prism, n - 2 entries.

    Returns:
        J_F^-1, shape (3n, 3n), block lower triangular in robot order.

    """
    n = pts.shape[0]
    Jinv = np.zeros((3 * n, 3 * n))
    # Leader block: columns are the analytic directional derivatives along e_k.
    r3 = r.copy()
    r3_dot = np.zeros(3 * n)
    for k in range(9):
        r3_dot[k] = 1.0
        Jinv[:9, k] = end_effector_velocities(r3, r3_dot, pts, signs)[:9]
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
