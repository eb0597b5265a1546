"""Peer comparison: one IK step of pink (PyPI ``pin-pink``) and of mink (PyPI ``mink``, on the
MJCF scene mobman generates for MuJoCo) against one step of mobman's QP.

Same robot (``ur5-unicycle``), same Pinocchio model, same configuration (the arm at home) and
the same end-effector task: reach a point ~5 cm away from the current end-effector position
with a first-order gain ``K = 1/s`` and ``dt = 0.01 s``. Not identical problems, though:

- pink solves a holonomic differential IK over all of the model's joints, the planar base joints
  ``mobman_base_x``, ``mobman_base_y``, ``mobman_base_yaw`` included (nv = 9), with a
  ``pink.tasks.FrameTask`` of position cost 1 and orientation cost 0, configuration limits
  and velocity limits;
- mobman's QP (:class:`mobman.control.kinematic.qp.QPController`) solves eq. 13's task with limits
over
  the unicycle's mobility inputs (forward speed, yaw rate, arm joints; nv = 8), the
  non-holonomic constraint built into its Jacobian.

- mink (:func:`mink_peer`) solves the same holonomic differential IK on the MuJoCo model of the
  same robot (:func:`mobman.world.mujoco_scene.build_scene`): the platform is a free joint
  there (6 base velocities) and the wheels are joints of their own (nv = 14).

Both are timed on a fixed state with their samples interleaved
(:func:`mobman.experiments.bench_timers.time_pair_us`: a sample of the peer, one of mobman,
one of mobman, one of the peer, ...), so that both see the same state of a shared machine, and
mobman over the peer is the median of the ratios of the samples taken back to back; each peer
is timed with OSQP (pink's, mobman's persistent one) and with DAQP (the solver mobman's fastest
QP step uses).
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator
from typing import Any, NamedTuple

import numpy as np

from mobman._annotations import resolved_fields
from mobman.experiments.bench_timers import time_pair_us

#: The robot both libraries control.
ROBOT = "ur5-unicycle"
#: Control period [s].
DT = 0.01
#: End-effector error gain K [1/s] (mobman's ``KinematicGains.K``; pink's task gain is K dt).
GAIN = 1.0
#: Target offset from the end-effector position at home [m] (norm ~5.2 cm).
TARGET_OFFSET = (0.03, -0.03, 0.03)
#: pink's second setting: damping that fixes the null space, OSQP tolerances of mobman's QP.
PINK_TIGHT: dict[str, float] = {"damping": 1e-4, "eps_abs": 1e-9, "eps_rel": 1e-9}


@resolved_fields
class PeerProblem(NamedTuple):
    """The shared problem of :func:`pink_peer`, set up once.

    Attributes:
        robot: the :class:`mobman.robots.model.MobileManipulator`.
        q: configuration, (nq,) (a Pinocchio configuration, used as is by both).
        v: measured mobility velocity of mobman's step, (nv,) (zero).
        dt: control period [s].
        h: end-effector position at q [m], (3,).
        h_d: target end-effector position [m], (3,).
        task: mobman's :class:`mobman.control.kinematic.base.KinematicTask` (Lambda = 0).
        controller: mobman's QP kinematic controller (OSQP backend).
        configuration: pink's ``Configuration`` at q.
        tasks: pink's task list (one ``FrameTask`` on the end-effector frame).
        limits: pink's limits (configuration limits, velocity limits incl. the base).

    """

    robot: Any
    q: np.ndarray
    v: np.ndarray
    dt: float
    h: np.ndarray
    h_d: np.ndarray
    task: Any
    controller: Any
    configuration: Any
    tasks: list
    limits: list


def _problem(solver: str = "osqp") -> PeerProblem:
    """Build the robot, the target and both libraries' solvers (needs pink installed);
    ``solver``: the backend of mobman's QP.
    """
    import pink
    import pinocchio as pin
    from pink.limits import ConfigurationLimit, VelocityLimit

    from mobman.control.kinematic import KinematicGains, make_kinematic_controller
    from mobman.control.kinematic.base import KinematicTask
    from mobman.robots.catalog import load_robot

    robot = load_robot(ROBOT)
    q = robot.neutral()  # mobman's q is the Pinocchio configuration (all joints 1-DoF)
    h = robot.kinematics(q).h
    h_d = h + np.asarray(TARGET_OFFSET)
    gains = KinematicGains.create(
        robot.nv, K=GAIN, L_K=0.5, D=1.0, L_D=0.5, W=1.0, damping=1e-3, w_threshold=1e-2
    )
    controller = make_kinematic_controller("qp", robot, gains, solver=solver)
    task = KinematicTask(h_d, np.zeros(3), np.zeros(robot.nv))

    model = robot.model
    configuration = pink.Configuration(model, robot.data, q)  # works on a copy of robot.data
    frame = model.frames[robot.ee_frame_id].name
    frame_task = pink.tasks.FrameTask(
        frame, position_cost=1.0, orientation_cost=0.0, gain=GAIN * DT
    )
    target = configuration.get_transform_frame_to_world(frame).copy()
    frame_task.set_target(pin.SE3(target.rotation, h_d))
    # The base joints mobman adds have no velocity limit in the Pinocchio model (DBL_MAX), which
    # pink's default VelocityLimit skips: give them mobman's platform limits (1 m/s, 2 rad/s).
    v_max = model.velocityLimit.copy()
    v_max[: robot.nq_p] = (robot.velocity_limit[0], robot.velocity_limit[0],
                           robot.velocity_limit[1])
    limits = [ConfigurationLimit(model), VelocityLimit(model, v_max)]
    return PeerProblem(robot, q, np.zeros(robot.nv), DT, h, h_d, task, controller,
                       configuration, [frame_task], limits)


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Silence the warnings of every pink call: qpsolvers converting pink's dense matrices for
    OSQP, and OSQP's notice that the default of its ``raise_error`` will change.
    """
    from qpsolvers.warnings import SparseConversionWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SparseConversionWarning)
        warnings.filterwarnings("ignore", category=PendingDeprecationWarning, module="osqp")
        yield


def pink_velocity(p: PeerProblem, **settings: float) -> np.ndarray:
    """The joint velocity pink returns for the problem, (model.nv,) (OSQP).

    Args:
        p: the shared problem (:class:`PeerProblem`).
        settings: ``damping`` and OSQP settings passed to ``pink.solve_ik``.

    """
    import pink

    with _quiet():
        return pink.solve_ik(p.configuration, p.tasks, p.dt, solver="osqp", limits=p.limits,
                             **settings)


def mobman_velocity(p: PeerProblem) -> np.ndarray:
    """The mobility command v_c of mobman's step, (nv,): kinematics pass + QP."""
    return p.controller.compute(p.robot.kinematics(p.q), p.q, p.v, p.task, p.dt)


def pink_peer(number: int, repeats: int) -> dict | None:
    """Time one pink IK step against one mobman QP kinematic step on the same task [us].

    pink's holonomic differential IK over the planar base joints (``pink.solve_ik``, OSQP
    through qpsolvers) against mobman's non-holonomic QP (eq. 13's task with limits, persistent
    OSQP), on ``ur5-unicycle`` reaching a point ~5 cm from the end-effector: the same task, not
    identical problems. Both are timed on a fixed state, their samples interleaved
    (:func:`mobman.experiments.bench_timers.time_pair_us`).

    Args:
        number: calls per timing sample.
        repeats: timing samples (median, quartiles, min, max reported).

    Returns:
        ``robot``, ``task``, ``pink_version``, ``solver``, ``pink_solve_ik_us`` (pink's
        defaults), ``mobman_qp_step_us`` (kinematics pass + QP), ``ratio`` (pink median over
        mobman median), ``mobman_over_peer`` (the median of the interleaved samples' ratios
        mobman / pink; their statistics in ``mobman_over_peer_pairs``),
        ``pink_solve_ik_tight_us`` / ``ratio_tight`` (:data:`PINK_TIGHT`),
        ``pink_configuration_update_us`` (pink's kinematics pass, not in its step), settings
        and ``notes``; None when pink is not installed.

    Raises:
        ValueError: ``number`` or ``repeats`` below 1.

    """
    try:
        import pink
    except ImportError:
        return None
    if number < 1 or repeats < 1:
        raise ValueError("number and repeats must be >= 1")
    from mobman.experiments.bench import time_us

    p = _problem()
    conf, tasks, limits, dt, q = p.configuration, p.tasks, p.limits, p.dt, p.q
    with _quiet():
        pink_us, mobman_us, osqp_ratio = time_pair_us(
            lambda: pink.solve_ik(conf, tasks, dt, solver="osqp", limits=limits),
            lambda: mobman_velocity(p), number, repeats,
        )
        tight_us = time_us(
            lambda: pink.solve_ik(conf, tasks, dt, solver="osqp", limits=limits, **PINK_TIGHT),
            number, repeats,
        )
        update_us = time_us(lambda: conf.update(q), number, repeats)
        daqp = _daqp_pair(lambda: pink.solve_ik(conf, tasks, dt, solver="daqp", limits=limits),
                          number, repeats)
    robot = p.robot
    return {
        "robot": ROBOT,
        "task": "end-effector position",
        "pink_version": str(getattr(pink, "__version__", "unknown")),
        "solver": "osqp",
        "dt": dt,
        "target_offset_m": list(TARGET_OFFSET),
        "nv": {"pink": int(robot.model.nv), "mobman": int(robot.nv)},
        "pink_solve_ik_us": pink_us,
        "mobman_qp_step_us": mobman_us,
        "ratio": pink_us["median"] / mobman_us["median"],
        "mobman_over_peer": osqp_ratio["median"],
        "mobman_over_peer_pairs": osqp_ratio,
        "pink_solve_ik_tight_us": tight_us,
        "ratio_tight": tight_us["median"] / mobman_us["median"],
        "pink_configuration_update_us": update_us,
        **({} if daqp is None else {"pink_solve_ik_daqp_us": daqp[0],
                                    "mobman_qp_daqp_step_us": daqp[1],
                                    "mobman_over_peer_daqp": daqp[2]["median"],
                                    "mobman_over_peer_daqp_pairs": daqp[2]}),
        "pink_settings": {"default": {"damping": 1e-12}, "tight": dict(PINK_TIGHT)},
        "notes": [
            "pink: FrameTask(position_cost=1, orientation_cost=0, gain=K dt) on the "
            "end-effector frame, no posture task; default damping 1e-12 and OSQP defaults "
            "(eps 1e-3), which leave the task's null space to OSQP's scaling; 'tight' adds "
            "damping 1e-4 and eps 1e-9 (mobman's OSQP tolerances)",
            "pink: ConfigurationLimit + VelocityLimit with mobman's platform limits on the "
            "base joints (the model's are DBL_MAX, which pink's default limits skip)",
            "pink: each solve_ik builds a new OSQP problem through qpsolvers (no warm start); "
            "mobman updates a persistent, warm-started OSQP problem",
            "mobman: step = kinematics pass + QPController.compute, Lambda = 0, no secondary "
            "objective; pink's step excludes Configuration.update (timed separately)",
        ],
    }


def _daqp_pair(peer: Any, number: int, repeats: int) -> tuple[dict, dict, dict] | None:
    """The peer's step with DAQP and mobman's QP step on DAQP, their samples interleaved
    (:func:`mobman.experiments.bench_timers.time_pair_us`), and the statistics of the pairs'
    ratios mobman / peer (None when DAQP is not installed for one of the two).
    """
    from mobman.control.kinematic.qp import available_qp_solvers

    if "daqp" not in available_qp_solvers():
        return None
    try:
        peer()
    except Exception:  # noqa: BLE001 - the peer's qpsolvers without DAQP: no DAQP pair
        return None
    p = _problem("daqp")
    return time_pair_us(peer, lambda: mobman_velocity(p), number, repeats)


def mink_peer(number: int, repeats: int) -> dict | None:
    """Time one mink IK step against one mobman QP kinematic step on the same task [us].

    mink's differential IK (``mink.solve_ik``) on the MuJoCo model mobman generates for
    ``ur5-unicycle`` (a free-joint base and wheel joints), a ``FrameTask`` on the end-effector
    site of position cost 1 and orientation cost 0, ``ConfigurationLimit`` and the arm's
    ``VelocityLimit``; the target and gain are :func:`pink_peer`'s. Timed with OSQP and DAQP,
    each against mobman's QP step on the same solver.

    Returns:
        ``robot``, ``task``, ``mink_version``, ``mink_solve_ik_us`` / ``mobman_qp_step_us``
        (OSQP), ``mink_solve_ik_daqp_us`` / ``mobman_qp_daqp_step_us`` (DAQP), ``ratio``
        (mink over mobman, OSQP), ``mobman_over_peer`` and ``mobman_over_peer_daqp``
        (mobman over mink: the median of the interleaved samples' ratios, their statistics in
        ``..._pairs``), ``nv`` and ``notes``; None when mink (or MuJoCo) is not
        installed.

    Raises:
        ValueError: ``number`` or ``repeats`` below 1.

    """
    try:
        import mink
        import mujoco
    except ImportError:
        return None
    if number < 1 or repeats < 1:
        raise ValueError("number and repeats must be >= 1")
    from mobman.world.mujoco_scene import build_scene

    p = _problem()
    robot = p.robot
    scene = build_scene([robot], [p.q], 0.001)
    model = mujoco.MjModel.from_xml_string(scene.xml, scene.assets)
    configuration = mink.Configuration(model)
    configuration.update(model.qpos0 if model.nkey == 0 else model.key_qpos[0])
    site = scene.robots[0].ee_site
    task = mink.FrameTask(site, "site", position_cost=1.0, orientation_cost=0.0,
                          gain=GAIN * DT)
    pose = configuration.get_transform_frame_to_world(site, "site")
    offset = np.asarray(TARGET_OFFSET)
    task.set_target(mink.SE3.from_rotation_and_translation(
        pose.rotation(), pose.translation() + offset))
    prefix = scene.robots[0].prefix
    arm = {prefix + name: [float(lim)] for name, lim in
           zip(robot.arm_joint_names, robot.velocity_limit[robot.nv_p:], strict=True)}
    limits = [mink.ConfigurationLimit(model), mink.VelocityLimit(model, arm)]
    tasks = [task]

    def solve(solver: str) -> Any:
        return mink.solve_ik(configuration, tasks, DT, solver, limits=limits)

    with _quiet():
        mink_us, mobman_us, osqp_ratio = time_pair_us(
            lambda: solve("osqp"), lambda: mobman_velocity(p), number, repeats)
        daqp = _daqp_pair(lambda: solve("daqp"), number, repeats)
    out = {
        "robot": ROBOT,
        "task": "end-effector position",
        "mink_version": _version("mink"),
        "solver": "osqp",
        "dt": DT,
        "target_offset_m": list(TARGET_OFFSET),
        "nv": {"mink": int(model.nv), "mobman": int(robot.nv)},
        "mink_solve_ik_us": mink_us,
        "mobman_qp_step_us": mobman_us,
        "ratio": mink_us["median"] / mobman_us["median"],
        "mobman_over_peer": osqp_ratio["median"],
        "mobman_over_peer_pairs": osqp_ratio,
        "notes": [
            "mink: FrameTask(position_cost=1, orientation_cost=0, gain=K dt) on the MJCF's "
            "end-effector site, ConfigurationLimit + the arm's VelocityLimit; the base is a "
            "free joint (holonomic, 6 velocities) and the wheels are joints (nv = 14)",
            "mink: each solve_ik builds a new problem through qpsolvers (no warm start); "
            "mobman updates a persistent, warm-started one",
        ],
    }
    if daqp is not None:
        out.update({"mink_solve_ik_daqp_us": daqp[0], "mobman_qp_daqp_step_us": daqp[1],
                    "mobman_over_peer_daqp": daqp[2]["median"],
                    "mobman_over_peer_daqp_pairs": daqp[2]})
    return out


def _version(dist: str) -> str:
    """The installed version of a distribution ("unknown" when its metadata is missing)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return "unknown"
