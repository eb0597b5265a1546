"""Formation acquisition: from a start far from the desired formation, the team first moves
into it, then tracking of the planned trajectory starts.

At the first control step the actual structure variables ``r`` (eq. 4) are compared with the
plan's ``r_d(0)``. When an error exceeds ``position_threshold_m`` (positions and lengths) or
``angle_threshold_rad`` (psi, beta...), the desired formation is moved from ``r`` to ``r_d(0)``
in structure-variable space along a minimum-jerk profile:

    r_d(s) = r + p(s) (r_d(0) - r),   p(s) = 10 s^3 - 15 s^4 + 6 s^5,   s in [0, 1]

Each robot keeps its label's vertex: the prism turns, moves and changes its shape as one body
(``psi`` along its shorter way round), so no two vertices cross and the handedness is kept. The
profile lasts long enough that no entry changes faster than ``speed_m_s`` or ``rate_rad_s``
(the profile's peak rate is 15/8 of its mean), and that no robot's platform needs more than
``servo_speed_share`` of the speed its own servo holds
(:mod:`mobman.control.compensation.steady`): its end-effector's speed along the move plus the
formation's turn times its arm's reach (:func:`platform_speed_needs`; turning a long chain
moves its far vertices by the angle times their lever arm), nor turns faster than that share of
its turning rate. Then ``r_d(0)`` is held until every error is within ``settle_position_m``
and ``settle_angle_rad`` (or ``settle_timeout_s`` has passed), and the planned trajectory
starts from its time 0 (``tracking_from_s``).

The profile's clock runs at the safety governor's speed factor when there is one (the move
slows and waits like the trajectory). A start within the thresholds is left to the formation
controller (eq. 7): tracking starts at once.

A start in the mirror arrangement (every prism's handedness the opposite of the formation's)
cannot be reached in structure-variable space: turning a triangle over takes its three points
through a line. The team then first **unfolds** in end-effector space, like a page turned over
at its edge (:func:`unfold_waypoints`):

1. it grows about its centroid (every distance grows in proportion) until, along a chosen
   direction ``u``, any two end-effectors are at least their ``spacing`` apart;
2. every end-effector moves straight across to its mirror image in the hinge line: the line
   along ``u`` that touches the team's outermost end-effector. All paths are parallel (normal to
   ``u``), run outside the prism on the hinge's side and keep each pair's distance along ``u``;
   with a spacing of both footprints, both arms' reach and a margin, no two platforms can meet.

A start with only some prisms mirrored (a chain of four or more robots) grows in the same way
(along the direction ``u`` of the shortest move) and then, instead of turning over, moves each
robot that is on the wrong side of the line through its two anchor robots across it, normal to
``u`` (:func:`rearranged_normals`): the paths are parallel as in the turn-over, and each pair
keeps its spacing along ``u``. A car-like robot that moved across then faces along that move,
and cannot go sideways to it: alone, it drives on along an arc of twice its smallest turning
radius until it faces its end-effector's point at the plan's start (:func:`turn_legs`).

Each end-effector follows its straight segments with the minimum-jerk profile above, at most
``speed_m_s`` fast (and ``servo_speed_share`` of its robot's servo speed), and the velocity
reference ``x_d_dot + K1 tanh(K2 (x_d - x))`` (eq. 7 with the identity in place of ``J_F``).
The turned-over team has the right handedness and the start's shape; once it has reached its
points (``settle_position_m``, at most ``settle_timeout_s``), the move in structure-variable
space above brings it to ``r_d(0)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from mobman.checks import real_positive
from mobman.control.compensation.steady import SPEED_HEADROOM
from mobman.control.formation.controller import FormationCommand
from mobman.control.formation.kinematics import structure_variables, wrap_angle
from mobman.control.planning import PlanSample
from mobman.errors import FormationError, ScenarioError

__all__ = ["SERVO_SPEED_SHARE", "FormationAcquisition", "end_effector_path_m",
           "move_duration_s", "platform_speed_needs", "platform_turn_needs",
           "rearranged_normals", "turn_legs", "unfold_spacing", "unfold_waypoints"]

#: the minimum-jerk profile's peak rate over its mean rate
PEAK_RATE = 15.0 / 8.0
#: directions ``u`` tried for the hinge line (over half a turn)
HINGE_DIRECTIONS = 360
#: share of each robot's steady servo speed (and turning rate) the move may need: the same
#: headroom the checks before a run leave a planned motion, for the kinematic law (and eq. 7's
#: correction, the safety filter's and avoidance's changes) to correct errors with
SERVO_SPEED_SHARE = 1.0 - SPEED_HEADROOM


def move_duration_s(full_speed_s: float) -> float:
    """The duration [s] of a move that would take ``full_speed_s`` [s] at its top rate all
    along: the minimum-jerk profile's peak rate is ``PEAK_RATE`` times its mean.
    """
    return PEAK_RATE * full_speed_s


def _min_jerk(s: float) -> tuple[float, float]:
    """The minimum-jerk profile p(s) and dp/ds on s in [0, 1]."""
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s)), 30.0 * s * s * (1.0 - s) ** 2


#: samples of the move in structure variables over which the end-effectors' speeds are found
PATH_SAMPLES = 100


def _path_points(inverse: Callable[[np.ndarray], np.ndarray], r0: np.ndarray,
                 delta: np.ndarray, angles: np.ndarray, ps: list[float]) -> np.ndarray:
    """The end-effectors' horizontal positions (len(ps), n, 2) [m] at the points
    ``r0 + p delta`` of the move in structure variables, one per ``p`` of ``ps`` (angles
    wrapped; ``inverse``: r -> x (3n,)).
    """
    out = []
    for p in ps:
        r = r0 + p * delta
        r[angles] = wrap_angle(r[angles])
        out.append(np.asarray(inverse(r), dtype=float).reshape(-1, 3)[:, :2])
    return np.array(out)


def _uniform() -> list[float]:
    """``k / PATH_SAMPLES`` for k = 0 ... PATH_SAMPLES."""
    return [k / PATH_SAMPLES for k in range(PATH_SAMPLES + 1)]


def end_effector_path_m(inverse: Callable[[np.ndarray], np.ndarray], r0: np.ndarray,
                        delta: np.ndarray, angles: np.ndarray) -> float:
    """The largest ``|d x_i / d p|`` [m] of any end-effector i (horizontal) along the move
    ``r(p) = r0 + p delta`` in structure variables, p in [0, 1] (``inverse``: r -> x (3n,),
    angles wrapped), over :data:`PATH_SAMPLES` chords: the distance an end-effector would
    cover at its fastest rate all along. Turning a long chain of prisms moves its far vertices
    by the angle times their lever arm, not by the angle.
    """
    x = _path_points(inverse, r0, delta, angles, _uniform())
    return float(np.max(np.linalg.norm(np.diff(x, axis=0), axis=2))) * PATH_SAMPLES


def platform_speed_needs(inverse: Callable[[np.ndarray], np.ndarray], r0: np.ndarray,
                         delta: np.ndarray, angles: np.ndarray,
                         reach_m: np.ndarray) -> np.ndarray:
    """The platform speed [m] each robot needs at most along the minimum-jerk move
    ``r(p(s)) = r0 + p(s) delta`` in structure variables, per unit of ``1 / T`` (the move's
    duration [s]): ``max_s |d x_i / d s| + reach_i |d psi / d s|``, robot i's end-effector
    speed (horizontal) plus the formation's turn carrying its platform around the
    end-effector at its arm's horizontal reach ``reach_m`` (n,) [m] (the upper bound the
    checks before a run use), over :data:`PATH_SAMPLES` chords of the profile's time
    (``inverse``: r -> x (3n,), ``angles``: the angle entries' mask, ``delta`` wrapped).
    Turning a long chain moves its far vertices by the angle times their lever arm.
    """
    reach = np.asarray(reach_m, dtype=float)
    ps = [_min_jerk(s)[0] for s in _uniform()]
    x = _path_points(inverse, r0, delta, angles, ps)
    turn = abs(float(delta[2])) * np.diff(ps)  # the formation's turn over each chord [rad]
    chords = np.linalg.norm(np.diff(x, axis=0), axis=2) + reach[None, :] * turn[:, None]
    return np.max(chords * PATH_SAMPLES, axis=0, initial=0.0)


def platform_turn_needs(inverse: Callable[[np.ndarray], np.ndarray], r0: np.ndarray,
                        delta: np.ndarray, angles: np.ndarray,
                        headings_rad: np.ndarray) -> np.ndarray:
    """The turn [rad] a platform that cannot move sideways (unicycle, car-like) needs along the
    move ``r0 + p delta`` in structure variables: to carry its end-effector, its heading
    (``headings_rad`` (n,) now) turns to the direction of the end-effector's path (either way
    along it: it may drive backward) and then follows the path's turns, over
    :data:`PATH_SAMPLES` chords. Spread over the move like an angle entry, the turn ``Theta``
    asks at most ``PEAK_RATE Theta / T`` of the platform; a sharp bend of the path, where the
    end-effector moves slowly, is the arm's to take.
    """
    headings = np.asarray(headings_rad, dtype=float)
    chords = np.diff(_path_points(inverse, r0, delta, angles, _uniform()), axis=0)
    need = np.zeros(headings.shape[0])
    for i in range(need.shape[0]):
        c = chords[:, i]
        c = c[np.linalg.norm(c, axis=1) > 1e-12]
        if c.shape[0] == 0:
            continue
        phi = np.arctan2(c[:, 1], c[:, 0])
        turns = np.abs(wrap_angle(np.concatenate([[phi[0] - headings[i]], np.diff(phi)])))
        need[i] = float(np.sum(np.minimum(turns, math.pi - turns)))  # backward: pi - turn
    return need


def unfold_spacing(radii: np.ndarray, reach: np.ndarray, margin: float) -> np.ndarray:
    """The distance [m] two end-effectors keep along the hinge while the team turns over:
    ``S_ij = r_i + r_j + reach_i + reach_j + margin`` (footprint radii and the horizontal
    distances from the platforms to their end-effectors [m]), so that no two platforms meet
    whatever their headings.
    """
    radii = np.asarray(radii, dtype=float)
    reach = np.asarray(reach, dtype=float)
    return radii[:, None] + radii[None, :] + reach[:, None] + reach[None, :] + float(margin)


def unfold_waypoints(points: np.ndarray, spacing: np.ndarray, toward: np.ndarray,
                     hand: tuple[int, ...] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The unfolding's two waypoints (module doc) of end-effectors ``points`` (n, 2 or 3) [m].

    Args:
        points: the end-effector positions now (heights, if given, are kept).
        spacing: (n, n) the distance [m] each pair keeps along the hinge
            (:func:`unfold_spacing`).
        toward: a point (x, y) [m]: of the two hinge lines, the one that turns the team
            toward it (the plan's start).
        hand: the formation's handedness, one sign per prism (None: the opposite of every
            prism of ``points``, the mirror arrangement). When only some prisms of
            ``points`` have the wrong one, the robots are moved across instead of mirrored
            (:func:`rearranged_normals`).

    Returns:
        ``(grown, turned)``: the points after growing about their centroid, and after turning
        over at the hinge (or moving across), both shaped like ``points``.

    """
    P = np.array(points, dtype=float)
    xy = P[:, :2]
    n = xy.shape[0]
    iu = np.triu_indices(n, 1)
    c = xy.mean(axis=0)
    partial = False
    if hand is not None:
        _, signs = structure_variables(np.ascontiguousarray(
            P if P.shape[1] == 3 else np.column_stack([P, np.zeros(n)])))
        partial = any(int(a) != -int(b) for a, b in zip(signs, hand, strict=True))
    offset = 0.5 * float(np.min(spacing[iu]))
    best_k, best_u, best_cost = math.inf, np.array([1.0, 0.0]), math.inf
    for a in np.linspace(0.0, math.pi, HINGE_DIRECTIONS, endpoint=False):
        u = np.array([math.cos(a), math.sin(a)])
        proj = xy @ u
        sep = np.abs(proj[:, None] - proj[None, :])[iu]
        if np.any(sep <= 1e-9):
            continue
        k = float(np.max(spacing[iu] / sep))
        if partial:  # the direction of the shortest move: growing, then moving across
            g = c + max(k, 1.0) * (xy - c)
            nrm = np.array([-u[1], u[0]])
            d = (g - c) @ nrm
            d_new = rearranged_normals((g - c) @ u, d, hand, offset)
            cost = float(np.max(np.linalg.norm(g - xy, axis=1))
                         + np.max(np.abs(d_new - d)))
        else:  # the direction of the least growth
            cost = k
        if cost < best_cost:
            best_k, best_u, best_cost = k, u, cost
    if not math.isfinite(best_k):  # every point on one line: the formation is flat
        raise FormationError("formation acquisition: the end-effectors are collinear")
    grown = P.copy()
    grown[:, :2] = c + max(best_k, 1.0) * (xy - c)
    nrm = np.array([-best_u[1], best_u[0]])
    d = (grown[:, :2] - c) @ nrm
    if partial:
        d_new = rearranged_normals((grown[:, :2] - c) @ best_u, d, hand, offset)
        moved = grown.copy()
        moved[:, :2] += np.outer(d_new - d, nrm)
        return grown, moved
    toward = np.asarray(toward, dtype=float)[:2]
    options = []
    for hinge in (float(d.max()), float(d.min())):
        turned = grown.copy()
        turned[:, :2] += np.outer(2.0 * (hinge - d), nrm)
        options.append((float(np.linalg.norm(turned[:, :2].mean(axis=0) - toward)), turned))
    return grown, min(options, key=lambda o: o[0])[1]


def turn_legs(grown: np.ndarray, moved: np.ndarray, targets: np.ndarray,
              radii_m: np.ndarray, spacing: np.ndarray,
              hand: tuple[int, ...]) -> list[np.ndarray]:
    """Waypoints after the move across that turn each car-like robot toward its target.

    A car-like platform moves its end-effector across along its heading, and then faces
    along that move, often across the way the move in structure variables takes its
    end-effector next (sideways to its heading, which it cannot follow). Robot ``k`` with a
    turning radius ``radii_m[k] > 0`` [m] that moved across (its ``moved`` point differs
    from its ``grown`` one) drives on, alone, along an arc of that radius that leaves the
    move across's line tangentially and ends where its tangent points at ``targets[k]`` (its
    end-effector's point at the plan's start, (n, 2 or 3) [m]), in chords of at most
    22.5 degrees. The arc is taken only when every chord point keeps the robot's spacing to
    every other end-effector and every prism's handedness stays ``hand``.

    Returns:
        the extra waypoints, each (n, 3) like ``moved`` (empty when no robot turns).

    """
    legs: list[np.ndarray] = []
    last = np.array(moved, dtype=float)
    n = last.shape[0]
    for k in range(n):
        R = float(radii_m[k])
        step = last[k, :2] - grown[k, :2]
        if R <= 0.0 or float(np.linalg.norm(step)) <= 1e-9:
            continue
        v = step / np.linalg.norm(step)
        m, t = last[k, :2], np.asarray(targets[k], dtype=float)[:2]
        side = 1.0 if v[0] * (t - m)[1] - v[1] * (t - m)[0] >= 0.0 else -1.0
        c = m + side * R * np.array([-v[1], v[0]])
        D = float(np.linalg.norm(t - c))
        if D <= R * (1.0 + 1e-6):
            continue
        base = math.atan2(t[1] - c[1], t[0] - c[0])
        half = math.acos(R / D)
        end = None
        for phi in (base + half, base - half):
            p = c + R * np.array([math.cos(phi), math.sin(phi)])
            vel = side * np.array([-(p - c)[1], (p - c)[0]])
            if vel @ (t - p) > 0.0:
                end = phi
        if end is None:
            continue
        phi0 = math.atan2(m[1] - c[1], m[0] - c[0])
        sweep = (end - phi0) % (2.0 * math.pi) if side > 0 else -((phi0 - end) % (2.0 * math.pi))
        chords = max(1, math.ceil(abs(sweep) / (math.pi / 8.0)))
        pts = []
        ok = True
        for i in range(1, chords + 1):
            phi = phi0 + sweep * i / chords
            w = last.copy()
            w[k, :2] = c + R * np.array([math.cos(phi), math.sin(phi)])
            gaps = np.linalg.norm(w[:, :2] - w[k, :2], axis=1)
            _, signs = structure_variables(np.ascontiguousarray(
                np.column_stack([w[:, :2], np.zeros(n)])))
            if (any(gaps[j] < spacing[k, j] for j in range(n) if j != k)
                    or tuple(int(x) for x in signs) != tuple(hand)):
                ok = False
                break
            pts.append(w)
        if ok:
            legs.extend(pts)
            last = pts[-1]
    return legs


def rearranged_normals(along: np.ndarray, normal: np.ndarray, hand: tuple[int, ...],
                       offset_m: float) -> np.ndarray:
    """New coordinates normal to the hinge for points whose coordinates ``along`` it are kept,
    so that every prism has the handedness ``hand`` (one sign per prism; robot ``k >= 2`` and
    its anchors ``k - 2``, ``k - 1``, 0-based). Robot by robot along the chain, a robot on the
    right side of the line through its anchors (as they now are) stays where it is; one on the
    wrong side moves across that line, along the normal, to ``offset_m`` [m] beyond it (no flat
    prism). The anchors' coordinates along the hinge differ (the grown team's spacing), so
    every line crosses the normal direction.
    """
    s = np.asarray(along, dtype=float)
    d = np.array(normal, dtype=float)
    for k in range(2, s.shape[0]):
        a, b = k - 2, k - 1
        ds = s[b] - s[a]
        line = d[a] + (d[b] - d[a]) * (s[k] - s[a]) / ds  # the anchors' line at s_k
        want = hand[k - 2] * (1.0 if ds > 0 else -1.0)  # the side of d_k - line it needs
        off = d[k] - line
        if off * want <= 0.0:
            d[k] = line + want * offset_m
    return d


class FormationAcquisition:
    """Moves the desired formation from the team's start into the plan's start (module doc).

    Args:
        position_threshold_m: a start with a position or length error above this [m] ...
        angle_threshold_rad: ... or an angle error above this [rad] is acquired first.
        speed_m_s: fastest change of a position or length during the move [m/s].
        rate_rad_s: fastest change of an angle during the move [rad/s].
        settle_position_m: position error [m] ...
        settle_angle_rad: ... and angle error [rad] within which tracking starts.
        settle_timeout_s: tracking starts at the latest this long after the move [s].
        servo_speed_share: the share of each robot's steady servo speed and turning rate
            (:mod:`mobman.control.compensation.steady`) the moves may need, in (0, 1]; None:
            only ``speed_m_s`` and ``rate_rad_s`` bound them. Used when :meth:`begin` and
            :meth:`begin_unfold` are given the robots' speeds (:class:`TeamController
            <mobman.control.team.TeamController>` gives them).

    """

    def __init__(self, position_threshold_m: float = 1.0, angle_threshold_rad: float = 1.0,
                 speed_m_s: float = 0.3, rate_rad_s: float = 0.3,
                 settle_position_m: float = 0.05, settle_angle_rad: float = 0.05,
                 settle_timeout_s: float = 20.0,
                 servo_speed_share: float | None = SERVO_SPEED_SHARE) -> None:
        self.position_threshold_m = real_positive("position_threshold_m", position_threshold_m)
        self.angle_threshold_rad = real_positive("angle_threshold_rad", angle_threshold_rad)
        self.speed_m_s = real_positive("speed_m_s", speed_m_s)
        self.rate_rad_s = real_positive("rate_rad_s", rate_rad_s)
        self.settle_position_m = real_positive("settle_position_m", settle_position_m)
        self.settle_angle_rad = real_positive("settle_angle_rad", settle_angle_rad)
        self.settle_timeout_s = real_positive("settle_timeout_s", settle_timeout_s)
        if servo_speed_share is not None:
            servo_speed_share = real_positive("servo_speed_share", servo_speed_share)
            if servo_speed_share > 1.0:
                raise ScenarioError("servo_speed_share", "must be at most 1 (the whole of "
                                    f"what the servos hold), got {servo_speed_share!r}")
        self.servo_speed_share = servo_speed_share
        self.reset()

    def reset(self) -> None:
        """Before the first step again: nothing decided."""
        self.started = False  #: the first step has decided whether to acquire
        self.active = False  #: the team is being moved into the formation
        #: the time tracking started [s] (None: not yet; the first step's time when no
        #: acquisition was needed)
        self.tracking_from_s: float | None = None
        self._r0 = self._delta = None
        self._T = 0.0
        self._s = 0.0  # the profile's clock [s]
        self._held = 0.0  # time at r_d(0) after the move [s]
        self._t0 = self._t_last = 0.0
        self._moved = False  # a move was needed
        #: the team is turning over in end-effector space (module doc)
        self.unfolding = False
        #: the unfolding is done: the move in structure variables starts at the next step
        self.unfolded = False
        self._legs: list[np.ndarray] = []
        self._leg_T: list[float] = []
        self._leg = 0
        self._r_d_prev: np.ndarray | None = None

    def begin_unfold(self, t: float, points: np.ndarray, spacing: np.ndarray,
                     toward: np.ndarray, hand: tuple[int, ...] | None = None,
                     targets: np.ndarray | None = None,
                     turning_radii_m: np.ndarray | None = None,
                     servo_speeds_m_s: np.ndarray | None = None) -> None:
        """At the first step, for a start in the mirror arrangement: turn the team over first
        (module doc); ``points`` (n, 3) the end-effectors [m], ``spacing`` and ``toward`` as
        in :func:`unfold_waypoints`; ``hand``: the formation's handedness (None: the mirror
        of the start's, every prism turned over); ``targets`` (n, 3) the end-effectors'
        points at the plan's start [m] and ``turning_radii_m`` (n,) the radii the car-like
        robots turn on after moving across (0: not car-like; :func:`turn_legs`);
        ``servo_speeds_m_s`` (n,) the platform speeds the robots' servos hold [m/s]: each
        leg also lasts long enough that no end-effector needs more than ``servo_speed_share``
        of its robot's.
        """
        P = np.array(points, dtype=float).reshape(-1, 3)
        grown, turned = unfold_waypoints(P, spacing, toward, hand)
        self.started = self.active = self.unfolding = self._moved = True
        self.unfolded = False
        self._t0 = self._t_last = float(t)
        self._legs = [P, grown, turned]
        if targets is not None and turning_radii_m is not None and hand is not None:
            self._legs += turn_legs(grown, turned, targets, turning_radii_m, spacing, hand)
        share = self.servo_speed_share
        self._leg_T = []
        for a, b in zip(self._legs[:-1], self._legs[1:], strict=True):
            path = np.linalg.norm(b[:, :2] - a[:, :2], axis=1)  # each end-effector's [m]
            T = PEAK_RATE * float(np.max(path)) / self.speed_m_s
            if servo_speeds_m_s is not None and share is not None:  # its own servo's share
                top = share * np.asarray(servo_speeds_m_s, dtype=float).reshape(path.shape)
                T = max(T, PEAK_RATE * float(np.max(path / top)))
            self._leg_T.append(T)
        self._leg = 0
        self._s = 0.0
        self._held = 0.0
        self._r_d_prev = None

    @property
    def started_at_s(self) -> float:
        """The time of the first step [s]: the plan's start is its sample there."""
        return self._t0

    @property
    def waypoints(self) -> list[np.ndarray]:
        """The unfolding's end-effector waypoints (start, grown, turned over), each (n, 3) [m];
        empty when the team does not unfold.
        """
        return [w.copy() for w in self._legs]

    def unfold_command(self, sigma: float, dt: float, x: np.ndarray, k1: float, k2: float,
                       hand: tuple[int, ...],
                       angles: np.ndarray) -> tuple[PlanSample, FormationCommand]:
        """One step of the unfolding: advance the clock by ``sigma * dt`` and give every
        end-effector its point and velocity reference ``x_d_dot + k1 tanh(k2 (x_d - x))``
        (``x`` the end-effectors (3n,) [m], ``k1`` [m/s], ``k2`` [1/m]). ``hand``: the
        formation's handedness, reached when the turned-over points are held; ``angles``: the
        angle entries' mask of r.

        Returns the desired structure variables of the points (their rates by finite
        difference) and the command in the formation controller's terms.
        """
        legs, Ts = self._legs, self._leg_T
        self._s += sigma * dt
        while self._leg < len(Ts) and self._s >= Ts[self._leg]:
            self._s -= Ts[self._leg]
            self._leg += 1
        if self._leg < len(Ts):
            a, b, T = legs[self._leg], legs[self._leg + 1], Ts[self._leg]
            p, dp = _min_jerk(self._s / T)
            pts = a + p * (b - a)
            vel = (dp * sigma / T) * (b - a)
        else:
            self._s = 0.0
            pts, vel = legs[-1].copy(), np.zeros_like(legs[-1])
        P = np.asarray(x, dtype=float).reshape(-1, 3)
        err = pts - P
        x_d_dot = (vel + k1 * np.tanh(k2 * err)).ravel()
        r, signs = structure_variables(np.ascontiguousarray(P))
        r_d, _ = structure_variables(np.ascontiguousarray(pts))
        r_tilde = r_d - r
        r_tilde[angles] = wrap_angle(r_tilde[angles])
        if self._r_d_prev is None or dt <= 0.0:
            r_d_dot = np.zeros_like(r_d)
        else:
            r_d_dot = r_d - self._r_d_prev
            r_d_dot[angles] = wrap_angle(r_d_dot[angles])
            r_d_dot /= dt
        self._r_d_prev = r_d
        if self._leg >= len(Ts):  # at the turned-over points: wait until they are reached
            self._held += dt
            near = float(np.max(np.linalg.norm(err[:, :2], axis=1))) <= self.settle_position_m
            right = tuple(int(v) for v in signs) == tuple(hand)
            if right and (near or self._held >= self.settle_timeout_s):
                self.unfolding = False
                self.unfolded = True
        cmd = FormationCommand(r, r_tilde, r_d_dot, pts.ravel(), x_d_dot)
        return PlanSample(r_d, r_d_dot), cmd

    def begin(self, t: float, r: np.ndarray, r_d0: np.ndarray, angles: np.ndarray,
              inverse: Callable[[np.ndarray], np.ndarray] | None = None,
              servo_speeds_m_s: np.ndarray | None = None,
              servo_rates_rad_s: np.ndarray | None = None,
              reach_m: np.ndarray | None = None,
              headings_rad: np.ndarray | None = None,
              nonholonomic: np.ndarray | None = None) -> bool:
        """At the first step: acquire when the start ``r`` is beyond the thresholds from the
        plan's ``r_d0`` (``angles``: the angle entries' mask); returns ``active``.

        ``inverse``: the formation's ``r -> x`` (eq. 5's f^-1, the end-effectors (3n,) [m]).
        Given with the robots' ``servo_speeds_m_s`` (n,) [m/s], the platform speeds their
        servos hold, the move also lasts long enough that no robot's platform needs more than
        ``servo_speed_share`` of its own (:func:`platform_speed_needs`, with the arms'
        horizontal reach ``reach_m`` (n,) [m], 0 if not given), and with
        ``servo_rates_rad_s`` (n,) [rad/s], that the formation does not turn faster than that
        share of any platform's turning rate; with the platforms' ``headings_rad`` (n,) [rad]
        too, that no platform flagged in ``nonholonomic`` (n,) (it cannot move sideways) needs
        to turn faster than that share of its own to point along its end-effector's path and
        follow it (:func:`platform_turn_needs`). Given alone, no end-effector moves faster than
        ``speed_m_s`` (:func:`end_effector_path_m`).
        """
        self.started = True
        after_unfold = self.unfolded
        self.unfolded = False
        delta = np.asarray(r_d0, dtype=float) - np.asarray(r, dtype=float)
        delta[angles] = wrap_angle(delta[angles])
        pos = float(np.max(np.abs(delta[~angles]), initial=0.0))
        ang = float(np.max(np.abs(delta[angles]), initial=0.0))
        if (pos <= self.position_threshold_m and ang <= self.angle_threshold_rad
                and not after_unfold):
            self.tracking_from_s = float(t)
            return False
        self.active = self._moved = True
        if not after_unfold:
            self._t0 = float(t)
        self._t_last = float(t)
        self._r0 = np.array(r, dtype=float)
        self._delta = delta
        self._angles = np.asarray(angles, dtype=bool)
        full = max(pos / self.speed_m_s, ang / self.rate_rad_s)
        T = move_duration_s(full)
        if servo_speeds_m_s is not None:  # the robots' own servos (none: the entries' bounds)
            if inverse is not None and self.servo_speed_share is not None:
                T = max(T, self._servo_bound_s(inverse, delta, servo_speeds_m_s,
                                               servo_rates_rad_s, reach_m, headings_rad,
                                               nonholonomic))
        elif inverse is not None:
            T = max(T, move_duration_s(end_effector_path_m(inverse, self._r0, delta,
                                                            self._angles) / self.speed_m_s))
        self._T = max(T, 1e-9)
        self._s = 0.0
        self._held = 0.0
        return True

    def _servo_bound_s(self, inverse: Callable[[np.ndarray], np.ndarray], delta: np.ndarray,
                       speeds: np.ndarray, rates: np.ndarray | None,
                       reach_m: np.ndarray | None, headings: np.ndarray | None = None,
                       nonholonomic: np.ndarray | None = None) -> float:
        """The shortest duration [s] of the move ``delta`` from ``self._r0`` within
        ``servo_speed_share`` of every robot's servo speed (and turning rate) (:meth:`begin`).
        """
        share = self.servo_speed_share
        n = self._r0.shape[0] // 3
        top = share * np.asarray(speeds, dtype=float).reshape(n)
        reach = np.zeros(n) if reach_m is None else np.asarray(reach_m, dtype=float)
        need = platform_speed_needs(inverse, self._r0, delta, self._angles, reach)
        T = float(np.max(need / top))
        if rates is not None:
            rates = share * np.asarray(rates, dtype=float).reshape(n)
            T = max(T, move_duration_s(abs(float(delta[2])) / float(np.min(rates))))
            if headings is not None and nonholonomic is not None:
                mask = np.asarray(nonholonomic, dtype=bool).reshape(n)
                if mask.any():
                    turn = platform_turn_needs(inverse, self._r0, delta, self._angles,
                                               headings)
                    T = max(T, move_duration_s(float(np.max(turn[mask] / rates[mask]))))
        return T

    @property
    def move_s(self) -> float:
        """The move's duration at full speed [s] (0: none)."""
        return self._T

    def sample(self, sigma: float = 1.0, dt: float = 0.0) -> PlanSample:
        """The desired formation now, after advancing the profile's clock by ``sigma * dt``."""
        self._s = min(self._s + sigma * dt, self._T)
        s = self._s / self._T
        p = s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
        dp = 30.0 * s * s * (1.0 - s) ** 2 / self._T * sigma
        r_d = self._r0 + p * self._delta
        r_d[self._angles] = wrap_angle(r_d[self._angles])
        return PlanSample(r_d, dp * self._delta)

    def update(self, t: float, dt: float, r_tilde: np.ndarray) -> None:
        """After a step of the move: end it once the profile is done and the errors
        ``r_tilde`` are small (or the settle timeout has passed); tracking starts at ``t``.
        """
        self._t_last = float(t)
        if not self.active or self._s < self._T:
            return
        self._held += dt
        err = np.abs(r_tilde)
        small = (float(np.max(err[~self._angles], initial=0.0)) <= self.settle_position_m
                 and float(np.max(err[self._angles], initial=0.0)) <= self.settle_angle_rad)
        if small or self._held >= self.settle_timeout_s:
            self.active = False
            self.tracking_from_s = float(t)

    @property
    def acquisition_time_s(self) -> float:
        """How long the team took to move into the formation before tracking started [s]
        (0: none was needed; so far, while it is moving).
        """
        if not self._moved:
            return 0.0
        end = self._t_last if self.tracking_from_s is None else self.tracking_from_s
        return float(end - self._t0)
