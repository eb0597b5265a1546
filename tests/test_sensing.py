"""Tests of mobman.world.sensing: analytic ray casting, noise, nearest return."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mobman.errors import ScenarioError, SimulationError
from mobman.world.environment import BoxObstacle, CylinderObstacle, Environment
from mobman.world.sensing import LaserRangefinder


def _circle_ranges(angles_world, origin, center, radius, max_range):
    """Independent per-beam reference: chord geometry in the beam's own frame."""
    out = []
    rel = np.asarray(center, dtype=float) - np.asarray(origin, dtype=float)
    for a in angles_world:
        along = rel[0] * math.cos(a) + rel[1] * math.sin(a)
        perp = -rel[0] * math.sin(a) + rel[1] * math.cos(a)
        if abs(perp) <= radius and along > 0:
            out.append(min(along - math.sqrt(radius**2 - perp**2), max_range))
        else:
            out.append(max_range)
    return np.array(out)


def test_cylinder_straight_ahead():
    laser = LaserRangefinder(n_beams=181)
    env = Environment((CylinderObstacle((3.0, 0.0), 0.5, 0.2),))
    scan = laser.scan((0.0, 0.0, 0.0), env)
    assert scan.angles[90] == 0.0
    assert scan.ranges[90] == pytest.approx(2.5, abs=1e-12)
    d, alpha = scan.nearest()
    assert d == pytest.approx(2.5, abs=1e-12)
    assert alpha == 0.0


@settings(max_examples=40, deadline=None)
@given(
    st.floats(-5, 5),
    st.floats(-5, 5),
    st.floats(-math.pi, math.pi),
    st.floats(0.8, 3.5),
    st.floats(-1.5, 1.5),
    st.floats(0.1, 0.6),
)
def test_cylinder_every_beam_matches_chord_geometry(x, y, theta, dist, bearing, radius):
    laser = LaserRangefinder(fov=math.pi, n_beams=91, max_range=4.0)
    center = (x + dist * math.cos(theta + bearing), y + dist * math.sin(theta + bearing))
    if dist <= radius:
        return
    env = Environment((CylinderObstacle(center, radius, 0.3),))
    scan = laser.scan((x, y, theta), env)
    expected = _circle_ranges(theta + scan.angles, (x, y), center, radius, 4.0)
    np.testing.assert_allclose(scan.ranges, expected, atol=1e-9)


def test_box_face_and_misses():
    # Face at x = 2, spanning y in [-1, 1].
    env = Environment((BoxObstacle((2.5, 0.0), (1.0, 2.0, 0.3)),))
    laser = LaserRangefinder(fov=math.pi, n_beams=181, max_range=4.0)
    scan = laser.scan((0.0, 0.0, 0.0), env)
    hits_face = np.abs(2.0 * np.tan(scan.angles)) < 1.0 - 1e-9
    np.testing.assert_allclose(
        scan.ranges[hits_face], 2.0 / np.cos(scan.angles[hits_face]), atol=1e-12
    )
    # Beams steeper than 60 deg pass the box (at x = 2 they are at |y| > 3.4).
    wide = np.abs(scan.angles) > math.radians(60)
    assert np.all(scan.ranges[wide] == 4.0)


def test_box_rotated_with_the_scene():
    """Rotating and translating robot and box together leaves the scan unchanged."""
    laser = LaserRangefinder(n_beams=121)
    ref = laser.scan((0.0, 0.0, 0.0), Environment((BoxObstacle((2.0, 0.5), (1.0, 0.6, 0.3), 0.4),)))
    phi, t = 1.1, np.array([3.0, -2.0])
    c, s = math.cos(phi), math.sin(phi)
    center = t + np.array([c * 2.0 - s * 0.5, s * 2.0 + c * 0.5])
    moved = laser.scan(
        (t[0], t[1], phi), Environment((BoxObstacle(tuple(center), (1.0, 0.6, 0.3), 0.4 + phi),))
    )
    np.testing.assert_allclose(moved.ranges, ref.ranges, atol=1e-10)
    assert np.any(ref.ranges < 4.0)


def test_corner_hit_of_axis_aligned_box():
    """Beam at 45 deg onto a box corner at (1, 1)."""
    env = Environment((BoxObstacle((1.5, 1.5), (1.0, 1.0, 0.2)),))
    laser = LaserRangefinder(fov=math.pi / 2, n_beams=3)  # -45, 0, 45 deg
    scan = laser.scan((0.0, 0.0, 0.0), env)
    assert scan.ranges[2] == pytest.approx(math.sqrt(2.0), abs=1e-12)
    assert scan.ranges[1] == 4.0 and scan.ranges[0] == 4.0


def test_nothing_hit_or_too_far():
    laser = LaserRangefinder(max_range=2.0)
    env = Environment((CylinderObstacle((3.0, 0.0), 0.5, 0.2),))  # 2.5 m away
    scan = laser.scan((0.0, 0.0, 0.0), env)
    assert np.all(scan.ranges == 2.0)
    assert not scan.hits.any()
    assert scan.nearest() == (2.0, 0.0)
    behind = laser.scan((0.0, 0.0, math.pi), Environment((CylinderObstacle((1.5, 0.0), 0.5, 0.2),)))
    assert np.all(behind.ranges == 2.0)  # the half-disc field of view looks away
    assert np.all(laser.scan((0.0, 0.0, 0.0), None).ranges == 2.0)


def test_other_platforms_are_seen():
    laser = LaserRangefinder(n_beams=181)
    others = np.array([[0.0, 2.0], [-3.0, 0.0]])
    scan = laser.scan((0.0, 0.0, 0.0), None, others, np.array([0.4, 0.4]))
    d, alpha = scan.nearest()
    assert d == pytest.approx(1.6, abs=1e-12)
    assert alpha == pytest.approx(math.pi / 2)  # on the left: positive
    with pytest.raises(ScenarioError, match="other_radii"):
        laser.scan((0.0, 0.0, 0.0), None, others)


def test_scan_team_excludes_self():
    laser = LaserRangefinder(fov=2 * math.pi, n_beams=360)
    poses = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, math.pi / 2]])
    a, b = laser.scan_team(poses, None, 0.3)
    assert a.nearest().distance == pytest.approx(1.7, abs=1e-12)
    assert a.nearest().angle == pytest.approx(0.0, abs=1e-12)
    assert b.nearest().distance == pytest.approx(1.7, abs=1e-12)
    assert b.nearest().angle == pytest.approx(math.pi / 2, abs=1e-12)  # robot 0 is on its left


def test_tall_obstacles_are_not_seen():
    env = Environment(
        (CylinderObstacle((2.0, 0.0), 0.3, 1.5), BoxObstacle((0.0, 2.0), (1, 1, 2.0))),
        arm_clearance_height=1.0,
    )
    scan = LaserRangefinder().scan((0.0, 0.0, 0.0), env)
    assert np.all(scan.ranges == 4.0)


def test_nearest_sign_left_positive_right_negative():
    laser = LaserRangefinder(n_beams=181)
    left = laser.scan((0.0, 0.0, 0.3), Environment((CylinderObstacle((1.0, 2.5), 0.3, 0.2),)))
    right = laser.scan((0.0, 0.0, 0.3), Environment((CylinderObstacle((2.5, -1.0), 0.3, 0.2),)))
    assert left.nearest().angle > 0.0
    assert right.nearest().angle < 0.0
    bearing = math.atan2(2.5, 1.0) - 0.3
    assert left.nearest().angle == pytest.approx(bearing, abs=math.radians(1.0))


def test_mount_offset_and_inside_obstacle():
    env = Environment((CylinderObstacle((3.0, 0.0), 0.5, 0.2),))
    laser = LaserRangefinder(mount_xy=(0.2, 0.0))
    assert laser.scan((0.0, 0.0, 0.0), env).nearest().distance == pytest.approx(2.3)
    side = LaserRangefinder(mount_xy=(0.0, 0.5))
    # Heading -pi/2 (looking along -Y): the laser sits at (0.5, 0) in the world frame.
    scan = side.scan(
        (0.0, 0.0, -math.pi / 2), Environment((CylinderObstacle((0.5, -2.0), 0.5, 0.2),))
    )
    assert scan.nearest().distance == pytest.approx(1.5, abs=1e-12)
    inside = LaserRangefinder().scan((3.0, 0.0, 0.0), env)
    assert np.all(inside.ranges == 0.0)
    in_box = LaserRangefinder().scan(
        (0.0, 0.0, 0.0), Environment((BoxObstacle((0, 0), (1, 1, 1)),))
    )
    assert np.all(in_box.ranges == 0.0)


def test_noise_statistics_and_seed():
    env = Environment((BoxObstacle((3.0, 0.0), (2.0, 40.0, 0.3)),))  # wall at x = 2
    laser = LaserRangefinder(fov=0.2, n_beams=4001, noise_std=0.02, seed=7)
    truth = LaserRangefinder(fov=0.2, n_beams=4001).scan((0.0, 0.0, 0.0), env).ranges
    scan = laser.scan((0.0, 0.0, 0.0), env)
    residual = scan.ranges - truth
    assert abs(residual.mean()) < 4 * 0.02 / math.sqrt(4001)
    assert residual.std() == pytest.approx(0.02, rel=0.05)
    again = LaserRangefinder(fov=0.2, n_beams=4001, noise_std=0.02, seed=7)
    np.testing.assert_array_equal(again.scan((0.0, 0.0, 0.0), env).ranges, scan.ranges)
    assert not np.array_equal(laser.scan((0.0, 0.0, 0.0), env).ranges, scan.ranges)
    # Misses stay at max_range, noise never leaves [0, max_range].
    empty = laser.scan((0.0, 0.0, math.pi), env)
    assert np.all(empty.ranges == laser.max_range)


def test_beam_layout_and_validation():
    full = LaserRangefinder(fov=2 * math.pi, n_beams=8)
    assert len(set(np.round(np.mod(full.angles, 2 * math.pi), 12))) == 8
    assert LaserRangefinder(n_beams=1).angles.tolist() == [0.0]
    half = LaserRangefinder()
    assert half.angles[0] == pytest.approx(-math.pi / 2) and half.angles[-1] == pytest.approx(
        math.pi / 2
    )
    with pytest.raises(ValueError):
        half.angles[0] = 1.0  # read-only, shared by every scan
    for kwargs, field in [
        ({"fov": 0.0}, "fov"),
        ({"fov": 7.0}, "fov"),
        ({"n_beams": 0}, "n_beams"),
        ({"n_beams": 2.5}, "n_beams"),
        ({"max_range": -1.0}, "max_range"),
        ({"noise_std": -0.1}, "noise_std"),
        ({"mount_xy": (0.0,)}, "mount_xy"),
    ]:
        with pytest.raises(ScenarioError) as info:
            LaserRangefinder(**kwargs)
        assert info.value.field == field


def test_non_finite_pose_is_an_error():
    with pytest.raises(SimulationError):
        LaserRangefinder().scan((0.0, math.nan, 0.0), None)
