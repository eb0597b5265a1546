"""Numeric attributes of an untrusted URDF: finite decimal numbers, 3-vectors, origins.

A :class:`mobman.robots.urdf_values.ValueReader` is bound to one source (a file path or
``"<string>"``) that every :class:`mobman.errors.URDFError` it raises names. The inertial,
joint and mesh checks (:mod:`mobman.robots.urdf_inertia`, :mod:`mobman.robots.urdf_joints`,
:mod:`mobman.robots.urdf_meshes`) parse their numbers with it.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from xml.etree import ElementTree as ET

import numpy as np

from mobman.errors import URDFError

__all__ = ["ValueReader", "frozen"]

_FLOAT_RE = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?")


def frozen(a: np.ndarray) -> np.ndarray:
    """Make ``a`` read-only (in place) and return it."""
    a.flags.writeable = False
    return a


class ValueReader:
    """Parses the attributes of one URDF; every error names ``source``."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, problem: str) -> URDFError:
        """The error to raise for ``problem`` in this source."""
        return URDFError(self.source, problem)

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

    def attr_number(
        self, elem: ET.Element, attr: str, where: str, default: float | None = None
    ) -> float:
        """The number in attribute ``attr`` of ``elem``, or ``default`` when it is absent."""
        text = elem.get(attr)
        if text is None and default is not None:
            return default
        return self.number(text, f"{where} attribute {attr!r}")

    def vector3(
        self, elem: ET.Element | None, attr: str, where: str, default: Sequence[float]
    ) -> np.ndarray:
        """The 3 numbers in attribute ``attr`` of ``elem``, or ``default`` when it is absent."""
        if elem is None or elem.get(attr) is None:
            return np.array(default, dtype=float)
        text = elem.get(attr)
        parts = text.split()
        if len(parts) != 3:
            raise self.fail(f"{where} attribute {attr!r}: {text!r} must be 3 numbers")
        return np.array([self.number(p, f"{where} attribute {attr!r} ({text!r})") for p in parts])

    def origin(self, parent: ET.Element, where: str) -> tuple[np.ndarray, np.ndarray]:
        """The ``(xyz [m], rpy [rad])`` of the (at most one) ``<origin>`` of ``parent``."""
        elems = parent.findall("origin")
        if len(elems) > 1:
            raise self.fail(f"{where}: more than one <origin>")
        o = elems[0] if elems else None
        return (
            self.vector3(o, "xyz", f"{where} <origin>", (0.0, 0.0, 0.0)),
            self.vector3(o, "rpy", f"{where} <origin>", (0.0, 0.0, 0.0)),
        )

    def name_of(self, elem: ET.Element, where: str) -> str:
        """The non-blank ``name`` attribute of ``elem``."""
        name = elem.get("name")
        if name is None or not name.strip():
            raise self.fail(f"{where} without a name")
        return name
