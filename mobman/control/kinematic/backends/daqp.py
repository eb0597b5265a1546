"""The DAQP backend: a persistent ``daqp.Model`` (dual active set), warm-started."""

from __future__ import annotations

from typing import Any

import numpy as np

from mobman.checks import own_method
from mobman.control.kinematic.backends.base import QPBackend
from mobman.control.kinematic.backends.daqp_c import (
    UPDATE_D,
    UPDATE_M,
    UPDATE_RINV,
    UPDATE_V,
    DirectQP,
    direct_interface,
)
from mobman.control.kinematic.qp_problem import (
    _AEQ,
    _BEQ,
    _BOX,
    _G,
    _H,
    _LIM,
    _OFFSETS,
    FEASIBLE,
    P_CHANGED,
    QPData,
    fill_step,
    take_solution,
)
from mobman.errors import SolverError
from mobman.jit import call_c_int, call_c_void, jit, load_int32

#: the update of every step (A, f, the bounds), and with the cost's factor
_UPDATE = UPDATE_M | UPDATE_V | UPDATE_D
_UPDATE_RINV = _UPDATE | UPDATE_RINV
#: DAQP's stand-in for an infinite bound
INF = 1e30
#: the flags of :func:`fill_and_solve`: the equality variant, acceleration limits, the cost
#: changed since the last solve; the live damper rows from bit ``FUSED_DAMPERS_SHIFT`` on
FUSED_EQUALITY, FUSED_ACCEL, FUSED_P_CHANGED = 1, 2, 4
FUSED_DAMPERS_SHIFT = 3


class DAQPBackend(QPBackend):
    """Persistent DAQP workspace (dual active set): simple bounds on v, then the rows.

    The workspace keeps its working set between solves (warm start). It is DAQP's C
    workspace, called directly (:mod:`mobman.control.kinematic.backends.daqp_c`), for the
    releases whose layouts that module knows, else a ``daqp.Model``; the solution returned
    is valid until the next solve.
    """

    name = "daqp"
    DEFAULTS = dict(primal_tol=1e-9)
    INF = INF

    def __init__(self, data: QPData, options: dict[str, Any]) -> None:
        import daqp

        super().__init__(data, options)
        nv, ne, md, n = data.nv, data.n_eq, data.md, data.n
        m = nv + ne + md
        # DAQP's bounds and rows in one buffer (views), packed by one kernel call
        self._buf = np.zeros(2 * m + (ne + md) * n)
        self._bu, self._bl = self._buf[: 2 * m].reshape(2, m)
        self._A = self._buf[2 * m :].reshape(ne + md, n)
        self._A[:ne] = data.Aeq
        self._bl[nv + ne :] = -self.INF
        self._bu[nv + ne :] = self.INF
        self._sense = np.zeros(nv + ne + md, dtype=np.int32)
        self._sense[nv : nv + ne] = 5  # equality
        self._model = daqp.Model()
        H = np.eye(n)
        self._bu[:nv] = 1.0
        self._bl[:nv] = -1.0
        flag = self._model.setup(H, np.zeros(n), self._A, self._bu, self._bl, self._sense)
        flag = flag[0] if isinstance(flag, tuple) else flag
        if flag < 0:  # pragma: no cover - a well-formed setup
            raise SolverError(f"daqp: setup failed with exit flag {flag}")
        settings = {**self.DEFAULTS, **options}
        unknown = set(settings) - set(self._model.settings)
        if unknown:
            raise SolverError(f"daqp: unknown settings {sorted(unknown)}")
        self._model.settings = settings
        # the same QP in DAQP's C workspace, called directly where the release's layouts are
        # known (mobman.control.kinematic.backends.daqp_c); else through daqp.Model
        self._direct = None
        lib = direct_interface()
        if lib is not None:
            self._direct = DirectQP(lib, H, np.zeros(n), self._A, self._bu, self._bl,
                                    self._sense, self._model.settings)
            self._direct.point_cost_at(data.P, data.q)
            self._addresses = self._direct.addresses()

    @property
    def fused(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The arguments :func:`fill_and_solve` takes after the QP's data (DAQP's buffer, the
        C addresses, the solution), or None where the step cannot be fused: the release is
        used through ``daqp.Model``, or :meth:`solve` was replaced on this object.
        """
        direct = self._direct
        if direct is None or not own_method(self, self.solve, _SOLVE):
            return None
        return self._buf, self._addresses, direct.x

    def solve(self) -> tuple[np.ndarray | None, str]:
        """Copy the data into the solver, solve warm-started; return (x or None, status)."""
        d = self.data
        _pack_daqp(d.buffer, d.layout, self.INF, self._buf)
        direct = self._direct
        if direct is not None:  # the cost refactorised only when it changed
            flag = direct.solve(_UPDATE_RINV if d.P_changed else _UPDATE)
            if flag < 1:
                return None, f"daqp: exit flag {flag}"
            return direct.x, "solved"
        H = d.P if d.P_changed else None  # refactorised only when the cost changed
        # A without rows (the cost variant without dampers) is not passed: daqp.Model indexes
        # its first entry
        self._model.update(H=H, f=d.q, A=self._A if self._A.shape[0] else None,
                           bupper=self._bu, blower=self._bl)
        x, _, flag, _ = self._model.solve()
        if flag < 1:
            return None, f"daqp: exit flag {flag}"
        return x, "solved"


#: the backend's own solve (a replaced one takes the call-by-call path)
_SOLVE = DAQPBackend.solve


@jit
def _pack_daqp(dbuf, dlay, inf, buf) -> None:
    """DAQP's simple bounds on v, then the equality and damper rows of A, from the buffer of
    a :class:`QPData` (``dbuf``, ``dlay``) into DAQP's (``buf``: bupper, blower, A).
    """
    nv, ne, md = dlay[0], dlay[1], dlay[2]
    n, m = nv + ne, nv + ne + md
    o = dlay[_OFFSETS:_LIM]
    lb, ub = dbuf[o[_BOX] : o[_BOX] + nv], dbuf[o[_BOX] + nv : o[_BOX] + 2 * nv]
    beq, h = dbuf[o[_BEQ] : o[_BEQ] + ne], dbuf[o[_H] : o[_H] + md]
    Aeq = dbuf[o[_AEQ] : o[_AEQ] + ne * n].reshape((ne, n))
    G = dbuf[o[_G] : o[_G] + md * nv].reshape((md, nv))
    bu, bl = buf[:m], buf[m : 2 * m]
    A = buf[2 * m :].reshape((ne + md, n))
    for j in range(nv):
        bu[j] = ub[j]
        bl[j] = lb[j]
    for i in range(ne):
        bu[nv + i] = beq[i]
        bl[nv + i] = beq[i]
        for j in range(A.shape[1]):
            A[i, j] = Aeq[i, j]
    for k in range(md):
        bu[nv + ne + k] = min(h[k], inf)
        for j in range(nv):
            A[ne + k, j] = G[k, j]


@jit
def fill_and_solve(J, h, h_d, h_d_dot, Lam, q, v, w, dt, flags, tw2, dbuf, dlay, buf, c, x,
                   out):
    """One QP step of :class:`mobman.control.kinematic.qp.QPController` on DAQP's C workspace in
    one call: :func:`mobman.control.kinematic.qp_problem.fill_step` (``flags``: the
    ``FUSED_*`` bits), then, when the box is feasible, :func:`_pack_daqp`, DAQP's update (the
    cost refactorised when it changed) and solve (``c``: :meth:`DirectQP.addresses`), and
    for a solved QP the solution ``x`` into ``out`` with its violation and gap
    (:func:`mobman.control.kinematic.qp_problem.take_solution`).

    Returns ``(fill_step's status, DAQP's exit flag (0: not solved), violation, gap)``.
    """
    status = fill_step(J, h, h_d, h_d_dot, Lam, q, v, w, dt, (flags & FUSED_EQUALITY) != 0,
                       (flags & FUSED_ACCEL) != 0, tw2, dbuf, dlay)
    if not status & FEASIBLE:
        return status, 0, 0.0, 0.0
    _pack_daqp(dbuf, dlay, INF, buf)
    changed = (flags & FUSED_P_CHANGED) != 0 or (status & P_CHANGED) != 0
    call_c_int(c[0], _UPDATE_RINV if changed else _UPDATE, c[2], c[3])
    call_c_void(c[1], c[4], c[2])
    flag = int(load_int32(c[5]))
    if flag < 1:
        return status, flag, 0.0, 0.0
    viol, gap = take_solution(x, out, dbuf, dlay, flags >> FUSED_DAMPERS_SHIFT)
    return status, flag, viol, gap
