"""Foundation: kinematic and dynamic models of every bundled robot, against Pinocchio."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import mobman
from mobman.robots.catalog import BUNDLED

NAMES = list(BUNDLED)
_CACHE: dict[str, mobman.MobileManipulator] = {}


def robot(name: str) -> mobman.MobileManipulator:
    if name not in _CACHE:
        _CACHE[name] = mobman.load_robot(name)
    return _CACHE[name]


def random_state(r: mobman.MobileManipulator, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    lo = np.where(r.position_limited, r.lower, -np.pi)
    hi = np.where(r.position_limited, r.upper, np.pi)
    q = rng.uniform(lo, hi)
    q[:2] = rng.uniform(-5, 5, 2)
    v = rng.uniform(-1, 1, r.nv) * np.minimum(r.velocity_limit, 2.0)
    return q, v


SETTINGS = settings(
    max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
seeds = st.integers(0, 2**31 - 1)


@pytest.mark.parametrize("name", NAMES)
def test_summary_and_sizes(name):
    r = robot(name)
    assert r.nv == r.platform.nv + r.n_arm
    assert r.nq == r.platform.nq + r.n_arm
    assert r.parameters().shape == (r.n_params,)
    assert r.neutral().shape == (r.nq,)
    assert r.summary()["platform"] == r.platform.kind


@pytest.mark.parametrize("name", NAMES)
@SETTINGS
@given(seed=seeds)
def test_jacobian_matches_finite_differences(name, seed):
    """J v == d/dt h(integrate(q, v, t)) at t = 0 (eq. 1)."""
    r = robot(name)
    q, _ = random_state(r, seed)
    J = r.jacobian(q)
    eps = 1e-6
    for k in range(r.nv):
        e = np.zeros(r.nv)
        e[k] = 1.0
        fd = (r.ee_position(r.integrate(q, e, eps)) - r.ee_position(r.integrate(q, e, -eps)))
        np.testing.assert_allclose(J[:, k], fd / (2 * eps), atol=2e-7)


@pytest.mark.parametrize("name", NAMES)
@SETTINGS
@given(seed=seeds)
def test_kinematics_pass_is_consistent(name, seed):
    r = robot(name)
    q, _ = random_state(r, seed)
    ks = r.kinematics(q)
    np.testing.assert_allclose(ks.h, r.ee_position(q), atol=1e-12)
    assert ks.w == pytest.approx(np.sqrt(np.linalg.det(ks.J @ ks.J.T)), rel=1e-9, abs=1e-12)
    # h from Pinocchio's own frame placement
    pin.framesForwardKinematics(r.model, r.data, q)
    np.testing.assert_allclose(ks.h, r.data.oMf[r.ee_frame_id].translation, atol=1e-12)


@pytest.mark.parametrize("name", ["paper", "ur5-unicycle"])
def test_kinematics_states_are_independent_of_later_passes(name):
    """Each kinematics pass returns its own h and J (the frame translation it reads is
    Pinocchio's, refreshed by every pass), a payload copy reads its own Data, and a
    non-finite or wrong q raises naming the argument.
    """
    r = robot(name)
    q1, _ = random_state(r, 1)
    q2, _ = random_state(r, 2)
    k1 = r.kinematics(q1)
    h1, J1 = k1.h.copy(), k1.J.copy()
    k2 = r.kinematics(list(q2))  # any sequence of numbers
    np.testing.assert_array_equal(k1.h, h1)
    np.testing.assert_array_equal(k1.J, J1)
    np.testing.assert_allclose(k2.h, r.ee_position(q2), atol=1e-12)
    heavy = r.with_payload(2.0)
    np.testing.assert_allclose(heavy.kinematics(q1).h, h1, atol=1e-12)
    np.testing.assert_allclose(r.kinematics(q2).h, k2.h, atol=0)
    bad = q1.copy()
    bad[-1] = np.nan
    with pytest.raises(mobman.RobotSpecError, match=r"kinematics: q must be .* finite"):
        r.kinematics(bad)
    np.testing.assert_allclose(r.kinematics(q1).h, h1, atol=0)
    with pytest.raises(mobman.RobotSpecError, match="kinematics: q"):
        r.kinematics(q1[:-1])


@pytest.mark.parametrize("name", NAMES)
@settings(max_examples=4, deadline=None)
@given(seed=seeds)
def test_manipulability_gradient_matches_finite_differences(name, seed):
    r = robot(name)
    q, _ = random_state(r, seed)
    g = r.manipulability_gradient(q)
    eps = 1e-6
    for k in range(r.nq):
        dq = np.zeros(r.nq)
        dq[k] = eps
        fd = (r.manipulability(q + dq) - r.manipulability(q - dq)) / (2 * eps)
        assert g[k] == pytest.approx(fd, rel=1e-5, abs=1e-7)


@pytest.mark.parametrize("name", NAMES)
@SETTINGS
@given(seed=seeds)
def test_mass_matrix_symmetric_positive_definite(name, seed):
    r = robot(name)
    q, v = random_state(r, seed)
    M = r.dynamics(q, v).M
    HM = r.servo.H[:, None] * M
    np.testing.assert_allclose(HM, HM.T, atol=1e-10)
    assert np.linalg.eigvalsh(HM).min() > 0


@pytest.mark.parametrize("name", NAMES)
@SETTINGS
@given(seed=seeds)
def test_skew_symmetry_of_Mbar_dot_minus_2_Cbar(name, seed):
    """Mbar_dot - 2 Cbar is skew-symmetric (reading note §4, used by the proof of eq. 24)."""
    r = robot(name)
    q, v = random_state(r, seed)
    eps = 1e-6
    Mp = r.rigid_body_dynamics(r.integrate(q, v, eps), v).M
    Mm = r.rigid_body_dynamics(r.integrate(q, v, -eps), v).M
    Mdot = (Mp - Mm) / (2 * eps)
    S = Mdot - 2 * r.rigid_body_dynamics(q, v).C
    scale = max(1.0, np.abs(Mdot).max())
    np.testing.assert_allclose(S + S.T, 0.0, atol=1e-6 * scale)


@pytest.mark.parametrize("name", NAMES)
@SETTINGS
@given(seed=seeds)
def test_regressor_reproduces_pinocchio_dynamics(name, seed):
    """Phi chi == M sigma + C(q, v) v_c + G to round-off (eq. 20), M/C/G from crba etc."""
    r = robot(name)
    q, v = random_state(r, seed)
    rng = np.random.default_rng(seed + 1)
    v_c = rng.normal(size=r.nv)
    sigma = rng.normal(size=r.nv)
    T = r.transform(q).copy()
    Td = r.transform_dot(q, v).copy()
    Mq = pin.crba(r.model, r.data, q)
    Mq = np.triu(Mq) + np.triu(Mq, 1).T
    Cq = pin.computeCoriolisMatrix(r.model, r.data, q, T @ v)
    g = pin.computeGeneralizedGravity(r.model, r.data, q)
    s = r.servo
    expected = (
        T.T @ Mq @ T @ sigma + s.D * sigma + T.T @ (Mq @ Td + Cq @ T) @ v_c + s.P * v_c + T.T @ g
    ) / s.H
    got = r.regressor(q, v, v_c, sigma) @ r.parameters()
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())
    d = r.dynamics(q, v)
    np.testing.assert_allclose(d.M @ sigma + d.C @ v_c + d.G, expected, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("name", ["paper", "panda-omni", "kinova-carlike"])
def test_payload_changes_exactly_the_end_effector_body(name):
    r = robot(name)
    m = 1.7
    rp = r.with_payload(m)
    chi, chip = r.parameters(), rp.parameters()
    diff = np.flatnonzero(np.abs(chip - chi) > 0)
    names = [r.parameter_names()[i] for i in diff]
    ee_joint = r.model.names[r.model.frames[r.ee_frame_id].parentJoint]
    assert names and all(n.startswith(ee_joint + ".") for n in names)
    assert chip[diff[0]] - chi[diff[0]] == pytest.approx(m)  # the mass entry
    q, v = random_state(r, 3)
    rng = np.random.default_rng(0)
    v_c, sigma = rng.normal(size=r.nv), rng.normal(size=r.nv)
    # same regressor, new parameters: the model with the payload
    Phi = r.regressor(q, v, v_c, sigma)
    d = rp.dynamics(q, v)
    np.testing.assert_allclose(Phi @ chip, d.M @ sigma + d.C @ v_c + d.G, rtol=1e-9, atol=1e-9)
    # the total mass grew by exactly m
    assert rp.summary()["mass_kg"] == pytest.approx(r.summary()["mass_kg"] + m)


def test_perturbed_parameters_have_the_requested_relative_error():
    r = robot("paper")
    chi = r.parameters()
    hat = r.perturbed_parameters(0.3, np.random.default_rng(7))
    nz = chi != 0
    np.testing.assert_allclose(np.abs(hat[nz] / chi[nz] - 1.0), 0.3, rtol=1e-12)
    assert np.all(hat[~nz] == 0)
    hat2 = r.perturbed_parameters(0.3, np.random.default_rng(7))
    np.testing.assert_array_equal(hat, hat2)
    with pytest.raises(mobman.MobmanError):
        r.perturbed_parameters(float("nan"), np.random.default_rng(0))


@settings(max_examples=25, deadline=None)
@given(
    u=st.floats(-1, 1), w=st.floats(-2, 2), th=st.floats(-np.pi, np.pi),
    dt=st.floats(1e-4, 0.2),
)
def test_unicycle_never_moves_sideways(u, w, th, dt):
    r = robot("paper")
    q = r.neutral()
    q[2] = th
    v = np.zeros(r.nv)
    v[0], v[1] = u, w
    path = [q]
    for _ in range(20):
        path.append(r.integrate(path[-1], v, dt / 20))
    path = np.array(path)
    for a, b in zip(path[:-1], path[1:], strict=True):
        d = b[:2] - a[:2]
        th_mid = 0.5 * (a[2] + b[2])
        lateral = -np.sin(th_mid) * d[0] + np.cos(th_mid) * d[1]
        assert abs(lateral) < 1e-12
    assert path[-1][2] == pytest.approx(th + w * dt)
    np.testing.assert_array_equal(path[-1][3:], q[3:])


def test_omni_and_carlike_integrate_match_T():
    for name in ("panda-omni", "kinova-carlike"):
        r = robot(name)
        q, v = random_state(r, 11)
        eps = 1e-6
        fd = (r.integrate(q, v, eps) - r.integrate(q, v, -eps)) / (2 * eps)
        np.testing.assert_allclose(fd, r.transform(q) @ v, atol=1e-7)


def test_carlike_heading_rate_follows_steering():
    r = robot("kinova-carlike")
    q = r.neutral()
    q[3] = 0.3
    v = np.zeros(r.nv)
    v[0] = 0.5
    q1 = r.integrate(q, v, 0.1)
    assert q1[2] == pytest.approx(0.5 * np.tan(0.3) / r.platform.wheelbase * 0.1, rel=1e-9)


def test_user_urdf_string_with_omni_platform(tmp_path):
    xml = """<robot name="tiny">
      <link name="base"><inertial><mass value="2"/>
        <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>
      <link name="l1"><inertial><origin xyz="0.2 0 0"/><mass value="1"/>
        <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
      <link name="tip"/>
      <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
        <axis xyz="0 1 0"/><limit lower="-2" upper="2" velocity="1" effort="5"/></joint>
      <joint name="jt" type="fixed"><parent link="l1"/><child link="tip"/>
        <origin xyz="0.4 0 0"/></joint>
    </robot>"""
    r = mobman.load_robot(
        {"urdf": xml, "platform": "omni", "end_effector": "tip",
         "mount": {"xyz": [0, 0, 0.5], "rpy": [0, 0, 0]}}
    )
    assert (r.nq, r.nv) == (4, 4)
    np.testing.assert_allclose(r.ee_position(r.neutral()), [0.4, 0, 0.5], atol=1e-12)


def test_bad_specs_raise_mobman_errors():
    with pytest.raises(mobman.MobmanError, match="bundled robots"):
        mobman.load_robot("no-such-robot")
    with pytest.raises(mobman.MobmanError, match="unknown kind"):
        mobman.load_robot("paper", platform="hovercraft")
    with pytest.raises(mobman.FrameNotFoundError, match="end_effector"):
        mobman.load_robot("paper", end_effector="nope")
    with pytest.raises(mobman.MobmanError, match="unknown keys"):
        mobman.load_robot({"urdf": "x.urdf", "colour": "red"})
    with pytest.raises(mobman.MobmanError, match="lock"):
        mobman.load_robot("paper", locked_joints=["not_a_joint"])


def test_paper_robot_reaches_the_paper_heights():
    """At the paper's desired arm joints (reading note §5) the end-effector is 0.3-0.4 m
    high."""
    r = robot("paper")
    for arm in ((0.0, -0.6065, 1.2346), (0.0, 0.6065, -1.2346)):
        q = r.neutral()
        q[3:] = arm
        assert 0.3 <= r.ee_position(q)[2] <= 0.4
    assert (r.nq, r.nv) == (6, 5)  # 6 generalized coordinates, 5 mobility inputs (paper §7)
