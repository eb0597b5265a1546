"""Tests of mobman.control.formation: the prism maps, their Jacobians and the eq. 7 controller."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from mobman.control.formation import (
    Formation,
    FormationCommand,
    FormationController,
    strip_handedness,
    structure_variable_names,
    wrap_angle,
)
from mobman.control.planning import paper_plan
from mobman.errors import FormationError, MobmanError

SETTINGS = settings(max_examples=60, deadline=None)


def _wrapdiff(a, b):
    return np.asarray(wrap_angle(np.asarray(a) - np.asarray(b)))


@st.composite
def formations_and_r(draw, n_min=3, n_max=8):
    """A formation (random handedness per prism) and a valid, well-conditioned r."""
    n = draw(st.integers(n_min, n_max))
    hand = draw(st.lists(st.sampled_from([1, -1]), min_size=n - 2, max_size=n - 2))
    F = Formation(n, hand)
    length = st.floats(0.3, 3.0)
    angle = st.floats(0.15, math.pi - 0.15)
    r = [
        draw(st.floats(-10, 10)),
        draw(st.floats(-10, 10)),
        draw(st.floats(-3.1, 3.1)),
        draw(length),
        draw(length),
        draw(angle),
        draw(st.floats(-1, 2)),
        draw(st.floats(-1, 2)),
        draw(st.floats(-1, 2)),
    ]
    for _ in range(3, n):
        r += [draw(length), draw(angle), draw(st.floats(-1, 2))]
    return F, np.array(r)


@st.composite
def formations_and_x(draw, n_min=3, n_max=8):
    """Random non-degenerate end-effector positions and a formation with their handedness."""
    n = draw(st.integers(n_min, n_max))
    coords = st.floats(-5, 5)
    x = np.array(draw(st.lists(coords, min_size=3 * n, max_size=3 * n))).reshape(n, 3)
    F0 = Formation(n)
    hand = F0.handedness_of(x)
    assume(all(h != 0 for h in hand))
    F = Formation(n, hand)
    try:
        r = F.forward(x)
    except FormationError:
        assume(False)
    betas = r[F.angle_mask][1:]
    lengths = r[[3, 4] + [3 * i for i in range(3, n)]]
    assume(np.all(betas > 0.1) and np.all(betas < math.pi - 0.1) and np.all(lengths > 0.2))
    # the leader's centroid must not sit on h1 (psi well defined)
    assume(np.hypot(*(x[0, :2] - r[:2])) > 0.1)
    return F, x


# ----------------------------------------------------------------------------- structure
def test_names_masks_and_slices():
    F = Formation(5)
    assert F.n_vars == 15
    assert (
        F.variable_names
        == structure_variable_names(5)
        == [
            "x",
            "y",
            "psi",
            "p",
            "q",
            "beta",
            "z1",
            "z2",
            "z3",
            "q2",
            "beta2",
            "z4",
            "q3",
            "beta3",
            "z5",
        ]
    )
    assert [F.variable_names[i] for i in np.flatnonzero(F.angle_mask)] == [
        "psi",
        "beta",
        "beta2",
        "beta3",
    ]
    assert [F.variable_names[sl] for sl in F.prism_slices] == [
        F.variable_names[:9],
        ["q2", "beta2", "z4"],
        ["q3", "beta3", "z5"],
    ]
    assert F.handedness == (1, 1, 1)
    assert Formation(5, -1).handedness == (-1, -1, -1)
    assert strip_handedness(5, -1) == (-1, 1, -1)


@pytest.mark.parametrize(
    "args, kwargs",
    [((2,), {}), ((3.0,), {}), ((4, [1]), {}), ((4, [1, 0]), {}), ((3,), {"min_length": 0.0})],
)
def test_bad_construction(args, kwargs):
    with pytest.raises(FormationError):
        Formation(*args, **kwargs)


def test_paper_formulas_r1r2r3_and_r1r3r2():
    """Inverse map equals the paper's printed R1R2R3 and (corrected) R1R3R2 formulas."""
    xF, yF, psi, p, q, beta = 3.56, 6.0, 0.7, 1.75, 1.2, 1.4
    rF = math.sqrt(p * p + q * q - 2 * p * q * math.cos(beta))
    hF = math.sqrt((p * p + q * q - rF * rF / 2) / 2)
    alpha = math.acos((p * p + hF * hF - rF * rF / 4) / (2 * p * hF))
    h1 = np.array([xF + 2 / 3 * hF * math.sin(psi), yF + 2 / 3 * hF * math.cos(psi)])
    h2a = h1 - p * np.array([math.sin(alpha + psi), math.cos(alpha + psi)])
    h3a = h1 + q * np.array([math.sin(beta - alpha - psi), -math.cos(beta - alpha - psi)])
    h2b = h1 + p * np.array([math.sin(alpha - psi), -math.cos(alpha - psi)])
    h3b = h1 - q * np.array([math.sin(beta - alpha + psi), math.cos(beta - alpha + psi)])
    r = np.array([xF, yF, psi, p, q, beta, 0.4, 0.3, 0.2])
    for s, h2, h3 in [(1, h2a, h3a), (-1, h2b, h3b)]:
        F = Formation(3, s)
        x = F.inverse(r).reshape(3, 3)
        np.testing.assert_allclose(x[:, :2], np.array([h1, h2, h3]), atol=1e-12)
        np.testing.assert_allclose(x[:, 2], [0.4, 0.3, 0.2])
        d2, d3 = x[1, :2] - x[0, :2], x[2, :2] - x[0, :2]
        assert np.sign(d2[0] * d3[1] - d2[1] * d3[0]) == s  # +1: cross(h2-h1, h3-h1)_z > 0
        assert F.handedness_of(x) == (s,)


def test_forward_known_triangle():
    """psi is measured from +Y toward +X; beta is the angle at h1."""
    F = Formation(3)
    x = np.array([[2.0, 0.0, 0.5], [-1.0, -1.0, 0.3], [-1.0, 1.0, 0.3]])
    r = F.forward(x)
    np.testing.assert_allclose(r[:2], [0.0, 0.0], atol=1e-15)
    assert r[2] == pytest.approx(math.pi / 2)  # h1 ahead along +X
    assert r[3] == pytest.approx(math.hypot(3, 1))
    assert r[4] == pytest.approx(math.hypot(3, 1))
    assert r[5] == pytest.approx(2 * math.atan2(1, 3))
    np.testing.assert_allclose(r[6:], [0.5, 0.3, 0.3])
    # h2 on the -Y side of h1 -> h3 turns clockwise: R1R3R2
    assert F.handedness_of(x) == (-1,)
    np.testing.assert_allclose(F.forward(x.reshape(-1)), r)


def test_chained_prism_definition():
    """q_j, beta_j are measured at the apex R_{k-2} against the edge to R_{k-1}."""
    F = Formation(4, [1, -1])
    x = np.array([[0, 1, 0], [-1, 0, 0], [1, 0, 0], [-1, -2, 0.7]], dtype=float)
    r = F.forward(x)
    assert r[9] == pytest.approx(2.0)  # |h4 - h2|
    assert r[10] == pytest.approx(math.pi / 2)  # angle at h2 between h3-h2 and h4-h2
    assert r[11] == 0.7
    assert F.handedness_of(x) == (1, -1)
    np.testing.assert_allclose(F.inverse(r), x.reshape(-1), atol=1e-12)


# ----------------------------------------------------------------------------- round trips
@SETTINGS
@given(formations_and_r())
def test_forward_of_inverse_is_identity(fr):
    F, r = fr
    x = F.inverse(r)
    r2 = F.forward(x)
    mask = F.angle_mask
    np.testing.assert_allclose(r2[~mask], r[~mask], atol=1e-9)
    np.testing.assert_allclose(_wrapdiff(r2[mask], r[mask]), 0.0, atol=1e-9)
    assert F.handedness_of(x) == F.handedness


@SETTINGS
@given(formations_and_x())
def test_inverse_of_forward_is_identity(fx):
    F, x = fx
    np.testing.assert_allclose(F.inverse(F.forward(x)), x.reshape(-1), atol=1e-9)


def test_mirror_handedness_gives_mirror_positions():
    """The other handedness reflects the triangle about the median through h1."""
    r = np.array([0.0, 0.0, 0.0, 1.75, 1.2, 1.4, 0.4, 0.3, 0.3])  # psi = 0: median along Y
    xa = Formation(3, 1).inverse(r).reshape(3, 3)
    xb = Formation(3, -1).inverse(r).reshape(3, 3)
    np.testing.assert_allclose(xb[:, 0], -xa[:, 0], atol=1e-12)
    np.testing.assert_allclose(xb[:, 1:], xa[:, 1:], atol=1e-12)


# ----------------------------------------------------------------------------- Jacobians
def _fd(f, z, h=1e-6):
    cols = []
    for k in range(z.size):
        e = np.zeros(z.size)
        e[k] = h
        cols.append((f(z + e) - f(z - e)) / (2 * h))
    return np.array(cols).T


@settings(max_examples=25, deadline=None)
@given(formations_and_r())
def test_jacobians_match_finite_differences(fr):
    F, r = fr
    x = F.inverse(r)

    def fwd(xx):
        rr = F.forward(xx)
        rr[F.angle_mask] = np.unwrap(np.vstack([r[F.angle_mask], rr[F.angle_mask]]), axis=0)[1]
        return rr

    J = F.jacobian(x)
    Jinv = F.inverse_jacobian(r)
    np.testing.assert_allclose(J, _fd(fwd, x), atol=2e-6 * max(1.0, np.abs(J).max()))
    np.testing.assert_allclose(Jinv, _fd(F.inverse, r), atol=2e-6 * max(1.0, np.abs(Jinv).max()))


@settings(max_examples=40, deadline=None)
@given(formations_and_r(), st.integers(0, 2**32 - 1))
def test_jacobian_products_and_inverse_velocity(fr, seed):
    F, r = fr
    x = F.inverse(r)
    J = F.jacobian(x)
    Jinv = F.inverse_jacobian(r)
    np.testing.assert_allclose(J @ Jinv, np.eye(F.n_vars), atol=1e-9 * np.abs(Jinv).max())
    r_dot = np.random.default_rng(seed).normal(size=F.n_vars)
    np.testing.assert_allclose(
        F.inverse_velocity(r, r_dot), Jinv @ r_dot, atol=1e-10 * (1 + np.abs(Jinv @ r_dot).max())
    )


def test_inverse_jacobian_block_lower_triangular():
    n = 6
    F = Formation(n, strip_handedness(n))
    r = np.array([0, 0, 1.0, 1.5, 1.2, 1.3, 0.4, 0.3, 0.3] + [1.3, 1.1, 0.3] * (n - 3))
    Jinv = F.inverse_jacobian(r)
    J = F.jacobian(F.inverse(r))
    for i in range(n):  # robot i (0-based) depends on prisms up to its own only
        last = max(9, 3 * (i + 1))
        assert np.all(Jinv[3 * i : 3 * i + 3, last:] == 0.0)
        assert np.all(J[3 * i : 3 * i + 3, last:] == 0.0)


def test_inverse_velocity_scales_to_100_robots():
    n = 100
    F = Formation(n, strip_handedness(n))
    r = np.array([0, 0, 1.0, 1.5, 1.2, 1.3, 0.4, 0.3, 0.3] + [1.3, 1.1, 0.3] * (n - 3))
    r_dot = np.random.default_rng(1).normal(size=3 * n)
    x_dot = F.inverse_velocity(r, r_dot)
    np.testing.assert_allclose(x_dot, F.inverse_jacobian(r) @ r_dot, atol=1e-8)
    np.testing.assert_allclose(F.jacobian(F.inverse(r)) @ x_dot, r_dot, atol=1e-8)


# ----------------------------------------------------------------------------- errors
def test_error_wraps_angles():
    F = Formation(4)
    r = np.zeros(12)
    r_d = np.zeros(12)
    r[2], r_d[2] = 3.1, -3.1  # psi
    r[10], r_d[10] = 0.2, 0.2 + 2 * math.pi  # beta2
    r[0], r_d[0] = 0.0, 7.0  # x is not an angle
    e = F.error(r_d, r)
    assert e[2] == pytest.approx(2 * math.pi - 6.2)
    assert e[10] == pytest.approx(0.0, abs=1e-12)
    assert e[0] == 7.0
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    w = wrap_angle(np.linspace(-20, 20, 401))
    assert np.all(w > -math.pi) and np.all(w <= math.pi)


@pytest.mark.parametrize(
    "index, value, name",
    [
        (3, 0.0, "p"),
        (4, -1.0, "q"),
        (5, 0.0, "beta"),
        (5, math.pi, "beta"),
        (9, 0.0, "q2"),
        (10, 3.14159, "beta2"),
        (0, math.nan, "x"),
    ],
)
def test_validate_names_the_bad_variable(index, value, name):
    F = Formation(4)
    r = np.array([0, 0, 0, 1.5, 1.2, 1.3, 0, 0, 0, 1.0, 1.0, 0])
    F.validate(r)
    r[index] = value
    with pytest.raises(FormationError, match=rf"\b{name}\b"):
        F.validate(r)
    with pytest.raises(FormationError):
        F.inverse(r)
    with pytest.raises(MobmanError):
        F.inverse_jacobian(r)


@pytest.mark.parametrize(
    "x",
    [
        [[0, 0, 0], [1, 0, 0], [2, 0, 0]],  # collinear
        [[0, 0, 0], [0, 0, 1], [1, 1, 0]],  # h1 == h2 in the plane
        [[1, 0, 0], [0, 0, 0], [2, 0, 0]],  # h1 between h2 and h3: beta = pi
        [[0, 0, 0], [1, 0, 0], [0, 1, math.inf]],
    ],
)
def test_forward_degenerate_raises(x):
    F = Formation(3)
    with pytest.raises(FormationError):
        F.forward(x)
    with pytest.raises(FormationError):
        F.jacobian(x)


def test_forward_degenerate_chained_prism():
    F = Formation(4)
    x = [[0, 1, 0], [-1, 0, 0], [1, 0, 0], [3, 0, 0]]  # R4 on the line R2-R3
    with pytest.raises(FormationError, match="beta2"):
        F.forward(x)


def test_wrong_shapes_raise():
    F = Formation(3)
    with pytest.raises(FormationError):
        F.forward(np.zeros(8))
    with pytest.raises(FormationError):
        F.inverse(np.zeros(12))


# ----------------------------------------------------------------------------- controller
def _paper_setup():
    F = Formation(3, 1)
    plan = paper_plan()
    r_d0, _ = plan.sample(0.0)
    r0 = r_d0 + np.array([0.5, -0.4, 0.3, 0.3, -0.2, 0.2, 0.1, -0.1, 0.05])
    return F, plan, F.inverse(r0)


def test_controller_validation():
    F = Formation(3)
    with pytest.raises(FormationError):
        FormationController(F, 0.0, 1.0)
    with pytest.raises(FormationError):
        FormationController(F, [1.0] * 8, 1.0)
    with pytest.raises(FormationError):
        FormationController(F, 1.0, 1.0, jacobian_at="somewhere")


def test_controller_command_fields():
    F, plan, x0 = _paper_setup()
    ctrl = FormationController(F, 0.5, np.full(9, 2.0))
    r_d, r_d_dot = plan.sample(0.0)
    cmd = ctrl.compute(r_d, r_d_dot, x0)
    assert isinstance(cmd, FormationCommand)
    np.testing.assert_allclose(cmd.r, F.forward(x0))
    np.testing.assert_allclose(cmd.r_tilde, F.error(r_d, cmd.r))
    np.testing.assert_allclose(cmd.r_dot_ref, r_d_dot + 0.5 * np.tanh(2.0 * cmd.r_tilde))
    np.testing.assert_allclose(cmd.x_d, F.inverse(r_d))
    # "actual": J_F(x) x_d_dot = r_dot_ref exactly
    np.testing.assert_allclose(F.jacobian(x0) @ cmd.x_d_dot, cmd.r_dot_ref, atol=1e-12)
    cmd_d = FormationController(F, 0.5, 2.0, jacobian_at="desired").compute(r_d, r_d_dot, x0)
    np.testing.assert_allclose(cmd_d.x_d_dot, F.inverse_jacobian(r_d) @ cmd.r_dot_ref)


def test_controller_zero_error_feeds_forward():
    """With r = r_d the command is J_F^-1 r_d_dot: the formation moves with the plan."""
    F, plan, _ = _paper_setup()
    r_d, r_d_dot = plan.sample(3.0)
    cmd = FormationController(F, 1.0, 1.0).compute(r_d, r_d_dot, F.inverse(r_d))
    np.testing.assert_allclose(cmd.r_tilde, 0.0, atol=1e-12)
    np.testing.assert_allclose(cmd.x_d_dot, F.inverse_velocity(r_d, r_d_dot), atol=1e-12)


def test_controller_rejects_mirrored_robots():
    F, plan, _ = _paper_setup()
    r_d, r_d_dot = plan.sample(0.0)
    mirrored = Formation(3, -1).inverse(r_d)
    with pytest.raises(FormationError, match="handedness"):
        FormationController(F, 1.0, 1.0).compute(r_d, r_d_dot, mirrored)
    cmd = FormationController(F, 1.0, 1.0, check_handedness=False).compute(r_d, r_d_dot, mirrored)
    np.testing.assert_allclose(cmd.r_tilde, 0.0, atol=1e-12)


@pytest.mark.parametrize("jacobian_at", ["actual", "desired"])
def test_closed_loop_eq8_lyapunov_decreases(jacobian_at):
    """Perfect velocity tracking x_dot = x_d_dot: V = |r_tilde|^2 / 2 decreases to ~0 (eq. 8)."""
    F, plan, x = _paper_setup()
    ctrl = FormationController(F, k1=1.0, k2=2.0, jacobian_at=jacobian_at)
    dt, T = 2e-3, 12.0
    V = []
    for k in range(int(T / dt)):
        r_d, r_d_dot = plan.sample(k * dt)
        cmd = ctrl.compute(r_d, r_d_dot, x)
        V.append(0.5 * cmd.r_tilde @ cmd.r_tilde)
        x = x + dt * cmd.x_d_dot
    V = np.array(V)
    assert V[0] > 0.1
    if jacobian_at == "actual":
        # strictly decreasing up to the Euler discretisation error O(dt^2)
        assert np.all(np.diff(V) <= 1e-7)
    else:
        assert np.all(np.diff(V[: len(V) // 2]) <= 1e-7)
    r_d, _ = plan.sample(len(V) * dt)
    final = F.error(r_d, F.forward(x))
    assert np.abs(final).max() < 1e-3


def test_chained_closed_loop_converges():
    """Six robots (strip), a moving plan: every prism's error goes to ~0."""
    from mobman.control.planning import ConstantShape, FormationPlan, LemniscateTrajectory

    n = 6
    F = Formation(n, strip_handedness(n))
    shape = [1.5, 1.2, 1.3, 0.4, 0.3, 0.3] + [1.3, 1.1, 0.3] * (n - 3)
    plan = FormationPlan(LemniscateTrajectory(size=2.0, period=40.0), ConstantShape(shape))
    r_d0, _ = plan.sample(0.0)
    x = F.inverse(r_d0 + 0.1 * np.sin(np.arange(3 * n)))
    ctrl = FormationController(F, 1.0, 2.0)
    dt = 5e-3
    for k in range(int(8.0 / dt)):
        r_d, r_d_dot = plan.sample(k * dt)
        x = x + dt * ctrl.compute(r_d, r_d_dot, x).x_d_dot
    r_d, _ = plan.sample(8.0)
    assert np.all(F.prism_errors(F.error(r_d, F.forward(x))) < 1e-3)
