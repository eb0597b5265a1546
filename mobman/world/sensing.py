"""Laser rangefinder on a mobile platform (paper sections 6.2.1 and 7).

The laser gives the distance ``d`` to the nearest obstacle and the incidence angle
``alpha`` of that ray, the inputs of the avoidance law (eq. 16-17). Rays are cast
analytically, in a compiled kernel (:mod:`mobman.jit`): against circles (cylinders and
the other platforms' disc footprints) by solving the quadratic, against oriented
rectangles (boxes) with the slab method. The laser sees only what the platform must avoid: the
environment's low obstacles (:meth:`mobman.world.environment.Environment.avoided_obstacles`)
and the other platforms. Shapes farther than ``max_range`` are culled first, so that
the cost grows with the number of *nearby* obstacles only.

Angles: beam angles are measured from the platform heading, counter-clockwise positive
(an obstacle on the left has ``alpha > 0``), in [rad].
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence

import numpy as np

from mobman import checks
from mobman.control.avoidance.scan import NearestObstacle, Scan, as_scan
from mobman.errors import ScenarioError, SimulationError
from mobman.jit import jit
from mobman.world.environment import Environment

__all__ = ["LaserRangefinder", "NearestObstacle", "Scan", "as_scan"]  # the last three: re-exported


def _check(value: float, name: str, *, positive: bool = True, allow_zero: bool = False) -> float:
    if not positive:
        return checks.finite(name, value)
    return checks.positive(name, value, allow_zero=allow_zero)


class LaserRangefinder:
    """Planar laser rangefinder mounted on a platform.

    Args:
        fov: field of view [rad], in (0, 2 pi]; beams span [-fov/2, fov/2] around the
            heading (a full turn is sampled without repeating the rear beam).
        n_beams: number of beams (>= 1).
        max_range: maximum range [m]; beams that hit nothing report it.
        noise_std: standard deviation of the additive Gaussian range noise [m], applied
            to beams that hit something; results are clipped to [0, max_range].
        mount_xy: position of the laser in the platform frame (forward, left) [m].
        seed: seed of the noise generator (``numpy.random.default_rng``).

    """

    def __init__(
        self,
        fov: float = math.pi,
        n_beams: int = 181,
        max_range: float = 4.0,
        noise_std: float = 0.0,
        mount_xy: Sequence[float] = (0.0, 0.0),
        seed: int | None = None,
    ) -> None:
        fov = _check(fov, "fov")
        if fov > 2.0 * math.pi + 1e-12:
            raise ScenarioError("fov", f"must be at most 2 pi, got {fov!r}")
        if isinstance(n_beams, bool) or int(n_beams) != n_beams or n_beams < 1:
            raise ScenarioError("n_beams", f"must be an integer >= 1, got {n_beams!r}")
        n_beams = int(n_beams)
        self.fov = fov
        self.n_beams = n_beams
        self.max_range = _check(max_range, "max_range")
        self.noise_std = _check(noise_std, "noise_std", allow_zero=True)
        mount = list(mount_xy)
        if len(mount) != 2:
            raise ScenarioError("mount_xy", "must have 2 entries (forward, left) [m]")
        self.mount_xy = (
            _check(mount[0], "mount_xy[0]", positive=False),
            _check(mount[1], "mount_xy[1]", positive=False),
        )
        if n_beams == 1:
            angles = np.zeros(1)
        elif fov >= 2.0 * math.pi - 1e-12:
            angles = -math.pi + 2.0 * math.pi * np.arange(n_beams) / n_beams
        else:
            angles = np.linspace(-fov / 2.0, fov / 2.0, n_beams)
        angles.setflags(write=False)
        self.angles = angles
        self._unit = np.ascontiguousarray(np.stack((np.cos(angles), np.sin(angles)), axis=1))
        self._rng = np.random.default_rng(seed)

    def scan(
        self,
        pose: Sequence[float],
        environment: Environment | None,
        other_platforms_xy: np.ndarray | None = None,
        other_radii: np.ndarray | float | None = None,
        exclude: int | None = None,
    ) -> Scan:
        """Cast every beam from the platform at ``pose``.

        Args:
            pose: platform pose (x [m], y [m], theta [rad]) in the world frame.
            environment: the obstacles (only the low ones are seen), or None.
            other_platforms_xy: (m, 2) positions of the *other* platforms [m].
            other_radii: (m,) their footprint radii [m] (or one radius for all).
            exclude: index of a row of ``other_platforms_xy`` not to see (the scanning
                platform itself, when all the team's platforms are passed).

        Returns:
            The scan; ``ranges`` is a fresh array.

        Raises:
            SimulationError: the pose or another platform's position is not finite.
            ScenarioError: ``exclude`` is not an index of ``other_platforms_xy``.

        """
        x, y, theta = (float(v) for v in pose)
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(theta)):
            raise SimulationError(f"non-finite platform pose {tuple(pose)!r}")
        c, s = math.cos(theta), math.sin(theta)
        mx, my = self.mount_xy
        ox = x + c * mx - s * my
        oy = y + s * mx + c * my
        if environment is not None:
            shapes = environment.avoided_shapes
            arrays = (shapes.circle_centers, shapes.circle_radii, shapes.box_centers,
                      shapes.box_half_sizes, shapes.box_cos, shapes.box_sin,
                      shapes.box_bounding_radii)
        else:
            arrays = _NO_SHAPES
        if other_platforms_xy is None:
            others, other_r, skip = _NO_SHAPES[0], _NO_SHAPES[1], -1
            if exclude is not None:
                raise ScenarioError("exclude", "needs other_platforms_xy")
        else:
            others = np.ascontiguousarray(other_platforms_xy, dtype=np.float64).reshape(-1, 2)
            if others.shape[0] and other_radii is None:
                raise ScenarioError("other_radii", "needed when other_platforms_xy is given")
            skip = -1
            if exclude is not None:
                skip = operator.index(exclude)
                if not 0 <= skip < others.shape[0]:
                    raise ScenarioError(
                        "exclude", f"must index one of the {others.shape[0]} platforms, got "
                        f"{exclude!r}"
                    )
            finite = np.isfinite(others).all(axis=1)
            if skip >= 0:
                finite[skip] = True
            if not finite.all():
                raise SimulationError("non-finite position of another platform")
            other_r = np.ascontiguousarray(np.broadcast_to(
                np.asarray(0.0 if other_radii is None else other_radii, dtype=np.float64),
                (others.shape[0],)))
        best = np.empty(self.n_beams)
        _cast(ox, oy, c, s, self._unit, others, other_r, skip, *arrays, self.max_range, best)
        if self.noise_std > 0.0:
            hit = best < self.max_range
            best[hit] += self._rng.normal(0.0, self.noise_std, int(hit.sum()))
            np.clip(best, 0.0, self.max_range, out=best)
        return Scan(self.angles, best, self.max_range, self.mount_xy)

    def scan_team(
        self,
        poses: np.ndarray,
        environment: Environment | None,
        radii: np.ndarray | float,
    ) -> list[Scan]:
        """Scan from every platform of a team; each sees the others as discs.

        Args:
            poses: (n, 3) platform poses (x, y, theta) [m, m, rad].
            environment: the obstacles, or None.
            radii: (n,) footprint radii [m] (or one radius for all).

        Returns:
            One scan per platform, in order (all drawn from this laser's noise stream).

        """
        poses = np.asarray(poses, dtype=float).reshape(-1, 3)
        n = poses.shape[0]
        radii_arr = np.broadcast_to(np.asarray(radii, dtype=float), (n,))
        xy = poses[:, :2]
        scans = []
        for i in range(n):
            others = np.arange(n) != i
            scans.append(self.scan(poses[i], environment, xy[others], radii_arr[others]))
        return scans


#: an empty scene, in the kernel's argument order
_NO_SHAPES = (np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0),
              np.zeros(0), np.zeros(0))


@jit
def _cast(ox, oy, c, s, beams, others, other_r, exclude, cc, cr, bc, bh, bcos, bsin, brad,
          max_range, best) -> None:
    """Range of every beam (unit directions in the platform frame, heading (c, s), origin
    (ox, oy)) to the nearest circle (obstacles, then the other platforms but ``exclude``) or
    box; ``max_range`` where nothing is nearer. Shapes beyond ``max_range`` are skipped.
    """
    nb = beams.shape[0]
    for k in range(nb):
        best[k] = max_range
    m_obs = cr.shape[0]
    for j in range(m_obs + others.shape[0]):
        if j < m_obs:
            fx, fy, r = ox - cc[j, 0], oy - cc[j, 1], cr[j]
        else:
            if j - m_obs == exclude:
                continue
            fx, fy, r = ox - others[j - m_obs, 0], oy - others[j - m_obs, 1], other_r[j - m_obs]
        dist2 = fx * fx + fy * fy
        if not math.sqrt(dist2) - r < max_range:
            continue
        # b = beam . (origin - centre) in the platform frame; hits at
        # t = -b -+ sqrt(b^2 - |origin - centre|^2 + r^2)
        px, py = c * fx + s * fy, c * fy - s * fx
        q = dist2 - r * r
        for k in range(nb):
            b = beams[k, 0] * px + beams[k, 1] * py
            root = b * b - q
            if root < 0.0:
                continue
            root = math.sqrt(root)
            if root < b:  # the far intersection is behind the origin
                continue
            t = -(b + root)
            t = t if t > 0.0 else 0.0  # origin inside the circle: range 0
            if t < best[k]:
                best[k] = t
    for j in range(bcos.shape[0]):
        fx, fy = ox - bc[j, 0], oy - bc[j, 1]
        if not math.hypot(fx, fy) - brad[j] < max_range:
            continue
        cb, sb = bcos[j], bsin[j]
        lx = cb * fx + sb * fy  # origin in the box frame
        ly = cb * fy - sb * fx
        cphi = c * cb + s * sb  # platform-to-box rotation, phi = theta - yaw
        sphi = s * cb - c * sb
        hx, hy = bh[j, 0], bh[j, 1]
        for k in range(nb):
            ux = beams[k, 0] * cphi - beams[k, 1] * sphi  # beam in the box frame
            uy = beams[k, 0] * sphi + beams[k, 1] * cphi
            t = _slab(lx, ly, ux, uy, hx, hy)
            if t < best[k]:
                best[k] = t


@jit
def _slab(lx, ly, ux, uy, hx, hy) -> float:
    """Entry distance of the ray o + t u into the box |x| <= hx, |y| <= hy (inf: miss).

    1/0 = inf makes a beam parallel to a slab all-or-nothing; 0 * inf = nan (origin exactly
    on a face plane) is ignored, as by NumPy's fmin/fmax.
    """
    inv_x = 1.0 / ux
    inv_y = 1.0 / uy
    ax = (-hx - lx) * inv_x
    bx = (hx - lx) * inv_x
    ay = (-hy - ly) * inv_y
    by = (hy - ly) * inv_y
    t_in = _fmax(_fmin(ax, bx), _fmin(ay, by))
    t_out = _fmin(_fmax(ax, bx), _fmax(ay, by))
    t = max(t_in, 0.0)
    return np.inf if t_out < t else t


@jit
def _fmin(a: float, b: float) -> float:
    """NumPy's fmin: the smaller, ignoring a NaN."""
    if a != a:
        return b
    if b != b:
        return a
    return a if a < b else b


@jit
def _fmax(a: float, b: float) -> float:
    """NumPy's fmax: the larger, ignoring a NaN."""
    if a != a:
        return b
    if b != b:
        return a
    return a if a > b else b
