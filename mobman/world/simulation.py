"""The closed loop of Fig. 1: a plant, the fault channel, the team controller, a recorder.

:class:`Simulation` is the loop and nothing else. Every control period (zero-order hold on
``v_ref`` in between):

    plant.ground_truth / plant.measure -> FaultChannel.measure (noise)
      -> TeamController.step (planning -> eq. 7 -> per robot eq. 18, eq. 13 / QP, eq. 20/25)
      -> Recorder.record -> FaultChannel.command (delay, drops, saturation) -> plant.step

The plant is any :class:`mobman.world.plant.Plant`; the scenario builder
(:func:`mobman.experiments.runner.build_simulation`) uses
:class:`mobman.world.pinocchio_plant.PinocchioPlant`.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mobman.control.governor import STALLED_SIGMA
from mobman.control.team import RobotController, TeamCommand, TeamController
from mobman.errors import SimulationError
from mobman.files import ensure_dir
from mobman.jit import compile_seconds, initialize
from mobman.world.environment import Environment
from mobman.world.faults import FaultChannel, Faults
from mobman.world.pinocchio_plant import Disturbance
from mobman.world.plant import Plant
from mobman.world.recorder import (
    LASER_HEIGHT_M,
    RAYS_RECORDED,
    BreakdownError,
    DiskArrays,
    Recorder,
    Results,
    memory_budget_bytes,
    recording_bytes,
)
from mobman.world.recorder import unresponsive_robots as _unresponsive_robots
from mobman.world.safety import footprint_gaps

#: a recording larger than this streams to ``recording_dir`` (when one is given) [bytes]
STREAM_ABOVE_BYTES = 256 << 20


class BlockedError(Exception):
    """The safety governor kept the team stopped past its timeout (reported in the results)."""


class EnvelopeStopError(Exception):
    """The envelope supervisor brought the team to a stop (reported in the results)."""


__all__ = ["LASER_HEIGHT_M", "RAYS_RECORDED", "Disturbance", "Faults", "Payload", "Results",
           "RobotController", "Simulation"]


@dataclass
class Payload:
    """Mass carried by the end-effectors: ``mass`` [kg] in total, shared equally, from
    ``attach_time`` [s] on. It changes the plant only (the controller does not know it).
    """

    mass: float = 0.0
    attach_time: float = 0.0


class Simulation:
    """The closed loop of Fig. 1 for n >= 3 robots.

    Args:
        team: the controller (:class:`mobman.control.team.TeamController`).
        plant: the robots (:class:`mobman.world.plant.Plant`), in the team's order.
        duration: simulated time [s], sampled every ``team.control_dt``.
        faults: :class:`mobman.world.faults.Faults` (default: none).
        payload: :class:`Payload` (default: none).
        environment: the obstacles, for viewers and reports (default: the plant's, if any).
        recording_dir: a folder (created if missing, with its parents) the recording
            streams to when it is larger than ``STREAM_ABOVE_BYTES`` (the results' arrays are
            then disk-backed, bounded by the free disk space instead of a quarter of the
            memory; close ``results.info["recording"]`` once they are saved); None: in memory.

    """

    def __init__(
        self, team: TeamController, plant: Plant, duration: float,
        faults: Faults | None = None, payload: Payload | None = None,
        environment: Environment | None = None,
        recording_dir: str | os.PathLike | None = None,
    ) -> None:
        if not isinstance(plant, Plant):
            raise SimulationError(f"plant: {type(plant).__name__} does not implement "
                                  "mobman.world.plant.Plant (measure, step, scan, attach_payload, "
                                  "ground_truth)")
        self.team = team
        self.plant = plant
        self.n = team.n
        self.duration = float(duration)
        self.control_dt = team.control_dt
        self.faults = faults or Faults()
        self.channel = FaultChannel(self.faults, team.models)
        self.payload = payload or Payload()
        self.payload_attached = False
        self.environment = environment if environment is not None else getattr(
            plant, "environment", None)
        #: robots whose controllers use a laser: the plant is asked for their scans
        self.sensing = [i for i, rc in enumerate(team.robots) if rc.avoidance is not None]
        samples = int(round(self.duration / self.control_dt)) + 1
        need, budget = recording_bytes(team, samples, bool(self.sensing)), memory_budget_bytes()
        #: where the recording streams to (a folder), or None: in memory
        self.recording_dir = None
        if recording_dir is not None and need > STREAM_ABOVE_BYTES:
            self.recording_dir = Path(recording_dir)
            existing = self.recording_dir.parent
            while not existing.exists() and existing != existing.parent:
                existing = existing.parent  # the run folder may not exist yet
            free = shutil.disk_usage(existing).free
            if 2 * need > free:  # the recording, then timeseries.npz written from it
                raise SimulationError(
                    f"recording {samples} control samples takes {need / 2**30:.1f} GiB twice "
                    f"(the stream, then timeseries.npz), more than the {free / 2**30:.1f} GiB "
                    f"free on {existing}: shorten the run (duration), lower "
                    "the control rate (rates.control_hz) or free disk space")
        elif need > budget:
            raise SimulationError(
                f"recording {samples} control samples would take {need / 2**30:.1f} GiB, more "
                f"than the {budget / 2**30:.1f} GiB a run may take (a quarter of the memory "
                "this process may take: RAM, rlimit, cgroup): shorten the run (duration) or "
                "lower the control rate "
                "(rates.control_hz), or give the simulation a recording_dir (mobman run does: "
                "the recording then streams to the run folder)")
        #: what the checks before the run accepted within their margins (the scenario builder
        #: fills it)
        self.feasibility_warnings: list[str] = []
        initialize()  # the compiled kernels' runtime, once per process

    @property
    def robots(self) -> list[RobotController]:
        """The team's per-robot layers."""
        return self.team.robots

    @property
    def plan(self):  # noqa: ANN201 - FormationPlan
        """The planning layer."""
        return self.team.plan

    @property
    def formation(self):  # noqa: ANN201 - FormationController
        """The formation controller (eq. 7)."""
        return self.team.formation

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
        team, plant, channel, dt, n = self.team, self.plant, self.channel, self.control_dt, self.n
        N = int(round(self.duration / dt)) + 1
        spill = None
        if self.recording_dir is not None:
            spill = DiskArrays(ensure_dir(self.recording_dir))
        rec = Recorder(team, N, self.faults, bool(self.sensing), checkpoint_every_s, spill)
        sensing = [i in self.sensing for i in range(n)]  # per robot: its scan is asked for
        any_sensing = bool(self.sensing)
        t_layers0 = dict(team.layer_time_s)
        compile0, wall0 = compile_seconds(), time.perf_counter()
        k, completed, reason = 0, False, ""
        try:
            for k in range(N):
                t = k * dt
                self._attach_payload_if_due(t)
                truth = plant.ground_truth()
                q, v = channel.measure(*plant.measure())
                scans = [plant.scan(i) if s else None for i, s in enumerate(sensing)] \
                    if any_sensing else None
                cmd = team.step(t, q, v, scans)
                rec.record(k, cmd, truth, scans)
                if on_frame is not None:
                    on_frame(t, truth.q, cmd.x.reshape(n, 3), cmd.x_d.reshape(n, 3))
                if rec.check_breakdown(t, cmd.r_tilde):
                    k += 1
                    raise BreakdownError(rec.breakdown["reason"])
                if cmd.governor is not None and cmd.governor.blocked:
                    k += 1
                    raise BlockedError(self._blocked_reason(cmd, truth.q))
                if cmd.envelope is not None and cmd.envelope.status == "stopped":
                    k += 1
                    raise EnvelopeStopError(cmd.envelope.reason)
                if k == N - 1:
                    break
                plant.step(channel.command(cmd.v_ref, t), t, dt)
                if progress is not None and k % 50 == 0:
                    progress((k + 1) * dt)
                rec.checkpoint(k + 1, on_checkpoint)
                if should_stop is not None and should_stop():
                    k += 1  # sample k is complete
                    raise KeyboardInterrupt
            k, completed = N, True
        except BreakdownError as exc:
            reason = f"{exc} at t = {rec.breakdown['t']:.3f} s"
        except (BlockedError, EnvelopeStopError) as exc:
            reason = str(exc)
        except KeyboardInterrupt:
            last = (k - 1) * dt if k > 0 else 0.0
            reason = f"interrupted at t = {last:.3f} s (last complete sample)"
        except Exception as exc:  # noqa: BLE001 - reported, results kept
            reason = f"{type(exc).__name__} at t = {k * dt:.3f} s: {exc}"
            rec.res.info["exception"] = exc
        res = rec.results(k, completed, reason)
        if spill is not None:
            res.info["recording"] = spill  # the caller closes it once the arrays are saved
        self._report(res, time.perf_counter() - wall0, compile_seconds() - compile0, t_layers0)
        return res

    def _blocked_reason(self, cmd: TeamCommand, q: list[np.ndarray]) -> str:
        """Which robot the safety governor stopped, by what, for how long: the robot and the
        clearance that held the team (:class:`mobman.control.governor.GovernorState`), the
        safety filter's hold named as such.
        """
        g = cmd.governor
        team = self.team
        robot, clearance = g.robot, g.clearance
        radii = np.array([m.footprint_radius for m in team.models])
        pairs, gaps = footprint_gaps([qi[None, :] for qi in q], radii, self.environment)
        if robot < 0:  # no clearance this step (the safety filter let go): the nearest pair's
            robot = pairs[int(np.argmin(gaps[0]))][0]
        label = team.labels[robot]
        av = team.robots[robot].avoidance
        source = None if av is None else av.clearance_source
        # what is nearest to the robot's footprint now: (gap [m], team-mate index or "obstacle m")
        mine = [(gaps[0, c], pair[1] if pair[0] == robot else pair[0])
                for c, pair in enumerate(pairs) if robot in pair]
        by = "safety.stop_distance"
        if av is None or g.filter_held:  # held by the safety filter: the nearest footprint
            clearance, near = min(mine, key=lambda m: m[0])
            what = _named_near(near, team.labels)
            margin = team.safety_filter.margin if team.safety_filter is not None else 0.0
            by = f"held by the safety filter, safety.filter_margin = {margin:g} m"
        elif isinstance(source, tuple):
            what = f"team-mate {team.labels[source[1]]}"
        else:  # a laser return: the obstacle or team-mate nearest to the footprint
            what = "a laser return"
            if mine:
                what += f" (nearest: {_named_near(min(mine, key=lambda m: m[0])[1], team.labels)})"
        stopped = team.governor.stopped_time_s
        return (f"blocked: the safety governor held the team below "
                f"{100 * STALLED_SIGMA:.0f} % of its planned speed for {g.stopped_s:.1f} s "
                f"without a break (safety.blocked_timeout, governor.stalled_s; stopped "
                f"outright for {stopped:.2f} s in all, governor.stopped_s), {label} "
                f"{clearance:.3f} m from {what} ({by}) at t = {cmd.t:.3f} s")

    def _attach_payload_if_due(self, t: float) -> None:
        p = self.payload
        if self.payload_attached or p.mass <= 0 or t + 1e-12 < p.attach_time:
            return
        self.plant.attach_payload(p.mass)
        self.payload_attached = True

    def _report(self, res: Results, wall_s: float, compile_s: float, t_layers0: dict) -> None:
        """Run metadata in ``res.info``: timings, fallbacks, faults, unresponsive robots."""
        team = self.team
        res.wall_time_s = wall_s
        res.info["jit_compile_s"] = compile_s
        res.info["kinematic_fallbacks"] = {rc.model.name: rc.kinematic.fallbacks
                                           for rc in team.robots}
        res.info["v_ref_saturated_steps"] = {rc.model.name: rc.compensation.saturated_steps
                                             for rc in team.robots}
        res.info["v_ref_envelope_ratio_max"] = {
            rc.model.name: rc.compensation.max_envelope_ratio for rc in team.robots}
        env = team.envelope
        res.info["envelope"] = {
            "status": env.state.status, "reason": env.state.reason,
            "robot": team.labels[env.state.robot] if env.state.robot >= 0 else None,
            "joint": env.state.joint or None, "quantity": env.state.quantity or None,
            "t_trip": env.state.t_trip if env.tripped else None,
            "stop_steps": {rc.model.name: int(env.acted_steps[i])
                           for i, rc in enumerate(team.robots)},
        }
        res.info["adaptation"] = {
            rc.model.name: rc.compensation.report(self.control_dt) for rc in team.robots}
        steps = max(len(res.t), 1) * self.n
        res.info["layer_time_us"] = {
            k: 1e6 * (team.layer_time_s[k] - t_layers0[k]) / steps for k in team.layer_time_s
        }
        res.info["faults"] = dict(self.channel.counters)
        gov = team.governor
        res.info["governor"] = None if gov is None else {
            "slowed_s": gov.slowed_time_s, "stopped_s": gov.stopped_time_s,
            # the last stretch held below STALLED_SIGMA of the planned speed (blocked_timeout)
            "stalled_s": gov.stopped_s,
            "trajectory_time_s": gov.tau,  # how far along the planned trajectory it got
        }
        acq = team.acquisition
        res.info["acquisition_time_s"] = 0.0 if acq is None else acq.acquisition_time_s
        filt = team.safety_filter
        res.info["safety_filter"] = None if filt is None else {
            "active_steps": filt.active_steps, "active_s": filt.active_steps * self.control_dt,
            "max_change": filt.max_change,  # relative to the velocity limit
            "min_barrier_m": filt.min_barrier if filt.min_barrier < float("inf") else None,
            "fallbacks": filt.fallbacks,
        }
        tip = team.tip_over
        res.info["tip_over"] = None if not tip.robots else {
            "robots": [team.models[i].name for i in tip.robots],
            "active_steps": tip.active_steps, "active_s": tip.active_steps * self.control_dt,
            "max_lateral_ratio": tip.max_lateral_ratio,
        }
        contacts = getattr(self.plant, "contacts", None)
        if callable(contacts):  # a physics plant's contact log
            res.info["contacts"] = contacts()
        self_contacts = getattr(self.plant, "self_contacts", None)
        if callable(self_contacts):  # ... and its robots' own bodies against each other
            res.info["self_contacts"] = self_contacts()
        res.info["unresponsive"] = _unresponsive_robots(res, team.models, self.control_dt)


def _named_near(near: int | str, labels: Sequence[str]) -> str:
    """A footprint's neighbour in words: ``environment.obstacles.<m>`` for ``"obstacle m"``
    (:func:`mobman.world.safety.footprint_gaps`), else the team-mate's label.
    """
    if isinstance(near, str):
        return f"environment.obstacles.{int(near.split()[1])}"
    return f"team-mate {labels[near]}"
