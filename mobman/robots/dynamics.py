"""Dynamics of a mobile manipulator in mobility coordinates (eq. 3) and its regressor (eq. 20).

With ``q_dot = T(q) v`` (Remark 1) the rigid body's joint-space terms ``M_q``, ``C_q``, ``G_q``
become ``Mbar = T^T M_q T``, ``Cbar = T^T (M_q T_dot + C_q(q, T v) T)``, ``Gbar = T^T G_q``
(reading note §4), and the velocity servos make them eq. 3,
``M = H^-1 (Mbar + D)``, ``C = H^-1 (Cbar + P)``, ``G = H^-1 Gbar``. The regressor Phi of eq. 20
(``Phi chi = M sigma + C(q, v) v_c + G``) comes from two calls of Pinocchio's joint torque
regressor (Property 4); :class:`RegressorWorkspace` holds what those calls and the two compiled
kernels around them need. :class:`mobman.robots.model.MobileManipulator` exposes all of it as
methods.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import pinocchio as pin

from mobman._annotations import resolved_fields
from mobman.jit import jit
from mobman.robots.platforms import transform_dot_platform, transform_platform
from mobman.robots.spec import ServoParameters

if TYPE_CHECKING:
    from mobman.robots.model import MobileManipulator

__all__ = [
    "INERTIAL_NAMES",
    "Dynamics",
    "GravityRegressor",
    "RegressorWorkspace",
    "RigidBodyDynamics",
    "crba_returns_full_matrix",
    "gravity_regressor",
    "mobility_dynamics",
    "parameter_joints",
    "parameter_vector",
    "parameter_vector_names",
    "regressor_inputs",
    "regressor_reduce",
    "servo_dynamics",
]

#: Names of the 10 inertial parameters of a body, in Pinocchio's ``toDynamicParameters`` order.
INERTIAL_NAMES = ("m", "mcx", "mcy", "mcz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")


@resolved_fields
class Dynamics(NamedTuple):
    """The velocity-input dynamic model of eq. 3: ``M v_dot + C v + G + d = v_ref``.

    Attributes:
        M: inertia matrix of eq. 3, (nv, nv) [s].
        C: velocity terms, (nv, nv) [1].
        G: gravity terms, (nv,) [m/s or rad/s].

    """

    M: np.ndarray
    C: np.ndarray
    G: np.ndarray


@resolved_fields
class RigidBodyDynamics(NamedTuple):
    """Rigid-body terms in mobility coordinates: Mbar, Cbar, Gbar
    (``Mbar v_dot + Cbar v + Gbar = tau``).

    Attributes:
        M: Mbar, the inertia matrix in mobility coordinates, (nv, nv) [kg, kg m, kg m^2].
        C: Cbar, the Coriolis and centrifugal matrix, (nv, nv) [kg/s, kg m^2/s].
        G: Gbar, the gravity forces and torques, (nv,) [N, N m].

    """

    M: np.ndarray
    C: np.ndarray
    G: np.ndarray


def crba_returns_full_matrix(model: pin.Model, data: pin.Data) -> bool:
    """Whether ``pin.crba`` fills both triangles (Pinocchio's Python binding does in 3.x/4.x)."""
    rng = np.random.default_rng(0)
    for _ in range(3):
        q = rng.uniform(-1.0, 1.0, model.nq)
        Mq = pin.crba(model, data, q)
        if not np.array_equal(Mq, Mq.T):
            return False
    return True


def mobility_dynamics(
    model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray, T: np.ndarray,
    Td: np.ndarray, Mq: np.ndarray,
) -> RigidBodyDynamics:
    """Mbar, Cbar(q, v), Gbar from ``T = T(q)``, ``Td = T_dot(q, v)`` and the full ``M_q(q)``.

    ``Mbar = T^T M_q T``, ``Cbar = T^T (M_q T_dot + C_q(q, T v) T)``, ``Gbar = T^T G_q``.
    """
    Cq = pin.computeCoriolisMatrix(model, data, q, T @ v)
    g = pin.computeGeneralizedGravity(model, data, q)
    MT = Mq @ T
    return RigidBodyDynamics(T.T @ MT, T.T @ (Mq @ Td + Cq @ T), g @ T)


def servo_dynamics(rb: RigidBodyDynamics, servo: ServoParameters) -> Dynamics:
    """M, C, G of eq. 3: ``M = H^-1 (Mbar + D)``, ``C = H^-1 (Cbar + P)``, ``G = H^-1 Gbar``."""
    Hinv = (1.0 / servo.H)[:, None]
    return Dynamics(
        Hinv * (rb.M + np.diag(servo.D)), Hinv * (rb.C + np.diag(servo.P)), rb.G / servo.H
    )


def parameter_joints(model: pin.Model) -> list[int]:
    """The joints whose bodies' inertial parameters chi holds: all but the massless x/y sliders."""
    return list(range(3, model.njoints))


def parameter_vector(model: pin.Model, servo: ServoParameters) -> np.ndarray:
    """The parameter vector chi of eq. 20: 10 inertial parameters per body, then D, then P."""
    inertial = [model.inertias[j].toDynamicParameters() for j in parameter_joints(model)]
    return np.concatenate(inertial + [servo.D, servo.P])


def parameter_vector_names(model: pin.Model, nv: int) -> list[str]:
    """A name for every entry of :func:`parameter_vector` (``<joint>.<parameter>``, D i, P i)."""
    names = []
    for j in parameter_joints(model):
        names += [f"{model.names[j]}.{c}" for c in INERTIAL_NAMES]
    names += [f"D{i}" for i in range(nv)] + [f"P{i}" for i in range(nv)]
    return names


class RegressorWorkspace:
    """The buffers and Pinocchio data of one user of the regressor Phi of eq. 20.

    :meth:`fill` computes Phi for ``(q, v, v_c, sigma)`` without argument checks (the control
    loop's path; :meth:`mobman.robots.model.MobileManipulator.regressor` checks and calls it).
    A caller that fuses the regressor's kernels with its own arithmetic (the adaptive
    compensation, :class:`mobman.control.compensation.DynamicCompensation`) runs the same three
    steps itself: :func:`regressor_inputs` on ``code``, ``wheelbase``, ``TTd`` and ``U``,
    :meth:`torque_regressors`, :func:`regressor_reduce` on ``T``, ``cols``, ``nq_p`` and
    ``nv_p``. Not thread-safe: every user (every thread) creates its own.

    Attributes:
        model: the robot's Pinocchio model (``torque_regressors`` reads its current inertias).
        nq, nv, nq_p, nv_p, n_params: sizes of q, v, their platform blocks, and of chi.
        code: the platform kind as the kernels' integer code; wheelbase: its wheelbase [m].
        TTd: T(q) and T_dot(q, v), packed, (2, nq, nv); ``T``, ``Td``: its two views (the
            kernels set their platform blocks; the arm block of T is the identity).
        U: the inputs of the two Pinocchio calls, (3, nq).
        cols: the columns of Pinocchio's joint torque regressor that chi's inertial part holds.

    """

    def __init__(self, robot: MobileManipulator) -> None:
        model = robot.model
        self.model = model
        self._data = model.createData()
        # the same model with zero gravity, for the Coriolis part of the regressor
        self._model_nog = model.copy()
        self._model_nog.gravity = pin.Motion.Zero()
        self._data_nog = self._model_nog.createData()
        self.nq, self.nv = robot.nq, robot.nv
        self.nq_p, self.nv_p = robot.nq_p, robot.nv_p
        self.n_params = robot.n_params
        self.code = robot.platform.code
        self.wheelbase = robot.platform.wheelbase
        self.TTd = np.zeros((2, self.nq, self.nv))
        self.T, self.Td = self.TTd
        self.T[self.nq_p :, self.nv_p :] = np.eye(self.nq - self.nq_p)
        self.U = np.empty((3, self.nq))
        self.cols = np.concatenate(
            [np.arange(10 * (j - 1), 10 * j) for j in parameter_joints(model)]
        )
        self._zeros_q = np.zeros(self.nq)

    def torque_regressors(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pinocchio's ``Y(q, U[0], U[1])`` and ``Y_0g(q, U[2], 0)`` (without gravity), for the
        inputs :func:`regressor_inputs` left in ``U``.
        """
        U = self.U
        return (
            pin.computeJointTorqueRegressor(self.model, self._data, q, U[0], U[1]),
            pin.computeJointTorqueRegressor(
                self._model_nog, self._data_nog, q, U[2], self._zeros_q
            ),
        )

    def fill(
        self, q: np.ndarray, v: np.ndarray, v_c: np.ndarray, sigma: np.ndarray, H: np.ndarray,
        out: np.ndarray,
    ) -> np.ndarray:
        """Phi(q, v, v_c, sigma) of eq. 20 into ``out``, (nv, n_params), and return it.

        No argument checks: q is (nq,), the other vectors (nv,), all float64; ``H`` are the
        servo gains Phi's rows are divided by; ``out`` is C-contiguous float64. T and T_dot
        are left in ``T`` and ``Td``.
        """
        T = self.T
        regressor_inputs(self.code, q, v, v_c, sigma, self.wheelbase, T, self.Td, self.U)
        Y1, Y2 = self.torque_regressors(q)
        regressor_reduce(T, Y1, Y2, self.cols, self.nq_p, self.nv_p, v_c, sigma, H, out)
        return out


class GravityRegressor(NamedTuple):
    """The gravity regressor at rest, ``Y(q, 0, 0)``, of a robot's arm rows, from a model of
    the arm alone (:func:`gravity_regressor`).

    Attributes:
        model: the model whose ``computeJointTorqueRegressor(model, data, q[q0:], 0, 0)`` gives
            the arm rows; data: its data; zeros: its zero velocity and acceleration.
        q0: the first coordinate of the robot's q the model's q starts at.
        row0: the model's regressor row of the robot's first arm joint.
        cols: for every inertial parameter of chi, the model's regressor column that holds it
            (-1: a body the model does not have, whose column is zero in the arm rows).

    """

    model: pin.Model
    data: pin.Data
    zeros: np.ndarray
    q0: int
    row0: int
    cols: np.ndarray


#: configurations :func:`gravity_regressor` compares the two models at
GRAVITY_CHECK_SAMPLES = 8


def gravity_regressor(robot: MobileManipulator) -> GravityRegressor:
    """The cheapest model whose joint torque regressor at rest gives the arm rows of the
    robot's gravity regressor ``Y(q, 0, 0)`` (the columns chi's inertial part holds).

    The platform's joints translate in the horizontal plane and turn about the vertical
    (steering included), which leaves the gravity each arm body feels, and therefore the
    arm's rows, unchanged: the arm alone (the platform's joints locked at zero,
    ``pinocchio.buildReducedModel``) gives them at a fraction of the whole robot's cost.
    That is checked when built, at :data:`GRAVITY_CHECK_SAMPLES` configurations within the
    joint limits against the whole model (to round-off); where it does not hold (a model
    whose gravity is not along the yaw axis, a platform joint above an arm body that tilts),
    the whole model is used.
    """
    model = robot.model
    nq_p, n_q = robot.nq_p, robot.nq
    cols = np.concatenate([np.arange(10 * (j - 1), 10 * j) for j in parameter_joints(model)])
    whole = GravityRegressor(model, model.createData(), np.zeros(model.nq), 0, nq_p, cols)
    locked = [j for j in range(1, model.njoints) if model.idx_qs[j] < nq_p]
    if not locked or n_q != model.nq:
        return whole
    try:
        arm = pin.buildReducedModel(model, locked, pin.neutral(model))
    except (RuntimeError, ValueError):  # pragma: no cover - a model Pinocchio cannot reduce
        return whole
    if not (model.nv == model.nq and arm.nq == arm.nv == n_q - nq_p):
        return whole  # a joint of several coordinates: its rows would not follow q's
    # chi's inertial parameters by body: the arm model's joint of the same name, if any
    arm_cols = np.full(cols.shape[0], -1, dtype=np.int64)
    for k, j in enumerate(parameter_joints(model)):
        name = model.names[j]
        if arm.existJointName(name):
            ja = arm.getJointId(name)
            arm_cols[10 * k : 10 * k + 10] = np.arange(10 * (ja - 1), 10 * ja)
    reduced = GravityRegressor(arm, arm.createData(), np.zeros(arm.nq), nq_p, 0, arm_cols)
    rng = np.random.default_rng(2024)
    lower = np.where(np.isfinite(model.lowerPositionLimit), model.lowerPositionLimit, -np.pi)
    upper = np.where(np.isfinite(model.upperPositionLimit), model.upperPositionLimit, np.pi)
    lower, upper = np.maximum(lower, -10.0), np.minimum(upper, 10.0)
    data = model.createData()
    zeros = np.zeros(model.nq)
    for _ in range(GRAVITY_CHECK_SAMPLES):
        q = rng.uniform(lower, upper)
        Y = pin.computeJointTorqueRegressor(model, data, q, zeros, zeros)[nq_p:, cols]
        Ya = pin.computeJointTorqueRegressor(arm, reduced.data, q[nq_p:], reduced.zeros,
                                             reduced.zeros)
        if Ya.shape[0] != Y.shape[0]:
            return whole
        Yr = np.where(arm_cols >= 0, Ya[:, np.maximum(arm_cols, 0)], 0.0)
        if not np.allclose(Yr, Y, rtol=0.0, atol=1e-12 * max(1.0, float(np.abs(Y).max()))):
            return whole
    return reduced


# ---------------------------------------------------------------------------- kernels
@jit
def regressor_inputs(code, q, v, v_c, sigma, L, T, Td, U) -> None:
    """The inputs of the regressor's two Pinocchio calls into U:
    ``(b + c) / 2``, ``a``, ``(b - c) / 2`` with ``b = T v``, ``c = T v_c``,
    ``a = T sigma + T_dot v_c``; T and T_dot (the workspace's buffers) are set on the way.
    """
    transform_platform(code, q, L, T)
    transform_dot_platform(code, q, v, L, Td)
    nq, nv = T.shape
    for i in range(nq):
        b = 0.0
        c = 0.0
        a = 0.0
        for k in range(nv):
            b += T[i, k] * v[k]
            c += T[i, k] * v_c[k]
            a += T[i, k] * sigma[k] + Td[i, k] * v_c[k]
        U[0, i] = 0.5 * (b + c)
        U[1, i] = a
        U[2, i] = 0.5 * (b - c)


@jit
def regressor_reduce(T, Y1, Y2, cols, nq_p, nv_p, v_c, sigma, H,
                     Phi) -> None:
    """``Phi = H^-1 [T^T (Y1 - Y2)[:, cols], diag(sigma), diag(v_c)]`` (eq. 20).

    T is block diagonal, ``[[T_p, 0], [0, I]]``: the arm rows of ``T^T Y`` are rows of Y.
    Where ``cols`` is one run of columns (every bundled robot's), Phi's rows are summed over
    contiguous rows of Y (the same sums, in the same order, as column by column).
    """
    nq, nv = T.shape
    ni = cols.shape[0]
    c0 = cols[0] if ni else 0
    run = c0 >= 0
    for p in range(ni):
        if cols[p] != c0 + p:
            run = False
            break
    if run:
        for a in range(nv_p):
            h = H[a]
            row = Phi[a]
            for p in range(ni):
                row[p] = 0.0
            for i in range(nq_p):
                t = T[i, a]
                y1, y2 = Y1[i, c0 : c0 + ni], Y2[i, c0 : c0 + ni]
                for p in range(ni):
                    row[p] += t * (y1[p] - y2[p])
            for p in range(ni):
                row[p] /= h
        for i in range(nq_p, nq):
            a = i - nq_p + nv_p
            h = H[a]
            row = Phi[a]
            y1, y2 = Y1[i, c0 : c0 + ni], Y2[i, c0 : c0 + ni]
            for p in range(ni):
                row[p] = (y1[p] - y2[p]) / h
    else:
        _reduce_by_column(T, Y1, Y2, cols, nq_p, nv_p, H, Phi)
    for a in range(nv):
        h = H[a]
        for p in range(ni, Phi.shape[1]):
            Phi[a, p] = 0.0
        Phi[a, ni + a] = sigma[a] / h
        Phi[a, ni + nv + a] = v_c[a] / h


@jit
def _reduce_by_column(T, Y1, Y2, cols, nq_p, nv_p, H, Phi) -> None:
    """The inertial columns of :func:`regressor_reduce`'s Phi for any ``cols``, one column
    at a time.
    """
    nq = T.shape[0]
    ni = cols.shape[0]
    for a in range(nv_p):  # Phi row by row (its rows are contiguous)
        h = H[a]
        for p in range(ni):
            col = cols[p]
            acc = 0.0
            for i in range(nq_p):
                acc += T[i, a] * (Y1[i, col] - Y2[i, col])
            Phi[a, p] = acc / h
    for i in range(nq_p, nq):
        a = i - nq_p + nv_p
        h = H[a]
        for p in range(ni):
            col = cols[p]
            Phi[a, p] = (Y1[i, col] - Y2[i, col]) / h
