"""Feasibility checks of a scenario, run before the simulation starts (issue: reliability).

:func:`check_scenario_feasibility` rejects, with a :class:`mobman.errors.ScenarioError` that
names the field, what would otherwise fail or silently misbehave minutes into a run:

- a desired formation (paper §4) that is degenerate at some time of the run (``beta`` at 0 or
  pi, zero or negative side lengths, anything :meth:`mobman.control.formation.Formation.validate`
  rejects);
- desired end-effector heights ``z_k`` outside what robot R_k can reach over its arm joint
  limits (the platform moves on the floor, so the height only depends on the arm) or below
  the floor;
- a trajectory faster than the robots can move: the desired centroid speed and every desired
  end-effector speed ``x_d_dot = J_F^-1 r_d_dot`` (eq. 5) against the platform's forward-speed
  limit;
- initial platforms that overlap (discs of ``footprint_radius``), or that start inside an
  obstacle;
- initial end-effectors forming a flat prism or the mirror image of the desired handedness
  (the formation controller of eq. 7 would stop at the first step).
"""

from __future__ import annotations

import hashlib
import math
from typing import NamedTuple

import numpy as np

from mobman._annotations import resolved_fields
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
    """Reachable end-effector height range of a robot over its arm joint limits [m]."""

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
    grid = time_grid(duration, plan)
    names = formation.variable_names
    z_idx = [names.index(f"z{k + 1}") for k in range(n)]
    z_lo = np.full(n, np.inf)
    z_hi = np.full(n, -np.inf)
    speed_limits = [_max_planar_speed(r) for r in robots]
    worst_centroid = (0.0, 0.0)
    worst_ee = [(0.0, 0.0)] * n
    for t in grid.tolist():
        s = plan.sample(t)
        _check_shape(formation, t, s.r_d, source)
        z = s.r_d[z_idx]
        np.minimum(z_lo, z, out=z_lo)
        np.maximum(z_hi, z, out=z_hi)
        vc = math.hypot(s.r_d_dot[0], s.r_d_dot[1])
        if vc > worst_centroid[0]:
            worst_centroid = (vc, t)
        x_dot = formation.inverse_velocity(s.r_d, s.r_d_dot).reshape(n, 3)
        sp = np.hypot(x_dot[:, 0], x_dot[:, 1])
        for i in range(n):
            if sp[i] > worst_ee[i][0]:
                worst_ee[i] = (float(sp[i]), t)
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
    for j, (a, b) in enumerate(zip(signs, formation.handedness, strict=True)):
        if a != b:
            k = 2 if j == 0 else j + 2
            raise ScenarioError(
                f"robots.{k}.initial",
                f"prism {j + 1} of the initial end-effectors has handedness {a:+d}, "
                f"formation.handedness expects {b:+d} (robots in the mirror arrangement)",
                source,
            )


# ---------------------------------------------------------------------------- speed margins
#: share of the reachable platform speed within which a task is warned about: the kinematic
#: law needs headroom above the desired motion to correct its errors
SPEED_HEADROOM = 0.10


def steady_platform_speed(robot: MobileManipulator, saturate: str) -> float:
    """The platform speed in the plane [m/s] the velocity servo holds with its reference at the
    velocity limit: eq. 3 at steady state on a straight line gives ``v = (H / P) v_ref``
    (``P = H + b``, b the viscous friction), so a reference clipped to the limit
    (``[dynamics] saturate`` = platform or all) tops out at ``H / (H + b)`` of it; unclipped
    (``none``), the limit itself.
    """
    lim = np.asarray(robot.velocity_limit, dtype=float)
    servo = robot.servo
    ratio = np.ones(2) if saturate == "none" else np.minimum(
        np.asarray(servo.H[:2], dtype=float) / np.asarray(servo.P[:2], dtype=float), 1.0)
    if robot.platform.kind == "omni":
        return float(math.hypot(lim[0] * ratio[0], lim[1] * ratio[1]))
    return float(lim[0] * ratio[0])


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
    source = scenario.source
    cfg = scenario.config
    n = len(robots)
    grid = time_grid(cfg.duration, plan)
    q0s = [cfg.robots[i].initial_configuration(r) for i, r in enumerate(robots)]
    reach = [arm_reach(r, q) for r, q in zip(robots, q0s, strict=True)]
    fastest = [(0.0, 0.0)] * n  # (end-effector speed, t)
    worst = [(0.0, 0.0, 0.0, 0.0)] * n  # (need, t, ee speed, psi rate)
    for t in grid.tolist():
        s = plan.sample(t)
        x_dot = formation.inverse_velocity(s.r_d, s.r_d_dot).reshape(n, 3)
        sp = np.hypot(x_dot[:, 0], x_dot[:, 1])
        w = abs(float(s.r_d_dot[2]))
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
            raise ScenarioError(
                "trajectory", f"the desired end-effector speed of {_robot_label(robot, i)} "
                f"reaches {ee:.3f} m/s at t = {t:.2f} s ({100 * ee / limit:.1f} % of its "
                f"limit), more than {held}", source)
        need, t, ee, w = worst[i]
        if need > (1.0 - SPEED_HEADROOM) * top:
            warnings.append(
                f"trajectory: {_robot_label(robot, i)} may need its platform at up to "
                f"{need:.3f} m/s at t = {t:.2f} s (end-effector {ee:.3f} m/s plus the "
                f"formation's rotation {w:.3f} rad/s times its arm's reach {reach[i]:.3f} m), "
                f"{100 * need / top:.1f} % of {held}: less than {100 * SPEED_HEADROOM:.0f} % "
                "left to correct errors")
    return warnings
