"""The formation layer (paper §4-§6.1): the virtual structure (prism) and its controller.

One import for its three modules: :mod:`mobman.control.formation_kinematics` (the conventions
of x and r, r = f(x), x = f^-1(r), J_F and J_F^-1, eq. 4-5),
:mod:`mobman.control.virtual_structure` (:class:`Formation`, the checked maps of one team) and
:mod:`mobman.control.formation_control` (:class:`FormationController`, eq. 7).
"""

from __future__ import annotations

from mobman.control.formation_control import FormationCommand, FormationController
from mobman.control.formation_kinematics import (
    strip_handedness,
    structure_variable_names,
    wrap_angle,
)
from mobman.control.virtual_structure import Formation

__all__ = [
    "Formation",
    "FormationCommand",
    "FormationController",
    "strip_handedness",
    "structure_variable_names",
    "wrap_angle",
]
