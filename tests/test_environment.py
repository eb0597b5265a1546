"""Tests of mobman.world.environment: obstacles, dict round trips, clearances."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mobman.errors import MobmanError, ScenarioError
from mobman.world.environment import (
    OBSTACLE_KINDS,
    BoxObstacle,
    CylinderObstacle,
    Environment,
    PlatformFootprint,
    min_clearance,
    obstacle_from_dict,
)

finite = st.floats(-50.0, 50.0, allow_nan=False)
positive = st.floats(0.01, 10.0, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)


# --- validation -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"center": (0, 0), "radius": -1.0, "height": 1.0}, "radius"),
        ({"center": (0, 0), "radius": 0.0, "height": 1.0}, "radius"),
        ({"center": (0, 0), "radius": 1.0, "height": math.inf}, "height"),
        ({"center": (0, math.nan), "radius": 1.0, "height": 1.0}, "center[1]"),
        ({"center": (0, 0, 0), "radius": 1.0, "height": 1.0}, "center"),
        ({"center": (0, 0), "radius": True, "height": 1.0}, "radius"),
        ({"center": (0, 0), "radius": "big", "height": 1.0}, "radius"),
    ],
)
def test_cylinder_validation_names_field(kwargs, field):
    with pytest.raises(ScenarioError) as info:
        CylinderObstacle(**kwargs)
    assert info.value.field == field
    assert isinstance(info.value, MobmanError)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"center": (0, 0), "size": (1, 0, 1)}, "size[1]"),
        ({"center": (0, 0), "size": (1, 1, -2)}, "size[2]"),
        ({"center": (0, 0), "size": (1, 1)}, "size"),
        ({"center": (0, 0), "size": (1, 1, 1), "yaw": math.nan}, "yaw"),
    ],
)
def test_box_validation_names_field(kwargs, field):
    with pytest.raises(ScenarioError) as info:
        BoxObstacle(**kwargs)
    assert info.value.field == field


def test_footprint_and_environment_validation():
    with pytest.raises(ScenarioError, match="radius"):
        PlatformFootprint(0.0)
    assert PlatformFootprint(0.4).radius == 0.4
    with pytest.raises(ScenarioError, match="arm_clearance_height"):
        Environment((), arm_clearance_height=-1.0)
    with pytest.raises(ScenarioError, match=r"obstacles\[0\]"):
        Environment(("not an obstacle",))


# --- dicts ----------------------------------------------------------------------------


cylinders = st.builds(CylinderObstacle, st.tuples(finite, finite), positive, positive)
boxes = st.builds(
    BoxObstacle, st.tuples(finite, finite), st.tuples(positive, positive, positive), angle
)


@given(st.one_of(cylinders, boxes))
def test_obstacle_dict_round_trip(obstacle):
    data = obstacle.to_dict()
    assert obstacle_from_dict(data) == obstacle
    assert data["kind"] in OBSTACLE_KINDS


@given(st.lists(st.one_of(cylinders, boxes), max_size=5), st.one_of(st.none(), positive))
def test_environment_dict_round_trip(obstacles, height):
    env = Environment(tuple(obstacles), arm_clearance_height=math.inf if height is None else height)
    back = Environment.from_dict(env.to_dict())
    assert back.obstacles == env.obstacles
    assert back.arm_clearance_height == env.arm_clearance_height


def test_dict_examples_from_the_spec():
    cyl = obstacle_from_dict({"kind": "cylinder", "center": [1, 2], "radius": 0.3, "height": 0.4})
    assert cyl == CylinderObstacle((1.0, 2.0), 0.3, 0.4)
    box = obstacle_from_dict({"kind": "box", "center": [1, 2], "size": [1, 2, 0.5], "yaw": 0.1})
    assert box == BoxObstacle((1.0, 2.0), (1.0, 2.0, 0.5), 0.1)
    assert box.height == 0.5
    assert obstacle_from_dict({"kind": "box", "center": [0, 0], "size": [1, 1, 1]}).yaw == 0.0


def test_dict_errors_name_field_and_list_kinds():
    with pytest.raises(ScenarioError) as info:
        obstacle_from_dict({"kind": "sphere", "center": [0, 0]}, "obstacles[2]")
    assert info.value.field == "obstacles[2].kind"
    for kind in OBSTACLE_KINDS:
        assert kind in str(info.value)
    with pytest.raises(ScenarioError) as info:
        obstacle_from_dict({"kind": "cylinder", "center": [0, 0], "radius": 1})
    assert info.value.field == "obstacle.height"
    with pytest.raises(ScenarioError) as info:
        obstacle_from_dict({"kind": "cylinder", "center": [0, 0], "radius": 1, "height": 1, "x": 0})
    assert info.value.field == "obstacle.x"
    with pytest.raises(ScenarioError) as info:
        Environment.from_dict(
            {"obstacles": [{"kind": "box", "center": [0, 0], "size": [1, -1, 1]}]}, "scenario.env"
        )
    assert info.value.field == "scenario.env.obstacles[0].size[1]"
    with pytest.raises(ScenarioError, match="unknown key"):
        Environment.from_dict({"obstacle": []})


# --- low / tall ------------------------------------------------------------------------


def test_only_low_obstacles_are_avoided():
    low = CylinderObstacle((0, 0), 1.0, 0.3)
    tall = BoxObstacle((5, 0), (1, 1, 2.0))
    exact = CylinderObstacle((9, 0), 1.0, 1.0)
    env = Environment((low, tall, exact), arm_clearance_height=1.0)
    assert env.avoided_flags == (True, False, False)
    assert env.avoided_obstacles() == (low,)
    assert env.tall_obstacles == (tall, exact)
    assert Environment((tall,)).avoided_flags == (True,)  # default: everything is low


# --- clearances ------------------------------------------------------------------------


def test_clearance_disc_to_cylinder_and_platforms():
    env = Environment((CylinderObstacle((3.0, 0.0), 0.5, 0.2),))
    xy = np.array([[0.0, 0.0], [0.0, 1.0]])
    got = env.clearances(xy, np.array([0.3, 0.2]))
    # platform 0: cylinder 3 - 0.5 - 0.3 = 2.2, platform 1: 1 - 0.5 = 0.5
    assert got == pytest.approx([0.5, 0.5], abs=1e-14)
    got = env.clearances(xy[:1], 0.3)
    assert got == pytest.approx([2.2], abs=1e-14)
    assert min_clearance(env, xy, [0.3, 0.2]) == pytest.approx(0.5)


def test_clearance_disc_to_box_face_corner_inside():
    env = Environment((BoxObstacle((1.0, 2.0), (2.0, 1.0, 0.3)),))  # x in [0, 2], y in [1.5, 2.5]
    r = 0.25
    points = np.array(
        [
            [5.0, 2.2],  # facing the +x face: 3
            [1.3, -1.0],  # facing the -y face: 2.5
            [2.0 + 3.0, 2.5 + 4.0],  # corner region: 5
            [1.0, 2.0],  # at the centre: -0.5 (inside by half the short side)
            [1.9, 2.0],  # inside near the +x face: -0.1
        ]
    )
    expected = np.array([3.0, 2.5, 5.0, -0.5, -0.1]) - r
    for p, e in zip(points, expected, strict=True):
        assert env.clearances(p[None], r)[0] == pytest.approx(e, abs=1e-12)


def _segment_distance(p, a, b):
    ab = b - a
    s = np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + s * ab))


@settings(max_examples=60, deadline=None)
@given(
    st.tuples(finite, finite),
    st.tuples(positive, positive),
    angle,
    st.tuples(st.floats(-15, 15), st.floats(-15, 15)),
    st.floats(0.05, 1.0),
)
def test_clearance_rotated_box_matches_polygon_distance(center, half, yaw, offset, radius):
    """Signed box distance equals the distance to the four edges (negative inside)."""
    box = BoxObstacle(center, (2 * half[0], 2 * half[1], 0.5), yaw)
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s], [s, c]])
    corners = np.array(center) + (rot @ (np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * half).T).T
    p = np.array(center) + np.array(offset)
    dist = min(_segment_distance(p, corners[k], corners[(k + 1) % 4]) for k in range(4))
    local = rot.T @ (p - np.array(center))
    inside = abs(local[0]) < half[0] and abs(local[1]) < half[1]
    expected = (-dist if inside else dist) - radius
    got = Environment((box,)).clearances(p[None], radius)[0]
    assert got == pytest.approx(expected, abs=1e-9)


def test_overlapping_platforms_give_negative_clearance():
    env = Environment()
    got = env.clearances(np.array([[0.0, 0.0], [0.5, 0.0], [10.0, 0.0]]), 0.4)
    assert got[:2] == pytest.approx([-0.3, -0.3])
    assert got[2] == pytest.approx(9.5 - 0.8)
    assert env.clearances(np.array([[0.0, 0.0]]), 0.4)[0] == math.inf
    assert min_clearance(env, np.zeros((1, 2)), 0.4) == math.inf


def test_only_avoided_skips_tall_obstacles():
    env = Environment(
        (CylinderObstacle((1.0, 0.0), 0.2, 3.0), CylinderObstacle((4.0, 0.0), 0.5, 0.1)),
        arm_clearance_height=1.0,
    )
    xy = np.zeros((1, 2))
    assert env.clearances(xy, 0.3)[0] == pytest.approx(0.5)
    assert env.clearances(xy, 0.3, only_avoided=True)[0] == pytest.approx(3.2)


@settings(max_examples=150, deadline=None)
@given(
    obstacles=st.lists(st.one_of(cylinders, boxes), max_size=4),
    xy=st.lists(st.tuples(st.sampled_from([-3.0, 0.0, 0.5, 2.0]) | finite,
                          st.sampled_from([0.0, 1.2]) | finite), min_size=1, max_size=40),
    radii=st.lists(st.floats(0.05, 2.0), min_size=40, max_size=40),
    scale=st.sampled_from([1e-3, 1.0, 1e3]),
)
def test_nearest_clearance_is_the_smallest_clearance_bit_for_bit(obstacles, xy, radii,
                                                                 scale) -> None:
    """The swept smallest clearance equals the smallest of every disc's clearance exactly
    (shared x coordinates, touching and overlapping discs, tiny and huge layouts)."""
    env = Environment(tuple(obstacles))
    P = np.ascontiguousarray(np.array(xy, dtype=float) * scale)
    r = np.array(radii[: len(P)]) * scale
    assert env.nearest_clearance(P, r) == float(env.clearances(P, r).min())


def test_nearest_clearance_of_a_non_finite_position_is_the_clearances_one() -> None:
    """A NaN or infinite position: what the smallest of every clearance is (NaN for NaN)."""
    env = Environment((CylinderObstacle((3.0, 2.0), 0.5, 2.0),))
    r = np.full(3, 0.2)
    for bad in [(np.nan, 1.0), (np.inf, 0.0), (1.0, -np.inf)]:
        P = np.array([[0.0, 0.0], bad, [2.0, 0.0]])
        got, ref = env.nearest_clearance(P, r), float(env.clearances(P, r).min())
        assert got == ref or (math.isnan(got) and math.isnan(ref))
    P = np.array([[0.0, 0.0], [np.nan, 1.0], [2.0, 0.0]])
    assert math.isnan(env.nearest_clearance(P, r))
