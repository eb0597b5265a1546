"""Joints and the kinematic tree of an untrusted URDF.

:func:`mobman.robots.urdf_joints.read_joint` parses a ``<joint>`` (type, parent and child
links, origin, unit axis, limits, dynamics, mimic);
:func:`mobman.robots.urdf_joints.check_tree` checks that the links form one tree no deeper
than ``MAX_TREE_DEPTH`` joints; :func:`mobman.robots.urdf_joints.check_mimics` that every
mimic names an existing joint of the same kind.
"""

from __future__ import annotations

from dataclasses import dataclass
from xml.etree import ElementTree as ET

import numpy as np

from mobman.robots.urdf_limits import MAX_TREE_DEPTH
from mobman.robots.urdf_values import ValueReader, frozen

__all__ = ["JOINT_TYPES", "JointInfo", "MimicInfo", "check_mimics", "check_tree", "read_joint"]

JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed", "floating", "planar")
"""The joint types of the URDF specification."""

_ROTATIONAL = ("revolute", "continuous")


@dataclass(frozen=True)
class MimicInfo:
    """A ``<mimic>`` element: ``q = multiplier * q_joint + offset``."""

    joint: str
    multiplier: float
    offset: float


@dataclass(frozen=True)
class JointInfo:
    """A joint as parsed; lengths [m], angles [rad], velocities [m/s or rad/s].

    ``lower``/``upper`` are set for revolute and prismatic joints only; ``velocity`` and
    ``effort`` whenever a ``<limit>`` is given; ``axis`` is a unit vector (URDF default
    ``(1, 0, 0)`` when absent).
    """

    name: str
    type: str
    parent: str
    child: str
    origin_xyz: np.ndarray
    origin_rpy: np.ndarray
    axis: np.ndarray
    lower: float | None
    upper: float | None
    velocity: float | None
    effort: float | None
    mimic: MimicInfo | None = None


def read_joint(values: ValueReader, elem: ET.Element, name: str, links: dict) -> JointInfo:
    """Parse and check the ``<joint>`` ``elem`` named ``name`` between two of ``links``.

    A non-unit axis is normalised in ``elem`` too (what Pinocchio then reads).
    """
    where = f"joint {name!r}"
    jtype = elem.get("type")
    if jtype not in JOINT_TYPES:
        raise values.fail(
            f"{where}: invalid type {jtype!r} (expected one of {', '.join(JOINT_TYPES)})"
        )
    ends = {}
    for tag in ("parent", "child"):
        found = elem.findall(tag)
        if len(found) != 1:
            raise values.fail(f"{where}: needs exactly one <{tag}>, has {len(found)}")
        link = found[0].get("link")
        if link is None:
            raise values.fail(f"{where} <{tag}> without a link attribute")
        if link not in links:
            raise values.fail(f"{where}: {tag} link {link!r} does not exist")
        ends[tag] = link
    if ends["parent"] == ends["child"]:
        raise values.fail(f"{where}: parent and child are the same link {ends['child']!r}")
    xyz, rpy = values.origin(elem, where)
    axis_elems = elem.findall("axis")
    if len(axis_elems) > 1:
        raise values.fail(f"{where}: more than one <axis>")
    axis_elem = axis_elems[0] if axis_elems else None
    axis = values.vector3(axis_elem, "xyz", f"{where} <axis>", (1.0, 0.0, 0.0))
    norm = float(np.linalg.norm(axis))
    if jtype in ("fixed", "floating"):  # the axis is meaningless for these
        axis = axis / norm if norm > 1e-9 else np.array([1.0, 0.0, 0.0])
    elif not norm > 1e-9:
        raise values.fail(f"{where} <axis>: xyz {axis_elem.get('xyz')!r} is (nearly) zero")
    else:
        axis = axis / norm
        if axis_elem is not None and abs(norm - 1.0) > 1e-12:
            axis_elem.set("xyz", " ".join(repr(float(a)) for a in axis))
    lower = upper = velocity = effort = None
    limits = elem.findall("limit")
    if len(limits) > 1:
        raise values.fail(f"{where}: more than one <limit>")
    if jtype in ("revolute", "prismatic") and not limits:
        raise values.fail(f"{where}: a {jtype} joint needs a <limit>")
    if limits:
        le, w = limits[0], f"{where} <limit>"
        if le.get("velocity") is None:
            raise values.fail(f"{w}: missing velocity limit")
        velocity = values.attr_number(le, "velocity", w)
        moving = jtype in ("revolute", "prismatic", "continuous")
        if velocity < 0.0 or (moving and velocity == 0.0):
            adj = "positive" if moving else "non-negative"
            raise values.fail(f"{w}: velocity {velocity!r} must be {adj}")
        if le.get("effort") is None:
            raise values.fail(f"{w}: missing effort limit")
        effort = values.attr_number(le, "effort", w)
        if effort < 0.0:
            raise values.fail(f"{w}: effort {effort!r} must be non-negative")
        for attr in ("lower", "upper"):  # urdfdom parses them for every type
            if le.get(attr) is not None:
                values.attr_number(le, attr, w)
        if jtype in ("revolute", "prismatic"):
            for attr in ("lower", "upper"):
                if le.get(attr) is None:
                    raise values.fail(f"{w}: missing {attr} limit of a {jtype} joint")
            lower = values.attr_number(le, "lower", w)
            upper = values.attr_number(le, "upper", w)
            if lower > upper:
                raise values.fail(f"{w}: lower {lower!r} > upper {upper!r}")
    for dyn in elem.findall("dynamics"):
        for attr in ("damping", "friction"):
            if (
                dyn.get(attr) is not None
                and values.attr_number(dyn, attr, f"{where} <dynamics>") < 0.0
            ):
                raise values.fail(f"{where} <dynamics> attribute {attr!r} must be >= 0")
    for sc in elem.findall("safety_controller"):
        if sc.get("k_velocity") is None:
            raise values.fail(f"{where} <safety_controller>: missing k_velocity")
        for attr in ("k_velocity", "k_position", "soft_lower_limit", "soft_upper_limit"):
            if sc.get(attr) is not None:
                values.attr_number(sc, attr, f"{where} <safety_controller>")
    for cal in elem.findall("calibration"):
        for attr in ("rising", "falling", "reference_position"):
            if cal.get(attr) is not None:
                values.attr_number(cal, attr, f"{where} <calibration>")
    mimic = None
    mimics = elem.findall("mimic")
    if len(mimics) > 1:
        raise values.fail(f"{where}: more than one <mimic>")
    if mimics and jtype != "fixed":  # a fixed joint's mimic is meaningless: ignored
        me, w = mimics[0], f"{where} <mimic>"
        target = me.get("joint")
        if not target:
            raise values.fail(f"{w} without a joint attribute")
        mimic = MimicInfo(
            target,
            values.attr_number(me, "multiplier", w, default=1.0),
            values.attr_number(me, "offset", w, default=0.0),
        )
    return JointInfo(
        name=name,
        type=jtype,
        parent=ends["parent"],
        child=ends["child"],
        origin_xyz=frozen(xyz),
        origin_rpy=frozen(rpy),
        axis=frozen(axis),
        lower=lower,
        upper=upper,
        velocity=velocity,
        effort=effort,
        mimic=mimic,
    )


def check_tree(values: ValueReader, links: dict, joints: dict[str, JointInfo]) -> str:
    """Each link has at most one parent, one root, everything reachable (no loop).

    Returns:
        The root link.

    """
    parent_joint: dict[str, str] = {}
    children: dict[str, list[str]] = {}
    for j in joints.values():
        if j.child in parent_joint:
            raise values.fail(
                f"kinematic loop: link {j.child!r} is the child of both joint "
                f"{parent_joint[j.child]!r} and joint {j.name!r}"
            )
        parent_joint[j.child] = j.name
        children.setdefault(j.parent, []).append(j.child)
    roots = [name for name in links if name not in parent_joint]
    if len(roots) != 1:
        if not roots:
            raise values.fail("kinematic loop: every link has a parent joint (no root link)")
        raise values.fail(f"{len(roots)} root links {roots}; a URDF needs exactly one")
    seen = {roots[0]}
    stack = [(roots[0], 0)]
    while stack:
        link, depth = stack.pop()
        if depth > MAX_TREE_DEPTH:
            raise values.fail(f"kinematic chain deeper than {MAX_TREE_DEPTH} joints (at link "
                              f"{link!r}; mobman.robots.urdf_check.MAX_TREE_DEPTH)")
        for c in children.get(link, ()):
            seen.add(c)
            stack.append((c, depth + 1))
    unreachable = [name for name in links if name not in seen]
    if unreachable:
        raise values.fail(
            f"kinematic loop: links {unreachable} form a cycle not connected "
            f"to the root link {roots[0]!r}"
        )
    return roots[0]


def check_mimics(values: ValueReader, joints: dict[str, JointInfo]) -> None:
    """Each mimic names another, unmimicked joint of the same kind (rotational or prismatic)."""
    for j in joints.values():
        if j.mimic is None:
            continue
        w = f"joint {j.name!r} <mimic>"
        target = joints.get(j.mimic.joint)
        if target is None:
            raise values.fail(f"{w}: mimicked joint {j.mimic.joint!r} does not exist")
        if target.name == j.name:
            raise values.fail(f"{w}: a joint cannot mimic itself")
        if target.mimic is not None:
            raise values.fail(
                f"{w}: chained mimic ({j.mimic.joint!r} mimics "
                f"{target.mimic.joint!r}) is unsupported"
            )
        same_kind = (j.type in _ROTATIONAL and target.type in _ROTATIONAL) or (
            j.type == target.type == "prismatic"
        )
        if not same_kind:
            raise values.fail(
                f"{w}: unsupported mimic of a {target.type} joint by a {j.type} joint"
            )
