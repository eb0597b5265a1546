"""Inertials of an untrusted URDF: parsing, physical consistency, and the built model's check.

:func:`mobman.robots.urdf_inertia.read_inertial` parses a link's ``<inertial>`` and refuses a
negative mass or a non-physical rotational inertia (not positive semi-definite, or principal
moments violating the triangle inequality). After Pinocchio built the model,
:func:`mobman.robots.urdf_inertia.check_model_inertias` verifies that every body's mass and
inertia match what was parsed (urdfdom silently drops a non-finite inertial).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING
from xml.etree import ElementTree as ET

import numpy as np

from mobman.errors import URDFError
from mobman.robots.urdf_values import ValueReader, frozen

if TYPE_CHECKING:  # pragma: no cover
    import pinocchio

    from mobman.robots.urdf_check import UrdfInfo
    from mobman.robots.urdf_joints import JointInfo

__all__ = [
    "INERTIA_ATOL",
    "INERTIA_KEYS",
    "INERTIA_RTOL",
    "InertialInfo",
    "check_inertia",
    "check_model_inertias",
    "read_inertial",
]

INERTIA_RTOL = 1e-6
"""Relative tolerance (of the trace) of the positivity and triangle-inequality checks."""

INERTIA_ATOL = 1e-7
"""Absolute tolerance [kg m^2] of the same checks: tiny placeholder links of real robots
(e.g. TIAGo's 1 mg antennas) carry inertias that are wrong at the 1e-8 kg m^2 level."""

INERTIA_KEYS = (
    ("ixx", 0, 0),
    ("iyy", 1, 1),
    ("izz", 2, 2),
    ("ixy", 0, 1),
    ("ixz", 0, 2),
    ("iyz", 1, 2),
)
"""The ``<inertia>`` attributes, each with its (row, column) in the inertia matrix."""


@dataclass(frozen=True)
class InertialInfo:
    """A link's ``<inertial>``, as written in the URDF.

    Attributes:
        mass: mass [kg].
        com_xyz: centre of mass in the link frame [m], shape (3,).
        com_rpy: orientation (roll, pitch, yaw) [rad] of the inertial frame in the link frame.
        inertia: rotational inertia about the centre of mass, in the inertial frame
            [kg m^2], shape (3, 3), symmetric.

    """

    mass: float
    com_xyz: np.ndarray
    com_rpy: np.ndarray
    inertia: np.ndarray


def read_inertial(values: ValueReader, elem: ET.Element, where: str) -> InertialInfo:
    """Parse and check an ``<inertial>`` (``where`` names its link in errors)."""
    where = f"{where} <inertial>"
    xyz, rpy = values.origin(elem, where)
    mass_elems = elem.findall("mass")
    if len(mass_elems) != 1:
        raise values.fail(f"{where}: needs exactly one <mass>, has {len(mass_elems)}")
    mass = values.number(mass_elems[0].get("value"), f"{where} <mass> attribute 'value'")
    if mass < 0.0:
        raise values.fail(f"{where}: negative mass {mass!r} kg")
    inertia_elems = elem.findall("inertia")
    if len(inertia_elems) != 1:
        raise values.fail(f"{where}: needs exactly one <inertia>, has {len(inertia_elems)}")
    ie = inertia_elems[0]
    w = f"{where} <inertia>"
    v = {
        k: values.number(ie.get(k), f"{w} attribute {k!r}")
        for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
    }
    inertia = np.array(
        [
            [v["ixx"], v["ixy"], v["ixz"]],
            [v["ixy"], v["iyy"], v["iyz"]],
            [v["ixz"], v["iyz"], v["izz"]],
        ]
    )
    check_inertia(values, mass, inertia, w)
    return InertialInfo(mass, frozen(xyz), frozen(rpy), frozen(inertia))


def check_inertia(values: ValueReader, mass: float, inertia: np.ndarray, where: str) -> None:
    """Physical consistency: PSD and principal moments obey the triangle inequality."""
    shown = "(" + ", ".join(f"{k}={float(inertia[i, j])!r}" for k, i, j in INERTIA_KEYS) + ")"
    if mass == 0.0:
        if np.any(inertia != 0.0):
            raise values.fail(f"{where}: mass is 0 but the inertia is nonzero {shown}")
        return
    trace = float(np.trace(inertia))
    if not math.isfinite(trace):  # finite inputs but overflowing sums
        raise values.fail(f"{where}: inertia too large {shown}")
    tol = INERTIA_RTOL * abs(trace) + INERTIA_ATOL
    eig = np.linalg.eigvalsh(inertia)
    if eig[0] < -tol:
        raise values.fail(
            f"{where}: inertia is not positive semi-definite, eigenvalues "
            f"{tuple(float(e) for e in eig)} {shown}"
        )
    if eig[0] + eig[1] < eig[2] - tol:
        raise values.fail(
            f"{where}: inertia violates the triangle inequality: principal moments "
            f"{float(eig[0])!r} + {float(eig[1])!r} < {float(eig[2])!r} {shown}"
        )
    d = np.diag(inertia)
    for a, b, c, lab in (
        (0, 1, 2, "ixx + iyy < izz"),
        (1, 2, 0, "iyy + izz < ixx"),
        (0, 2, 1, "ixx + izz < iyy"),
    ):
        if d[a] + d[b] < d[c] - tol:  # implied by the above up to rounding
            raise values.fail(f"{where}: inertia violates the triangle inequality {lab} {shown}")


def _rpy_to_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF convention: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(rpy[0]), math.sin(rpy[0])
    cp, sp = math.cos(rpy[1]), math.sin(rpy[1])
    cy, sy = math.cos(rpy[2]), math.sin(rpy[2])
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _link_placements(info: UrdfInfo) -> dict[str, tuple[str, np.ndarray, np.ndarray]]:
    """Map link -> (top link of its fixed-joint group, R, p) of the link in the top frame."""
    children: dict[str, list[JointInfo]] = {}
    for j in info.joints.values():
        children.setdefault(j.parent, []).append(j)
    out = {info.root_link: (info.root_link, np.eye(3), np.zeros(3))}
    stack = [info.root_link]
    while stack:
        parent = stack.pop()
        top, R, p = out[parent]
        for j in children.get(parent, ()):
            if j.type == "fixed":
                out[j.child] = (top, R @ _rpy_to_matrix(j.origin_rpy), p + R @ j.origin_xyz)
            else:
                out[j.child] = (j.child, np.eye(3), np.zeros(3))
            stack.append(j.child)
    return out


def check_model_inertias(info: UrdfInfo, model: pinocchio.Model) -> None:
    """Check that Pinocchio's bodies carry exactly the parsed masses and inertias.

    Pinocchio merges fixed joints: a body's inertia is the sum, over its link and every
    link attached to it by fixed joints, of the link inertias moved into the body frame
    (``M_i = sum_l X_l . I_l`` with ``X_l`` from the parsed fixed-joint origins). This
    compares that sum to ``model.inertias[joint]`` (mass, centre of mass, rotational
    inertia) and the total mass over the joints hosting the URDF's links. Joints that host
    none of the links (e.g. added by a loader) are not checked.

    Args:
        info: the description the model was built from (``info.xml``).
        model: the Pinocchio model built from it, with or without a root joint.

    Raises:
        URDFError: a link is missing from the model, or a body's inertia differs
            (e.g. urdfdom dropped an inertial).

    """
    import pinocchio as pin

    placements = _link_placements(info)
    expected: dict[int, pin.Inertia] = {}
    host_links: dict[int, list[str]] = {}
    for link, inertial in info.links.items():
        if not model.existFrame(link, pin.FrameType.BODY):
            raise URDFError(info.source, f"link {link!r} has no body frame in the model")
        frame = model.frames[model.getFrameId(link, pin.FrameType.BODY)]
        top, R, p = placements[link]
        if link != top:
            top_frame = model.frames[model.getFrameId(top, pin.FrameType.BODY)]
            if top_frame.parentJoint != frame.parentJoint:
                raise URDFError(
                    info.source,
                    f"link {link!r} is not merged into the body of link {top!r} in the model",
                )
        jid = frame.parentJoint
        host_links.setdefault(jid, []).append(link)
        total = expected.setdefault(jid, pin.Inertia.Zero())
        if inertial is None:
            continue
        Rc = _rpy_to_matrix(inertial.com_rpy)
        inertia_link = pin.Inertia(
            inertial.mass, np.asarray(inertial.com_xyz, float), Rc @ inertial.inertia @ Rc.T
        )
        expected[jid] = total + pin.SE3(R, p).act(inertia_link)
    parsed_total = 0.0
    model_total = 0.0
    for jid, exp in expected.items():
        got = model.inertias[jid]
        names = host_links[jid]
        scale = max(1.0, abs(exp.mass))
        ok = (
            abs(got.mass - exp.mass) <= 1e-9 * scale
            and np.allclose(
                got.mass * got.lever, exp.mass * exp.lever, rtol=1e-7, atol=1e-9 * scale
            )
            and np.allclose(
                got.inertia,
                exp.inertia,
                rtol=1e-7,
                atol=1e-9 * max(1.0, float(np.abs(exp.inertia).max())),
            )
        )
        if not ok:
            raise URDFError(
                info.source,
                f"model body of joint {model.names[jid]!r} (links {names}) has mass "
                f"{got.mass!r} kg, com {got.lever.tolist()}, inertia {got.inertia.tolist()}; "
                f"parsed: mass {exp.mass!r} kg, com {exp.lever.tolist()}, "
                f"inertia {exp.inertia.tolist()} (an inertial was dropped or altered)",
            )
        parsed_total += exp.mass
        model_total += got.mass
    if abs(parsed_total - model_total) > 1e-9 * max(1.0, parsed_total):
        raise URDFError(
            info.source,
            f"model total mass {model_total!r} kg differs from the "
            f"parsed total {parsed_total!r} kg",
        )
