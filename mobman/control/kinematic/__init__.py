"""Kinematic control layer (paper §6.2): eq. 13 and a QP variant, chosen by name.

The interface is :mod:`mobman.control.kinematic.base`; eq. 13 is
:mod:`mobman.control.kinematic.pinv`; the QP variant is :mod:`mobman.control.kinematic.qp`
(its problem in :mod:`mobman.control.kinematic.qp_problem`, its solvers in
:mod:`mobman.control.kinematic.backends`); Lambda (eq. 18) is
:mod:`mobman.control.kinematic.secondary`.

>>> from mobman.control.kinematic import make_kinematic_controller
>>> ctrl = make_kinematic_controller("pinv", robot, gains)   # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from mobman.control.kinematic.base import (
    KinematicController,
    KinematicGains,
    KinematicTask,
    PlatformConstraint,
)
from mobman.control.kinematic.pinv import PseudoInverseController
from mobman.errors import ScenarioError, did_you_mean


def _qp_controller(robot: Any, gains: KinematicGains, **options: Any) -> KinematicController:
    """:class:`mobman.control.kinematic.qp.QPController` (its solvers imported on first use)."""
    from mobman.control.kinematic.qp import QPController

    return QPController(robot, gains, **options)


#: The kinematic controllers by registry name.
KINEMATIC_METHODS: dict[str, Callable[..., KinematicController]] = {
    "pinv": PseudoInverseController,
    "qp": _qp_controller,
}


def __getattr__(name: str) -> Any:
    """``QPController``, imported on first access (the QP solvers load with it)."""
    if name == "QPController":
        from mobman.control.kinematic.qp import QPController

        return QPController
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def make_kinematic_controller(
    method: str, robot: Any, gains: KinematicGains, **options: Any
) -> KinematicController:
    """Build a kinematic controller by registry name (``"pinv"``, ``"qp"``).

    Raises:
        ScenarioError: unknown method, listing the valid ones.

    """
    try:
        factory = KINEMATIC_METHODS[method]
    except KeyError:
        raise ScenarioError(
            "method", f"unknown method {method!r}{did_you_mean(method, KINEMATIC_METHODS)}; "
            f"valid: {', '.join(KINEMATIC_METHODS)}"
        ) from None
    return factory(robot, gains, **options)


__all__ = [
    "KINEMATIC_METHODS",
    "KinematicController",
    "KinematicGains",
    "KinematicTask",
    "PlatformConstraint",
    "PseudoInverseController",
    "QPController",
    "make_kinematic_controller",
]
