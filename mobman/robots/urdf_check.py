"""Validation of untrusted URDF robot descriptions, before Pinocchio sees them.

A URDF is untrusted input. :func:`mobman.robots.urdf_check.read_urdf` parses it with
``defusedxml`` (any ``<!DOCTYPE>`` is refused, so no entity is ever expanded and no external
entity is ever read), checks the kinematic tree, every number, every inertial and every mesh
path, and returns a :class:`mobman.robots.urdf_check.UrdfInfo` whose ``xml`` is a
re-serialised, sanitised text that is safe to hand to ``pinocchio.buildModelFromXML`` /
``buildGeomFromUrdfString``: mesh and texture filenames are rewritten to absolute resolved
paths (no ``package_dirs`` needed), joint axes are normalised, comments, processing
instructions and the DOCTYPE are gone.

After Pinocchio built the model, :func:`mobman.robots.urdf_inertia.check_model_inertias`
verifies that every body's mass and inertia match what was parsed (urdfdom silently drops a
non-finite inertial).

Every problem raises :class:`mobman.errors.URDFError` naming the source and the problem.

This module walks the document; one concern each lives in :mod:`mobman.robots.urdf_limits`
(sizes, XML parsing, counts), :mod:`mobman.robots.urdf_values` (numbers, vectors, origins),
:mod:`mobman.robots.urdf_inertia` (inertials), :mod:`mobman.robots.urdf_joints` (joints, the
tree, mimics) and :mod:`mobman.robots.urdf_meshes` (mesh and texture files, COLLADA
textures). Their public names are importable from here too.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np

from mobman.errors import URDFError
from mobman.robots.urdf_inertia import (
    INERTIA_ATOL,
    INERTIA_KEYS,
    INERTIA_RTOL,
    InertialInfo,
    check_model_inertias,
    read_inertial,
)
from mobman.robots.urdf_joints import (
    JOINT_TYPES,
    JointInfo,
    MimicInfo,
    check_mimics,
    check_tree,
    read_joint,
)
from mobman.robots.urdf_limits import (
    MAX_DAE_BYTES,
    MAX_JOINTS,
    MAX_LINKS,
    MAX_TREE_DEPTH,
    MAX_URDF_BYTES,
    MAX_XML_DEPTH,
    check_counts,
    check_depth,
    parse_xml,
    read_bounded,
)
from mobman.robots.urdf_meshes import (
    ALLOWED_MESH_EXTENSIONS,
    ALLOWED_TEXTURE_EXTENSIONS,
    MeshResolver,
    example_robot_data_package_dir,
)
from mobman.robots.urdf_values import ValueReader

__all__ = [
    "ALLOWED_MESH_EXTENSIONS",
    "ALLOWED_TEXTURE_EXTENSIONS",
    "INERTIA_ATOL",
    "INERTIA_RTOL",
    "JOINT_TYPES",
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

# The private names of the module before its split, still imported by others.
_read_bounded = read_bounded  # mobman.robots.collision
_INERTIA_KEYS = INERTIA_KEYS  # tests/test_urdf_check.py

_GEOMETRY_TAGS = ("box", "cylinder", "sphere", "mesh")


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
        data = read_bounded(name, MAX_URDF_BYTES)
        base_dir = Path(os.path.realpath(os.path.dirname(os.path.abspath(name))))
    else:
        raise TypeError(f"source must be a path or XML text, not {type(source).__name__}")
    return _UrdfReader(name, base_dir, package_dirs, check_meshes).read(data)


class _UrdfReader:
    """One validation pass over a URDF document."""

    def __init__(
        self,
        source: str,
        base_dir: Path | None,
        package_dirs: Sequence[str | os.PathLike],
        check_meshes: bool,
    ) -> None:
        self.source = source
        self.values = ValueReader(source)
        self.files = MeshResolver(self.values, base_dir, package_dirs, check_meshes)

    def read(self, data: str | bytes) -> UrdfInfo:
        """Check the whole document: limits, links, joints, the tree, robot-level materials."""
        root = parse_xml(self.source, data)
        check_depth(self.source, root)
        if root.tag != "robot":
            raise self.values.fail(f"root element must be <robot>, not <{root.tag}>")
        robot_name = root.get("name")
        if robot_name is None or not robot_name.strip():
            raise self.values.fail("<robot> has no name attribute")
        link_elems, joint_elems = root.findall("link"), root.findall("joint")
        check_counts(self.source, link_elems, joint_elems)
        links: dict[str, InertialInfo | None] = {}
        for elem in link_elems:
            name = self.values.name_of(elem, "<link>")
            if name in links:
                raise self.values.fail(f"duplicate link name {name!r}")
            links[name] = self.link(elem, name)
        if not links:
            raise self.values.fail("no <link>")
        joints: dict[str, JointInfo] = {}
        for elem in joint_elems:
            name = self.values.name_of(elem, "<joint>")
            if name in joints:
                raise self.values.fail(f"duplicate joint name {name!r}")
            joints[name] = read_joint(self.values, elem, name, links)
        root_link = check_tree(self.values, links, joints)
        check_mimics(self.values, joints)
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
            meshes=list(self.files.meshes),
        )

    def link(self, elem: ET.Element, name: str) -> InertialInfo | None:
        """Check a ``<link>``; its inertial, or ``None`` when it has none."""
        where = f"link {name!r}"
        for kind in ("visual", "collision"):
            for i, ve in enumerate(elem.findall(kind)):
                self.visual(ve, f"{where} <{kind}> #{i}")
        inertials = elem.findall("inertial")
        if len(inertials) > 1:
            raise self.values.fail(f"{where}: more than one <inertial>")
        return read_inertial(self.values, inertials[0], where) if inertials else None

    def visual(self, elem: ET.Element, where: str) -> None:
        """Check a ``<visual>`` or ``<collision>``: origin, geometry sizes, mesh, materials."""
        self.values.origin(elem, where)
        geoms = elem.findall("geometry")
        if len(geoms) != 1:
            raise self.values.fail(f"{where}: needs exactly one <geometry>, has {len(geoms)}")
        shapes = list(geoms[0])
        if not shapes:
            raise self.values.fail(f"{where} <geometry> is empty")
        shape = shapes[0]
        if shape.tag not in _GEOMETRY_TAGS:
            raise self.values.fail(f"{where} <geometry>: unknown shape <{shape.tag}>")
        w = f"{where} <{shape.tag}>"
        if shape.tag == "box":
            size = self.values.vector3(shape, "size", w, (math.nan,) * 3)
            if not np.all(size > 0.0):
                raise self.values.fail(f"{w} attribute 'size' must be 3 positive numbers")
        elif shape.tag == "sphere":
            if self.values.attr_number(shape, "radius", w) <= 0.0:
                raise self.values.fail(f"{w} attribute 'radius' must be positive")
        elif shape.tag == "cylinder":
            for attr in ("radius", "length"):
                if self.values.attr_number(shape, attr, w) <= 0.0:
                    raise self.values.fail(f"{w} attribute {attr!r} must be positive")
        else:
            scale = self.values.vector3(shape, "scale", w, (1.0, 1.0, 1.0))
            if np.any(scale == 0.0):
                raise self.values.fail(f"{w} attribute 'scale' must be nonzero")
            self.files.mesh(shape, w)
        for mat in elem.findall("material"):
            self.material(mat, f"{where} <material>")

    def material(self, elem: ET.Element, where: str) -> None:
        """Check a ``<material>``: name, colour and texture file."""
        if elem.get("name") is None:
            raise self.values.fail(f"{where} without a name")
        for color in elem.findall("color"):
            rgba = (color.get("rgba") or "").split()
            if len(rgba) != 4:
                raise self.values.fail(f"{where} <color> attribute 'rgba' must be 4 numbers")
            for value in rgba:
                self.values.number(value, f"{where} <color> attribute 'rgba'")
        for tex in elem.findall("texture"):
            filename = tex.get("filename")
            if filename is None:
                continue
            path = self.files.resolve(
                filename, f"{where} <texture> filename", ALLOWED_TEXTURE_EXTENSIONS
            )
            tex.set("filename", str(path))
