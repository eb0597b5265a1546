"""The module paths of mobman 0.1 before the subpackages (``mobman.robot``,
``mobman.kinematic.qp``, ``mobman.control.formation_kinematics``, ``mobman.control.scan``, ...),
kept importable: each old name is the new module itself.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
from types import ModuleType

MOVED = {
    "mobman.avoidance": "mobman.control.avoidance",
    "mobman.bench": "mobman.experiments.bench",
    "mobman.bench_peers": "mobman.experiments.bench_peers",
    "mobman.catalog": "mobman.robots.catalog",
    "mobman.dynamic_compensation": "mobman.control.compensation",
    "mobman.environment": "mobman.world.environment",
    "mobman.faults": "mobman.world.faults",
    "mobman.formation": "mobman.control.formation",
    "mobman.geometry": "mobman.robots.visual",
    "mobman.kinematic": "mobman.control.kinematic",
    "mobman.kinematic.base": "mobman.control.kinematic.base",
    "mobman.kinematic.pinv": "mobman.control.kinematic.pinv",
    "mobman.kinematic.qp": "mobman.control.kinematic.qp",
    "mobman.kinematic.secondary": "mobman.control.kinematic.secondary",
    "mobman.mujoco_assets": "mobman.robots.collision",
    "mobman.mujoco_plant": "mobman.world.mujoco_plant",
    "mobman.mujoco_scene": "mobman.world.mujoco_scene",
    "mobman.pinocchio_plant": "mobman.world.pinocchio_plant",
    "mobman.planning": "mobman.control.planning",
    "mobman.plant": "mobman.world.plant",
    "mobman.platforms": "mobman.robots.platforms",
    "mobman.plots": "mobman.viz.figures",
    "mobman.progress": "mobman.experiments.progress",
    "mobman.recorder": "mobman.world.recorder",
    "mobman.robot": "mobman.robots.model",
    "mobman.run_folder": "mobman.experiments.run_folder",
    "mobman.runner": "mobman.experiments.runner",
    "mobman.safety": "mobman.world.safety",
    "mobman.scenario": "mobman.experiments.scenario",
    "mobman.sensing": "mobman.world.sensing",
    "mobman.simulation": "mobman.world.simulation",
    "mobman.sweep": "mobman.experiments.sweep",
    "mobman.team_controller": "mobman.control.team",
    "mobman.urdf_check": "mobman.robots.urdf_check",
    "mobman.validation": "mobman.experiments.validation",
    "mobman.world.mujoco_assets": "mobman.robots.collision",
    "mobman.control.formation_kinematics": "mobman.control.formation.kinematics",
    "mobman.control.virtual_structure": "mobman.control.formation.virtual_structure",
    "mobman.control.formation_control": "mobman.control.formation.controller",
    "mobman.control.impedance": "mobman.control.avoidance.impedance",
    "mobman.control.teammates": "mobman.control.avoidance.teammates",
    "mobman.control.scan": "mobman.control.avoidance.scan",
}


class _Alias(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds an old module name and loads it as the new module (one object, two names)."""

    def find_spec(self, fullname: str, path=None, target=None):  # noqa: ANN001
        if fullname not in MOVED:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec) -> ModuleType:  # noqa: ANN001
        return importlib.import_module(MOVED[spec.name])

    def exec_module(self, module: ModuleType) -> None:
        pass


def install() -> None:
    """Put the finder first on ``sys.meta_path`` (before the path finder, which would load a
    second copy of a moved submodule under its old name), once.
    """
    if not any(isinstance(f, _Alias) for f in sys.meta_path):
        sys.meta_path.insert(0, _Alias())
