"""Rigid motions of scene nodes: :class:`TRS` tracks, quaternions, and the motions that map
unit shapes onto triangles, vertical edges and segments.

Deforming triangles are drawn with rigid motions only (what a viewer animation can
interpolate): :func:`triangle_halves` splits a triangle along the altitude onto its longest
side into two right triangles, each a rotated and axis-scaled copy of the unit right
triangle ``(0,0,0), (1,0,0), (0,1,0)``. Pure numpy.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from mobman._annotations import resolved_fields

_TINY = 1e-9


@resolved_fields
class TRS(NamedTuple):
    """Per-frame rigid motion and axis scaling of scene nodes.

    Attributes:
        position: (..., 3) translation [m].
        quaternion: (..., 4) rotation, (x, y, z, w) order as three.js wants it.
        scale: (..., 3) scale along the node's own axes [-].

    """

    position: np.ndarray
    quaternion: np.ndarray
    scale: np.ndarray


def quaternion_xyzw(R: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions (x, y, z, w) of (..., 3, 3) rotation matrices (Shepperd)."""
    R = np.asarray(R, dtype=float)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    trace = m00 + m11 + m22
    cand = np.stack([trace, m00, m11, m22], axis=-1)
    k = np.argmax(cand, axis=-1)
    q = np.empty(R.shape[:-2] + (4,))
    # k == 0: w largest
    s = np.sqrt(np.maximum(1.0 + trace, _TINY)) * 2.0
    qw = np.stack(
        [(R[..., 2, 1] - R[..., 1, 2]) / s, (R[..., 0, 2] - R[..., 2, 0]) / s,
         (R[..., 1, 0] - R[..., 0, 1]) / s, 0.25 * s], axis=-1)
    s = np.sqrt(np.maximum(1.0 + m00 - m11 - m22, _TINY)) * 2.0
    qx = np.stack(
        [0.25 * s, (R[..., 0, 1] + R[..., 1, 0]) / s, (R[..., 0, 2] + R[..., 2, 0]) / s,
         (R[..., 2, 1] - R[..., 1, 2]) / s], axis=-1)
    s = np.sqrt(np.maximum(1.0 - m00 + m11 - m22, _TINY)) * 2.0
    qy = np.stack(
        [(R[..., 0, 1] + R[..., 1, 0]) / s, 0.25 * s, (R[..., 1, 2] + R[..., 2, 1]) / s,
         (R[..., 0, 2] - R[..., 2, 0]) / s], axis=-1)
    s = np.sqrt(np.maximum(1.0 - m00 - m11 + m22, _TINY)) * 2.0
    qz = np.stack(
        [(R[..., 0, 2] + R[..., 2, 0]) / s, (R[..., 1, 2] + R[..., 2, 1]) / s, 0.25 * s,
         (R[..., 1, 0] - R[..., 0, 1]) / s], axis=-1)
    for idx, cand_q in enumerate((qw, qx, qy, qz)):
        sel = k == idx
        q[sel] = cand_q[sel]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q


def matrix_from_trs(trs: TRS) -> np.ndarray:
    """(..., 4, 4) homogeneous matrices ``[R diag(s), p; 0 1]`` of a :class:`TRS`."""
    x, y, z, w = np.moveaxis(np.asarray(trs.quaternion, dtype=float), -1, 0)
    R = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R * np.asarray(trs.scale)[..., None, :]
    T[..., :3, 3] = trs.position
    T[..., 3, 3] = 1.0
    return T


def triangle_halves(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray) -> TRS:
    """Two right triangles whose union is the triangle (p0, p1, p2), as unit-triangle motions.

    The altitude from the vertex opposite the longest side falls inside that side, at the
    foot f; half ``k`` maps the unit right triangle (right angle at the origin) onto one of
    the two right triangles at f. Both halves share the normal, chosen with n_z >= 0.
    Degenerate triangles get a vanishing scale instead of NaN.

    Args:
        p0: (..., 3) first vertex [m].
        p1: (..., 3) second vertex [m].
        p2: (..., 3) third vertex [m].

    Returns:
        TRS with arrays of shape (..., 2, 3), (..., 2, 4), (..., 2, 3).

    """
    P = np.stack(np.broadcast_arrays(*(np.asarray(p, dtype=float) for p in (p0, p1, p2))), -2)
    lead = P.shape[:-2]
    # side k is opposite vertex k; put the longest side between a and b, apex c.
    side = np.stack([np.linalg.norm(P[..., (k + 2) % 3, :] - P[..., (k + 1) % 3, :], axis=-1)
                     for k in range(3)], -1)
    apex = np.argmax(side, axis=-1)
    take = lambda idx: np.take_along_axis(P, idx[..., None, None], axis=-2)[..., 0, :]  # noqa: E731
    a, b, c = take((apex + 1) % 3), take((apex + 2) % 3), take(apex)
    ab = b - a
    length = np.linalg.norm(ab, axis=-1, keepdims=True)
    u = ab / np.maximum(length, _TINY)
    d = np.sum((c - a) * u, axis=-1, keepdims=True)
    f = a + d * u
    fc = c - f
    height = np.linalg.norm(fc, axis=-1, keepdims=True)
    w = fc / np.maximum(height, _TINY)
    n = np.cross(u, w)
    flip = n[..., 2:3] < 0.0  # reverse the base direction so that the normal points up
    u = np.where(flip, -u, u)
    n = np.where(flip, -n, n)
    leg_a = np.where(flip, length - d, d)  # |f - a'| where a' is the new base start
    leg_b = np.where(flip, d, length - d)
    degenerate = (length[..., 0] < _TINY) | (height[..., 0] < _TINY)
    # half 0: x -> w (altitude), y -> -u (towards a'); half 1: x -> u, y -> w.
    R0 = np.stack([w, -u, n], axis=-1)
    R1 = np.stack([u, w, n], axis=-1)
    R = np.stack([R0, R1], axis=-3)
    scale = np.stack([
        np.concatenate([height, leg_a, np.ones_like(height)], -1),
        np.concatenate([leg_b, height, np.ones_like(height)], -1),
    ], axis=-2)
    eye = np.broadcast_to(np.eye(3), R.shape)
    R = np.where(degenerate[..., None, None, None], eye, R)
    scale = np.where(degenerate[..., None, None], _TINY, np.maximum(scale, _TINY))
    position = np.broadcast_to(f[..., None, :], lead + (2, 3)).copy()
    return TRS(position, quaternion_xyzw(R), scale)


def vertical_edges(points: np.ndarray) -> TRS:
    """Motions of a unit vertical segment (z from 0 to 1) onto ground-to-point edges.

    Args:
        points: (..., 3) upper end points [m]; the lower ends are their ground projections.

    """
    points = np.asarray(points, dtype=float)
    position = points.copy()
    position[..., 2] = 0.0
    scale = np.ones_like(points)
    scale[..., 2] = np.maximum(np.abs(points[..., 2]), _TINY)
    quat = np.zeros(points.shape[:-1] + (4,))
    quat[..., 3] = 1.0
    flip = points[..., 2] < 0.0  # below ground: rotate by pi about x
    quat[flip] = (1.0, 0.0, 0.0, 0.0)
    return TRS(position, quat, scale)


def segments_trs(start: np.ndarray, end: np.ndarray) -> TRS:
    """Motions of the unit segment (0,0,0)-(1,0,0) onto segments start -> end (..., 3) [m]."""
    start = np.asarray(start, dtype=float)
    vec = np.asarray(end, dtype=float) - start
    length = np.linalg.norm(vec, axis=-1, keepdims=True)
    x = vec / np.maximum(length, _TINY)
    helper = np.where(np.abs(x[..., 2:3]) < 0.9, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    y = np.cross(helper, x)
    y /= np.maximum(np.linalg.norm(y, axis=-1, keepdims=True), _TINY)
    z = np.cross(x, y)
    R = np.stack([x, y, z], axis=-1)
    scale = np.concatenate([np.maximum(length, _TINY), np.ones_like(length),
                            np.ones_like(length)], -1)
    return TRS(start.copy(), quaternion_xyzw(R), scale)


__all__ = ["TRS", "matrix_from_trs", "quaternion_xyzw", "segments_trs", "triangle_halves",
           "vertical_edges"]
