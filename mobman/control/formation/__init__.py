"""The formation layer (paper §4-§6.1): the virtual structure (prism) and its controller.

Its modules: :mod:`mobman.control.formation.kinematics` (the conventions of x and r,
r = f(x), x = f^-1(r), J_F and J_F^-1, eq. 4-5, compiled kernels),
:mod:`mobman.control.formation.virtual_structure` (:class:`Formation`, the checked maps of one
team) and :mod:`mobman.control.formation.controller` (:class:`FormationController`, eq. 7);
their main names are importable from here.
"""

from __future__ import annotations

from mobman.control.formation.controller import FormationCommand, FormationController
from mobman.control.formation.kinematics import (
    strip_handedness,
    structure_variable_names,
    wrap_angle,
)
from mobman.control.formation.virtual_structure import Formation

__all__ = [
    "Formation",
    "FormationCommand",
    "FormationController",
    "strip_handedness",
    "structure_variable_names",
    "wrap_angle",
]
