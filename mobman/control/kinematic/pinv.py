"""The paper's kinematic controller, eq. 13 (weighted, damped pseudo-inverse).

``v_c = J# (h_d_dot + L_K tanh(L_K^-1 K h~)) + (I - J# J) L_D tanh(L_D^-1 D Lambda)``
with ``J# = W^-1 J^T (J W^-1 J^T + lambda^2 I)^-1`` (eq. 12). ``lambda^2`` is zero away from
singular configurations and grows as the manipulability w (eq. 15) falls below
``w_threshold``: ``lambda^2 = damping (1 - (w / w_threshold)^2)`` (reading note §3,
guarded inverse; :func:`mobman.control.kinematic.base.damping_lambda2`).

Every position-limited joint stays inside its limits by construction: a command that would take
one past a velocity bound derived from its limit is re-solved with that joint fixed at the bound
(saturation in the null space, :mod:`mobman.control.kinematic.joint_limits`); a command within
every bound is eq. 13's, bitwise.
"""

from __future__ import annotations

import numpy as np

from mobman.checks import F64, kernel_vector, real_positive
from mobman.control.kinematic.base import (
    KinematicController,
    KinematicGains,
    KinematicTask,
    PlatformConstraint,
    damping_lambda2,
    kernel_task,
    primary_entry_impl,
    secondary_velocity_impl,
)
from mobman.control.kinematic.joint_limits import (
    DEFAULT_TIME_S,
    limited_coordinates,
    within_position_limits,
)
from mobman.control.kinematic.secondary import platform_and_joint_pull
from mobman.errors import SolverError
from mobman.jit import compiled_entry, jit
from mobman.robots.model import KinematicState, MobileManipulator

_SHAPE3 = (3,)
_empty = np.empty


def inv3_sym(A: np.ndarray) -> np.ndarray:
    """Closed-form inverse of a symmetric positive definite 3x3 matrix."""
    adj = np.empty((3, 3))
    det = adjugate3_sym(np.ascontiguousarray(A, dtype=np.float64), adj)
    return adj / det


@jit
def adjugate3_sym(A: np.ndarray, adj: np.ndarray) -> float:
    """Adjugate of the symmetric 3x3 matrix A (its upper triangle read) into adj; returns
    det(A), so that ``A^-1 = adj / det``.
    """
    c00, c01, c02, c11, c12, c22, det = _adjugate_sym3(A[0, 0], A[0, 1], A[0, 2], A[1, 1],
                                                       A[1, 2], A[2, 2])
    adj[0, 0] = c00
    adj[0, 1] = adj[1, 0] = c01
    adj[0, 2] = adj[2, 0] = c02
    adj[1, 1] = c11
    adj[1, 2] = adj[2, 1] = c12
    adj[2, 2] = c22
    return det


@jit
def _adjugate_sym3(a, b, c, d, e, f):
    """The adjugate's upper triangle ``(c00, c01, c02, c11, c12, c22)`` and the determinant of
    the symmetric 3x3 ``[[a, b, c], [b, d, e], [c, e, f]]``, in scalars.
    """
    c00 = d * f - e * e
    c01 = c * e - b * f
    c02 = b * e - c * d
    return c00, c01, c02, a * f - c * c, b * c - a * e, a * d - b * b, a * c00 + b * c01 + c * c02


#: the fused kernel's compiled entry points for the team step's argument types, by the
#: writability of the gains and of the platform entries
_PULL_ENTRIES: dict = {}

class PseudoInverseController(KinematicController):
    """Eq. 13 with a weighted, damped pseudo-inverse; the null-space term carries Lambda.

    ``joint_limit_time_s``: the time constant tau [s] of the joints' velocity bounds
    ``(lower - q) / tau <= v <= (upper - q) / tau`` kept by saturation in the null space
    (:mod:`mobman.control.kinematic.joint_limits`; :meth:`compute` uses at least its ``dt``,
    the team step's fused path tau as given, 50 times the default control period);
    ``keep_joint_limits=False``: the plain eq. 13, which does not look at the limits.
    """

    name = "pinv"
    uses_constraints = False  # its avoidance acts through Lambda (eq. 18)

    def __init__(self, robot: MobileManipulator, gains: KinematicGains,
                 joint_limit_time_s: float = DEFAULT_TIME_S,
                 keep_joint_limits: bool = True) -> None:
        super().__init__(robot, gains)
        self.joint_limit_time_s = real_positive("joint_limit_time_s", joint_limit_time_s)
        self._lim, self._lim_b = limited_coordinates(robot)
        # the fused kernel's entry point and the gain arrays it was made for (None: not yet)
        self._pull_entry: tuple | None = None
        if not keep_joint_limits:  # no coordinate to keep
            self._lim, self._lim_b = self._lim[:, :0].copy(), self._lim_b[:, :0].copy()

    def _gains_changed(self) -> None:
        g = self.gains
        self._Winv = 1.0 / g.W
        # the kernels' gains in one array: K and L_K (first 3 entries), D, L_D, W^-1, then
        # w_threshold and damping
        nv = len(self._Winv)
        G = self._G = np.zeros((6, max(nv, 3)))
        G[0, :3], G[1, :3], G[2, :nv], G[3, :nv], G[4, :nv] = g.K, g.L_K, g.D, g.L_D, self._Winv
        G[5, :2] = g.w_threshold, g.damping
        # the shapes compute checks: J, the input vectors, q (None: gains for other inputs
        # than the robot's, no joint limits)
        robot = self.robot
        self._shapes = ((3, nv), (nv,), (robot.nq,) if nv == robot.nv else None)

    @property
    def packed_gains(self) -> np.ndarray:
        """The gains as eq. 13's kernels take them, (6, max(nv, 3)): K and L_K in the first 3
        entries of rows 0 and 1, D, L_D and W^-1 in rows 2-4, w_threshold and damping in row 5
        (rebuilt when :attr:`gains` is assigned).
        """
        return self._G

    def pseudo_inverse(self, ks: KinematicState) -> np.ndarray:
        """``J# = W^-1 J^T (J W^-1 J^T + lambda^2 I)^-1``, (nv, 3)."""
        g = self.gains
        JW = ks.J * self._Winv  # J W^-1
        A = JW @ ks.J.T
        lam2 = damping_lambda2(ks.w, g.w_threshold, g.damping)  # 0 away from singularities
        A[0, 0] += lam2
        A[1, 1] += lam2
        A[2, 2] += lam2
        return JW.T @ inv3_sym(A)

    def compute(
        self, ks: KinematicState, q: np.ndarray, v: np.ndarray, task: KinematicTask,
        dt: float, constraints: tuple[PlatformConstraint, ...] = (),
    ) -> np.ndarray:
        """Eq. 13.

        ``J# (p - J s) = W^-1 J^T y`` with ``(J W^-1 J^T + lambda^2 I) y = p - J s``, the 3x3
        symmetric system solved in closed form (no inverse, no ``np.linalg`` call).
        """
        J, h, h_d, h_d_dot, Lam = ks.J, ks.h, task.h_d, task.h_d_dot, task.Lambda
        nd = np.ndarray
        shape_J, shape_v, shape_q = self._shapes
        # kernel_task's checks, written out (the call's own cost is a sizeable share here)
        if not (type(J) is nd and J.dtype is F64 and J.shape == shape_J
                and type(h) is nd and h.dtype is F64 and h.shape == _SHAPE3
                and type(h_d) is nd and h_d.dtype is F64 and h_d.shape == _SHAPE3
                and type(h_d_dot) is nd and h_d_dot.dtype is F64 and h_d_dot.shape == _SHAPE3
                and type(Lam) is nd and Lam.dtype is F64 and Lam.shape == shape_v):
            J, h, h_d, h_d_dot, Lam = kernel_task(ks, task, shape_v[0], "eq. 13")
        v_c = _empty(shape_v)
        if shape_q is not None:  # the limits of the robot's joints (gains for its inputs)
            if not (type(q) is nd and q.dtype is F64 and q.shape == shape_q):
                q = kernel_vector(q, shape_q[0], "eq. 13: q", SolverError)
            tau = self.joint_limit_time_s
            _eq13_within_limits(J, h, ks.w, h_d, h_d_dot, Lam, self._G, q, self._lim,
                                self._lim_b, tau if tau >= dt else dt, v_c)
        else:
            _eq13_packed(J, h, ks.w, h_d, h_d_dot, Lam, self._G, v_c)
        return v_c

    def _compute_with_pull(self, ks: KinematicState, q: np.ndarray, k_v: np.ndarray,
                           theta_d: np.ndarray, platform: np.ndarray,
                           task_scale: float, Lam: np.ndarray, h_d: np.ndarray,
                           h_d_dot: np.ndarray, dt: float) -> np.ndarray:
        """Eq. 18's joint pull (:func:`mobman.control.kinematic.secondary.joint_pull_into`,
        into ``Lam``, its platform entries from ``platform``) and eq. 13 in one kernel: what
        :meth:`SecondaryObjectives.compute` and :meth:`compute` give, without their checks
        (the team step's path: ``ks`` from its kinematics pass, the task from eq. 7).
        """
        v_c = np.empty(len(self._Winv))
        tau = self.joint_limit_time_s
        _pull_and_eq13(k_v, theta_d, q, task_scale, platform, Lam, ks.J, ks.h, ks.w,
                       h_d, h_d_dot, self._G, self._lim, self._lim_b, tau if tau >= dt else dt,
                       v_c)
        return v_c

    def _compute_with_pull_rows(self, ks: KinematicState, q: np.ndarray, k_v: np.ndarray,
                                theta_d: np.ndarray, platform: np.ndarray,
                                task_scale: float, Lam: np.ndarray, h_d: np.ndarray,
                                h_d_dot: np.ndarray, dt: float) -> np.ndarray:
        """:meth:`_compute_with_pull` through the kernel's compiled entry point (no type
        dispatch), for arguments of the types a team step guarantees: ``q``, ``h_d``,
        ``h_d_dot``, ``platform`` and ``ks``'s J and h C-contiguous float64 arrays (rows of
        the team's blocks), ``ks.w`` and ``task_scale`` floats, ``k_v`` and ``theta_d`` the
        C-contiguous float64 gains the joint pull found kernel-ready, ``Lam`` the secondary
        objectives' own buffer.
        """
        G = self._G
        entry = self._pull_entry
        if entry is None or entry[0] is not k_v or entry[1] is not theta_d or entry[2] is not G:
            # the arguments' types are fixed but for the writability of the arrays the caller
            # owns: one entry point per process for each (typing 16 arguments takes ~0.1 ms)
            key = (k_v.flags.writeable, theta_d.flags.writeable, platform.flags.writeable)
            found = _PULL_ENTRIES.get(key)
            if found is None:
                found = _PULL_ENTRIES[key] = compiled_entry(
                    _pull_and_eq13, k_v, theta_d, q, 1.0, platform, Lam, ks.J, ks.h, 1.0, h_d,
                    h_d_dot, G, self._lim, self._lim_b, 1.0, _empty(self._shapes[1]))
            entry = self._pull_entry = (k_v, theta_d, G, found)
        v_c = _empty(self._shapes[1])
        tau = self.joint_limit_time_s
        entry[3](k_v, theta_d, q, task_scale, platform, Lam, ks.J, ks.h, ks.w, h_d, h_d_dot,
                 G, self._lim, self._lim_b, float(tau if tau >= dt else dt), v_c)
        return v_c


@jit
def _pull_and_eq13(k_v, theta_d, q, task_scale, platform, Lam, J, h, w, h_d, h_d_dot, G,
                   lim, lim_b, tau, v_c) -> None:
    """Lambda (eq. 18: the platform entries ``platform``, zero when it is empty, then the
    arm's joint pull) into Lam, then :func:`_eq13_packed` into v_c, kept within the joints'
    position limits (``lim``, ``lim_b``, ``tau``:
    :func:`mobman.control.kinematic.joint_limits.within_position_limits`).
    """
    platform_and_joint_pull(k_v, theta_d, q, task_scale, platform, Lam)
    _eq13_packed(J, h, w, h_d, h_d_dot, Lam, G, v_c)
    within_position_limits(J, h, w, h_d, h_d_dot, Lam, G, q, lim, lim_b, tau, v_c)


@jit
def _eq13_within_limits(J, h, w, h_d, h_d_dot, Lam, G, q, lim, lim_b, tau, v_c) -> None:
    """:func:`_eq13_packed` into v_c, kept within the joints' position limits
    (:func:`mobman.control.kinematic.joint_limits.within_position_limits`).
    """
    _eq13_packed(J, h, w, h_d, h_d_dot, Lam, G, v_c)
    within_position_limits(J, h, w, h_d, h_d_dot, Lam, G, q, lim, lim_b, tau, v_c)


@jit
def _eq13_packed(J, h, w, h_d, h_d_dot, Lam, G, v_c) -> None:
    """:func:`_eq13` with its gains packed in the rows of G: K and L_K (first 3 entries), D,
    L_D, W^-1 (nv entries), then w_threshold and damping.
    """
    nv = J.shape[1]
    _eq13(J, h, w, h_d, h_d_dot, Lam, G[0, :3], G[1, :3], G[2, :nv], G[3, :nv], G[4, :nv],
          G[5, 0], G[5, 1], v_c)


@jit
def _eq13(J, h, w, h_d, h_d_dot, Lam, K, L_K, D, L_D, Winv, w_threshold, damping,
          v_c) -> None:
    """Eq. 13 into v_c: ``v_c = s + W^-1 J^T y``, ``(J W^-1 J^T + lambda^2 I) y = p - J s``,
    ``p = h_d_dot + L_K tanh(L_K^-1 K h~)``, ``s = L_D tanh(L_D^-1 D Lambda)``.
    """
    nv = J.shape[1]
    secondary_velocity_impl(Lam, D, L_D, v_c)  # the secondary term s, in v_c
    # r = p - J s and the upper triangle of A = J W^-1 J^T in scalars (no temporary arrays)
    r0 = primary_entry_impl(h, h_d, h_d_dot, K, L_K, 0) - _dot_row(J, 0, v_c)
    r1 = primary_entry_impl(h, h_d, h_d_dot, K, L_K, 1) - _dot_row(J, 1, v_c)
    r2 = primary_entry_impl(h, h_d, h_d_dot, K, L_K, 2) - _dot_row(J, 2, v_c)
    a00 = a01 = a02 = a11 = a12 = a22 = 0.0
    for a in range(nv):
        j0, j1, j2, wa = J[0, a], J[1, a], J[2, a], Winv[a]
        a00 += j0 * wa * j0
        a01 += j0 * wa * j1
        a02 += j0 * wa * j2
        a11 += j1 * wa * j1
        a12 += j1 * wa * j2
        a22 += j2 * wa * j2
    lam2 = damping_lambda2(w, w_threshold, damping)  # 0 away from singularities
    y0, y1, y2 = _solve_sym3(a00 + lam2, a01, a02, a11 + lam2, a12, a22 + lam2, r0, r1, r2)
    for k in range(nv):  # (I - J# J) s + J# p = s + J# (p - J s)
        v_c[k] += Winv[k] * (J[0, k] * y0 + J[1, k] * y1 + J[2, k] * y2)


@jit
def _dot_row(J, i, x) -> float:
    """``J[i] . x``, summed in order."""
    acc = 0.0
    for a in range(x.shape[0]):
        acc += J[i, a] * x[a]
    return acc


@jit
def _solve_sym3(a, b, c, d, e, f, r0, r1, r2):
    """``y = A^-1 r`` for the symmetric 3x3 ``A = [[a, b, c], [b, d, e], [c, e, f]]`` by its
    adjugate (:func:`_adjugate_sym3`), in scalars.
    """
    c00, c01, c02, c11, c12, c22, det = _adjugate_sym3(a, b, c, d, e, f)
    return ((c00 * r0 + c01 * r1 + c02 * r2) / det, (c01 * r0 + c11 * r1 + c12 * r2) / det,
            (c02 * r0 + c12 * r1 + c22 * r2) / det)
