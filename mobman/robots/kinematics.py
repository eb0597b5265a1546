"""Kinematics of a mobile manipulator in mobility coordinates: eq. 1 and the manipulability
of eq. 15 with its gradient.

The end effector's position ``h(q)`` moves with ``h_dot = J_q(q) q_dot = J_q(q) T(q) v``
(Remark 1): ``J = J_q[:3] T`` is the Jacobian with respect to the mobility vector v, and
``w = sqrt(det(J J^T))`` the manipulability. :class:`mobman.robots.model.MobileManipulator`
exposes them as methods (``kinematics``, ``manipulability_gradient``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from mobman._annotations import resolved_fields
from mobman.jit import jit
from mobman.robots.platforms import Platform, transform_platform

__all__ = ["KinematicState", "manipulability_gradient", "mobility_jacobian",
           "mobility_jacobian_and_position", "transform_partial"]


@resolved_fields
class KinematicState(NamedTuple):
    """One forward-kinematics pass, shared by every layer of a control step.

    Attributes:
        h: end-effector position in the world frame [m], (3,).
        J: Jacobian of ``h`` with respect to the mobility vector ``v`` (eq. 1), (3, nv).
        w: manipulability ``sqrt(det(J J^T))`` (eq. 15).

    """

    h: np.ndarray
    J: np.ndarray
    w: float


def manipulability_gradient(
    model: pin.Model, data: pin.Data, frame_id: int, platform: Platform, q: np.ndarray,
    ks: KinematicState, T: np.ndarray,
) -> np.ndarray:
    """Gradient of w (eq. 15) with respect to the configuration q, (nq,).

    ``dw/dq_k = w tr((J J^T)^-1 J dJ_k^T)`` with ``dJ_k = (dJ_q/dq_k) T + J_q dT/dq_k``;
    ``dJ_q/dq_k`` is Pinocchio's Jacobian time variation along the unit velocity e_k. ``ks`` is
    the kinematics pass at q of the frame ``frame_id``, ``T`` = T(q) (not modified).
    """
    nq, nv = T.shape
    J = ks.J
    A = J @ J.T
    if ks.w < 1e-12:
        return np.zeros(nq)
    B = np.linalg.solve(A, J)  # A^-1 J
    Jq = pin.computeFrameJacobian(model, data, q, frame_id, pin.LOCAL_WORLD_ALIGNED)[:3].copy()
    grad = np.zeros(nq)
    e = np.zeros(nq)
    for k in range(nq):
        e[k] = 1.0
        pin.computeJointJacobiansTimeVariation(model, data, q, e)
        dJq = pin.getFrameJacobianTimeVariation(model, data, frame_id, pin.LOCAL_WORLD_ALIGNED)[:3]
        dJ = dJq @ T
        dT = transform_partial(platform, q, k, nv)
        if dT is not None:
            dJ = dJ + Jq @ dT
        grad[k] = ks.w * float(np.sum(B * dJ))
        e[k] = 0.0
    return grad


def transform_partial(platform: Platform, q: np.ndarray, k: int, nv: int) -> np.ndarray | None:
    """dT/dq_k, (nq, nv), or None where it is zero (all but the yaw and the steering angle)."""
    if k not in (2, 3) or k >= platform.nq:
        return None
    out = np.zeros((q.shape[0], nv))
    c, s = math.cos(q[2]), math.sin(q[2])
    if k == 2:
        if platform.kind == "omni":
            out[0, 0], out[0, 1], out[1, 0], out[1, 1] = -s, -c, c, -s
        else:
            out[0, 0], out[1, 0] = -s, c
    else:
        out[2, 0] = 1.0 / (platform.wheelbase * math.cos(q[3]) ** 2)
    return out


# ---------------------------------------------------------------------------- kernels
@jit
def mobility_jacobian(code, q, L, Jq, T, J) -> float:
    """``J = J_q[:3] T(q)`` (eq. 1) into J; returns ``w = sqrt(det(J J^T))`` (eq. 15).

    T is the robot's (nq, nv) buffer, identity on the arm block; its platform block is set here.
    """
    transform_platform(code, q, L, T)
    nq, nv = T.shape
    for r in range(3):
        for a in range(nv):
            acc = 0.0
            for i in range(nq):
                acc += Jq[r, i] * T[i, a]
            J[r, a] = acc
    # A = J J^T, symmetric: its upper triangle (a product is the same both ways round), no
    # temporary array
    a00 = a01 = a02 = a11 = a12 = a22 = 0.0
    for a in range(nv):
        j0, j1, j2 = J[0, a], J[1, a], J[2, a]
        a00 += j0 * j0
        a01 += j0 * j1
        a02 += j0 * j2
        a11 += j1 * j1
        a12 += j1 * j2
        a22 += j2 * j2
    det = (a00 * (a11 * a22 - a12 * a12)
           - a01 * (a01 * a22 - a12 * a02)
           + a02 * (a01 * a12 - a11 * a02))
    return math.sqrt(det) if det > 0.0 else 0.0


@jit
def mobility_jacobian_and_position(code, q, L, Jq, T, J, p, h) -> float:
    """:func:`mobility_jacobian`, with the end-effector position ``p`` (Pinocchio's frame
    translation) copied into h on the way.
    """
    for r in range(3):
        h[r] = p[r]
    return mobility_jacobian(code, q, L, Jq, T, J)
