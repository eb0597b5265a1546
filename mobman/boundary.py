"""The error boundary of mobman's entry points (the ``mobman`` commands,
:func:`mobman.experiments.runner.run_scenario`, :func:`mobman.experiments.sweep.run_sweep`):
whatever goes wrong leaves as one :class:`mobman.MobmanError` with a one-line message naming
what failed.

- :class:`mobman.MobmanError` passes unchanged (bad input: exit code 2).
- ``OSError`` (a full or read-only disk, a name too long, a busy mount point, ...) and
  ``MemoryError`` become :class:`ResourceError` naming the file and the cause (exit code 2):
  the machine, not mobman, refused.
- ``RecursionError`` becomes a :class:`mobman.MobmanError` (an input nested too deeply).
- Anything else is a bug: its traceback is written to a log file and :class:`InternalError`
  says so and where the log is (exit code 1).
"""

from __future__ import annotations

import contextlib
import datetime
import os
import tempfile
import traceback
from collections.abc import Iterator
from pathlib import Path

from mobman.errors import InternalError, MobmanError, ResourceError

__all__ = ["InternalError", "ResourceError", "as_mobman_error", "boundary", "write_log"]


def _one_line(text: object) -> str:
    return " ".join(str(text).split())[:500]


def write_log(exc: BaseException, what: str, folder: Path | None = None) -> Path | None:
    """Write ``exc``'s traceback to ``folder/error.log`` (or a fresh file in the temporary
    folder); returns its path, or None when no file could be written.
    """
    text = (f"mobman internal error while {what}\n{datetime.datetime.now().isoformat()}\n\n"
            + "".join(traceback.format_exception(type(exc), exc, exc.__traceback__)))
    # never over a file already there (it may be a user's, in a folder written with --force)
    candidates = [folder / "error.log"] if folder is not None and not os.path.lexists(
        folder / "error.log") else []
    for path in candidates:
        with contextlib.suppress(OSError):
            from mobman.files import write_new

            write_new(path, text.encode("utf-8", "replace"))
            return path
    with contextlib.suppress(OSError):
        fd, name = tempfile.mkstemp(prefix="mobman-error-", suffix=".log")
        with os.fdopen(fd, "w", encoding="utf-8", errors="replace") as f:
            f.write(text)
        return Path(name)
    return None


def describe_os_error(exc: OSError) -> str:
    """``"<path>: <cause>"`` for an ``OSError`` (both paths of a rename)."""
    cause = exc.strerror or _one_line(exc) or type(exc).__name__
    paths = [p for p in (exc.filename, getattr(exc, "filename2", None)) if p is not None]
    where = " -> ".join(os.fsdecode(p) if isinstance(p, (bytes, os.PathLike)) else str(p)
                        for p in paths)
    return f"{where}: {cause}" if where else cause


def as_mobman_error(exc: BaseException, what: str,
                    log_folder: Path | None = None) -> MobmanError:
    """``exc`` as the :class:`mobman.MobmanError` the boundary raises (see the module)."""
    if isinstance(exc, MobmanError):
        return exc
    if isinstance(exc, OSError):
        return ResourceError(f"{what}: {describe_os_error(exc)}")
    if isinstance(exc, MemoryError):
        return ResourceError(f"{what}: out of memory (the process's memory limit was reached)")
    if isinstance(exc, RecursionError):
        return MobmanError(f"{what}: an input is nested too deeply")
    log = write_log(exc, what, log_folder)
    where = f"traceback in {log}" if log is not None else "no log could be written"
    return InternalError(
        f"internal error while {what} (a bug in mobman, please report it): "
        f"{type(exc).__name__}: {_one_line(exc)}; {where}", log)


@contextlib.contextmanager
def boundary(what: str, log_folder: Path | None = None) -> Iterator[None]:
    """Re-raise every ``Exception`` leaving the block as :func:`as_mobman_error` says
    (``KeyboardInterrupt`` and ``SystemExit`` pass).
    """
    try:
        yield
    except Exception as exc:
        err = as_mobman_error(exc, what, log_folder)
        if err is exc:
            raise
        raise err from exc


def exit_code(exc: MobmanError) -> int:
    """The documented exit code of a failure: 1 for a bug, 2 otherwise."""
    return 1 if isinstance(exc, InternalError) else 2
