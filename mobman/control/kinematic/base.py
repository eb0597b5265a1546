"""The kinematic-control interface (paper §6.2): one controller per robot, swappable.

A kinematic controller maps the end-effector task (desired position and velocity from the
formation layer, eq. 7) and the secondary-objective vector Lambda (eq. 18) to the mobility
velocity command ``v_c`` of one robot. Implementations: :mod:`mobman.control.kinematic.pinv`
(eq. 13) and :mod:`mobman.control.kinematic.qp`.

Shared by both: the two saturated vectors of eq. 13 (:func:`primary_velocity`,
:func:`secondary_velocity`, compiled as ``*_impl``), the damping lambda^2 of eq. 12's guarded
inverse (:func:`damping_lambda2`) and the guard of the arrays a control step hands to the
kernels (:func:`kernel_task`).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from mobman._annotations import resolved_fields
from mobman.checks import F64, kernel_vector, positive_array
from mobman.errors import ScenarioError, SolverError
from mobman.jit import jit
from mobman.robots.model import KinematicState, MobileManipulator


@resolved_fields
class KinematicTask(NamedTuple):
    """What the kinematic layer must achieve during one control step.

    Attributes:
        h_d: desired end-effector position [m], (3,).
        h_d_dot: desired end-effector velocity [m/s], (3,) (the formation layer's x_d_dot).
        Lambda: secondary-objective velocity vector of eq. 18, (nv,), already in mobility units.

    """

    h_d: np.ndarray
    h_d_dot: np.ndarray
    Lambda: np.ndarray


@resolved_fields
class PlatformConstraint(NamedTuple):
    """A platform-obstacle distance seen by the QP as a velocity damper.

    ``d_dot = grad @ v`` is the rate of change of the distance d [m] under mobility velocity v.

    Attributes:
        distance: the platform-obstacle distance d [m] (float).
        grad: its gradient with respect to the mobility velocity, (nv,) [m per unit of v].

    """

    distance: float
    grad: np.ndarray


@dataclass(frozen=True)
class KinematicGains:
    """Gains of eq. 13 (all diagonal, positive); validated when built, then frozen (the
    kernels index them by the robot's dimensions).

    Attributes:
        K: end-effector error gain [1/s], (3,).
        L_K: saturation of the error term [m/s], (3,).
        D: secondary-objective gain, (nv,).
        L_D: saturation of the secondary term, (nv,) [mobility units].
        W: weights of the mobility inputs in ``J# = W^-1 J^T (J W^-1 J^T)^-1``, (nv,).
        damping: maximal damping lambda_max^2 added to ``J W^-1 J^T`` near singularities.
        w_threshold: manipulability below which damping starts (eq. 15 measure).

    """

    K: np.ndarray
    L_K: np.ndarray
    D: np.ndarray
    L_D: np.ndarray
    W: np.ndarray
    damping: float = 1e-3
    w_threshold: float = 1e-2
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        nv = np.size(self.D)
        for name, n in (("K", 3), ("L_K", 3), ("D", nv), ("L_D", nv), ("W", nv)):
            object.__setattr__(self, name, positive_array(f"gains.{name}",
                                                          getattr(self, name), n))
        for name in ("damping", "w_threshold"):
            object.__setattr__(self, name, _positive_scalar(f"gains.{name}",
                                                            getattr(self, name)))

    @property
    def nv(self) -> int:
        """Number of mobility inputs the gains are for."""
        return self.D.shape[0]

    @classmethod
    def create(
        cls, nv: int, K: float | np.ndarray = 1.0, L_K: float | np.ndarray = 0.3,
        D: float | np.ndarray = 1.0, L_D: float | np.ndarray = 0.5,
        W: float | np.ndarray = 1.0, damping: float = 1e-3, w_threshold: float = 1e-2,
        field_prefix: str = "gains",
    ) -> KinematicGains:
        """Build gains from scalars or arrays, validating each (errors name the field)."""

        def vec(value, n, name):
            return positive_array(f"{field_prefix}.{name}", value, n)

        return cls(
            vec(K, 3, "K"), vec(L_K, 3, "L_K"), vec(D, nv, "D"), vec(L_D, nv, "L_D"),
            vec(W, nv, "W"), _positive_scalar(f"{field_prefix}.damping", damping),
            _positive_scalar(f"{field_prefix}.w_threshold", w_threshold),
        )


def _positive_scalar(field_name: str, value: object) -> float:
    """``value`` as a finite float > 0 (damping, w_threshold: without them the inverse of
    eq. 12 is unguarded at singularities), or a :class:`mobman.errors.ScenarioError` naming
    the field.
    """
    if isinstance(value, bool) or not (isinstance(value, (int, float, np.floating, np.integer))
                                       and math.isfinite(value) and value > 0):
        raise ScenarioError(field_name, f"must be > 0, got {value!r}")
    return float(value)


class KinematicController(ABC):
    """Base class of the per-robot kinematic controllers (eq. 13 and its QP variant).

    Attributes:
        robot: the robot model (limits, dimensions).
        gains: :class:`KinematicGains`.
        name: registry name of the method.

    """

    name = "base"
    #: whether :meth:`compute` reads its ``constraints`` (False: the caller may pass none)
    uses_constraints = True

    def __init__(self, robot: MobileManipulator, gains: KinematicGains) -> None:
        self.robot = robot
        self.gains = gains
        self.fallbacks = 0  #: number of steps that took a documented fallback

    @property
    def gains(self) -> KinematicGains:
        """The gains of eq. 13; assigning new ones takes effect at the next step."""
        return self._gains

    @gains.setter
    def gains(self, gains: KinematicGains) -> None:
        if not isinstance(gains, KinematicGains):
            raise ScenarioError("gains", f"must be KinematicGains, got {gains!r}")
        self._gains = gains
        self._gains_changed()

    def _gains_changed(self) -> None:  # noqa: B027 - optional hook
        """Refresh what is derived from the gains (called when they are assigned)."""

    def primary_velocity(self, ks: KinematicState, task: KinematicTask) -> np.ndarray:
        """The saturated end-effector velocity reference ``h_d_dot + L_K tanh(L_K^-1 K h~)``."""
        g = self.gains
        return primary_velocity(ks.h, task.h_d, task.h_d_dot, g.K, g.L_K)

    def secondary_velocity(self, task: KinematicTask) -> np.ndarray:
        """The saturated secondary vector ``L_D tanh(L_D^-1 D Lambda)`` (eq. 13, second term)."""
        g = self.gains
        return secondary_velocity(task.Lambda, g.D, g.L_D)

    @abstractmethod
    def compute(
        self, ks: KinematicState, q: np.ndarray, v: np.ndarray, task: KinematicTask,
        dt: float, constraints: tuple[PlatformConstraint, ...] = (),
    ) -> np.ndarray:
        """Return the mobility velocity command v_c, (nv,).

        Args:
            ks: the robot's kinematic state at the measured configuration q.
            q: measured configuration, (nq,).
            v: measured mobility velocity, (nv,) (previous command for rate limits).
            task: end-effector task and secondary vector.
            dt: control period [s].
            constraints: platform-obstacle distances (used by the QP; the paper's law ignores
                them, its avoidance acts through Lambda).

        """

    def reset(self) -> None:  # noqa: B027 - optional hook, most controllers are stateless
        """Forget any internal state (warm starts, previous command)."""


def kernel_task(
    ks: KinematicState, task: KinematicTask, nv: int, where: str,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(J, h, h_d, h_d_dot, Lambda)`` of a control step as the float64 arrays of the right
    shapes the kernels index blindly (a no-op for correct arrays).

    Raises:
        SolverError: a wrong shape, prefixed with ``where``.

    """
    J, h, h_d, h_d_dot, Lam = ks.J, ks.h, task.h_d, task.h_d_dot, task.Lambda
    nd = np.ndarray
    if not (type(J) is nd and J.dtype is F64 and J.shape == (3, nv)
            and type(h) is nd and h.dtype is F64 and h.shape == (3,)
            and type(h_d) is nd and h_d.dtype is F64 and h_d.shape == (3,)
            and type(h_d_dot) is nd and h_d_dot.dtype is F64 and h_d_dot.shape == (3,)
            and type(Lam) is nd and Lam.dtype is F64 and Lam.shape == (nv,)):
        J = np.ascontiguousarray(J, dtype=np.float64)
        if J.shape != (3, nv):
            raise SolverError(f"{where}: J must be (3, {nv}) for gains of {nv} inputs, "
                              f"got {J.shape}")
        h = kernel_vector(h, 3, f"{where}: h", SolverError)
        h_d = kernel_vector(h_d, 3, f"{where}: h_d", SolverError)
        h_d_dot = kernel_vector(h_d_dot, 3, f"{where}: h_d_dot", SolverError)
        Lam = kernel_vector(Lam, nv, f"{where}: Lambda", SolverError)
    return J, h, h_d, h_d_dot, Lam


def primary_velocity(
    h: np.ndarray, h_d: np.ndarray, h_d_dot: np.ndarray, K: np.ndarray, L_K: np.ndarray,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """``h_d_dot + L_K tanh(L_K^-1 K (h_d - h))`` (eq. 13, first term's reference), (3,).

    Written into ``out`` when given. The compiled kernel is :func:`primary_velocity_impl`.
    """
    args = [kernel_vector(a, 3, name, SolverError)
            for a, name in ((h, "h"), (h_d, "h_d"), (h_d_dot, "h_d_dot"), (K, "K"), (L_K, "L_K"))]
    out = _output(out, 3)
    primary_velocity_impl(*args, out)
    return out


def secondary_velocity(
    Lam: np.ndarray, D: np.ndarray, L_D: np.ndarray, out: np.ndarray | None = None,
) -> np.ndarray:
    """``L_D tanh(L_D^-1 D Lambda)`` (eq. 13, second term), (nv,).

    Written into ``out`` when given. The compiled kernel is :func:`secondary_velocity_impl`.
    """
    nv = len(Lam)
    args = [kernel_vector(a, nv, name, SolverError)
            for a, name in ((Lam, "Lambda"), (D, "D"), (L_D, "L_D"))]
    out = _output(out, nv)
    secondary_velocity_impl(*args, out)
    return out


def _output(out: np.ndarray | None, n: int) -> np.ndarray:
    """A new (n,) array, or ``out`` if it is a float64 array of shape (n,) (written in place)."""
    if out is None:
        return np.empty(n)
    if not (type(out) is np.ndarray and out.dtype is F64 and out.shape == (n,)):
        raise SolverError(f"out must be a float64 array of shape ({n},)")
    return out


@jit
def primary_velocity_impl(h, h_d, h_d_dot, K, L_K, out) -> None:
    """Kernel of :func:`primary_velocity` (no checks)."""
    for i in range(3):
        out[i] = primary_entry_impl(h, h_d, h_d_dot, K, L_K, i)


@jit
def primary_entry_impl(h, h_d, h_d_dot, K, L_K, i) -> float:
    """Entry i of eq. 13's primary term ``h_d_dot + L_K tanh(L_K^-1 K (h_d - h))``."""
    return h_d_dot[i] + L_K[i] * math.tanh(K[i] * (h_d[i] - h[i]) / L_K[i])


@jit
def secondary_velocity_impl(Lam, D, L_D, out) -> None:
    """Kernel of :func:`secondary_velocity` (no checks)."""
    for a in range(Lam.shape[0]):
        out[a] = L_D[a] * math.tanh(D[a] * Lam[a] / L_D[a])


@jit
def damping_lambda2(w: float, w_threshold: float, damping: float) -> float:
    """Damping of eq. 12's inverse: ``lambda^2 = damping (1 - (w / w_threshold)^2)`` below the
    manipulability threshold (w of eq. 15), 0 above it (reading note §3).

    Compiled, so that eq. 13's kernel and the Python callers compute the same number.
    """
    if not w < w_threshold:
        return 0.0
    ratio = w / w_threshold
    return damping * (1.0 - ratio * ratio)
