"""Adaptive dynamic compensation layer (paper §6.3): eq. 20 with the update law eq. 25.

Per robot: receives the kinematic command ``v_c`` and the measured ``(q, v)`` and returns the
servo reference

``v_ref = Phi(q, v, v_c, sigma) chi_hat`` (eq. 20),
``sigma = v_c_dot + L_v tanh(L_v^-1 K_v v~)``, ``v~ = v_c - v``,

with the sigma-modification update (eq. 25)

``chi_hat_dot = gamma^-1 Phi^T H v~ - gamma^-1 Gamma chi_hat``.

Modes: ``"off"`` (``v_ref = v_c``, the layer suppressed, paper §3), ``"fixed"`` (eq. 20 with the
initial estimates, never updated) and ``"adaptive"``. ``v_c_dot`` is the backward difference of
successive commands (first step: zero), optionally low-pass filtered.

The adaptation gain is set per parameter relative to its nominal size,
``gamma^-1_jj = rate * max(|chi_hat0_j|, floor_j)^2``, so masses and small inertias adapt at
comparable relative speeds; ``Gamma = leakage * gamma`` (the leakage is a rate [1/s]).

Actuator limits: ``v_ref`` is saturated to the robot's velocity limits (``robot.velocity_limit``,
what its servos accept), in every mode, and ``saturated_steps`` counts the steps where that
clipped anything. ``saturate="platform"`` (the default) clips the platform's inputs only:
with eq. 3's servo, ``tau = H (v_ref - v) - b v``, an arm joint holding a load at rest needs
``v_ref = G / H``, which for heavy joints is beyond their velocity limit (TIAGo's torso lift:
0.1 of 0.07 m/s) although a real servo holds them; the platform's inputs carry no gravity.
``"all"`` clips every input, ``"none"`` keeps the paper's unbounded law. No windup: in a step where
input i is clipped, eq. 25 leaves out that input's term ``H_i v~_i Phi_i`` (conditional
integration: the velocity error a saturated servo cannot close says nothing about the
parameters); the leakage still acts.
Eq. 25 is integrated with an explicit Euler step at the control rate; where one such step
would change ``v_ref`` by more than half the velocity error (fast adaptation on a light joint
with a small servo gain H), the step is scaled down (``guarded_steps`` counts them): the
continuous law is unchanged, its sampled version stays stable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mobman.checks import F64, kernel_vector, positive_array
from mobman.errors import ControlError, ScenarioError, did_you_mean
from mobman.jit import jit
from mobman.robots.dynamics import RegressorWorkspace, regressor_inputs, regressor_reduce
from mobman.robots.model import MobileManipulator

MODES = ("off", "fixed", "adaptive")
#: which inputs' servo references are clipped to the velocity limits (module doc)
SATURATE = ("platform", "all", "none")
#: Largest gain of one sampled adaptation step on v_ref (see DynamicCompensation.compute).
STEP_GAIN = 0.5


@dataclass
class CompensationGains:
    """Gains of eq. 20 and eq. 25.

    Attributes:
        K_v: velocity-error gain [1/s], (nv,) or scalar.
        L_v: saturation of the velocity-error term [units/s^2], (nv,) or scalar.
        adaptation_rate: relative adaptation rate (scales gamma^-1) [1/(s (units)^2)].
        leakage: sigma-modification rate [1/s]: Gamma = leakage * gamma.
        floor: smallest parameter scale used in gamma^-1 (relative to max |chi|).
        leak_to: ``"zero"`` (eq. 25 as printed) or ``"initial"`` (leak toward chi_hat0).
        vc_dot_filter: time constant of the low-pass filter on v_c_dot [s] (0: none).

    """

    K_v: float | np.ndarray = 10.0
    L_v: float | np.ndarray = 5.0
    adaptation_rate: float = 20.0
    leakage: float = 0.01
    floor: float = 1e-3
    leak_to: str = "zero"
    vc_dot_filter: float = 0.02


class DynamicCompensation:
    """One robot's adaptive dynamic compensation (eq. 20, 25).

    Args:
        robot: the controller's model of the robot (its own parameters are never read:
            the estimates come from ``chi_hat0``).
        mode: ``"off"``, ``"fixed"`` or ``"adaptive"``.
        chi_hat0: initial parameter estimates, (n_params,).
        gains: :class:`CompensationGains`.
        dt: control period [s].
        saturate: which inputs' ``v_ref`` are clipped to ``robot.velocity_limit``:
            ``"platform"``, ``"all"`` or ``"none"`` (the paper's unbounded eq. 20; module doc).

    """

    def __init__(
        self, robot: MobileManipulator, mode: str, chi_hat0: np.ndarray,
        gains: CompensationGains, dt: float, saturate: str = "platform",
    ) -> None:
        if mode not in MODES:
            raise ScenarioError(
                "mode",
                f"unknown mode {mode!r}{did_you_mean(mode, MODES)}; valid: {', '.join(MODES)}",
            )
        if not (math.isfinite(dt) and dt > 0):
            raise ScenarioError("dt", f"the control period must be > 0 [s], got {dt!r}")
        chi_hat0 = np.asarray(chi_hat0, dtype=float)
        if chi_hat0.shape != (robot.n_params,) or not np.all(np.isfinite(chi_hat0)):
            raise ScenarioError(
                "chi_hat0", f"must be {robot.n_params} finite numbers (the robot's parameters)"
            )
        nv = robot.nv
        self.robot = robot
        self._mode = mode
        self.dt = float(dt)
        self.gains = gains
        K_v = positive_array("gains.K_v", gains.K_v, nv)
        L_v = positive_array("gains.L_v", gains.L_v, nv)
        for name in ("adaptation_rate", "leakage", "floor", "vc_dot_filter"):
            val = getattr(gains, name)
            if not (math.isfinite(val) and val >= 0):
                raise ScenarioError(f"gains.{name}", f"must be >= 0, got {val!r}")
        if gains.leak_to not in ("zero", "initial"):
            raise ScenarioError("gains.leak_to", "must be 'zero' or 'initial'")
        # packed rows (views below), so that a kernel call passes few arrays
        self._chi = np.zeros((3, robot.n_params))  # chi_hat, chi_hat0, diag(gamma^-1)
        self._chi[1] = chi_hat0
        self._chi[0] = chi_hat0
        self.chi_hat0 = self._chi[1]
        scale = np.maximum(np.abs(chi_hat0), gains.floor * max(np.abs(chi_hat0).max(), 1e-12))
        self._chi[2] = gains.adaptation_rate * scale**2  # diagonal of gamma^-1
        self.gamma_inv = self._chi[2]
        self._leak = gains.leakage  # gamma^-1 Gamma = leakage * I
        self._gains_v = np.array([K_v, L_v, robot.servo.H])  # K_v, L_v, H (views: properties)
        self._H = self._gains_v[2]
        self._vstate = np.zeros((4, nv))  # previous v_c, filtered v_c_dot, v~, sigma
        self._vc_prev, self._vc_dot, self._v_tilde, self._sigma = self._vstate
        self._have_prev = False  # no previous command yet: v_c_dot = 0 on the first step
        self.guarded_steps = 0  #: adaptation steps scaled down by the discrete-time guard
        self.saturated_steps = 0  #: steps whose v_ref was clipped to the velocity limits
        if saturate not in SATURATE:
            raise ScenarioError("saturate", f"must be one of {', '.join(SATURATE)}, got "
                                f"{saturate!r}")
        self.saturate = saturate
        self._limit = np.full(nv, np.inf)  # inf: not clipped
        clipped = {"platform": robot.nv_p, "all": nv, "none": 0}[saturate]
        self._limit[:clipped] = np.asarray(robot.velocity_limit, dtype=float)[:clipped]
        self._Phi = np.zeros((nv, robot.n_params))  # regressor buffer, refilled every step
        self._regressor = RegressorWorkspace(robot)  # T, T_dot, the Pinocchio calls' inputs
        self._alpha = (
            self.dt / (gains.vc_dot_filter + self.dt) if gains.vc_dot_filter > 0 else 1.0
        )

    @property
    def mode(self) -> str:
        """``"off"``, ``"fixed"`` or ``"adaptive"``; assigning validates (next step on)."""
        return self._mode

    @mode.setter
    def mode(self, mode: str) -> None:
        if mode not in MODES:
            raise ScenarioError(
                "mode",
                f"unknown mode {mode!r}{did_you_mean(mode, MODES)}; valid: {', '.join(MODES)}",
            )
        self._mode = mode

    @property
    def K_v(self) -> np.ndarray:
        """Velocity-error gain of eq. 20 [1/s], (nv,) (a view; assigning validates)."""
        return self._gains_v[0]

    @K_v.setter
    def K_v(self, value: float | np.ndarray) -> None:
        self._gains_v[0] = positive_array("gains.K_v", value, self.robot.nv)

    @property
    def L_v(self) -> np.ndarray:
        """Saturation of the velocity-error term of eq. 20, (nv,) (a view; assigning validates)."""
        return self._gains_v[1]

    @L_v.setter
    def L_v(self, value: float | np.ndarray) -> None:
        self._gains_v[1] = positive_array("gains.L_v", value, self.robot.nv)

    @property
    def chi_hat(self) -> np.ndarray:
        """The current parameter estimates chi_hat, (n_params,) (a view, updated in place)."""
        return self._chi[0]

    @chi_hat.setter
    def chi_hat(self, value: np.ndarray) -> None:
        self._chi[0] = value

    def _leak_to_zero(self) -> bool:
        """gains.leak_to (read at every step, like every gain) as the kernel's flag."""
        leak_to = self.gains.leak_to
        if leak_to == "zero":
            return True
        if leak_to == "initial":
            return False
        raise ScenarioError("gains.leak_to", f"must be 'zero' or 'initial', got {leak_to!r}")

    def reset(self) -> None:
        """Restore the initial estimates and forget the previous command."""
        self.chi_hat[:] = self.chi_hat0
        self._have_prev = False
        self._vc_dot[:] = 0.0

    def compute(
        self, q: np.ndarray, v: np.ndarray, v_c: np.ndarray, dt: float | None = None
    ) -> np.ndarray:
        """Return v_ref for this control step and update chi_hat (adaptive mode).

        Args:
            q: measured configuration, (nq,).
            v: measured mobility velocity, (nv,).
            v_c: the kinematic command (eq. 13), (nv,).
            dt: time since the previous step [s]: the backward difference of v_c, its filter
                and the Euler step of eq. 25 use it (None: the nominal period ``self.dt``).

        """
        r = self.robot
        if dt is None or dt == self.dt:
            dt, alpha = self.dt, self._alpha
        else:
            if not (dt > 0.0 and math.isfinite(dt)):
                raise ControlError(f"compensation of {r.name}: dt must be > 0, got {dt!r}")
            tau = self.gains.vc_dot_filter
            alpha = dt / (tau + dt) if tau > 0 else 1.0
        nd, nv = np.ndarray, r.nv
        if not (type(q) is nd and q.dtype is F64 and q.shape == (r.nq,)
                and type(v) is nd and v.dtype is F64 and v.shape == (nv,)
                and type(v_c) is nd and v_c.dtype is F64 and v_c.shape == (nv,)):
            q = kernel_vector(q, r.nq, "compensation: q")
            v = kernel_vector(v, nv, "compensation: v")
            v_c = kernel_vector(v_c, nv, "compensation: v_c")
        if self.mode == "off":
            self._vc_prev[:] = v_c
            self._have_prev = True
            v_ref = v_c.copy()
            if _clip(v_ref, self._limit):
                self.saturated_steps += 1
            return v_ref
        # RegressorWorkspace.fill's three steps, its two kernels fused with eq. 20 and 25's
        ws = self._regressor
        _error_terms_and_regressor_inputs(
            v, v_c, self._vstate, self._have_prev, alpha, dt, self._gains_v,
            ws.code, q, ws.wheelbase, ws.TTd, ws.U,
        )
        self._have_prev = True
        Y1, Y2 = ws.torque_regressors(q)
        v_ref = np.empty(nv)
        status = _servo_reference_and_adaptation(
            ws.TTd, Y1, Y2, ws.cols, ws.nq_p, ws.nv_p, v_c, self._vstate, self._gains_v,
            self._Phi, self._chi, self._leak, self._leak_to_zero(), self._mode == "adaptive",
            dt, STEP_GAIN, self._limit, v_ref,
        )
        if status & GUARDED:
            self.guarded_steps += 1
        if status & SATURATED:
            self.saturated_steps += 1
        return v_ref


# ---------------------------------------------------------------------------- kernels
@jit
def _error_terms(v, v_c, vc_prev, have_prev, vc_dot, alpha, dt, K_v, L_v, v_tilde,
                 sigma) -> None:
    """``v_c_dot`` (filtered backward difference), ``v~ = v_c - v`` and
    ``sigma = v_c_dot + L_v tanh(L_v^-1 K_v v~)`` (eq. 20); remembers v_c.
    """
    for i in range(v.shape[0]):
        if have_prev:
            raw = (v_c[i] - vc_prev[i]) / dt
            vc_dot[i] += alpha * (raw - vc_dot[i])
        vc_prev[i] = v_c[i]
        v_tilde[i] = v_c[i] - v[i]
        sigma[i] = vc_dot[i] + L_v[i] * math.tanh(K_v[i] * v_tilde[i] / L_v[i])


@jit
def _clip(v_ref, limit) -> bool:
    """Clip v_ref into [-limit, limit] in place; True when anything was clipped."""
    clipped = False
    for i in range(v_ref.shape[0]):
        if v_ref[i] > limit[i]:
            v_ref[i] = limit[i]
            clipped = True
        elif v_ref[i] < -limit[i]:
            v_ref[i] = -limit[i]
            clipped = True
    return clipped


#: status bits of :func:`_update`
GUARDED = 1
SATURATED = 2


@jit
def _update(Phi, chi_hat, chi_hat0, gamma_inv, H, v_tilde, leak, leak_to_zero, adaptive, dt,
            step_gain, limit, v_ref) -> int:
    """``v_ref = Phi chi_hat`` (eq. 20) into v_ref, clipped to the limits, then one Euler step
    of eq. 25 on chi_hat without the clipped inputs' terms (no windup).

    The discrete-time guard: one step changes v_ref by ``dt Phi gamma^-1 Phi^T H v~``; the
    gain of that map (bounded by ``dt sum_i H_i sum_j Phi_ij^2 gamma^-1_j``) is kept below
    ``step_gain``. Returns the status bits ``GUARDED`` (the step was scaled down) and
    ``SATURATED`` (v_ref was clipped).
    """
    nv, n_par = Phi.shape
    status = 0
    for i in range(nv):
        acc = 0.0
        for j in range(n_par):
            acc += Phi[i, j] * chi_hat[j]
        v_ref[i] = acc
    if _clip(v_ref, limit):
        status |= SATURATED
    if not adaptive:
        return status
    gain = 0.0
    for i in range(nv):
        acc = 0.0
        for j in range(n_par):
            acc += Phi[i, j] * Phi[i, j] * gamma_inv[j]
        gain += H[i] * acc
    gain *= dt
    scale = step_gain / gain if gain > step_gain else 1.0
    for j in range(n_par):
        acc = 0.0
        for i in range(nv):
            if abs(v_ref[i]) < limit[i]:  # a clipped input's error does not adapt
                acc += H[i] * v_tilde[i] * Phi[i, j]
        chi_dot = gamma_inv[j] * acc * scale
        chi_dot -= leak * (chi_hat[j] if leak_to_zero else chi_hat[j] - chi_hat0[j])
        chi_hat[j] += chi_dot * dt
    if gain > step_gain:
        status |= GUARDED
    return status


@jit
def _error_terms_and_regressor_inputs(v, v_c, vstate, have_prev, alpha, dt, gains_v, code, q,
                                      L, TTd, U) -> None:
    """:func:`_error_terms` (v_c_dot, v~, sigma of eq. 20), then the inputs of the
    regressor's two Pinocchio calls (:func:`mobman.robots.dynamics.regressor_inputs`).
    """
    _error_terms(v, v_c, vstate[0], have_prev, vstate[1], alpha, dt, gains_v[0], gains_v[1],
                 vstate[2], vstate[3])
    regressor_inputs(code, q, v, v_c, vstate[3], L, TTd[0], TTd[1], U)


@jit
def _servo_reference_and_adaptation(TTd, Y1, Y2, cols, nq_p, nv_p, v_c, vstate, gains_v, Phi,
                                    chi, leak, leak_to_zero, adaptive, dt, step_gain, limit,
                                    v_ref) -> int:
    """Phi from the Pinocchio regressors (eq. 21-22), then :func:`_update` (eq. 20, 25)."""
    H = gains_v[2]
    regressor_reduce(TTd[0], Y1, Y2, cols, nq_p, nv_p, v_c, vstate[3], H, Phi)
    return _update(Phi, chi[0], chi[1], chi[2], H, vstate[2], leak, leak_to_zero, adaptive,
                   dt, step_gain, limit, v_ref)
