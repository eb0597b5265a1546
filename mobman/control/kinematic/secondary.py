"""Secondary objectives of the kinematic layer: the null-space vector Lambda (eq. 18).

``Lambda = [platform avoidance (eq. 16-17), k_v (theta_d - theta) per arm joint]``: the arm is
pulled toward joint values of good manipulability (paper §6.2.1), or, with
``objective="gradient"``, up the gradient of the manipulability measure w (eq. 15) from the
robot model. The platform entries come from :mod:`mobman.control.avoidance` (zero without
obstacles).

Car-like platforms: the steering rate does not move the end-effector (its column of J is zero),
so eq. 13 alone never steers. Their steering entry of Lambda therefore also steers the platform
toward the direction of the end-effector's desired planar velocity:
``k_steer (phi* - phi)`` with ``phi* = atan(L k_heading e / (+-max(s, 0.1)))``, gamma and s the
direction and speed of ``h_d_dot``, e the heading error to gamma (forward, +) or to gamma + pi
(backward, -), whichever is smaller (phi* = 0 when s < 0.02 m/s), clipped to 90% of the
steering limit. It acts in the null space like every secondary objective.

A car-like platform cannot move sideways, so nothing else brings it back when it drifts
sideways off the place where its arm would be at ``theta_d`` (the arm stretches instead,
until the measurement noise of a long run has walked it to its limits). Given the measured
end-effector position, the direction gamma is that of ``h_d_dot + k_lateral e_l n``, with n
the platform's left and e_l how far the end-effector is left of where ``theta_d`` puts it in
the platform's frame, the correction capped at ``tan(30 deg) s``: the lateral offset decays
with time constant ``1 / k_lateral`` at any speed.
"""

from __future__ import annotations

import math

import numpy as np

from mobman.checks import F64
from mobman.errors import ScenarioError
from mobman.jit import compiled_entry, jit
from mobman.robots.model import MobileManipulator

OBJECTIVES = ("joints", "gradient")
_TAN_30 = math.tan(math.radians(30.0))


class SecondaryObjectives:
    """Builds Lambda (eq. 18) for one robot.

    Args:
        robot: the robot model.
        theta_d: desired arm joint positions [rad or m], (n_arm,).
        k_v: joint-pull gains [1/s], scalar or (n_arm,).
        objective: ``"joints"`` (eq. 18) or ``"gradient"`` (k_w * dw/dtheta).
        k_w: gain of the manipulability gradient (>= 0).
        k_steer: car-like steering pull [1/s] (>= 0); k_heading: heading gain [1/s] (>= 0).
        k_lateral: car-like lateral correction [1/s] (>= 0; module doc).

    """

    def __init__(
        self, robot: MobileManipulator, theta_d: np.ndarray, k_v: float | np.ndarray = 1.0,
        objective: str = "joints", k_w: float = 1.0, k_steer: float = 2.0,
        k_heading: float = 1.0, k_lateral: float = 0.5,
    ) -> None:
        if objective not in OBJECTIVES:
            raise ScenarioError(
                "objective", f"unknown objective {objective!r}; valid: {OBJECTIVES}"
            )
        theta_d = np.asarray(theta_d, dtype=float)
        if theta_d.shape != (robot.n_arm,) or not np.all(np.isfinite(theta_d)):
            raise ScenarioError(
                "theta_d", f"needs {robot.n_arm} finite joint values for {robot.name}"
            )
        try:
            k = np.broadcast_to(np.asarray(k_v, dtype=float), (robot.n_arm,)).copy()
        except (TypeError, ValueError):
            raise ScenarioError("k_v", f"needs one number or {robot.n_arm} (one per arm joint "
                                f"of {robot.name}), got {k_v!r}") from None
        if np.any(~np.isfinite(k)) or np.any(k < 0):
            raise ScenarioError("k_v", f"must be >= 0, got {k_v!r}")
        self.robot = robot
        self.theta_d = theta_d
        self.k_v = k
        self.objective = objective
        for name, val in (("k_w", k_w), ("k_steer", k_steer), ("k_heading", k_heading),
                          ("k_lateral", k_lateral)):
            if not (isinstance(val, (int, float)) and np.isfinite(val) and val >= 0):
                raise ScenarioError(
                    name, f"must be a finite number >= 0, got {val!r}"
                )
        self.k_w = float(k_w)
        self.k_steer = float(k_steer)
        self.k_heading = float(k_heading)
        self.k_lateral = float(k_lateral)
        self._Lambda = np.zeros(robot.nv)
        # k_v, theta_d last found kernel-ready, and the joint pull's entry point for them
        self._pull_checked: tuple = (None, None, None)
        self._q_shape = (robot.nq,)
        self._carlike = robot.platform.kind == "carlike"
        self._lateral0 = 0.0  # the end-effector's lateral offset at theta_d [m]
        if robot.platform.kind == "carlike":
            q0 = robot.neutral()
            q0[: robot.nq_p] = 0.0  # at the origin, heading along x, wheels straight
            q0[robot.nq_p :] = theta_d
            self._lateral0 = float(robot.ee_position(q0)[1])

    def compute(
        self, q: np.ndarray, platform: np.ndarray | None = None,
        ee_velocity: np.ndarray | None = None, task_scale: float = 1.0,
        ee_position: np.ndarray | None = None,
    ) -> np.ndarray:
        """Lambda (eq. 18) at configuration q.

        Args:
            q: configuration.
            platform: the avoidance entries (eq. 16-17) of the platform, or None.
            ee_velocity: desired end-effector velocity (x, y[, z]) [m/s], used by car-like
                platforms' steering.
            task_scale: factor in [0, 1] on the entries that serve the task only (the arm's
                pull, the car-like steering pull), not on the avoidance: the safety governor's
                sigma (:mod:`mobman.control.governor`).
            ee_position: the measured end-effector position [m], for the car-like lateral
                correction (None: none).
        """
        L = self._Lambda
        k_v, theta_d = self.k_v, self.theta_d
        checked = self._pull_checked
        if (platform is None and k_v is checked[0] and theta_d is checked[1]
                and self.objective == "joints" and type(q) is np.ndarray and q.dtype is F64
                and q.shape == self._q_shape and not (self._carlike and self.k_steer > 0)):
            # the gains' arrays as found kernel-ready before: the joint pull in one kernel
            # (through its entry point for their types and a C-contiguous q)
            entry = checked[2]
            if entry is None or not q.flags.c_contiguous:
                entry = platform_and_joint_pull
            entry(k_v, theta_d, q, float(task_scale), _NO_PLATFORM, L)
            return L
        r = self.robot
        nd = np.ndarray
        if (self.objective == "joints" and type(q) is nd and q.dtype is F64
                and q.shape == (r.nq,) and (platform is None or (
                    type(platform) is nd and platform.dtype is F64
                    and platform.shape == (r.nv_p,)))
                and not (r.platform.kind == "carlike" and self.k_steer > 0)):
            k_v, theta_d = self.k_v, self.theta_d
            if (type(k_v) is nd and k_v.dtype is F64 and type(theta_d) is nd
                    and theta_d.dtype is F64 and k_v.shape == theta_d.shape == (r.n_arm,)):
                self._remember_pull(k_v, theta_d)
                # the platform entries and the joint pull in one kernel
                platform_and_joint_pull(k_v, theta_d, q, float(task_scale),
                                        _NO_PLATFORM if platform is None else platform, L)
                return L
        if platform is None:
            L[: r.nv_p] = 0.0
        else:
            L[: r.nv_p] = platform
        if r.platform.kind == "carlike" and self.k_steer > 0:
            pull = self.k_steer * (self._steer_target(q, ee_velocity, ee_position) - q[3])
            L[1] += pull if task_scale == 1.0 else task_scale * pull
        if self.objective == "joints":
            k_v, theta_d = self.k_v, self.theta_d
            if (type(k_v) is np.ndarray and k_v.dtype is F64 and type(theta_d) is np.ndarray
                    and theta_d.dtype is F64 and k_v.shape == theta_d.shape == (r.n_arm,)
                    and type(q) is np.ndarray and q.dtype is F64 and q.shape == (r.nq,)):
                joint_pull_into(k_v, theta_d, q, r.nq_p, r.nv_p, float(task_scale), L)
                return L
            L[r.nv_p :] = k_v * (theta_d - q[r.nq_p :])
        else:
            L[r.nv_p :] = self.k_w * r.manipulability_gradient(q)[r.nq_p :]
        if task_scale != 1.0:
            L[r.nv_p :] *= task_scale
        return L

    def _joint_pull_only(self, q: np.ndarray) -> bool:
        """Whether Lambda at q is the platform entries and eq. 18's joint pull only (no
        steering pull, no gradient), with gains and q as the kernel takes them: the team
        step then fuses the pull into eq. 13's kernel
        (:meth:`mobman.control.kinematic.pinv.PseudoInverseController._compute_with_pull`).
        """
        if not (type(q) is np.ndarray and q.dtype is F64 and q.shape == self._q_shape):
            return False
        return self._pull_ready()

    def _pull_ready(self) -> bool:
        """:meth:`_joint_pull_only` for a q the caller checked (a float64 (nq,) array)."""
        k_v, theta_d = self.k_v, self.theta_d
        checked = self._pull_checked
        if k_v is checked[0] and theta_d is checked[1]:
            return self.objective == "joints" and not (self._carlike and self.k_steer > 0)
        if not (type(k_v) is np.ndarray and k_v.dtype is F64 and type(theta_d) is np.ndarray
                and theta_d.dtype is F64 and k_v.shape == theta_d.shape == (self.robot.n_arm,)):
            return False
        self._remember_pull(k_v, theta_d)  # the gains' arrays as the kernel takes them
        return self._pull_ready()

    def _remember_pull(self, k_v: np.ndarray, theta_d: np.ndarray) -> None:
        """Remember ``k_v`` and ``theta_d`` as found kernel-ready (float64 (n_arm,) arrays),
        with the joint pull's compiled entry point for their types when both are
        C-contiguous (None: the kernel's type dispatch).
        """
        entry = None
        if k_v.flags.c_contiguous and theta_d.flags.c_contiguous:
            entry = compiled_entry(platform_and_joint_pull, k_v, theta_d,
                                   np.zeros(self._q_shape), 1.0, _NO_PLATFORM, self._Lambda)
        self._pull_checked = (k_v, theta_d, entry)

    def _steer_target(self, q: np.ndarray, ee_velocity: np.ndarray | None,
                      ee_position: np.ndarray | None = None) -> float:
        """Steering angle phi* that turns the platform toward the desired motion [rad]."""
        if ee_velocity is None:
            return 0.0
        vx, vy = float(ee_velocity[0]), float(ee_velocity[1])
        speed = math.hypot(vx, vy)
        if speed < 0.02:
            return 0.0
        if ee_position is not None and self.k_lateral > 0:
            c, s = math.cos(q[2]), math.sin(q[2])
            lateral = -s * (ee_position[0] - q[0]) + c * (ee_position[1] - q[1])
            cap = _TAN_30 * speed
            corr = min(max(self.k_lateral * (lateral - self._lateral0), -cap), cap)
            vx -= s * corr
            vy += c * corr
        # align forward or backward, whichever is closer (u < 0 reverses the steering's effect)
        err = math.atan2(vy, vx) - q[2]
        err = math.atan2(math.sin(err), math.cos(err))
        direction = 1.0
        if abs(err) > 0.5 * math.pi:
            err = err - math.copysign(math.pi, err)
            direction = -1.0
        pf = self.robot.platform
        phi = math.atan(pf.wheelbase * self.k_heading * err / (direction * max(speed, 0.1)))
        lim = 0.9 * pf.max_steer
        return min(max(phi, -lim), lim)


@jit
def joint_pull_into(k_v, theta_d, q, nq_p, nv_p, task_scale, L) -> None:
    """Lambda's arm entries (eq. 18), ``k_v (theta_d - theta)`` times ``task_scale``, into L."""
    for a in range(k_v.shape[0]):
        x = k_v[a] * (theta_d[a] - q[nq_p + a])
        if task_scale != 1.0:
            x *= task_scale
        L[nv_p + a] = x


#: the platform entries of Lambda when none are given (zero)
_NO_PLATFORM = np.zeros(0)


@jit
def platform_and_joint_pull(k_v, theta_d, q, task_scale, platform, L) -> None:
    """Lambda (eq. 18) into L: the platform entries ``platform`` (zero when it is empty), then
    the arm's joint pull :func:`joint_pull_into`; the platform's coordinates and inputs are
    those q and L hold before the arm's.
    """
    nv_p = L.shape[0] - k_v.shape[0]
    for a in range(nv_p):
        L[a] = platform[a] if platform.shape[0] else 0.0
    joint_pull_into(k_v, theta_d, q, q.shape[0] - k_v.shape[0], nv_p, task_scale, L)
