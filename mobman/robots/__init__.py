"""The robot models: spec and catalog, URDF validation, the Pinocchio model of a mobile
manipulator (platform + arm, eq. 3-5), its kinematics, dynamics and regressor (eq. 21-22).

Modules:

- :mod:`mobman.robots.spec` (:class:`mobman.robots.spec.RobotSpec`) and
  :mod:`mobman.robots.catalog` (bundled and example-robot-data robots,
  :func:`mobman.robots.catalog.load_robot`);
- :mod:`mobman.robots.urdf_check` (untrusted URDFs, read before any C++ parser) with
  :mod:`mobman.robots.urdf_limits`, :mod:`mobman.robots.urdf_values`,
  :mod:`mobman.robots.urdf_inertia`, :mod:`mobman.robots.urdf_joints`,
  :mod:`mobman.robots.urdf_meshes`;
- :mod:`mobman.robots.platforms` (unicycle, omnidirectional, car-like);
- :mod:`mobman.robots.assembly` (URDF + platform -> one Pinocchio model, limits, servo
  defaults), :mod:`mobman.robots.model` (:class:`mobman.robots.model.MobileManipulator`),
  :mod:`mobman.robots.kinematics` (eq. 1, 15), :mod:`mobman.robots.dynamics` (eq. 3, the
  regressor and its workspace);
- :mod:`mobman.robots.visual` (the viewer's geometry), :mod:`mobman.robots.collision`
  (collision geoms and convex STL meshes), :mod:`mobman.robots.export` (the assembled robot
  as one URDF, written with yourdfpy).

Imports nothing else of mobman but the helpers at the top (errors, checks, files, jit).
"""

__all__: list[str] = []  # the modules are the interface; pdoc lists them one by one
