"""Platform obstacle avoidance in the null space of the end-effector task (eq. 13, 16-18)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mobman.control.avoidance import (
    AvoidanceVelocities,
    ObstacleAvoidance,
    platform_avoidance_vector,
)
from mobman.control.kinematic import KinematicGains, KinematicTask, PseudoInverseController
from mobman.control.kinematic.secondary import SecondaryObjectives
from mobman.robots.catalog import load_robot
from mobman.world.environment import CylinderObstacle, Environment
from mobman.world.sensing import LaserRangefinder

PAPER_ARM = np.array([0.0, -0.6065, 1.2346])


@pytest.fixture(scope="module")
def paper():
    return load_robot("paper")


@pytest.fixture(scope="module")
def z1_omni():
    return load_robot("z1-omni")


def _random_configuration(robot, rng: np.random.Generator) -> np.ndarray:
    q = robot.neutral()
    q[0], q[1] = rng.uniform(-3.0, 3.0, 2)
    q[2] = rng.uniform(-math.pi, math.pi)  # first platform angle: the yaw
    q[robot.nq_p :] += rng.uniform(-0.3, 0.3, robot.n_arm)
    return q


@pytest.mark.parametrize("weights", ["identity", "heavy_platform"])
@pytest.mark.parametrize("name", ["paper", "z1_omni"])
def test_avoidance_changes_platform_motion_but_not_end_effector_velocity(name, weights, request):
    """J v_c is the same with and without the avoidance entries of Lambda (to round-off),
    while the platform components of v_c differ: the avoidance lives in N(J) (eq. 13)."""
    robot = request.getfixturevalue(name)
    nv_p = robot.nv_p
    W = np.ones(robot.nv)
    if weights == "heavy_platform":
        W[:nv_p] = 5.0
    gains = KinematicGains.create(robot.nv, K=1.0, L_K=0.5, D=1.0, L_D=0.8, W=W)
    ctrl = PseudoInverseController(robot, gains)
    sec = SecondaryObjectives(robot, robot.neutral()[robot.nq_p :], k_v=1.0)
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = _random_configuration(robot, rng)
        ks = robot.kinematics(q)
        assert ks.w > gains.w_threshold  # undamped: J# is an exact right inverse here
        h_d = ks.h + rng.normal(0.0, 0.05, 3)
        h_d_dot = rng.normal(0.0, 0.2, 3)
        vel = AvoidanceVelocities(rng.uniform(0.0, 0.4), rng.uniform(-0.8, 0.8))
        lam_p = platform_avoidance_vector(robot.platform.kind, vel)
        v_free = ctrl.compute(ks, q, np.zeros(robot.nv),
                              KinematicTask(h_d, h_d_dot, sec.compute(q).copy()), 0.01)
        v_avoid = ctrl.compute(ks, q, np.zeros(robot.nv),
                               KinematicTask(h_d, h_d_dot, sec.compute(q, lam_p).copy()), 0.01)
        ee_free = ks.J @ v_free
        ee_avoid = ks.J @ v_avoid
        np.testing.assert_allclose(ee_avoid, ee_free, rtol=0.0, atol=1e-12)
        assert np.linalg.norm(v_avoid[:nv_p] - v_free[:nv_p]) > 1e-3
        # and the end-effector velocity is the commanded primary one (null-space term adds 0)
        np.testing.assert_allclose(ee_free, ctrl.primary_velocity(ks, KinematicTask(
            h_d, h_d_dot, np.zeros(robot.nv))), rtol=0.0, atol=1e-12)


def _drive_past_obstacle(robot, obstacle_y: float, avoid: bool, duration: float = 14.0):
    """One paper robot whose end-effector tracks the line y = 0 at 0.15 m/s while a low
    cylinder sits on its platform's path; kinematic loop (v = v_c), robot.integrate."""
    dt = 0.01
    env = Environment((CylinderObstacle((1.6, obstacle_y), 0.15, 0.2),),
                      arm_clearance_height=0.25)
    laser = LaserRangefinder(fov=math.pi, n_beams=91, max_range=3.0)
    avoidance = ObstacleAvoidance(1.0, 6.0, 0.8, (0.1, 0.7, 1.0), dt)  # experiment 2
    gains = KinematicGains.create(robot.nv, K=1.0, L_K=0.5, D=1.0, L_D=[0.5, 1.0, 0.5, 0.5, 0.5])
    ctrl = PseudoInverseController(robot, gains)
    sec = SecondaryObjectives(robot, PAPER_ARM, k_v=1.0)
    q = robot.neutral()
    q[robot.nq_p :] = PAPER_ARM
    h0 = robot.kinematics(q).h.copy()
    speed = np.array([0.15, 0.0, 0.0])
    radius = robot.footprint_radius
    clearance = math.inf
    ee_error = 0.0
    for k in range(int(round(duration / dt))):
        ks = robot.kinematics(q)
        h_d = h0 + speed * (k * dt)
        ee_error = max(ee_error, float(np.linalg.norm(h_d - ks.h)))
        lam_p = None
        if avoid:
            d, alpha = laser.scan(q[:3], env).nearest()
            lam_p = platform_avoidance_vector("unicycle", avoidance.update(d, alpha))
        task = KinematicTask(h_d, speed, sec.compute(q, lam_p))
        v = ctrl.compute(ks, q, np.zeros(robot.nv), task, dt)
        q = robot.integrate(q, v, dt)
        clearance = min(clearance, float(env.clearances(q[None, :2], radius)[0]))
    return clearance, ee_error, q


def test_platform_runs_into_the_obstacle_without_avoidance(paper):
    """The reference case: without eq. 16-17 the platform's path goes through the obstacle."""
    hit, _, _ = _drive_past_obstacle(paper, -0.2, avoid=False)
    assert hit < -0.1


@pytest.mark.parametrize("obstacle_y", [-0.2, 0.2])
def test_platform_driven_toward_obstacle_keeps_clear(paper, obstacle_y):
    """With eq. 16-17 the platform swerves in the null space (min clearance > 0) to the side
    away from the obstacle, gets past it, and the end-effector keeps tracking."""
    clearance, ee_error, q = _drive_past_obstacle(paper, obstacle_y, avoid=True)
    assert clearance > 0.03
    assert ee_error < 0.01  # [m]: the avoidance does not disturb the end-effector task
    assert q[0] > 2.0  # the platform got past the obstacle
    assert -obstacle_y * q[1] > 0.0  # ... on the side opposite to the obstacle
