"""A mobile manipulator in Pinocchio: kinematic model (eq. 1), dynamic model (eq. 3), regressor.

The robot is a Pinocchio model whose first joints are the platform's (prismatic x, prismatic y,
revolute yaw, plus a revolute steering joint for car-like platforms), followed by the arm's
joints, so the configuration ``q`` is an ordinary Pinocchio configuration with
``q_dot = T(q) v`` (Remark 1), ``v`` being the mobility vector of dimension ``nv`` =
delta_n. All joints are 1-DoF (URDF ``continuous`` joints become unbounded revolute joints), so
Pinocchio's Coriolis matrix is Christoffel-consistent and has the symmetry
``C(q, a) b = C(q, b) a`` that the regressor of Property 4 uses (README reading note §4).

Everything numeric comes from Pinocchio: frame Jacobians, ``crba``, ``computeCoriolisMatrix``,
``computeGeneralizedGravity`` and ``computeJointTorqueRegressor``.

A model object keeps preallocated buffers and a Pinocchio ``Data``: its methods are not
thread-safe; give every thread (every simulated robot) its own model.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np
import pinocchio as pin

from mobman._annotations import resolved_fields
from mobman.checks import F64, as_float64
from mobman.errors import FrameNotFoundError, RobotSpecError
from mobman.jit import jit
from mobman.robots.platforms import (
    Platform,
    integrate_configuration,
    transform_dot_platform,
    transform_platform,
)
from mobman.robots.spec import (
    RobotSpec,
    ServoParameters,
    check_wheels,
    finite_vector,
    mount_placement,
)

#: Names of the joints mobman adds for the platform.
PLATFORM_JOINTS = ("mobman_base_x", "mobman_base_y", "mobman_base_yaw", "mobman_steer")
#: Position bound used for unbounded (continuous or platform) joints [rad or m].
UNBOUNDED = 1.0e9


@resolved_fields
class KinematicState(NamedTuple):
    """One forward-kinematics pass, shared by every layer of a control step.

    Attributes:
        h: end-effector position in the world frame [m], (3,).
        J: Jacobian of ``h`` with respect to the mobility vector ``v`` (eq. 1), (3, nv).
        w: manipulability ``sqrt(det(J J^T))`` (eq. 15).

    """

    h: np.ndarray
    J: np.ndarray
    w: float


@resolved_fields
class Dynamics(NamedTuple):
    """The velocity-input dynamic model of eq. 3: ``M v_dot + C v + G + d = v_ref``."""

    M: np.ndarray
    C: np.ndarray
    G: np.ndarray


@resolved_fields
class RigidBodyDynamics(NamedTuple):
    """Rigid-body terms in mobility coordinates (README reading note §4): Mbar, Cbar, Gbar."""

    M: np.ndarray
    C: np.ndarray
    G: np.ndarray


@jit
def _all_finite(a) -> bool:
    """Whether every entry of the 1-D array ``a`` is finite (~0.2 us a call, no temporary)."""
    for x in a:
        if not math.isfinite(x):
            return False
    return True


def _box_inertia(mass: float, size: np.ndarray) -> pin.Inertia:
    lx, ly, lz = size
    I = np.diag(
        [mass * (ly**2 + lz**2) / 12, mass * (lx**2 + lz**2) / 12, mass * (lx**2 + ly**2) / 12]
    )
    return pin.Inertia(mass, np.array([0.0, 0.0, lz / 2]), I)


def _normalise_xml(xml: str) -> str:
    """Prepare a validated URDF for Pinocchio.

    - ``continuous`` joints become revolute joints with huge limits (1-DoF in q, README reading
      note §4);
    - a fixed joint named like a link is renamed ``<name>_joint`` (Pinocchio's appendModel
      cannot tell two frames of one name apart).
    """
    import xml.etree.ElementTree as ET

    import defusedxml.ElementTree as DET  # noqa: N814

    root = DET.fromstring(xml)
    changed = False
    link_names = {link.get("name") for link in root.iter("link")}
    for joint in root.iter("joint"):
        if joint.get("type") == "continuous":
            joint.set("type", "revolute")
            limit = joint.find("limit")
            if limit is None:
                limit = ET.SubElement(joint, "limit")
            limit.set("lower", str(-UNBOUNDED))
            limit.set("upper", str(UNBOUNDED))
            changed = True
        if joint.get("type") == "fixed" and joint.get("name") in link_names:
            joint.set("name", joint.get("name") + "_joint")
            changed = True
    return ET.tostring(root, encoding="unicode") if changed else xml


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

        self.spec = spec
        self.name = spec.name
        check_wheels(spec.wheels)
        self.platform = Platform(spec.platform, spec.wheelbase, spec.max_steer)
        info = read_urdf(spec.urdf, spec.package_dirs, check_meshes=spec.check_meshes)
        self._xml = _normalise_xml(info.xml)
        try:
            arm = pin.buildModelFromXML(self._xml)
        except (RuntimeError, ValueError) as exc:  # pragma: no cover - read_urdf guards
            raise RobotSpecError(f"{info.source}: Pinocchio could not build it: {exc}") from exc
        check_model_inertias(info, arm)
        self._source = info.source
        arm, self._lock_ids, self._q_lock = self._reduce(arm)
        self.model = self._assemble(arm)
        self._setup()

    # ------------------------------------------------------------------ construction
    def _reduce(self, arm: pin.Model) -> tuple[pin.Model, list[int], np.ndarray]:
        locked = self.spec.locked_joints
        items = locked.items() if isinstance(locked, Mapping) else [(n, None) for n in locked]
        q_ref = pin.neutral(arm)
        ids = []
        for name, value in items:
            if not arm.existJointName(name):
                raise FrameNotFoundError("joint to lock", name, list(arm.names)[1:])
            jid = arm.getJointId(name)
            j = arm.joints[jid]
            if j.nq != 1:
                raise RobotSpecError(f"locked joint {name!r}: only 1-DoF joints are supported")
            lo, hi = arm.lowerPositionLimit[j.idx_q], arm.upperPositionLimit[j.idx_q]
            if value is None:
                val = 0.0 if lo <= 0.0 <= hi else lo
            else:
                val = float(value)
                if not (math.isfinite(val) and lo <= val <= hi):
                    raise RobotSpecError(
                        f"locked joint {name!r}: value {value!r} outside [{lo}, {hi}]"
                    )
            q_ref[j.idx_q] = val
            ids.append(jid)
        if not ids:
            return arm, [], q_ref
        return pin.buildReducedModel(arm, ids, q_ref), ids, q_ref

    def _platform_model(self) -> tuple[pin.Model, int]:
        base = pin.Model()
        base.name = "mobman_platform"
        jx = base.addJoint(0, pin.JointModelPX(), pin.SE3.Identity(), PLATFORM_JOINTS[0])
        jy = base.addJoint(jx, pin.JointModelPY(), pin.SE3.Identity(), PLATFORM_JOINTS[1])
        jyaw = base.addJoint(jy, pin.JointModelRZ(), pin.SE3.Identity(), PLATFORM_JOINTS[2])
        for j in (jx, jy, jyaw):
            base.addJointFrame(j)
        body = self.spec.platform_body
        if body is not None:
            unknown = set(body) - {"mass", "size"}
            if unknown:
                raise RobotSpecError(f"platform_body: unknown keys {sorted(unknown)}")
            mass = float(body.get("mass", 25.0))
            size = finite_vector(body.get("size", (0.6, 0.5, 0.3)), 3, "platform_body.size")
            if not (math.isfinite(mass) and mass > 0 and np.all(size > 0)):
                raise RobotSpecError("platform_body: mass and size must be positive")
            base.appendBodyToJoint(jyaw, _box_inertia(mass, size), pin.SE3.Identity())
        fid = base.addFrame(
            pin.Frame("mobman_platform", jyaw, base.getFrameId(PLATFORM_JOINTS[2]),
                      pin.SE3.Identity(), pin.FrameType.OP_FRAME)
        )
        if self.platform.kind == "carlike":
            L = self.platform.wheelbase
            js = base.addJoint(
                jyaw, pin.JointModelRZ(), pin.SE3(np.eye(3), np.array([L, 0.0, 0.0])),
                PLATFORM_JOINTS[3],
            )
            base.addJointFrame(js)
            # the steered front-wheel assembly: 2 kg disc of radius 0.1 m about its vertical axis
            base.appendBodyToJoint(
                js, pin.Inertia(2.0, np.zeros(3), np.diag([0.006, 0.006, 0.01])),
                pin.SE3.Identity(),
            )
            base.lowerPositionLimit[3] = -self.platform.max_steer
            base.upperPositionLimit[3] = self.platform.max_steer
        for i in range(3):
            base.lowerPositionLimit[i] = -UNBOUNDED
            base.upperPositionLimit[i] = UNBOUNDED
        return base, fid

    def _assemble(self, arm: pin.Model) -> pin.Model:
        base, fid = self._platform_model()
        mount = mount_placement(self.spec.mount)
        # appendModel also moves what the arm's universe carries (links fixed to the URDF
        # root, e.g. the paper robot's platform body) onto the platform's yaw body.
        full = pin.appendModel(base, arm, fid, mount)
        full.name = arm.name
        return full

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
        self.lower = model.lowerPositionLimit.copy()
        self.upper = model.upperPositionLimit.copy()
        for jname, bounds in dict(self.spec.position_limits).items():
            if not model.existJointName(jname):
                raise FrameNotFoundError("joint (position_limits)", jname, self.arm_joint_names)
            lo_hi = finite_vector(bounds, 2, f"position_limits.{jname}")
            iq = model.joints[model.getJointId(jname)].idx_q
            if not (self.lower[iq] <= lo_hi[0] < lo_hi[1] <= self.upper[iq]):
                raise RobotSpecError(
                    f"position_limits.{jname}: {list(lo_hi)} must be an interval inside the "
                    f"URDF's [{self.lower[iq]}, {self.upper[iq]}]"
                )
            self.lower[iq], self.upper[iq] = lo_hi
        self.position_limited = self.upper - self.lower < 1e8
        self.velocity_limit = np.empty(self.nv)
        self.velocity_limit[self.nv_p :] = model.velocityLimit[self.nq_p :]
        vlim = self.spec.platform_velocity_limits
        if vlim is None:
            vlim = {"unicycle": (1.0, 2.0), "omni": (1.0, 1.0, 2.0), "carlike": (1.0, 1.0)}[
                self.platform.kind
            ]
        self.velocity_limit[: self.nv_p] = finite_vector(
            vlim, self.nv_p, "platform_velocity_limits"
        )
        if np.any(self.velocity_limit <= 0):
            raise RobotSpecError(f"velocity limits must be positive: {self.velocity_limit}")
        # Pinocchio model with zero gravity, for the Coriolis part of the regressor.
        self._model_nog = self.model.copy()
        self._model_nog.gravity = pin.Motion.Zero()
        self._data_nog = self._model_nog.createData()
        # parameters: 10 inertial parameters of every body but the massless x/y sliders
        self._param_joints = list(range(3, model.njoints))
        self._param_cols = np.concatenate(
            [np.arange(10 * (j - 1), 10 * j) for j in self._param_joints]
        )
        self.n_inertial = 10 * len(self._param_joints)
        self.n_params = self.n_inertial + 2 * self.nv
        # buffers
        self._TTd = np.zeros((2, self.nq, self.nv))  # T and T_dot, packed for the kernels
        self._T, self._Td = self._TTd
        self._T[self.nq_p :, self.nv_p :] = np.eye(self.n_arm)
        # hot-path helpers (kinematics, regressor, plant)
        self._crba_full = _crba_returns_full_matrix(model, self.data)
        self._zeros_q = np.zeros(self.nq)
        self._oMf = self.data.oMf  # Data's frame placements (a reference, not a copy)
        self._platform_code = self.platform.code
        self._wheelbase = self.platform.wheelbase
        self._U = np.empty((3, self.nq))  # the two regressor calls' inputs
        self.home = self._home_configuration()
        self.servo = self._default_servo()
        r = self.spec.footprint_radius
        if r is not None and (isinstance(r, bool) or not isinstance(r, (int, float))
                              or not (math.isfinite(r) and r > 0)):
            raise RobotSpecError(f"footprint_radius must be a radius > 0 [m], got {r!r}")
        self.footprint_radius = float(r) if r is not None else self._estimate_footprint()

    def _home_configuration(self) -> np.ndarray:
        q = np.zeros(self.nq)
        names = list(self.model.names)
        for name, val in dict(self.spec.home).items():
            if name not in names:
                raise FrameNotFoundError("joint (home)", name, self.arm_joint_names)
            q[self.model.joints[self.model.getJointId(name)].idx_q] = float(val)
        return np.clip(q, self.lower, self.upper)

    def _default_servo(self) -> ServoParameters:
        bw = dict(self.spec.servo_bandwidth)
        unknown = set(bw) - {"platform", "arm"}
        if unknown:
            raise RobotSpecError(f"servo_bandwidth: unknown keys {sorted(unknown)}")
        bw_p = float(bw.get("platform", 5.0))
        bw_a = float(bw.get("arm", 100.0))
        ar, fr = float(self.spec.armature_ratio), float(self.spec.friction_ratio)
        if not all(math.isfinite(x) and x > 0 for x in (bw_p, bw_a)):
            raise RobotSpecError("servo_bandwidth values must be positive [rad/s]")
        if not (math.isfinite(ar) and ar > 0 and math.isfinite(fr) and fr >= 0):
            raise RobotSpecError("armature_ratio must be > 0 and friction_ratio >= 0")
        Mbar = self.rigid_body_dynamics(self.home, np.zeros(self.nv)).M
        diag = np.maximum(np.diag(Mbar).copy(), 1e-4)
        D = ar * diag
        bwv = np.full(self.nv, bw_a)
        bwv[: self.nv_p] = bw_p
        H = bwv * (diag + D)
        return ServoParameters(H=H, D=D, P=H * (1.0 + fr))

    def _estimate_footprint(self) -> float:
        body = self.spec.platform_body
        if body is not None:
            size = np.asarray(body.get("size", (0.6, 0.5, 0.3)), dtype=float)
            return float(0.5 * math.hypot(size[0], size[1]))
        return 0.35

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

        Any array-like of n real numbers is accepted (a correct float64 array is returned as
        it is, anything else is converted); a wrong length, a non-finite entry, complex
        values, booleans or text raise a :class:`RobotSpecError` naming the robot,
        ``method``, the argument ``arg`` and n. The public methods call this only when the
        inline test ``type(a) is np.ndarray and a.dtype is F64 and a.shape == (n,) and
        _all_finite(a)`` fails (that test costs ~0.2 us per vector on the control loop's path).
        """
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
        nq = self.nq
        if not (type(q) is np.ndarray and q.dtype is F64 and q.shape == (nq,)
                and _all_finite(q)):
            q = self._vector(q, nq, "platform_pose", "q")
        return q[:3]

    def integrate(self, q: np.ndarray, v: np.ndarray, dt: float) -> np.ndarray:
        """Configuration after ``dt`` [s] at constant mobility velocity ``v`` (q_dot = T v)."""
        nq, nv = self.nq, self.nv
        if not (type(q) is np.ndarray and q.dtype is F64 and q.shape == (nq,)
                and _all_finite(q)):
            q = self._vector(q, nq, "integrate", "q")
        if not (type(v) is np.ndarray and v.dtype is F64 and v.shape == (nv,)
                and _all_finite(v)):
            v = self._vector(v, nv, "integrate", "v")
        if not (type(dt) is float and math.isfinite(dt)):
            dt = self._scalar(dt, "integrate", "dt")
        out = np.empty(nq)
        pf = self.platform
        integrate_configuration(
            pf.code, q, v, dt, pf.wheelbase, pf.max_steer, self.nq_p, self.nv_p, out
        )
        return out

    def transform(self, q: np.ndarray) -> np.ndarray:
        """T(q), (nq, nv): ``q_dot = T(q) v`` (Remark 1). Returns an internal buffer."""
        nq = self.nq
        if not (type(q) is np.ndarray and q.dtype is F64 and q.shape == (nq,)
                and _all_finite(q)):
            q = self._vector(q, nq, "transform", "q")
        transform_platform(self._platform_code, q, self._wheelbase, self._T)
        return self._T

    def transform_dot(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """dT/dt along ``q_dot = T(q) v``, (nq, nv). Returns an internal buffer."""
        nq, nv = self.nq, self.nv
        if not (type(q) is np.ndarray and q.dtype is F64 and q.shape == (nq,)
                and _all_finite(q)):
            q = self._vector(q, nq, "transform_dot", "q")
        if not (type(v) is np.ndarray and v.dtype is F64 and v.shape == (nv,)
                and _all_finite(v)):
            v = self._vector(v, nv, "transform_dot", "v")
        transform_dot_platform(self._platform_code, q, v, self._wheelbase, self._Td)
        return self._Td

    # ------------------------------------------------------------------ kinematics (eq. 1)
    def kinematics(self, q: np.ndarray) -> KinematicState:
        """End-effector position, mobility Jacobian (eq. 1) and manipulability (eq. 15)."""
        if not (type(q) is np.ndarray and q.dtype is F64 and q.shape == (self.nq,)
                and _all_finite(q)):
            q = self._vector(q, self.nq, "kinematics", "q")
        Jq = pin.computeFrameJacobian(
            self.model, self.data, q, self.ee_frame_id, pin.LOCAL_WORLD_ALIGNED
        )
        # computeFrameJacobian places the frame: oMf = oMi * placement (one SE3 product);
        # ``translation`` is a view into Data, hence the copy
        h = self._oMf[self.ee_frame_id].translation.copy()
        J = np.empty((3, self.nv))
        w = _mobility_jacobian(self._platform_code, q, self._wheelbase, Jq, self._T, J)
        return KinematicState(h, J, w)

    def ee_position(self, q: np.ndarray) -> np.ndarray:
        """End-effector position h(q) in the world frame [m]."""
        if not (type(q) is np.ndarray and q.dtype is F64 and q.shape == (self.nq,)
                and _all_finite(q)):
            q = self._vector(q, self.nq, "ee_position", "q")
        pin.forwardKinematics(self.model, self.data, q)
        oMi = self.data.oMi[self._ee_joint]
        return oMi.rotation @ self._ee_local + oMi.translation

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """3 x nv Jacobian of h with respect to the mobility vector: ``J_q(q) T(q)`` (eq. 1)."""
        if not (type(q) is np.ndarray and q.dtype is F64 and q.shape == (self.nq,)
                and _all_finite(q)):
            q = self._vector(q, self.nq, "jacobian", "q")
        return self.kinematics(q).J

    def manipulability(self, q: np.ndarray) -> float:
        """Manipulability ``w = sqrt(det(J J^T))`` (eq. 15)."""
        if not (type(q) is np.ndarray and q.dtype is F64 and q.shape == (self.nq,)
                and _all_finite(q)):
            q = self._vector(q, self.nq, "manipulability", "q")
        return self.kinematics(q).w

    def manipulability_gradient(self, q: np.ndarray) -> np.ndarray:
        """Gradient of w (eq. 15) with respect to the configuration q, (nq,).

        ``dw/dq_k = w tr((J J^T)^-1 J dJ_k^T)`` with ``dJ_k = (dJ_q/dq_k) T + J_q dT/dq_k``;
        ``dJ_q/dq_k`` is Pinocchio's Jacobian time variation along the unit velocity e_k.
        """
        if not (type(q) is np.ndarray and q.dtype is F64 and q.shape == (self.nq,)
                and _all_finite(q)):
            q = self._vector(q, self.nq, "manipulability_gradient", "q")
        ks = self.kinematics(q)
        J = ks.J
        A = J @ J.T
        if ks.w < 1e-12:
            return np.zeros(self.nq)
        B = np.linalg.solve(A, J)  # A^-1 J
        Jq = pin.computeFrameJacobian(
            self.model, self.data, q, self.ee_frame_id, pin.LOCAL_WORLD_ALIGNED
        )[:3].copy()
        grad = np.zeros(self.nq)
        e = np.zeros(self.nq)
        T = self.transform(q).copy()
        for k in range(self.nq):
            e[k] = 1.0
            pin.computeJointJacobiansTimeVariation(self.model, self.data, q, e)
            dJq = pin.getFrameJacobianTimeVariation(
                self.model, self.data, self.ee_frame_id, pin.LOCAL_WORLD_ALIGNED
            )[:3]
            dJ = dJq @ T
            dT = self._transform_partial(q, k)
            if dT is not None:
                dJ = dJ + Jq @ dT
            grad[k] = ks.w * float(np.sum(B * dJ))
            e[k] = 0.0
        return grad

    def _transform_partial(self, q: np.ndarray, k: int) -> np.ndarray | None:
        """dT/dq_k, or None where it is zero."""
        if k not in (2, 3) or k >= self.nq_p:
            return None
        out = np.zeros((self.nq, self.nv))
        c, s = math.cos(q[2]), math.sin(q[2])
        kind = self.platform.kind
        if k == 2:
            if kind == "omni":
                out[0, 0], out[0, 1], out[1, 0], out[1, 1] = -s, -c, c, -s
            else:
                out[0, 0], out[1, 0] = -s, c
        else:
            out[2, 0] = 1.0 / (self.platform.wheelbase * math.cos(q[3]) ** 2)
        return out

    # ------------------------------------------------------------------ dynamics (eq. 3)
    def rigid_body_dynamics(self, q: np.ndarray, v: np.ndarray) -> RigidBodyDynamics:
        """Mbar, Cbar(q, v), Gbar in mobility coordinates (README reading note §4).

        ``Mbar = T^T M_q T``, ``Cbar = T^T (M_q T_dot + C_q(q, T v) T)``, ``Gbar = T^T G_q``.
        """
        q = self._vector(q, self.nq, "rigid_body_dynamics", "q")
        v = self._vector(v, self.nv, "rigid_body_dynamics", "v")
        T = self.transform(q)
        Td = self.transform_dot(q, v)
        Mq = self.joint_mass_matrix(q)
        Cq = pin.computeCoriolisMatrix(self.model, self.data, q, T @ v)
        g = pin.computeGeneralizedGravity(self.model, self.data, q)
        MT = Mq @ T
        return RigidBodyDynamics(T.T @ MT, T.T @ (Mq @ Td + Cq @ T), g @ T)

    def joint_mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """The full, symmetric joint-space mass matrix M_q(q) (Pinocchio's ``crba``), (nq, nq)."""
        if not (type(q) is np.ndarray and q.dtype is F64 and q.shape == (self.nq,)
                and _all_finite(q)):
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
        rb = self.rigid_body_dynamics(q, v)
        s = self.servo
        Hinv = (1.0 / s.H)[:, None]
        return Dynamics(
            Hinv * (rb.M + np.diag(s.D)), Hinv * (rb.C + np.diag(s.P)), rb.G / s.H
        )

    def regressor(
        self, q: np.ndarray, v: np.ndarray, v_c: np.ndarray, sigma: np.ndarray,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """Phi(q, v, v_c, sigma), (nv, n_params): ``Phi chi = M sigma + C(q, v) v_c + G`` (eq. 20).

        From two calls of Pinocchio's joint torque regressor (Property 4, README reading note
        §4): with ``a = T sigma + T_dot v_c``, ``b = T v``, ``c = T v_c`` and the polarisation
        identity ``C_q(b) c = [C_q(b+c)(b+c) - C_q(b-c)(b-c)] / 4``,
        ``M_q a + C_q(b) c + g = Y(q, (b+c)/2, a) - Y_0g(q, (b-c)/2, 0)`` where ``Y_0g`` is the
        regressor without gravity. Columns: inertial parameters of every body (10 each), then
        D, then P, all divided row-wise by H.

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
        return self._regressor_into(q, v, v_c, sigma, out)

    def _regressor_into(
        self, q: np.ndarray, v: np.ndarray, v_c: np.ndarray, sigma: np.ndarray, out: np.ndarray
    ) -> np.ndarray:
        """:meth:`regressor` into ``out`` without argument checks (the control loop's path)."""
        pf = self.platform
        T, Td, U = self._T, self._Td, self._U
        regressor_inputs(pf.code, q, v, v_c, sigma, pf.wheelbase, T, Td, U)
        Y1, Y2 = self._torque_regressors(q)
        regressor_reduce(
            T, Y1, Y2, self._param_cols, self.nq_p, self.nv_p, v_c, sigma, self.servo.H, out
        )
        return out

    def _torque_regressors(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pinocchio's ``Y(q, U[0], U[1])`` and ``Y_0g(q, U[2], 0)`` for the inputs that
        :func:`regressor_inputs` left in the buffer U.
        """
        U = self._U
        return (
            pin.computeJointTorqueRegressor(self.model, self.data, q, U[0], U[1]),
            pin.computeJointTorqueRegressor(
                self._model_nog, self._data_nog, q, U[2], self._zeros_q
            ),
        )

    def parameters(self) -> np.ndarray:
        """The parameter vector chi of eq. 20: inertial parameters of the bodies, D, P."""
        inertial = [self.model.inertias[j].toDynamicParameters() for j in self._param_joints]
        return np.concatenate(inertial + [self.servo.D, self.servo.P])

    def parameter_names(self) -> list[str]:
        """A name for every entry of :meth:`parameters`."""
        names = []
        comps = ("m", "mcx", "mcy", "mcz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")
        for j in self._param_joints:
            names += [f"{self.model.names[j]}.{c}" for c in comps]
        names += [f"D{i}" for i in range(self.nv)] + [f"P{i}" for i in range(self.nv)]
        return names

    def perturbed_parameters(
        self, relative_error: float, rng: np.random.Generator
    ) -> np.ndarray:
        """Chi with every entry off by ``relative_error`` (random sign): the paper's 30%."""
        if not (math.isfinite(relative_error) and 0.0 <= relative_error < 1.0):
            raise RobotSpecError(f"relative_error must be in [0, 1), got {relative_error!r}")
        chi = self.parameters()
        signs = rng.choice((-1.0, 1.0), size=chi.shape)
        return chi * (1.0 + relative_error * signs)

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
            self._visual = self._build_visual()
        return self._visual

    def _build_visual(self) -> pin.GeometryModel:
        from mobman.robots.visual import build_visual_model

        return build_visual_model(self)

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


# ---------------------------------------------------------------------------- kernels
@jit
def _mobility_jacobian(code, q, L, Jq, T, J) -> float:
    """``J = J_q[:3] T(q)`` (eq. 1) into J; returns ``w = sqrt(det(J J^T))`` (eq. 15).

    T is the robot's (nq, nv) buffer, identity on the arm block; its platform block is set here.
    """
    transform_platform(code, q, L, T)
    nq, nv = T.shape
    for r in range(3):
        for a in range(nv):
            acc = 0.0
            for i in range(nq):
                acc += Jq[r, i] * T[i, a]
            J[r, a] = acc
    A = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            acc = 0.0
            for a in range(nv):
                acc += J[r, a] * J[c, a]
            A[r, c] = acc
    det = (A[0, 0] * (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1])
           - A[0, 1] * (A[1, 0] * A[2, 2] - A[1, 2] * A[2, 0])
           + A[0, 2] * (A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]))
    return math.sqrt(det) if det > 0.0 else 0.0


@jit
def regressor_inputs(code, q, v, v_c, sigma, L, T, Td, U) -> None:
    """The inputs of :meth:`MobileManipulator.regressor`'s two Pinocchio calls into U:
    ``(b + c) / 2``, ``a``, ``(b - c) / 2`` with ``b = T v``, ``c = T v_c``,
    ``a = T sigma + T_dot v_c``; T and T_dot (the robot's buffers) are set on the way.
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
    """
    nq, nv = T.shape
    ni = cols.shape[0]
    for p in range(ni):
        col = cols[p]
        for a in range(nv_p):
            acc = 0.0
            for i in range(nq_p):
                acc += T[i, a] * (Y1[i, col] - Y2[i, col])
            Phi[a, p] = acc
        for i in range(nq_p, nq):
            Phi[i - nq_p + nv_p, p] = Y1[i, col] - Y2[i, col]
    for a in range(nv):
        h = H[a]
        for p in range(ni):
            Phi[a, p] /= h
        for p in range(ni, Phi.shape[1]):
            Phi[a, p] = 0.0
        Phi[a, ni + a] = sigma[a] / h
        Phi[a, ni + nv + a] = v_c[a] / h


def _crba_returns_full_matrix(model: pin.Model, data: pin.Data) -> bool:
    """Whether ``pin.crba`` fills both triangles (Pinocchio's Python binding does in 3.x/4.x)."""
    rng = np.random.default_rng(0)
    for _ in range(3):
        q = rng.uniform(-1.0, 1.0, model.nq)
        Mq = pin.crba(model, data, q)
        if not np.array_equal(Mq, Mq.T):
            return False
    return True


def _det3(A: np.ndarray) -> float:
    return float(
        A[0, 0] * (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1])
        - A[0, 1] * (A[1, 0] * A[2, 2] - A[1, 2] * A[2, 0])
        + A[0, 2] * (A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0])
    )
