"""Where the runs execute: in this process, in local worker processes that die with the
sweep, or on a Dask cluster. Each calls ``on_done(task, record[, persist])`` per finished run.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from mobman.errors import MobmanError
from mobman.experiments.sweep.results import RunRecord
from mobman.experiments.sweep.runs import _execute, _Task

_OnDone = Callable[..., None]


def _crash_record(task: _Task, why: str) -> RunRecord:
    return RunRecord(task.index, task.run_id, task.values, "failed", why)


def _run_serial(tasks: Sequence[_Task], on_done: _OnDone) -> None:
    for task in tasks:
        on_done(task, _execute(task))


_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
_PARENT_POLL_S = 0.5


def _watch_parent(parent: int) -> None:
    """Exit the worker as soon as its parent (the sweep) is gone (it is then re-parented)."""
    while True:
        time.sleep(_PARENT_POLL_S)
        if os.getppid() != parent:
            os._exit(1)


def _worker_init(parent: int, pdeathsig: bool) -> None:
    """Initializer of each local worker: die with the sweep process ``parent``.

    On Linux the kernel kills the worker when its parent dies (``PR_SET_PDEATHSIG``, armed
    only when the pool was started from the main thread: the signal follows the thread
    that started the worker, not the process); everywhere, a daemon thread exits the worker
    once ``os.getppid()`` is no longer ``parent``, even after a SIGKILL of the sweep.
    """
    if pdeathsig and sys.platform.startswith("linux"):
        with contextlib.suppress(Exception):  # no ctypes, or no prctl: the thread remains
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(ctypes.c_int(_PR_SET_PDEATHSIG), ctypes.c_ulong(signal.SIGKILL),
                       ctypes.c_ulong(0), ctypes.c_ulong(0), ctypes.c_ulong(0))
    if os.getppid() != parent:  # the sweep died before the signal was armed
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent,), name="mobman-sweep-parent",
                     daemon=True).start()


def _run_processes(tasks: Sequence[_Task], workers: int,
                   on_done: _OnDone) -> None:
    """Local worker processes (spawn), at most ``workers`` runs in flight.

    A worker that dies (e.g. a segfault) breaks the pool: the runs in flight are retried
    once in a fresh pool, then recorded as failed. The workers die with this process
    (:func:`_worker_init`), even when it is killed.
    """
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    queue = list(tasks)[::-1]
    crashes: dict[int, int] = {}
    main_thread = threading.current_thread() is threading.main_thread()
    while queue:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                   initializer=_worker_init,
                                   initargs=(os.getpid(), main_thread))
        inflight: dict[Future[RunRecord], _Task] = {}
        broken = False
        try:
            while queue or inflight:
                while queue and len(inflight) < workers and not broken:
                    task = queue.pop()
                    try:
                        inflight[pool.submit(_execute, task)] = task
                    except BrokenProcessPool:
                        queue.append(task)
                        broken = True
                if not inflight:
                    break
                done, _ = wait(inflight, return_when=FIRST_COMPLETED)
                for fut in done:
                    task = inflight.pop(fut)
                    try:
                        record = fut.result()
                    except BrokenProcessPool:
                        broken = True
                        crashes[task.index] = crashes.get(task.index, 0) + 1
                        if crashes[task.index] >= 2:
                            on_done(task, _crash_record(task, "worker process crashed twice"),
                                    False)
                        else:
                            queue.append(task)
                        continue
                    on_done(task, record)
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown(wait=not broken, cancel_futures=True)


#: the schemes of a Dask scheduler address mobman connects to
DASK_SCHEMES = ("tcp", "tls")
#: the longest wait for a Dask scheduler to connect and answer the handshake [s]
DASK_CONNECT_TIMEOUT_S = 20.0
_ADDRESS = re.compile(r"(?:(?P<scheme>[a-z][a-z0-9+.-]*)://)?(?P<host>\[[0-9a-fA-F:.]+\]|"
                      r"[A-Za-z0-9](?:[A-Za-z0-9.-]{0,252}[A-Za-z0-9])?):(?P<port>[0-9]{1,5})")


def dask_address(address: str) -> str:
    """``address`` checked as ``[tcp|tls://]host:port`` (returned with its scheme).

    Raises:
        MobmanError: any other form (an unknown or in-process scheme, no port, spaces, ...).

    """
    m = _ADDRESS.fullmatch(address) if isinstance(address, str) else None
    scheme = (m.group("scheme") or "tcp") if m else None
    if m is None or scheme not in DASK_SCHEMES or not 0 < int(m.group("port")) < 65536:
        raise MobmanError(
            f"--dask {address!r}: not a Dask scheduler address; expected 'local' or "
            f"[{'|'.join(DASK_SCHEMES)}://]host:port, e.g. tcp://10.0.0.5:8786")
    return f"{scheme}://{m.group('host')}:{m.group('port')}"


def _connect(client_type: Any, address: str, timeout_s: float = DASK_CONNECT_TIMEOUT_S) -> Any:
    """A Dask client of the scheduler at ``address``, connected within ``timeout_s`` (a server
    that accepts and then stays silent, or is not a scheduler, is an error, not a hang).
    """
    box: dict[str, Any] = {}

    def connect() -> None:
        try:
            box["client"] = client_type(address, timeout=f"{timeout_s}s")
        except BaseException as exc:  # noqa: BLE001 - reported by the caller's thread
            box["error"] = exc

    thread = threading.Thread(target=connect, name="mobman-dask-connect", daemon=True)
    thread.start()
    thread.join(timeout_s + 5.0)
    if thread.is_alive():
        raise MobmanError(f"the Dask scheduler at {address} did not answer within "
                          f"{timeout_s + 5.0:.0f} s (is it a Dask scheduler?)")
    if "error" in box:
        exc = box["error"]
        raise MobmanError(f"cannot connect to the Dask scheduler at {address}: "
                          f"{type(exc).__name__}: {' '.join(str(exc).split())[:300]}") from exc
    return box["client"]


def _run_dask(tasks: Sequence[_Task], dask: str, workers: int | None,
              on_done: _OnDone) -> None:
    """Runs on a Dask cluster: ``"local"`` starts a loopback LocalCluster, else an address."""
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError as exc:
        raise MobmanError("--dask needs dask.distributed: pip install 'mobman[cluster]'"
                          ) from exc
    with contextlib.ExitStack() as stack:
        if dask == "local":
            cluster = stack.enter_context(LocalCluster(
                n_workers=workers or 2, threads_per_worker=1, processes=True,
                host="127.0.0.1", dashboard_address=None))
            client = stack.enter_context(Client(cluster))
        else:
            client = stack.enter_context(_connect(Client, dask_address(dask)))
        futures = {}
        for task in tasks:
            key = f"mobman-run-{task.run_id}-{hashlib.sha1(task.run_dir.encode()).hexdigest()}"
            futures[client.submit(_execute, task, key=key, pure=False)] = task
        try:
            for fut in as_completed(list(futures)):
                task = futures[fut]
                try:
                    record = fut.result()
                except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker
                    on_done(task, _crash_record(task, f"{type(exc).__name__}: {exc}"), False)
                else:
                    on_done(task, record)
        finally:
            for fut in futures:
                fut.cancel()
