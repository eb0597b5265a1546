"""Faults injected between the plant and the controller (``[faults]``, reliability testing).

:class:`FaultChannel` sits on both wires of the loop: plant -> controller (measurement noise)
and controller -> plant (delayed servo references, lost updates, actuator saturation, a robot
that stops responding). With :class:`Faults` at its defaults it passes everything through.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mobman.errors import SimulationError
from mobman.robots.model import MobileManipulator

__all__ = ["FaultChannel", "Faults"]


@dataclass
class Faults:
    """Faults injected in the loop, each off by default.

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


class FaultChannel:
    """The wires between plant and controller, with the faults of :class:`Faults`.

    Args:
        faults: what to inject.
        models: the robots (their velocity limits and sizes), in formation order.

    Attributes:
        counters: ``dropped_updates``, ``saturated_commands`` (robot-steps clipped) and
            ``delayed_steps`` (the configured delay).

    """

    def __init__(self, faults: Faults, models: Sequence[MobileManipulator]) -> None:
        n = len(models)
        f = faults
        if f.unresponsive_robot is not None and not 0 <= f.unresponsive_robot < n:
            raise SimulationError(
                f"faults.unresponsive_robot must be in [0, {n}), got {f.unresponsive_robot}"
            )
        if f.on_breakdown not in ("stop", "continue"):
            raise SimulationError("faults.on_breakdown must be 'stop' or 'continue'")
        self.faults = f
        self._limits = [m.velocity_limit for m in models]
        self._sizes = [m.nv for m in models]
        self._rng = np.random.default_rng(f.seed + 7919)
        self.noisy = f.noise_q > 0 or f.noise_v > 0
        self._passthrough = not (f.delay_steps > 0 or f.drop_probability > 0 or f.saturation
                                 or f.unresponsive_robot is not None)
        self.reset()

    def reset(self) -> None:
        """Empty the delay line, zero the held references and the counters (not the noise)."""
        self._pipeline: list[list[np.ndarray]] = []
        self._applied = [np.zeros(nv) for nv in self._sizes]
        self.counters = {"dropped_updates": 0, "saturated_commands": 0,
                         "delayed_steps": self.faults.delay_steps}

    def measure(
        self, q: list[np.ndarray], v: list[np.ndarray]
    ) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """The measurements the controller sees: the plant's, plus noise."""
        if not self.noisy:
            return q, v
        f, rng = self.faults, self._rng
        qs, vs = [], []
        for qi, vi in zip(q, v, strict=True):
            if f.noise_q > 0:
                qi = qi + rng.normal(0.0, f.noise_q, qi.shape)
            if f.noise_v > 0:
                vi = vi + rng.normal(0.0, f.noise_v, vi.shape)
            qs.append(qi)
            vs.append(vi)
        return qs, vs

    def command(self, v_refs: Sequence[np.ndarray], t: float) -> list[np.ndarray]:
        """The servo references that reach the robots at time ``t`` [s] (held until the next
        call): delayed, possibly lost, clipped, zero for an unresponsive robot.
        """
        if self._passthrough:
            self._applied = list(v_refs)
            return self._applied
        f = self.faults
        new: list[np.ndarray] | None = list(v_refs)
        if f.delay_steps > 0:
            self._pipeline.append(new)
            new = self._pipeline.pop(0) if len(self._pipeline) > f.delay_steps else None
        if new is not None:
            if f.drop_probability > 0 and self._rng.random() < f.drop_probability:
                self.counters["dropped_updates"] += 1
            else:
                self._applied = new
        applied = self._applied
        if f.saturation:
            for i, lim in enumerate(self._limits):
                if np.any(np.abs(applied[i]) > lim):
                    self.counters["saturated_commands"] += 1
                    applied[i] = np.clip(applied[i], -lim, lim)
        if f.unresponsive_robot is not None and t + 1e-12 >= f.unresponsive_at:
            applied[f.unresponsive_robot] = np.zeros(self._sizes[f.unresponsive_robot])
        return applied
