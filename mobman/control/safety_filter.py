"""The safety filter: a team-level control barrier function on the platforms' commands, between
the kinematic controller (eq. 13 / QP) and the dynamic compensation (eq. 20), that no layer
above it can override.

Barriers (footprints are discs of radius ``r_i`` around the platform origin ``p_i = (x_i, y_i)``,
the rear axle of a car-like platform):

- team-mates i, j: ``h_ij = |p_i - p_j| - r_i - r_j - margin``;
- obstacles (cylinders and boxes of the filter's map): ``h_io = sd_o(p_i) - r_i - margin``, with
  ``sd_o`` the signed distance to the obstacle's footprint.

Each platform's real kinematics gives ``dp_i/dt = J_i z_i``: ``z_i = u`` and ``J_i = (cos th,
sin th)`` for a unicycle and a car-like platform (their origin cannot move sideways; turning does
not move it), ``z_i = (v_forward, v_lateral)`` and ``J_i`` the platform's rotation for an omni one.
So ``dh/dt`` is linear in the commands (the distance rows of a QP), and the filter solves

    min  sum_i |z_i - z_i^c|^2 / limit_i^2    s.t.   dh/dt >= -rate h  (every barrier near)
                                                    |z_i| <= velocity limit
                                                    u_i in the speed range it can be given

(``z^c``: what the kinematic layer commands; a slack of large weight keeps it solvable when a
barrier is already violated). The velocities follow the commands with a lag: each barrier is
taken smaller by ``response_s`` times its worst closing speed over that time (the way still
covered while the platform brakes), so a platform closing in too fast is commanded away at
once. The worst closing speed counts the turning the filter leaves alone: each platform's
measured velocity, turned toward the other footprint by up to its yaw rate times
``response_s``; the yaw rate is the larger of the measured and the commanded one (a unicycle's
or an omni platform's; for a car-like one, the larger speed times ``tan(max_steer) /
wheelbase``).

A velocity can also leave its command altogether (a wheel that lost its grip or its load, a
push). A lagging servo only moves the velocity toward the command, so where the measured
velocity's distance from the command sent at the previous step grows, that departure is kept
(the largest, fading with the time constant ``response_s``), and every barrier of the robot is
taken smaller by its closing part over ``rate``.

Zero translation satisfies every barrier with ``h >= 0``, so the problem is always feasible
before an overlap. Only the translational platform commands change (the yaw rate and the arm
are untouched; arms are outside this filter); the end-effector task gives way and the
formation error grows, measured as usual.

What it knows: the team-mates' footprints from the measured configurations (no laser needed) and
the obstacles of the map it is given (a real deployment's map: the laser's 180 degree view does
not see what is behind a platform backing up). It is exactly inactive -- the commands pass
unchanged, bit for bit -- whenever every barrier holds for the nominal commands, e.g. whenever
every clearance exceeds ``margin`` plus (closing speed) / ``rate``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from mobman._annotations import resolved_fields
from mobman.checks import real_positive
from mobman.errors import ControlError
from mobman.jit import jit
from mobman.robots.model import MobileManipulator

#: a named tuple from a tuple of its fields, without the constructor's Python frame
_named = tuple.__new__

__all__ = ["FilterState", "SafetyFilter"]

#: the clearance kept between footprints by default [m]
DEFAULT_MARGIN_M = 0.05
#: the decentralised form's responsibility of a robot for a pair's barrier: its measured
#: closing speed plus this share of its speed limit, over the pair's sum (both sides compute it
#: from the same measurements, so the two shares add up to one)
SHARE_FLOOR = 0.1
#: relative weight of the barrier slack against the commands' change (large: a barrier gives way
#: only when it cannot hold)
SLACK_WEIGHT = 1e6
#: a change of a command below this share of its velocity limit is the QP solver's round-off,
#: not a change (the command passes as it was)
ROUNDOFF = 1e-9
#: a robot whose command the filter changes by more than this share of a velocity limit is
#: held back, and the safety governor waits for it; a smaller change is left to the kinematic
#: law (eq. 13 with K = 1 /s answers it with about 1 cm of formation error at a 1 m/s limit)
HELD_SHARE = 0.01


@resolved_fields
class FilterState(NamedTuple):
    """What the safety filter did in one step.

    Attributes:
        active: it changed at least one platform's command.
        barriers: the barriers near enough to be checked this step.
        min_barrier: the smallest barrier value ``h`` this step [m] (inf: none near).
        change: the largest change of a command, relative to its velocity limit.
        robots: the indices of the robots it held back: their commands changed by more
            than ``HELD_SHARE`` of a velocity limit (the safety governor waits for them).

    """

    active: bool
    barriers: int
    min_barrier: float
    change: float
    robots: tuple[int, ...] = ()


class SafetyFilter:
    """Control barrier functions on the platforms' commands (module doc).

    Args:
        models: the robots' models, in formation order (footprints, platform kinds, limits).
        margin: extra clearance kept between footprints [m] (>= 0).
        rate: the barriers' decay rate [1/s] (> 0): a barrier h may shrink at most at
            ``rate * h`` per second.
        circles: the map's cylinders, rows ``(x [m], y [m], radius [m])``, or None.
        boxes: the map's boxes, rows ``(x [m], y [m], yaw [rad], size_x [m], size_y [m])``, or
            None. (Every obstacle of the map, low or tall: a footprint must not enter any.)
        response_s: the time the platforms' velocities take to follow a command [s] (>= 0):
            a barrier is taken smaller by the distance the measured closing speed covers in it.

    """

    def __init__(self, models: Sequence[MobileManipulator], margin: float = DEFAULT_MARGIN_M,
                 rate: float = 1.0, circles: np.ndarray | None = None,
                 boxes: np.ndarray | None = None, response_s: float = 0.3) -> None:
        models = list(models)
        if len(models) < 2:
            raise ControlError(f"the safety filter needs at least 2 robots, got {len(models)}")
        self.margin = real_positive("filter_margin", margin, allow_zero=True)
        self.rate = real_positive("filter_rate", rate)
        self.response_s = real_positive("filter_response_s", response_s, allow_zero=True)
        self.n = len(models)
        self.radii = np.array([m.footprint_radius for m in models], dtype=float)
        self.omni = np.array([m.platform.kind == "omni" for m in models])
        #: per robot, the mobility indices of its translational commands and their limits
        self.cols = [(0, 1) if o else (0,) for o in self.omni]
        #: per robot: the mobility index its yaw rate is read from (a car-like one's speed),
        #: and the yaw rate per unit of it (tan(max_steer) / wheelbase [1/m] for a car-like one)
        self._yaw_col = [0 if m.platform.kind == "carlike" else (2 if o else 1)
                         for m, o in zip(models, self.omni, strict=True)]
        self._yaw_scale = np.array([math.tan(m.platform.max_steer) / m.platform.wheelbase
                                    if m.platform.kind == "carlike" else 1.0 for m in models])
        self.limits = [np.asarray(m.velocity_limit, dtype=float)[list(c)]
                       for m, c in zip(models, self.cols, strict=True)]
        # the fastest closing speed of two platforms, and of one with an obstacle [m/s]
        speed = np.array([float(np.hypot(*lim)) if len(lim) == 2 else float(lim[0])
                          for lim in self.limits])
        self._speed = speed
        self._everyone = np.ones(self.n, dtype=bool)
        self._no_braking = np.full((self.n, 2), np.inf)
        self._reach_pair = (2.0 * float(speed.max())) / self.rate
        self._reach_obstacle = float(speed.max()) / self.rate
        circ = _rows(circles, 3, "circles")
        box = _rows(boxes, 5, "boxes")
        if np.any(circ[:, 2] <= 0) or np.any(box[:, 3:] <= 0):
            raise ControlError("safety filter: obstacle radii and sizes must be > 0 m")
        self._circles = np.ascontiguousarray(circ)
        # boxes as (x, y, cos yaw, sin yaw, half size x, half size y)
        self._boxes = np.ascontiguousarray(np.column_stack(
            [box[:, :2], np.cos(box[:, 2]), np.sin(box[:, 2]), box[:, 3:5] / 2]))
        n = self.n
        #: per robot, what the kernel reads of it: footprint radius [m], omni (1) or not (0),
        #: yaw rate per unit of its yaw entry, fastest speed [m/s], the entry of v its yaw rate
        #: comes from, then the kernel's scratch (:func:`_barrier_rows`)
        self._robot = np.column_stack([self.radii, self.omni.astype(float), self._yaw_scale,
                                       speed, np.array(self._yaw_col, dtype=float),
                                       np.zeros((n, 6))])
        # the list form's inputs in the team form: (x, y, yaw), the commands and velocities
        # (up to the entries the filter reads: the translation and the yaw rate's)
        self._q3 = np.zeros((n, 3))
        self._vc3 = np.zeros((n, 3))
        self._v3 = np.zeros((n, 3))
        self._v0 = np.zeros((n, 3))  # at rest: no lag to allow for
        # per robot, what the next step needs of this one (:func:`_remember`): the
        # translational command sent (2, NaN: none yet), the velocity measured (2), and the
        # largest departures of the measured velocity from its command (what no servo lag
        # explains), fading: ahead (2, >= 0) and behind (2, <= 0)
        self._memory = np.zeros((n, 8))
        self._no_speed = np.tile(np.array([-math.inf, math.inf]), (n, 1))
        rows = n * (n - 1) // 2 + n * (len(circ) + len(box))
        #: per barrier row: robot i, robot j (-1: none), i's and j's coefficients, h
        self._rows = np.zeros((rows, 7))
        self.reset()

    def reset(self) -> None:
        """Counters back to zero; the velocities' departures from their commands forgotten."""
        self.active_steps = 0  #: steps in which a command was changed
        self.fallbacks = 0  #: steps the QP failed and the involved platforms were stopped
        self.max_change = 0.0  #: largest change of a command, relative to its limit
        self.min_barrier = math.inf  #: smallest barrier value seen [m]
        self._memory[:] = 0.0
        self._memory[:, :4] = np.nan

    # ------------------------------------------------------------------ the step
    def filter(self, q: Sequence[np.ndarray], v_c: Sequence[np.ndarray | None],
               v: Sequence[np.ndarray] | None = None,
               own: Sequence[int] | None = None,
               braking: np.ndarray | None = None,
               dt: float | None = None,
               speed: np.ndarray | None = None) -> tuple[list[np.ndarray], FilterState]:
        """The commands with every platform's translation made safe.

        Args:
            q: per robot, the measured configuration (x, y, yaw first).
            v_c: per robot, the kinematic command (nv,), mobman's mobility order (None for a
                robot outside ``own``).
            v: per robot, the measured mobility velocity (nv,), or None: at rest (no lag to
                allow for).
            own: the robots whose commands this filter decides (None: every robot, the
                team-level filter). The decentralised form of the barrier certificates: a
                barrier between a robot of ``own`` and a team-mate outside it, whose command
                is not known here, is kept by each side for its share of it (``h_ij``
                shrinking at most at ``rate * share_i * h_ij`` through robot i's command;
                ``share_i``: robot i's measured closing speed plus ``SHARE_FLOOR`` times its
                speed limit, over the pair's sum), so the two sides' filters together keep the
                pair's barrier; obstacles for the robots of
                ``own`` only. With ``own`` every robot it is the team-level filter exactly.
            braking: (n, 2) per robot the largest deceleration [m/s^2] its commands may ask
                of it moving forward and moving backward (a car-like platform's tip-over
                bounds, :class:`mobman.control.tip_over.TipOverEnvelope`), or None: the servo
                lag alone. A barrier is then taken smaller by the braking distance
                ``c^2 / (2 a)`` of each platform's worst closing speed ``c`` too.
            dt: the time since the previous call [s], or None: a departure of a measured
                velocity from its command (module doc) counts for this step only, else it is
                remembered, fading with the time constant ``response_s``.
            speed: (n, 2) per robot the lowest and highest forward speed [m/s] its command can
                be given this step (a car-like platform's tip-over bounds on the speed and its
                change, :attr:`mobman.control.tip_over.TipOverEnvelope.speed_range`), or
                None: its velocity limits. The barriers are checked with the commands
                bounded so, and the filter's own commands stay within it: a platform that
                cannot speed up this step is not asked to make room by speeding up.

        Returns:
            ``(commands, state)``: the same list entries (the same arrays) for the robots it
            leaves alone, new arrays for those it changes; :class:`FilterState`.

        """
        n = self.n
        if own is None:
            mask = self._everyone
        else:
            mask = np.zeros(n, dtype=bool)
            mask[list(own)] = True
        q3, vc3 = self._q3, self._vc3
        cols = self._yaw_col
        for i in range(n):
            qi, ci = q[i], v_c[i]
            q3[i, 0], q3[i, 1], q3[i, 2] = qi[0], qi[1], qi[2]
            if mask[i]:  # the entries the kernel reads: the translation and the yaw rate's
                vc3[i, 0], vc3[i, 1], vc3[i, cols[i]] = ci[0], ci[1], ci[cols[i]]
        if v is None:
            v3 = self._v0
        else:
            v3 = self._v3
            for i in range(n):
                vi = v[i]
                v3[i, 0], v3[i, 1], v3[i, cols[i]] = vi[0], vi[1], vi[cols[i]]
        return self._filtered(q3, v3, vc3, v_c, mask, braking, dt, speed)

    def filter_team(self, Q: np.ndarray, V: np.ndarray, VC: np.ndarray, v_c: list[np.ndarray],
                    braking: np.ndarray | None = None, dt: float | None = None,
                    speed: np.ndarray | None = None) -> tuple[list[np.ndarray], FilterState]:
        """:meth:`filter` of every robot (the team-level filter) on the team's rows: ``Q``
        (n, >= 3) the measured configurations, ``V`` the measured velocities and ``VC`` the
        kinematic commands, (n, >= 3) or (n, nv) float64, row i robot i's (entries beyond a
        robot's own are not read), and ``v_c`` the same commands as per-robot arrays (what it
        returns for the robots it leaves alone).
        """
        return self._filtered(Q, V, VC, v_c, self._everyone, braking, dt, speed)

    def _filtered(self, Q: np.ndarray, V: np.ndarray, VC: np.ndarray, v_c: Sequence,
                  mask: np.ndarray, braking: np.ndarray | None, dt: float | None,
                  speed: np.ndarray | None) -> tuple[list, FilterState]:
        """The filter on team-shaped inputs (:meth:`filter_team`), robots outside ``mask``
        seen by their measurement only.
        """
        response = self.response_s
        decay = 0.0 if dt is None or response == 0.0 else math.exp(-float(dt) / response)
        count, violated, hmin = _barrier_rows(
            Q, V, VC, self._robot, self.margin, self.rate, response, self._reach_pair,
            self._reach_obstacle, self._circles, self._boxes, self._rows, mask,
            self._no_braking if braking is None else braking, self._memory,
            self._no_speed if speed is None else speed, decay)
        if count and hmin < self.min_barrier:  # min(min_barrier, hmin), without the call
            self.min_barrier = hmin
        if not violated:
            return list(v_c), _named(FilterState, (False, count, hmin, 0.0, ()))
        return self._resolved(v_c, count, hmin, speed)

    def _resolved(self, v_c: Sequence, count: int, hmin: float,
                  speed: np.ndarray | None) -> tuple[list, FilterState]:
        """The commands of a step in which a barrier would be violated: the QP of the module
        doc over the robots of the ``count`` barrier rows the kernel wrote (``hmin``: the
        smallest barrier value).
        """
        R = self._rows
        zc = self._robot[:, 7:9]  # the translational commands the kernel read (bounded)
        ri, rj = R[:count, 0].astype(np.int64), R[:count, 1].astype(np.int64)
        ai, aj, hr = R[:, 2:4], R[:, 4:6], R[:, 6]
        rows = []
        for r in range(count):
            i, j = int(ri[r]), int(rj[r])
            terms = [(i, ai[r, : len(self.cols[i])].copy())]
            if j >= 0:
                terms.append((j, aj[r, : len(self.cols[j])].copy()))
            rows.append((float(hr[r]), terms))
        involved = {i for _, terms in rows for i, _ in terms}
        z_c = {i: zc[i, : len(self.cols[i])].copy() for i in involved}
        z = self._solve(rows, z_c, speed)
        for i, zi in z.items():  # what is sent, for the next step's departures
            self._memory[i, : len(zi)] = zi
        out = list(v_c)
        change = 0.0
        held = []
        for i, zi in sorted(z.items()):
            vi = np.array(v_c[i], dtype=float)
            cols = list(self.cols[i])
            if np.array_equal(zi, vi[cols]):
                continue
            vi[cols] = zi
            out[i] = vi
            # the filter's own change, beyond bounding the command to its speed range
            share = float(np.max(np.abs(zi - z_c[i]) / self.limits[i]))
            change = max(change, share)
            if share > HELD_SHARE:
                held.append(i)
        if all(a is b for a, b in zip(out, v_c, strict=True)):  # held within round-off
            return out, _named(FilterState, (False, count, hmin, 0.0, ()))
        self.active_steps += 1
        self.max_change = max(self.max_change, change)
        return out, FilterState(True, count, hmin, change, tuple(held))

    def _solve(self, rows: list, z_c: dict[int, np.ndarray],
               speed: np.ndarray | None = None) -> dict[int, np.ndarray]:
        """The QP of the module doc over the robots in ``z_c``, each forward speed within
        ``speed`` (:meth:`filter`) too.
        """
        import daqp

        robots = sorted(z_c)
        offset, k = {}, 0
        for i in robots:
            offset[i] = k
            k += len(self.cols[i])
        m = len(rows)
        nz = k
        w = np.concatenate([1.0 / self.limits[i] ** 2 for i in robots])
        zc = np.concatenate([z_c[i] for i in robots])
        A = np.zeros((m, nz))
        bl = np.empty(m)
        for r, (h, terms) in enumerate(rows):
            for i, a in terms:
                A[r, offset[i] : offset[i] + len(a)] += a
            bl[r] = -self.rate * h
        lim = np.concatenate([self.limits[i] for i in robots])
        low = -lim
        if speed is not None:
            for i in robots:
                k0 = offset[i]
                low[k0] = max(low[k0], min(speed[i, 0], lim[k0]))
                lim[k0] = min(lim[k0], max(speed[i, 1], low[k0]))
        big = 1e30
        # the barriers as hard constraints; infeasible only once a barrier is violated (h < 0):
        # then each gets a slack of large weight, the least violation
        x, _, flag, _ = daqp.solve(np.diag(2.0 * w), -2.0 * w * zc, A,
                                   np.concatenate([lim, np.full(m, big)]),
                                   np.concatenate([low, bl]), np.zeros(nz + m, dtype=np.int32))
        if flag < 1:
            H = np.diag(np.concatenate([2.0 * w, np.full(m, 2.0 * SLACK_WEIGHT * w.max())]))
            f = np.concatenate([-2.0 * w * zc, np.zeros(m)])
            x, _, flag, _ = daqp.solve(H, f, np.hstack([A, np.eye(m)]),
                                       np.concatenate([lim, np.full(2 * m, big)]),
                                       np.concatenate([low, np.zeros(m), bl]),
                                       np.zeros(nz + 2 * m, dtype=np.int32))
        if flag < 1 or not np.all(np.isfinite(x)):
            self.fallbacks += 1  # stop every involved platform's translation: always safe
            x = np.zeros(nz)
        x = np.clip(x[:nz], low, lim)
        # a command the solver returns within its round-off is the command itself: the robot
        # was not held back (the governor waits for the robots the filter holds)
        scale = np.concatenate([self.limits[i] for i in robots])
        x = np.where(np.abs(x - zc) <= ROUNDOFF * scale, zc, x)
        return {i: x[offset[i] : offset[i] + len(self.cols[i])] for i in robots}


@jit
def _worst_closing(n0: float, n1: float, c: float, s: float, omni: bool, z0: float,
                   z1: float, turn: float) -> float:
    """The fastest a platform moving at its measured commands ``(z0, z1)`` (heading cos, sin
    ``c, s``) closes along ``-n``, with its velocity turned by up to ``turn`` [rad].
    """
    vx = c * z0 - s * z1 if omni else c * z0
    vy = s * z0 + c * z1 if omni else s * z0
    speed = math.hypot(vx, vy)
    if speed == 0.0:
        return 0.0
    cos_phi = min(max(-(n0 * vx + n1 * vy) / speed, -1.0), 1.0)
    return speed * math.cos(max(math.acos(cos_phi) - turn, 0.0))


@jit
def _departures(zm: np.ndarray, memory: np.ndarray, decay: float) -> None:
    """Per robot and translational command, the measured velocity's departures from the
    command (module doc), ahead of it and behind it apart: where the distance of the measured
    velocity ``zm`` from the command sent at the previous step grew since the previous
    measurement (``memory[:, :4]``, :func:`_remember`), that distance (signed), else 0;
    ``memory[:, 4 + c]`` (ahead) and ``memory[:, 6 + c]`` (behind) keep the larger of it and
    what they held times ``decay``.
    """
    for i in range(zm.shape[0]):
        for c in range(2):
            e = zm[i, c] - memory[i, c]
            if not abs(e) > abs(memory[i, 2 + c] - memory[i, c]):  # not grown (or NaN)
                e = 0.0
            memory[i, 4 + c] = max(memory[i, 4 + c] * decay, e)
            memory[i, 6 + c] = min(memory[i, 6 + c] * decay, e)


@jit
def _push(a0: float, a1: float, memory: np.ndarray, i: int) -> float:
    """The fastest robot ``i``'s departures (:func:`_departures`) close a barrier whose row on
    its commands is ``(a0, a1)`` [m/s] (<= 0).
    """
    return (min(0.0, a0 * memory[i, 4], a0 * memory[i, 6])
            + min(0.0, a1 * memory[i, 5], a1 * memory[i, 7]))


@jit
def _remember(zc: np.ndarray, zm: np.ndarray, memory: np.ndarray, own: np.ndarray) -> None:
    """Keeps this step's commands ``zc`` (of the robots in ``own``; NaN for the others) and
    measured velocities ``zm`` for the next step's :func:`_departures`.
    """
    for i in range(zc.shape[0]):
        for c in range(2):
            memory[i, c] = zc[i, c] if own[i] else np.nan
            memory[i, 2 + c] = zm[i, c]


@jit
def _braking_distance(closing: float, u: float, braking: np.ndarray) -> float:
    """``closing^2 / (2 a)`` [m], ``a`` the deceleration ``braking`` allows moving forward
    (``u >= 0``) or backward; 0 when it is unbounded or the platform is not closing in.
    """
    a = braking[0] if u >= 0.0 else braking[1]
    if closing <= 0.0 or math.isinf(a):
        return 0.0
    return closing * closing / (2.0 * a)


def _rows(values: np.ndarray | None, width: int, name: str) -> np.ndarray:
    """``values`` as a finite (m, width) float array (m = 0 for None)."""
    if values is None:
        return np.zeros((0, width))
    a = np.asarray(values, dtype=float).reshape(-1, width) if np.size(values) else \
        np.zeros((0, width))
    if not np.all(np.isfinite(a)):
        raise ControlError(f"safety filter: {name} must be finite")
    return a


@jit
def _platform_row(n0: float, n1: float, c: float, s: float, omni: bool) -> tuple[float, float]:
    """``n^T J``: the rate of a distance along the unit vector n per translational command."""
    return n0 * c + n1 * s, ((-n0 * s + n1 * c) if omni else 0.0)


@jit
def _barrier_rows(Q, V, VC, robot, margin, rate, response, reach_pair, reach_obstacle,
                  circles, boxes, R, own, braking, memory, speed_range, decay):
    """Every barrier near enough to matter, into the rows of ``R``: robot i, robot j (-1: an
    obstacle, or a team-mate outside ``own``), their coefficients on the commands (2 each),
    the value ``h`` less the way the worst closing speed (the measured velocities turned by as
    much as the larger of the measured and commanded yaw rates, ``yaw_scale * |yaw entry|``,
    turns them in ``response`` s) covers in ``response`` s (for a team-mate outside ``own``:
    the own robot's share of it, by the closing speeds plus ``SHARE_FLOOR`` of the speed
    limits, the turn from the measured yaw rates only, which both sides know, so that the two
    shares add up to the pair's barrier), and less the braking distances ``c^2 / (2 a)`` at the
    ``braking`` decelerations (inf: none), and less the closing part of the measured
    departures from the commands over ``rate`` (:func:`_departures` with ``memory`` and
    ``decay``, then :func:`_remember`); the commands first bounded to the forward
    ``speed_range``; returns ``(count, violated, min h)``.

    ``Q`` row i: robot i's (x, y, yaw, ...); ``V``, ``VC``: its measured velocities and
    commands (a robot outside ``own``: its command is not read, taken zero); ``robot`` row i:
    radius, omni, yaw scale, speed limit, the yaw entry's index, then scratch (the turns
    from the measured and commanded and from the measured yaw rates, the translational
    commands and measured velocities).
    """
    n = Q.shape[0]
    for i in range(n):
        omni_i = robot[i, 1] != 0.0
        c = int(robot[i, 4])
        if own[i]:
            z0, z1, z2 = VC[i, 0], VC[i, 1] if omni_i else 0.0, VC[i, c]
            z0 = min(max(z0, speed_range[i, 0]), speed_range[i, 1])
        else:
            z0, z1, z2 = 0.0, 0.0, 0.0
        m0, m1, m2 = V[i, 0], V[i, 1] if omni_i else 0.0, V[i, c]
        robot[i, 5] = min(response * robot[i, 2] * max(abs(m2), abs(z2)), math.pi)
        robot[i, 6] = min(response * robot[i, 2] * abs(m2), math.pi)
        robot[i, 7], robot[i, 8], robot[i, 9], robot[i, 10] = z0, z1, m0, m1
    _departures(robot[:, 9:11], memory, decay)
    count = 0
    violated = False
    hmin = np.inf
    for i in range(n):
        ci, si = math.cos(Q[i, 2]), math.sin(Q[i, 2])
        omni_i = robot[i, 1] != 0.0
        for j in range(i + 1, n):
            if not (own[i] or own[j]):
                continue
            omni_j = robot[j, 1] != 0.0
            dx, dy = Q[i, 0] - Q[j, 0], Q[i, 1] - Q[j, 1]
            dist = math.hypot(dx, dy)
            gap = dist - robot[i, 0] - robot[j, 0] - margin
            if gap >= reach_pair or dist <= 0.0:
                continue
            n0, n1 = dx / dist, dy / dist
            cj, sj = math.cos(Q[j, 2]), math.sin(Q[j, 2])
            ai0, ai1 = _platform_row(n0, n1, ci, si, omni_i)
            aj0, aj1 = _platform_row(-n0, -n1, cj, sj, omni_j)
            both = own[i] and own[j]
            close_i = _worst_closing(n0, n1, ci, si, omni_i, robot[i, 9], robot[i, 10],
                                     robot[i, 5] if both else robot[i, 6])
            close_j = _worst_closing(-n0, -n1, cj, sj, omni_j, robot[j, 9], robot[j, 10],
                                     robot[j, 5] if both else robot[j, 6])
            h = gap - response * max(0.0, close_i + close_j)
            h -= _braking_distance(close_i, V[i, 0], braking[i])
            h -= _braking_distance(close_j, V[j, 0], braking[j])
            hmin = min(hmin, h)
            # the closing the measured departures of each side add [m/s]
            push_i = _push(ai0, ai1, memory, i)
            push_j = _push(aj0, aj1, memory, j)
            if both:
                cmd = (ai0 * robot[i, 7] + ai1 * robot[i, 8]
                       + aj0 * robot[j, 7] + aj1 * robot[j, 8])
                h += (push_i + push_j) / rate
                k = i
                rj = j
            else:  # the own robot's share; its row in the first slot
                k = i if own[i] else j
                wi = max(0.0, close_i)
                wj = max(0.0, close_j)
                wi += SHARE_FLOOR * robot[i, 3]
                wj += SHARE_FLOOR * robot[j, 3]
                share = (wi if k == i else wj) / (wi + wj)
                if k == j:
                    ai0, ai1 = aj0, aj1
                aj0, aj1 = 0.0, 0.0
                h = share * h + (push_i if k == i else push_j) / rate
                cmd = ai0 * robot[k, 7] + ai1 * robot[k, 8]
                rj = -1
            _row(R, count, k, rj, ai0, ai1, aj0, aj1, h)
            violated = violated or cmd < -rate * h
            count += 1
        if not own[i]:
            continue
        r = robot[i, 0] + margin
        for k in range(circles.shape[0] + boxes.shape[0]):
            if k < circles.shape[0]:
                dx, dy = Q[i, 0] - circles[k, 0], Q[i, 1] - circles[k, 1]
                dist = math.hypot(dx, dy)
                gap = dist - circles[k, 2] - r
                if gap >= reach_obstacle or dist <= 0.0:
                    continue
                g0, g1 = dx / dist, dy / dist
            else:
                b = k - circles.shape[0]
                dx, dy = Q[i, 0] - boxes[b, 0], Q[i, 1] - boxes[b, 1]
                co, so = boxes[b, 2], boxes[b, 3]
                lx, ly = co * dx + so * dy, -so * dx + co * dy
                ex, ey = abs(lx) - boxes[b, 4], abs(ly) - boxes[b, 5]
                if ex > 0.0 or ey > 0.0:  # outside: toward the nearest point of the box
                    px, py = max(ex, 0.0), max(ey, 0.0)
                    sd = math.hypot(px, py)
                    lgx = px / sd * (1.0 if lx >= 0.0 else -1.0)
                    lgy = py / sd * (1.0 if ly >= 0.0 else -1.0)
                elif ex > ey:  # inside: out through the nearest face
                    sd, lgx, lgy = ex, (1.0 if lx >= 0.0 else -1.0), 0.0
                else:
                    sd, lgx, lgy = ey, 0.0, (1.0 if ly >= 0.0 else -1.0)
                gap = sd - r
                if gap >= reach_obstacle:
                    continue
                g0, g1 = co * lgx - so * lgy, so * lgx + co * lgy
            ai0, ai1 = _platform_row(g0, g1, ci, si, omni_i)
            closing = _worst_closing(g0, g1, ci, si, omni_i, robot[i, 9], robot[i, 10],
                                     robot[i, 5])
            h = gap - response * max(0.0, closing)
            h -= _braking_distance(closing, V[i, 0], braking[i])
            hmin = min(hmin, h)
            h += _push(ai0, ai1, memory, i) / rate
            cmd = ai0 * robot[i, 7] + ai1 * robot[i, 8]
            _row(R, count, i, -1, ai0, ai1, 0.0, 0.0, h)
            violated = violated or cmd < -rate * h
            count += 1
    _remember(robot[:, 7:9], robot[:, 9:11], memory, own)
    return count, violated, hmin


@jit
def _row(R, r, i, j, ai0, ai1, aj0, aj1, h) -> None:
    """Barrier row r: robots i, j (-1: none), i's and j's coefficients, the value h."""
    R[r, 0], R[r, 1] = i, j
    R[r, 2], R[r, 3], R[r, 4], R[r, 5], R[r, 6] = ai0, ai1, aj0, aj1, h
