"""Tip-over limits of a wheeled platform: the accelerations its wheels' support polygon holds.

The wheels touch the floor at fixed points of the platform frame (the rear axle of a car-like
platform at the origin, as the physics plant places them):

- ``unicycle``: the driven wheels at ``(0, +-track/2)`` and the casters at ``(+-caster_x, 0)``;
- ``carlike``: a tricycle, the rear wheels at ``(0, +-track/2)`` and the steered front wheel
  at ``(wheelbase, 0)``;
- ``omni``: none (the platform rides on its planar joints and cannot tip).

``track`` is ``RobotSpec.wheels["track"]``, else 0.9 times the platform body's width (0.45 m
without a body); ``caster_x`` is ``wheels["caster_x"]``, else 0.6 times the footprint radius.

A rigid robot whose centre of mass ``c`` (Pinocchio's ``centerOfMass`` in the current
configuration, at the height ``h`` above the floor) accelerates at ``a = (a_x, a_y)`` in the
platform frame has its zero-moment point at ``c_xy - (h / g) a``. It stays on its wheels while
that point is inside the support polygon. For an edge with inward unit normal ``n_e``, at the
distance ``d_e`` from ``c_xy``, this is ``n_e . a <= g d_e / h``. With a safety factor ``s``
the bound is ``n_e . a <= g d_e / (s h)``: the zero-moment point stays in the polygon shrunk
about ``c_xy`` by ``1 / s``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from mobman._annotations import resolved_fields
from mobman.robots.model import MobileManipulator

__all__ = ["GRAVITY_M_S2", "TipOverLimits", "support_polygon", "tip_over_limits", "wheel_track"]

#: the acceleration of gravity [m/s^2]
GRAVITY_M_S2 = 9.81
#: the platform body's width without a ``platform_body`` [m]
DEFAULT_BODY_WIDTH_M = 0.45


def wheel_track(robot: MobileManipulator) -> float:
    """The distance between the driven wheels [m] (module doc)."""
    given = robot.spec.wheels or {}
    if "track" in given:
        return float(given["track"])
    body = robot.spec.platform_body
    width = float(body["size"][1]) if body is not None and "size" in body else \
        DEFAULT_BODY_WIDTH_M
    return 0.9 * width


def support_polygon(robot: MobileManipulator) -> np.ndarray | None:
    """The wheels' floor contacts, rows ``(x, y)`` [m] in the platform frame, counter-clockwise
    (None for an omnidirectional platform).
    """
    kind = robot.platform.kind
    if kind == "omni":
        return None
    b2 = wheel_track(robot) / 2
    if kind == "carlike":
        return np.array([[0.0, -b2], [robot.platform.wheelbase, 0.0], [0.0, b2]])
    cx = float((robot.spec.wheels or {}).get("caster_x", 0.6 * robot.footprint_radius))
    return np.array([[0.0, -b2], [cx, 0.0], [0.0, b2], [-cx, 0.0]])


@resolved_fields
class TipOverLimits(NamedTuple):
    """What a platform's wheels hold in one configuration (module doc).

    Attributes:
        com: the robot's centre of mass in the platform frame ``(x, y, z)`` [m].
        normals: the support polygon's inward unit edge normals, rows ``(n_x, n_y)``.
        bounds: per edge, ``g d_e / (s h)`` [m/s^2]: ``normals @ a <= bounds``.
        lateral: the largest ``|a_y|`` with ``a_x = 0`` [m/s^2].
        forward: the largest ``a_x`` with ``a_y = 0`` [m/s^2] (a forward acceleration tips the
            robot backward over its rearmost edge).
        backward: the largest ``-a_x`` with ``a_y = 0`` [m/s^2].

    """

    com: np.ndarray
    normals: np.ndarray
    bounds: np.ndarray
    lateral: float
    forward: float
    backward: float


def edge_normals(polygon: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inward unit normals of a counter-clockwise polygon's edges and ``n_e . p_e`` per edge."""
    p = np.asarray(polygon, dtype=float)
    e = np.roll(p, -1, axis=0) - p
    n = np.column_stack([-e[:, 1], e[:, 0]]) / np.linalg.norm(e, axis=1)[:, None]
    return n, np.einsum("ij,ij->i", n, p)


def tip_over_limits(robot: MobileManipulator, q: np.ndarray, safety_factor: float = 1.0,
                    data: pin.Data | None = None) -> TipOverLimits | None:
    """The tip-over limits of ``robot`` in configuration ``q`` (module doc), or None for an
    omnidirectional platform. ``data``: a Pinocchio ``Data`` of ``robot.model`` to work in
    (None: a new one).
    """
    polygon = support_polygon(robot)
    if polygon is None:
        return None
    if data is None:
        data = robot.model.createData()
    qq = np.array(q, dtype=float)
    qq[:3] = 0.0  # the platform frame
    com = np.array(pin.centerOfMass(robot.model, data, qq), dtype=float)
    normals, offsets = edge_normals(polygon)
    depth = normals @ com[:2] - offsets
    # a centre of mass outside the polygon (or on the floor) holds no acceleration at all
    bounds = GRAVITY_M_S2 * np.maximum(depth, 0.0) / (safety_factor * max(com[2], 1e-9))
    return TipOverLimits(com, normals, bounds, *axis_limits(normals, bounds))


def axis_limits(normals: np.ndarray, bounds: np.ndarray) -> tuple[float, float, float]:
    """``(lateral, forward, backward)`` of :class:`TipOverLimits` from the edge bounds."""
    def largest(direction: np.ndarray) -> float:
        rate = normals @ direction
        return float(np.min(bounds[rate > 1e-12] / rate[rate > 1e-12])) if np.any(
            rate > 1e-12) else math.inf

    lateral = min(largest(np.array([0.0, 1.0])), largest(np.array([0.0, -1.0])))
    return lateral, largest(np.array([1.0, 0.0])), largest(np.array([-1.0, 0.0]))
