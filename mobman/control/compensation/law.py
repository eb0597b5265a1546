"""Adaptive dynamic compensation layer (paper §6.3): eq. 20 with the update law eq. 25.

Per robot: receives the kinematic command ``v_c`` and the measured ``(q, v)`` and returns the
servo reference

``v_ref = Phi(q, v, v_c, sigma) chi_hat`` (eq. 20),
``sigma = v_c_dot + L_v tanh(L_v^-1 K_v v~)``, ``v~ = v_c - v``,

with the sigma-modification update (eq. 25), projected onto a set of physical parameters

``chi_hat_dot = Proj[gamma^-1 Phi^T H v~ - gamma^-1 Gamma chi_hat]``.

Modes: ``"off"`` (``v_ref = v_c``, the layer suppressed, paper §3), ``"fixed"`` (eq. 20 with the
initial estimates, never updated) and ``"adaptive"``. ``v_c_dot`` is the backward difference of
successive commands (first step: zero), optionally low-pass filtered.

Adaptation gain and projection (:mod:`mobman.control.compensation.parameter_set`): the gain of a
parameter is ``gamma^-1_jj = rate s_j^2`` with ``s_j`` its physical scale (a body's mass, mass
times radius, mass times radius squared, the servo terms' nominal values), so that a wrist's
inertia adapts at the rate of its own size and not at that of the heaviest body; after each
Euler step of eq. 25 the estimates are clipped into the box of physically consistent
parameters (``projection = "box"``, the default; ``"none"``: eq. 25 as printed). With the
diagonal gamma the clip is the projection in gamma's metric, so for a true parameter vector
inside the box ``(chi_hat - chi)^T gamma (chi_hat_proj - chi_hat) <= 0``: the Lyapunov function of
eq. 24 decreases at least as fast as without projection, and the estimates are bounded by the
box whatever the noise, the excitation or the duration (the role eq. 26-34 give the leakage).
A dead zone sized to the measurement noise (Ioannou & Sun, Robust Adaptive Control, 8.5.4)
keeps noise from driving the estimates: with a noisy velocity error ``v~ = e + n`` the products
of eq. 25 (``Phi(sigma) v~`` with ``sigma`` holding ``K_v v~``) have a mean proportional to the
noise's variance, a bias that integrates for as long as the run lasts (a wrist's inertia grows
tenfold in 170 s at 0.02 rad/s of noise). Each input's noise is estimated online from the
second differences of its velocity error, ``s_i``: a mean absolute value over
``NOISE_TIME_S``, scaled to a standard deviation for white noise, each sample capped at four
times the estimate (start-up transients and single spikes barely move it). Eq. 25 then uses
the velocity error shrunk by ``d_i = max(dead_zone_i, noise_dead_zone (s_i - floor_i))``
(``v~ - clip(v~, -d, d)``, a continuous dead zone), with ``floor_i = NOISE_FLOOR`` times the
input's velocity limit: a noise-free run's estimate stays below it, its law is exactly eq. 25
projected. For white noise the continuous dead zone leaves ``2 (1 - Phi(k))`` of the bias
(k standard deviations: 4.6 % at the default k = 2, 0.3 % at 3); its cost is a steady error
where the velocity error stays within d (an arm sagging under a payload until the kinematic
command exceeds it), which is why the default is 2 and not 3. The leakage still acts
(Gamma = leakage gamma).

The command envelope: ``v_ref`` is clipped into ``[c_i - limit_i, c_i + limit_i]``, where limit_i
is the input's velocity limit and ``c_i = G_i`` the servo reference that holds the robot against
gravity (eq. 3's G from the estimates clipped into the box; zero for the platform's inputs,
and in mode ``"off"``, which has no model): the servo ``tau = H (v_ref - v) - b v`` then
settles at a velocity within the limit, and an arm joint that holds a load at rest (TIAGo's
torso lift needs ``v_ref = G / H`` = 0.1 of 0.07 m/s) keeps doing so. ``saturate="all"`` (the
default) clips every input, ``"platform"`` the platform's only, ``"none"`` keeps the paper's
unbounded law; ``saturated_steps`` counts the steps that clipped anything. No windup: in a step
where input i is clipped, eq. 25 leaves out that input's term
``H_i v~_i Phi_i`` (conditional integration).

Eq. 25 is integrated with an explicit Euler step at the control rate. One step changes ``v_ref``
by ``g v~`` with g the step's gain; the rates are sized so that g <= ``step_gain`` (1 by default:
the sampled step never overshoots the velocity error it corrects; Euler's stability limit is 2)
over the operating envelope, and a step beyond it is scaled down (``guarded_steps`` counts them,
a last resort that healthy runs of the bundled robots do not need).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from mobman.checks import F64, kernel_vector, positive_array
from mobman.control.compensation.parameter_set import PROJECTIONS, ParameterSet, parameter_box
from mobman.errors import ControlError, ScenarioError, did_you_mean
from mobman.jit import compiled_entry, jit
from mobman.robots.dynamics import (
    RegressorWorkspace,
    gravity_regressor,
    regressor_inputs,
    regressor_reduce,
)
from mobman.robots.model import MobileManipulator

MODES = ("off", "fixed", "adaptive")
#: which inputs' servo references are clipped to the command envelope (module doc)
SATURATE = ("all", "platform", "none")
#: Largest gain of one sampled adaptation step on v_ref (the default of
#: ``CompensationGains.step_gain``).
STEP_GAIN = 1.0


@dataclass
class CompensationGains:
    """Gains of eq. 20 and eq. 25 and the set the estimates are kept in.

    Attributes:
        K_v: velocity-error gain [1/s], (nv,) or scalar.
        L_v: saturation of the velocity-error term [units/s^2], (nv,) or scalar.
        adaptation_rate: relative adaptation rate [1/(s (units)^2)]: gamma^-1_jj = rate s_j^2.
        leakage: sigma-modification rate [1/s]: Gamma = leakage * gamma.
        floor: smallest parameter scale in gamma^-1, relative to the largest (0: none).
        leak_to: ``"zero"`` (eq. 25 as printed) or ``"initial"`` (leak toward chi_hat0).
        vc_dot_filter: time constant of the low-pass filter on v_c_dot [s] (0: none).
        projection: ``"box"`` (estimates kept physical) or ``"none"`` (eq. 25 as printed).
        mass_ratio: (low, high): every body's mass between these multiples of its estimate.
        payload_capacity: mass the end-effector may carry beyond the estimate [kg].
        size_margin: factor (>= 1) on every body's radius in the bounds.
        dead_zone: velocity error below which an input does not adapt [units/s], (nv,) or
            scalar (0: none); the noise-sized dead zone is added to it (module doc).
        noise_dead_zone: the noise-sized dead zone in standard deviations of each input's
            estimated velocity-error noise (0: off).
        step_gain: largest gain of one sampled adaptation step on v_ref (the rates are sized
            for it, the step guard enforces it; above 1 the sampled law can diverge).

    """

    K_v: float | np.ndarray = 10.0
    L_v: float | np.ndarray = 5.0
    adaptation_rate: float = 20.0
    leakage: float = 0.01
    floor: float = 0.0
    leak_to: str = "zero"
    vc_dot_filter: float = 0.02
    projection: str = "box"
    mass_ratio: tuple[float, float] = (0.25, 4.0)
    payload_capacity: float = 5.0
    size_margin: float = 1.5
    dead_zone: float | np.ndarray = 0.0
    noise_dead_zone: float = 2.0
    step_gain: float = STEP_GAIN


#: time constant of the online estimate of each input's velocity-error noise [s]
NOISE_TIME_S = 2.0
#: below this share of an input's velocity limit the estimated noise sizes no dead zone
NOISE_FLOOR = 1e-3
#: E|second difference of white noise| / its standard deviation: sqrt(6) sqrt(2 / pi)
_SECOND_DIFFERENCE_MEAN = math.sqrt(12.0 / math.pi)


#: random states of the robot's envelope sampled for :func:`sampled_rates`
RATE_SAMPLES = 64
#: the share of the velocity limits the sampled states' velocities and velocity errors span
RATE_ENVELOPE = 0.5


def sampled_rates(robot: MobileManipulator, gamma_inv: np.ndarray, dt: float,
                  L_v: np.ndarray, step_gain: float, samples: int = RATE_SAMPLES) -> np.ndarray:
    """The diagonal of gamma^-1 with its fastest entries capped so that one Euler step of eq. 25
    is stable over the robot's envelope.

    One step changes v_ref by ``dt Phi gamma^-1 Phi^T H v~``; parameter j's share of that
    map's gain is ``g_j = dt gamma^-1_j sum_i H_i Phi_ij^2``. Over ``samples`` random
    states of the operating envelope (arm joints within their limits, velocities and velocity
    errors within ``RATE_ENVELOPE`` of the velocity limits, sigma within L_v) the largest
    ``g_j`` is taken, and the largest are cut to a common level c (water-filling) such that in
    every sampled state the step's gain ``sum_j g_j`` is at most ``step_gain``; parameters
    whose share stays below c keep their physical rate. Beyond that envelope the step guard
    of ``_update`` still scales the step.
    """
    gamma_inv = np.asarray(gamma_inv, dtype=float).copy()
    if not np.any(gamma_inv > 0):
        return gamma_inv
    rng = np.random.default_rng(12345)  # the same rates for the same robot, every run
    nv, nq = robot.nv, robot.nq
    lim = np.asarray(robot.velocity_limit, dtype=float)
    lower = np.where(robot.position_limited, robot.lower, -math.pi)
    upper = np.where(robot.position_limited, robot.upper, math.pi)
    H = np.asarray(robot.servo.H, dtype=float)
    g = np.empty((samples, robot.n_params))  # parameter j's share of the gain in state s
    Phi = np.empty((nv, robot.n_params))
    for k in range(samples):
        q = rng.uniform(lower, upper) if nq else np.zeros(0)
        v = RATE_ENVELOPE * rng.uniform(-lim, lim)
        v_c = v + RATE_ENVELOPE * rng.uniform(-lim, lim)
        sigma = rng.uniform(-L_v, L_v)
        robot.regressor(q, v, v_c, sigma, out=Phi)
        g[k] = dt * (H[:, None] * Phi * Phi).sum(axis=0) * gamma_inv
    if g.sum(axis=1).max() <= step_gain:
        return gamma_inv
    worst = g.max(axis=0)  # each parameter's largest share
    # the level c: every parameter's share capped at c, the worst state's gain = step_gain
    lo, hi = 0.0, float(worst.max())
    for _ in range(60):
        c = 0.5 * (lo + hi)
        f = np.minimum(1.0, c / np.maximum(worst, 1e-300))
        if (g @ f).max() > step_gain:
            hi = c
        else:
            lo = c
    return gamma_inv * np.minimum(1.0, lo / np.maximum(worst, 1e-300))


def _nonnegative_array(field: str, value: float | np.ndarray, n: int) -> np.ndarray:
    arr = np.broadcast_to(np.asarray(value, dtype=float), (n,)).copy() \
        if np.ndim(value) == 0 else np.asarray(value, dtype=float)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ScenarioError(field, f"must be a number >= 0 or {n} of them, got {value!r}")
    return arr


class DynamicCompensation:
    """One robot's adaptive dynamic compensation (eq. 20, 25) and its command envelope.

    Args:
        robot: the controller's model of the robot (its own parameters are never read:
            the estimates come from ``chi_hat0``; its geometry sets the parameter bounds).
        mode: ``"off"``, ``"fixed"`` or ``"adaptive"``.
        chi_hat0: initial parameter estimates, (n_params,).
        gains: :class:`CompensationGains`.
        dt: control period [s].
        saturate: which inputs' ``v_ref`` are clipped to the command envelope: ``"all"``,
            ``"platform"`` or ``"none"`` (the paper's unbounded eq. 20; module doc).

    Attributes:
        parameter_set: the bounds and scales of the estimates
            (:class:`mobman.control.compensation.parameter_set.ParameterSet`).
        gamma_inv: the diagonal of gamma^-1, (n_params,).
        guarded_steps: steps scaled down by the sampling guard.
        saturated_steps: steps whose v_ref was clipped to the command envelope.
        at_bound: estimates at a bound of the box after the last step.
        at_bound_steps: steps after which some estimate was at a bound.
        max_drift: largest ``|chi_hat_j - chi_hat0_j| / s_j`` so far (relative to the scale).

    """

    def __init__(
        self, robot: MobileManipulator, mode: str, chi_hat0: np.ndarray,
        gains: CompensationGains, dt: float, saturate: str = "all",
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
        if not (isinstance(gains.step_gain, (int, float)) and math.isfinite(gains.step_gain)
                and gains.step_gain > 0):
            raise ScenarioError("gains.step_gain", f"must be > 0, got {gains.step_gain!r}")
        for name in ("adaptation_rate", "leakage", "floor", "vc_dot_filter",
                     "noise_dead_zone"):
            val = getattr(gains, name)
            if not (math.isfinite(val) and val >= 0):
                raise ScenarioError(f"gains.{name}", f"must be >= 0, got {val!r}")
        if gains.leak_to not in ("zero", "initial"):
            raise ScenarioError("gains.leak_to", "must be 'zero' or 'initial'")
        if gains.projection not in PROJECTIONS:
            raise ScenarioError("gains.projection", f"must be one of {', '.join(PROJECTIONS)}, "
                                f"got {gains.projection!r}")
        dead_zone = _nonnegative_array("gains.dead_zone", gains.dead_zone, nv)
        ps = parameter_box(robot, chi_hat0, gains.mass_ratio, gains.payload_capacity,
                           gains.size_margin)
        self.parameter_set: ParameterSet = ps
        self._project = gains.projection == "box"
        # every array of the step's two kernels lives in one float64 buffer and one int64
        # layout (their views below are the attributes), so that a kernel call passes few
        # arrays (a compiled call's cost grows with its array arguments)
        nq, n_par = robot.nq, robot.n_params
        self._ws_buffer, self._layout = _step_buffers(nq, nv, n_par)
        self._bind_views()
        # chi_hat, chi_hat0, diag(gamma^-1), lower, upper, scale
        self._chi[1] = chi_hat0
        self._chi[0] = chi_hat0
        scale = ps.scale
        if gains.floor > 0:
            scale = np.maximum(scale, gains.floor * scale.max())
        # diagonal of gamma^-1: the physical rate, the fastest capped for the sampled law
        self._step_gain = float(gains.step_gain)
        self._chi[2] = sampled_rates(robot, gains.adaptation_rate * scale**2, self.dt,
                                     L_v, self._step_gain)
        self._chi[3], self._chi[4], self._chi[5] = ps.lower, ps.upper, scale
        self._leak = gains.leakage  # gamma^-1 Gamma = leakage * I
        # K_v, L_v, H, dead zone (views: properties)
        self._gains_v[:] = (K_v, L_v, robot.servo.H, dead_zone)
        if saturate not in SATURATE:
            raise ScenarioError("saturate", f"must be one of {', '.join(SATURATE)}, got "
                                f"{saturate!r}")
        self.saturate = saturate
        # the velocity limits, and the half-widths of the envelope (inf: not clipped)
        self._limits[:] = np.inf
        self._vlimit[:] = np.asarray(robot.velocity_limit, dtype=float)
        clipped = {"platform": robot.nv_p, "all": nv, "none": 0}[saturate]
        self._limit[:clipped] = self._vlimit[:clipped]
        self._noise[4] = NOISE_FLOOR * np.where(np.isfinite(self._vlimit), self._vlimit, 1.0)
        self._noise[3] = dead_zone
        # the fixed dead zone, the noise-sized one's factor, the estimate's filter constant
        self._noise_gains[:] = (gains.noise_dead_zone, min(1.0, self.dt / NOISE_TIME_S))
        self._gravity = clipped > robot.nv_p  # arm inputs clipped: the centre needs G
        ws = self._regressor = RegressorWorkspace(robot)  # T, T_dot, the Pinocchio calls' inputs
        # the workspace's T, T_dot and the regressor calls' inputs, copied into the buffer
        # (its views of them are made below)
        self._view(_TTD, (2, nq, nv))[:], self._view(_U, (3, nq))[:] = ws.TTd, ws.U
        # the gravity regressor at rest of the centre's arm rows (the arm alone where that is
        # exact: mobman.robots.dynamics.gravity_regressor), its q a view of the buffer that
        # the step's first kernel fills
        self._zeros_q = np.zeros(robot.nq)
        gr = self._gravity_regressor = gravity_regressor(robot) if self._gravity else None
        self._bind_regressor_views()
        self._shapes = ((nq,), (nv,))  # of q and of v, v_c
        self._scalars[:] = (self._leak, self._step_gain, ws.wheelbase)
        lay = self._layout
        lay[_CODE], lay[_NQ_P], lay[_NV_P] = ws.code, ws.nq_p, ws.nv_p
        lay[_GRAVITY], lay[_PROJECT] = self._gravity, self._project
        ni = ws.cols.shape[0]
        lay[_COLS : _COLS + ni] = ws.cols
        if gr is not None:
            lay[_G_ROW0], lay[_G_Q0], lay[_NQ_G] = gr.row0, gr.q0, gr.model.nq
            lay[_COLS + ni :] = gr.cols
        self._alpha = (
            self.dt / (gains.vc_dot_filter + self.dt) if gains.vc_dot_filter > 0 else 1.0
        )
        # the second kernel's entry point for the types of its arguments in a step (the
        # regressors' as Pinocchio returns them, probed at the home configuration)
        first, second, _ = self._regressor_args
        gravity = self._gravity_call
        home = robot.home
        self._finish = compiled_entry(
            _finish_step, _REGRESSOR(first[0], first[1], home, first[2], first[3]),
            _REGRESSOR(second[0], second[1], home, second[2], second[3]),
            gravity() if gravity else _NO_REGRESSOR, _empty(nv), self._ws_buffer, self.dt, 3)

    def _adopt(self, buf: np.ndarray) -> None:
        """Move the step buffer into ``buf`` (a C-contiguous float64 array of the buffer's
        length, e.g. a span of a team's block: :func:`begin_steps`): its contents copied, every
        view of the layer (estimates, gains, states, the regressor calls' inputs) made again on
        it. The layer's numbers are unchanged; it keeps working alone.
        """
        old = self._ws_buffer
        if buf.shape != old.shape or buf.dtype != old.dtype or not buf.flags.c_contiguous:
            raise ControlError(f"compensation of {self.robot.name}: a step buffer must be a "
                               f"C-contiguous float64 array of {old.shape[0]} entries")
        buf[:] = old
        self._ws_buffer = buf
        self._layout = buf[: int(old[:1].view(np.int64)[0])].view(np.int64)
        self._bind_views()
        self._bind_regressor_views()

    def _bind_views(self) -> None:
        """The layer's views of its step buffer: the estimates and their box (chi_hat,
        chi_hat0, diag(gamma^-1), lower, upper, scale), the gains (K_v, L_v, H, dead zone), the
        velocity state (previous v_c, filtered v_c_dot, v~, sigma, envelope centre; the noise
        estimate's previous two v~, its estimate s, the dead zone d in use, the floor; eq. 25's
        weight per input), the statistics (max drift so far, estimates at a bound this step,
        envelope ratio this step / max), the velocity limits and the envelope's half-widths
        (inf: not clipped), the noise gains, the regressor Phi and the kernels' scalars. The
        step counters (guarded_steps, ...: properties) are entries of the layout.
        """
        lay, view = self._layout, self._view
        nv, n_par = int(lay[_NV]), int(lay[_NPAR])
        self._chi = view(_CHI, (6, n_par))
        self.chi_hat0, self.gamma_inv = self._chi[1], self._chi[2]
        self._gains_v = view(_GAINS, (4, nv))
        self._H = self._gains_v[2]
        self._vstate = view(_VSTATE, (11, nv))
        self._vc_prev, self._vc_dot, self._v_tilde, self._sigma, self._center = self._vstate[:5]
        self._noise = self._vstate[5:10]
        self._stats = view(_STATS, (4,))
        self._limits = view(_LIMITS, (2, nv))
        self._vlimit, self._limit = self._limits
        self._noise_gains = view(_NOISE_GAINS, (2,))
        self._Phi = view(_PHI, (nv, n_par))  # refilled every step
        self._scalars = view(_SCALARS, (3,))

    def _bind_regressor_views(self) -> None:
        """The regressor workspace's T, T_dot and the Pinocchio calls' inputs U as views of
        the step buffer, the calls' arguments bound to them (made once), and the gravity
        regressor's call with its q a view of the buffer (None: the centre needs none).
        """
        lay, view, ws = self._layout, self._view, self._regressor
        nq, nv = int(lay[_NQ]), int(lay[_NV])
        ws.TTd, ws.U = view(_TTD, (2, nq, nv)), view(_U, (3, nq))
        ws.T, ws.Td = ws.TTd
        self._U_rows = U0, U1, U2 = tuple(ws.U)
        args: tuple = ((ws.model, ws._data, U0, U1),
                       (ws._model_nog, ws._data_nog, U2, self._zeros_q), ())
        self._gravity_call = None
        gr = self._gravity_regressor
        if gr is not None:
            self._q_g = view(_QG, (gr.model.nq,))
            args = (*args[:2], (gr.model, gr.data, self._q_g, gr.zeros, gr.zeros))
            self._gravity_call = functools.partial(_REGRESSOR, *args[2])
        self._regressor_args = args

    def _view(self, block: int, shape: tuple[int, ...]) -> np.ndarray:
        """The view of the step buffer that holds ``block`` (one of the ``_CHI``... ids)."""
        o = int(self._layout[_OFFSETS + block])
        return self._ws_buffer[o : o + math.prod(shape)].reshape(shape)

    @property
    def _have_prev(self) -> bool:
        """Whether a previous command is known (else v_c_dot = 0 in the next step)."""
        return bool(self._layout[_HAVE_PREV])

    @_have_prev.setter
    def _have_prev(self, value: bool) -> None:
        self._layout[_HAVE_PREV] = bool(value)

    @property
    def _n_seen(self) -> int:
        """Velocity errors seen by the noise estimate (up to 2)."""
        return int(self._layout[_N_SEEN])

    @_n_seen.setter
    def _n_seen(self, value: int) -> None:
        self._layout[_N_SEEN] = value

    @property
    def guarded_steps(self) -> int:
        """Adaptation steps scaled down by the discrete-time guard (settable)."""
        return int(self._layout[_GUARDED_STEPS])

    @guarded_steps.setter
    def guarded_steps(self, value: int) -> None:
        self._layout[_GUARDED_STEPS] = value

    @property
    def saturated_steps(self) -> int:
        """Steps whose v_ref was clipped to the command envelope (settable)."""
        return int(self._layout[_SATURATED_STEPS])

    @saturated_steps.setter
    def saturated_steps(self, value: int) -> None:
        self._layout[_SATURATED_STEPS] = value

    @property
    def nonfinite_steps(self) -> int:
        """Steps whose raw v_ref was not finite (held at the centre; settable)."""
        return int(self._layout[_NONFINITE_STEPS])

    @nonfinite_steps.setter
    def nonfinite_steps(self, value: int) -> None:
        self._layout[_NONFINITE_STEPS] = value

    @property
    def at_bound(self) -> int:
        """Estimates at a bound of the box after the last step (settable)."""
        return int(self._layout[_AT_BOUND])

    @at_bound.setter
    def at_bound(self, value: int) -> None:
        self._layout[_AT_BOUND] = value

    @property
    def at_bound_steps(self) -> int:
        """Steps after which some estimate was at a bound (settable)."""
        return int(self._layout[_AT_BOUND_STEPS])

    @at_bound_steps.setter
    def at_bound_steps(self, value: int) -> None:
        self._layout[_AT_BOUND_STEPS] = value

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

    @property
    def lower(self) -> np.ndarray:
        """Lower bounds of the estimates, (n_params,) (the projection's box)."""
        return self._chi[3]

    @property
    def upper(self) -> np.ndarray:
        """Upper bounds of the estimates, (n_params,)."""
        return self._chi[4]

    @property
    def envelope_center(self) -> np.ndarray:
        """The last step's gravity-holding servo reference c (module doc), (nv,) (a view)."""
        return self._center

    @property
    def max_drift(self) -> float:
        """Largest ``|chi_hat_j - chi_hat0_j| / s_j`` since built or reset (s_j: the scale)."""
        return float(self._stats[0])

    @property
    def envelope_ratio(self) -> float:
        """The last step's ``max_i |v_ref_i - c_i| / limit_i`` (<= 1: within the envelope)."""
        return float(self._stats[2])

    @property
    def max_envelope_ratio(self) -> float:
        """The largest :attr:`envelope_ratio` since built or reset."""
        return float(self._stats[3])

    @property
    def velocity_noise(self) -> np.ndarray:
        """The estimated standard deviation of each input's velocity-error noise, (nv,)
        [units/s] (a view).
        """
        return self._noise[2]

    @property
    def dead_zone(self) -> np.ndarray:
        """The dead zone eq. 25 used in the last step, per input [units/s], (nv,) (a view)."""
        return self._noise[3]

    @property
    def velocity_error(self) -> np.ndarray:
        """The last step's velocity error ``v~ = v_c - v``, (nv,) (a view)."""
        return self._v_tilde

    def report(self, control_dt: float) -> dict:
        """What a run's summary reports of this layer (``adaptation.<robot>``): the largest
        relative drift, the time [s] any estimate spent at a bound (steps times
        ``control_dt``), the guarded and saturated steps, the largest envelope ratio, and the
        last step's largest estimated velocity-error noise and dead zone [units/s].
        """
        return {
            "max_relative_drift": self.max_drift,
            "at_bound_s": self.at_bound_steps * control_dt,
            "guarded_steps": self.guarded_steps,
            "saturated_steps": self.saturated_steps,
            "v_ref_envelope_ratio_max": self.max_envelope_ratio,
            "velocity_noise": float(self.velocity_noise.max()),
            "dead_zone": float(self.dead_zone.max()),
        }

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
        self._stats[:] = 0.0
        self.at_bound = 0
        self._noise[:4] = 0.0
        self._noise[3] = self._gains_v[3]
        self._n_seen = 0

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
        nd = np.ndarray
        shape_q, shape_v = self._shapes
        if not (type(q) is nd and q.dtype is F64 and q.shape == shape_q
                and type(v) is nd and v.dtype is F64 and v.shape == shape_v
                and type(v_c) is nd and v_c.dtype is F64 and v_c.shape == shape_v):
            q = kernel_vector(q, r.nq, "compensation: q")
            v = kernel_vector(v, r.nv, "compensation: v")
            v_c = kernel_vector(v_c, r.nv, "compensation: v_c")
        return self._step(q, v, v_c, dt, alpha, _empty(shape_v))

    def _step(self, q: np.ndarray, v: np.ndarray, v_c: np.ndarray, dt: float, alpha: float,
              v_ref: np.ndarray) -> np.ndarray:
        """:meth:`compute` on checked float64 vectors, into the float64 ``v_ref`` (nv,),
        returned; ``alpha`` is the v_c_dot filter's coefficient for ``dt``.
        """
        mode = self._mode
        if mode == "off":  # no model: the plain velocity limits
            self._center[:] = 0.0
            self._vc_prev[:] = v_c
            self._have_prev = True
            v_ref[:] = v_c
            if _clip_band(v_ref, self._center, self._limit):
                self.saturated_steps += 1
            _envelope_ratio(v_ref, self._center, self._vlimit, self._stats)
            return v_ref
        leak_to = self.gains.leak_to  # read at every step, like every gain
        if leak_to != "zero" and leak_to != "initial":
            self._leak_to_zero()  # the error
        # the error terms of eq. 20 and 25 and the regressor calls' inputs (U) in one kernel
        _begin_step(q, v, v_c, self._ws_buffer, dt, alpha)
        # the second kernel through its compiled entry point (no type dispatch) for a float dt
        # and a C-contiguous v_ref, else through Numba's dispatch
        self._finish_begun(q, dt, v_ref, type(dt) is float and v_ref.flags.c_contiguous)
        return v_ref

    def _finish_begun(self, q: np.ndarray, dt: float, v_ref: np.ndarray,
                      entry: bool = True) -> int:
        """The rest of :meth:`_step` for a step whose first kernel ran already (:meth:`_step`'s
        own, or the team's :func:`begin_steps` on this layer's buffer, with ``q``, the step's v
        and v_c, ``dt`` and :attr:`_alpha`): Pinocchio's regressors Y(q, U0, U1), Y(q, U2, 0)
        without gravity (RegressorWorkspace.torque_regressors) and, for the envelope's
        gravity-holding references c, the arm rows of Y(q, 0, 0) (the calls' other arguments
        made once), then the second kernel into the float64 ``v_ref`` (nv,); returns its status
        bits (``GUARDED``, ``SATURATED``, ``NONFINITE``, ``RATIO_NONFINITE``). For a mode other
        than ``"off"`` and a valid ``gains.leak_to`` (the caller checked both). ``entry``: the
        kernel's compiled entry point, whose argument types Pinocchio's arrays, a float ``dt``
        and a C-contiguous ``v_ref`` guarantee; else Numba's dispatch.
        """
        first, second, _ = self._regressor_args
        gravity = self._gravity_call
        return (self._finish if entry else _finish_step)(
            _REGRESSOR(first[0], first[1], q, first[2], first[3]),
            _REGRESSOR(second[0], second[1], q, second[2], second[3]),
            gravity() if gravity else _NO_REGRESSOR,
            v_ref, self._ws_buffer, dt,
            (self._mode == "adaptive") + 2 * (self.gains.leak_to == "zero"),
        )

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
def _clip_band(v_ref, center, limit) -> bool:
    """Clip v_ref into [center - limit, center + limit] in place (a non-finite entry becomes
    the centre); True when anything was clipped.
    """
    clipped = False
    for i in range(v_ref.shape[0]):
        lo = center[i] - limit[i]
        hi = center[i] + limit[i]
        if v_ref[i] > hi:
            v_ref[i] = hi
            clipped = True
        elif v_ref[i] < lo:
            v_ref[i] = lo
            clipped = True
        elif not math.isfinite(v_ref[i]):
            v_ref[i] = center[i]
            clipped = True
    return clipped


@jit
def _envelope_ratio(v_ref, center, vlimit, stats) -> None:
    """``max_i |v_ref_i - c_i| / limit_i`` into stats[2] and its running maximum into stats[3]."""
    worst = 0.0
    for i in range(v_ref.shape[0]):
        r = abs(v_ref[i] - center[i]) / vlimit[i]
        if r > worst:
            worst = r
    stats[2] = worst
    if worst > stats[3]:
        stats[3] = worst


@jit
def _envelope_center(Yg, cols, row0, nv_p, chi, H, center) -> None:
    """``c = H^-1 Gbar(q)`` from the gravity regressor at rest ``Yg`` (its rows from ``row0``
    on those of the arm's joints, ``cols`` its column of each of chi's inertial parameters,
    -1 for one whose column is zero in those rows) and the estimates clipped into the box
    (rows 0, 3, 4 of chi); zero for the platform's inputs.
    """
    nv = center.shape[0]
    for a in range(nv_p):
        center[a] = 0.0
    ni = cols.shape[0]
    for i in range(row0, Yg.shape[0]):
        acc = 0.0
        for p in range(ni):
            col = cols[p]
            if col < 0:
                continue
            x = chi[0, p]
            if x < chi[3, p]:
                x = chi[3, p]
            elif x > chi[4, p]:
                x = chi[4, p]
            acc += Yg[i, col] * x
        a = i - row0 + nv_p
        if a < nv:
            center[a] = acc / H[a]


#: the kernels' stand-in for the gravity regressor when the envelope needs no centre
_NO_REGRESSOR = np.zeros((1, 1))

#: status bits of ``_update``
GUARDED = 1
SATURATED = 2
NONFINITE = 4
#: ``_finish_step``'s status bit for a non-finite envelope ratio
RATIO_NONFINITE = 8
#: ``_finish_step`` returns the estimates at a bound in its status's bits from this one on
_AT_BOUND_SHIFT = 4
#: Pinocchio's joint torque regressor and NumPy's empty (looked up once)
_REGRESSOR = pin.computeJointTorqueRegressor
_empty = np.empty


@jit
def _update(Phi, chi, H, v_c, v_tilde, dead_zone, leak, leak_to_zero, adaptive, project, dt,
            step_gain, center, limit, v_ref, stats, w, acc) -> int:
    """``v_ref = Phi chi_hat`` (eq. 20) into v_ref, clipped to the envelope
    ``[center - limit, center + limit]``, then one Euler step of eq. 25 on chi_hat without the
    clipped inputs' terms (no windup) nor those within the dead zone, projected onto the box
    (rows of chi: chi_hat, chi_hat0, gamma^-1, lower, upper, scale).

    The discrete-time guard: one step changes v_ref by ``dt Phi gamma^-1 Phi^T H v~``; the
    gain of that map (bounded by ``dt sum_i H_i sum_j Phi_ij^2 gamma^-1_j``) is kept below
    ``step_gain``. ``stats``: the largest relative drift so far (updated), the estimates at a
    bound after this step (entries 0 and 1). Returns the status bits ``GUARDED``,
    ``SATURATED``, ``NONFINITE``.
    """
    nv, n_par = Phi.shape
    chi_hat, chi_hat0, gamma_inv = chi[0], chi[1], chi[2]
    lower, upper, scale = chi[3], chi[4], chi[5]
    status = 0
    finite = True
    gain = 0.0  # the guard's gain, summed in the same pass over Phi (used when adaptive)
    # two rows at a time (four independent sums: each still summed over j in order)
    i = 0
    while i + 1 < nv:
        r0, r1 = Phi[i], Phi[i + 1]
        acc0 = acc20 = acc1 = acc21 = 0.0
        for j in range(n_par):
            x, y, c, g = r0[j], r1[j], chi_hat[j], gamma_inv[j]
            acc0 += x * c
            acc20 += x * x * g
            acc1 += y * c
            acc21 += y * y * g
        v_ref[i] = acc0
        gain += H[i] * acc20
        v_ref[i + 1] = acc1
        gain += H[i + 1] * acc21
        if not (math.isfinite(acc0) and math.isfinite(acc1)):
            finite = False
        i += 2
    if i < nv:
        r0 = Phi[i]
        acc0 = acc20 = 0.0
        for j in range(n_par):
            x = r0[j]
            acc0 += x * chi_hat[j]
            acc20 += x * x * gamma_inv[j]
        v_ref[i] = acc0
        gain += H[i] * acc20
        if not math.isfinite(acc0):
            finite = False
    if not finite:
        status |= NONFINITE
    if _clip_band(v_ref, center, limit):
        status |= SATURATED
    if not adaptive:
        return status
    gain *= dt
    scale_step = step_gain / gain if gain > step_gain else 1.0
    if not math.isfinite(gain):
        scale_step = 0.0
    at_bound = 0
    drift = stats[0]
    # each input's weight H_i e_i, e the velocity error shrunk by the dead zone; zero for an
    # input clipped while its command is beyond the limit (no windup; clipped with the command
    # within it, the servo cannot hold the robot: a gravity estimate that is off, which
    # adaptation corrects); w is a scratch row of nv entries
    for i in range(nv):
        w[i] = 0.0
        if abs(v_ref[i] - center[i]) < limit[i] or abs(v_c[i]) < limit[i]:
            e = v_tilde[i]
            dz = dead_zone[i]
            if e > dz:
                w[i] = H[i] * (e - dz)
            elif e < -dz:
                w[i] = H[i] * (e + dz)
    # sum_i w_i Phi_ij for every j, row by row (the same sums in the same order as column by
    # column, over contiguous rows), into the scratch row acc (n_par entries)
    for j in range(n_par):
        acc[j] = 0.0
    for i in range(nv):
        wi = w[i]
        if wi != 0.0:
            row = Phi[i]
            for j in range(n_par):
                acc[j] += wi * row[j]
    for j in range(n_par):
        chi_dot = gamma_inv[j] * acc[j] * scale_step
        chi_dot -= leak * (chi_hat[j] if leak_to_zero else chi_hat[j] - chi_hat0[j])
        x = chi_hat[j] + chi_dot * dt
        if project:
            if x <= lower[j]:
                x = lower[j]
                at_bound += 1
            elif x >= upper[j]:
                x = upper[j]
                at_bound += 1
        chi_hat[j] = x
        acc[j] = abs(x - chi_hat0[j]) / scale[j]  # the relative drift, then its maximum
    for j in range(n_par):
        d = acc[j]
        if d > drift:
            drift = d
    stats[0] = drift
    stats[1] = at_bound
    if gain > step_gain:
        status |= GUARDED
    return status


@jit
def _error_terms_and_regressor_inputs(v, v_c, vstate, have_prev, alpha, dt, gains_v, code, q,
                                      L, TTd, U, n_seen, noise_gains) -> None:
    """``_error_terms`` (v_c_dot, v~, sigma of eq. 20), the noise-sized dead zone, then the
    inputs of the regressor's two Pinocchio calls
    (:func:`mobman.robots.dynamics.regressor_inputs`).
    """
    _error_terms(v, v_c, vstate[0], have_prev, vstate[1], alpha, dt, gains_v[0], gains_v[1],
                 vstate[2], vstate[3])
    _noise_dead_zone(vstate[2], vstate[5:10], n_seen, gains_v[3], noise_gains[0],
                     noise_gains[1])
    regressor_inputs(code, q, v, v_c, vstate[3], L, TTd[0], TTd[1], U)


@jit
def _noise_dead_zone(v_tilde, noise, n_seen, dead_zone, factor, rate) -> None:
    """Update each input's noise estimate s from the second difference of v~ and the dead
    zone ``d = max(dead_zone, factor (s - floor))`` (module doc). Rows of noise: v~ one and
    two steps back, s, d, floor.
    """
    prev1, prev2, s, d, floor = noise[0], noise[1], noise[2], noise[3], noise[4]
    for i in range(v_tilde.shape[0]):
        if n_seen >= 2:
            e = abs(v_tilde[i] - 2.0 * prev1[i] + prev2[i]) / _SECOND_DIFFERENCE_MEAN
            cap = 4.0 * s[i] + floor[i]
            if e > cap:
                e = cap
            s[i] += rate * (e - s[i])
        prev2[i] = prev1[i]
        prev1[i] = v_tilde[i]
        dz = factor * (s[i] - floor[i])
        d[i] = dz if dz > dead_zone[i] else dead_zone[i]


@jit
def _servo_reference_and_adaptation(TTd, Y1, Y2, Yg, gravity, cols, gcols, g_row0, nq_p, nv_p,
                                    v_c, vstate, gains_v, Phi, chi, leak, leak_to_zero, adaptive,
                                    project, dt, step_gain, limit, v_ref, stats, acc) -> int:
    """The envelope's centre from the gravity regressor Yg (when ``gravity``; its columns
    ``gcols``, its first arm row ``g_row0``: :func:`_envelope_center`; else the centre is left
    as it is), Phi from the Pinocchio regressors (eq. 21-22), then ``_update`` (eq. 20, 25).
    """
    H = gains_v[2]
    if gravity:
        _envelope_center(Yg, gcols, g_row0, nv_p, chi, H, vstate[4])
    regressor_reduce(TTd[0], Y1, Y2, cols, nq_p, nv_p, v_c, vstate[3], H, Phi)
    status = _update(Phi, chi, H, v_c, vstate[2], vstate[8], leak, leak_to_zero, adaptive, project,
                     dt, step_gain, vstate[4], limit[1], v_ref, stats, vstate[10], acc)
    _envelope_ratio(v_ref, vstate[4], limit[0], stats)
    return status


# ---------------------------------------------------------------------------- the packed step
# the step buffer's layout (int64, the buffer's first entries viewed as int64, so that a kernel
# takes the buffer alone): its own length, sizes, the platform's code, the step counters, flags, the
# gravity regressor's first arm row, first coordinate of q and size of its q, the layer's
# counters (guarded, saturated and non-finite steps, estimates at a bound, steps with an
# estimate at a bound), the offsets of
# the float64 buffer's blocks, then the regressor columns chi's inertial part holds and the
# gravity regressor's
(_NLAY, _NQ, _NV, _NPAR, _CODE, _NQ_P, _NV_P, _HAVE_PREV, _N_SEEN, _GRAVITY, _PROJECT, _G_ROW0,
 _G_Q0, _NQ_G, _GUARDED_STEPS, _SATURATED_STEPS, _NONFINITE_STEPS, _AT_BOUND,
 _AT_BOUND_STEPS) = range(19)
_OFFSETS = 19
# the blocks of the float64 buffer, in order: chi (6, n_params), the velocity state (11, nv),
# the gains (4, nv), the limits (2, nv), the statistics (4,), the noise gains (2,), Phi
# (nv, n_params), T and T_dot (2, nq, nv), the regressor calls' inputs U (3, nq), the
# scalars leak, step_gain, wheelbase (3,), the gravity regressor's q (at most nq), and the
# adaptation's scratch row (n_params,)
(_CHI, _VSTATE, _GAINS, _LIMITS, _STATS, _NOISE_GAINS, _PHI, _TTD, _U, _SCALARS, _QG,
 _ACC) = range(12)
_COLS = _OFFSETS + 12


def _step_buffers(nq: int, nv: int, n_par: int) -> tuple[np.ndarray, np.ndarray]:
    """The zeroed float64 buffer of :class:`DynamicCompensation`'s step and its int64 layout
    (a view of the buffer's first entries: :func:`_layout_of`).
    """
    sizes = (6 * n_par, 11 * nv, 4 * nv, 2 * nv, 4, 2, nv * n_par, 2 * nq * nv, 3 * nq, 3, nq,
             n_par)
    n_lay = _COLS + 2 * (n_par - 2 * nv)
    buf = np.zeros(n_lay + int(sum(sizes)))
    lay = buf[:n_lay].view(np.int64)
    lay[_NLAY], lay[_NQ], lay[_NV], lay[_NPAR] = n_lay, nq, nv, n_par
    lay[_OFFSETS : _OFFSETS + len(sizes)] = n_lay + np.concatenate(([0], np.cumsum(sizes)[:-1]))
    return buf, lay


@jit
def _layout_of(buf):
    """The int64 layout at the head of the step buffer (its first entry: its length)."""
    return buf[: buf[:1].view(np.int64)[0]].view(np.int64)


@jit
def _block(buf, lay, block, size):
    """The 1-D view of the step buffer's ``block`` (its first ``size`` entries)."""
    o = lay[_OFFSETS + block]
    return buf[o : o + size]


@jit
def _begin_step(q, v, v_c, buf, dt, alpha) -> None:
    """The first half of a compensation step on the packed buffers:
    :func:`_error_terms_and_regressor_inputs` and the gravity regressor's q; then a previous
    command is known and one more velocity error seen.
    """
    lay = _layout_of(buf)
    nq, nv = lay[_NQ], lay[_NV]
    if lay[_GRAVITY]:
        q0, qg = lay[_G_Q0], _block(buf, lay, _QG, lay[_NQ_G])
        for i in range(qg.shape[0]):
            qg[i] = q[q0 + i]
    vstate = _block(buf, lay, _VSTATE, 11 * nv).reshape((11, nv))
    gains_v = _block(buf, lay, _GAINS, 4 * nv).reshape((4, nv))
    TTd = _block(buf, lay, _TTD, 2 * nq * nv).reshape((2, nq, nv))
    U = _block(buf, lay, _U, 3 * nq).reshape((3, nq))
    noise_gains = _block(buf, lay, _NOISE_GAINS, 2)
    n_seen = lay[_N_SEEN]
    _error_terms_and_regressor_inputs(
        v, v_c, vstate, lay[_HAVE_PREV] != 0, alpha, dt, gains_v, lay[_CODE], q,
        _block(buf, lay, _SCALARS, 3)[2], TTd, U, n_seen, noise_gains,
    )
    lay[_HAVE_PREV] = 1
    if n_seen < 2:
        lay[_N_SEEN] = n_seen + 1


@jit
def begin_steps(Q, V, VC, block, spans, active, dt, alphas) -> None:
    """:func:`_begin_step` of every robot i with ``active[i]``, whose compensation's step
    buffer is ``block[spans[i, 0] : spans[i, 1]]`` (:meth:`DynamicCompensation._adopt`), on
    the first entries of its rows of the team's Q, V and VC (q, v, v_c), with the period
    ``dt`` [s] and its v_c_dot filter's coefficient ``alphas[i]``.
    """
    for i in range(Q.shape[0]):
        if active[i]:
            buf = block[spans[i, 0] : spans[i, 1]]
            lay = _layout_of(buf)
            nq, nv = lay[_NQ], lay[_NV]
            _begin_step(Q[i, :nq], V[i, :nv], VC[i, :nv], buf, dt, alphas[i])


@jit
def _finish_step(Y1, Y2, Yg, v_ref, buf, dt, flags) -> int:
    """The second half of a compensation step on the packed buffers, from Pinocchio's
    regressors: :func:`_servo_reference_and_adaptation` on the step's command (the one
    :func:`_begin_step` remembered; ``flags``: 1 adaptive, 2 leak to zero), then the layer's
    counters in the layout; returns its status bits (with ``RATIO_NONFINITE`` for a non-finite
    envelope ratio), with the number of estimates at a bound from bit ``_AT_BOUND_SHIFT`` on.
    """
    lay = _layout_of(buf)
    nq, nv, n_par = lay[_NQ], lay[_NV], lay[_NPAR]
    ni = n_par - 2 * nv
    scalars = _block(buf, lay, _SCALARS, 3)
    vstate = _block(buf, lay, _VSTATE, 11 * nv).reshape((11, nv))
    stats = _block(buf, lay, _STATS, 4)
    status = _servo_reference_and_adaptation(
        _block(buf, lay, _TTD, 2 * nq * nv).reshape((2, nq, nv)), Y1, Y2, Yg,
        lay[_GRAVITY] != 0, lay[_COLS : _COLS + ni], lay[_COLS + ni : _COLS + 2 * ni],
        lay[_G_ROW0], lay[_NQ_P], lay[_NV_P], vstate[0], vstate,
        _block(buf, lay, _GAINS, 4 * nv).reshape((4, nv)),
        _block(buf, lay, _PHI, nv * n_par).reshape((nv, n_par)),
        _block(buf, lay, _CHI, 6 * n_par).reshape((6, n_par)), scalars[0], (flags & 2) != 0,
        (flags & 1) != 0, lay[_PROJECT] != 0, dt, scalars[1],
        _block(buf, lay, _LIMITS, 2 * nv).reshape((2, nv)), v_ref, stats,
        _block(buf, lay, _ACC, n_par),
    )
    if status & GUARDED:
        lay[_GUARDED_STEPS] += 1
    if status & SATURATED:
        lay[_SATURATED_STEPS] += 1
    if status & NONFINITE:
        lay[_NONFINITE_STEPS] += 1
    at_bound = int(stats[1])
    lay[_AT_BOUND] = at_bound
    if at_bound:
        lay[_AT_BOUND_STEPS] += 1
    if not math.isfinite(stats[2]):
        status |= RATIO_NONFINITE
    return status | (at_bound << _AT_BOUND_SHIFT)
