"""The robot models: spec and catalog, URDF validation, the Pinocchio model of a mobile
manipulator (platform + arm, eq. 3-5), its kinematics, dynamics and regressor (eq. 21-22).

Modules: :mod:`mobman.robots.catalog` (bundled and example-robot-data robots,
:func:`mobman.robots.catalog.load_robot`), :mod:`mobman.robots.urdf_check` (untrusted URDFs, read
before any C++
parser), :mod:`mobman.robots.platforms` (unicycle, omnidirectional, car-like),
:mod:`mobman.robots.model` (:class:`mobman.robots.model.MobileManipulator`,
:class:`mobman.robots.spec.RobotSpec`),
:mod:`mobman.robots.visual` (the viewer's geometry). Imports nothing else of mobman but the
helpers at the top (errors, checks, files, jit).
"""

__all__: list[str] = []  # the modules are the interface; pdoc lists them one by one
