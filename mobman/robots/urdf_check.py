"""Validation of untrusted URDF robot descriptions, before Pinocchio sees them.

A URDF is untrusted input. :func:`read_urdf` parses it with ``defusedxml`` (any
``<!DOCTYPE>`` is refused, so no entity is ever expanded and no external entity is ever
read), checks the kinematic tree, every number, every inertial and every mesh path, and
returns a :class:`UrdfInfo` whose ``xml`` is a re-serialised, sanitised text that is safe
to hand to ``pinocchio.buildModelFromXML`` / ``buildGeomFromUrdfString``: mesh and texture
filenames are rewritten to absolute resolved paths (no ``package_dirs`` needed), joint
axes are normalised, comments, processing instructions and the DOCTYPE are gone.

After Pinocchio built the model, :func:`check_model_inertias` verifies that every body's
mass and inertia match what was parsed (urdfdom silently drops a non-finite inertial).

Every problem raises :class:`mobman.errors.URDFError` naming the source and the problem.

COLLADA textures: a ``.dae`` mesh whose ``<init_from>`` (image reference) is absolute, a
URL or resolves outside the allowed roots is *rejected* (not stripped): pinocchio's meshcat
viewer would otherwise embed any local file it names.
"""

from __future__ import annotations

import io
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING
from xml.etree import ElementTree as ET

import defusedxml
import numpy as np
from defusedxml.ElementTree import fromstring as _defused_fromstring
from defusedxml.ElementTree import iterparse as _defused_iterparse

from mobman.errors import URDFError
from mobman.files import UnsafeFileError, read_regular

if TYPE_CHECKING:  # pragma: no cover
    import pinocchio

__all__ = [
    "ALLOWED_MESH_EXTENSIONS",
    "MAX_DAE_BYTES",
    "MAX_URDF_BYTES",
    "MAX_JOINTS",
    "MAX_LINKS",
    "MAX_TREE_DEPTH",
    "MAX_XML_DEPTH",
    "InertialInfo",
    "JointInfo",
    "MimicInfo",
    "UrdfInfo",
    "check_model_inertias",
    "example_robot_data_package_dir",
    "read_urdf",
]

MAX_URDF_BYTES = 20 * 1024 * 1024
"""Largest accepted URDF text [bytes (file) or characters (string)]."""

MAX_DAE_BYTES = 64 * 1024 * 1024
"""Largest accepted COLLADA mesh file [bytes]."""

MAX_XML_DEPTH = 64
#: the largest robot accepted: links, joints, and the depth of the kinematic tree (the longest
#: chain from the root). Pinocchio's URDF parser recurses along the tree and overflowed the
#: stack on a 4000-joint chain (a 2000-joint chain still loaded); the largest real robots have a
#: few hundred links. Checked before any C++ parser sees the file.
MAX_LINKS = 1000
MAX_JOINTS = 1000
MAX_TREE_DEPTH = 500
"""Deepest accepted element nesting of a URDF (real ones are < 10 deep)."""

ALLOWED_MESH_EXTENSIONS = (".stl", ".dae", ".obj")
"""Mesh formats the meshcat viewer supports (compared case-insensitively)."""

ALLOWED_TEXTURE_EXTENSIONS = (".png", ".jpg", ".jpeg")
"""Image formats accepted for a URDF ``<material><texture filename=...>``."""

JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed", "floating", "planar")

INERTIA_RTOL = 1e-6
"""Relative tolerance (of the trace) of the positivity and triangle-inequality checks."""

INERTIA_ATOL = 1e-7
"""Absolute tolerance [kg m^2] of the same checks: tiny placeholder links of real robots
(e.g. TIAGo's 1 mg antennas) carry inertias that are wrong at the 1e-8 kg m^2 level."""

_FLOAT_RE = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?")
_SCHEME_RE = re.compile(r"[A-Za-z][A-Za-z0-9+.\-]*:")
_INERTIA_KEYS = (
    ("ixx", 0, 0),
    ("iyy", 1, 1),
    ("izz", 2, 2),
    ("ixy", 0, 1),
    ("ixz", 0, 2),
    ("iyz", 1, 2),
)
_ROTATIONAL = ("revolute", "continuous")
_GEOMETRY_TAGS = ("box", "cylinder", "sphere", "mesh")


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


@dataclass(frozen=True)
class UrdfInfo:
    """A validated URDF.

    Attributes:
        source: the file path, or ``"<string>"``.
        robot_name: the ``name`` of ``<robot>``.
        xml: sanitised XML text, safe for ``pinocchio.buildModelFromXML`` (mesh filenames
            are absolute resolved paths, no DOCTYPE, normalised axes).
        root_link: the only link that is no joint's child.
        links: link name -> its inertial, or ``None`` when it has none (document order).
        joints: joint name -> joint (document order).
        meshes: every resolved mesh file (unique, document order).

    """

    source: str
    robot_name: str
    xml: str
    root_link: str
    links: dict[str, InertialInfo | None]
    joints: dict[str, JointInfo]
    meshes: list[Path]


def example_robot_data_package_dir() -> Path:
    """Return the package dir that resolves example-robot-data's ``package://`` URIs.

    Its URDFs name meshes ``package://example-robot-data/robots/...``, so the package dir
    is the ``share`` directory holding ``example-robot-data/robots``.

    Raises:
        URDFError: example-robot-data is not installed or its robots dir is not found.

    """
    try:
        from example_robot_data.robots_loader import getModelPath
    except ImportError as exc:  # pragma: no cover - it is a dependency
        raise URDFError("example-robot-data", f"cannot import: {exc}") from exc
    try:
        robots = Path(getModelPath("ur_description/urdf/ur5_robot.urdf"))
    except OSError as exc:  # pragma: no cover
        raise URDFError("example-robot-data", f"robots directory not found: {exc}") from exc
    robots = robots.resolve()
    if robots.name != "robots" or robots.parent.name != "example-robot-data":
        raise URDFError("example-robot-data", f"unexpected robots directory layout: {robots}")
    return robots.parent.parent


# ----------------------------------------------------------------------------- reading


def read_urdf(
    source: str | os.PathLike,
    package_dirs: Sequence[str | os.PathLike] = (),
    check_meshes: bool = True,
) -> UrdfInfo:
    """Parse and validate an untrusted URDF.

    Args:
        source: a path to a ``.urdf`` file, or the XML text itself (a ``str`` that starts
            with ``<`` after stripping whitespace).
        package_dirs: directories ``package://pkg/rel`` resolves in (``<dir>/pkg/rel``,
            first existing wins); they are also allowed roots for relative and absolute
            mesh paths.
        check_meshes: require every mesh file to exist (COLLADA textures are checked
            whenever the ``.dae`` exists, regardless).

    Returns:
        The parsed description, with a sanitised ``xml``.

    Raises:
        URDFError: naming the source and the problem.

    """
    if isinstance(source, str) and source.lstrip().startswith("<"):
        name, base_dir = "<string>", None
        if len(source) > MAX_URDF_BYTES:
            raise URDFError(name, f"text too large: {len(source)} characters > {MAX_URDF_BYTES}")
        data: str | bytes = source
    elif isinstance(source, (str, os.PathLike)):
        name = os.fspath(source)
        data = _read_bounded(name, MAX_URDF_BYTES)
        base_dir = Path(os.path.realpath(os.path.dirname(os.path.abspath(name))))
    else:
        raise TypeError(f"source must be a path or XML text, not {type(source).__name__}")
    return _UrdfReader(name, base_dir, package_dirs, check_meshes).read(data)


def _read_bounded(path: str, limit: int, source: str | None = None, shown: str = "") -> bytes:
    """Read a regular file of at most ``limit`` bytes (never a FIFO, device or dir).

    Errors are ``URDFError(source or path, "<shown>: problem")``: a mesh read for a URDF names
    the URDF as the source and the mesh in ``shown``.
    """
    try:
        return read_regular(path, limit)
    except UnsafeFileError as exc:
        raise URDFError(source or path, (f"{shown}: " if shown else "") + str(exc)) from None


def _parse_xml(source: str, data: str | bytes) -> ET.Element:
    """Parse with defusedxml: any DTD, entity declaration or external reference raises."""
    try:
        return _defused_fromstring(
            data, forbid_dtd=True, forbid_entities=True, forbid_external=True
        )
    except defusedxml.DTDForbidden as exc:
        raise URDFError(
            source, f"<!DOCTYPE {exc.name}> is not allowed (no DTDs or entities in a URDF)"
        ) from exc
    except defusedxml.DefusedXmlException as exc:
        raise URDFError(source, f"forbidden XML construct: {exc}") from exc
    except ET.ParseError as exc:
        raise URDFError(source, f"malformed XML: {exc}") from exc
    except (ValueError, UnicodeError) as exc:
        raise URDFError(source, f"malformed XML: {exc}") from exc


def _check_depth(source: str, root: ET.Element) -> None:
    """Refuse absurd nesting (iteratively; serialising it would overflow the stack)."""
    stack = [(root, 1)]
    while stack:
        elem, depth = stack.pop()
        if depth > MAX_XML_DEPTH:
            raise URDFError(source, f"XML nested deeper than {MAX_XML_DEPTH} elements")
        stack.extend((child, depth + 1) for child in elem)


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


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def _is_under(path: Path, root: Path) -> bool:
    return path == root or root in path.parents


class _UrdfReader:
    """One validation pass; holds the source name used in every error."""

    def __init__(
        self,
        source: str,
        base_dir: Path | None,
        package_dirs: Sequence[str | os.PathLike],
        check_meshes: bool,
    ) -> None:
        self.source = source
        self.base_dir = base_dir
        self.package_dirs = [Path(os.path.realpath(os.fspath(d))) for d in package_dirs]
        self.roots = ([base_dir] if base_dir is not None else []) + self.package_dirs
        self.check_meshes = check_meshes
        self.meshes: dict[Path, None] = {}

    def fail(self, problem: str) -> URDFError:
        return URDFError(self.source, problem)

    # -- numbers -------------------------------------------------------------------

    def number(self, text: str | None, where: str) -> float:
        """Parse a finite decimal float (no nan, inf, hex or underscores)."""
        if text is None:
            raise self.fail(f"{where}: missing")
        s = text.strip()
        if not _FLOAT_RE.fullmatch(s):
            raise self.fail(f"{where}: {text!r} is not a finite decimal number")
        value = float(s)
        if not math.isfinite(value):
            raise self.fail(f"{where}: {text!r} overflows to a non-finite value")
        return value

    def attr_number(self, elem: ET.Element, attr: str, where: str, default=None):
        text = elem.get(attr)
        if text is None and default is not None:
            return default
        return self.number(text, f"{where} attribute {attr!r}")

    def vector3(self, elem: ET.Element | None, attr: str, where: str, default) -> np.ndarray:
        if elem is None or elem.get(attr) is None:
            return np.array(default, dtype=float)
        text = elem.get(attr)
        parts = text.split()
        if len(parts) != 3:
            raise self.fail(f"{where} attribute {attr!r}: {text!r} must be 3 numbers")
        return np.array([self.number(p, f"{where} attribute {attr!r} ({text!r})") for p in parts])

    def origin(self, parent: ET.Element, where: str) -> tuple[np.ndarray, np.ndarray]:
        elems = parent.findall("origin")
        if len(elems) > 1:
            raise self.fail(f"{where}: more than one <origin>")
        o = elems[0] if elems else None
        return (
            self.vector3(o, "xyz", f"{where} <origin>", (0.0, 0.0, 0.0)),
            self.vector3(o, "rpy", f"{where} <origin>", (0.0, 0.0, 0.0)),
        )

    def name_of(self, elem: ET.Element, where: str) -> str:
        name = elem.get("name")
        if name is None or not name.strip():
            raise self.fail(f"{where} without a name")
        return name

    # -- top level -----------------------------------------------------------------

    def read(self, data: str | bytes) -> UrdfInfo:
        root = _parse_xml(self.source, data)
        _check_depth(self.source, root)
        if root.tag != "robot":
            raise self.fail(f"root element must be <robot>, not <{root.tag}>")
        robot_name = root.get("name")
        if robot_name is None or not robot_name.strip():
            raise self.fail("<robot> has no name attribute")
        link_elems, joint_elems = root.findall("link"), root.findall("joint")
        if len(link_elems) > MAX_LINKS:
            raise self.fail(f"{len(link_elems)} links: more than the {MAX_LINKS} mobman accepts "
                            "(mobman.robots.urdf_check.MAX_LINKS)")
        if len(joint_elems) > MAX_JOINTS:
            raise self.fail(f"{len(joint_elems)} joints: more than the {MAX_JOINTS} mobman "
                            "accepts (mobman.robots.urdf_check.MAX_JOINTS)")
        links: dict[str, InertialInfo | None] = {}
        for elem in link_elems:
            name = self.name_of(elem, "<link>")
            if name in links:
                raise self.fail(f"duplicate link name {name!r}")
            links[name] = self.link(elem, name)
        if not links:
            raise self.fail("no <link>")
        joints: dict[str, JointInfo] = {}
        for elem in joint_elems:
            name = self.name_of(elem, "<joint>")
            if name in joints:
                raise self.fail(f"duplicate joint name {name!r}")
            joints[name] = self.joint(elem, name, links)
        root_link = self.check_tree(links, joints)
        self.check_mimics(joints)
        for elem in root.findall("material"):
            self.material(elem, "robot-level <material>")
        xml = ET.tostring(root, encoding="unicode")
        return UrdfInfo(
            source=self.source,
            robot_name=robot_name,
            xml=xml,
            root_link=root_link,
            links=links,
            joints=joints,
            meshes=list(self.meshes),
        )

    # -- links ---------------------------------------------------------------------

    def link(self, elem: ET.Element, name: str) -> InertialInfo | None:
        where = f"link {name!r}"
        for kind in ("visual", "collision"):
            for i, ve in enumerate(elem.findall(kind)):
                self.visual(ve, f"{where} <{kind}> #{i}")
        inertials = elem.findall("inertial")
        if len(inertials) > 1:
            raise self.fail(f"{where}: more than one <inertial>")
        return self.inertial(inertials[0], where) if inertials else None

    def inertial(self, elem: ET.Element, where: str) -> InertialInfo:
        where = f"{where} <inertial>"
        xyz, rpy = self.origin(elem, where)
        mass_elems = elem.findall("mass")
        if len(mass_elems) != 1:
            raise self.fail(f"{where}: needs exactly one <mass>, has {len(mass_elems)}")
        mass = self.number(mass_elems[0].get("value"), f"{where} <mass> attribute 'value'")
        if mass < 0.0:
            raise self.fail(f"{where}: negative mass {mass!r} kg")
        inertia_elems = elem.findall("inertia")
        if len(inertia_elems) != 1:
            raise self.fail(f"{where}: needs exactly one <inertia>, has {len(inertia_elems)}")
        ie = inertia_elems[0]
        w = f"{where} <inertia>"
        v = {
            k: self.number(ie.get(k), f"{w} attribute {k!r}")
            for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
        }
        inertia = np.array(
            [
                [v["ixx"], v["ixy"], v["ixz"]],
                [v["ixy"], v["iyy"], v["iyz"]],
                [v["ixz"], v["iyz"], v["izz"]],
            ]
        )
        self.check_inertia(mass, inertia, w)
        return InertialInfo(mass, _frozen(xyz), _frozen(rpy), _frozen(inertia))

    def check_inertia(self, mass: float, inertia: np.ndarray, where: str) -> None:
        """Physical consistency: PSD and principal moments obey the triangle inequality."""
        shown = "(" + ", ".join(f"{k}={float(inertia[i, j])!r}" for k, i, j in _INERTIA_KEYS) + ")"
        if mass == 0.0:
            if np.any(inertia != 0.0):
                raise self.fail(f"{where}: mass is 0 but the inertia is nonzero {shown}")
            return
        trace = float(np.trace(inertia))
        if not math.isfinite(trace):  # finite inputs but overflowing sums
            raise self.fail(f"{where}: inertia too large {shown}")
        tol = INERTIA_RTOL * abs(trace) + INERTIA_ATOL
        eig = np.linalg.eigvalsh(inertia)
        if eig[0] < -tol:
            raise self.fail(
                f"{where}: inertia is not positive semi-definite, eigenvalues "
                f"{tuple(float(e) for e in eig)} {shown}"
            )
        if eig[0] + eig[1] < eig[2] - tol:
            raise self.fail(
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
                raise self.fail(f"{where}: inertia violates the triangle inequality {lab} {shown}")

    def visual(self, elem: ET.Element, where: str) -> None:
        self.origin(elem, where)
        geoms = elem.findall("geometry")
        if len(geoms) != 1:
            raise self.fail(f"{where}: needs exactly one <geometry>, has {len(geoms)}")
        shapes = list(geoms[0])
        if not shapes:
            raise self.fail(f"{where} <geometry> is empty")
        shape = shapes[0]
        if shape.tag not in _GEOMETRY_TAGS:
            raise self.fail(f"{where} <geometry>: unknown shape <{shape.tag}>")
        w = f"{where} <{shape.tag}>"
        if shape.tag == "box":
            size = self.vector3(shape, "size", w, (math.nan,) * 3)
            if not np.all(size > 0.0):
                raise self.fail(f"{w} attribute 'size' must be 3 positive numbers")
        elif shape.tag == "sphere":
            if self.attr_number(shape, "radius", w) <= 0.0:
                raise self.fail(f"{w} attribute 'radius' must be positive")
        elif shape.tag == "cylinder":
            for attr in ("radius", "length"):
                if self.attr_number(shape, attr, w) <= 0.0:
                    raise self.fail(f"{w} attribute {attr!r} must be positive")
        else:
            scale = self.vector3(shape, "scale", w, (1.0, 1.0, 1.0))
            if np.any(scale == 0.0):
                raise self.fail(f"{w} attribute 'scale' must be nonzero")
            self.mesh(shape, w)
        for mat in elem.findall("material"):
            self.material(mat, f"{where} <material>")

    def material(self, elem: ET.Element, where: str) -> None:
        if elem.get("name") is None:
            raise self.fail(f"{where} without a name")
        for color in elem.findall("color"):
            rgba = (color.get("rgba") or "").split()
            if len(rgba) != 4:
                raise self.fail(f"{where} <color> attribute 'rgba' must be 4 numbers")
            for value in rgba:
                self.number(value, f"{where} <color> attribute 'rgba'")
        for tex in elem.findall("texture"):
            filename = tex.get("filename")
            if filename is None:
                continue
            path = self.resolve(filename, f"{where} <texture> filename", ALLOWED_TEXTURE_EXTENSIONS)
            tex.set("filename", str(path))

    # -- files ---------------------------------------------------------------------

    def mesh(self, elem: ET.Element, where: str) -> None:
        filename = elem.get("filename")
        if filename is None:
            raise self.fail(f"{where} without a filename")
        path = self.resolve(filename, f"{where} filename", ALLOWED_MESH_EXTENSIONS)
        exists = path.is_file()
        if self.check_meshes and not exists:
            raise self.fail(f"{where} filename {filename!r}: mesh file not found: {path}")
        if exists and path.suffix.lower() == ".dae":
            self.check_collada(path, f"{where} {filename!r}")
        elem.set("filename", str(path))
        self.meshes[path] = None

    def resolve(self, filename: str, where: str, extensions: tuple[str, ...]) -> Path:
        """Resolve a mesh/texture filename inside the allowed roots, or raise."""
        shown = f"{where} {filename!r}"
        if not filename.strip():
            raise self.fail(f"{where} is empty")
        if "\x00" in filename:
            raise self.fail(f"{shown}: contains a NUL character")
        if filename.startswith("package://"):
            path = self.resolve_package(filename, shown)
        elif _SCHEME_RE.match(filename):
            scheme = filename.split(":", 1)[0]
            raise self.fail(f"{shown}: URL scheme {scheme!r} is not allowed (only package://)")
        elif os.path.isabs(filename):
            path = Path(os.path.realpath(filename))
            if not any(_is_under(path, r) for r in self.roots):
                raise self.fail(
                    f"{shown}: absolute path outside the allowed roots {self.roots_text()}"
                )
        else:
            path = self.resolve_relative(filename, shown)
        for name in (filename, str(path)):
            if not name.lower().endswith(extensions):
                raise self.fail(
                    f"{shown}: unsupported file type {Path(name).suffix!r} "
                    f"(allowed: {', '.join(extensions)})"
                )
        return path

    def roots_text(self) -> str:
        return "[" + ", ".join(str(r) for r in self.roots) + "]"

    def resolve_package(self, filename: str, shown: str) -> Path:
        rest = filename[len("package://") :].lstrip("/")  # pinocchio accepts package:///
        pkg, _, rel = rest.partition("/")
        if not pkg or not rel:
            raise self.fail(f"{shown}: expected package://<package>/<path>")
        if not self.package_dirs:
            raise self.fail(f"{shown}: no package_dirs given to resolve package {pkg!r}")
        candidates = []
        for d in self.package_dirs:
            path = Path(os.path.realpath(d / pkg / rel))
            if not _is_under(path, d):
                raise self.fail(f"{shown}: resolves to {path}, outside the package dir {d}")
            if path.exists():
                return path
            candidates.append(path)
        if self.check_meshes:
            raise self.fail(
                f"{shown}: file not found in any package dir "
                f"(tried {', '.join(str(c) for c in candidates)})"
            )
        return candidates[0]

    def resolve_relative(self, filename: str, shown: str) -> Path:
        bases = [self.base_dir] if self.base_dir is not None else self.package_dirs
        if not bases:
            raise self.fail(
                f"{shown}: relative path in an XML string needs package_dirs to resolve against"
            )
        candidates = []
        for base in bases:
            path = Path(os.path.realpath(base / filename))
            if not any(_is_under(path, r) for r in self.roots):
                raise self.fail(
                    f"{shown}: resolves to {path}, outside the allowed roots {self.roots_text()}"
                )
            if path.exists():
                return path
            candidates.append(path)
        return candidates[0]

    def check_collada(self, path: Path, where: str) -> None:
        """Reject a COLLADA file whose texture references leave the allowed roots."""
        key = _collada_key(path)
        refs = _COLLADA_CACHE.get(key) if key is not None else None
        if refs is None:
            refs = _collada_refs(path, where, self.fail)
            if key is not None:
                if len(_COLLADA_CACHE) > 4096:
                    _COLLADA_CACHE.clear()
                _COLLADA_CACHE[key] = refs
        for ref in refs:
            self.check_texture_ref(path, ref, where)

    def check_texture_ref(self, dae: Path, ref: str, where: str) -> None:
        shown = f"{where}: COLLADA <init_from> {ref!r}"
        # Check both the raw text (pinocchio's viewer uses Path(e.text) verbatim) and the
        # stripped one (what a COLLADA loader would use).
        for text in {ref, ref.strip()}:
            if not text:
                continue
            if "\x00" in text:
                raise self.fail(f"{shown}: contains a NUL character")
            if _SCHEME_RE.match(text.lstrip()):
                raise self.fail(f"{shown}: texture URLs are not allowed")
            if os.path.isabs(text) or text.lstrip().startswith(("/", "\\")):
                raise self.fail(f"{shown}: absolute texture paths are not allowed")
            resolved = Path(os.path.realpath(dae.parent / text))
            if not any(_is_under(resolved, r) for r in self.roots):
                raise self.fail(
                    f"{shown}: texture resolves to {resolved}, outside the allowed roots "
                    f"{self.roots_text()}"
                )

    # -- joints and the tree -------------------------------------------------------

    def joint(self, elem: ET.Element, name: str, links: dict) -> JointInfo:
        where = f"joint {name!r}"
        jtype = elem.get("type")
        if jtype not in JOINT_TYPES:
            raise self.fail(
                f"{where}: invalid type {jtype!r} (expected one of {', '.join(JOINT_TYPES)})"
            )
        ends = {}
        for tag in ("parent", "child"):
            found = elem.findall(tag)
            if len(found) != 1:
                raise self.fail(f"{where}: needs exactly one <{tag}>, has {len(found)}")
            link = found[0].get("link")
            if link is None:
                raise self.fail(f"{where} <{tag}> without a link attribute")
            if link not in links:
                raise self.fail(f"{where}: {tag} link {link!r} does not exist")
            ends[tag] = link
        if ends["parent"] == ends["child"]:
            raise self.fail(f"{where}: parent and child are the same link {ends['child']!r}")
        xyz, rpy = self.origin(elem, where)
        axis_elems = elem.findall("axis")
        if len(axis_elems) > 1:
            raise self.fail(f"{where}: more than one <axis>")
        axis_elem = axis_elems[0] if axis_elems else None
        axis = self.vector3(axis_elem, "xyz", f"{where} <axis>", (1.0, 0.0, 0.0))
        norm = float(np.linalg.norm(axis))
        if jtype in ("fixed", "floating"):  # the axis is meaningless for these
            axis = axis / norm if norm > 1e-9 else np.array([1.0, 0.0, 0.0])
        elif not norm > 1e-9:
            raise self.fail(f"{where} <axis>: xyz {axis_elem.get('xyz')!r} is (nearly) zero")
        else:
            axis = axis / norm
            if axis_elem is not None and abs(norm - 1.0) > 1e-12:
                axis_elem.set("xyz", " ".join(repr(float(a)) for a in axis))
        lower = upper = velocity = effort = None
        limits = elem.findall("limit")
        if len(limits) > 1:
            raise self.fail(f"{where}: more than one <limit>")
        if jtype in ("revolute", "prismatic") and not limits:
            raise self.fail(f"{where}: a {jtype} joint needs a <limit>")
        if limits:
            le, w = limits[0], f"{where} <limit>"
            if le.get("velocity") is None:
                raise self.fail(f"{w}: missing velocity limit")
            velocity = self.attr_number(le, "velocity", w)
            moving = jtype in ("revolute", "prismatic", "continuous")
            if velocity < 0.0 or (moving and velocity == 0.0):
                adj = "positive" if moving else "non-negative"
                raise self.fail(f"{w}: velocity {velocity!r} must be {adj}")
            if le.get("effort") is None:
                raise self.fail(f"{w}: missing effort limit")
            effort = self.attr_number(le, "effort", w)
            if effort < 0.0:
                raise self.fail(f"{w}: effort {effort!r} must be non-negative")
            for attr in ("lower", "upper"):  # urdfdom parses them for every type
                if le.get(attr) is not None:
                    self.attr_number(le, attr, w)
            if jtype in ("revolute", "prismatic"):
                for attr in ("lower", "upper"):
                    if le.get(attr) is None:
                        raise self.fail(f"{w}: missing {attr} limit of a {jtype} joint")
                lower = self.attr_number(le, "lower", w)
                upper = self.attr_number(le, "upper", w)
                if lower > upper:
                    raise self.fail(f"{w}: lower {lower!r} > upper {upper!r}")
        for dyn in elem.findall("dynamics"):
            for attr in ("damping", "friction"):
                if (
                    dyn.get(attr) is not None
                    and self.attr_number(dyn, attr, f"{where} <dynamics>") < 0.0
                ):
                    raise self.fail(f"{where} <dynamics> attribute {attr!r} must be >= 0")
        for sc in elem.findall("safety_controller"):
            if sc.get("k_velocity") is None:
                raise self.fail(f"{where} <safety_controller>: missing k_velocity")
            for attr in ("k_velocity", "k_position", "soft_lower_limit", "soft_upper_limit"):
                if sc.get(attr) is not None:
                    self.attr_number(sc, attr, f"{where} <safety_controller>")
        for cal in elem.findall("calibration"):
            for attr in ("rising", "falling", "reference_position"):
                if cal.get(attr) is not None:
                    self.attr_number(cal, attr, f"{where} <calibration>")
        mimic = None
        mimics = elem.findall("mimic")
        if len(mimics) > 1:
            raise self.fail(f"{where}: more than one <mimic>")
        if mimics and jtype != "fixed":  # a fixed joint's mimic is meaningless: ignored
            me, w = mimics[0], f"{where} <mimic>"
            target = me.get("joint")
            if not target:
                raise self.fail(f"{w} without a joint attribute")
            mimic = MimicInfo(
                target,
                self.attr_number(me, "multiplier", w, default=1.0),
                self.attr_number(me, "offset", w, default=0.0),
            )
        return JointInfo(
            name=name,
            type=jtype,
            parent=ends["parent"],
            child=ends["child"],
            origin_xyz=_frozen(xyz),
            origin_rpy=_frozen(rpy),
            axis=_frozen(axis),
            lower=lower,
            upper=upper,
            velocity=velocity,
            effort=effort,
            mimic=mimic,
        )

    def check_tree(self, links: dict, joints: dict[str, JointInfo]) -> str:
        """Each link has at most one parent, one root, everything reachable (no loop)."""
        parent_joint: dict[str, str] = {}
        children: dict[str, list[str]] = {}
        for j in joints.values():
            if j.child in parent_joint:
                raise self.fail(
                    f"kinematic loop: link {j.child!r} is the child of both joint "
                    f"{parent_joint[j.child]!r} and joint {j.name!r}"
                )
            parent_joint[j.child] = j.name
            children.setdefault(j.parent, []).append(j.child)
        roots = [name for name in links if name not in parent_joint]
        if len(roots) != 1:
            if not roots:
                raise self.fail("kinematic loop: every link has a parent joint (no root link)")
            raise self.fail(f"{len(roots)} root links {roots}; a URDF needs exactly one")
        seen = {roots[0]}
        stack = [(roots[0], 0)]
        while stack:
            link, depth = stack.pop()
            if depth > MAX_TREE_DEPTH:
                raise self.fail(f"kinematic chain deeper than {MAX_TREE_DEPTH} joints (at link "
                                f"{link!r}; mobman.robots.urdf_check.MAX_TREE_DEPTH)")
            for c in children.get(link, ()):
                seen.add(c)
                stack.append((c, depth + 1))
        unreachable = [name for name in links if name not in seen]
        if unreachable:
            raise self.fail(
                f"kinematic loop: links {unreachable} form a cycle not connected "
                f"to the root link {roots[0]!r}"
            )
        return roots[0]

    def check_mimics(self, joints: dict[str, JointInfo]) -> None:
        for j in joints.values():
            if j.mimic is None:
                continue
            w = f"joint {j.name!r} <mimic>"
            target = joints.get(j.mimic.joint)
            if target is None:
                raise self.fail(f"{w}: mimicked joint {j.mimic.joint!r} does not exist")
            if target.name == j.name:
                raise self.fail(f"{w}: a joint cannot mimic itself")
            if target.mimic is not None:
                raise self.fail(
                    f"{w}: chained mimic ({j.mimic.joint!r} mimics "
                    f"{target.mimic.joint!r}) is unsupported"
                )
            same_kind = (j.type in _ROTATIONAL and target.type in _ROTATIONAL) or (
                j.type == target.type == "prismatic"
            )
            if not same_kind:
                raise self.fail(
                    f"{w}: unsupported mimic of a {target.type} joint by a {j.type} joint"
                )


# ----------------------------------------------------------------------------- COLLADA

_COLLADA_CACHE: dict[tuple[str, int, int], tuple[str, ...]] = {}


def _collada_key(path: Path) -> tuple[str, int, int] | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return (str(path), st.st_mtime_ns, st.st_size)


def _collada_refs(path: Path, where: str, fail) -> tuple[str, ...]:
    """All ``init_from`` texts of a COLLADA file (parsed with defusedxml, no DTD)."""
    try:
        data = _read_bounded(str(path), MAX_DAE_BYTES)
    except URDFError as exc:
        raise fail(f"{where}: {exc.problem}") from exc
    # Fast path: without a DTD no entity exists, so a tag named *init_from* must appear
    # literally, in any ASCII-compatible encoding.
    ascii_compatible = b"\x00" not in data[:4] and not data.startswith((b"\xff\xfe", b"\xfe\xff"))
    if ascii_compatible and b"<!DOCTYPE" not in data and b"init_from" not in data:
        return ()
    refs = []
    try:
        for _, elem in _defused_iterparse(
            io.BytesIO(data),
            events=("end",),
            forbid_dtd=True,
            forbid_entities=True,
            forbid_external=True,
        ):
            if "init_from" in elem.tag:
                refs.append(elem.text or "")
                refs.extend(sub.text or "" for sub in elem.iter() if sub is not elem)
            elem.clear()
    except defusedxml.DTDForbidden as exc:
        raise fail(f"{where}: COLLADA file has a <!DOCTYPE> (not allowed)") from exc
    except defusedxml.DefusedXmlException as exc:
        raise fail(f"{where}: COLLADA file has a forbidden XML construct: {exc}") from exc
    except (ET.ParseError, ValueError, UnicodeError) as exc:
        raise fail(f"{where}: malformed COLLADA XML: {exc}") from exc
    return tuple(refs)


# ----------------------------------------------------------------------------- inertias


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
