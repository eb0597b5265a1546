"""URDF ``<mimic>`` joints: the relation q_j = multiplier q_m + offset is kept (both joints
locked, the mimicking one at the related value) or the robot is refused naming the joint;
never an independent, actuated copy.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mobman
from mobman.errors import RobotSpecError, URDFError

INERTIAL = ('<inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" '
            'ixz="0" iyz="0"/></inertial>')


def _arm(multiplier: float, offset: float) -> str:
    links = "".join(f'<link name="l{i}">{INERTIAL}</link>' for i in range(4))
    joints = "".join(
        f'<joint name="j{i}" type="revolute"><parent link="l{i - 1}"/><child link="l{i}"/>'
        f'<origin xyz="0 0 0.2"/><axis xyz="0 1 0"/>'
        f'<limit lower="-2" upper="2" effort="10" velocity="1"/>'
        + (f'<mimic joint="j2" multiplier="{multiplier!r}" offset="{offset!r}"/>' if i == 3
           else "") + "</joint>" for i in range(1, 4))
    return f'<robot name="m">{links}{joints}</robot>'


def _load(xml: str, locked=()):
    return mobman.load_robot({"urdf": xml, "platform": "omni", "end_effector": "l3",
                              "locked_joints": locked,
                              "platform_body": {"mass": 20.0, "size": [0.5, 0.5, 0.3]}})


def test_a_free_mimic_joint_is_refused_naming_it():
    with pytest.raises(URDFError, match="joint 'j3' mimics 'j2'"):
        _load(_arm(1.0, 0.0))


def test_locking_only_one_side_is_refused():
    with pytest.raises(URDFError, match="j3"):
        _load(_arm(1.0, 0.0), ["j3"])
    with pytest.raises(URDFError, match="j3"):
        _load(_arm(1.0, 0.0), ["j2"])



@given(st.floats(-1.5, 1.5), st.floats(-0.3, 0.3), st.floats(-0.5, 0.5))
@settings(max_examples=15, deadline=None)
def test_the_mimicking_joint_is_locked_at_the_related_value(multiplier, offset, q2):
    target = multiplier * q2 + offset
    spec_locked = {"j2": q2, "j3": target}
    robot = _load(_arm(multiplier, offset), spec_locked)
    assert robot.n_arm == 1
    assert robot._q_lock[1] == pytest.approx(q2) and robot._q_lock[2] == pytest.approx(target)
    # names only: the mimicked joint at its default (0), the mimicking one at the offset
    robot = _load(_arm(multiplier, offset), ["j3", "j2"])
    assert robot._q_lock[2] == pytest.approx(offset)


def test_a_lock_value_that_breaks_the_relation_is_refused():
    with pytest.raises(URDFError, match="the relation gives"):
        _load(_arm(2.0, 0.1), {"j2": 0.3, "j3": 0.0})


def test_a_related_value_outside_the_limits_is_refused():
    with pytest.raises(RobotSpecError, match="j3"):
        _load(_arm(10.0, 0.0), {"j2": 0.5, "j3": 5.0})


def test_the_bundled_robots_with_mimic_fingers_still_load():
    robot = mobman.load_robot("panda-omni")
    assert np.all(np.isfinite(robot._q_lock))
