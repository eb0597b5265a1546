"""A laser scan as the control layers read it: the input of eq. 16-17.

Plants produce scans (:class:`mobman.world.sensing.LaserRangefinder` simulates one); the
avoidance layer (:mod:`mobman.control.avoidance.platform`) and the team controller consume them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from mobman._annotations import resolved_fields
from mobman.checks import _ALL_REAL, first_non_real
from mobman.errors import ControlError

__all__ = ["NearestObstacle", "Scan", "as_scan"]


@resolved_fields
class NearestObstacle(NamedTuple):
    """Nearest laser return (inputs of eq. 16-17).

    Attributes:
        distance: range of the shortest beam [m] (``max_range`` if nothing is hit).
        angle: its angle from the platform heading [rad], counter-clockwise positive
            (0 if nothing is hit).

    """

    distance: float
    angle: float


@dataclass(frozen=True)
class Scan:
    """One laser scan.

    Attributes:
        angles: (n_beams,) beam angles from the platform heading [rad], CCW positive
            (shared, read-only).
        ranges: (n_beams,) measured ranges [m], ``max_range`` where nothing is hit.
        max_range: the laser's maximum range [m] (``inf``: a return is any finite range).
        mount_xy: the laser's position in the platform frame (forward, left) [m], where the
            beams start.

    """

    angles: np.ndarray
    ranges: np.ndarray
    max_range: float
    mount_xy: tuple[float, float] = (0.0, 0.0)

    @property
    def hits(self) -> np.ndarray:
        """(n_beams,) True where a beam returned before ``max_range``."""
        return self.ranges < self.max_range

    def nearest(self) -> NearestObstacle:
        """Shortest range and its beam angle: ``(d, alpha)`` of eq. 16-17."""
        k = int(np.argmin(self.ranges))
        distance = float(self.ranges[k])
        if distance >= self.max_range:
            return NearestObstacle(self.max_range, 0.0)
        return NearestObstacle(distance, float(self.angles[k]))


def as_scan(reading: Any, what: str = "scan") -> Scan:
    """A checked :class:`Scan` from a ``Scan`` or a ``(ranges, angles[, max_range])`` tuple.

    Ranges [m] are >= 0, ``inf`` (or ``>= max_range``) where a beam returned nothing; angles
    [rad] are measured from the platform heading, counter-clockwise positive. ``max_range``
    defaults to ``inf``.

    Raises:
        ControlError: not 1-D, lengths differ, no beam, a NaN or negative range, a non-finite
            angle, or ``max_range`` not > 0 (the message starts with ``what``).

    """
    if isinstance(reading, Scan):
        angles, ranges, max_range, mount = (reading.angles, reading.ranges, reading.max_range,
                                            reading.mount_xy)
    elif isinstance(reading, (tuple, list)) and len(reading) in (2, 3):
        ranges, angles = reading[0], reading[1]
        max_range = reading[2] if len(reading) == 3 else math.inf
        mount = (0.0, 0.0)
    else:
        raise ControlError(
            f"{what}: expected a mobman.control.avoidance.scan.Scan or (ranges, angles[, "
            f"max_range]), got {type(reading).__name__}"
        )
    for part, values in (("ranges", ranges), ("angles", angles), ("max_range", max_range)):
        bad = first_non_real(values)
        if bad is not _ALL_REAL:
            raise ControlError(f"{what}: {part} must be real numbers, got {bad!r}")
    try:
        ranges = np.asarray(ranges, dtype=np.float64)
        angles = np.asarray(angles, dtype=np.float64)
        max_range = float(max_range)
    except (TypeError, ValueError) as exc:
        raise ControlError(f"{what}: ranges, angles and max_range must be real numbers "
                           f"({exc})") from None
    if ranges.ndim != 1 or angles.shape != ranges.shape or ranges.size == 0:
        raise ControlError(f"{what}: ranges and angles must be 1-D of one length >= 1, got "
                           f"shapes {ranges.shape} and {angles.shape}")
    if not (max_range > 0.0):
        raise ControlError(f"{what}: max_range must be > 0, got {max_range!r}")
    bad = np.isnan(ranges) | (ranges < 0.0)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise ControlError(f"{what}: range {k} is {float(ranges[k])!r}; ranges are >= 0 "
                           "(inf where a beam returned nothing)")
    if not np.isfinite(angles).all():
        raise ControlError(f"{what}: beam angles must be finite")
    if isinstance(reading, Scan) and reading.ranges is ranges and reading.angles is angles:
        return reading
    return Scan(angles, ranges, max_range, mount)
