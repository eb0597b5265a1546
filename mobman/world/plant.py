"""The robots layer: the :class:`Plant` interface, and one robot's *true* dynamics, eq. 3,
integrated at the plant rate.

:class:`Plant` is what :class:`mobman.world.simulation.Simulation` needs from the robots, simulated
or
real: measure, step under held servo references, scan, attach a payload, the ground truth for
metrics. :class:`mobman.world.pinocchio_plant.PinocchioPlant` (``[plant] engine = "pinocchio"``) is
mobman's own implementation, built from the classes below.

``M(q) v_dot + C(q, v) v + G(q) + d = v_ref`` with the true parameters (and payload). Integration
is semi-implicit, stable at the servo bandwidths used: with ``Mbar_D = Mbar + D`` and
``n = Cbar v + Gbar = T^T rnea(q, T v, T_dot v)``,
``(Mbar_D + dt P) v+ = Mbar_D v + dt (H (v_ref - d) - n)``, then ``q+ = integrate(q, v+, dt)``
(exact for unicycle/omni platforms, RK4 for car-like ones).

:class:`RobotPlant` is the readable one-robot reference, in NumPy. :class:`PlantBatch`, which
the simulation uses, steps every robot with the same arithmetic in a compiled kernel
(:mod:`mobman.jit`): per tick, Pinocchio's ``crba`` and ``rnea`` for every robot, then one
kernel call that forms ``Mbar + D + dt P`` and the right-hand side, solves by Cholesky,
integrates, and prepares the next tick's ``T v`` and ``T_dot v``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from operator import is_
from typing import TYPE_CHECKING, NamedTuple, Protocol, runtime_checkable

import numpy as np
import pinocchio as pin

from mobman._annotations import resolved_fields
from mobman.errors import SimulationError
from mobman.jit import jit
from mobman.robots.model import MobileManipulator
from mobman.robots.platforms import (
    CARLIKE,
    integrate_configuration,
    transform_dot_platform,
    transform_platform,
)

if TYPE_CHECKING:
    from mobman.world.sensing import Scan



@resolved_fields
class GroundTruth(NamedTuple):
    """The true state of every robot, for metrics (never shown to the controller).

    Attributes:
        q: per robot, the configuration (nq,) [m, rad].
        v: per robot, the mobility velocity (nv,) [m/s, rad/s].
        min_clearance_m: the smallest platform-obstacle or platform-platform clearance [m]
            (NaN when the plant does not know its obstacles).
        internal_force_n: the norm of the carried object's internal forces [N] (NaN: no rigid
            object held).

    """

    q: list[np.ndarray]
    v: list[np.ndarray]
    min_clearance_m: float
    internal_force_n: float = math.nan


#: robots from which a team's per-robot arrays are gathered into (or handed over as) one block:
#: for fewer, numpy's assignment robot by robot executes fewer instructions (callgrind)
GATHER_FROM = 10


class TeamRows(list):
    """Per robot arrays (a list) that are, in order, the rows of one ``block`` (n, size): a
    consumer may copy the block at once instead of robot by robot, after checking that the
    list still holds ``rows`` (the rows it was made with).
    """

    __slots__ = ("block", "rows")

    def __init__(self, block: np.ndarray, rows: Sequence[np.ndarray]) -> None:
        super().__init__(rows)
        self.block = block
        self.rows = tuple(rows)

    def intact(self) -> bool:
        """True if the list still holds exactly ``rows``, so that ``block`` is its copy."""
        return len(self) == len(self.rows) and all(map(is_, self, self.rows))


@runtime_checkable
class Plant(Protocol):
    """The robots as a simulation loop (or a user's script) drives them.

    Coordinates are mobman's (:mod:`mobman.control.team`): per robot q (nq,) and the
    mobility vector v (nv,), in formation order.
    """

    def measure(self) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """What the robots' own sensors report now: per robot (q, v)."""
        ...

    def step(self, v_refs: Sequence[np.ndarray], t: float, duration: float) -> None:
        """Advance from time ``t`` by ``duration`` [s] with every robot's servo reference held
        at ``v_refs[i]`` (zero-order hold).
        """
        ...

    def scan(self, i: int) -> Scan | None:
        """Robot i's laser reading of the plant's own world now, or None (no laser)."""
        ...

    def attach_payload(self, mass: float) -> None:
        """The end-effectors take hold of an object of ``mass`` [kg] (shared equally)."""
        ...

    def ground_truth(self) -> GroundTruth:
        """The true state, for metrics."""
        ...


def step_ticks(duration: float, plant_dt: float, v_refs: Sequence, n_robots: int) -> int:
    """The number of ticks of ``plant_dt`` in a plant step of ``duration`` [s], checked, and the
    servo references checked for one per robot.

    Raises:
        SimulationError: ``duration`` is not a positive multiple of ``plant_dt``, or the number
            of references is not the number of robots.

    """
    ratio = duration / plant_dt
    ticks = int(round(ratio))
    if ticks < 1 or abs(ratio - ticks) > 1e-9 * max(1.0, ratio):
        raise SimulationError(f"plant step of {duration!r} s is not a multiple of the plant "
                              f"step {plant_dt} s")
    if len(v_refs) != n_robots:
        raise SimulationError(f"plant step: {len(v_refs)} servo references for {n_robots} "
                              "robots")
    return ticks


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
        if self.v.shape != (robot.nv,) or not np.all(np.isfinite(self.v)):
            raise SimulationError(f"{robot.name}: v0 must be {robot.nv} finite numbers")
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
        if not (np.all(np.isfinite(v_ref)) and (d is None or np.all(np.isfinite(d)))):
            raise SimulationError(
                f"plant step of {r.name}: non-finite servo reference or disturbance"
            )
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
        v_new = _solve_spd(MD, rhs)
        q_new = r.integrate(q, v_new, dt)
        if not (np.all(np.isfinite(v_new)) and np.all(np.isfinite(q_new))):
            raise SimulationError(f"plant step of {r.name}: the state became non-finite")
        if r.platform.steering_blocked(q_new, v_new):
            v_new[1] = 0.0  # the steering rests on its mechanical stop
        self.q, self.v = q_new, v_new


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


#: Robots per Pinocchio team model (beyond ~8, crba's cost per robot on one model grows).
TEAM_SIZE = 8


class PlantBatch:
    """Several :class:`RobotPlant` stepped together, with the same result as one by one.

    Robots of the same platform kind and dimensions form a group with stacked state arrays,
    in chunks of at most :data:`TEAM_SIZE` robots, each chunk one Pinocchio model holding all
    of them (:func:`team_model`: their trees side by side under the world), so that a tick of
    a group costs one ``crba`` and one ``rnea`` per chunk (whose outputs the kernel reads in
    place) and one compiled kernel call. The plants keep owning their state: :meth:`step`
    reads ``plant.q``, ``plant.v`` and ``plant.robot`` (a model swapped by
    :meth:`RobotPlant.set_model` is picked up, and so is a write into the arrays) and hands
    fresh ``q``, ``v`` arrays back at the end: the rows of one new block per group, so that
    what a caller held from before is left as it was.

    Args:
        plants: the plants, in any order.

    """

    def __init__(self, plants: list[RobotPlant]) -> None:
        self.plants = list(plants)
        groups: dict[tuple, list[int]] = {}
        for i, p in enumerate(self.plants):
            r = p.robot
            groups.setdefault((r.platform.code, r.nq, r.nv, r.nq_p, r.nv_p), []).append(i)
        self._groups = [_Group(self.plants, idx, *key) for key, idx in groups.items()]

    def step(
        self, v_refs: list[np.ndarray], dt: float, substeps: int = 1, t0: float = 0.0,
        disturbance: Callable[[int, float], np.ndarray | None] | None = None,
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

    def state(self) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Per plant (q, v): the plants' arrays, as :class:`TeamRows` of the last step's blocks
        when one group holds every plant in order (at least :data:`GATHER_FROM`) and the
        plants still hold those rows.
        """
        plants = self.plants
        qs, vs = [p.q for p in plants], [p.v for p in plants]
        if len(self._groups) == 1 and len(plants) >= GATHER_FROM:
            g = self._groups[0]
            out = g._out
            if (g._run and out is not None and all(map(is_, qs, out[2]))
                    and all(map(is_, vs, out[3]))):
                return TeamRows(out[0], qs), TeamRows(out[1], vs)
        return qs, vs

    def positions_xy(self) -> np.ndarray:
        """The platforms' positions (x, y) of the plants' current state, (n, 2) [m] (a fresh
        array, in the order of ``plants``).
        """
        xy = np.empty((len(self.plants), 2))
        for g in self._groups:
            g.positions_xy(xy)
        return xy


class _Group:
    """Plants of one platform kind and size, stepped as stacked arrays: ``crba`` and ``rnea``
    on team models of at most :data:`TEAM_SIZE` robots (chunks: crba's cost per robot and a
    team model's Data grow with its size), one kernel call per tick for all of them.
    """

    def __init__(self, plants, idx, code, nq, nv, nq_p, nv_p) -> None:
        self.plants = plants
        self.idx = idx
        self.code, self.nq, self.nv, self.nq_p, self.nv_p = code, nq, nv, nq_p, nv_p
        k = len(idx)
        #: the plants are robots idx[0], idx[0] + 1, ...: the servo references are one slice
        self._run = idx == list(range(idx[0], idx[0] + k))
        self._lens = [nv] * k  # what every servo reference's length must be
        # few arrays, so that a kernel call passes few arguments
        self.TTd = np.zeros((k, 2, nq, nv))  # T, T_dot
        self.TTd[:, 0, nq_p:, nv_p:] = np.eye(nq - nq_p)
        self.UDV = np.zeros((k, 3, nv))  # servo reference, disturbance, velocity
        self._refs = np.zeros(k * nv)  # the servo references, gathered
        # Pinocchio's joint velocity T v and acceleration T_dot v, and the configurations
        self.QDA = np.zeros((3, k, nq))
        self.Q = self.QDA[2]
        # the team model's configuration, joint velocity and acceleration (views)
        self.q_all = self.Q.reshape(k * nq)
        self.qd_all = self.QDA[0].reshape(k * nq)
        self.a_all = self.QDA[1].reshape(k * nq)
        self.work = np.zeros((nv, nv + 1 + nq))  # kernel scratch: [Mbar + D + dt P | rhs | .]
        self.members = [plants[i] for i in idx]
        # the state handed to the plants by the last step: (configurations, velocities) blocks
        # and their rows (the plants' q and v); None: the plants' own arrays
        self._out: tuple | None = None
        self._robots: list = []
        self._servos: list = []
        self._params([p.robot for p in self.members])  # the team models, built once here

    def _params(self, robots: list) -> None:
        """The servo and platform parameters of ``robots`` and their team models, rebuilt only
        when a robot's model (a payload attached) or its servo object changed.
        """
        servos = [r.servo for r in robots]  # set_servo swaps the servo object
        same_models = len(robots) == len(self._robots) and all(map(is_, robots, self._robots))
        if same_models and all(map(is_, servos, self._servos)):
            return
        self._robots, self._servos = robots, servos
        # per robot: the servo's H, D, P (one entry per input), then the platform's wheelbase
        # [m] and largest steering angle [rad] (the kernel's platform row)
        self.servo = np.zeros((len(robots), 4, self.nv))
        self.servo[:, :3] = [(sv.H, sv.D, sv.P) for sv in servos]
        self.servo[:, 3, :2] = [(r.platform.wheelbase, r.platform.max_steer) for r in robots]
        self.plat = self.servo[:, 3]
        if same_models:
            return
        # Pinocchio writes crba's M and rnea's tau into the team models' Data: views made once
        models, nq = [r.model for r in robots], self.nq
        chunks = []
        for c in range(0, len(models), TEAM_SIZE):
            team = team_model(models[c : c + TEAM_SIZE])
            chunks.append((team, team.createData(), self.q_all[c * nq : (c + TEAM_SIZE) * nq]))
        #: crba's arguments per chunk, rnea's (its joint velocities and accelerations
        #: after the configurations), the chunks' mass matrices and torques (robot j is in
        #: chunk j // TEAM_SIZE)
        self.crba_args = chunks
        self.rnea_args = [
            (team, data, q, self.qd_all[c * nq : c * nq + q.size],
             self.a_all[c * nq : c * nq + q.size])
            for c, (team, data, q) in zip(range(0, len(models), TEAM_SIZE), chunks, strict=True)
        ]
        self.M = tuple(data.M for _, data, _ in chunks)
        self.tau = tuple(data.tau for _, data, _ in chunks)
        self._tick_fn = None  # the tick kernel compiled for these arrays (the first tick)

    def _gather(self, v_refs) -> None:
        """The plants' state and servo references into the stacked arrays."""
        plants, Q, UDV = self.members, self.Q, self.UDV
        out = self._out
        if (out is not None and len(plants) >= GATHER_FROM
                and all(map(is_, [p.q for p in plants], out[2]))
                and all(map(is_, [p.v for p in plants], out[3]))):
            Q[:] = out[0]  # the arrays the last step handed out (written to in place or not)
            UDV[:, 2] = out[1]
        else:
            for j, p in enumerate(plants):
                Q[j] = p.q
                UDV[j, 2] = p.v
        if self._run and len(plants) >= GATHER_FROM:
            refs = v_refs[self.idx[0] : self.idx[0] + len(plants)]
            try:  # one copy of every reference of the group (each of the right length)
                if list(map(len, refs)) != self._lens:
                    raise ValueError
                np.concatenate(refs, out=self._refs)
            except (ValueError, TypeError):
                pass  # not one vector each: entry by entry below
            else:
                UDV[:, 0] = self._refs.reshape(len(plants), self.nv)
                return
        for j in range(len(plants)):
            UDV[j, 0] = v_refs[self.idx[j]]

    def positions_xy(self, xy: np.ndarray) -> None:
        """The group's rows of ``xy`` (n, 2): the plants' platform positions [m]."""
        plants, out = self.members, self._out
        if out is not None and all(map(is_, [p.q for p in plants], out[2])):
            if self._run:
                xy[self.idx[0] : self.idx[0] + len(plants)] = out[0][:, :2]
            else:
                xy[self.idx] = out[0][:, :2]
        else:
            for i, p in zip(self.idx, plants, strict=True):
                xy[i] = p.q[:2]

    def step(self, v_refs, dt: float, substeps: int, t0: float, disturbance) -> None:
        plants = self.members
        self._params([p.robot for p in plants])
        Q, UDV = self.Q, self.UDV
        self._gather(v_refs)
        bad = _first_non_finite(Q, UDV)
        if bad >= 0:
            raise SimulationError(
                f"plant step of {plants[bad].robot.name}: non-finite state or servo reference"
            )
        _velocities(self.code, Q, UDV, self.plat, self.TTd, self.QDA, self.nq_p, self.nv_p)
        rnea, crba, crba_args, rnea_args = pin.rnea, pin.crba, self.crba_args, self.rnea_args
        one = len(crba_args) == 1
        if one:  # a single chunk: its calls without the loops over chunks
            (model, data, q), (_, _, _, qd, a) = crba_args[0], rnea_args[0]
        if disturbance is None:
            UDV[:, 1] = 0.0
        args = (self.code, self.M, self.tau, self.TTd, self.QDA, self.servo, UDV, float(dt),
                self.nq_p, self.nv_p, self.work)
        tick = self._tick_fn
        if tick is None:
            tick = _tick
        t = t0
        for _ in range(substeps):
            if one:
                crba(model, data, q)
                rnea(model, data, q, qd, a)
            else:
                for c in crba_args:
                    crba(*c)
                for c in rnea_args:
                    rnea(*c)
            if disturbance is not None:
                for j, i in enumerate(self.idx):
                    dj = disturbance(i, t)
                    UDV[j, 1] = 0.0 if dj is None else dj
            info = tick(*args)
            if tick is _tick:  # compiled now for exactly these argument types (all made here,
                # the same types at every tick): later ticks call it without Numba's dispatch
                tick = self._tick_fn = _entry_point(_tick, args)
            if info != -1:
                j = info if info >= 0 else -2 - info
                if info >= 0:
                    why = "the matrix Mbar + D + dt P is not positive definite"
                else:
                    why = "the state became non-finite" + (
                        " (the configured disturbance is part of the input)"
                        if disturbance is not None else "")
                raise SimulationError(f"plant step of {plants[j].robot.name}: {why}")
            t += dt
        # fresh arrays for the plants (one block each for q and v; a row per plant): what a
        # caller holds from before this step is left as it was
        if len(plants) < GATHER_FROM:  # a few robots: an array each costs fewer instructions
            for j, p in enumerate(plants):
                p.q = Q[j].copy()
                p.v = UDV[j, 2].copy()
            return
        q_out, v_out = Q.copy(), UDV[:, 2].copy()
        q_rows, v_rows = list(q_out), list(v_out)
        for p, qj, vj in zip(plants, q_rows, v_rows, strict=True):
            p.q = qj
            p.v = vj
        self._out = (q_out, v_out, q_rows, v_rows)


def team_model(models: list[pin.Model]) -> pin.Model:
    """One Pinocchio model holding every robot's tree side by side under the world.

    Robot j's joints become ``r<j>/<name>``, its configuration is the j-th block of the team's
    (all robots have the same nq), so the team's mass matrix is block diagonal with robot j's
    ``M_q`` as block j and its ``rnea`` stacks theirs. A single robot's model is used as is.

    Raises:
        SimulationError: the robots do not share one gravity vector or one nq.
    """
    if len(models) == 1:
        return models[0]
    if len({m.nq for m in models}) != 1:
        raise SimulationError("team_model: the robots' models have different nq")
    g = models[0].gravity.linear
    team = None
    for j, m in enumerate(models):
        if not np.array_equal(m.gravity.linear, g):
            raise SimulationError("team_model: the robots' models have different gravity")
        m = m.copy()
        for i in range(1, m.njoints):
            m.names[i] = f"r{j}/{m.names[i]}"
        for f in m.frames:
            f.name = f"r{j}/{f.name}"
        team = m if team is None else pin.appendModel(team, m, 0, pin.SE3.Identity())
    nq = models[0].nq
    for j, m in enumerate(models):  # robot j's joints are the j-th block, in its order
        for i in range(1, m.njoints):
            jt = team.joints[team.getJointId(f"r{j}/{m.names[i]}")]
            if jt.idx_q != j * nq + m.joints[i].idx_q or jt.idx_v != j * nq + m.joints[i].idx_v:
                raise SimulationError("team_model: unexpected joint order in the team model")
    return team


def _entry_point(kernel, args: tuple):  # noqa: ANN202 - a compiled function
    """The compiled ``kernel`` for the types of ``args`` (called once through the dispatcher
    before), which skips the dispatcher's typing: only for arguments whose types never change.
    The kernel itself when it has no such overload (Numba disabled).
    """
    overloads = getattr(kernel, "overloads", None)
    if overloads is None:
        return kernel
    sig = tuple(kernel.typeof_pyval(a) for a in args)
    compiled = overloads.get(sig)
    return kernel if compiled is None else compiled.entry_point


# ---------------------------------------------------------------------------- kernels
# T = [[T_p, 0], [0, I]] (the arm block is the identity): products with T below read the arm
# entries directly, which is exact (the skipped terms are products with exact zeros).
@jit
def _velocities(code, Q, UDV, plat, TTd, QDA, nq_p, nv_p) -> None:
    """T(q) and T_dot of every robot, and Pinocchio's inputs ``T v`` and ``T_dot v``."""
    nq = Q.shape[1]
    for j in range(Q.shape[0]):
        T, Td, v = TTd[j, 0], TTd[j, 1], UDV[j, 2]
        transform_platform(code, Q[j], plat[j, 0], T)
        transform_dot_platform(code, Q[j], v, plat[j, 0], Td)
        for i in range(nq_p):
            a = 0.0
            b = 0.0
            for k in range(nv_p):
                a += T[i, k] * v[k]
                b += Td[i, k] * v[k]
            QDA[0, j, i] = a
            QDA[1, j, i] = b
        for i in range(nq_p, nq):
            QDA[0, j, i] = v[i - nq_p + nv_p]
            QDA[1, j, i] = 0.0


@jit
def _tick(code, M_all, tau_all, TTd, QDA, servo, UDV, dt, nq_p, nv_p, work) -> int:
    """One plant tick of every robot (module docstring), from the team's crba and rnea
    (``M_all``, ``tau_all``: the chunks' mass matrices and torques, robot j's M_q and tau
    are block j % chunk of chunk j // chunk); ``QDA``: the joint velocities,
    accelerations and configurations, ``servo``: per robot H, D, P and the platform's row
    (wheelbase, largest steering angle).

    Returns -1; the index j of a robot whose ``Mbar + D + dt P`` is not positive definite;
    or ``-2 - j`` when robot j's new velocity is not finite.
    """
    nq, nv = TTd.shape[2], TTd.shape[3]
    Q, plat = QDA[2], servo[:, 3]
    chunk = M_all[0].shape[0] // nq  # robots per chunk (the last one may hold fewer)
    S = work[:, :nv]  # Mbar + D (then + dt P, then its Cholesky factor)
    MT = work[:, nv + 1 :]  # (M_q T)^T, row a = column a of M_q T
    for j in range(Q.shape[0]):
        o = (j % chunk) * nq
        M = M_all[j // chunk][o : o + nq, o : o + nq]
        tau = tau_all[j // chunk][o : o + nq]
        T = TTd[j, 0]
        H, D, P = servo[j, 0], servo[j, 1], servo[j, 2]
        U, Dist, V = UDV[j, 0], UDV[j, 1], UDV[j, 2]
        for i in range(nq):  # MT[a, i] = sum_k M[i, k] T[k, a]; M read from its upper triangle
            for a in range(nv_p):
                acc = 0.0
                for k in range(nq_p):
                    acc += (M[i, k] if i <= k else M[k, i]) * T[k, a]
                MT[a, i] = acc
            for a in range(nv_p, nv):
                k = a - nv_p + nq_p
                MT[a, i] = M[i, k] if i <= k else M[k, i]
        for b in range(nv):  # S = T^T MT^T + D, symmetric
            for a in range(b + 1):
                if a < nv_p:
                    acc = 0.0
                    for i in range(nq_p):
                        acc += T[i, a] * MT[b, i]
                else:
                    acc = MT[b, a - nv_p + nq_p]
                S[a, b] = acc
                S[b, a] = acc
            S[b, b] += D[b]
        for a in range(nv):  # rhs = dt (H (u - d) - T^T tau) + (Mbar + D) v
            if a < nv_p:
                n_a = 0.0
                for i in range(nq_p):
                    n_a += tau[i] * T[i, a]
            else:
                n_a = tau[a - nv_p + nq_p]
            r = (H[a] * (U[a] - Dist[a]) - n_a) * dt
            for b in range(nv):
                r += S[a, b] * V[b]
            work[a, nv] = r
        for a in range(nv):
            S[a, a] += dt * P[a]
        if not _cholesky_solve(S, work[:, nv]):
            return j
        for a in range(nv):
            V[a] = work[a, nv]
            if not math.isfinite(V[a]):
                return -2 - j
        L, max_steer = plat[j, 0], plat[j, 1]
        integrate_configuration(code, Q[j], V, dt, L, max_steer, nq_p, nv_p, Q[j])
        if code == CARLIKE and abs(Q[j, 3]) >= max_steer - 1e-12 and Q[j, 3] * V[1] > 0:
            V[1] = 0.0  # the steering rests on its mechanical stop
    _velocities(code, Q, UDV, plat, TTd, QDA, nq_p, nv_p)
    return -1


@jit
def _first_non_finite(Q, UDV) -> int:
    """Index of the first robot whose configuration, servo reference or velocity is not
    finite, or -1.
    """
    for j in range(Q.shape[0]):
        for i in range(Q.shape[1]):
            if not math.isfinite(Q[j, i]):
                return j
        for i in range(UDV.shape[2]):
            if not (math.isfinite(UDV[j, 0, i]) and math.isfinite(UDV[j, 2, i])):
                return j
    return -1


@jit
def _cholesky_solve(S, b) -> bool:
    """Solve ``S x = b`` in place (x in b) for a symmetric positive definite S (overwritten by
    its Cholesky factor); False if S is not positive definite.
    """
    n = S.shape[0]
    for k in range(n):
        d = S[k, k]
        for m in range(k):
            d -= S[k, m] * S[k, m]
        if not d > 0.0:
            return False
        d = np.sqrt(d)
        S[k, k] = d
        for i in range(k + 1, n):
            acc = S[i, k]
            for m in range(k):
                acc -= S[i, m] * S[k, m]
            S[i, k] = acc / d
    for i in range(n):  # L y = b
        acc = b[i]
        for m in range(i):
            acc -= S[i, m] * b[m]
        b[i] = acc / S[i, i]
    for i in range(n - 1, -1, -1):  # L^T x = y
        acc = b[i]
        for m in range(i + 1, n):
            acc -= S[m, i] * b[m]
        b[i] = acc / S[i, i]
    return True
