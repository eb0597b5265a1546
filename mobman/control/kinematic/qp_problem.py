"""The QP of one control step of :class:`mobman.control.kinematic.qp.QPController`, built in place.

Variables ``x = [v (nv), s (n_eq)]``; cost ``0.5 x^T P x + q^T x`` with the task and the
secondary term of eq. 13 (:func:`fill_task_and_box`); equality rows ``J v + s = xdot_ref``
(equality variant); the box ``lb <= v <= ub`` of the velocity, position-over-the-step and
acceleration limits; velocity-damper rows ``-grad @ v <= xi (d - d_s) / (d_i - d_s)``
(:meth:`QPData.set_dampers`). :class:`QPData` holds the preallocated arrays the solver
backends (:mod:`mobman.control.kinematic.backends`) read.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import qpsolvers

from mobman.control.kinematic.base import (
    PlatformConstraint,
    damping_lambda2,
    primary_velocity_impl,
    secondary_velocity_impl,
)
from mobman.control.kinematic.joint_limits import limited_coordinates
from mobman.errors import SolverError
from mobman.jit import jit
from mobman.robots.model import MobileManipulator

# the blocks of QPData.buffer, in order: P, q, Aeq, beq, the box [lb, ub], the damper rows G
# and h, then the step's inputs and by-products: [2 c W, velocity limits, acceleration
# limits], the position bounds on v, the two vectors of eq. 13 (r, s2), eq. 13's gains (as
# the pseudo-inverse packs them), the position-limited coordinates' bounds, and the scalars
# [rho cap, rho in use, c]
(_P, _QV, _AEQ, _BEQ, _BOX, _G, _H, _VEC, _POS, _R, _S2, _GAINS, _LIM_B, _SCALARS) = range(14)
# QPData.layout (int64): nv, n_eq, max dampers, the position-limited coordinates k, the gains'
# row length, the blocks' offsets, then the position-limited coordinates' (q, v) indices
_NV, _NEQ, _MD, _K, _NG = range(5)
_OFFSETS = 5
_LIM = _OFFSETS + 14


class QPData:
    """Preallocated QP data of one robot, refilled in place every step.

    Variables ``x = [v (nv), s (n_eq)]``. Cost ``0.5 x^T P x + q^T x``; equality rows
    ``Aeq x = beq`` (n_eq = 3 for the equality variant, 0 otherwise); box ``lb <= v <= ub``;
    damper rows ``G v <= h`` of which the first ``m_active`` are live (the others are zero rows
    with ``h = inf``).

    Every array is a view of one float64 ``buffer`` whose blocks ``layout`` (int64) gives, with
    the step's inputs the controller fills it from (``lim``: the (q, v) indices of the
    ``k = lim.shape[1]`` position-limited coordinates; :func:`fill_step`): a compiled call
    passes two arrays for all of it.
    """

    def __init__(self, nv: int, n_eq: int, max_dampers: int,
                 lim: np.ndarray | None = None) -> None:
        self.nv = nv
        self.n_eq = n_eq
        n = self.n = nv + n_eq
        self.md = max_dampers
        lim = np.zeros((2, 0), dtype=np.int64) if lim is None else lim
        k, ng = lim.shape[1], max(nv, 3)
        shapes = ((n, n), (n,), (n_eq, n), (n_eq,), (2, nv), (max_dampers, nv),
                  (max_dampers,), (3, nv), (2, k), (3,), (nv,), (6, ng), (2, k), (3,))
        sizes = [math.prod(sh) for sh in shapes]
        self.layout = np.zeros(_LIM + 2 * k, dtype=np.int64)
        self.layout[:_OFFSETS] = (nv, n_eq, max_dampers, k, ng)
        self.layout[_OFFSETS:_LIM] = np.concatenate(([0], np.cumsum(sizes)[:-1]))
        self.layout[_LIM:] = lim.reshape(-1)
        self.buffer = np.zeros(sum(sizes))
        offsets = self.layout[_OFFSETS:_LIM]
        views = [self.buffer[o : o + size].reshape(sh)
                 for o, size, sh in zip(offsets, sizes, shapes, strict=True)]
        (self.P, self.q, self.Aeq, self.beq, self.box, self.G, self.h, self.vec, self.pos,
         self.r, self.s2, self.gains, self.lim_b, self.scalars) = views
        self.Aeq[:, nv:] = np.eye(n_eq)
        self.lb, self.ub = self.box
        self.h[:] = np.inf
        self.m_active = 0
        self.P_changed = True

    def violation_and_gap(self, v: np.ndarray) -> tuple[float, float]:
        """:meth:`violation` and :meth:`slack` at v, in one pass (kernel
        :func:`violation_and_gap_impl`).
        """
        return violation_and_gap_impl(v, self.lb, self.ub, self.G, self.h, self.m_active)

    def violation(self, v: np.ndarray) -> float:
        """Largest violation of the box and damper constraints at v (equalities have slack)."""
        return self.violation_and_gap(v)[0]

    def slack(self, v: np.ndarray) -> float:
        """Smallest distance of v to a box bound or a live damper (> 0: none is active)."""
        return self.violation_and_gap(v)[1]

    def set_dampers(
        self, constraints: Sequence[PlatformConstraint], d_safe: float, d_influence: float,
        scale: float,
    ) -> None:
        """The damper rows ``-grad @ v <= scale (d - d_safe)`` of the constraints closer than
        ``d_influence`` (the ``md`` closest ones), ``scale = xi / (d_influence - d_safe)``.

        Raises:
            SolverError: a gradient whose length is not nv.

        """
        nv = self.nv
        m_old = self.m_active
        m = 0
        if constraints:
            live = [c for c in constraints if c.distance < d_influence]
            if len(live) > self.md:
                live.sort(key=lambda c: c.distance)
                live = live[: self.md]
            for c in live:
                grad = c.grad
                if len(grad) != nv:
                    raise SolverError(
                        f"PlatformConstraint.grad has {len(grad)} entries, expected nv={nv}"
                    )
                np.negative(grad, out=self.G[m])
                self.h[m] = scale * (c.distance - d_safe)
                m += 1
        if m < m_old:
            self.G[m:m_old] = 0.0
            self.h[m:m_old] = np.inf
        self.m_active = m

    def to_qpsolvers(self) -> qpsolvers.Problem:
        """The current data as a (freshly allocated) ``qpsolvers.Problem``.

        ``x = [v, s]``: the slack is unbounded (bounds +-inf); only live dampers appear in G.
        """
        nv, n, ne, m = self.nv, self.n, self.n_eq, self.m_active
        P = self.P.copy()
        lb = np.full(n, -np.inf)
        ub = np.full(n, np.inf)
        lb[:nv] = self.lb
        ub[:nv] = self.ub
        G = h = None
        if m:
            G = np.zeros((m, n))
            G[:, :nv] = self.G[:m]
            h = self.h[:m].copy()
        A = b = None
        if ne:
            A, b = self.Aeq.copy(), self.beq.copy()
        return qpsolvers.Problem(P, self.q.copy(), G, h, A, b, lb, ub)


def position_limits(robot: MobileManipulator, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """The position-limited coordinates moved 1:1 by one input (arm joints, car-like
    steering) and their bounds.

    Returns:
        ``(indices, bounds)``: (2, k) int64 rows ``[q index, v index]``, and (2, k) rows
        ``[lower + margin, upper - margin]`` (the margin at most half the range).

    """
    indices, bounds = limited_coordinates(robot)
    lo, hi = bounds[0], bounds[1]
    m_eff = np.minimum(margin, 0.5 * (hi - lo))
    return indices, np.array([lo + m_eff, hi - m_eff]).reshape(2, indices.shape[1])


#: status bits of :func:`fill_step`
FEASIBLE = 1
P_CHANGED = 2


@jit
def fill_step(J, h, h_d, h_d_dot, Lam, q, v, w, dt, equality, has_accel, tw2, buf,
              lay) -> int:
    """Kernel: this step's QP into the buffer of a :class:`QPData` (``buf``, ``lay``): the
    slack weight of the equality variant, ``rho = min(rho_cap, c / lambda^2)`` (rho_cap where
    eq. 12 does not damp, lambda^2 from the manipulability ``w``), in P's slack block when it
    changed, then :func:`fill_task_and_box` (the cost variant rewrites P every step).

    Returns the status bits ``FEASIBLE`` (the box bounds are compatible) and ``P_CHANGED``.
    """
    nv, n_eq, k, ng = lay[_NV], lay[_NEQ], lay[_K], lay[_NG]
    n = nv + n_eq
    o = lay[_OFFSETS:_LIM]
    P = buf[o[_P] : o[_P] + n * n].reshape((n, n))
    gains = buf[o[_GAINS] : o[_GAINS] + 6 * ng].reshape((6, ng))
    scalars = buf[o[_SCALARS] : o[_SCALARS] + 3]
    status = 0
    if equality:
        lam2 = damping_lambda2(w, gains[5, 0], gains[5, 1])
        rho = scalars[0] if lam2 <= 0 else min(scalars[0], scalars[2] / lam2)
        if rho != scalars[1]:
            scalars[1] = rho
            for i in range(n_eq):
                P[nv + i, nv + i] = 2.0 * rho
            status |= P_CHANGED
    else:
        status |= P_CHANGED
    lim = lay[_LIM : _LIM + 2 * k].reshape((2, k))
    if fill_task_and_box(
        J, h, h_d, h_d_dot, Lam, gains, buf[o[_VEC] : o[_VEC] + 3 * nv].reshape((3, nv)),
        equality, tw2, lim, buf[o[_LIM_B] : o[_LIM_B] + 2 * k].reshape((2, k)), q, v, dt,
        has_accel, P, buf[o[_QV] : o[_QV] + n], buf[o[_AEQ] : o[_AEQ] + n_eq * n].reshape(
            (n_eq, n)), buf[o[_BEQ] : o[_BEQ] + n_eq], buf[o[_BOX] : o[_BOX] + 2 * nv].reshape(
            (2, nv)), buf[o[_POS] : o[_POS] + 2 * k].reshape((2, k)), buf[o[_R] : o[_R] + 3],
        buf[o[_S2] : o[_S2] + nv],
    ):
        status |= FEASIBLE
    return status


@jit
def fill_task_and_box(J, h, h_d, h_d_dot, Lam, gains, vec, equality, tw2, lim, lim_b,
                      q, v, dt, has_accel, P, qv, Aeq, beq, box, pos, r, s2) -> bool:
    """Kernel: this step's task (eq. 13) and box into the QP data (no checks).

    ``gains``: eq. 13's gains packed as the pseudo-inverse's
    (:meth:`mobman.control.kinematic.pinv.PseudoInverseController.packed_gains`: K and L_K in
    the first 3 entries of rows 0 and 1, D and L_D in rows 2 and 3);
    ``vec`` = [2 c W, velocity limits, acceleration limits]; ``lim`` = the (q, v) indices of
    the position-limited coordinates, ``lim_b`` their bounds (:func:`position_limits`);
    ``box`` = [lb, ub] and ``pos`` = this step's position bounds on v (outputs); ``r``, ``s2``
    = the two vectors of eq. 13 (outputs). Equality variant: ``q_v = -2 c W s2``,
    ``Aeq[:, :nv] = J``, ``beq = r``; cost variant: ``P = tw2 J^T J + 2 c W``,
    ``q = -(tw2 J^T r + 2 c W s2)``. Box: velocity limits, position limits over the step
    clamped into the velocity limits, acceleration limits. Returns whether ``lb <= ub``
    everywhere.
    """
    Wc2, vmax, accel = vec[0], vec[1], vec[2]
    lb, ub = box[0], box[1]
    lim_q, lim_v, lim_lo, lim_hi = lim[0], lim[1], lim_b[0], lim_b[1]
    pos_lb, pos_ub = pos[0], pos[1]
    nv = J.shape[1]
    primary_velocity_impl(h, h_d, h_d_dot, gains[0, :3], gains[1, :3], r)
    secondary_velocity_impl(Lam, gains[2, :nv], gains[3, :nv], s2)
    if equality:
        for a in range(nv):
            qv[a] = -(Wc2[a] * s2[a])
            for i in range(3):
                Aeq[i, a] = J[i, a]
        for i in range(3):
            beq[i] = r[i]
    else:
        for a in range(nv):
            for b in range(nv):
                acc = 0.0
                for i in range(3):
                    acc += J[i, a] * J[i, b]
                P[a, b] = acc * tw2
            P[a, a] += Wc2[a]
            rj = 0.0
            for i in range(3):
                rj += r[i] * J[i, a]
            qv[a] = -(tw2 * rj + Wc2[a] * s2[a])
    for a in range(nv):
        lb[a] = -vmax[a]
        ub[a] = vmax[a]
    inv_dt = 1.0 / dt
    for k in range(lim_q.shape[0]):
        iq, iv = lim_q[k], lim_v[k]
        if not math.isfinite(q[iq]):
            return False  # no bound can be set: the caller falls back
        vm = vmax[iv]
        lo = (lim_lo[k] - q[iq]) * inv_dt
        hi = (lim_hi[k] - q[iq]) * inv_dt
        # clamped into the velocity limits: the box stays non-empty when q is outside
        pos_lb[k] = min(max(lo, -vm), vm)
        pos_ub[k] = min(max(hi, -vm), vm)
        lb[iv] = pos_lb[k]
        ub[iv] = pos_ub[k]
    if has_accel:
        for a in range(nv):
            if not math.isfinite(v[a]):
                return False
            step = accel[a] * dt
            lb[a] = max(lb[a], v[a] - step)
            ub[a] = min(ub[a], v[a] + step)
    for a in range(nv):
        if not lb[a] <= ub[a]:
            return False
    return True


@jit
def take_solution(x, out, buf, lay, m) -> tuple[float, float]:
    """The solver's v (the first nv entries of x) into ``out`` (nv,), then
    :func:`violation_and_gap_impl` at it against the box and the first m damper rows of a
    :class:`QPData` (``buf``, ``lay``).
    """
    nv, md = lay[_NV], lay[_MD]
    o = lay[_OFFSETS:_LIM]
    for a in range(out.shape[0]):
        out[a] = x[a]
    return violation_and_gap_impl(out, buf[o[_BOX] : o[_BOX] + nv],
                                  buf[o[_BOX] + nv : o[_BOX] + 2 * nv],
                                  buf[o[_G] : o[_G] + md * nv].reshape((md, nv)),
                                  buf[o[_H] : o[_H] + md], m)


@jit
def violation_and_gap_impl(v, lb, ub, G, h, m) -> tuple[float, float]:
    """Kernel of :meth:`QPData.violation_and_gap`: the largest violation of the box and the
    first m damper rows at v (>= 0; inf if v is not finite), and the smallest distance to any
    of them (> 0: none is active).
    """
    viol = 0.0
    gap = np.inf
    for a in range(v.shape[0]):
        if not math.isfinite(v[a]):
            return np.inf, -np.inf
        viol = max(viol, lb[a] - v[a], v[a] - ub[a])
        gap = min(gap, v[a] - lb[a], ub[a] - v[a])
    for k in range(m):
        acc = 0.0
        for a in range(v.shape[0]):
            acc += G[k, a] * v[a]
        viol = max(viol, acc - h[k])
        gap = min(gap, h[k] - acc)
    return viol, gap
