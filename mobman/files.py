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

__all__ = ["UnsafeFileError", "check_npz", "ensure_dir", "loads_json",
           "memory_available_bytes", "read_regular", "write_new"]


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


# ---------------------------------------------------------------------------- memory limits
def _read_small(path: str) -> str | None:
    try:
        return read_regular(path, 1 << 16).decode("ascii", "replace")
    except (UnsafeFileError, OSError):
        return None


def _proc_status_kib(field: str) -> int | None:
    text = _read_small("/proc/self/status")
    for line in (text or "").splitlines():
        if line.startswith(field + ":"):
            parts = line.split()
            if len(parts) >= 2 and parts[1].isdigit():
                return int(parts[1]) * 1024
    return None


def _cgroup_available() -> int | None:
    """``memory.max - memory.current`` of this process's cgroup (v2), or v1's
    ``memory.limit_in_bytes - memory.usage_in_bytes``; None without a limit.
    """
    text = _read_small("/proc/self/cgroup") or ""
    best = None
    for line in text.splitlines():
        parts = line.split(":", 2)
        if len(parts) != 3:
            continue
        rel = parts[2].lstrip("/")
        if parts[0] == "0":  # v2
            pairs = [("/sys/fs/cgroup", "memory.max", "memory.current")]
        elif "memory" in parts[1].split(","):
            pairs = [("/sys/fs/cgroup/memory", "memory.limit_in_bytes",
                      "memory.usage_in_bytes")]
        else:
            continue
        for root, limit_name, usage_name in pairs:
            folder = os.path.join(root, rel)
            while True:  # the tightest limit of the cgroup and its parents
                limit = (_read_small(os.path.join(folder, limit_name)) or "").strip()
                usage = (_read_small(os.path.join(folder, usage_name)) or "0").strip()
                if limit.isdigit() and usage.isdigit() and int(limit) < 1 << 60:
                    free = max(int(limit) - int(usage), 0)
                    best = free if best is None else min(best, free)
                if os.path.normpath(folder) == os.path.normpath(root):
                    break
                folder = os.path.dirname(folder)
    return best


def memory_available_bytes() -> int:
    """The memory this process may still take [bytes]: the least of the physical memory,
    ``RLIMIT_AS`` minus the address space in use, ``RLIMIT_DATA`` minus the data in use, and
    the cgroup's limit minus its usage (the ``ulimit -v`` or the container a run is given,
    not the machine's RAM).
    """
    candidates = []
    try:
        candidates.append(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
        candidates.append(4 << 30)
    try:
        import resource

        for which, used_field in ((resource.RLIMIT_AS, "VmSize"),
                                  (resource.RLIMIT_DATA, "VmData")):
            soft, _ = resource.getrlimit(which)
            if soft != resource.RLIM_INFINITY and soft > 0:
                used = _proc_status_kib(used_field) or 0
                candidates.append(max(soft - used, 0))
    except (ImportError, OSError, ValueError):  # pragma: no cover - not POSIX
        pass
    cgroup = _cgroup_available()
    if cgroup is not None:
        candidates.append(cgroup)
    return int(min(candidates))
