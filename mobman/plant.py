"""The robots layer (simulated): one robot's *true* dynamics, eq. 3, integrated at the plant rate.

``M(q) v_dot + C(q, v) v + G(q) + d = v_ref`` with the true parameters (and payload). Integration
is semi-implicit, stable at the servo bandwidths used: with ``Mbar_D = Mbar + D`` and
``n = Cbar v + Gbar = T^T rnea(q, T v, T_dot v)``,
``(Mbar_D + dt P) v+ = Mbar_D v + dt (H (v_ref - d) - n)``, then ``q+ = integrate(q, v+, dt)``
(exact for unicycle/omni platforms, RK4 for car-like ones).

The step is written for small matrices (nv ~ 5-10), where the cost is the number of NumPy
calls rather than flops: ``Mbar = T^T (M_q T)`` in two products, the diagonals added as cached
diagonal matrices, and the symmetric positive definite system solved by LAPACK's ``dposv``
(Cholesky) called directly, without ``np.linalg``'s per-call checks.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .errors import SimulationError
from .robot import MobileManipulator

try:  # scipy ships with qpsolvers/osqp; the fallback is np.linalg.solve
    from scipy.linalg.lapack import dposv as _dposv
except ImportError:  # pragma: no cover
    _dposv = None


class RobotPlant:
    """One simulated robot: integrates the true model of eq. 3.

    Args:
        robot: the true robot model (true parameters; a payload via ``with_payload``).
        q0: initial configuration, (nq,).
        v0: initial mobility velocity, (nv,) (default zero).

    """

    def __init__(
        self, robot: MobileManipulator, q0: np.ndarray, v0: np.ndarray | None = None
    ) -> None:
        self.robot = robot
        self.q = robot.check_configuration(q0, "initial configuration").copy()
        self.v = np.zeros(robot.nv) if v0 is None else np.asarray(v0, dtype=float).copy()
        self._zero_q = np.zeros(robot.nq)
        self._key: tuple | None = None  # (servo, dt) the cached diagonals belong to

    def set_model(self, robot: MobileManipulator) -> None:
        """Swap the true model (e.g. a payload attached); the state is kept."""
        if robot.nq != self.robot.nq or robot.nv != self.robot.nv:
            raise SimulationError("set_model: the new model has other dimensions")
        self.robot = robot
        self._key = None

    def _diagonals(self, dt: float) -> None:
        s = self.robot.servo
        self._key = (s, dt)
        self._diag_D = np.diag(s.D)
        self._diag_dtP = np.diag(dt * s.P)

    def step(self, v_ref: np.ndarray, dt: float, d: np.ndarray | None = None) -> None:
        """Advance the plant by ``dt`` [s] under the servo reference ``v_ref`` (held)."""
        r = self.robot
        q, v = self.q, self.v
        s = r.servo
        key = self._key
        if key is None or key[0] is not s or key[1] != dt:
            self._diagonals(dt)
        T = r.transform(q)
        Td = r.transform_dot(q, v)
        m, data = r.model, r.data
        tau = pin.rnea(m, data, q, T @ v, Td @ v)
        Mq = r.joint_mass_matrix(q)
        MD = T.T @ (Mq @ T)
        MD += self._diag_D  # Mbar + D
        rhs = s.H * (v_ref if d is None else v_ref - d)
        rhs -= tau @ T  # n = T^T rnea
        rhs *= dt
        rhs += MD @ v
        MD += self._diag_dtP  # Mbar + D + dt P: symmetric positive definite
        self.v = _solve_spd(MD, rhs)
        self.q = r.integrate(q, self.v, dt)
        if r.platform.steering_blocked(self.q, self.v):
            self.v[1] = 0.0  # the steering rests on its mechanical stop


def _solve_spd(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve ``A x = b`` for a symmetric positive definite A (A and b are overwritten)."""
    if _dposv is not None:
        # A.T is the same (symmetric) matrix in Fortran order: no copy inside LAPACK's wrapper
        _, x, info = _dposv(A.T, b, overwrite_a=1, overwrite_b=1)
        if info == 0:
            return x
        raise SimulationError(
            f"plant step: the matrix Mbar + D + dt P is not positive definite (dposv info={info})"
        )
    return np.linalg.solve(A, b)  # pragma: no cover


class PlantBatch:
    """Several :class:`RobotPlant` stepped together, with the same result as one by one.

    Robots of the same platform kind and dimensions are stacked: the platform transforms,
    the products ``T^T M_q T``, the right-hand sides, the linear solves and the exact arc
    integration of unicycle/omni platforms are one NumPy call per tick for the whole group,
    so the per-robot cost is little more than Pinocchio's ``rnea`` and ``crba``. The plants
    keep owning their state: :meth:`step` reads ``plant.q``, ``plant.v`` and ``plant.robot``
    (a model swapped by :meth:`RobotPlant.set_model` is picked up) and writes fresh ``q``,
    ``v`` arrays back at the end.

    Args:
        plants: the plants, in any order.

    """

    def __init__(self, plants: list[RobotPlant]) -> None:
        self.plants = list(plants)
        groups: dict[tuple, list[int]] = {}
        for i, p in enumerate(self.plants):
            r = p.robot
            groups.setdefault((r.platform.kind, r.nq, r.nv, r.nq_p, r.nv_p), []).append(i)
        self._groups = [_Group(self.plants, idx, *key) for key, idx in groups.items()]

    def step(
        self, v_refs: list[np.ndarray], dt: float, substeps: int = 1, t0: float = 0.0,
        disturbance=None,
    ) -> None:
        """Advance every plant by ``substeps`` ticks of ``dt`` [s] under held ``v_refs``.

        Args:
            v_refs: servo reference of every plant (same order as ``plants``), (nv,) each.
            dt: plant step [s].
            substeps: number of ticks.
            t0: time of the first tick [s] (passed to ``disturbance``).
            disturbance: ``None`` or a callable ``(i, t) -> d_i(t) | None`` evaluated at
                every tick (``t = t0 + k dt``, accumulated like the simulation's clock).

        """
        for g in self._groups:
            g.step(v_refs, dt, substeps, t0, disturbance)


class _Group:
    """Plants of one platform kind and size, stepped as stacked arrays."""

    def __init__(self, plants, idx, kind, nq, nv, nq_p, nv_p) -> None:
        self.plants = plants
        self.idx = idx
        self.kind, self.nq, self.nv, self.nq_p, self.nv_p = kind, nq, nv, nq_p, nv_p
        k = len(idx)
        # T and T_dot stacked, so that [T v; T_dot v] is one product
        self.TTd = np.zeros((k, 2 * nq, nv))
        self.T = self.TTd[:, :nq]
        self.Td = self.TTd[:, nq:]
        self.T[:, nq_p:, nv_p:] = np.eye(nq - nq_p)
        if kind == "unicycle":
            self.T[:, 2, 1] = 1.0
        elif kind == "omni":
            self.T[:, 2, 2] = 1.0
        else:
            self.T[:, 3, 1] = 1.0
        self.QDA = np.empty((k, 2 * nq, 1))
        self._key: tuple | None = None

    def _params(self, robots, dt: float) -> None:
        servos = tuple(r.servo for r in robots)
        key = (tuple(id(s) for s in servos), dt)
        if key == self._key:
            return
        self._key = key
        self._servos = servos  # keep them alive so that the ids stay unique
        self.H = np.array([s.H for s in servos])
        eye = np.eye(self.nv)
        self.diag_D = np.array([s.D for s in servos])[:, :, None] * eye
        self.diag_dtP = np.array([dt * s.P for s in servos])[:, :, None] * eye
        self.L = np.array([r.platform.wheelbase for r in robots])

    def _transforms(self, Q: np.ndarray, V: np.ndarray, c: np.ndarray, s: np.ndarray) -> None:
        """Platform blocks of T and T_dot (Platform.transform_into / transform_dot_into)."""
        T, Td = self.T, self.Td
        if self.kind == "unicycle":
            w = V[:, 1]
            T[:, 0, 0] = c
            T[:, 1, 0] = s
            Td[:, 0, 0] = -s * w
            Td[:, 1, 0] = c * w
        elif self.kind == "omni":
            w = V[:, 2]
            T[:, 0, 0] = c
            T[:, 0, 1] = -s
            T[:, 1, 0] = s
            T[:, 1, 1] = c
            Td[:, 0, 0] = -s * w
            Td[:, 0, 1] = -c * w
            Td[:, 1, 0] = c * w
            Td[:, 1, 1] = -s * w
        else:
            phi = Q[:, 3]
            tphi = np.tan(phi)
            cphi = np.cos(phi)
            L = self.L
            w = V[:, 0] * tphi / L
            T[:, 0, 0] = c
            T[:, 1, 0] = s
            T[:, 2, 0] = tphi / L
            Td[:, 0, 0] = -s * w
            Td[:, 1, 0] = c * w
            Td[:, 2, 0] = V[:, 1] / (L * cphi * cphi)

    def _integrate(self, Q, V, dt, robots, c, s) -> tuple[np.ndarray, np.ndarray]:
        """Platform.integrate for every robot; returns cos, sin of the new headings."""
        nq_p, nv_p = self.nq_p, self.nv_p
        if self.kind == "carlike":  # RK4 sub-steps: the platform's own integrator, per robot
            for j, r in enumerate(robots):
                Q[j, :nq_p] = r.platform.integrate(Q[j, :nq_p].tolist(), V[j, :nv_p].tolist(), dt)
                if r.platform.steering_blocked(Q[j], V[j]):
                    V[j, 1] = 0.0  # the steering rests on its mechanical stop
            Q[:, nq_p:] += dt * V[:, nv_p:]
            return np.cos(Q[:, 2]), np.sin(Q[:, 2])
        # exact arc, series in w dt for |w dt| <= 1e-6 (Platform.integrate, vectorised)
        th = Q[:, 2]
        vx = V[:, 0]
        w = V[:, nv_p - 1]
        dth = w * dt
        th1 = th + dth
        c1, s1 = np.cos(th1), np.sin(th1)
        big = np.abs(dth) > 1e-6
        if big.all():
            a = (s1 - s) / w
            b = (c - c1) / w
        else:
            ws = np.where(big, w, 1.0)
            k2 = 1 - dth * dth / 6
            h = dth / 2
            a = np.where(big, (s1 - s) / ws, dt * (c * k2 - s * h))
            b = np.where(big, (c - c1) / ws, dt * (s * k2 + c * h))
        if self.kind == "unicycle":
            Q[:, 0] += vx * a
            Q[:, 1] += vx * b
        else:
            vy = V[:, 1]
            Q[:, 0] = Q[:, 0] + vx * a - vy * b
            Q[:, 1] = Q[:, 1] + vx * b + vy * a
        Q[:, 2] = th1
        Q[:, nq_p:] += dt * V[:, nv_p:]
        return c1, s1

    def step(self, v_refs, dt: float, substeps: int, t0: float, disturbance) -> None:
        plants = [self.plants[i] for i in self.idx]
        robots = [p.robot for p in plants]
        self._params(robots, dt)
        full = all(r._crba_full for r in robots)
        nq = self.nq
        Q = np.array([p.q for p in plants])
        V = np.array([p.v for p in plants])
        U = np.array([v_refs[i] for i in self.idx])
        T, TTd, QDA = self.T, self.TTd, self.QDA
        TT = T.transpose(0, 2, 1)
        HU = self.H * U
        rnea, crba = pin.rnea, pin.crba
        # row views, made once: Q is updated in place, QDA is written by matmul
        rows = [(r.model, r.data, qj, qdj, aj) for r, qj, qdj, aj in
                zip(robots, Q, QDA[:, :nq, 0], QDA[:, nq:, 0], strict=True)]
        small = len(rows) <= 2
        c, s = np.cos(Q[:, 2]), np.sin(Q[:, 2])
        t = t0
        for _ in range(substeps):
            self._transforms(Q, V, c, s)
            np.matmul(TTd, V[:, :, None], out=QDA)  # [T v; T_dot v]
            TAU = np.array([rnea(m, d, qj, qdj, aj) for m, d, qj, qdj, aj in rows])[:, None]
            MQ = np.array([crba(m, d, qj) for m, d, qj, _, _ in rows])
            if not full:
                MQ = np.triu(MQ) + np.triu(MQ, 1).transpose(0, 2, 1)
            MD = TT @ (MQ @ T)
            MD += self.diag_D  # Mbar + D
            if disturbance is None:
                rhs = HU - (TAU @ T)[:, 0]
            else:
                ds = [disturbance(i, t) for i in self.idx]
                rhs = np.array([
                    HU[j] if dj is None else self.H[j] * (U[j] - dj) for j, dj in enumerate(ds)
                ])
                rhs -= (TAU @ T)[:, 0]
            rhs *= dt
            rhs += (MD @ V[:, :, None])[:, :, 0]
            MD += self.diag_dtP
            if small:
                V = np.array([_solve_spd(MD[j], rhs[j]) for j in range(len(rows))])
            else:
                V = np.linalg.solve(MD, rhs[:, :, None])[:, :, 0]
            c, s = self._integrate(Q, V, dt, robots, c, s)
            t += dt
        for j, p in enumerate(plants):
            p.q = Q[j].copy()
            p.v = V[j].copy()
