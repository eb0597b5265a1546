"""mobman's simulated robots (``[plant] engine = "pinocchio"``): eq. 3 with the true parameters.

:class:`PinocchioPlant` implements :class:`mobman.world.plant.Plant`: every robot's true model
(:class:`mobman.world.plant.RobotPlant`, stepped together by
:class:`mobman.world.plant.PlantBatch`) with
the bounded disturbance d(t) of eq. 3, a payload as point masses at the end-effectors, and a
world of obstacles (:class:`mobman.world.environment.Environment`) that the robots' lasers
(:class:`mobman.world.sensing.LaserRangefinder`) see, with the other platforms as discs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mobman.errors import SimulationError
from mobman.robots.model import MobileManipulator
from mobman.world.environment import Environment
from mobman.world.plant import GroundTruth, PlantBatch, RobotPlant, step_ticks
from mobman.world.sensing import LaserRangefinder, Scan

__all__ = ["Disturbance", "PinocchioPlant"]


@dataclass
class Disturbance:
    """Bounded disturbance d(t) of eq. 3 [velocity units]:
    ``d_i(t) = amplitude * sin(2 pi frequency t + phase_i)``, phases random from ``seed``.
    """

    amplitude: float = 0.0
    frequency: float = 0.5
    seed: int = 0


class PinocchioPlant:
    """The robots of eq. 3 integrated at ``plant_dt``, in a world of obstacles.

    Args:
        models: per robot, the *true* model (true parameters), in formation order.
        q0: per robot, the initial configuration (nq,).
        plant_dt: the integration step [s]; :meth:`step` durations are multiples of it.
        environment: the obstacles (None: the plant knows none, the clearance is NaN).
        lasers: per robot, its laser or None (default: no laser at all).
        disturbance: d(t) of eq. 3 (default: none).

    """

    def __init__(
        self, models: Sequence[MobileManipulator], q0: Sequence[np.ndarray], plant_dt: float,
        environment: Environment | None = None,
        lasers: Sequence[LaserRangefinder | None] | None = None,
        disturbance: Disturbance | None = None,
    ) -> None:
        models = list(models)
        if len(q0) != len(models):
            raise SimulationError(f"PinocchioPlant: {len(models)} models but {len(q0)} "
                                  "initial configurations")
        if not (math.isfinite(plant_dt) and plant_dt > 0):
            raise SimulationError(f"PinocchioPlant: plant_dt must be > 0 [s], got {plant_dt!r}")
        self.models = models
        self.plants = [RobotPlant(m, q) for m, q in zip(models, q0, strict=True)]
        self.batch = PlantBatch(self.plants)
        self.plant_dt = float(plant_dt)
        self.environment = environment
        self.lasers = list(lasers) if lasers is not None else [None] * len(models)
        if len(self.lasers) != len(models):
            raise SimulationError(f"PinocchioPlant: {len(models)} models but "
                                  f"{len(self.lasers)} laser entries")
        self.disturbance = disturbance or Disturbance()
        rng = np.random.default_rng(self.disturbance.seed)
        self._phases = [rng.uniform(0, 2 * np.pi, m.nv) for m in models]
        self._radii = np.array([m.footprint_radius for m in models])
        self._xy: np.ndarray | None = None  # platform positions of the current state
        self.payload_mass = 0.0  #: the attached payload [kg] (0: none)

    @property
    def n_robots(self) -> int:
        """Number of robots."""
        return len(self.plants)

    def measure(self) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Per robot (q, v): the exact state (the simulation's fault channel adds noise)."""
        return [p.q for p in self.plants], [p.v for p in self.plants]

    def ground_truth(self) -> GroundTruth:
        """The state and the smallest clearance between platforms and obstacles [m]."""
        clearance = math.nan
        if self.environment is not None:
            clearance = self.environment.nearest_clearance(self._platforms_xy(), self._radii)
        return GroundTruth(*self.batch.state(), clearance)

    def step(self, v_refs: Sequence[np.ndarray], t: float, duration: float) -> None:
        """``duration / plant_dt`` ticks from time ``t`` under the held ``v_refs``.

        Raises:
            SimulationError: ``duration`` is not a positive multiple of ``plant_dt``, a
                non-finite reference, or the state left the valid domain.

        """
        substeps = step_ticks(duration, self.plant_dt, v_refs, len(self.plants))
        dist = self._disturbance if self.disturbance.amplitude != 0.0 else None
        self._xy = None
        self.batch.step(v_refs, self.plant_dt, substeps, t, dist)

    def scan(self, i: int) -> Scan | None:
        """Robot i's laser scan from its true pose (the others' platforms seen as discs)."""
        laser = self.lasers[i]
        if laser is None:
            return None
        return laser.scan(self.plants[i].q[:3], self.environment, self._platforms_xy(),
                          self._radii, exclude=i)

    def attach_payload(self, mass: float) -> None:
        """Point masses of ``mass / n`` [kg] at every end-effector (the true models only)."""
        if not (math.isfinite(mass) and mass >= 0):
            raise SimulationError(f"payload mass must be >= 0 kg, got {mass!r}")
        share = mass / len(self.plants)
        for plant, model in zip(self.plants, self.models, strict=True):
            plant.set_model(model.with_payload(share))
        self.payload_mass = float(mass)

    def _platforms_xy(self) -> np.ndarray:
        if self._xy is None:
            self._xy = self.batch.positions_xy()
        return self._xy

    def _disturbance(self, i: int, t: float) -> np.ndarray | None:
        d = self.disturbance
        return d.amplitude * np.sin(2 * np.pi * d.frequency * t + self._phases[i])
