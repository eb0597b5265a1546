"""The other platforms as obstacles (paper §6.2.1: the environment layer treats the other robots
as obstacles), from the team's measured configurations: no laser needed.

Each platform is the disc of its footprint radius around its position. For robot i,
:func:`nearest_teammates` gives the team-mate j whose disc is nearest to i's, the gap between the
two discs [m] (negative when they overlap) and the direction of j's centre seen from i's
platform, counter-clockwise from its heading [rad] (the laser's convention, eq. 16-17).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from mobman._annotations import resolved_fields
from mobman.jit import jit

__all__ = ["Teammate", "nearest_teammates"]


@resolved_fields
class Teammate(NamedTuple):
    """The nearest other platform of one robot.

    Attributes:
        index: the team-mate's index in the formation.
        gap: the distance between the two footprint discs [m] (< 0: they overlap).
        angle: the direction of its centre from the platform heading [rad], CCW positive.

    """

    index: int
    gap: float
    angle: float


def nearest_teammates(
    xy: np.ndarray, yaw: np.ndarray, radii: np.ndarray,
    index: np.ndarray, gap: np.ndarray, angle: np.ndarray,
) -> None:
    """For every robot, its nearest team-mate, written into ``index``, ``gap``, ``angle``.

    Args:
        xy: (n, 2) platform positions [m], n >= 2.
        yaw: (n,) headings [rad].
        radii: (n,) footprint radii [m].
        index: (n,) int64, out: the nearest team-mate's index.
        gap: (n,) out: the gap between the footprints [m].
        angle: (n,) out: the team-mate's bearing from the heading [rad], in (-pi, pi].

    """
    nearest_teammates_impl(xy, yaw, radii, index, gap, angle)


@jit
def nearest_teammates_impl(xy, yaw, radii, index, gap, angle) -> None:
    """Kernel of :func:`nearest_teammates` (Numba; O(n^2), n the team size).

    A team-mate whose larger coordinate distance already leaves a gap no smaller than the
    best one so far is passed over without its distance: ``hypot(dx, dy) >= max(|dx|, |dy|)``
    holds in floating point too, so the result is the same as with every distance computed.
    """
    n = xy.shape[0]
    for i in range(n):
        best = math.inf
        best_j = -1
        for j in range(n):
            if j == i:
                continue
            dx, dy = xy[j, 0] - xy[i, 0], xy[j, 1] - xy[i, 1]
            if max(abs(dx), abs(dy)) - radii[i] - radii[j] >= best:
                continue
            g = math.hypot(dx, dy) - radii[i] - radii[j]
            if g < best:
                best = g
                best_j = j
        index[i] = best_j
        gap[i] = best
        a = math.atan2(xy[best_j, 1] - xy[i, 1], xy[best_j, 0] - xy[i, 0]) - yaw[i]
        a = math.atan2(math.sin(a), math.cos(a))
        angle[i] = a
