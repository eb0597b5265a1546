"""Reading files mobman did not write: bounded, regular files only, no bombs.

Scenario and sweep files, URDFs and meshes, and the files of a run folder that ``mobman plot``
reads may come from anyone. :func:`read_regular` refuses FIFOs, devices and directories before
opening them (a FIFO would block, ``/dev/zero`` never ends) and reads at most ``limit`` bytes;
:func:`check_npz` bounds what an ``.npz`` would decompress to before NumPy reads it;
:func:`loads_json` turns a nesting that exhausts the parser into an error. Writing into a folder
someone else may have prepared: :func:`write_new` never writes through a link planted there.
"""

from __future__ import annotations

import json
import os
import stat
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from mobman.errors import MobmanError

__all__ = ["UnsafeFileError", "check_npz", "ensure_dir", "loads_json", "read_regular",
           "write_new"]


class UnsafeFileError(MobmanError):
    """A file cannot be read safely; the message says why (the caller names the file)."""


def read_regular(path: str | os.PathLike, limit: int) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes.

    Raises:
        UnsafeFileError: missing, not a regular file, larger than ``limit``, unreadable.

    """
    try:
        st = os.stat(path)
    except OSError as exc:
        raise UnsafeFileError(f"cannot open: {exc.strerror or exc}") from exc
    if not stat.S_ISREG(st.st_mode):
        raise UnsafeFileError("not a regular file")
    if st.st_size > limit:
        raise UnsafeFileError(f"file too large: {st.st_size} bytes > {limit}")
    try:
        with open(path, "rb") as f:
            data = f.read(limit + 1)
    except OSError as exc:
        raise UnsafeFileError(f"cannot read: {exc.strerror or exc}") from exc
    if len(data) > limit:
        raise UnsafeFileError(f"file too large: > {limit} bytes")
    return data


def loads_json(text: str | bytes) -> Any:
    """``json.loads``, with a nesting too deep for the parser as a ``ValueError``."""
    try:
        return json.loads(text)
    except RecursionError:
        raise ValueError("JSON nested too deeply") from None


def check_npz(path: str | Path, limit: int) -> None:
    """Refuse an ``.npz`` whose arrays would take more than ``limit`` bytes once decompressed
    (by the archive's declared sizes and by each array's own header), before NumPy reads it.

    Raises:
        UnsafeFileError: not a zip archive, or too large once decompressed.

    """
    try:
        with zipfile.ZipFile(path) as z:
            total = 0
            for info in z.infolist():
                total += info.file_size
                if total > limit:
                    raise UnsafeFileError(f"its arrays would take more than {limit} bytes "
                                      f"decompressed ({info.filename})")
                with z.open(info) as f:
                    version = np.lib.format.read_magic(f)
                    reader = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                              else np.lib.format.read_array_header_2_0)
                    shape, _, dtype = reader(f)
                need = int(np.prod(shape, dtype=np.float64)) * dtype.itemsize
                if need > limit:
                    raise UnsafeFileError(f"array {info.filename} of shape {shape} would take "
                                      f"{need} bytes > {limit}")
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        raise UnsafeFileError(f"not a readable .npz archive ({exc})") from exc


def write_new(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically without following a link: into a fresh temporary
    file beside it (created with ``O_EXCL | O_NOFOLLOW``, so a link planted under its name is
    never written through), then renamed over ``path`` (a link at ``path`` is replaced, not
    followed).
    """
    write_new_with(path, lambda f: f.write(data))


def write_new_with(path: str | os.PathLike, write: Callable[[BinaryIO], object]) -> None:
    """:func:`write_new` for content that ``write(file)`` streams into the (seekable) file,
    e.g. ``numpy.savez``: nothing is held in memory beyond what ``write`` holds.
    """
    path = Path(path)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0)
    for k in range(100):
        tmp = path.with_name(f".{path.name}.{os.getpid()}.{k}.tmp")
        try:
            fd = os.open(tmp, flags, 0o644)
        except FileExistsError:
            continue
        try:
            with os.fdopen(fd, "w+b") as f:
                write(f)
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        return
    raise UnsafeFileError(f"{path}: no fresh temporary name beside it")


def ensure_dir(path: str | os.PathLike) -> Path:
    """``path`` as a real directory (created if missing), never a link to elsewhere."""
    path = Path(path)
    if path.is_symlink():
        raise UnsafeFileError(f"{path} is a symbolic link: mobman writes only real folders")
    path.mkdir(parents=True, exist_ok=True)
    return path
