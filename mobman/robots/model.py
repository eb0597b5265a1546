"""A mobile manipulator in Pinocchio: kinematic model (eq. 1), dynamic model (eq. 3), regressor.

The robot is a Pinocchio model whose first joints are the platform's (prismatic x, prismatic y,
revolute yaw, plus a revolute steering joint for car-like platforms), followed by the arm's
joints, so the configuration ``q`` is an ordinary Pinocchio configuration with
``q_dot = T(q) v`` (Remark 1), ``v`` being the mobility vector of dimension ``nv`` =
delta_n. All joints are 1-DoF (URDF ``continuous`` joints become unbounded revolute joints), so
Pinocchio's Coriolis matrix is Christoffel-consistent and has the symmetry
``C(q, a) b = C(q, b) a`` that the regressor of Property 4 uses (reading note §4).

Everything numeric comes from Pinocchio: frame Jacobians, ``crba``, ``computeCoriolisMatrix``,
``computeGeneralizedGravity`` and ``computeJointTorqueRegressor``. This module holds the robot
object (its construction, argument checks, configuration helpers and payload); the work is done
by :mod:`mobman.robots.assembly` (Pinocchio model, limits, servo defaults, footprint, from the
spec), :mod:`mobman.robots.kinematics` (eq. 1, 15) and :mod:`mobman.robots.dynamics` (eq. 3 in
mobility coordinates, the regressor of eq. 20).

A model object keeps preallocated buffers and a Pinocchio ``Data``: its methods are not
thread-safe; give every thread (every simulated robot) its own model.
"""

from __future__ import annotations

import copy
import functools
import math
from typing import Any

import numpy as np
import pinocchio as pin

from mobman.checks import F64, as_float64
from mobman.errors import FrameNotFoundError, RobotSpecError
from mobman.jit import compiled_entry, jit
from mobman.robots.assembly import (
    PLATFORM_JOINTS,
    UNBOUNDED,
    assemble,
    default_servo,
    footprint_radius,
    home_configuration,
    honour_mimics,
    lock_joints,
    normalise_xml,
    platform_model,
    position_limits,
    velocity_limits,
)
from mobman.robots.dynamics import (
    Dynamics,
    RegressorWorkspace,
    RigidBodyDynamics,
    crba_returns_full_matrix,
    mobility_dynamics,
    parameter_joints,
    parameter_vector,
    parameter_vector_names,
    regressor_inputs,
    regressor_reduce,
    servo_dynamics,
)
from mobman.robots.kinematics import (
    KinematicState,
    manipulability_gradient,
    mobility_jacobian_and_position,
)
from mobman.robots.platforms import (
    Platform,
    integrate_configuration,
    transform_dot_platform,
    transform_platform,
)
from mobman.robots.spec import RobotSpec, ServoParameters, check_spec

#: What this module offers: the robot, and the names that were defined here before the split
#: (re-exported from :mod:`mobman.robots.assembly`, ``kinematics`` and ``dynamics``).
__all__ = [
    "PLATFORM_JOINTS",
    "UNBOUNDED",
    "Dynamics",
    "KinematicState",
    "MobileManipulator",
    "RigidBodyDynamics",
    "regressor_inputs",
    "regressor_reduce",
]


#: a KinematicState from the tuple of its fields, without the constructor's Python frame
_kinematic_state = functools.partial(tuple.__new__, KinematicState)
#: the calls of a kinematics pass, looked up once (module globals are found faster than a
#: module's attributes)
_FRAME_JACOBIAN = pin.computeFrameJacobian
_LWA = pin.LOCAL_WORLD_ALIGNED
_empty = np.empty


def _live_translation(model: pin.Model, data: pin.Data, frame_id: int) -> np.ndarray | None:
    """The translation of ``data.oMf[frame_id]`` as an array that stays a view of Data (what
    the Python binding gives when it shares memory), or None when it is a copy or the frame
    does not move between the two probe configurations (then every call reads it anew).
    """
    view = data.oMf[frame_id].translation
    q = pin.neutral(model)
    pin.framesForwardKinematics(model, data, q)
    first = data.oMf[frame_id].translation.copy()
    pin.framesForwardKinematics(model, data, q + 0.1)
    fresh = data.oMf[frame_id].translation.copy()
    if np.array_equal(first, fresh) or not np.array_equal(view, fresh):
        return None
    return view


@jit
def _checked_mobility_jacobian(code, q, L, Jq, T, J, p, h) -> float:
    """:func:`mobman.robots.kinematics.mobility_jacobian_and_position` for a q that may not be
    finite: -1 (nothing written) when an entry of q is not finite.
    """
    for x in q:
        if not math.isfinite(x):
            return -1.0
    return mobility_jacobian_and_position(code, q, L, Jq, T, J, p, h)


@jit
def _all_finite(a) -> bool:
    """Whether every entry of the 1-D array ``a`` is finite (~0.2 us a call, no temporary)."""
    for x in a:
        if not math.isfinite(x):
            return False
    return True


class MobileManipulator:
    """A wheeled mobile manipulator: Pinocchio model, eq. 1 kinematics and eq. 3 dynamics.

    Build it with :func:`mobman.load_robot`. Public attributes: ``name``, ``spec``,
    ``platform`` (:class:`mobman.robots.platforms.Platform`), ``model`` / ``data`` (Pinocchio),
    ``nq``, ``nv``, ``ee_frame`` (name), ``arm_joint_names``, ``lower`` / ``upper`` (position
    limits, nq), ``velocity_limit`` (nv), ``servo`` (:class:`mobman.robots.spec.ServoParameters`),
    ``footprint_radius`` [m].
    """

    def __init__(self, spec: RobotSpec) -> None:
        from mobman.robots.urdf_check import check_model_inertias, read_urdf

        if not isinstance(spec, RobotSpec):
            raise RobotSpecError(f"expected a RobotSpec, got {type(spec).__name__}")
        check_spec(spec)
        self.spec = spec
        self.name = spec.name
        self.platform = Platform(spec.platform, spec.wheelbase, spec.max_steer)
        info = read_urdf(spec.urdf, spec.package_dirs, check_meshes=spec.check_meshes)
        self._xml = normalise_xml(info.xml)
        try:
            arm = pin.buildModelFromXML(self._xml)
        except (RuntimeError, ValueError) as exc:  # pragma: no cover - read_urdf guards
            raise RobotSpecError(f"{info.source}: Pinocchio could not build it: {exc}") from exc
        check_model_inertias(info, arm)
        self._source = info.source
        mimics = {n: j.mimic for n, j in info.joints.items() if j.mimic is not None}
        locked = honour_mimics(arm, spec.locked_joints, mimics, info.source)
        arm, self._lock_ids, self._q_lock = lock_joints(arm, locked)
        self.model = assemble(spec, self.platform, arm)
        self._setup()

    # ------------------------------------------------------------------ construction
    def _setup(self) -> None:
        model = self.model
        if model.nq != model.nv:
            raise RobotSpecError(
                f"{self._source}: only 1-DoF joints are supported (got nq={model.nq}, "
                f"nv={model.nv}); floating or planar joints in the URDF are not allowed"
            )
        for j in model.joints[1:]:
            if j.nq != 1:
                raise RobotSpecError(f"{self._source}: joint {j} is not a 1-DoF joint")
        self.data = model.createData()
        self.nq_p = self.platform.nq
        self.nv_p = self.platform.nv
        self.nq = model.nq
        self.nv = self.nv_p + (model.nq - self.nq_p)
        self.n_arm = model.nq - self.nq_p
        ee = self.spec.end_effector
        if not ee or not model.existFrame(ee):
            raise FrameNotFoundError("end-effector frame", ee, [f.name for f in model.frames])
        self.ee_frame = ee
        self.ee_frame_id = model.getFrameId(ee)
        frame = model.frames[self.ee_frame_id]
        self._ee_joint = frame.parentJoint
        self._ee_local = frame.placement.translation.copy()
        if self._ee_joint < model.getJointId(PLATFORM_JOINTS[2]):
            raise RobotSpecError(f"end-effector frame {ee!r} is not carried by the robot")
        self.arm_joint_names = [model.names[j] for j in range(1, model.njoints)][self.nq_p :]
        self.lower, self.upper = position_limits(model, self.spec, self.arm_joint_names)
        self.position_limited = self.upper - self.lower < 1e8
        self.velocity_limit = velocity_limits(model, self.spec, self.platform)
        # parameters (eq. 20): 10 inertial parameters of every body but the x/y sliders, D, P
        self.n_inertial = 10 * len(parameter_joints(model))
        self.n_params = self.n_inertial + 2 * self.nv
        # buffers of transform / transform_dot (views of one array)
        self._T, self._Td = np.zeros((2, self.nq, self.nv))
        self._T[self.nq_p :, self.nv_p :] = np.eye(self.n_arm)
        # hot-path helpers (kinematics, regressor, plant)
        self._crba_full = crba_returns_full_matrix(model, self.data)
        self._oMf = self.data.oMf  # Data's frame placements (a reference, not a copy)
        # the end-effector's translation in Data, a view made once (None: the binding copies)
        self._ee_translation = _live_translation(model, self.data, self.ee_frame_id)
        self._q_shape, self._J_shape = (self.nq,), (3, self.nv)  # made once
        self._platform_code = self.platform.code
        self._wheelbase = self.platform.wheelbase
        # the kinematics kernels' entry points for the types of a pass's arguments (Pinocchio's
        # Jacobian as it returns it, Data's translation view, buffers made here and fresh
        # arrays; q C-contiguous): no type dispatch (None: Data's translation is a copy)
        self._kinematics_entry = self._kinematics_into_entry = None
        if self._ee_translation is not None:
            q0 = pin.neutral(model)
            Jq = _FRAME_JACOBIAN(model, self.data, q0, self.ee_frame_id, _LWA)
            args = (self._platform_code, q0, self._wheelbase, Jq, self._T,
                    _empty(self._J_shape), self._ee_translation, _empty(3))
            self._kinematics_entry = compiled_entry(_checked_mobility_jacobian, *args)
            self._kinematics_into_entry = compiled_entry(mobility_jacobian_and_position, *args)
        self._regressor = RegressorWorkspace(self)  # what regressor() fills
        self.home = home_configuration(model, self.spec, self.lower, self.upper,
                                       self.arm_joint_names)
        Mbar_home = self.rigid_body_dynamics(self.home, np.zeros(self.nv)).M
        self.servo = default_servo(self.spec, Mbar_home, self.nv_p)
        self.footprint_radius = footprint_radius(self.spec)

    def _platform_model(self) -> tuple[pin.Model, int]:
        """The platform's Pinocchio model and mount frame (the geometry builders use it)."""
        return platform_model(self.spec, self.platform)

    def set_servo(self, servo: ServoParameters) -> None:
        """Replace the servo parameters H, D, P (each (nv,), positive)."""
        for k in ("H", "D", "P"):
            a = np.asarray(getattr(servo, k), dtype=float)
            if a.shape != (self.nv,) or not np.all(np.isfinite(a)) or np.any(a <= 0):
                raise RobotSpecError(f"servo.{k} must be {self.nv} positive finite numbers")
        self.servo = servo

    # ------------------------------------------------------------------ configuration
    def neutral(self) -> np.ndarray:
        """Configuration at the origin with the arm at its home configuration."""
        return self.home.copy()

    def check_configuration(self, q: np.ndarray, name: str = "q") -> np.ndarray:
        """Return ``q`` as a float array of size nq, raising on a wrong size or NaN.

        Raises:
            RobotSpecError: ``q`` is not nq finite real numbers (the message names the robot,
                ``name`` and nq).

        """
        return self._vector(q, self.nq, None, name)

    def _vector(self, value: Any, n: int, method: str | None, arg: str) -> np.ndarray:
        """``value`` as the finite 1-D float64 array of length n a public method needs.

        The guard of every public method's vector arguments. A correct float64 array is
        returned as it is after one inline test (``type``, ``dtype``, shape and
        ``_all_finite``: ~0.3 us per vector on the control loop's path); any other
        array-like of n real numbers is converted; a wrong length, a non-finite entry, complex
        values, booleans or text raise a :class:`mobman.errors.RobotSpecError` naming the
        robot, ``method``, the argument ``arg`` and n.
        """
        if (type(value) is np.ndarray and value.dtype is F64 and value.shape == (n,)
                and _all_finite(value)):
            return value
        where = f"{self.name}: {method}: {arg}" if method else f"{self.name}: {arg}"
        a = value
        if not (type(value) is np.ndarray and value.dtype is F64):
            a = as_float64(value, n, where, RobotSpecError, numbers_only=True)
        if a.shape != (n,):
            raise RobotSpecError(f"{where} must be {n} numbers: expected shape ({n},), got "
                                 f"{a.shape}")
        if not _all_finite(a):
            i = int(np.flatnonzero(~np.isfinite(a))[0])
            raise RobotSpecError(f"{where} must be {n} finite numbers, {arg}[{i}] is {a[i]}")
        return a

    def _scalar(self, value: Any, method: str, arg: str) -> float:
        """``value`` as a finite float (no bool, complex or text), else a RobotSpecError."""
        if type(value) is float and math.isfinite(value):
            return value
        if isinstance(value, (bool, np.bool_, str, bytes)) or np.iscomplexobj(value):
            raise RobotSpecError(f"{self.name}: {method}: {arg} must be a real number, got "
                                 f"{value!r}")
        try:
            x = float(value)
        except (TypeError, ValueError):
            raise RobotSpecError(f"{self.name}: {method}: {arg} must be a real number, got "
                                 f"{value!r}") from None
        if not math.isfinite(x):
            raise RobotSpecError(f"{self.name}: {method}: {arg} must be finite, got {value!r}")
        return x

    def platform_pose(self, q: np.ndarray) -> np.ndarray:
        """(x [m], y [m], theta [rad]) of the platform."""
        return self._vector(q, self.nq, "platform_pose", "q")[:3]

    def integrate(self, q: np.ndarray, v: np.ndarray, dt: float) -> np.ndarray:
        """Configuration after ``dt`` [s] at constant mobility velocity ``v`` (q_dot = T v)."""
        q = self._vector(q, self.nq, "integrate", "q")
        v = self._vector(v, self.nv, "integrate", "v")
        dt = self._scalar(dt, "integrate", "dt")
        out = np.empty(self.nq)
        pf = self.platform
        integrate_configuration(
            pf.code, q, v, dt, pf.wheelbase, pf.max_steer, self.nq_p, self.nv_p, out
        )
        return out

    def transform(self, q: np.ndarray) -> np.ndarray:
        """T(q), (nq, nv): ``q_dot = T(q) v`` (Remark 1). Returns an internal buffer."""
        q = self._vector(q, self.nq, "transform", "q")
        transform_platform(self._platform_code, q, self._wheelbase, self._T)
        return self._T

    def transform_dot(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """dT/dt along ``q_dot = T(q) v``, (nq, nv). Returns an internal buffer."""
        q = self._vector(q, self.nq, "transform_dot", "q")
        v = self._vector(v, self.nv, "transform_dot", "v")
        transform_dot_platform(self._platform_code, q, v, self._wheelbase, self._Td)
        return self._Td

    # ------------------------------------------------------------------ kinematics (eq. 1)
    def kinematics(self, q: np.ndarray) -> KinematicState:
        """End-effector position, mobility Jacobian (eq. 1) and manipulability (eq. 15)."""
        if not (type(q) is np.ndarray and q.dtype is F64 and q.shape == self._q_shape):
            q = self._vector(q, self.nq, "kinematics", "q")
        Jq = _FRAME_JACOBIAN(self.model, self.data, q, self.ee_frame_id, _LWA)
        # computeFrameJacobian places the frame: oMf = oMi * placement (one SE3 product)
        p = self._ee_translation
        kernel = self._kinematics_entry
        if p is None or not q.flags.c_contiguous:
            kernel = _checked_mobility_jacobian
            if p is None:
                p = self._oMf[self.ee_frame_id].translation
        h = _empty(3)
        J = _empty(self._J_shape)
        w = kernel(self._platform_code, q, self._wheelbase, Jq, self._T, J, p, h)
        if w < 0.0:  # q not finite: the check's message
            self._vector(q, self.nq, "kinematics", "q")
        return _kinematic_state((h, J, w))

    def _kinematics_into(self, q: np.ndarray, h: np.ndarray, J: np.ndarray) -> KinematicState:
        """:meth:`kinematics` into the caller's buffers, without argument checks.

        The control step's path (:meth:`mobman.control.team.TeamController.step` checks its
        inputs once for the team): ``q`` a finite float64 (nq,) array, ``h`` a float64 (3,)
        and ``J`` a C-contiguous float64 (3, nv) array, overwritten; the state returned holds
        them (valid until the next call with the same buffers).
        """
        Jq = _FRAME_JACOBIAN(self.model, self.data, q, self.ee_frame_id, _LWA)
        p = self._ee_translation
        kernel = self._kinematics_into_entry
        if p is None or not (q.flags.c_contiguous and h.flags.c_contiguous):
            kernel = mobility_jacobian_and_position
            if p is None:
                p = self._oMf[self.ee_frame_id].translation
        w = kernel(self._platform_code, q, self._wheelbase, Jq, self._T, J, p, h)
        return _kinematic_state((h, J, w))

    def _kinematics_pass(self, q: np.ndarray, h: np.ndarray, J: np.ndarray) -> KinematicState:
        """:meth:`_kinematics_into` for a C-contiguous ``q`` and ``h`` (the caller's
        guarantee, e.g. rows of a team's block): the kernel's compiled entry point without
        looking at their layouts.
        """
        kernel = self._kinematics_into_entry
        if kernel is None:  # Data's translation is a copy: read at every call
            return self._kinematics_into(q, h, J)
        Jq = _FRAME_JACOBIAN(self.model, self.data, q, self.ee_frame_id, _LWA)
        return _kinematic_state((h, J, kernel(self._platform_code, q, self._wheelbase, Jq,
                                              self._T, J, self._ee_translation, h)))

    def ee_position(self, q: np.ndarray) -> np.ndarray:
        """End-effector position h(q) in the world frame [m]."""
        q = self._vector(q, self.nq, "ee_position", "q")
        pin.forwardKinematics(self.model, self.data, q)
        oMi = self.data.oMi[self._ee_joint]
        return oMi.rotation @ self._ee_local + oMi.translation

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """3 x nv Jacobian of h with respect to the mobility vector: ``J_q(q) T(q)`` (eq. 1)."""
        return self.kinematics(self._vector(q, self.nq, "jacobian", "q")).J

    def manipulability(self, q: np.ndarray) -> float:
        """Manipulability ``w = sqrt(det(J J^T))`` (eq. 15)."""
        return self.kinematics(self._vector(q, self.nq, "manipulability", "q")).w

    def manipulability_gradient(self, q: np.ndarray) -> np.ndarray:
        """Gradient of w (eq. 15) with respect to the configuration q, (nq,).

        ``dw/dq_k = w tr((J J^T)^-1 J dJ_k^T)`` with ``dJ_k = (dJ_q/dq_k) T + J_q dT/dq_k``
        (:func:`mobman.robots.kinematics.manipulability_gradient`).
        """
        q = self._vector(q, self.nq, "manipulability_gradient", "q")
        ks = self.kinematics(q)
        return manipulability_gradient(
            self.model, self.data, self.ee_frame_id, self.platform, q, ks, self.transform(q).copy()
        )

    # ------------------------------------------------------------------ dynamics (eq. 3)
    def rigid_body_dynamics(self, q: np.ndarray, v: np.ndarray) -> RigidBodyDynamics:
        """Mbar, Cbar(q, v), Gbar in mobility coordinates (reading note §4).

        ``Mbar = T^T M_q T``, ``Cbar = T^T (M_q T_dot + C_q(q, T v) T)``, ``Gbar = T^T G_q``
        (:func:`mobman.robots.dynamics.mobility_dynamics`).
        """
        q = self._vector(q, self.nq, "rigid_body_dynamics", "q")
        v = self._vector(v, self.nv, "rigid_body_dynamics", "v")
        T = self.transform(q)
        Td = self.transform_dot(q, v)
        Mq = self.joint_mass_matrix(q)
        return mobility_dynamics(self.model, self.data, q, v, T, Td, Mq)

    def joint_mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """The full, symmetric joint-space mass matrix M_q(q) (Pinocchio's ``crba``), (nq, nq)."""
        q = self._vector(q, self.nq, "joint_mass_matrix", "q")
        Mq = pin.crba(self.model, self.data, q)
        if not self._crba_full:  # older Pinocchio: only the upper triangle is filled
            Mq = np.triu(Mq) + np.triu(Mq, 1).T
        return Mq

    def dynamics(self, q: np.ndarray, v: np.ndarray) -> Dynamics:
        """M, C(q, v), G of eq. 3.

        ``M = H^-1 (Mbar + D)``, ``C = H^-1 (Cbar + P)``, ``G = H^-1 Gbar``.
        """
        q = self._vector(q, self.nq, "dynamics", "q")
        v = self._vector(v, self.nv, "dynamics", "v")
        return servo_dynamics(self.rigid_body_dynamics(q, v), self.servo)

    def regressor(
        self, q: np.ndarray, v: np.ndarray, v_c: np.ndarray, sigma: np.ndarray,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """Phi(q, v, v_c, sigma), (nv, n_params): ``Phi chi = M sigma + C(q, v) v_c + G`` (eq. 20).

        From two calls of Pinocchio's joint torque regressor (Property 4, reading note
        §4): with ``a = T sigma + T_dot v_c``, ``b = T v``, ``c = T v_c`` and the polarisation
        identity ``C_q(b) c = [C_q(b+c)(b+c) - C_q(b-c)(b-c)] / 4``,
        ``M_q a + C_q(b) c + g = Y(q, (b+c)/2, a) - Y_0g(q, (b-c)/2, 0)`` where ``Y_0g`` is the
        regressor without gravity. Columns: inertial parameters of every body (10 each), then
        D, then P, all divided row-wise by H (:class:`mobman.robots.dynamics.RegressorWorkspace`).

        Args:
            q: configuration, (nq,).
            v: mobility velocity, (nv,).
            v_c: kinematic command, (nv,).
            sigma: ``v_c_dot + L_v tanh(L_v^-1 K_v v~)``, (nv,).
            out: optional C-contiguous (nv, n_params) array, overwritten with Phi and
                returned (no allocation).

        """
        q = self._vector(q, self.nq, "regressor", "q")
        v = self._vector(v, self.nv, "regressor", "v")
        v_c = self._vector(v_c, self.nv, "regressor", "v_c")
        sigma = self._vector(sigma, self.nv, "regressor", "sigma")
        if out is None:
            out = np.empty((self.nv, self.n_params))
        elif (not isinstance(out, np.ndarray) or out.shape != (self.nv, self.n_params)
              or not out.flags.c_contiguous or not out.flags.writeable
              or out.dtype != np.float64):
            raise RobotSpecError(
                f"{self.name}: regressor: out must be a writeable, C-contiguous float "
                f"({self.nv}, {self.n_params}) array"
            )
        return self._regressor.fill(q, v, v_c, sigma, self.servo.H, out)

    def parameters(self) -> np.ndarray:
        """The parameter vector chi of eq. 20: inertial parameters of the bodies, D, P."""
        return parameter_vector(self.model, self.servo)

    def parameter_names(self) -> list[str]:
        """A name for every entry of :meth:`parameters`."""
        return parameter_vector_names(self.model, self.nv)

    def perturbed_parameters(
        self, relative_error: float, rng: np.random.Generator
    ) -> np.ndarray:
        """Chi with every entry off by ``relative_error`` (random sign): the paper's 30%."""
        if not (math.isfinite(relative_error) and 0.0 <= relative_error < 1.0):
            raise RobotSpecError(f"relative_error must be in [0, 1), got {relative_error!r}")
        chi = self.parameters()
        signs = rng.choice((-1.0, 1.0), size=chi.shape)
        return chi * (1.0 + relative_error * signs)

    def holding_capacity(self, q: np.ndarray, share: float = 1.0) -> tuple[float, str]:
        """The largest payload [kg] the arm's velocity servos hold at rest in configuration
        ``q`` (e.g. :meth:`neutral`, the home pose) with every servo reference within ``share``
        of its velocity limit beyond the gravity reference, and the joint that limits it.

        With eq. 3's servo ``tau = H (v_ref - v) - b v`` a joint holds gravity at rest with
        ``v_ref = G = H^-1 Gbar``: a payload m adds ``m dG/dm`` (linear in m), so the capacity
        is ``min_j share limit_j / |dG_j/dm|`` over the arm joints.
        """
        if not (isinstance(share, (int, float)) and math.isfinite(share) and share > 0):
            raise RobotSpecError(f"share must be > 0, got {share!r}")
        q = self._vector(q, self.nq, "holding_capacity", "q")
        v = np.zeros(self.nv)
        dG = np.abs(self.with_payload(1.0).dynamics(q, v).G - self.dynamics(q, v).G)
        arm = slice(self.nv_p, self.nv)
        ratio = share * self.velocity_limit[arm] / np.maximum(dG[arm], 1e-300)
        if ratio.size == 0:
            return math.inf, ""
        j = int(np.argmin(ratio))
        return float(ratio[j]), self.arm_joint_names[j]

    def with_payload(self, mass: float) -> MobileManipulator:
        """A copy whose end-effector carries a point mass [kg] (changes the true model only)."""
        if not (math.isfinite(mass) and mass >= 0):
            raise RobotSpecError(f"payload mass must be >= 0 kg, got {mass!r}")
        model = self.model.copy()
        if mass > 0:
            model.inertias[self._ee_joint] = model.inertias[self._ee_joint] + pin.Inertia(
                mass, self._ee_local.copy(), np.zeros((3, 3))
            )
        other = copy.copy(self)
        other.model = model
        other._setup()
        other.servo = self.servo  # the servos do not change with what the gripper holds
        return other

    # ------------------------------------------------------------------ geometry
    @property
    def visual_model(self) -> pin.GeometryModel:
        """Visual geometry of the whole robot (built on first use), meshes with absolute paths."""
        if getattr(self, "_visual", None) is None:
            from mobman.robots.visual import build_visual_model

            self._visual = build_visual_model(self)
        return self._visual

    def summary(self) -> dict[str, Any]:
        """A dict describing the robot: nq, nv, platform kind, end-effector, masses."""
        return {
            "name": self.name,
            "nq": self.nq,
            "nv": self.nv,
            "platform": self.platform.kind,
            "end_effector": self.ee_frame,
            "arm_joints": self.arm_joint_names,
            "mass_kg": float(sum(i.mass for i in self.model.inertias)),
            "footprint_radius": self.footprint_radius,
            "n_params": self.n_params,
            "source": str(self._source),
        }

    def __repr__(self) -> str:
        return (
            f"MobileManipulator({self.name!r}, platform={self.platform.kind}, nq={self.nq}, "
            f"nv={self.nv}, ee={self.ee_frame!r})"
        )

