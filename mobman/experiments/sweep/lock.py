"""The lock of a sweep folder (``out_dir/.sweep.lock``): one sweep per folder at a time."""

from __future__ import annotations

import contextlib
import os
import stat as _stat
import threading
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from mobman.errors import MobmanError

__all__ = ["LOCK_NAME"]

LOCK_NAME = ".sweep.lock"
"""The lock file in the sweep folder, held by the sweep that runs there."""


def _try_lock(fd: int) -> bool:
    """Lock ``fd`` exclusively without waiting; False when another process holds it."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        import msvcrt

        try:
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
        except OSError:
            return False
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


def _release_when_idle(fd: int, others: Iterable[Any]) -> None:
    """Close the lock ``fd`` once the local workers of this sweep have ended.

    After an interrupt the workers finish their runs in flight (and write into the run
    folders): the folder stays locked until then. A daemon thread waits for the child
    processes started since the sweep began (not ``others``, which were there before); the
    kernel releases the lock anyway when the process ends.
    """
    import multiprocessing
    from multiprocessing.connection import wait as wait_ready

    before = {id(c) for c in others}
    children = [c for c in multiprocessing.active_children() if id(c) not in before]
    if not children:
        os.close(fd)
        return

    def release() -> None:
        pending = [c.sentinel for c in children]
        with contextlib.suppress(OSError, ValueError):  # a sentinel closed: it has ended
            while pending:
                ready = wait_ready(pending)
                pending = [s for s in pending if s not in ready]
        os.close(fd)

    threading.Thread(target=release, name="mobman-sweep-unlock", daemon=True).start()


@contextlib.contextmanager
def _locked(out: Path) -> Iterator[None]:
    """Hold ``out/.sweep.lock`` for the sweep's lifetime: one sweep per folder at a time.

    The lock (``flock``) is released by the kernel when the process ends, even on SIGKILL;
    the file stays (removing it would let a third sweep lock a new file while a second
    one holds the old). A symlink or a non-regular file there is refused. When the sweep
    is interrupted, the lock is held until the local workers have finished their runs.

    Raises:
        MobmanError: another sweep holds the folder, or the lock file cannot be used.

    """
    path = out / LOCK_NAME
    flags = (os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0)
             | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    try:
        fd = os.open(path, flags, 0o644)
    except OSError as exc:
        raise MobmanError(f"cannot lock the sweep folder {out}: {path}: "
                          f"{exc.strerror or exc}") from None
    try:
        if not _stat.S_ISREG(os.fstat(fd).st_mode):
            raise MobmanError(f"cannot lock the sweep folder {out}: {path} is not a "
                              "regular file")
        if not _try_lock(fd):
            try:
                holder = os.read(fd, 32).decode("ascii", "replace").strip()
            except OSError:
                holder = ""
            who = f" (pid {holder})" if holder.isdigit() else ""
            raise MobmanError(f"the sweep folder {out} is in use: another sweep{who} holds "
                              f"its lock {path}; wait for it to end or choose another --out")
        with contextlib.suppress(OSError):  # who holds it, for the message above
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
    except BaseException:
        os.close(fd)
        raise
    import multiprocessing

    others = multiprocessing.active_children()
    try:
        yield
    except BaseException:
        _release_when_idle(fd, others)
        raise
    os.close(fd)  # releases the lock
