"""Peer comparison with pink: the result's keys and timings, and both velocities' effect."""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest

pytest.importorskip("pink")

from mobman.experiments.bench_peers import (  # noqa: E402
    PINK_TIGHT,
    _problem,
    mobman_velocity,
    pink_peer,
    pink_velocity,
)

TIMINGS = ("pink_solve_ik_us", "mobman_qp_step_us", "pink_solve_ik_tight_us",
           "pink_configuration_update_us")


@pytest.fixture(scope="module")
def problem():
    return _problem()


def test_pink_peer_result():
    res = pink_peer(number=5, repeats=2)
    assert res is not None
    for key in ("robot", "task", "pink_version", "solver", "ratio", "ratio_tight", "notes",
                *TIMINGS):
        assert key in res
    assert res["robot"] == "ur5-unicycle"
    assert res["solver"] == "osqp"
    for key in TIMINGS:
        st = res[key]
        assert set(st) == {"median", "q1", "q3", "min", "max", "n"}
        assert st["n"] == 2
        for k in ("median", "q1", "q3", "min", "max"):
            assert math.isfinite(st[k]) and st[k] > 0, (key, k, st[k])
        assert st["min"] <= st["median"] <= st["max"]
    for key in ("ratio", "ratio_tight"):
        assert math.isfinite(res[key]) and res[key] > 0
    assert res["ratio"] == pytest.approx(
        res["pink_solve_ik_us"]["median"] / res["mobman_qp_step_us"]["median"])
    # mobman over pink: the median of the ratios of the interleaved samples
    pairs = res["mobman_over_peer_pairs"]
    assert pairs["n"] == 2 and res["mobman_over_peer"] == pairs["median"]
    assert pairs["min"] <= res["mobman_over_peer"] <= pairs["max"]
    json.dumps(res, allow_nan=False)


def test_pink_peer_without_pink(monkeypatch):
    monkeypatch.setitem(sys.modules, "pink", None)  # import pink raises ImportError
    assert pink_peer(number=1, repeats=1) is None


def test_pink_peer_rejects_no_samples():
    with pytest.raises(ValueError):
        pink_peer(number=0, repeats=1)


def test_same_state_and_target(problem):
    p = problem
    robot = p.robot
    assert robot.model.nq == robot.nq and p.configuration.q.shape == p.q.shape
    np.testing.assert_array_equal(p.configuration.q, p.q)
    target = p.tasks[0].transform_target_to_world.translation
    np.testing.assert_allclose(target, p.task.h_d)
    assert 0.04 < np.linalg.norm(p.h_d - p.h) < 0.06
    frame = p.tasks[0].frame
    np.testing.assert_allclose(
        p.configuration.get_transform_frame_to_world(frame).translation, p.h, atol=1e-12)


def _error(robot, q, h_d):
    return float(np.linalg.norm(h_d - robot.kinematics(q).h))


@pytest.mark.parametrize("settings", [{}, PINK_TIGHT], ids=["default", "tight"])
def test_pink_velocity_reduces_error(problem, settings):
    import pinocchio as pin

    p = problem
    robot = p.robot
    v = pink_velocity(p, **settings)
    assert v.shape == (robot.model.nv,) and np.all(np.isfinite(v))
    e0 = _error(robot, p.q, p.h_d)
    # pink's task gain is K dt: one step removes about K dt = 1% of the error
    e1 = _error(robot, pin.integrate(robot.model, p.q, v * p.dt), p.h_d)
    assert e1 < (1.0 - 0.5 * p.dt) * e0
    # a longer step along the same velocity keeps reducing it (first order)
    e10 = _error(robot, pin.integrate(robot.model, p.q, v * 10 * p.dt), p.h_d)
    assert e10 < (1.0 - 5 * p.dt) * e0


def test_mobman_velocity_reduces_error(problem):
    p = problem
    robot = p.robot
    vc = mobman_velocity(p)
    assert vc.shape == (robot.nv,) and np.all(np.isfinite(vc))
    assert p.controller.last_status.startswith("solved")
    e0 = _error(robot, p.q, p.h_d)
    e1 = _error(robot, robot.integrate(p.q, vc, p.dt), p.h_d)
    assert e1 < (1.0 - 0.5 * p.dt) * e0
    e10 = _error(robot, robot.integrate(p.q, vc, 10 * p.dt), p.h_d)
    assert e10 < (1.0 - 5 * p.dt) * e0
    # eq. 13's task holds to solver tolerance: J v_c = K h~ (saturation inactive at 5 cm)
    ks = robot.kinematics(p.q)
    np.testing.assert_allclose(ks.J @ vc, p.controller.primary_velocity(ks, p.task), atol=1e-7)


def test_same_task_direction(problem):
    """Both end-effector velocities point at the target (not the same problems, same task)."""
    import pinocchio as pin

    p = problem
    robot = p.robot
    Jq = pin.computeFrameJacobian(robot.model, robot.data, p.q, robot.ee_frame_id,
                                  pin.LOCAL_WORLD_ALIGNED)[:3]
    e = (p.h_d - p.h) / np.linalg.norm(p.h_d - p.h)
    for hdot in (Jq @ pink_velocity(p), robot.kinematics(p.q).J @ mobman_velocity(p)):
        assert float(e @ hdot) / np.linalg.norm(hdot) > 0.95
