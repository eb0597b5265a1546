"""Mesh and texture files named by an untrusted URDF: resolution inside allowed roots.

A :class:`mobman.robots.urdf_meshes.MeshResolver` resolves ``package://pkg/rel``, relative and
absolute filenames to real paths inside the allowed roots (the URDF's folder and the package
dirs), refuses any other URL scheme and any file type the viewer does not load, and requires
the meshes to exist when asked.

COLLADA textures: a ``.dae`` mesh whose ``<init_from>`` (image reference) is absolute, a
URL or resolves outside the allowed roots is *rejected* (not stripped): pinocchio's meshcat
viewer would otherwise embed any local file it names.
"""

from __future__ import annotations

import io
import os
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

import defusedxml
from defusedxml.ElementTree import iterparse as _defused_iterparse

from mobman.errors import URDFError
from mobman.robots.urdf_limits import MAX_DAE_BYTES, read_bounded
from mobman.robots.urdf_values import ValueReader

__all__ = [
    "ALLOWED_MESH_EXTENSIONS",
    "ALLOWED_TEXTURE_EXTENSIONS",
    "MeshResolver",
    "example_robot_data_package_dir",
]

ALLOWED_MESH_EXTENSIONS = (".stl", ".dae", ".obj")
"""Mesh formats the meshcat viewer supports (compared case-insensitively)."""

ALLOWED_TEXTURE_EXTENSIONS = (".png", ".jpg", ".jpeg")
"""Image formats accepted for a URDF ``<material><texture filename=...>``."""

_SCHEME_RE = re.compile(r"[A-Za-z][A-Za-z0-9+.\-]*:")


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


def _is_under(path: Path, root: Path) -> bool:
    """Whether the resolved ``path`` is ``root`` or inside it."""
    return path == root or root in path.parents


def confined_package_dirs(package_dirs: Any, values: ValueReader) -> list[Path]:
    """``package_dirs`` as resolved folders: a list (a lone string would be iterated
    character by character, making ``/`` a root), of paths, none of them the file system's
    root (which would let a URDF reach any file).
    """
    if isinstance(package_dirs, (str, bytes, os.PathLike)) or not isinstance(
            package_dirs, (list, tuple)):
        raise values.fail(f"package_dirs must be a list of folders, got {package_dirs!r} "
                          "(one folder is a list of one)")
    out = []
    for d in package_dirs:
        if not isinstance(d, (str, os.PathLike)) or not os.fspath(d).strip():
            raise values.fail(f"package_dirs: {d!r} is not a folder path")
        p = Path(os.path.realpath(os.fspath(d)))
        if p.parent == p:
            raise values.fail(f"package_dirs: {os.fspath(d)!r} is the file system's root; "
                              "name the folder that holds the packages")
        out.append(p)
    return out


class MeshResolver:
    """Resolves and checks the mesh and texture files of one URDF.

    Args:
        values: the reader of the URDF (its source names every error).
        base_dir: the URDF's folder, or ``None`` for XML text.
        package_dirs: directories ``package://pkg/rel`` resolves in (``<dir>/pkg/rel``, first
            existing wins); with ``base_dir``, the allowed roots of every file.
        check_meshes: require every mesh file to exist.

    """

    def __init__(
        self,
        values: ValueReader,
        base_dir: Path | None,
        package_dirs: Sequence[str | os.PathLike],
        check_meshes: bool,
    ) -> None:
        self.values = values
        self.base_dir = base_dir
        self.package_dirs = confined_package_dirs(package_dirs, values)
        self.roots = ([base_dir] if base_dir is not None else []) + self.package_dirs
        self.check_meshes = check_meshes
        self.meshes: dict[Path, None] = {}
        """Every resolved mesh file (unique, in the order met)."""

    def mesh(self, elem: ET.Element, where: str) -> None:
        """Check a ``<mesh>`` and rewrite its filename to the resolved absolute path."""
        filename = elem.get("filename")
        if filename is None:
            raise self.values.fail(f"{where} without a filename")
        path = self.resolve(filename, f"{where} filename", ALLOWED_MESH_EXTENSIONS)
        exists = path.is_file()
        if self.check_meshes and not exists:
            raise self.values.fail(f"{where} filename {filename!r}: mesh file not found: {path}")
        if exists and path.suffix.lower() == ".dae":
            self._check_collada(path, f"{where} {filename!r}")
        elem.set("filename", str(path))
        self.meshes[path] = None

    def resolve(self, filename: str, where: str, extensions: tuple[str, ...]) -> Path:
        """Resolve a mesh/texture filename inside the allowed roots, or raise."""
        shown = f"{where} {filename!r}"
        if not filename.strip():
            raise self.values.fail(f"{where} is empty")
        if "\x00" in filename:
            raise self.values.fail(f"{shown}: contains a NUL character")
        if filename.startswith("package://"):
            path = self._resolve_package(filename, shown)
        elif _SCHEME_RE.match(filename):
            scheme = filename.split(":", 1)[0]
            raise self.values.fail(f"{shown}: URL scheme {scheme!r} is not allowed (only package://)")
        elif os.path.isabs(filename):
            path = Path(os.path.realpath(filename))
            if not any(_is_under(path, r) for r in self.roots):
                raise self.values.fail(
                    f"{shown}: absolute path outside the allowed roots {self._roots_text()}"
                )
        else:
            path = self._resolve_relative(filename, shown)
        for name in (filename, str(path)):
            if not name.lower().endswith(extensions):
                raise self.values.fail(
                    f"{shown}: unsupported file type {Path(name).suffix!r} "
                    f"(allowed: {', '.join(extensions)})"
                )
        return path

    def _roots_text(self) -> str:
        """The allowed roots, as shown in errors."""
        return "[" + ", ".join(str(r) for r in self.roots) + "]"

    def _resolve_package(self, filename: str, shown: str) -> Path:
        """``package://pkg/rel``: the first existing ``<dir>/pkg/rel`` of the package dirs."""
        rest = filename[len("package://") :].lstrip("/")  # pinocchio accepts package:///
        pkg, _, rel = rest.partition("/")
        if not pkg or not rel:
            raise self.values.fail(f"{shown}: expected package://<package>/<path>")
        if not self.package_dirs:
            raise self.values.fail(f"{shown}: no package_dirs given to resolve package {pkg!r}")
        candidates = []
        for d in self.package_dirs:
            path = Path(os.path.realpath(d / pkg / rel))
            if not _is_under(path, d):
                raise self.values.fail(f"{shown}: resolves to {path}, outside the package dir {d}")
            if path.exists():
                return path
            candidates.append(path)
        if self.check_meshes:
            raise self.values.fail(
                f"{shown}: file not found in any package dir "
                f"(tried {', '.join(str(c) for c in candidates)})"
            )
        return candidates[0]

    def _resolve_relative(self, filename: str, shown: str) -> Path:
        """A relative filename: against the URDF's folder, else against the package dirs."""
        bases = [self.base_dir] if self.base_dir is not None else self.package_dirs
        if not bases:
            raise self.values.fail(
                f"{shown}: relative path in an XML string needs package_dirs to resolve against"
            )
        candidates = []
        for base in bases:
            path = Path(os.path.realpath(base / filename))
            if not any(_is_under(path, r) for r in self.roots):
                raise self.values.fail(
                    f"{shown}: resolves to {path}, outside the allowed roots {self._roots_text()}"
                )
            if path.exists():
                return path
            candidates.append(path)
        return candidates[0]

    def _check_collada(self, path: Path, where: str) -> None:
        """Reject a COLLADA file whose texture references leave the allowed roots."""
        key = _collada_key(path)
        refs = _COLLADA_CACHE.get(key) if key is not None else None
        if refs is None:
            refs = _collada_refs(path, where, self.values.fail)
            if key is not None:
                if len(_COLLADA_CACHE) > 4096:
                    _COLLADA_CACHE.clear()
                _COLLADA_CACHE[key] = refs
        for ref in refs:
            self._check_texture_ref(path, ref, where)

    def _check_texture_ref(self, dae: Path, ref: str, where: str) -> None:
        """One COLLADA ``<init_from>``: a relative path inside the allowed roots."""
        shown = f"{where}: COLLADA <init_from> {ref!r}"
        # Check both the raw text (pinocchio's viewer uses Path(e.text) verbatim) and the
        # stripped one (what a COLLADA loader would use).
        for text in {ref, ref.strip()}:
            if not text:
                continue
            if "\x00" in text:
                raise self.values.fail(f"{shown}: contains a NUL character")
            if _SCHEME_RE.match(text.lstrip()):
                raise self.values.fail(f"{shown}: texture URLs are not allowed")
            if os.path.isabs(text) or text.lstrip().startswith(("/", "\\")):
                raise self.values.fail(f"{shown}: absolute texture paths are not allowed")
            resolved = Path(os.path.realpath(dae.parent / text))
            if not any(_is_under(resolved, r) for r in self.roots):
                raise self.values.fail(
                    f"{shown}: texture resolves to {resolved}, outside the allowed roots "
                    f"{self._roots_text()}"
                )


_COLLADA_CACHE: dict[tuple[str, int, int], tuple[str, ...]] = {}


def _collada_key(path: Path) -> tuple[str, int, int] | None:
    """The cache key of a COLLADA file (path, mtime, size), or ``None`` if it cannot be read."""
    try:
        st = path.stat()
    except OSError:
        return None
    return (str(path), st.st_mtime_ns, st.st_size)


def _collada_refs(
    path: Path, where: str, fail: Callable[[str], URDFError]
) -> tuple[str, ...]:
    """All ``init_from`` texts of a COLLADA file (parsed with defusedxml, no DTD)."""
    try:
        data = read_bounded(str(path), MAX_DAE_BYTES)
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
