"""Size and structure limits of an untrusted URDF, checked before any C++ parser sees it.

- :func:`mobman.robots.urdf_limits.read_bounded`: a regular file of at most a given size;
- :func:`mobman.robots.urdf_limits.parse_xml`: ``defusedxml``, no DTD, entity or external
  reference;
- :func:`mobman.robots.urdf_limits.check_depth`: the element nesting;
- :func:`mobman.robots.urdf_limits.check_counts`: the numbers of links and joints.

The depth of the kinematic tree is checked with the tree, by
:func:`mobman.robots.urdf_joints.check_tree`.
"""

from __future__ import annotations

from xml.etree import ElementTree as ET

import defusedxml
from defusedxml.ElementTree import fromstring as _defused_fromstring

from mobman.errors import URDFError
from mobman.files import UnsafeFileError, read_regular

__all__ = [
    "MAX_DAE_BYTES",
    "MAX_JOINTS",
    "MAX_LINKS",
    "MAX_TREE_DEPTH",
    "MAX_URDF_BYTES",
    "MAX_XML_DEPTH",
    "check_counts",
    "check_depth",
    "parse_xml",
    "read_bounded",
]

MAX_URDF_BYTES = 20 * 1024 * 1024
"""Largest accepted URDF text [bytes (file) or characters (string)]."""

MAX_DAE_BYTES = 64 * 1024 * 1024
"""Largest accepted COLLADA mesh file [bytes]."""

MAX_XML_DEPTH = 64
"""Deepest accepted element nesting of a URDF (real ones are < 10 deep)."""

# The largest robot accepted: links, joints, and the depth of the kinematic tree (the longest
# chain from the root). Pinocchio's URDF parser recurses along the tree and overflowed the
# stack on a 4000-joint chain (a 2000-joint chain still loaded); the largest real robots have a
# few hundred links.
MAX_LINKS = 1000
"""Most ``<link>`` elements accepted in a URDF."""

MAX_JOINTS = 1000
"""Most ``<joint>`` elements accepted in a URDF."""

MAX_TREE_DEPTH = 500
"""Longest accepted chain of joints from the root link."""


def read_bounded(path: str, limit: int, source: str | None = None, shown: str = "") -> bytes:
    """Read a regular file of at most ``limit`` bytes (never a FIFO, device or dir).

    Errors are ``URDFError(source or path, "<shown>: problem")``: a mesh read for a URDF names
    the URDF as the source and the mesh in ``shown``.
    """
    try:
        return read_regular(path, limit)
    except UnsafeFileError as exc:
        raise URDFError(source or path, (f"{shown}: " if shown else "") + str(exc)) from None


def parse_xml(source: str, data: str | bytes) -> ET.Element:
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


def check_depth(source: str, root: ET.Element) -> None:
    """Refuse absurd nesting (iteratively; serialising it would overflow the stack)."""
    stack = [(root, 1)]
    while stack:
        elem, depth = stack.pop()
        if depth > MAX_XML_DEPTH:
            raise URDFError(source, f"XML nested deeper than {MAX_XML_DEPTH} elements")
        stack.extend((child, depth + 1) for child in elem)


def check_counts(source: str, links: list[ET.Element], joints: list[ET.Element]) -> None:
    """Refuse more than ``MAX_LINKS`` links or ``MAX_JOINTS`` joints."""
    if len(links) > MAX_LINKS:
        raise URDFError(source, f"{len(links)} links: more than the {MAX_LINKS} mobman accepts "
                                "(mobman.robots.urdf_check.MAX_LINKS)")
    if len(joints) > MAX_JOINTS:
        raise URDFError(source, f"{len(joints)} joints: more than the {MAX_JOINTS} mobman "
                                "accepts (mobman.robots.urdf_check.MAX_JOINTS)")
