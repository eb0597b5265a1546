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
Eq. 25 is integrated with an explicit Euler step at the control rate; where one such step
would change ``v_ref`` by more than half the velocity error (fast adaptation on a light joint
with a small servo gain H), the step is scaled down (``guarded_steps`` counts them): the
continuous law is unchanged, its sampled version stays stable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .checks import positive_array
from .errors import ScenarioError
from .robot import MobileManipulator

MODES = ("off", "fixed", "adaptive")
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

    """

    def __init__(
        self, robot: MobileManipulator, mode: str, chi_hat0: np.ndarray,
        gains: CompensationGains, dt: float,
    ) -> None:
        if mode not in MODES:
            raise ScenarioError(
                "dynamics.mode", f"unknown mode {mode!r}; valid: {', '.join(MODES)}"
            )
        if not (math.isfinite(dt) and dt > 0):
            raise ScenarioError("rates.control_hz", f"control period must be > 0, got {dt!r}")
        chi_hat0 = np.asarray(chi_hat0, dtype=float)
        if chi_hat0.shape != (robot.n_params,) or not np.all(np.isfinite(chi_hat0)):
            raise ScenarioError(
                "dynamics", f"chi_hat0 must be {robot.n_params} finite numbers"
            )
        nv = robot.nv
        self.robot = robot
        self.mode = mode
        self.dt = float(dt)
        self.gains = gains
        self.K_v = positive_array("dynamics.K_v", gains.K_v, nv)
        self.L_v = positive_array("dynamics.L_v", gains.L_v, nv)
        for name in ("adaptation_rate", "leakage", "floor", "vc_dot_filter"):
            val = getattr(gains, name)
            if not (math.isfinite(val) and val >= 0):
                raise ScenarioError(f"dynamics.{name}", f"must be >= 0, got {val!r}")
        if gains.leak_to not in ("zero", "initial"):
            raise ScenarioError("dynamics.leak_to", "must be 'zero' or 'initial'")
        self.chi_hat0 = chi_hat0.copy()
        self.chi_hat = chi_hat0.copy()
        scale = np.maximum(np.abs(chi_hat0), gains.floor * max(np.abs(chi_hat0).max(), 1e-12))
        self.gamma_inv = gains.adaptation_rate * scale**2  # diagonal of gamma^-1
        self._leak = gains.leakage  # gamma^-1 Gamma = leakage * I
        self._H = robot.servo.H
        self._vc_prev: np.ndarray | None = None
        self._vc_dot = np.zeros(nv)
        self.guarded_steps = 0  #: adaptation steps scaled down by the discrete-time guard
        self._Phi = np.zeros((nv, robot.n_params))  # regressor buffer, refilled every step
        self._alpha = (
            self.dt / (gains.vc_dot_filter + self.dt) if gains.vc_dot_filter > 0 else 1.0
        )

    def reset(self) -> None:
        """Restore the initial estimates and forget the previous command."""
        self.chi_hat[:] = self.chi_hat0
        self._vc_prev = None
        self._vc_dot[:] = 0.0

    def compute(self, q: np.ndarray, v: np.ndarray, v_c: np.ndarray) -> np.ndarray:
        """Return v_ref for this control step and update chi_hat (adaptive mode)."""
        if self.mode == "off":
            self._vc_prev = v_c.copy()
            return v_c.copy()
        prev = self._vc_prev
        if prev is not None:
            raw = (v_c - prev) / self.dt
            self._vc_dot += self._alpha * (raw - self._vc_dot)
            prev[:] = v_c
        else:
            self._vc_prev = np.array(v_c, dtype=float)
        v_tilde = v_c - v
        sigma = self._vc_dot + self.L_v * np.tanh(self.K_v * v_tilde / self.L_v)
        Phi = self.robot.regressor(q, v, v_c, sigma, out=self._Phi)
        v_ref = Phi @ self.chi_hat
        if self.mode == "adaptive":
            leak = self.chi_hat if self.gains.leak_to == "zero" else self.chi_hat - self.chi_hat0
            # Phi^T (H v~) as a row-vector product (no transposed view)
            chi_dot = self.gamma_inv * ((self._H * v_tilde) @ Phi)
            # Discrete-time guard: one Euler step of eq. 25 changes v_ref by
            # dt Phi gamma^-1 Phi^T H v~; keep the gain of that map (bounded by its trace)
            # below STEP_GAIN, or the sampled adaptation loop itself goes unstable.
            gain = self.dt * float(self._H @ ((Phi * Phi) @ self.gamma_inv))
            if gain > STEP_GAIN:
                chi_dot *= STEP_GAIN / gain
                self.guarded_steps += 1
            chi_dot -= self._leak * leak
            chi_dot *= self.dt
            self.chi_hat += chi_dot
        return v_ref
