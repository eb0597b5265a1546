"""The robots layer (simulated) and the closed loop of Fig. 1.

:class:`Simulation` runs every layer at the
control rate with zero-order hold on ``v_ref``: planning -> formation (eq. 7) -> per robot
secondary objectives (eq. 16-18) and kinematic control (eq. 13 or QP) -> adaptive dynamic
compensation (eq. 20, 25) -> plants. The controller only sees measured q and v.

The plants are :class:`mobman.plant.RobotPlant` (the robots layer).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from .avoidance import ObstacleAvoidance, platform_avoidance_vector
from .dynamic_compensation import DynamicCompensation
from .environment import Environment
from .errors import SimulationError
from .formation import FormationController
from .jit import compile_seconds, initialize, jit
from .kinematic.base import KinematicController, KinematicTask, PlatformConstraint
from .kinematic.secondary import SecondaryObjectives
from .planning import FormationPlan
from .plant import PlantBatch, RobotPlant
from .robot import MobileManipulator
from .sensing import LaserRangefinder


@dataclass
class RobotSetup:
    """Everything that runs for one robot.

    Attributes:
        model: the controller's model (nominal, no payload).
        true_model: the plant's model (true parameters).
        q0: initial configuration.
        kinematic: kinematic controller (eq. 13 or QP).
        secondary: builder of Lambda (eq. 18).
        compensation: dynamic compensation (eq. 20, 25).
        laser: rangefinder, or None (no obstacle avoidance).
        avoidance: eq. 16-17 filter, or None.

    """

    model: MobileManipulator
    true_model: MobileManipulator
    q0: np.ndarray
    kinematic: KinematicController
    secondary: SecondaryObjectives
    compensation: DynamicCompensation
    laser: LaserRangefinder | None = None
    avoidance: ObstacleAvoidance | None = None


@dataclass
class Payload:
    """Mass carried by the end-effectors: ``mass`` [kg] in total, shared equally, from
    ``attach_time`` [s] on. It changes the true models only.
    """

    mass: float = 0.0
    attach_time: float = 0.0


@dataclass
class Disturbance:
    """Bounded disturbance d(t) of eq. 3 [mobility units/s... velocity units]:
    ``d_i(t) = amplitude * sin(2 pi frequency t + phase_i)``, phases random from ``seed``.
    """

    amplitude: float = 0.0
    frequency: float = 0.5
    seed: int = 0


@dataclass
class Faults:
    """Faults injected in the loop (issue: reliability), each off by default.

    Attributes:
        noise_q: std of the measurement noise on q [m or rad].
        noise_v: std of the measurement noise on v [velocity units].
        delay_steps: the servo reference reaches the robots this many control periods late.
        drop_probability: probability that a controller update is lost (the robots keep the
            previous reference).
        saturation: clip every servo reference to the robot's velocity limits (actuators).
        unresponsive_robot: index (0-based) of a robot that stops responding: from
            ``unresponsive_at`` [s] on its servos receive a zero reference whatever the
            controller sends (they brake and hold still, the arm sags under gravity), or None.
        unresponsive_at: when it stops responding [s].
        breakdown_position_m: a formation position error (any length variable) above which
            the formation has broken down [m].
        breakdown_angle_rad: the same for angle variables [rad].
        breakdown_after_s: the breakdown check starts at this time [s] (the initial formation
            may be far from the desired one; the runner uses the analysis transient).
        on_breakdown: ``"stop"`` (end the run, report) or ``"continue"``.
        seed: seeds the noise and the dropped updates.
    """

    noise_q: float = 0.0
    noise_v: float = 0.0
    delay_steps: int = 0
    drop_probability: float = 0.0
    saturation: bool = False
    unresponsive_robot: int | None = None
    unresponsive_at: float = 0.0
    breakdown_position_m: float = 1.0
    breakdown_angle_rad: float = 1.0
    breakdown_after_s: float = 0.0
    on_breakdown: str = "stop"
    seed: int = 0


@dataclass
class Results:
    """Time series recorded at the control rate, plus run metadata."""

    t: np.ndarray
    r: np.ndarray
    r_desired: np.ndarray
    r_tilde: np.ndarray
    h: np.ndarray
    h_desired: np.ndarray
    q: list[np.ndarray]
    v: list[np.ndarray]
    v_c: list[np.ndarray]
    v_ref: list[np.ndarray]
    chi_hat: list[np.ndarray]
    min_clearance: np.ndarray
    variable_names: list[str]
    robot_names: list[str]
    wall_time_s: float = 0.0
    completed: bool = True
    stop_reason: str = ""
    n_steps: int = 0
    info: dict = field(default_factory=dict)

    def truncated(self, n: int) -> Results:
        """The first n samples."""
        return Results(
            self.t[:n], self.r[:n], self.r_desired[:n], self.r_tilde[:n], self.h[:n],
            self.h_desired[:n], [a[:n] for a in self.q], [a[:n] for a in self.v],
            [a[:n] for a in self.v_c], [a[:n] for a in self.v_ref],
            [a[:n] for a in self.chi_hat], self.min_clearance[:n], self.variable_names,
            self.robot_names, self.wall_time_s, self.completed, self.stop_reason, n, self.info,
        )


#: beams of each scan kept for the replay, and the height they are drawn at [m]
RAYS_RECORDED = 15
LASER_HEIGHT_M = 0.2


class _BreakdownError(Exception):
    """Internal: the formation broke down (reported, not raised to the caller)."""


class Simulation:
    """The closed loop of Fig. 1 for n >= 3 robots.

    Args:
        robots: one :class:`RobotSetup` per robot, in formation order R1..Rn.
        plan: the planning layer (desired r and r_dot).
        formation: the formation controller (eq. 7).
        duration: simulated time [s].
        plant_dt: plant step [s]; control_dt: control period [s] (a multiple of plant_dt).
        environment: obstacles (None: free space).
        payload: :class:`Payload`; disturbance: :class:`Disturbance`; faults: :class:`Faults`.

    """

    def __init__(
        self, robots: Sequence[RobotSetup], plan: FormationPlan, formation: FormationController,
        duration: float, plant_dt: float = 1e-3, control_dt: float = 1e-2,
        environment: Environment | None = None, payload: Payload | None = None,
        disturbance: Disturbance | None = None, faults: Faults | None = None,
    ) -> None:
        if len(robots) < 3:
            raise SimulationError(f"a formation needs n >= 3 robots, got {len(robots)}")
        ratio = control_dt / plant_dt
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise SimulationError(
                f"control period {control_dt} s must be a multiple of the plant step {plant_dt} s"
            )
        self.robots = list(robots)
        self.n = len(robots)
        self.plan = plan
        self.formation = formation
        self.duration = float(duration)
        self.plant_dt = float(plant_dt)
        self.control_dt = float(control_dt)
        self.substeps = int(round(ratio))
        self.environment = environment
        self.payload = payload or Payload()
        self.disturbance = disturbance or Disturbance()
        self.faults = faults or Faults()
        f = self.faults
        if f.unresponsive_robot is not None and not 0 <= f.unresponsive_robot < self.n:
            raise SimulationError(
                f"faults.unresponsive_robot must be in [0, {self.n}), got {f.unresponsive_robot}"
            )
        if f.on_breakdown not in ("stop", "continue"):
            raise SimulationError("faults.on_breakdown must be 'stop' or 'continue'")
        self._fault_rng = np.random.default_rng(f.seed + 7919)
        self.plants = [RobotPlant(rs.true_model, rs.q0) for rs in self.robots]
        self._plant_batch = PlantBatch(self.plants)  # steps every plant together
        self._payload_attached = False
        rng = np.random.default_rng(self.disturbance.seed)
        self._phases = [rng.uniform(0, 2 * np.pi, rs.model.nv) for rs in self.robots]
        self._radii = np.array([rs.model.footprint_radius for rs in self.robots])
        self._last_scans: list = [None] * self.n
        self._ray_beams: dict[int, np.ndarray] = {}  # beams drawn in the replay, per beam count
        self._x = np.empty(3 * self.n)
        initialize()  # the compiled kernels' runtime, once per process

    # ------------------------------------------------------------------ one control step
    def _attach_payload_if_due(self, t: float) -> None:
        p = self.payload
        if self._payload_attached or p.mass <= 0 or t + 1e-12 < p.attach_time:
            return
        share = p.mass / self.n
        for plant, rs in zip(self.plants, self.robots, strict=True):
            plant.set_model(rs.true_model.with_payload(share))
        self._payload_attached = True

    def _platform_terms(
        self, i: int, q: np.ndarray, v: np.ndarray, platforms_xy: np.ndarray
    ) -> tuple[np.ndarray | None, tuple[PlatformConstraint, ...]]:
        rs = self.robots[i]
        if rs.laser is None or self.environment is None:
            return None, ()
        scan = rs.laser.scan(q[:3], self.environment, platforms_xy, self._radii, exclude=i)
        self._last_scans[i] = scan
        d, alpha = scan.nearest()
        cons: tuple[PlatformConstraint, ...] = ()
        model = rs.model
        if math.isfinite(d) and d < rs.laser.max_range:
            grad = np.zeros(model.nv)
            grad[0] = -math.cos(alpha)
            if model.platform.kind == "omni":
                grad[1] = -math.sin(alpha)
            cons = (PlatformConstraint(d - model.footprint_radius, grad),)
        if rs.avoidance is None:
            return None, cons
        vel = rs.avoidance.update(d if math.isfinite(d) else np.inf, alpha)
        lam = platform_avoidance_vector(
            model.platform.kind, vel, wheelbase=model.platform.wheelbase, speed=v[0],
            steering_angle=q[3] if model.platform.kind == "carlike" else 0.0,
            max_steer=model.platform.max_steer if model.platform.kind == "carlike" else None,
        )
        return lam, cons

    def _allocate(self, N: int) -> Results:
        nvar = self.formation.formation.n_vars
        return Results(
            t=np.full(N, np.nan), r=np.full((N, nvar), np.nan),
            r_desired=np.full((N, nvar), np.nan), r_tilde=np.full((N, nvar), np.nan),
            h=np.full((N, self.n, 3), np.nan), h_desired=np.full((N, self.n, 3), np.nan),
            q=[np.full((N, rs.model.nq), np.nan) for rs in self.robots],
            v=[np.full((N, rs.model.nv), np.nan) for rs in self.robots],
            v_c=[np.full((N, rs.model.nv), np.nan) for rs in self.robots],
            v_ref=[np.full((N, rs.model.nv), np.nan) for rs in self.robots],
            chi_hat=[np.full((N, rs.model.n_params), np.nan) for rs in self.robots],
            min_clearance=np.full(N, np.nan),
            variable_names=list(self.formation.formation.variable_names),
            robot_names=[rs.model.name for rs in self.robots],
        )

    def _measure(self, plant: RobotPlant) -> tuple[np.ndarray, np.ndarray]:
        f = self.faults
        q, v = plant.q, plant.v
        if f.noise_q > 0:
            q = q + self._fault_rng.normal(0.0, f.noise_q, q.shape)
        if f.noise_v > 0:
            v = v + self._fault_rng.normal(0.0, f.noise_v, v.shape)
        return q, v

    def _breakdown(self, r_tilde: np.ndarray) -> str | None:
        f = self.faults
        angles = self._angle_mask
        bad_len = np.abs(r_tilde[~angles]) > f.breakdown_position_m
        bad_ang = np.abs(r_tilde[angles]) > f.breakdown_angle_rad
        if not (bad_len.any() or bad_ang.any()):
            return None
        names = np.array(self.formation.formation.variable_names)
        worst = list(names[~angles][bad_len]) + list(names[angles][bad_ang])
        return (
            "formation breakdown: errors beyond the limits on " + ", ".join(worst)
            + f" (faults.breakdown_position_m = {f.breakdown_position_m} m, "
            f"faults.breakdown_angle_rad = {f.breakdown_angle_rad} rad; "
            "faults.on_breakdown = 'continue' keeps running)"
        )

    def run(
        self, progress: Callable[[float], None] | None = None,
        on_frame: Callable[[float, list[np.ndarray], np.ndarray, np.ndarray], None] | None = None,
        should_stop: Callable[[], bool] | None = None,
        on_checkpoint: Callable[[Results], None] | None = None,
        checkpoint_every_s: float = 5.0,
    ) -> Results:
        """Run the closed loop; returns the recorded :class:`Results`.

        A ``KeyboardInterrupt``, an exception inside a layer or a formation breakdown stops the
        run: the results up to the last complete step are returned with ``completed = False``
        and the reason. ``on_checkpoint`` receives the results so far every
        ``checkpoint_every_s`` of wall time (so that a killed run leaves them on disk).
        """
        n_steps = int(round(self.duration / self.control_dt))
        N = n_steps + 1
        res = self._allocate(N)
        f = self.faults
        self._angle_mask = np.asarray(self.formation.formation.angle_mask, dtype=bool)
        x = self._x
        v_refs = [np.zeros(rs.model.nv) for rs in self.robots]
        applied = [np.zeros(rs.model.nv) for rs in self.robots]
        pipeline: list[list[np.ndarray]] = []
        counters = {"dropped_updates": 0, "saturated_commands": 0, "delayed_steps": f.delay_steps}
        breakdown: dict | None = None
        layer_time = [0.0, 0.0]  # kinematic, dynamic compensation [s]
        has_env = self.environment is not None
        has_laser = has_env and any(rs.laser for rs in self.robots)
        sensing = [has_env and rs.laser is not None for rs in self.robots]
        noisy = f.noise_q > 0 or f.noise_v > 0
        limits = np.where(self._angle_mask, f.breakdown_angle_rad, f.breakdown_position_m)
        rays = [np.full((N, RAYS_RECORDED, 2, 3), np.nan) for _ in self.robots] \
            if has_laser else None
        robots, plants, n = self.robots, self.plants, self.n
        rec_q, rec_v, rec_vc, rec_vref, rec_chi = res.q, res.v, res.v_c, res.v_ref, res.chi_hat
        rec_h = res.h.reshape(N, 3 * n)  # views: one row per sample
        rec_hd = res.h_desired.reshape(N, 3 * n)
        payload_pending = self.payload.mass > 0 and not self._payload_attached
        clock = time.perf_counter
        compile0 = compile_seconds()
        wall0 = clock()
        next_checkpoint = wall0 + checkpoint_every_s
        k = 0
        try:
            for k in range(N):
                t = k * self.control_dt
                if payload_pending:
                    self._attach_payload_if_due(t)
                    payload_pending = not self._payload_attached
                if noisy:
                    meas = [self._measure(p) for p in self.plants]
                    qs = [m[0] for m in meas]
                    vs = [m[1] for m in meas]
                else:
                    qs = [p.q for p in plants]
                    vs = [p.v for p in plants]
                kss = [rs.model.kinematics(q) for rs, q in zip(robots, qs, strict=True)]
                for i, ks in enumerate(kss):
                    x[3 * i : 3 * i + 3] = ks.h
                plan = self.plan.sample(t)
                cmd = self.formation.compute(plan.r_d, plan.r_d_dot, x)
                platforms_xy = np.array([p.q[:2] for p in plants]) if has_env else None
                if has_env:
                    res.min_clearance[k] = self.environment.nearest_clearance(
                        platforms_xy, self._radii
                    )
                x_d = cmd.x_d.reshape(n, 3)
                x_d_dot = cmd.x_d_dot.reshape(n, 3)
                finite = _finite(x)
                for i, rs in enumerate(robots):
                    q, v = qs[i], vs[i]
                    lam_p, cons = (self._platform_terms(i, q, v, platforms_xy)
                                   if sensing[i] else (None, ()))
                    Lambda = rs.secondary.compute(q, lam_p, x_d_dot[i, :2])
                    task = KinematicTask(x_d[i], x_d_dot[i], Lambda)
                    tk = clock()
                    v_c = rs.kinematic.compute(kss[i], q, v, task, self.control_dt, cons)
                    td = clock()
                    v_ref = v_refs[i] = rs.compensation.compute(q, v, v_c)
                    layer_time[0] += td - tk
                    layer_time[1] += clock() - td
                    finite = finite and _finite(v_ref)
                    rec_q[i][k] = q if not noisy else plants[i].q
                    rec_v[i][k] = v if not noisy else plants[i].v
                    rec_vc[i][k] = v_c
                    rec_vref[i][k] = v_ref
                    rec_chi[i][k] = rs.compensation.chi_hat
                if rays is not None:
                    self._record_rays(rays, k, [p.q for p in plants])
                res.t[k] = t
                res.r[k] = cmd.r
                res.r_desired[k] = plan.r_d
                res.r_tilde[k] = cmd.r_tilde
                rec_h[k] = x
                rec_hd[k] = cmd.x_d
                if not finite:
                    raise SimulationError(f"non-finite state or command at t = {t:.3f} s")
                if on_frame is not None:
                    on_frame(t, [p.q for p in self.plants], x.reshape(self.n, 3),
                             cmd.x_d.reshape(self.n, 3))
                reason = (self._breakdown(cmd.r_tilde)
                          if t >= f.breakdown_after_s and _exceeds(cmd.r_tilde, limits) else None)
                if reason is not None and breakdown is None:
                    breakdown = {"t": t, "reason": reason}
                    if f.on_breakdown == "stop":
                        k += 1
                        raise _BreakdownError(reason)
                if k == N - 1:
                    break
                # servo references: delay, loss, saturation (faults), zero-order hold
                new = list(v_refs)  # fresh arrays every step; the plants copy them
                if f.delay_steps > 0:
                    pipeline.append(new)
                    new = pipeline.pop(0) if len(pipeline) > f.delay_steps else None
                if new is not None:
                    if f.drop_probability > 0 and self._fault_rng.random() < f.drop_probability:
                        counters["dropped_updates"] += 1
                    else:
                        applied = new
                if f.saturation:
                    for i, rs in enumerate(self.robots):
                        lim = rs.model.velocity_limit
                        if np.any(np.abs(applied[i]) > lim):
                            counters["saturated_commands"] += 1
                            applied[i] = np.clip(applied[i], -lim, lim)
                if f.unresponsive_robot is not None and t + 1e-12 >= f.unresponsive_at:
                    applied[f.unresponsive_robot] = np.zeros(self.robots[f.unresponsive_robot]
                                                             .model.nv)
                self._plant_batch.step(
                    applied, self.plant_dt, self.substeps, t,
                    self._disturbance if self.disturbance.amplitude != 0.0 else None,
                )
                if progress is not None and k % 50 == 0:
                    progress((k + 1) * self.control_dt)
                if on_checkpoint is not None and time.perf_counter() >= next_checkpoint:
                    tc = time.perf_counter()
                    on_checkpoint(res.truncated(k + 1))
                    cost = time.perf_counter() - tc
                    # never spend more than ~1/6 of the wall time writing checkpoints
                    next_checkpoint = time.perf_counter() + max(checkpoint_every_s, 5.0 * cost)
                if should_stop is not None and should_stop():
                    k += 1  # sample k is complete
                    raise KeyboardInterrupt
            res.n_steps = N
        except _BreakdownError as exc:
            res = res.truncated(k)
            res.completed = False
            res.stop_reason = f"{exc} at t = {breakdown['t']:.3f} s" if breakdown else str(exc)
        except KeyboardInterrupt:
            res = res.truncated(k)
            res.completed = False
            last = float(res.t[-1]) if len(res.t) else 0.0
            res.stop_reason = f"interrupted at t = {last:.3f} s (last complete sample)"
        except Exception as exc:  # noqa: BLE001 - reported, results kept
            res = res.truncated(k)
            res.completed = False
            res.stop_reason = (
                f"{type(exc).__name__} at t = {k * self.control_dt:.3f} s: {exc}"
            )
            res.info["exception"] = exc
        res.wall_time_s = time.perf_counter() - wall0
        res.info["jit_compile_s"] = compile_seconds() - compile0
        res.info["kinematic_fallbacks"] = {
            rs.model.name: rs.kinematic.fallbacks for rs in self.robots
        }
        steps = max(len(res.t), 1) * self.n
        res.info["layer_time_us"] = {
            "kinematic": 1e6 * layer_time[0] / steps,
            "dynamic_compensation": 1e6 * layer_time[1] / steps,
        }
        if rays is not None:
            res.info["laser_rays"] = [a[: len(res.t)] for a in rays]
        res.info["faults"] = counters
        res.info["breakdown"] = breakdown
        res.info["unresponsive"] = self._unresponsive(res)
        return res

    def _record_rays(self, rays: list[np.ndarray], k: int, qs: list[np.ndarray]) -> None:
        """World segments of a few beams of each robot's last scan (for the replay); beams that
        hit nothing are recorded with zero length.
        """
        for i, scan in enumerate(self._last_scans):
            laser = self.robots[i].laser
            if scan is None or laser is None:
                continue
            sel = self._ray_beams.get(len(scan.angles))
            if sel is None:
                sel = np.linspace(0, len(scan.angles) - 1, RAYS_RECORDED).astype(int)
                self._ray_beams[len(scan.angles)] = sel
            mx, my = laser.mount_xy
            _beam_segments(qs[i], mx, my, scan.angles, scan.ranges, sel, laser.max_range,
                           LASER_HEIGHT_M, rays[i][k])

    def _unresponsive(self, res: Results) -> list[str]:
        """Robots that stopped moving while commanded to move, for over a second."""
        out = []
        window = max(1, int(round(1.0 / self.control_dt)))
        for i, rs in enumerate(self.robots):
            if len(res.t) < window:
                continue
            # the platform's inputs: no gravity there, so a lag is not mistaken for a failure
            n_p = rs.model.nv_p
            moving = np.linalg.norm(res.v[i][:, :n_p], axis=1)
            cmd = np.linalg.norm(res.v_c[i][:, :n_p], axis=1)
            bad = (moving < 0.2 * cmd) & (cmd > 0.05)
            run = 0
            for b in bad:
                run = run + 1 if b else 0
                if run >= window:
                    out.append(rs.model.name)
                    break
        return out

    def _disturbance(self, i: int, t: float) -> np.ndarray | None:
        d = self.disturbance
        if d.amplitude == 0.0:
            return None
        return d.amplitude * np.sin(2 * np.pi * d.frequency * t + self._phases[i])


@jit
def _exceeds(r_tilde: np.ndarray, limits: np.ndarray) -> bool:
    """True if any ``|r_tilde_i| > limits_i`` (the breakdown check, cheap when all is well)."""
    for i in range(r_tilde.shape[0]):
        if abs(r_tilde[i]) > limits[i]:
            return True
    return False


@jit
def _finite(a: np.ndarray) -> bool:
    """True if every entry of the 1-D array a is finite."""
    for i in range(a.shape[0]):
        if not math.isfinite(a[i]):
            return False
    return True


@jit
def _beam_segments(q, mx, my, angles, ranges, sel, max_range, height, seg) -> None:
    """World segments (RAYS_RECORDED, 2, 3) of the beams ``sel`` of a scan from pose q[:3] with
    the laser at (mx, my) in the platform frame; beams that hit nothing have zero length.
    """
    x, y, th = q[0], q[1], q[2]
    c, s = math.cos(th), math.sin(th)
    ox, oy = x + c * mx - s * my, y + s * mx + c * my
    for m in range(sel.shape[0]):
        b = sel[m]
        a = th + angles[b]
        rng = ranges[b] if ranges[b] < max_range else 0.0  # hits only
        seg[m, 0, 0], seg[m, 0, 1], seg[m, 0, 2] = ox, oy, height
        seg[m, 1, 0] = ox + rng * math.cos(a)
        seg[m, 1, 1] = oy + rng * math.sin(a)
        seg[m, 1, 2] = height
