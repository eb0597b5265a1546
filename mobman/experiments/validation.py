"""Feasibility checks of a scenario, run before the simulation starts (issue: reliability).

:func:`check_scenario_feasibility` rejects, with a :class:`mobman.errors.ScenarioError` that
names the field, what would otherwise fail or silently misbehave minutes into a run:

- a desired formation (paper §4) that is degenerate at some time of the run (``beta`` at 0 or
  pi, zero or negative side lengths, anything :meth:`mobman.control.formation.Formation.validate`
  rejects);
- desired end-effector heights ``z_k`` outside what robot R_k can reach over its arm joint
  limits (the platform moves on the floor, so the height only depends on the arm) or closer
  to the floor than the position tolerance the run holds them to (:func:`check_floor_clearance`);
- a keyframed shape or a trajectory whose peak rate falls between the samples: the
  centroid's peak speed is computed analytically per trajectory kind and per spline segment
  (:func:`centroid_peak_speed`), and the instants where each keyframe blend's rate peaks are
  sampled (:func:`interval_peak_times`);
- a trajectory faster than the robots can move: the desired centroid speed and every desired
  end-effector speed ``x_d_dot = J_F^-1 r_d_dot`` (eq. 5) against the platform's forward-speed
  limit;
- initial platforms that overlap (discs of ``footprint_radius``), or that start inside an
  obstacle;
- initial end-effectors forming a flat prism, or with prisms of the wrong handedness (the
  formation controller of eq. 7 would stop at the first step); such a start (every prism
  mirrored, or only some) is accepted when formation acquisition is on, which turns the
  mirrored prisms over first.

:func:`check_speed_margins` and :func:`check_platform_motion` (run after it) compare the task
with what the robots reach: the speed their servos hold, and each platform's motion with its
arm held at its desired configuration (a car-like platform's turning radius, the turn rate,
the share of eq. 18's saturated pull the arm needs, the footprints); they refuse beyond it and
return warnings within a margin.
"""

from __future__ import annotations

import hashlib
import math
from typing import Any, NamedTuple

import numpy as np

from mobman._annotations import resolved_fields
from mobman.control.compensation.steady import (
    SPEED_HEADROOM,
    steady_platform_rate,
    steady_platform_speed,
)
from mobman.control.formation import Formation
from mobman.control.planning import FormationPlan
from mobman.errors import FormationError, ScenarioError
from mobman.experiments.config import thaw
from mobman.experiments.scenario import Scenario
from mobman.robots.model import MobileManipulator
from mobman.world.environment import Environment

#: Margin added on both sides of the sampled reachable height range [m].
HEIGHT_MARGIN_M = 0.05
#: Height of the floor the platforms move on [m]: no end-effector goes below it.
FLOOR_Z_M = 0.0
#: Relative tolerance on the velocity limits (the desired speed may reach the limit).
SPEED_TOLERANCE = 1e-6
#: Largest number of grid points sampled over the run.
MAX_GRID = 4001
#: Grid step for the plan samples [s] (finer for short runs, see :func:`time_grid`).
GRID_STEP_S = 0.05
#: Random arm configurations sampled for the reachable heights.
N_ARM_SAMPLES = 2000

_REACH_CACHE: dict[tuple, HeightRange] = {}


@resolved_fields
class HeightRange(NamedTuple):
    """Reachable end-effector height range of a robot over its arm joint limits [m].

    Attributes:
        low: the lowest end-effector height [m] (float).
        high: the highest [m] (float).

    """

    low: float
    high: float


def _model_key(robot: MobileManipulator) -> tuple:
    spec = robot.spec
    urdf = hashlib.sha1(str(spec.urdf).encode()).hexdigest()
    arm = slice(robot.nq_p, robot.nq)
    return (spec.name, urdf, repr(spec.mount), repr(spec.locked_joints), robot.ee_frame,
            tuple(robot.lower[arm].tolist()), tuple(robot.upper[arm].tolist()))


def _arm_bounds(robot: MobileManipulator) -> tuple[np.ndarray, np.ndarray]:
    arm = slice(robot.nq_p, robot.nq)
    lo = robot.lower[arm].copy()
    hi = robot.upper[arm].copy()
    free = ~robot.position_limited[arm]
    lo[free], hi[free] = -math.pi, math.pi  # continuous joints: one turn covers every pose
    return lo, hi


def reachable_height_range(
    robot: MobileManipulator, n_samples: int = N_ARM_SAMPLES, seed: int = 0
) -> HeightRange:
    """End-effector height range [m] over the arm joint limits, platform on the floor.

    Samples ``n_samples`` arm configurations uniformly within the limits (seeded), then refines
    the highest and lowest ones by projected gradient steps along ``dz/dq`` (the last row of
    the eq. 1 Jacobian). The result is an inner estimate; callers add a margin. Cached per
    model (name, URDF, mount, locked joints, end-effector, arm limits).

    Args:
        robot: the robot.
        n_samples: random arm configurations.
        seed: seed of the samples.

    """
    key = _model_key(robot) + (n_samples, seed)
    hit = _REACH_CACHE.get(key)
    if hit is not None:
        return hit
    lo, hi = _arm_bounds(robot)
    rng = np.random.default_rng(seed)
    q = robot.neutral()
    arm = slice(robot.nq_p, robot.nq)
    samples = rng.uniform(lo, hi, size=(n_samples, robot.n_arm))
    samples[0] = np.clip(q[arm], lo, hi)
    z = np.empty(n_samples)
    for k in range(n_samples):
        q[arm] = samples[k]
        z[k] = robot.ee_position(q)[2]
    order = np.argsort(z)
    best = {+1: float(z[order[-1]]), -1: float(z[order[0]])}
    starts = {+1: order[-3:], -1: order[:3]}
    span = hi - lo
    for sign in (+1, -1):
        for idx in starts[sign]:
            qa = samples[idx].copy()
            step = 0.05
            zc = float(z[idx])
            for _ in range(40):
                q[arm] = qa
                g = robot.kinematics(q).J[2, robot.nv_p :]
                gn = float(np.max(np.abs(g)))
                if gn < 1e-9:
                    break
                trial = np.clip(qa + sign * step * span * g / gn, lo, hi)
                q[arm] = trial
                zt = float(robot.ee_position(q)[2])
                if sign * (zt - zc) > 0:
                    qa, zc = trial, zt
                    step *= 1.5
                else:
                    step *= 0.5
                    if step < 1e-4:
                        break
            best[sign] = max(best[sign], zc) if sign > 0 else min(best[sign], zc)
    out = HeightRange(best[-1], best[+1])
    _REACH_CACHE[key] = out
    return out


def time_grid(duration: float, plan: FormationPlan) -> np.ndarray:
    """Sample times [s] over [0, duration]: a uniform grid plus the shape's key times."""
    n = int(min(MAX_GRID, max(201, math.ceil(duration / GRID_STEP_S) + 1)))
    t = np.linspace(0.0, duration, n)
    keys = getattr(plan.shape, "times", None)
    if keys is not None:
        k = np.asarray(keys, float)
        k = k[(k >= 0.0) & (k <= duration)]
        t = np.union1d(t, k)
    return t


def _max_planar_speed(robot: MobileManipulator) -> float:
    """Largest platform speed in the plane [m/s]: forward limit (omni: both axes)."""
    lim = robot.velocity_limit
    if robot.platform.kind == "omni":
        return float(math.hypot(lim[0], lim[1]))
    return float(lim[0])


def _robot_label(robot: MobileManipulator, i: int) -> str:
    return f"robot {i} ({robot.name})"


def _check_shape(formation: Formation, t: float, r_d: np.ndarray, source: str) -> None:
    names = formation.variable_names
    if not np.all(np.isfinite(r_d)):
        i = int(np.argmin(np.isfinite(r_d)))
        raise ScenarioError(
            f"shape.{names[i]}" if i >= 3 else "trajectory",
            f"desired {names[i]} is not finite at t = {t:.3f} s", source,
        )
    lmin = formation.min_length
    lo, hi = formation.angle_margin, math.pi - formation.angle_margin
    for i, nm in enumerate(names):
        if i < 6 and nm not in ("p", "q", "beta"):
            continue
        v = float(r_d[i])
        if nm.startswith("beta"):
            if not lo < v < hi:
                raise ScenarioError(
                    f"shape.{nm}",
                    f"degenerate desired formation at t = {t:.3f} s: {nm} = {v:.6g} rad is at "
                    f"0 or pi (the prism is flat); it must lie in ({lo:.3g}, {hi:.6g})", source,
                )
        elif (nm in ("p", "q") or (nm.startswith("q") and nm[1:].isdigit())) and not v > lmin:
            raise ScenarioError(
                f"shape.{nm}",
                f"degenerate desired formation at t = {t:.3f} s: side length {nm} = {v:.6g} m "
                "must be positive", source,
            )
    try:
        formation.validate(r_d)
    except FormationError as exc:
        raise ScenarioError("shape", f"degenerate desired formation at t = {t:.3f} s: {exc}",
                            source) from None


def check_scenario_feasibility(
    scenario: Scenario, robots: list[MobileManipulator], plan: FormationPlan,
    formation: Formation,
) -> None:
    """Raise before the run when the scenario cannot be executed as described.

    Args:
        scenario: the validated scenario (``duration`` and ``robots.<i>.initial`` are read).
        robots: the robot models, in formation order R1..Rn.
        plan: the planning layer (desired r_d(t), r_d_dot(t)).
        formation: the formation (prism) of the controller.

    Raises:
        ScenarioError: field ``shape.<name>`` (degenerate desired formation at some time),
            ``shape.z<k>`` (height out of robot k's reach), ``trajectory`` (faster than the
            velocity limits), ``robots.<i>.initial`` (overlapping platforms, flat or mirrored
            initial formation); the message gives the time, the values and the limits.

    """
    source = scenario.source
    cfg = scenario.config
    n = len(robots)
    if n != formation.n_robots or n != plan.n_robots:
        raise ScenarioError(
            "robots", f"{n} robots, but the formation has {formation.n_robots} and the plan "
            f"{plan.n_robots}", source,
        )
    duration = cfg.duration
    check_centroid_peak_speed(plan, duration, robots, source)
    check_keyframe_rates(plan, formation, robots, duration, source)
    grid = np.union1d(time_grid(duration, plan), interval_peak_times(plan, duration))
    names = formation.variable_names
    z_idx = [names.index(f"z{k + 1}") for k in range(n)]
    z_lo = np.full(n, np.inf)
    z_hi = np.full(n, -np.inf)
    speed_limits = [_max_planar_speed(r) for r in robots]
    r_all, r_dot_all = _plan_rows(plan, grid, formation.n_vars)
    k = _first_invalid_row(formation, r_all)
    if k >= 0:  # the first degenerate formation, named by its field
        _check_shape(formation, float(grid[k]), r_all[k], source)
    x_all, x_dot_all = _eq5(formation, r_all, r_dot_all)
    np.minimum(z_lo, r_all[:, z_idx].min(axis=0), out=z_lo)
    np.maximum(z_hi, r_all[:, z_idx].max(axis=0), out=z_hi)
    vc = np.hypot(r_dot_all[:, 0], r_dot_all[:, 1])
    kc = int(np.argmax(vc))
    worst_centroid = (float(vc[kc]), float(grid[kc]) if vc[kc] > 0.0 else 0.0)
    sp = np.hypot(x_dot_all[..., 0], x_dot_all[..., 1])
    ke = np.argmax(sp, axis=0)
    worst_ee = [(float(sp[k, i]), float(grid[k]) if sp[k, i] > 0.0 else 0.0)
                for i, k in enumerate(ke.tolist())]
    check_floor_clearance(z_lo, cfg.analysis.position_tolerance, source)
    if cfg.environment.obstacles:
        check_end_effectors_clear_obstacles(scenario, robots, grid, x_all)
    # heights
    for i, robot in enumerate(robots):
        rng_z = reachable_height_range(robot)
        lo = max(rng_z.low - HEIGHT_MARGIN_M, FLOOR_Z_M)
        hi = rng_z.high + HEIGHT_MARGIN_M
        if z_lo[i] < lo or z_hi[i] > hi:
            bad = z_hi[i] if z_hi[i] > hi else z_lo[i]
            raise ScenarioError(
                f"shape.z{i + 1}",
                f"{_robot_label(robot, i)} cannot reach the desired height z{i + 1} = "
                f"{bad:.3f} m: its end-effector height range over the arm joint limits is "
                f"[{rng_z.low:.3f}, {rng_z.high:.3f}] m; accepted: [{lo:.3f}, {hi:.3f}] m "
                f"({HEIGHT_MARGIN_M} m margin, not below the floor)",
                source,
            )
    # speeds
    slowest = int(np.argmin(speed_limits))
    vmax, tc = worst_centroid
    if vmax > speed_limits[slowest] * (1 + SPEED_TOLERANCE):
        raise ScenarioError(
            "trajectory",
            f"the desired centroid speed reaches {vmax:.3f} m/s at t = {tc:.2f} s, above the "
            f"platform speed limit {speed_limits[slowest]:.3f} m/s of "
            f"{_robot_label(robots[slowest], slowest)}", source,
        )
    for i, robot in enumerate(robots):
        v, tv = worst_ee[i]
        if v > speed_limits[i] * (1 + SPEED_TOLERANCE):
            raise ScenarioError(
                "trajectory",
                f"the desired end-effector speed of {_robot_label(robot, i)} reaches "
                f"{v:.3f} m/s at t = {tv:.2f} s (centroid motion, rotation psi_dot and shape "
                f"rates, eq. 5), above its platform speed limit {speed_limits[i]:.3f} m/s",
                source,
            )
    # initial platforms
    q0s = [cfg.robots[i].initial_configuration(r) for i, r in enumerate(robots)]
    for j in range(1, n):
        for i in range(j):
            dist = math.hypot(q0s[j][0] - q0s[i][0], q0s[j][1] - q0s[i][1])
            need = robots[i].footprint_radius + robots[j].footprint_radius
            if dist < need:
                raise ScenarioError(
                    f"robots.{j}.initial",
                    f"the platforms of {_robot_label(robots[i], i)} and "
                    f"{_robot_label(robots[j], j)} overlap at the start: centres "
                    f"{dist:.3f} m apart, footprint radii sum to {need:.3f} m", source,
                )
    obstacles = thaw(cfg.environment.obstacles)
    if obstacles:
        from mobman.world.safety import footprint_gaps

        env = Environment(cfg.environment.obstacle_models())
        radii = np.array([r.footprint_radius for r in robots])
        pairs, gaps = footprint_gaps([q[None, :2] for q in q0s], radii, env)
        for (i, what), gap in zip(pairs, gaps[0], strict=True):
            if isinstance(what, str) and gap < 0:
                k = int(what.split()[-1])
                raise ScenarioError(
                    f"robots.{i}.initial",
                    f"the platform of {_robot_label(robots[i], i)} starts inside "
                    f"environment.obstacles.{k} ({obstacles[k].get('kind', '?')} at "
                    f"{obstacles[k].get('center')}): its footprint overlaps it by "
                    f"{-gap:.3f} m", source,
                )
    x0 = np.concatenate([r.ee_position(q) for r, q in zip(robots, q0s, strict=True)])
    try:
        formation.forward(x0)
    except FormationError as exc:
        raise ScenarioError(
            "robots", f"the initial end-effectors form a degenerate formation: {exc}", source
        ) from None
    signs = formation.handedness_of(x0)
    if cfg.acquisition.enabled:
        return  # formation acquisition turns the mirrored prisms over first
    for j, (a, b) in enumerate(zip(signs, formation.handedness, strict=True)):
        if a != b:
            k = 2 if j == 0 else j + 2
            raise ScenarioError(
                f"robots.{k}.initial",
                f"prism {j + 1} of the initial end-effectors has handedness {a:+d}, "
                f"formation.handedness expects {b:+d} (formation acquisition turns mirrored "
                "prisms over when acquisition.enabled = true)",
                source,
            )


# ---------------------------------------------------------------------------- per interval
#: where the quintic rest-to-rest blend of a keyframe interval moves fastest (tau = 1/2), and
#: two points either side (the end-effector speed adds the centroid's motion to it)
_BLEND_PEAKS = (0.25, 0.4, 0.5, 0.6, 0.75)
#: the most interior instants :func:`interval_peak_times` returns
MAX_INTERVAL_POINTS = 500_000


def interval_peak_times(plan: FormationPlan, duration: float) -> np.ndarray:
    """Instants [s] inside every keyframe interval of the shape (and every spline segment of
    the trajectory) where its rate peaks: a 1 ms keyframe falls between any uniform grid's
    points, not between these.
    """
    out = []
    for knots in (getattr(plan.shape, "times", None), getattr(plan.centroid, "times", None)):
        if knots is None:
            continue
        k = np.asarray(knots, dtype=float)
        if k.size < 2:
            continue
        a, b = k[:-1], k[1:]
        pts = (a[:, None] + np.asarray(_BLEND_PEAKS)[None, :] * (b - a)[:, None]).ravel()
        out.append(pts[(pts > 0.0) & (pts < duration)])
    if not out:
        return np.zeros(0)
    pts = np.concatenate(out)
    return pts[:MAX_INTERVAL_POINTS]


def centroid_peak_speed(plan: FormationPlan, duration: float) -> tuple[float, float, str] | None:
    """The desired centroid's largest speed [m/s] over the run (0 to duration), when it is, and the
    trajectory field that sets it; computed from the trajectory's formula (line, circle,
    lemniscate, the paper's) or per spline segment at its speed's stationary points. None
    for a trajectory kind without a formula.
    """
    from mobman.control.trajectories import (
        CircleTrajectory,
        LemniscateTrajectory,
        LineTrajectory,
        PaperTrajectory,
        WaypointSpline,
    )

    c = plan.centroid
    with np.errstate(over="ignore", invalid="ignore"):
        if isinstance(c, LineTrajectory):
            return float(np.hypot(*c.velocity)), 0.0, "trajectory.velocity"
        if isinstance(c, CircleTrajectory):
            return c.radius * abs(c.angular_speed), 0.0, "trajectory.angular_speed"
        if isinstance(c, LemniscateTrajectory):
            w = 2.0 * math.pi / c.period  # |v|^2 = (a w)^2 (cos^2 wt + cos^2 2wt), 2 at t = 0
            return c.size * w * math.sqrt(2.0), 0.0, "trajectory.period"
        if isinstance(c, PaperTrajectory):
            w, amp = abs(c.y_angular_frequency), abs(c.y_amplitude)
            t_peak = min(math.pi / (2.0 * w), duration) if w > 0 else 0.0
            vy = amp * w * math.sin(w * t_peak)
            field = ("trajectory.x_speed" if abs(c.x_speed) >= abs(vy)
                     else "trajectory.y_angular_frequency")
            return math.hypot(c.x_speed, vy), t_peak, field
        if isinstance(c, WaypointSpline):
            return _spline_peak_speed(c, duration)
    return None


def _spline_peak_speed(c: Any, duration: float) -> tuple[float, float, str]:
    """Per segment: the speed at its ends and at the maximum of ``|v|^2`` inside (a quartic
    in the segment's time: its stationary point bracketed on 33 points, then Newton steps on
    ``v . v' = 0``), over the segments that start before ``duration``.
    """
    knots = np.asarray(c._knots, dtype=float)
    coef = np.asarray(c._coef, dtype=float)  # (N-1, 4, 2): c0 dt^3 + c1 dt^2 + c2 dt + c3
    keep = knots[:-1] < duration
    knots0, h = knots[:-1][keep], np.diff(knots)[keep]
    h = np.minimum(h, duration - knots0)
    c0, c1, c2 = coef[keep, 0, :], coef[keep, 1, :], coef[keep, 2, :]
    if h.size == 0:
        return 0.0, 0.0, "trajectory.points"

    def vel(tau: np.ndarray) -> np.ndarray:
        return (3.0 * c0 * tau[:, None] + 2.0 * c1) * tau[:, None] + c2

    with np.errstate(over="ignore", invalid="ignore"):
        grid = h[:, None] * np.linspace(0.0, 1.0, 33)[None, :]
        sp = np.stack([np.hypot(*vel(grid[:, j]).T) for j in range(33)], axis=1)
        tau = grid[np.arange(h.size), np.argmax(sp, axis=1)]
        for _ in range(8):  # Newton on f = v . v', f' = v' . v' + v . v''
            v, a = vel(tau), 6.0 * c0 * tau[:, None] + 2.0 * c1
            f = np.sum(v * a, axis=1)
            df = np.sum(a * a, axis=1) + np.sum(v * 6.0 * c0, axis=1)
            step = np.where(df < 0.0, f / np.where(df == 0.0, 1.0, df), 0.0)
            tau = np.clip(tau - step, 0.0, h)
        refined = np.hypot(*vel(tau).T)
        best_grid = np.max(sp, axis=1)
        speeds = np.maximum(best_grid, refined)
        where = np.where(refined >= best_grid, tau,
                         grid[np.arange(h.size), np.argmax(sp, axis=1)])
    k = int(np.argmax(np.where(np.isfinite(speeds), speeds, np.inf)))
    return float(speeds[k]), float(knots0[k] + where[k]), "trajectory.points"


def check_centroid_peak_speed(plan: FormationPlan, duration: float,
                              robots: list[MobileManipulator], source: str) -> None:
    """The centroid's analytic peak speed (:func:`centroid_peak_speed`) finite and within
    the slowest platform's speed limit.

    Raises:
        ScenarioError: naming the trajectory parameter that sets the speed.

    """
    peak = centroid_peak_speed(plan, duration)
    if peak is None:
        return
    speed, t, field = peak
    limits = [_max_planar_speed(r) for r in robots]
    slowest = int(np.argmin(limits))
    if not math.isfinite(speed) or speed > limits[slowest] * (1 + SPEED_TOLERANCE):
        raise ScenarioError(
            field, f"the desired centroid speed reaches "
            f"{f'{speed:.3f}' if speed < 1e6 else f'{speed:.6g}'} m/s at t = {t:.3f} s, "
            f"above the platform speed limit {limits[slowest]:.3f} m/s of "
            f"{_robot_label(robots[slowest], slowest)}", source)


#: the largest floor clearance :func:`check_floor_clearance` asks for [m]
MAX_FLOOR_CLEARANCE_M = 0.05


_VZ_CACHE: dict[tuple, float] = {}


def max_vertical_speed(robot: MobileManipulator, n_samples: int = 256, seed: int = 0) -> float:
    """An upper estimate of the end-effector's vertical speed [m/s] over the arm's workspace:
    the largest ``sum_j |dz/dq_j| v_max_j`` (eq. 1's Jacobian, joint velocity limits) over
    ``n_samples`` arm configurations within the limits. Cached per model.
    """
    key = _model_key(robot) + (n_samples, seed)
    hit = _VZ_CACHE.get(key)
    if hit is not None:
        return hit
    lo, hi = _arm_bounds(robot)
    rng = np.random.default_rng(seed)
    q = robot.neutral()
    arm = slice(robot.nq_p, robot.nq)
    vlim = np.abs(robot.velocity_limit[robot.nv_p:])
    best = 0.0
    for sample in rng.uniform(lo, hi, size=(n_samples, robot.n_arm)):
        q[arm] = sample
        jz = robot.kinematics(q).J[2, robot.nv_p:]
        best = max(best, float(np.abs(jz) @ vlim))
    # the platform's own z does not move; a margin for the configurations not sampled
    out = 1.5 * best if best > 0 else math.inf
    _VZ_CACHE[key] = out
    return out


def check_keyframe_rates(plan: FormationPlan, formation: Formation,
                         robots: list[MobileManipulator], duration: float, source: str) -> None:
    """Each keyframe interval of the shape on its own: at the blend's peak (mid-interval,
    rates 15/8 of the mean), the end-effector speeds the shape's rates alone ask for (eq. 5
    with the centroid at rest) within every platform's speed limit.

    Raises:
        ScenarioError: ``shape.<name>`` of the entry that moves the end-effectors most, with
            the interval and the speed.

    """
    knots = getattr(plan.shape, "times", None)
    if knots is None or len(knots) < 2:
        return
    n = len(robots)
    limits = np.array([_max_planar_speed(r) for r in robots])
    names = formation.variable_names
    k = np.asarray(knots, dtype=float)
    for a, b in zip(k[:-1].tolist(), k[1:].tolist(), strict=True):
        if a >= duration:
            break
        s = plan.shape.sample(0.5 * (a + b))
        centre = plan.sample(0.5 * (a + b))
        r_dot = np.concatenate((np.zeros(3), s.rates))
        x_dot = formation.inverse_velocity(centre.r_d, r_dot).reshape(n, 3)
        speeds = np.hypot(x_dot[:, 0], x_dot[:, 1])
        for i, robot in enumerate(robots):
            vz, vz_max = abs(float(x_dot[i, 2])), max_vertical_speed(robot)
            if vz > vz_max * (1 + SPEED_TOLERANCE):
                raise ScenarioError(
                    f"shape.z{i + 1}", f"the keyframes from t = {a:.6g} to {b:.6g} s move "
                    f"{_robot_label(robot, i)}'s end-effector up or down at {vz:.4g} m/s "
                    f"mid-interval, above the {vz_max:.3f} m/s its arm's joint velocity "
                    "limits give at most: spread the keys further apart", source)
        if np.all(speeds <= limits * (1 + SPEED_TOLERANCE)):
            continue
        worst, j_worst = -1.0, 3
        for j in np.flatnonzero(s.rates).tolist():
            only = np.zeros_like(r_dot)
            only[3 + j] = s.rates[j]
            v = np.hypot(*formation.inverse_velocity(centre.r_d, only).reshape(n, 3)[:, :2].T)
            if float(np.max(v / limits)) > worst:
                worst, j_worst = float(np.max(v / limits)), 3 + j
        i = int(np.argmax(speeds / limits))
        raise ScenarioError(
            f"shape.{names[j_worst]}", f"the keyframes from t = {a:.6g} to {b:.6g} s change "
            f"the shape so fast that {_robot_label(robots[i], i)}'s end-effector must move at "
            f"{speeds[i]:.4g} m/s mid-interval, above its platform speed limit "
            f"{limits[i]:.3f} m/s: spread the keys further apart", source)


def check_floor_clearance(z_min: np.ndarray, tolerance_m: float, source: str) -> None:
    """Every desired end-effector height at least ``tolerance_m`` (the position tolerance
    the run holds the formation to, at most :data:`MAX_FLOOR_CLEARANCE_M`) above the floor: a
    height within it of the floor lets the tracking error put the end-effector into it.
    ``z_min`` is each height's lowest value over the run (a blend never overshoots its keys).

    Raises:
        ScenarioError: ``shape.z<k>``.

    """
    floor = FLOOR_Z_M + min(tolerance_m, MAX_FLOOR_CLEARANCE_M)
    for i, z in enumerate(np.asarray(z_min, dtype=float).tolist()):
        if not z >= floor:
            raise ScenarioError(
                f"shape.z{i + 1}", f"the desired height z{i + 1} goes down to {z:.4g} m: "
                f"less than {floor - FLOOR_Z_M:g} m (analysis.position_tolerance) above the floor "
                f"(z = {FLOOR_Z_M:g} m); the end-effector would touch or enter it", source)


# ---------------------------------------------------------------------------- obstacles
def check_end_effectors_clear_obstacles(
    scenario: Scenario, robots: list[MobileManipulator], grid: np.ndarray, xyz: np.ndarray,
) -> None:
    """Refuse a plan that takes an end-effector through an obstacle: its desired position
    (eq. 5's inverse of ``r_d(t)``) inside the obstacle's footprint, below its top. The safety
    filter keeps only the platforms' footprints off the obstacles (the arms are outside it),
    and no layer may move the end-effector away from its desired path on its own: such a run
    would drive an arm into the obstacle.

    Args:
        scenario: the validated scenario (``environment.obstacles`` is read).
        robots: the robot models, in formation order R1..Rn.
        grid: the sample times [s] (:func:`time_grid`).
        xyz: (len(grid), n, 3) the desired end-effector positions at those times [m] (the
            formation's inverse of the plan's ``r_d``).

    Raises:
        ScenarioError: field ``environment.obstacles.<m>``, with the robot, the time, the
            desired position and the obstacle.

    """
    from mobman.world.safety import _obstacle_gaps

    cfg = scenario.config
    obstacles = cfg.environment.obstacle_models()
    if not obstacles:
        return
    n = len(robots)
    described = thaw(cfg.environment.obstacles)
    for m, ob in enumerate(obstacles):
        inside = (_obstacle_gaps(xyz[..., :2], np.zeros(n), ob) < 0.0) & (xyz[..., 2] < ob.height)
        if not inside.any():
            continue
        k, i = (int(a[0]) for a in np.nonzero(inside))
        x, y, z = xyz[k, i].tolist()
        raise ScenarioError(
            f"environment.obstacles.{m}",
            f"the desired end-effector path of {_robot_label(robots[i], i)} goes through "
            f"this {described[m].get('kind', 'obstacle')} ({ob.height:g} m tall at "
            f"{list(ob.center)}): at t = {grid[k]:.2f} s it is at ({x:.3f}, {y:.3f}, {z:.3f}) m, "
            "inside the obstacle's footprint and below its top; the safety filter keeps only "
            "the platforms off obstacles, so the arm would be driven into it (move the "
            "obstacle or the trajectory, or make the obstacle lower than the end-effector)",
            scenario.source)


# ---------------------------------------------------------------------------- plan samples
class PlanSamples(NamedTuple):
    """The plan and the desired end-effector motion at sample times.

    Attributes:
        t: the times [s], shape (N,).
        r: the desired structure variables, shape (N, 3n).
        r_dot: their rates, shape (N, 3n).
        x: the desired end-effector positions (eq. 5's inverse) [m], shape (N, n, 3).
        x_dot: their velocities (eq. 5) [m/s], shape (N, n, 3).

    """

    t: np.ndarray
    r: np.ndarray
    r_dot: np.ndarray
    x: np.ndarray
    x_dot: np.ndarray


def _plan_rows(plan: FormationPlan, grid: np.ndarray, n_vars: int
               ) -> tuple[np.ndarray, np.ndarray]:
    """The plan's ``r_d`` and ``r_d_dot`` at the times ``grid``, (N, 3n) each."""
    r = np.empty((grid.size, n_vars))
    r_dot = np.empty((grid.size, n_vars))
    for k, t in enumerate(grid.tolist()):
        s = plan.sample(t)
        r[k] = s.r_d
        r_dot[k] = s.r_d_dot
    return r, r_dot


def _first_invalid_row(formation: Formation, r: np.ndarray) -> int:
    """The first row of ``r`` :meth:`Formation.validate` rejects (its compiled check,
    :func:`~mobman.control.formation.kinematics.shape_violation`), or -1.
    """
    from mobman.control.formation.kinematics import shape_violation

    args = (formation._length_arr, formation._beta_arr, formation.min_length,
            formation.angle_margin)
    for k in range(r.shape[0]):
        if shape_violation(r[k], *args) >= 0:
            return k
    return -1


def _eq5(formation: Formation, r: np.ndarray, r_dot: np.ndarray
         ) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 5's positions and velocities of the end-effectors for valid rows ``r``, ``r_dot``:
    (N, n, 3) each (:meth:`Formation.inverse_velocity` names a non-finite rate).
    """
    from mobman.control.formation.kinematics import (
        end_effector_positions_impl,
        end_effector_velocities_impl,
    )

    bad = ~np.isfinite(r_dot).all(axis=1)
    if bad.any():
        formation.inverse_velocity(r[int(np.argmax(bad))], r_dot[int(np.argmax(bad))])
    m, n = r.shape[0], formation.n_robots
    signs = np.asarray(formation.handedness, dtype=np.int64)
    x = np.empty((m, n, 3))
    x_dot = np.empty((m, 3 * n))
    for k in range(m):
        end_effector_positions_impl(r[k], signs, x[k])
        end_effector_velocities_impl(r[k], r_dot[k], x[k], signs, x_dot[k])
    return x, x_dot.reshape(m, n, 3)


def plan_samples(plan: FormationPlan, formation: Formation, grid: np.ndarray) -> PlanSamples:
    """:class:`PlanSamples` at the times ``grid``: every ``r_d`` checked (finite, a
    non-degenerate formation: :meth:`Formation.validate` names the first that is not), then
    eq. 5's kernels per sample.

    Raises:
        FormationError: a degenerate desired formation, or a rate that is not finite.

    """
    r, r_dot = _plan_rows(plan, grid, formation.n_vars)
    k = _first_invalid_row(formation, r)
    if k >= 0:
        formation.validate(r[k])
    x, x_dot = _eq5(formation, r, r_dot)
    return PlanSamples(grid, r, r_dot, x, x_dot)


# ---------------------------------------------------------------------------- speed margins
# what the servos hold (steady_platform_speed) and the headroom left above a planned motion
# (SPEED_HEADROOM) come from mobman.control.compensation.steady, which the formation
# acquisition plans with too
def _beyond_reach(scenario: Scenario, warnings: list[str], message: str) -> None:
    """A task beyond what the robots can do: refused (field ``trajectory``, exit code 2), or
    with ``task.infeasible = "warn"`` (``mobman run --allow-infeasible``) a warning, and the
    run goes ahead (the task outcome then says what the team did).
    """
    if scenario.config.task.infeasible == "warn":
        warnings.append(f"trajectory: {message} (run anyway: task.infeasible = \"warn\")")
        return
    raise ScenarioError("trajectory", message, scenario.source)


def arm_reach(robot: MobileManipulator, q0: np.ndarray) -> float:
    """The horizontal distance from the platform origin to the end-effector in ``q0`` [m]."""
    h = robot.ee_position(q0)
    return float(math.hypot(h[0] - q0[0], h[1] - q0[1]))


def check_speed_margins(
    scenario: Scenario, robots: list[MobileManipulator], plan: FormationPlan,
    formation: Formation,
) -> list[str]:
    """Refuse a trajectory the platforms cannot reach; return warnings for one that leaves
    them less than ``SPEED_HEADROOM`` of it.

    Robot i's platform must carry its end-effector at the desired ``|x_d_dot_i|`` (eq. 5):
    beyond what its saturated servo holds (:func:`steady_platform_speed`) the task is refused.
    Turning with the formation (``psi_d_dot``) also carries the platform origin around the
    end-effector at ``|psi_d_dot| * reach_i`` (the arm's horizontal reach in its initial
    configuration); how much of it adds to the end-effector's speed depends on the path, so
    ``|x_d_dot_i| + |psi_d_dot| reach_i`` (its upper bound) beyond ``1 - SPEED_HEADROOM`` of
    the servo's speed is a warning.

    Raises:
        ScenarioError: field ``trajectory``, with the numbers.

    """
    cfg = scenario.config
    n = len(robots)
    grid = time_grid(cfg.duration, plan)
    q0s = [cfg.robots[i].initial_configuration(r) for i, r in enumerate(robots)]
    reach = [arm_reach(r, q) for r, q in zip(robots, q0s, strict=True)]
    fastest = [(0.0, 0.0)] * n  # (end-effector speed, t)
    worst = [(0.0, 0.0, 0.0, 0.0)] * n  # (need, t, ee speed, psi rate)
    transient = float(cfg.analysis.transient_s)
    early = np.zeros(n)  # each end-effector's fastest desired speed within the transient
    samples = plan_samples(plan, formation, grid)
    speeds = np.hypot(samples.x_dot[..., 0], samples.x_dot[..., 1])
    rates = np.abs(samples.r_dot[:, 2])
    for k, t in enumerate(grid.tolist()):
        sp = speeds[k]
        if t <= transient:
            np.maximum(early, sp, out=early)
        w = float(rates[k])
        for i in range(n):
            if sp[i] > fastest[i][0]:
                fastest[i] = (float(sp[i]), t)
            need = float(sp[i]) + w * reach[i]
            if need > worst[i][0]:
                worst[i] = (need, t, float(sp[i]), w)
    warnings = []
    for i, robot in enumerate(robots):
        top = steady_platform_speed(robot, cfg.dynamics.saturate)
        limit = _max_planar_speed(robot)
        held = (f"the {top:.3f} m/s its velocity servo holds ({100 * top / limit:.1f} % of "
                f"the {limit:.3f} m/s limit: H / (H + b) with dynamics.saturate = "
                f"{cfg.dynamics.saturate!r})")
        ee, t = fastest[i]
        if ee > top * (1 + SPEED_TOLERANCE):
            _beyond_reach(
                scenario, warnings, f"the desired end-effector speed of "
                f"{_robot_label(robot, i)} reaches {ee:.3f} m/s at t = {t:.2f} s "
                f"({100 * ee / limit:.1f} % of its limit), more than {held}")
            continue
        need, t, ee, w = worst[i]
        if need > (1.0 - SPEED_HEADROOM) * top:
            warnings.append(
                f"trajectory: {_robot_label(robot, i)} may need its platform at up to "
                f"{need:.3f} m/s at t = {t:.2f} s (end-effector {ee:.3f} m/s plus the "
                f"formation's rotation {w:.3f} rad/s times its arm's reach {reach[i]:.3f} m), "
                f"{100 * need / top:.1f} % of {held}: less than {100 * SPEED_HEADROOM:.0f} % "
                "left to correct errors")
    # the start error, closed at what the slowest servo has left above the desired speed
    e0 = _start_error(scenario, robots, plan, formation, q0s)
    left = [steady_platform_speed(r, cfg.dynamics.saturate) - float(v)
            for r, v in zip(robots, early, strict=True)]
    i = int(np.argmin(left))
    top = steady_platform_speed(robots[i], cfg.dynamics.saturate)
    # warned when the desired speed takes the headroom the correction needs: at rest the
    # servo would close it within the transient (a transient too short for any speed is the
    # task outcome's to report)
    if e0 > 0.0 and left[i] > 0.0 and e0 / left[i] > transient >= e0 / top:
        warnings.append(
            f"analysis.transient_s: the team starts {e0:.3f} m from its desired formation "
            f"(its largest position or length error); {_robot_label(robots[i], i)}'s servo "
            f"has {left[i]:.3f} m/s left above the desired {float(early[i]):.3f} m/s of its "
            f"end-effector, so closing that may take {e0 / left[i]:.1f} s, longer than the "
            f"{transient:g} s transient: the error after the transient may exceed "
            "task.tolerance_m")
    warnings.extend(check_platform_motion(scenario, robots, plan, formation, samples))
    return warnings


def _start_error(scenario: Scenario, robots: list[MobileManipulator], plan: FormationPlan,
                 formation: Formation, q0s: list[np.ndarray]) -> float:
    """The largest position or length error [m] of the structure variables (the task's
    measure) when tracking starts: at the start, or ``settle_position_m`` when the formation
    acquisition moves the team into its formation first (its thresholds, or a mirrored prism);
    0 for a flat start (refused elsewhere).
    """
    acq = scenario.config.acquisition
    x0 = np.concatenate([r.ee_position(q) for r, q in zip(robots, q0s, strict=True)])
    r_d0 = plan.sample(0.0).r_d
    try:
        r = formation.forward(x0)
    except FormationError:
        return 0.0
    mask = np.asarray(formation.angle_mask, dtype=bool)
    delta = r_d0 - r
    delta[mask] = np.angle(np.exp(1j * delta[mask]))
    pos = float(np.max(np.abs(delta[~mask]), initial=0.0))
    if acq.enabled:
        mirrored = tuple(formation.handedness_of(x0)) != tuple(formation.handedness)
        if (mirrored or pos > acq.position_threshold_m
                or np.max(np.abs(delta[mask]), initial=0.0) > acq.angle_threshold_rad):
            return float(acq.settle_position_m)
    return pos


# ---------------------------------------------------------------------------- steady platforms
class SteadyPlatforms(NamedTuple):
    """Where each platform must be, and how it must move, to carry its end-effector along the
    desired path with its arm held at the desired configuration (eq. 18's ``theta_d``).

    Attributes:
        t: the sample times [s], shape (N,).
        xy: the platform origins [m], shape (N, n, 2).
        heading: the platform headings [rad], shape (N, n) (unwrapped).
        speed: the platform speed in the plane [m/s], shape (N, n) (forward speed, signed,
            for a unicycle or car-like platform).
        omega: the heading's rate between the samples [rad/s], shape (N, n).
        steer: a car-like platform's steering angle when it turns with the formation
            (``atan(wheelbase rate / u)``) [rad] (0 for the others), shape (N, n).
        rate: the formation's rotation rate ``w = -psi_dot`` (counter-clockwise) [rad/s],
            shape (N,).
        ee_velocity: the end-effectors' desired planar velocities (eq. 5) [m/s], (N, n, 2).
        offset: each end-effector's position ``(e_x, e_y)`` in its platform frame with the
            arm at its desired configuration [m], (n, 2).

    """

    t: np.ndarray
    xy: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    omega: np.ndarray
    steer: np.ndarray
    rate: np.ndarray
    ee_velocity: np.ndarray
    offset: np.ndarray


def end_effector_offset(robot: MobileManipulator, q: np.ndarray) -> tuple[float, float]:
    """The end-effector's horizontal position in the platform frame ``(e_x, e_y)`` [m] with the
    arm at ``q``'s arm joints (the platform at the origin, facing +x, steering straight).
    """
    qq = np.asarray(q, dtype=float).copy()
    qq[: robot.nq_p] = 0.0
    h = robot.ee_position(qq)
    return float(h[0]), float(h[1])


def steady_platforms(
    scenario: Scenario, robots: list[MobileManipulator], plan: FormationPlan,
    formation: Formation, grid: np.ndarray, samples: PlanSamples | None = None,
) -> SteadyPlatforms:
    """The platform motion that carries every end-effector along its desired path with the
    arm held at its desired configuration (``arm_desired``, eq. 18's ``theta_d``).

    With the arm held, the end-effector is the platform point ``e = (e_x, e_y)`` of its frame,
    and its velocity is ``x_dot = p_dot + w J R(theta) e`` (``J`` the quarter turn, ``w`` the
    platform's heading rate). A unicycle or car-like platform moves only along its heading
    (``p_dot = u h``), so ``x_dot = (u - w e_y) h + w e_x J h``. When the platform turns with
    the formation (``w = -psi_dot``: psi is measured from +y toward +x) the heading is the one
    whose lateral component of the end-effector's desired velocity is ``w e_x``; of its two
    solutions, the one nearer the previous sample's (the platform keeps its sense of motion;
    at first its start heading). It exists only where ``|x_dot| >= |w e_x|``: nearer the
    formation's instantaneous centre of rotation than ``e_x``, the heading is the nearest one
    (the arm must move). An omnidirectional platform turns with the formation from its initial
    heading. At rest the heading is kept.
    The heading rate is the heading's change between the samples (the formation's rotation
    plus the turn the unicycle needs as its end-effector's velocity changes direction), and
    a car-like platform's steering angle is ``atan(wheelbase w / u)`` (its rear axle turns
    on the radius ``|u / w|``).
    """
    cfg = scenario.config
    n = len(robots)
    m = grid.size
    xy = np.zeros((m, n, 2))
    heading = np.zeros((m, n))
    speed = np.zeros((m, n))
    rate = np.zeros(m)
    ee_v = np.zeros((m, n, 2))
    q0s = [cfg.robots[i].initial_configuration(r) for i, r in enumerate(robots)]
    offs = []
    for i, (r, q) in enumerate(zip(robots, q0s, strict=True)):
        qd = q.copy()
        if cfg.robots[i].arm_desired is not None:
            qd[r.nq_p:] = cfg.robots[i].arm_desired
        offs.append(end_effector_offset(r, qd))
    e = np.array(offs)  # (n, 2)
    kinds = [r.platform.kind for r in robots]
    if samples is None or samples.t.shape != grid.shape or np.any(samples.t != grid):
        samples = plan_samples(plan, formation, grid)
    rate[:] = -samples.r_dot[:, 2]
    ee_v[:] = samples.x_dot[:, :, :2]
    two_pi = 2.0 * math.pi
    for i in range(n):
        ex, ey = e[i]
        vx, vy = ee_v[:, i, 0], ee_v[:, i, 1]
        vn = np.hypot(vx, vy)
        if kinds[i] == "omni":
            heading[:, i] = float(q0s[i][2]) - (samples.r[:, 2] - samples.r[0, 2])
        else:
            gamma = np.arctan2(vy, vx)
            with np.errstate(divide="ignore", invalid="ignore"):
                a = np.arcsin(np.clip(rate * ex / np.where(vn > 0.0, vn, 1.0), -1.0, 1.0))
            # of the two headings, the one nearer the last (the platform keeps its sense)
            c1, c2 = (gamma - a).tolist(), (gamma - math.pi + a).tolist()
            moving = (vn >= 1e-9).tolist()
            th = float(q0s[i][2])
            out = heading[:, i]
            for k in range(m):
                if moving[k]:
                    t1 = th + math.remainder(c1[k] - th, two_pi)
                    t2 = th + math.remainder(c2[k] - th, two_pi)
                    th = t1 if abs(t1 - th) <= abs(t2 - th) else t2
                out[k] = th
        c, sn = np.cos(heading[:, i]), np.sin(heading[:, i])
        rx, ry = c * ex - sn * ey, sn * ex + c * ey  # R(theta) e
        xy[:, i, 0] = samples.x[:, i, 0] - rx
        xy[:, i, 1] = samples.x[:, i, 1] - ry
        if kinds[i] == "omni":  # p_dot = x_dot - w J R e
            speed[:, i] = np.hypot(vx + rate * ry, vy - rate * rx)
        else:
            speed[:, i] = vx * c + vy * sn + rate * ey
    omega = np.gradient(heading, grid, axis=0) if m > 1 else np.zeros((m, n))
    steer = np.zeros((m, n))
    for i, r in enumerate(robots):
        if kinds[i] == "carlike":
            L = r.platform.wheelbase
            steer[:, i] = np.arctan2(L * rate * np.where(speed[:, i] < 0.0, -1.0, 1.0),
                                     np.abs(speed[:, i]))
    return SteadyPlatforms(grid, xy, heading, speed, omega, steer, rate, ee_v, e)


def _min_max_line(a: np.ndarray, b: np.ndarray) -> float:
    """``min over l of max_i |a_i + l b_i|`` (convex, piecewise linear in l): the minimum is
    at a crossing of two of the lines or at a zero of one.
    """
    cand = [0.0]
    nz = np.abs(b) > 1e-12
    cand.extend((-a[nz] / b[nz]).tolist())
    m = a.size
    for i in range(m):
        for j in range(i + 1, m):
            for s in (1.0, -1.0):
                den = b[i] - s * b[j]
                if abs(den) > 1e-12:
                    cand.append(float((s * a[j] - a[i]) / den))
    lam = np.asarray(cand)
    return float(np.min(np.max(np.abs(a[None, :] + lam[:, None] * b[None, :]), axis=1)))


def arm_pull_ratio(robot: MobileManipulator, q: np.ndarray, v_star: np.ndarray,
                   W: np.ndarray, L_D: np.ndarray, free: np.ndarray | None = None) -> float:
    """The share of eq. 18's saturated pull ``L_D`` the arm needs to stay at ``q``'s arm
    joints while the platform moves at ``v_star`` (arm entries 0).

    Eq. 13 (and the QP, its equality variant) commands ``v = J# x_dot + (I - J# J) s2`` with
    ``s2 = L_D tanh(D Lambda / L_D)`` (eq. 18's pull, zero on the platform inputs). The motion
    ``v_star`` carries the end-effector at ``x_dot = J v_star``, and it is the command only
    if ``s2 - v_star`` lies in the range of ``W^-1 J^T`` (the kernel of ``I - J# J``): ``s2 =
    v_star + W^-1 J^T y`` with zero platform entries. Returns the smallest ``max_a |s2_a| /
    L_D_a`` over those ``y``: above 1, no pull within its saturation holds the arm, and it
    drifts away from its desired configuration.

    Args:
        robot: the robot.
        q: its configuration (the arm at its desired joints).
        v_star: its mobility (nv), arm entries zero.
        W: eq. 13's input weights (nv).
        L_D: eq. 18's saturation (nv).
        free: a platform motion (nv, arm entries zero) of which ``v_star`` may take any
            amount with the end-effector's velocity unchanged (an omnidirectional
            platform's turn with its own translation, which the law chooses), or None.

    """
    ks = robot.kinematics(q)
    J = np.asarray(ks.J, dtype=float)
    B = (J / W[None, :]).T  # W^-1 J^T, (nv, 3)
    npf = robot.nv_p
    Ba = B[npf:]
    if Ba.shape[0] == 0:
        return 0.0
    Bp = B[:npf]
    if free is not None:  # unknowns (y, amount of free): Bp y + free_p amount = -v_star_p
        Bp = np.hstack((Bp, np.asarray(free, dtype=float)[:npf, None]))
        Ba = np.hstack((Ba, np.asarray(free, dtype=float)[npf:, None]))
    y0, *_ = np.linalg.lstsq(Bp, -v_star[:npf], rcond=None)
    if np.linalg.norm(Bp @ y0 + v_star[:npf]) > 1e-6 * max(1.0, float(np.abs(v_star).max())):
        return math.inf
    _, sv, vt = np.linalg.svd(Bp)
    rank = int(np.sum(sv > 1e-9 * max(sv.max(initial=0.0), 1e-300)))
    null = vt[rank:]
    c = Ba @ y0 + v_star[npf:]
    lim = np.asarray(L_D[npf:], dtype=float)
    return _min_max_affine(c / lim, (Ba @ null.T) / lim[:, None])


def _min_max_affine(a: np.ndarray, D: np.ndarray) -> float:
    """``min over z of max_a |a_a + (D z)_a|``: the family reduced to the span of ``D``'s rows,
    then exact in up to two dimensions (the optimum is at a vertex: three of the planes
    ``t = +-(a_a + D_a z)`` meet), a linear program beyond.
    """
    if D.shape[1]:
        _, sv, vt = np.linalg.svd(D, full_matrices=False)
        keep = sv > 1e-12 * max(float(sv.max(initial=0.0)), 1e-300)
        D = D @ vt[keep].T
    k = D.shape[1]
    if k == 0:
        return float(np.max(np.abs(a)))
    if k == 1:
        return _min_max_line(a, D[:, 0])
    if k == 2:
        # planes t - s (a + D z) >= 0 for s = +-1: rows (s D, -1) (z, t) = -s a at a vertex
        rows = np.vstack((np.hstack((D, -np.ones((a.size, 1)))),
                          np.hstack((-D, -np.ones((a.size, 1))))))
        rhs = np.concatenate((-a, a))
        idx = np.array([(i, j, m) for i in range(rows.shape[0]) for j in range(i + 1, rows.shape[0])
                        for m in range(j + 1, rows.shape[0])])
        M = rows[idx]  # (K, 3, 3)
        ok = np.abs(np.linalg.det(M)) > 1e-12
        sol = np.linalg.solve(M[ok], rhs[idx[ok]][..., None])[..., 0]  # (K, 3): z, t
        val = np.max(np.abs(a[None, :] + sol[:, :2] @ D.T), axis=1)
        return float(np.min(val)) if val.size else float(np.max(np.abs(a)))
    from scipy.optimize import linprog

    cost = np.zeros(k + 1)
    cost[-1] = 1.0
    A = np.vstack((np.hstack((D, -np.ones((a.size, 1)))), np.hstack((-D, -np.ones((a.size, 1))))))
    res = linprog(cost, A_ub=A, b_ub=np.concatenate((-a, a)),
                  bounds=[(None, None)] * k + [(0.0, None)], method="highs")
    return float(res.fun) if res.status == 0 else math.inf


#: share of a car-like platform's steering limit, and of a platform's turn rate, within which
#: a task is warned about
STEER_HEADROOM = 0.10
#: share of eq. 18's saturated pull within which a task is warned about: the pull needed at
#: the desired arm configuration grows as the arm drifts from it (measured: at 89 % of it a
#: spinning formation's arms drift away)
PULL_HEADROOM = 0.25
#: sample times of the pull check, besides each robot's fastest turn and speed
PULL_SAMPLES = 12
#: the most sample times :func:`check_platform_motion` takes of :func:`time_grid`'s
MOTION_SAMPLES = 401


def _steady_velocity(robot: MobileManipulator, st: SteadyPlatforms, k: int, i: int
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Robot i's platform pose ``(x, y, theta, steering)`` and mobility ``v*`` at sample k,
    the platform turning with the formation.
    """
    v = np.zeros(robot.nv)
    w = float(st.rate[k])
    kind = robot.platform.kind
    pose = np.zeros(4)
    pose[0], pose[1], pose[2] = st.xy[k, i, 0], st.xy[k, i, 1], st.heading[k, i]
    if kind == "unicycle":
        v[0], v[1] = st.speed[k, i], w
    elif kind == "carlike":
        pose[3] = st.steer[k, i]
        v[0] = st.speed[k, i]
    else:  # the platform origin's velocity in its frame, p_dot = x_dot - w J R e, and w
        c, s = math.cos(st.heading[k, i]), math.sin(st.heading[k, i])
        vx, vy = st.ee_velocity[k, i]
        ex, ey = st.offset[i]
        v[0], v[1], v[2] = c * vx + s * vy + w * ey, -s * vx + c * vy - w * ex, w
    return pose, v


def check_platform_motion(
    scenario: Scenario, robots: list[MobileManipulator], plan: FormationPlan,
    formation: Formation, samples: PlanSamples | None = None,
) -> list[str]:
    """Refuse a trajectory whose platforms cannot move as their end-effectors need with the
    arms at their desired configurations; return warnings for one within a margin of it.

    Along the trajectory (``samples``, by default :func:`plan_samples` on :func:`time_grid`;
    at most ``MOTION_SAMPLES`` of their times), :func:`steady_platforms` gives each platform's
    motion with its arm held at ``arm_desired``. Refused (field ``trajectory``, exit code 2):

    - a car-like platform whose rear axle must turn tighter than its minimum turning radius
      ``wheelbase / tan(max_steer)`` (its steering angle beyond the limit); warned within
      ``STEER_HEADROOM`` of the limit;
    - a platform that must turn with the formation faster than its servo holds (the turn-rate
      limit times ``H / (H + b)``); warned within ``STEER_HEADROOM``;
    - an arm that eq. 18's pull cannot hold at its desired configuration
      (:func:`arm_pull_ratio` above 1: the kinematic law gives the arm's joints a share of the
      platform's motion, and the pull, saturated at ``kinematic.L_D``, cannot take it back);
      warned above ``1 - PULL_HEADROOM``. Only with ``kinematic.secondary = "joints"``; an
      omnidirectional platform's turn is left to the law (any turn, with the translation that
      keeps the end-effector's velocity).

    Warned: two platforms whose footprints the steady motion brings within
    ``safety.slow_distance`` of each other (the governor slows the trajectory there).

    Raises:
        ScenarioError: field ``trajectory``, with the time, the need and the limit.

    """
    from mobman.control.kinematic.base import KinematicGains

    cfg = scenario.config
    n = len(robots)
    if samples is None:
        samples = plan_samples(plan, formation, time_grid(cfg.duration, plan))
    if samples.t.size > MOTION_SAMPLES:
        pick = np.linspace(0, samples.t.size - 1, MOTION_SAMPLES).astype(int)
        samples = PlanSamples(*(a[pick] for a in samples))
    grid = samples.t
    st = steady_platforms(scenario, robots, plan, formation, grid, samples)
    warnings: list[str] = []
    w_abs = np.abs(st.rate)
    kw = int(np.argmax(w_abs))
    for i, robot in enumerate(robots):
        who = _robot_label(robot, i)
        kind = robot.platform.kind
        if kind == "carlike":
            pf = robot.platform
            k = int(np.argmax(np.abs(st.steer[:, i])))
            need = abs(float(st.steer[k, i]))
            radius = abs(float(st.speed[k, i])) / max(float(w_abs[k]), 1e-300)
            text = (f"{who}'s car-like platform must turn its rear axle on a {radius:.3f} m "
                    f"radius at t = {st.t[k]:.2f} s (steering {need:.3f} rad) to carry its "
                    f"end-effector with the arm at its desired configuration; its minimum "
                    f"turning radius is {pf.min_turning_radius_m:.3f} m (wheelbase "
                    f"{pf.wheelbase:g} m / tan(max_steer {pf.max_steer:g} rad))")
            if need > pf.max_steer * (1 + SPEED_TOLERANCE):
                _beyond_reach(
                    scenario, warnings, f"{text}: the path of the platform is tighter than it "
                    "can turn (widen the trajectory's turns, or slow the formation's rotation "
                    "against its speed)")
            elif need > (1.0 - STEER_HEADROOM) * pf.max_steer:
                warnings.append(f"trajectory: {text}, {100 * need / pf.max_steer:.1f} % of its "
                                f"steering limit: less than {100 * STEER_HEADROOM:.0f} % left")
        else:
            j = 1 if kind == "unicycle" else 2
            top = steady_platform_rate(robot, cfg.dynamics.saturate)
            ratio = top / float(robot.velocity_limit[j])
            need = float(w_abs[kw])
            text = (f"the formation turns at {need:.3f} rad/s at t = {st.t[kw]:.2f} s, and "
                    f"{who}'s platform turns with it; its servo holds {top:.3f} rad/s "
                    f"({100 * ratio:.1f} % of its {float(robot.velocity_limit[j]):.3f} rad/s "
                    "limit)")
            if need > top * (1 + SPEED_TOLERANCE):
                _beyond_reach(scenario, warnings, f"{text}: slow the formation's rotation")
            elif need > (1.0 - STEER_HEADROOM) * top:
                warnings.append(f"trajectory: {text}: less than {100 * STEER_HEADROOM:.0f} % "
                                "left")
    # eq. 18's pull against the arm's share of the steady motion
    for i, robot in enumerate(robots):
        kd = cfg.kinematic_for(i)
        if kd.secondary != "joints" or robot.n_arm == 0:
            continue
        free = None
        if robot.platform.kind == "omni":  # its turn is the law's choice, with its translation
            free = np.zeros(robot.nv)
            free[0], free[1], free[2] = st.offset[i][1], -st.offset[i][0], 1.0
        gains = KinematicGains.create(robot.nv, K=kd.K, L_K=kd.L_K, D=kd.D, L_D=kd.L_D,
                                      W=kd.W)
        q = cfg.robots[i].initial_configuration(robot)
        if cfg.robots[i].arm_desired is not None:
            q[robot.nq_p:] = cfg.robots[i].arm_desired
        picks = np.linspace(0, grid.size - 1, min(grid.size, PULL_SAMPLES)).astype(int)
        picks = np.union1d(picks, [kw, int(np.argmax(np.abs(st.speed[:, i])))])
        best = (0.0, 0.0)
        for k in picks.tolist():
            pose, v = _steady_velocity(robot, st, k, i)
            q[: robot.nq_p] = pose[: robot.nq_p]
            rho = arm_pull_ratio(robot, q, v, gains.W, gains.L_D, free)
            if rho > best[0]:
                best = (rho, float(grid[k]))
        rho, t = best
        text = (f"{_robot_label(robot, i)}'s arm needs {100 * rho:.1f} % of eq. 18's saturated "
                f"pull (kinematic.L_D) at t = {t:.2f} s to stay at its desired configuration "
                "while its platform carries the end-effector (the kinematic law gives the "
                "arm's joints a share of that motion, and the pull takes it back)")
        if rho > 1.0 + SPEED_TOLERANCE:
            _beyond_reach(
                scenario, warnings, f"{text}: no pull within L_D holds it, and the arm drifts "
                "away (slow the formation's rotation or its speed, or raise kinematic.L_D)")
        elif rho > 1.0 - PULL_HEADROOM:
            warnings.append(f"trajectory: {text}: less than {100 * PULL_HEADROOM:.0f} % left; "
                            "the arm may drift from it")
    # footprints of the steady motion
    radii = np.array([r.footprint_radius for r in robots])
    slow = float(cfg.safety.slow_distance)
    for j in range(1, n):
        for i in range(j):
            gap = np.linalg.norm(st.xy[:, i] - st.xy[:, j], axis=-1) - radii[i] - radii[j]
            k = int(np.argmin(gap))
            if gap[k] < slow:
                warnings.append(
                    f"trajectory: with the arms at their desired configurations the "
                    f"footprints of {_robot_label(robots[i], i)} and "
                    f"{_robot_label(robots[j], j)} come {gap[k]:.3f} m apart at t = "
                    f"{st.t[k]:.2f} s, closer than safety.slow_distance = {slow:g} m: the "
                    "governor and the safety filter will hold the team there")
    return warnings
