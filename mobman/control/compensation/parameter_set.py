"""The set the adaptive compensation's estimates are kept in (eq. 25 with projection).

Eq. 25 with sigma-modification bounds the estimates only through the leakage, at a radius set by
the adaptation gain and the tracking error; with measurement noise, a light link or a long run
that radius is far outside anything physical (a wrist's inertia product drifted 200x). The
estimates are instead projected onto a box that contains every physically consistent parameter
vector of the robot (Ioannou and Sun, *Robust Adaptive Control*, 1996, section 8.5.2; Slotine
and Li, *Applied Nonlinear Control*, 1991, section 8.7):

- every body's mass in ``[mass_ratio[0] m0, mass_ratio[1] m0]`` (m0: the initial estimate),
  plus ``payload_capacity`` [kg] on the end-effector's body;
- the body inside a ball of radius ``R`` about its joint frame, with ``R = size_margin`` times
  the largest of the initial estimate's radius of gyration, its centre of mass and the offsets
  of the frames the body carries (child joints, the end-effector): then
  ``|m c_k| <= m_max R``, ``0 <= I_kk <= m_max R^2`` and ``|I_kl| <= m_max R^2 / 2`` for the
  inertia about the joint frame (Pinocchio's ``toDynamicParameters`` order), which every mass
  distribution inside the ball satisfies;
- the servo terms: ``0 <= D <= 4 D0`` and ``H <= P <= max(4 P0, 2 H)`` (``P = H + b``, b >= 0).

The same scales set the adaptation gain: ``gamma^-1_jj = rate s_j^2`` with ``s_j = m0`` for a
mass, ``m0 R`` for a first moment, ``m0 R^2`` for an inertia, ``D0`` / ``P0`` for the servo
terms, so that every parameter adapts at the same rate relative to its physical size.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from mobman._annotations import resolved_fields
from mobman.errors import ScenarioError
from mobman.robots.dynamics import parameter_joints
from mobman.robots.model import MobileManipulator

__all__ = ["PROJECTIONS", "ParameterSet", "parameter_box"]

#: ``dynamics.projection``: the box below, or none (eq. 25 as printed)
PROJECTIONS = ("box", "none")
#: smallest scale of a parameter, relative to its body's mass scale (massless links)
_TINY = 1e-9


@resolved_fields
class ParameterSet(NamedTuple):
    """Bounds and scales of a robot's parameter vector chi, each (n_params,).

    Attributes:
        lower: lower bounds of the box the estimates are projected onto.
        upper: upper bounds of that box.
        scale: the physical size of every parameter (its adaptation gain is ``rate scale^2``).
        radius: per body, the radius of the ball about its joint frame holding it [m].

    """

    lower: np.ndarray
    upper: np.ndarray
    scale: np.ndarray
    radius: np.ndarray


def _body_radius(robot: MobileManipulator, joint: int, m0: float, mc0: np.ndarray,
                 inertia0: np.ndarray) -> float:
    """The largest of the radius of gyration about the joint frame, |c| and the offsets of
    the frames the body carries [m].
    """
    model = robot.model
    radius = 0.0
    if m0 > 0:
        trace = inertia0[0] + inertia0[2] + inertia0[5]  # Ixx + Iyy + Izz about the joint
        radius = max(math.sqrt(max(trace, 0.0) / (2.0 * m0)), float(np.linalg.norm(mc0)) / m0)
    for c in range(1, model.njoints):
        if model.parents[c] == joint:
            radius = max(radius, float(np.linalg.norm(model.jointPlacements[c].translation)))
    for f in model.frames:
        if f.parentJoint == joint:
            radius = max(radius, float(np.linalg.norm(f.placement.translation)))
    return radius


def parameter_box(
    robot: MobileManipulator, chi0: np.ndarray, mass_ratio: tuple[float, float] = (0.25, 4.0),
    payload_capacity: float = 5.0, size_margin: float = 1.5,
) -> ParameterSet:
    """The box of physically consistent parameters around the initial estimates ``chi0``.

    Args:
        robot: the controller's model (its geometry: joint and frame placements).
        chi0: the initial estimates, (n_params,) (their masses and inertias set the scales).
        mass_ratio: (low, high): each body's mass between these multiples of its estimate.
        payload_capacity: mass the end-effector may carry on top [kg].
        size_margin: factor (>= 1) on every body's radius.

    Raises:
        ScenarioError: a setting out of range (the field is named).

    """
    lo_ratio, hi_ratio = (float(x) for x in mass_ratio)
    if not (math.isfinite(lo_ratio) and math.isfinite(hi_ratio) and 0.0 < lo_ratio <= 1.0
            <= hi_ratio):
        raise ScenarioError("gains.mass_ratio", f"must be [low, high] with 0 < low <= 1 <= "
                            f"high, got {list(mass_ratio)!r}")
    if not (math.isfinite(payload_capacity) and payload_capacity >= 0.0):
        raise ScenarioError("gains.payload_capacity", f"must be >= 0 [kg], got "
                            f"{payload_capacity!r}")
    if not (math.isfinite(size_margin) and size_margin >= 1.0):
        raise ScenarioError("gains.size_margin", f"must be >= 1, got {size_margin!r}")
    chi0 = np.asarray(chi0, dtype=float)
    n = robot.n_params
    lower, upper, scale = np.empty(n), np.empty(n), np.empty(n)
    joints = parameter_joints(robot.model)
    radii = np.empty(len(joints))
    for b, joint in enumerate(joints):
        k = 10 * b
        p = chi0[k : k + 10]
        m0 = abs(float(p[0]))
        R = size_margin * _body_radius(robot, joint, m0, p[1:4], p[4:10])
        radii[b] = R
        m_hi = hi_ratio * m0 + (payload_capacity if joint == robot._ee_joint else 0.0)
        m_lo = lo_ratio * m0
        lower[k], upper[k] = m_lo, max(m_hi, m_lo)
        first, second = m_hi * R, m_hi * R * R
        lower[k + 1 : k + 4], upper[k + 1 : k + 4] = -first, first
        for i, diagonal in zip(range(4, 10), (True, False, True, False, False, True),
                               strict=True):
            lower[k + i] = 0.0 if diagonal else -0.5 * second
            upper[k + i] = second if diagonal else 0.5 * second
        tiny = _TINY * max(m0, 1e-12)
        scale[k] = max(m0, tiny)
        scale[k + 1 : k + 4] = max(m0 * R, tiny)
        scale[k + 4 : k + 10] = max(m0 * R * R, tiny)
    nv, ni = robot.nv, robot.n_inertial
    H = np.asarray(robot.servo.H, dtype=float)
    D0, P0 = np.abs(chi0[ni : ni + nv]), np.abs(chi0[ni + nv :])
    lower[ni : ni + nv], upper[ni : ni + nv] = 0.0, 4.0 * D0
    lower[ni + nv :], upper[ni + nv :] = H, np.maximum(4.0 * P0, 2.0 * H)
    scale[ni : ni + nv] = np.maximum(D0, _TINY * H)
    scale[ni + nv :] = np.maximum(P0, H)
    return ParameterSet(lower, upper, scale, radii)
