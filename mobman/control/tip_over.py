"""The tip-over envelope: every car-like platform's commands bounded by what its wheels hold.

It acts on the kinematic commands after the safety filter and before the dynamic compensation
(eq. 20), in :meth:`mobman.control.team.TeamController.step` and in the envelope supervisor's
controlled stop, so that no layer above it (the kinematic law, the QP, the safety filter, the
stop) can ask a platform for more. Per car-like robot and step, from its measured configuration
and velocity:

1. the tip-over limits of its wheels' support polygon with its centre of mass in the current
   configuration (:func:`mobman.robots.stability.tip_over_limits`, with
   :data:`SAFETY_FACTOR`): the lateral acceleration ``a_lat`` it holds with ``a_x = 0``, of
   which :data:`LATERAL_SHARE` is given to turning; the forward and backward accelerations
   ``[a_lo, a_hi]`` the polygon holds with that lateral acceleration at its worst;
2. the steering rate: at most what keeps the yaw acceleration it gives the centre of mass,
   ``|x_c| u_max phi_dot / (L cos^2(max_steer))`` at the offset ``x_c`` of the centre of mass
   ahead of the axle, within half of ``a_turn``: the lateral budget less the share the same
   offset takes when the platform speeds up at full lock,
   ``|x_c| max(a_hi, -a_lo) tan(max_steer) / L``;
3. the speed: the centripetal acceleration of the rear axle, ``u omega = u^2 tan|phi| / L``,
   at most ``a_cent``: ``a_turn`` less what the steering rate's bound takes;
4. the speed's change: ``u_c`` moves from the previous step's bounded command by at most
   ``a_hi dt`` forward and ``-a_lo dt`` backward (a speed-up at full servo effort lifts a
   tricycle's front wheel: its centre of mass is close above the rear axle);
5. a steering angle that would raise the centripetal acceleration at the larger of the
   measured and commanded speeds beyond ``a_cent`` within the step is not turned further.

The range of forward speeds steps 3 and 4 let through this step is
:attr:`TipOverEnvelope.speed_range`: the safety filter counts on no more.

Unicycle and omnidirectional platforms pass unchanged. A command within every bound passes
unchanged, bit for bit (the same array).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from mobman.jit import jit
from mobman.robots.model import MobileManipulator
from mobman.robots.stability import GRAVITY_M_S2, edge_normals, support_polygon

__all__ = ["LATERAL_SHARE", "SAFETY_FACTOR", "TipOverEnvelope"]

#: the tip-over limits are those of the support polygon shrunk by this factor about the centre
#: of mass: it covers the servo's overshoot of a ramped command (measured 1.34 times the ramp's
#: acceleration on MuJoCo) and the robot's own flexing
SAFETY_FACTOR = 2.0
#: the share of the lateral acceleration the polygon holds that is given to turning; the rest
#: is kept for the forward and backward accelerations that come with it
LATERAL_SHARE = 0.5


class TipOverEnvelope:
    """Bounds the car-like robots' commands (module doc).

    Args:
        models: the robots' models, in formation order.
        safety_factor: :data:`SAFETY_FACTOR` (> 0).

    Attributes:
        robots: the indices of the car-like robots it bounds.
        active_steps: control steps in which it changed a command.
        max_lateral_ratio: the largest measured ``u^2 tan(phi) / L`` over its bound ``a_cent``
            seen (a measure, not the bound: it is below 1 while the bound holds).

    """

    def __init__(self, models: Sequence[MobileManipulator],
                 safety_factor: float = SAFETY_FACTOR) -> None:
        self.models = list(models)
        self.safety_factor = float(safety_factor)
        self.robots = [i for i, m in enumerate(self.models) if m.platform.kind == "carlike"]
        self._data = {i: self.models[i].model.createData() for i in self.robots}
        self._qbuf = {i: np.zeros(self.models[i].nq) for i in self.robots}
        self._const = {}
        for i in self.robots:
            m = self.models[i]
            normals, offsets = edge_normals(support_polygon(m))
            self._const[i] = (np.ascontiguousarray(normals), np.ascontiguousarray(offsets),
                              float(m.platform.wheelbase), float(m.platform.max_steer),
                              float(m.velocity_limit[0]), float(m.velocity_limit[1]))
        self._prev = {i: math.nan for i in self.robots}
        self._edge = {i: np.empty(len(self._const[i][1])) for i in self.robots}  # scratch
        #: per robot, the largest deceleration [m/s^2] its commands may ask moving forward
        #: and moving backward (inf: unbounded), as of the last :meth:`update`; the safety
        #: filter allows for the braking distances
        self.braking = np.full((len(self.models), 2), math.inf)
        #: per robot, the forward speeds [m/s] ``(lowest, highest)`` a command can be given
        #: this step (what :meth:`apply` lets through: the centripetal bound and the speed's
        #: change), as of the last :meth:`update` with the velocities; +-inf: unbounded
        self.speed_range = np.tile(np.array([-math.inf, math.inf]), (len(self.models), 1))
        self._lim: dict[int, tuple[float, float, float, float, float]] = {}
        self._fresh = False
        self.reset()

    def reset(self) -> None:
        """Counters back to zero; the next step starts from the measured speeds."""
        self.active_steps = 0
        self.max_lateral_ratio = 0.0
        for i in self.robots:
            self._prev[i] = math.nan

    def limits(self, i: int, q: np.ndarray) -> tuple[float, float, float, float, float]:
        """Robot ``i``'s bounds in configuration ``q``: ``(a_cent [m/s^2], a_lo, a_hi [m/s^2],
        x_c [m], largest steering rate [rad/s])`` (module doc).
        """
        qb = self._qbuf[i]
        qb[:] = q
        qb[:3] = 0.0  # the platform frame
        com = pin.centerOfMass(self.models[i].model, self._data[i], qb)
        normals, offsets, L, max_steer, u_max, steer_max = self._const[i]
        return _bounds(com, normals, offsets, self._edge[i], self.safety_factor, L, max_steer,
                       u_max, steer_max)

    def update(self, q: Sequence[np.ndarray], v: Sequence[np.ndarray] | None = None,
               dt: float | None = None) -> None:
        """Every car-like robot's bounds in its measured configuration ``q`` (for the next
        :meth:`apply`), and :attr:`braking`; with the measured velocities ``v`` and the control
        step ``dt`` [s], :attr:`speed_range` too.
        """
        for i in self.robots:
            lim = self.limits(i, q[i])
            self._lim[i] = lim
            self.braking[i, 0], self.braking[i, 1] = -lim[1], lim[2]
            if v is not None and dt is not None:
                prev = self._prev[i]
                if math.isnan(prev):
                    prev = float(v[i][0])
                L, max_steer = self._const[i][2], self._const[i][3]
                lo, hi = _speed_range(float(q[i][3]), prev, lim[0], lim[1], lim[2], L,
                                      max_steer, float(dt))
                self.speed_range[i, 0], self.speed_range[i, 1] = lo, hi
        self._fresh = True

    def apply(self, q: Sequence[np.ndarray], v: Sequence[np.ndarray],
              v_c: list[np.ndarray | None], dt: float) -> list[np.ndarray | None]:
        """The commands with every car-like robot's bounded: the same list entries for those it
        leaves alone (and None, a robot whose command another node decides), new arrays for
        those it changes. ``q``, ``v``: the measured configurations and velocities; ``dt``:
        the control step [s].
        """
        if not self.robots:
            return v_c
        if not self._fresh:
            self.update(q)
        self._fresh = False
        out = list(v_c)
        changed = False
        for i in self.robots:
            qi, vi, ci = q[i], v[i], v_c[i]
            if ci is None:  # a robot another node decides
                continue
            a_cent, a_lo, a_hi, _, steer_rate = self._lim[i]
            L, max_steer = self._const[i][2], self._const[i][3]
            prev = self._prev[i]
            if math.isnan(prev):
                prev = float(vi[0])
            u, w = _bound_command(float(ci[0]), float(ci[1]), float(vi[0]), float(qi[3]),
                                  prev, a_cent, a_lo, a_hi, steer_rate, L, max_steer,
                                  float(dt))
            self._prev[i] = u
            if a_cent > 0:
                ratio = float(vi[0]) ** 2 * abs(math.tan(float(qi[3]))) / L / a_cent
                self.max_lateral_ratio = max(self.max_lateral_ratio, ratio)
            if u != ci[0] or w != ci[1]:
                new = np.array(ci, dtype=float)
                new[0], new[1] = u, w
                out[i] = new
                changed = True
        if changed:
            self.active_steps += 1
        return out


@jit
def _bounds(com: np.ndarray, normals: np.ndarray, offsets: np.ndarray, bounds: np.ndarray,
            safety_factor: float, L: float, max_steer: float, u_max: float, steer_max: float
            ) -> tuple[float, float, float, float, float]:
    """``(a_cent, a_lo, a_hi, x_c, steering rate)`` of :meth:`TipOverEnvelope.limits` from the
    centre of mass ``com`` (platform frame) and the support polygon's inward edge normals and
    offsets (:func:`mobman.robots.stability.tip_over_limits`, inline); ``bounds``: a scratch
    row of one entry per edge.
    """
    m = normals.shape[0]
    h = max(com[2], 1e-9)
    for e in range(m):
        depth = normals[e, 0] * com[0] + normals[e, 1] * com[1] - offsets[e]
        bounds[e] = GRAVITY_M_S2 * max(depth, 0.0) / (safety_factor * h)
    lateral = math.inf  # the largest |a_y| with a_x = 0, either way
    for e in range(m):
        ny = abs(normals[e, 1])
        if ny > 1e-12:
            lateral = min(lateral, bounds[e] / ny)
    a_lat = LATERAL_SHARE * lateral
    hi, lo = math.inf, -math.inf
    for e in range(m):
        nx = normals[e, 0]
        room = max(bounds[e] - abs(normals[e, 1]) * a_lat, 0.0)
        if nx > 1e-12:
            hi = min(hi, room / nx)
        elif nx < -1e-12:
            lo = max(lo, room / nx)
    x_c = com[0]
    a_long = max(hi, -lo)
    a_turn = max(a_lat - abs(x_c) * a_long * math.tan(max_steer) / L, 0.0)
    # the yaw acceleration the steering rate gives the centre of mass, at most half of a_turn
    per_rate = abs(x_c) * u_max / (L * math.cos(max_steer) ** 2)  # [m/s^2 per rad/s]
    rate = steer_max if per_rate * steer_max <= 0.5 * a_turn else 0.5 * a_turn / per_rate
    return a_turn - per_rate * rate, lo, hi, x_c, rate


@jit
def _speed_range(phi: float, prev: float, a_cent: float, a_lo: float, a_hi: float, L: float,
                 max_steer: float, dt: float) -> tuple[float, float]:
    """The lowest and highest forward speed :func:`_bound_command` lets through [m/s] (its
    speed bounds are monotone in the commanded speed: the bounds of a command at -inf and
    at +inf).
    """
    t = math.tan(min(abs(phi), max_steer))
    top = math.sqrt(a_cent * L / t) if t > 0.0 else math.inf
    lo, hi = prev + a_lo * dt, prev + a_hi * dt
    return min(max(-top, lo), hi), min(max(top, lo), hi)


@jit
def _bound_command(u_c: float, w_c: float, u_m: float, phi: float, prev: float,
                   a_cent: float, a_lo: float, a_hi: float, steer_rate: float, L: float,
                   max_steer: float, dt: float) -> tuple[float, float]:
    """One car-like robot's ``(u, steering rate)`` within the envelope (module doc)."""
    u, w = u_c, w_c
    t = math.tan(min(abs(phi), max_steer))
    if t > 0.0:  # the centripetal acceleration at the measured steering angle
        u_top = math.sqrt(a_cent * L / t)
        u = min(max(u, -u_top), u_top)
    u = min(max(u, prev + a_lo * dt), prev + a_hi * dt)  # the speed's change
    w = min(max(w, -steer_rate), steer_rate)
    fast = max(abs(u_m), abs(u))
    if fast > 0.0 and w * phi >= 0.0 and w != 0.0:  # turning further: not beyond the speed's
        grow = math.atan(a_cent * L / (fast * fast))  # largest steering angle
        room = max(grow - abs(phi), 0.0) / dt
        w = min(max(w, -room), room)
    return u, w
