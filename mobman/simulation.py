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
from .kinematic.base import KinematicController, KinematicTask, PlatformConstraint
from .kinematic.secondary import SecondaryObjectives
from .planning import FormationPlan
from .plant import RobotPlant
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


class Simulation:
    """The closed loop of Fig. 1 for n >= 3 robots.

    Args:
        robots: one :class:`RobotSetup` per robot, in formation order R1..Rn.
        plan: the planning layer (desired r and r_dot).
        formation: the formation controller (eq. 7).
        duration: simulated time [s].
        plant_dt: plant step [s]; control_dt: control period [s] (a multiple of plant_dt).
        environment: obstacles (None: free space).
        payload: :class:`Payload`; disturbance: :class:`Disturbance`.

    """

    def __init__(
        self, robots: Sequence[RobotSetup], plan: FormationPlan, formation: FormationController,
        duration: float, plant_dt: float = 1e-3, control_dt: float = 1e-2,
        environment: Environment | None = None, payload: Payload | None = None,
        disturbance: Disturbance | None = None,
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
        self.plants = [RobotPlant(rs.true_model, rs.q0) for rs in self.robots]
        self._payload_attached = False
        rng = np.random.default_rng(self.disturbance.seed)
        self._phases = [rng.uniform(0, 2 * np.pi, rs.model.nv) for rs in self.robots]
        self._radii = np.array([rs.model.footprint_radius for rs in self.robots])
        self._x = np.empty(3 * self.n)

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
        others = np.delete(platforms_xy, i, axis=0)
        radii = np.delete(self._radii, i)
        scan = rs.laser.scan(q[:3], self.environment, others, radii)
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

    def run(
        self, progress: Callable[[float], None] | None = None,
        on_frame: Callable[[float, list[np.ndarray], np.ndarray, np.ndarray], None] | None = None,
        should_stop: Callable[[], bool] | None = None,
    ) -> Results:
        """Run the closed loop; returns the recorded :class:`Results`.

        A ``KeyboardInterrupt`` or an exception inside a layer stops the run: the results up to
        the last complete step are returned with ``completed = False`` and the reason.
        """
        n_steps = int(round(self.duration / self.control_dt))
        N = n_steps + 1
        nvar = self.formation.formation.n_vars
        res = Results(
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
        x = self._x
        v_refs = [np.zeros(rs.model.nv) for rs in self.robots]
        wall0 = time.perf_counter()
        k = 0
        try:
            for k in range(N):
                t = k * self.control_dt
                self._attach_payload_if_due(t)
                qs = [p.q for p in self.plants]
                vs = [p.v for p in self.plants]
                kss = [rs.model.kinematics(q) for rs, q in zip(self.robots, qs, strict=True)]
                for i, ks in enumerate(kss):
                    x[3 * i : 3 * i + 3] = ks.h
                plan = self.plan.sample(t)
                cmd = self.formation.compute(plan.r_d, plan.r_d_dot, x)
                platforms_xy = np.array([q[:2] for q in qs])
                if self.environment is not None and len(self.environment.obstacles) + self.n:
                    res.min_clearance[k] = float(
                        np.min(self.environment.clearances(platforms_xy, self._radii))
                    )
                for i, rs in enumerate(self.robots):
                    q, v = qs[i], vs[i]
                    lam_p, cons = self._platform_terms(i, q, v, platforms_xy)
                    Lambda = rs.secondary.compute(q, lam_p)
                    task = KinematicTask(
                        cmd.x_d[3 * i : 3 * i + 3], cmd.x_d_dot[3 * i : 3 * i + 3], Lambda
                    )
                    v_c = rs.kinematic.compute(kss[i], q, v, task, self.control_dt, cons)
                    v_refs[i] = rs.compensation.compute(q, v, v_c)
                    res.q[i][k] = q
                    res.v[i][k] = v
                    res.v_c[i][k] = v_c
                    res.v_ref[i][k] = v_refs[i]
                    res.chi_hat[i][k] = rs.compensation.chi_hat
                res.t[k] = t
                res.r[k] = cmd.r
                res.r_desired[k] = plan.r_d
                res.r_tilde[k] = cmd.r_tilde
                res.h[k] = x.reshape(self.n, 3)
                res.h_desired[k] = cmd.x_d.reshape(self.n, 3)
                if not np.all(np.isfinite(x)) or not all(np.all(np.isfinite(u)) for u in v_refs):
                    raise SimulationError(f"non-finite state or command at t = {t:.3f} s")
                if on_frame is not None:
                    on_frame(t, qs, x.reshape(self.n, 3), cmd.x_d.reshape(self.n, 3))
                if k == N - 1:
                    break
                for _ in range(self.substeps):
                    ts = t
                    for i, plant in enumerate(self.plants):
                        plant.step(v_refs[i], self.plant_dt, self._disturbance(i, ts))
                    t += self.plant_dt
                if progress is not None and k % 50 == 0:
                    progress(t)
                if should_stop is not None and should_stop():
                    raise KeyboardInterrupt
            res.n_steps = N
        except KeyboardInterrupt:
            res = res.truncated(k)
            res.completed = False
            res.stop_reason = f"interrupted at t = {k * self.control_dt:.3f} s"
        except Exception as exc:  # noqa: BLE001 - reported, results kept
            res = res.truncated(k)
            res.completed = False
            res.stop_reason = (
                f"{type(exc).__name__} at t = {k * self.control_dt:.3f} s: {exc}"
            )
            res.info["exception"] = exc
        res.wall_time_s = time.perf_counter() - wall0
        res.info["kinematic_fallbacks"] = {
            rs.model.name + f"#{i}": rs.kinematic.fallbacks for i, rs in enumerate(self.robots)
        }
        return res

    def _disturbance(self, i: int, t: float) -> np.ndarray | None:
        d = self.disturbance
        if d.amplitude == 0.0:
            return None
        return d.amplitude * np.sin(2 * np.pi * d.frequency * t + self._phases[i])
