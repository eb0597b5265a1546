"""The envelope supervisor between the controller and the robots.

Every servo reference is already clipped to the command envelope by the compensation layer
(:mod:`mobman.control.compensation`): no command beyond a velocity limit reaches a servo. The
supervisor watches what the loop does with them and, when a robot has clearly left the envelope
its controller was designed for, brings the whole team to a controlled stop:

- ``velocity``: a measured velocity beyond ``velocity_ratio`` times its limit for
  ``hold_s`` [s] (bursts add up: a step below the threshold takes back a third of its length);
- ``velocity_error``: ``|sat(v_c) - v|`` beyond ``velocity_error_ratio`` times the input's
  limit for ``velocity_error_hold_s`` [s], with the kinematic command saturated to the limits
  (the servo no longer follows what it can follow; a command beyond a limit is no failure);
- ``joint_limit``: a joint beyond its position limits by more than ``joint_limit_margin``
  [rad or m];
- ``estimates_at_bound``: more than ``at_bound_fraction`` of a robot's estimates held at a
  bound of the projection's box for ``at_bound_s`` [s];
- ``formation_error``: the formation error (eq. 6) beyond its value at the first step by more
  than ``error_m`` [m] (positions, lengths, heights) or ``error_rad`` [rad] (angles), so that a
  start far from the formation is not a failure while a divergence is;
- ``non_finite``: a servo reference that was not finite (held at the gravity reference);
- ``requested``: :meth:`EnvelopeSupervisor.request_stop` (a user's loop, a lost network link).

The controlled stop: from the step it trips, every robot's kinematic command ramps from its
measured velocity to zero in at most ``stop_time_s`` (each input at ``limit / stop_time_s``),
and each arm joint then holds the position the ramp brought it to (``v_c = ramp +
HOLD_GAIN (q_hold - q)``: with estimates of gravity that are off, a pure zero velocity command
would let the arm sag), through the compensation with its estimates reset to the initial ones
and adaptation frozen, inside the command envelope. The team is ``stopped`` once every
measured velocity is below ``rest_ratio`` of its limit, or ``3 stop_time_s`` after the trip.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from mobman._annotations import resolved_fields
from mobman.errors import ScenarioError
from mobman.jit import jit

__all__ = ["EnvelopeSettings", "EnvelopeState", "EnvelopeSupervisor"]

#: the quantities that trip the supervisor (``EnvelopeState.quantity``)
QUANTITIES = ("velocity", "velocity_error", "joint_limit", "estimates_at_bound",
              "formation_error", "non_finite", "requested")


@dataclass(frozen=True)
class EnvelopeSettings:
    """The supervisor's thresholds (module doc), ``[envelope]`` in a scenario."""

    enabled: bool = True
    velocity_ratio: float = 2.0
    hold_s: float = 0.25
    velocity_error_ratio: float = 1.0
    velocity_error_hold_s: float = 1.0
    joint_limit_margin: float = 0.1
    at_bound_fraction: float = 0.5
    at_bound_s: float = 5.0
    error_m: float = 1.0
    error_rad: float = 1.0
    stop_time_s: float = 1.0
    rest_ratio: float = 0.02

    def __post_init__(self) -> None:
        for name in ("velocity_ratio", "hold_s", "velocity_error_ratio",
                     "velocity_error_hold_s", "joint_limit_margin", "at_bound_s", "error_m",
                     "error_rad", "stop_time_s", "rest_ratio", "at_bound_fraction"):
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not (
                    math.isfinite(val) and val > 0 or val == math.inf):
                raise ScenarioError(f"envelope.{name}", f"must be a number > 0, got {val!r}")
        if self.velocity_ratio < 1.0:
            raise ScenarioError("envelope.velocity_ratio", f"must be >= 1 (a multiple of the "
                                f"limit), got {self.velocity_ratio}")
        if self.at_bound_fraction > 1.0:
            raise ScenarioError("envelope.at_bound_fraction",
                                f"must be in (0, 1], got {self.at_bound_fraction}")
        if self.rest_ratio >= 1.0:
            raise ScenarioError("envelope.rest_ratio", f"must be in (0, 1), got "
                                f"{self.rest_ratio}")


@resolved_fields
class EnvelopeState(NamedTuple):
    """The supervisor's state after a step.

    Attributes:
        status: ``"ok"``, ``"stopping"`` (the controlled stop is under way) or ``"stopped"``.
        reason: why it tripped, naming the robot, the joint and the quantity ("" while ok).
        robot: index of the robot that tripped it (-1: none, or a requested stop).
        joint: the input or joint's name ("" if none).
        quantity: one of ``QUANTITIES`` ("" while ok).
        t_trip: time of the trip [s] (nan while ok).

    """

    status: str
    reason: str
    robot: int
    joint: str
    quantity: str
    t_trip: float


_OK = EnvelopeState("ok", "", -1, "", "", math.nan)
#: gain of the arm joints' position hold during the controlled stop [1/s]
HOLD_GAIN = 2.0


class EnvelopeSupervisor:
    """Watches the team's loop against the envelope (module doc); one per team.

    Args:
        settings: :class:`EnvelopeSettings`.
        limits: per robot, its velocity limits (nv,).
        lower: per robot, its configuration's lower position limits (nq,) (-inf: none).
        upper: per robot, its configuration's upper position limits (nq,) (inf: none).
        input_names: per robot, a name for every mobility input (nv,).
        joint_names: per robot, a name for every configuration entry (nq,).
        n_params: per robot, the size of its parameter vector.
        labels: the robots' names.
        angle_mask: which entries of the structure variables r are angles (3n,).
        platform_sizes: per robot, ``(nq_p, nv_p)``: the platform's entries of q and v (the
            arm's follow, one each).

    """

    def __init__(self, settings: EnvelopeSettings, limits: list[np.ndarray],
                 lower: list[np.ndarray], upper: list[np.ndarray], input_names: list[list[str]],
                 joint_names: list[list[str]], n_params: list[int], labels: list[str],
                 angle_mask: np.ndarray, platform_sizes: list[tuple[int, int]]) -> None:
        self.settings = settings
        self.labels = list(labels)
        self._limits = [np.asarray(x, dtype=float) for x in limits]
        self._lower = [np.asarray(x, dtype=float) for x in lower]
        self._upper = [np.asarray(x, dtype=float) for x in upper]
        self._inputs = input_names
        self._joints = joint_names
        self._n_params = n_params
        self._angles = np.asarray(angle_mask, dtype=bool)
        #: the formation error's allowed growth per entry of r [m or rad]
        self._bound = np.where(self._angles, settings.error_rad, settings.error_m)
        self._platform = [(int(a), int(b)) for a, b in platform_sizes]
        self._hold: list[np.ndarray] | None = None
        n = len(limits)
        # the team's checks run as one kernel over rows padded to the largest robot
        nvs = [len(x) for x in self._limits]
        nqs = [len(x) for x in self._lower]
        nv_max, nq_max = max(nvs, default=0), max(nqs, default=0)
        m = len(self._bound)
        # the kernel's integers: the sizes (robots, largest nv and nq, entries of r), the
        # (quantity code, robot, entry) of a failed check, then every robot's nq, nv, number
        # of estimates at a bound and non-finite flag
        self._ints = np.zeros(8 + 4 * n, dtype=np.int64)
        self._ints[:4] = n, nv_max, nq_max, m
        self._trip_at = self._ints[4:7]
        self._ints[8 : 8 + n], self._ints[8 + n : 8 + 2 * n] = nqs, nvs
        # the kernel's numbers, views of one block (_check_team reads them in this order):
        # the velocity limits, the timers, the position limits, the estimates' times and
        # counts, the settings, the formation error's start and growth
        shapes = ((n, nv_max), (2, n, nv_max), (2, n, nq_max), (2, n), (7,), (2, m))
        self._F = np.zeros(sum(math.prod(sh) for sh in shapes))
        views, at = [], 0
        for sh in shapes:
            views.append(self._F[at : at + math.prod(sh)].reshape(sh))
            at += math.prod(sh)
        self._L, self._timers, self._LU, self._AB, self._thresholds, self._EB = views
        self._L[:] = np.inf
        self._LU[0], self._LU[1] = -np.inf, np.inf
        for i in range(n):
            self._L[i, : nvs[i]] = self._limits[i]
            self._LU[0, i, : nqs[i]] = self._lower[i]
            self._LU[1, i, : nqs[i]] = self._upper[i]
        # time beyond the ratio [s], velocity / error
        self._over_v = [self._timers[0, i, : nvs[i]] for i in range(n)]
        self._over_e = [self._timers[1, i, : nvs[i]] for i in range(n)]
        # per robot: the time with estimates at a bound [s], the number of estimates
        self._AB[1] = n_params
        self._at_bound_t = self._AB[0]
        # the formation error at the first step and its allowed growth, per entry of r
        self._EB[1] = self._bound
        self._thresholds_of: EnvelopeSettings | None = None
        #: the step's inputs as the checks read them: q (n, nq_max), v and v_c (n, nv_max),
        #: estimates at a bound and non-finite flags (n,); :meth:`check` fills them, a caller
        #: that fills them itself calls :meth:`check_filled`
        self.Q = np.zeros((n, nq_max))
        self.V = np.zeros((n, nv_max))
        self.VC = np.zeros((n, nv_max))
        self.at_bound = self._ints[8 + 2 * n : 8 + 3 * n]
        self.nonfinite = self._ints[8 + 3 * n :]  # 1: non-finite
        #: :attr:`at_bound` and then :attr:`nonfinite`, one block (2n,)
        self.flags = self._ints[8 + 2 * n :]
        #: row i of Q, V, VC as robot i's (nq,) and (nv,) views
        self.q_rows = [self.Q[i, : nqs[i]] for i in range(n)]
        self.v_rows = [self.V[i, : nvs[i]] for i in range(n)]
        self.vc_rows = [self.VC[i, : nvs[i]] for i in range(n)]
        self._e0: np.ndarray | None = None
        self.state = _OK
        self._stop_cmd: list[np.ndarray] | None = None
        self._rest_t = 0.0
        self.acted_steps = np.zeros(n, dtype=np.int64)  #: steps each robot was under the stop

    # ------------------------------------------------------------------ state
    @property
    def tripped(self) -> bool:
        """Whether the team is being (or has been) brought to a stop."""
        return self.state.status != "ok"

    def reset(self) -> None:
        """Back to ``ok`` with every timer zeroed."""
        self._timers[:] = 0.0
        self._at_bound_t[:] = 0.0
        self._e0 = None
        self.state = _OK
        self._stop_cmd = None
        self._hold = None
        self._rest_t = 0.0
        self.acted_steps[:] = 0

    def request_stop(self, reason: str, t: float = math.nan) -> None:
        """Bring the team to a controlled stop from the next step (a user's loop, a lost
        node); a stop already under way keeps its first reason.
        """
        if not self.tripped:
            self.state = EnvelopeState("stopping", f"stop requested: {reason}", -1, "",
                                       "requested", float(t))

    def _trip(self, t: float, robot: int, joint: str, quantity: str, what: str) -> None:
        label = self.labels[robot] if robot >= 0 else "the team"
        self.state = EnvelopeState(
            "stopping", f"envelope: {label} {joint + ' ' if joint else ''}{what} at "
            f"t = {t:.3f} s; the team was brought to a controlled stop", robot, joint, quantity,
            float(t))

    # ------------------------------------------------------------------ the checks
    def check(self, t: float, dt: float, qs: list[np.ndarray], vs: list[np.ndarray],
              v_cs: list[np.ndarray], at_bound: list[int], nonfinite: list[bool],
              r_tilde: np.ndarray) -> None:
        """One step's checks (module doc) on the measured ``qs``, ``vs``, the kinematic
        commands ``v_cs``, the estimates at a bound, the non-finite flags and the formation
        error; trips the supervisor at the first failure.
        """
        if self.tripped or not self.settings.enabled:
            return
        n = len(qs)
        if n > len(self.q_rows):
            raise ValueError(f"envelope check of {n} robots by a supervisor of "
                             f"{len(self.q_rows)}")
        q_rows, v_rows, vc_rows = self.q_rows, self.v_rows, self.vc_rows
        for i in range(n):
            q_rows[i][:] = qs[i]
            v_rows[i][:] = vs[i]
            vc_rows[i][:] = v_cs[i]
            self.at_bound[i] = at_bound[i]
            self.nonfinite[i] = nonfinite[i]
        self.check_filled(t, dt, n, r_tilde)

    def check_filled(self, t: float, dt: float, n: int, r_tilde: np.ndarray) -> None:
        """:meth:`check` on the first ``n`` robots' rows of :attr:`Q`, :attr:`V`,
        :attr:`VC`, :attr:`at_bound` and :attr:`nonfinite` as the caller filled them, and
        the formation error ``r_tilde`` (float64).
        """
        s = self.settings
        if self.state.status != "ok" or not s.enabled:  # tripped, or disabled
            return
        if self._e0 is None:
            self._EB[0] = np.abs(r_tilde)
            self._e0 = self._EB[0]
        if self._thresholds_of is not s:
            self._thresholds[:] = (s.velocity_ratio, s.hold_s, s.velocity_error_ratio,
                                   s.velocity_error_hold_s, s.joint_limit_margin,
                                   s.at_bound_fraction, s.at_bound_s)
            self._thresholds_of = s
        code = _check_team(n, self.Q, self.V, self.VC, self._F, dt, r_tilde, self._ints)
        if code != _PASS:
            out = self._trip_at
            self._report(t, code, int(out[1]), int(out[2]), r_tilde)

    def _report(self, t: float, code: int, i: int, j: int, r_tilde: np.ndarray) -> None:
        """Trip with the message of the check ``code`` failed by robot i's entry j."""
        s = self.settings
        if code == _NONFINITE:
            return self._trip(t, i, "", "non_finite",
                              "servo reference was not finite (held at its gravity "
                              "reference)")
        if code in (_VELOCITY, _VELOCITY_ERROR):
            lim = self._limits[i]
            v = self.v_rows[i]
            if code == _VELOCITY:
                return self._trip(t, i, self._inputs[i][j], "velocity",
                                  f"velocity {abs(v[j]) / lim[j]:.2f}x its limit "
                                  f"{lim[j]:g} (beyond {s.velocity_ratio:g}x for "
                                  f"{self._over_v[i][j]:.2f} s, envelope.velocity_ratio)")
            v_c = self.vc_rows[i]
            err = abs(min(max(v_c[j], -lim[j]), lim[j]) - v[j])
            return self._trip(t, i, self._inputs[i][j], "velocity_error",
                              f"velocity error {err / lim[j]:.2f}x its limit (beyond "
                              f"{s.velocity_error_ratio:g}x for {self._over_e[i][j]:.2f} s, "
                              "envelope.velocity_error_ratio)")
        if code == _JOINT_LIMIT:
            lo, hi = self._lower[i][j], self._upper[i][j]
            return self._trip(t, i, self._joints[i][j], "joint_limit",
                              f"position {self.q_rows[i][j]:.4f} outside its limits "
                              f"[{lo:.4f}, {hi:.4f}] by more than "
                              f"{s.joint_limit_margin:g} (envelope.joint_limit_margin)")
        if code == _AT_BOUND:
            return self._trip(t, i, "", "estimates_at_bound",
                              f"{int(self.at_bound[i])} of {self._n_params[i]} parameter "
                              f"estimates at a bound for {self._at_bound_t[i]:.1f} s "
                              "(envelope.at_bound_s)")
        k = j
        e = abs(float(r_tilde[k]))
        grown = e - float(self._e0[k])
        robot = -1 if k < 9 else (k - 9) // 3 + 3
        unit = "rad" if self._angles[k] else "m"
        field = "error_rad" if self._angles[k] else "error_m"
        self._trip(t, robot, "", "formation_error",
                   f"formation error {e:.3f} {unit} in r[{k}], {grown:.3f} {unit} "
                   f"beyond its start (envelope.{field})")

    # ------------------------------------------------------------------ the stop
    def stop_commands(self, dt: float, qs: list[np.ndarray],
                      vs: list[np.ndarray]) -> list[np.ndarray]:
        """The kinematic commands of the controlled stop for this step (module doc)."""
        s = self.settings
        if self._stop_cmd is None:
            self._stop_cmd = [np.clip(v, -lim, lim) for v, lim in
                              zip(vs, self._limits, strict=True)]
            self._hold = [q[nq_p:].copy() for q, (nq_p, _) in
                          zip(qs, self._platform, strict=True)]
        out = []
        for i, cmd in enumerate(self._stop_cmd):
            nq_p, nv_p = self._platform[i]
            _ramp_to_zero(cmd, self._limits[i], dt / s.stop_time_s)
            hold = self._hold[i]
            hold += dt * cmd[nv_p:]  # where the ramp takes the arm
            v_c = cmd.copy()
            v_c[nv_p:] += HOLD_GAIN * (hold - qs[i][nq_p:])
            np.clip(v_c, -self._limits[i], self._limits[i], out=v_c)
            out.append(v_c)
            self.acted_steps[i] += 1
        return out

    def update_rest(self, t: float, dt: float, vs: list[np.ndarray]) -> None:
        """Mark the team ``stopped`` once it is at rest (or the stop has taken too long)."""
        if self.state.status != "stopping":
            return
        s = self.settings
        rest = all(np.all(np.abs(v) <= s.rest_ratio * lim)
                   for v, lim in zip(vs, self._limits, strict=True))
        self._rest_t = self._rest_t + dt if rest else 0.0
        if math.isnan(self.state.t_trip):  # a requested stop: timed from its first step
            self.state = self.state._replace(t_trip=float(t))
        t_trip = self.state.t_trip
        if self._rest_t >= s.hold_s or t - t_trip >= 3.0 * s.stop_time_s:
            took = t - t_trip
            how = (f"at rest {took:.2f} s after the trip" if rest else
                   f"not at rest {took:.2f} s after the trip")
            self.state = self.state._replace(status="stopped",
                                             reason=f"{self.state.reason} ({how})")


#: the codes of :func:`_check_team`: all checks passed, or the first that failed
_PASS, _NONFINITE, _VELOCITY, _VELOCITY_ERROR, _JOINT_LIMIT, _AT_BOUND, _FORMATION = range(7)


@jit
def _check_team(n, Q, V, VC, F, dt, r_tilde, ints) -> int:
    """Every check of a step, robot by robot in order (module doc; a kinematic command with a
    non-finite entry counts as a non-finite servo reference), then the formation error;
    stops at the first failure (later robots' timers do not advance), whose code it
    returns with ``(code, robot, entry)`` in ``ints[4:7]``. ``ints``: the supervisor's
    robots, largest nv and nq and the entries of r, the failure, then every robot's nq, nv,
    estimates at a bound and non-finite flag; ``F``: the velocity limits, the timers, the
    lower and upper position limits, the times with estimates at a bound and the numbers of
    estimates, the settings (``velocity_ratio``, ``hold_s``, ``velocity_error_ratio``,
    ``velocity_error_hold_s``, ``joint_limit_margin``, ``at_bound_fraction``,
    ``at_bound_s``), the first step's formation error and its allowed growth, one after the
    other (:class:`EnvelopeSupervisor`).
    """
    m_r, nvm, nqm, m = ints[0], ints[1], ints[2], ints[3]
    out = ints[4:7]
    nq, nv = ints[8 : 8 + m_r], ints[8 + m_r : 8 + 2 * m_r]
    at_bound, nonfinite = ints[8 + 2 * m_r : 8 + 3 * m_r], ints[8 + 3 * m_r : 8 + 4 * m_r]
    at = 0
    L = F[at : at + m_r * nvm].reshape((m_r, nvm))
    at += m_r * nvm
    timers = F[at : at + 2 * m_r * nvm].reshape((2, m_r, nvm))
    at += 2 * m_r * nvm
    LU = F[at : at + 2 * m_r * nqm].reshape((2, m_r, nqm))
    at += 2 * m_r * nqm
    AB = F[at : at + 2 * m_r].reshape((2, m_r))
    at += 2 * m_r
    thresholds = F[at : at + 7]
    at += 7
    EB = F[at : at + 2 * m].reshape((2, m))
    LO, UP = LU[0], LU[1]
    at_bound_t, n_params = AB[0], AB[1]
    e0, bound = EB[0], EB[1]
    v_ratio, hold, e_ratio, e_hold = thresholds[0], thresholds[1], thresholds[2], thresholds[3]
    margin, ab_fraction, ab_s = thresholds[4], thresholds[5], thresholds[6]
    for i in range(n):
        a, b = nv[i], nq[i]
        out[1] = i
        out[2] = -1
        bad = nonfinite[i] != 0
        for j in range(a):
            if not math.isfinite(VC[i, j]):
                bad = True
        if bad:
            out[0] = _NONFINITE
            return _NONFINITE
        j = _timed_over(V[i, :a], L[i, :a], v_ratio, dt, timers[0, i, :a], hold)
        if j >= 0:
            out[0], out[2] = _VELOCITY, j
            return _VELOCITY
        j = _timed_error(VC[i, :a], V[i, :a], L[i, :a], e_ratio, dt, timers[1, i, :a], e_hold)
        if j >= 0:
            out[0], out[2] = _VELOCITY_ERROR, j
            return _VELOCITY_ERROR
        j = _beyond(Q[i, :b], LO[i, :b], UP[i, :b], margin)
        if j >= 0:
            out[0], out[2] = _JOINT_LIMIT, j
            return _JOINT_LIMIT
        if at_bound[i] > ab_fraction * n_params[i]:
            at_bound_t[i] += dt
            if at_bound_t[i] >= ab_s:
                out[0] = _AT_BOUND
                return _AT_BOUND
        else:
            at_bound_t[i] = 0.0
    # the formation error's growth: its first largest excess over the bound (NaN first)
    k = -1
    worst = -math.inf
    for m in range(r_tilde.shape[0]):
        x = (abs(r_tilde[m]) - e0[m]) - bound[m]
        if x != x:
            k = m
            break
        if x > worst or k < 0:
            worst = x
            k = m
    if k >= 0 and abs(r_tilde[k]) - e0[k] > bound[k]:
        out[0], out[1], out[2] = _FORMATION, -1, k
        return _FORMATION
    return _PASS


@jit
def _advance(timer, j, over, dt, hold) -> bool:
    """Entry j's time beyond its threshold: ``dt`` more when ``over``, else a third of ``dt``
    less (bursts add up, a single one fades); True once it reaches ``hold``.
    """
    if over:
        timer[j] += dt
        return timer[j] >= hold - 1e-12
    if timer[j] > 0.0:
        timer[j] = max(timer[j] - dt / 3.0, 0.0)
    return False


@jit
def _timed_over(x, limit, ratio, dt, timer, hold) -> int:
    """:func:`_advance` for every entry of ``|x| > ratio * limit``; the first entry whose time
    reaches ``hold``, or -1.
    """
    first = -1
    for j in range(x.shape[0]):
        if _advance(timer, j, abs(x[j]) > ratio * limit[j], dt, hold) and first < 0:
            first = j
    return first


@jit
def _timed_error(v_c, v, limit, ratio, dt, timer, hold) -> int:
    """:func:`_timed_over` on ``sat(v_c) - v``, v_c saturated to the limits."""
    first = -1
    for j in range(v.shape[0]):
        c = min(max(v_c[j], -limit[j]), limit[j])
        if _advance(timer, j, abs(c - v[j]) > ratio * limit[j], dt, hold) and first < 0:
            first = j
    return first


@jit
def _beyond(q, lower, upper, margin) -> int:
    """The first entry of q outside [lower - margin, upper + margin], or -1."""
    for j in range(q.shape[0]):
        if q[j] < lower[j] - margin or q[j] > upper[j] + margin:
            return j
    return -1


@jit
def _ramp_to_zero(cmd, limit, fraction) -> None:
    """Move every entry toward zero by ``fraction * limit`` (not past zero)."""
    for j in range(cmd.shape[0]):
        step = fraction * limit[j]
        if cmd[j] > step:
            cmd[j] -= step
        elif cmd[j] < -step:
            cmd[j] += step
        else:
            cmd[j] = 0.0
