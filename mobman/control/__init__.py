"""The control layers of the paper's Fig. 1, one module or subpackage each, and the team
controller.

:mod:`mobman.control.planning` (desired prism, sec. 3) -> :mod:`mobman.control.formation`
(eq. 4-7, a subpackage) -> :mod:`mobman.control.kinematic` (eq. 13-15: pseudo-inverse or QP, a
subpackage) with :mod:`mobman.control.avoidance` (eq. 16-18, a subpackage, the scans of
:mod:`mobman.control.avoidance.scan`) ->
:mod:`mobman.control.compensation` (eq. 20-25). :mod:`mobman.control.team` joins them into
:class:`mobman.control.team.TeamController`, which drives any plant. This subpackage imports
nothing from the simulated world, the experiments or the viewer (``tests/test_layout.py``).
"""

__all__: list[str] = []  # the modules are the interface; pdoc lists them one by one
