"""Public entry points in front of the compiled kernels (which do not check bounds): wrong
lengths are mobman errors, settings changed after construction are used, NaN propagates.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import mobman
from mobman.control.compensation import CompensationGains, DynamicCompensation
from mobman.control.formation import Formation, FormationController
from mobman.control.kinematic import KinematicGains, KinematicTask, make_kinematic_controller
from mobman.errors import FormationError, MobmanError, RobotSpecError, SolverError
from mobman.robots.spec import ServoParameters
from mobman.world.environment import CylinderObstacle, Environment
from mobman.world.plant import PlantBatch, RobotPlant

R = mobman.load_robot("paper")


def _state(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    q = R.neutral()
    q[:3] = rng.uniform(-1, 1, 3)
    return q, rng.uniform(-0.2, 0.2, R.nv)


@pytest.mark.parametrize("call", [
    lambda q, v: R.integrate(np.r_[q, np.ones(50)], v, 0.1),
    lambda q, v: R.integrate(q, np.ones(3), 0.1),
    lambda q, v: R.regressor(q, np.ones(3), v, v),
    lambda q, v: R.regressor(q, v, v, v[:2]),
    lambda q, v: R.transform_dot(q, np.ones(1)),
    lambda q, v: R.transform(q[:2]),
    lambda q, v: R.kinematics(q[:4]),
    lambda q, v: R.platform.integrate(q[:2], v, 0.1),
    lambda q, v: R.platform.transform_into(q, np.zeros((1, 1))),
])
def test_wrong_lengths_are_robot_spec_errors(call) -> None:
    q, v = _state()
    with pytest.raises(RobotSpecError):
        call(q, v)


def test_controllers_refuse_wrong_lengths() -> None:
    q, v = _state()
    ks = R.kinematics(q)
    task = KinematicTask(ks.h, np.zeros(3), np.zeros(R.nv))
    for method in ("pinv", "qp"):
        ctrl = make_kinematic_controller(method, R, KinematicGains.create(R.nv))
        with pytest.raises(SolverError):
            ctrl.compute(ks, q, v, task._replace(Lambda=np.zeros(R.nv + 2)), 0.01)
        with pytest.raises(SolverError):
            ctrl.compute(ks._replace(J=np.zeros((3, R.nv - 1))), q, v, task, 0.01)
    comp = DynamicCompensation(R, "adaptive", R.parameters(), CompensationGains(), 0.01)
    with pytest.raises(MobmanError):
        comp.compute(q, v, np.zeros(R.nv + 1))
    with pytest.raises(MobmanError):
        comp.compute(q[:3], v, np.zeros(R.nv))


def _plant_pair(seed: int) -> tuple[RobotPlant, RobotPlant]:
    q, v = _state(seed)
    return RobotPlant(R, q, v), RobotPlant(R, q, v)


def test_plant_batch_picks_up_a_new_servo() -> None:
    """set_servo between steps: the batch uses the new H, D, P like RobotPlant does."""
    robot = mobman.load_robot("paper")
    q, v = _state(1)
    single, batched = RobotPlant(robot, q, v), RobotPlant(robot, q, v)
    batch = PlantBatch([batched])
    u = np.full(robot.nv, 0.1)
    for k in range(3):
        if k == 1:
            s = robot.servo
            robot.set_servo(ServoParameters(2 * s.H, 3 * s.D, 0.5 * s.P))
        for _ in range(5):
            single.step(u, 1e-3)
        batch.step([u], 1e-3, 5)
        np.testing.assert_allclose(batched.v, single.v, rtol=0, atol=1e-12)


def test_plant_batch_forgets_the_disturbance_when_none() -> None:
    single, batched = _plant_pair(2)
    batch = PlantBatch([batched])
    u = np.zeros(R.nv)
    d = np.full(R.nv, 5.0)
    single.step(u, 1e-3, d)
    batch.step([u], 1e-3, 1, 0.0, lambda i, t: d)
    for _ in range(3):
        single.step(u, 1e-3)
        batch.step([u], 1e-3, 1)
        np.testing.assert_allclose(batched.v, single.v, rtol=0, atol=1e-12)


def test_qp_acceleration_limit_set_after_construction_is_used() -> None:
    q, v = _state(3)
    ks = R.kinematics(q)
    task = KinematicTask(ks.h + [0.3, -0.2, 0.1], np.zeros(3), np.zeros(R.nv))
    gains = KinematicGains.create(R.nv)
    for before in (1.0, None):
        late = make_kinematic_controller("qp", R, gains, solver="daqp",
                                         acceleration_limit=before)
        late.acceleration_limit = np.full(R.nv, 100.0)
        ref = make_kinematic_controller("qp", R, gains, solver="daqp",
                                        acceleration_limit=100.0)
        np.testing.assert_allclose(late.compute(ks, q, v, task, 0.01),
                                   ref.compute(ks, q, v, task, 0.01), atol=1e-9)


def test_qp_non_finite_velocity_takes_the_fallback() -> None:
    q, _ = _state(4)
    ks = R.kinematics(q)
    task = KinematicTask(ks.h, np.zeros(3), np.zeros(R.nv))
    ctrl = make_kinematic_controller("qp", R, KinematicGains.create(R.nv), solver="daqp",
                                     acceleration_limit=1.0)
    v = np.zeros(R.nv)
    v[0] = np.nan
    out = ctrl.compute(ks, q, v, task, 0.01)
    assert ctrl.fallbacks == 1 and "contradictory" in ctrl.last_status
    assert np.all(np.isfinite(out))


def test_compensation_settings_changed_after_construction_are_used() -> None:
    q, v = _state(5)
    v_c = v + 0.05
    gains = CompensationGains(vc_dot_filter=0.0)
    late = DynamicCompensation(R, "fixed", R.parameters(), gains, 0.01)
    late.mode = "adaptive"
    late.K_v = 30.0
    ref = DynamicCompensation(R, "adaptive", R.parameters(),
                              dataclasses.replace(gains, K_v=30.0), 0.01)
    for _ in range(3):
        np.testing.assert_allclose(late.compute(q, v, v_c), ref.compute(q, v, v_c), atol=1e-12)
    np.testing.assert_allclose(late.chi_hat, ref.chi_hat, atol=1e-12)
    assert not np.array_equal(late.chi_hat, late.chi_hat0)  # it adapted
    with pytest.raises(MobmanError):
        late.L_v = -1.0


def test_clearances_propagate_nan_positions() -> None:
    env = Environment((CylinderObstacle(center=(3.0, 0.0), radius=0.5, height=0.2),))
    xy = np.array([[0.0, 0.0], [np.nan, 1.0], [1.0, 1.0]])
    assert np.all(np.isnan(env.clearances(xy, 0.2)))
    assert np.isnan(env.nearest_clearance(xy, np.full(3, 0.2)))


def test_formation_controller_refuses_a_transposed_x() -> None:
    F = Formation(4)
    ctrl = FormationController(F, 0.5, 1.0)
    r_d = np.array([0, 0, 0, 1.0, 1.0, 1.2, 0.4, 0.4, 0.4, 1.0, 1.2, 0.4])
    x = F.inverse(r_d)
    ctrl.compute(r_d, np.zeros(12), x.reshape(4, 3))  # (n, 3) is fine
    with pytest.raises(FormationError, match="shape"):
        ctrl.compute(r_d, np.zeros(12), x.reshape(4, 3).T)


def test_kinematic_gains_are_validated_and_frozen() -> None:
    from mobman.errors import ScenarioError

    with pytest.raises(ScenarioError, match="L_D"):
        KinematicGains(K=np.ones(3), L_K=np.ones(3), D=np.ones(5), L_D=np.ones(2), W=np.ones(5))
    with pytest.raises(ScenarioError, match="K"):
        KinematicGains(K=np.ones(2), L_K=np.ones(3), D=np.ones(5), L_D=np.ones(5), W=np.ones(5))
    g = KinematicGains.create(R.nv)
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.D = np.ones(2)
    qp = make_kinematic_controller("qp", R, g)
    with pytest.raises(ScenarioError, match="inputs"):
        qp.gains = KinematicGains.create(R.nv + 1)


def test_new_gains_take_effect() -> None:
    q, v = _state(6)
    ks = R.kinematics(q)
    task = KinematicTask(ks.h + [0.2, 0.1, 0.0], np.zeros(3), np.ones(R.nv))
    new = KinematicGains.create(R.nv, K=2.0, W=np.linspace(0.5, 2.0, R.nv))
    for method in ("pinv", "qp"):
        late = make_kinematic_controller(method, R, KinematicGains.create(R.nv))
        late.gains = new
        ref = make_kinematic_controller(method, R, new)
        np.testing.assert_allclose(late.compute(ks, q, v, task, 0.01),
                                   ref.compute(ks, q, v, task, 0.01), atol=1e-8)


def test_settings_are_validated_when_assigned() -> None:
    from mobman.errors import ScenarioError

    comp = DynamicCompensation(R, "fixed", R.parameters(), CompensationGains(), 0.01)
    with pytest.raises(ScenarioError, match="mode"):
        comp.mode = "Adaptive"
    comp.gains.leak_to = "zer0"
    q, v = _state(7)
    comp.mode = "adaptive"
    with pytest.raises(ScenarioError, match="leak_to"):
        comp.compute(q, v, v)
    qp = make_kinematic_controller("qp", R, KinematicGains.create(R.nv))
    for bad in (-1.0, np.nan, [1.0, 2.0]):
        with pytest.raises(ScenarioError, match="acceleration_limit"):
            qp.acceleration_limit = bad


def test_laser_exclude_must_index_a_platform() -> None:
    from mobman.errors import ScenarioError, SimulationError
    from mobman.world.sensing import LaserRangefinder

    laser = LaserRangefinder(n_beams=8, max_range=5.0)
    xy = np.array([[0.0, 0.0], [1.5, 0.0], [0.0, 1.5]])
    seen = laser.scan((0.0, 0.0, 0.0), None, xy, 0.3, exclude=0).ranges
    assert np.all(seen > 0) and np.any(seen < 5.0)  # not itself, but the two others
    for bad in (-1, 3, 1.5):
        with pytest.raises((ScenarioError, TypeError)):
            laser.scan((0.0, 0.0, 0.0), None, xy, 0.3, exclude=bad)
    xy[0] = np.nan  # the excluded row may be anything; another one may not
    laser.scan((0.0, 0.0, 0.0), None, xy, 0.3, exclude=0)
    with pytest.raises(SimulationError):
        laser.scan((0.0, 0.0, 0.0), None, xy, 0.3, exclude=1)


def test_short_radii_and_read_only_outputs_are_refused() -> None:
    from mobman.errors import ScenarioError

    env = Environment(())
    big = np.full(10, 1e6)
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
    with pytest.raises(ScenarioError, match="radii"):
        env.nearest_clearance(xy, big[:2])
    assert env.nearest_clearance(xy, np.full(3, 0.2)) == pytest.approx(0.6)
    q, v = _state(8)
    out = np.zeros((R.nv, R.n_params))
    out.setflags(write=False)
    with pytest.raises(RobotSpecError, match="writeable"):
        R.regressor(q, v, v, v, out=out)
    with pytest.raises(MobmanError, match="real"):
        R.integrate(q, v + 1j, 0.1)
