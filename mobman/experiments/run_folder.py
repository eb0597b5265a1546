"""The run folder of ``mobman run --out DIR`` as a transaction: never a mixture of two runs,
never a user's file deleted or overwritten, the resolved scenario written next to the results.

- One run at a time per folder: DIR is locked (``flock``) from the checks to the end; a
  second run into it is refused.
- Into an empty (or absent) DIR, or with ``force`` into a folder holding no mobman run, the
  run is written in DIR itself (its checkpoints visible there; a run that fails before it
  has results removes what it wrote). Over a previous run, the new run is built in a fresh
  folder with an unpredictable name: beside DIR
  (``.DIR.mobman-new-<token>``), or inside it (``DIR/.mobman-new-<token>``) when DIR cannot
  be swapped (the current folder or one of its parents, a mount point, a name too long for
  the sibling, a parent that cannot be written, ``force``). Only a complete run (its results
  written, or stopped early with its results) is swapped in: beside DIR by one atomic
  exchange of the two folders, inside DIR by a journalled move of the entries. A run that
  fails before it has results leaves DIR as it was.
- A replacement interrupted by a crash (SIGKILL, power loss) is finished or undone by the
  next run into DIR, which says what it did: a complete new run is swapped in, an incomplete
  one removed, the previous run kept.
- The manifest ``.mobman-run.json`` lists the exact names of the top-level entries mobman
  wrote (no patterns); it is read with a size bound, as untrusted. A previous run is replaced
  only when every entry of DIR is listed; other files make DIR foreign: refused unless
  ``force``, and then never deleted nor overwritten (a name mobman would write that is taken
  by a user's file is refused). ``mobman plot DIR`` lists the figures it writes.
- ``scenario.toml``: the fully resolved scenario (overrides applied, defaults filled, relative
  URDF paths made absolute): ``mobman run DIR/scenario.toml`` runs the same experiment.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import json
import os
import secrets
import shutil
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from mobman.errors import MobmanError
from mobman.files import UnsafeFileError, loads_json, read_regular, write_new

__all__ = ["MANIFEST", "MAX_MANIFEST_BYTES", "MAX_MANIFEST_ENTRIES", "RunFolder",
           "add_to_manifest", "read_manifest", "scenario_toml"]

#: the file that marks a folder as a mobman run and lists what mobman wrote there
MANIFEST = ".mobman-run.json"
#: the largest manifest read [bytes], and the most entries it may list
MAX_MANIFEST_BYTES = 1 << 20
MAX_MANIFEST_ENTRIES = 10_000
#: the marker of mobman's working folders (the new run, the journal of a move inside DIR)
STAGING = ".mobman-new-"
OLD = ".mobman-old-"
JOURNAL = ".mobman-commit"
#: the longest file name most file systems take
NAME_MAX = 255


def _valid_name(name: object) -> bool:
    """An exact top-level entry name mobman may have written (no pattern, no path, none of
    its working names).
    """
    return (isinstance(name, str) and 0 < len(name) <= NAME_MAX and name not in (".", "..")
            and "/" not in name and "\0" not in name and not any(c in name for c in "*?[")
            and not name.startswith((STAGING, OLD)) and name not in (MANIFEST, JOURNAL))


def read_manifest(folder: str | os.PathLike) -> dict[str, Any] | None:
    """The manifest of ``folder`` (``{"files": [...], "run_id": ..., "complete": ...}``) or
    None when there is none or it is not one mobman wrote: a link, a FIFO, a device, larger
    than :data:`MAX_MANIFEST_BYTES`, nested, not JSON, listing more than
    :data:`MAX_MANIFEST_ENTRIES` entries or anything but exact names.
    """
    path = Path(folder) / MANIFEST
    try:
        if path.is_symlink():
            return None
        data = loads_json(read_regular(path, MAX_MANIFEST_BYTES))
    except (UnsafeFileError, ValueError, UnicodeDecodeError, RecursionError):
        return None
    files = data.get("files") if isinstance(data, dict) else None
    if not isinstance(files, list) or len(files) > MAX_MANIFEST_ENTRIES:
        return None
    names = [f.split("/", 1)[0] if isinstance(f, str) and f.endswith("/*") else f
             for f in files]  # a folder mobman wrote whole was once listed as "name/*"
    if data.get("mobman_run") == 1:  # an earlier format: its patterns match nothing now
        names = [f for f in names if not (isinstance(f, str) and any(c in f for c in "*?["))]
    if not all(_valid_name(f) for f in names):
        return None
    run_id = data.get("run_id")
    return {"files": sorted(set(names)), "run_id": run_id if isinstance(run_id, str) else None,
            "complete": data.get("complete") is True}


def _write_manifest(folder: Path, files: Iterable[str], run_id: str, complete: bool) -> None:
    write_new(folder / MANIFEST, json.dumps(
        {"mobman_run": 2, "run_id": run_id, "complete": complete,
         "files": sorted(set(files))}, indent=1).encode("utf-8"))


def add_to_manifest(folder: str | os.PathLike, names: Iterable[str]) -> bool:
    """List ``names`` in the manifest of the mobman run in ``folder`` (``mobman plot`` does,
    before writing them); False when ``folder`` holds no (valid) manifest.
    """
    folder = Path(folder)
    manifest = read_manifest(folder)
    if manifest is None:
        return False
    names = list(names)
    if not all(_valid_name(n) for n in names):
        raise MobmanError(f"{folder}: not names mobman writes: {names!r}")
    _write_manifest(folder, [*manifest["files"], *names], manifest["run_id"] or _token(),
                    manifest["complete"])
    return True


def _token() -> str:
    return secrets.token_hex(8)


# ---------------------------------------------------------------------------- lock, swap
def _lock(path: Path) -> int:
    """An exclusive, non-blocking ``flock`` on the directory ``path``; its descriptor."""
    import fcntl

    for _ in range(5):
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise MobmanError(f"--out {path}: another mobman run is writing this folder; "
                                  "wait for it or choose another folder") from None
            raise
        st, now = os.fstat(fd), os.stat(path)
        if (st.st_dev, st.st_ino) == (now.st_dev, now.st_ino):
            return fd
        os.close(fd)  # swapped by another run meanwhile: lock the folder now there
    raise MobmanError(f"--out {path}: the folder keeps being replaced; another run writes it")


def _exchange(a: Path, b: Path) -> bool:
    """Swap the folders ``a`` and ``b`` atomically (``renameat2(RENAME_EXCHANGE)``); False
    when the system cannot.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), os.fspath(a), None, os.fspath(b))


def _swap(staging: Path, target: Path) -> None:
    """``staging`` becomes ``target``; the previous ``target`` is left at ``staging``."""
    if _exchange(staging, target):
        return
    # two renames: a crash between them leaves target missing, recovered by the next run
    aside = staging.with_name(staging.name + ".swap")
    os.replace(target, aside)
    os.replace(staging, target)
    os.replace(aside, staging)


def _delete_run(folder: Path, note: list[str]) -> None:
    """Delete a mobman run folder: its listed entries, then the folder if it is empty (a
    file mobman did not write is kept, and said so).
    """
    manifest = read_manifest(folder)
    listed = set(manifest["files"]) if manifest else set()
    for entry in list(folder.iterdir()) if folder.is_dir() else []:
        if entry.name in listed or entry.name in (MANIFEST, JOURNAL) or entry.name.startswith(
                (STAGING, OLD)) or _is_temporary(entry.name):
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry, ignore_errors=True)
            else:
                with contextlib.suppress(FileNotFoundError):
                    entry.unlink()
    try:
        folder.rmdir()
    except FileNotFoundError:
        pass
    except OSError:
        note.append(f"kept {folder}: it holds files mobman did not write")


def _is_temporary(name: str) -> bool:
    """A temporary file of :func:`mobman.files.write_new` (left by a killed run)."""
    return name.startswith(".") and name.endswith(".tmp")


class RunFolder:
    """The output folder of one run, as a transaction (see the module docstring).

    Use: ``folder = RunFolder(DIR, force)`` (checks, lock, recovery of an interrupted
    replacement), ``stage = folder.open()`` (the folder the run writes), :meth:`note` each
    entry before writing it, then :meth:`commit` (swap the run in) or :meth:`abort`
    (nothing of the run is kept); :meth:`release` ends the lock either way.

    Raises:
        MobmanError: DIR is empty text, a file, locked by another run, or a non-empty folder
            that is not a mobman run (or holds files mobman did not write) and not ``force``.

    """

    def __init__(self, path: str | os.PathLike, force: bool = False) -> None:
        if not os.fspath(path).strip():
            raise MobmanError("--out: empty folder name")
        self.path = Path(path)
        self.force = force
        self.notes: list[str] = []  #: what the recovery of an interrupted replacement did
        self._written: set[str] = set()
        self._stage: Path | None = None
        self._created: list[Path] = []
        self._fd: int | None = None
        self.run_id = _token()
        p = self.path
        if p.is_symlink():
            raise MobmanError(f"--out {p}: is a symbolic link; mobman writes only real folders")
        if p.exists() and not p.is_dir():
            raise MobmanError(f"--out {p}: exists and is not a directory")
        if len(p.resolve().name) > NAME_MAX:
            raise MobmanError(f"--out {p}: the name is longer than {NAME_MAX} characters")
        missing = []
        for parent in [p, *p.parents]:
            if parent.exists():
                break
            missing.append(parent)
        try:
            p.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise MobmanError(f"--out {p}: cannot create the directory ({exc.strerror})"
                              ) from None
        self._created = missing
        try:
            self._fd = _lock(p)
            self._recover()
            self._check()
        except BaseException:
            self.release()
            self._remove_created()
            raise

    # ------------------------------------------------------------------ checks
    def _sibling_prefix(self) -> str:
        return f".{self.path.resolve().name}{STAGING}"

    def _inside(self) -> bool:
        """Whether the run is built (and moved in) inside DIR rather than beside it."""
        p = self.path.resolve()
        cwd = Path.cwd().resolve()
        return (self.force or p == cwd or p in cwd.parents or os.path.ismount(p)
                or len(self._sibling_prefix()) + 16 > NAME_MAX
                or not os.access(p.parent, os.W_OK | os.X_OK))

    def _check(self) -> None:
        p = self.path
        entries = sorted(x.name for x in p.iterdir())
        entries = [e for e in entries if not e.startswith((STAGING, OLD))]
        self._previous = read_manifest(p)
        listed = set(self._previous["files"]) if self._previous else set()
        self._foreign = [e for e in entries if e not in (MANIFEST, JOURNAL)
                         and not _is_temporary(e) and e not in listed]
        if not entries or self.force:
            return
        if self._previous is None:
            raise MobmanError(
                f"--out {p}: the folder is not empty and holds no mobman run ({len(entries)} "
                f"entries, e.g. {entries[0]!r}); choose another folder or pass --force to "
                "write among its files")
        links = [e for e in entries if (p / e).is_symlink()]
        if links:
            raise MobmanError(f"--out {p}: holds symbolic links ({', '.join(links[:5])}); "
                              "mobman writes only files it creates: remove them")
        if self._foreign:
            raise MobmanError(f"--out {p}: holds a previous mobman run and files mobman did "
                              f"not write ({', '.join(self._foreign[:5])}); move them away or "
                              "pass --force")

    # ------------------------------------------------------------------ recovery
    def _recover(self) -> None:
        """Finish or undo a replacement a crash interrupted (we hold the lock)."""
        p = self.path.resolve()
        current = read_manifest(p)
        current_id = current["run_id"] if current else None
        prefix = self._sibling_prefix()
        siblings = [x for x in p.parent.iterdir() if x.name.startswith(prefix)] \
            if os.access(p.parent, os.R_OK) else []
        for leftover in siblings:
            base = leftover.name.removeprefix(prefix).removesuffix(".swap")
            if leftover.name.endswith(".swap"):  # a two-rename swap cut between its renames
                self._recover_half_swap(leftover, p)
                continue
            manifest = read_manifest(leftover)
            if manifest and base == current_id:
                _delete_run(leftover, self.notes)  # the run it replaced, not yet deleted
                self.notes.append(f"deleted the run {p} replaced before an interruption")
            elif manifest and manifest["complete"] and base == manifest["run_id"]:
                _swap(leftover, p)  # a complete run the crash kept from being swapped in
                _delete_run(leftover, self.notes)
                self.notes.append(f"swapped in the complete run that an interruption left in "
                                  f"{leftover.name}")
            else:
                _delete_run(leftover, self.notes)
                self.notes.append(f"removed the unfinished run {leftover.name} an interrupted "
                                  "process left beside the folder")
        for leftover in sorted(p.iterdir()):
            if leftover.name.startswith(STAGING):
                self._recover_inside(leftover, p)
        for leftover in sorted(p.iterdir()):
            if leftover.name.startswith(OLD):
                _delete_run(leftover, self.notes)
                self.notes.append(f"deleted the run replaced before an interruption "
                                  f"({leftover.name})")

    def _recover_half_swap(self, aside: Path, p: Path) -> None:
        staging = aside.with_name(aside.name.removesuffix(".swap"))
        entries = [x.name for x in p.iterdir()]
        if not entries:  # the target was moved aside, the new run not yet in
            p.rmdir()
            if staging.exists() and (read_manifest(staging) or {}).get("complete"):
                os.replace(staging, p)
                _delete_run(aside, self.notes)
            else:
                os.replace(aside, p)
            self.notes.append("finished a replacement an interruption cut in two")
        else:
            _delete_run(aside, self.notes)

    def _recover_inside(self, stage: Path, p: Path) -> None:
        journal = stage / JOURNAL
        manifest = read_manifest(stage)
        if not journal.exists() or manifest is None or not manifest["complete"]:
            shutil.rmtree(stage, ignore_errors=True)
            self.notes.append(f"removed the unfinished run {stage.name} an interrupted "
                              "process left in the folder")
            return
        token = stage.name.removeprefix(STAGING)
        self._move_in(stage, p / f"{OLD}{token}", read_manifest(p))
        self.notes.append(f"finished moving in the run {stage.name} an interruption cut short")

    # ------------------------------------------------------------------ the run
    def _direct(self) -> bool:
        """No previous run to protect (DIR was empty, or holds only files mobman did not
        write and ``force``): the run is written in DIR itself, its checkpoints visible there.
        """
        return self._previous is None

    def open(self) -> Path:
        """Create the (empty) folder the new run is written to; returns it."""
        p = self.path.resolve()
        if self._direct():
            self._stage = p
            self.note()
            return p
        if self._inside():
            stage = p / f"{STAGING}{self.run_id}"
        else:
            stage = p.parent / f"{self._sibling_prefix()}{self.run_id}"
        try:
            stage.mkdir()
        except OSError:
            if stage.parent == p:
                raise
            stage = p / f"{STAGING}{self.run_id}"  # the parent refused: build inside
            stage.mkdir()
        self._stage = stage
        self.note()
        return stage

    @property
    def stage(self) -> Path | None:
        """The folder the new run is written to (None before :meth:`open`)."""
        return self._stage

    def note(self, *names: str) -> None:
        """Record entries mobman writes (exact top-level names) and rewrite the manifest
        (before writing them: a crash leaves nothing unlisted).
        """
        if self._stage is None:
            raise MobmanError("RunFolder.note before open")
        for name in names:
            if name in self._written:
                continue
            if not _valid_name(name):
                raise MobmanError(f"not a name mobman writes in a run folder: {name!r}")
            target = self.path / name
            if (self.force and name in self._foreign and os.path.lexists(target)
                    and not target.is_symlink()):  # a planted link is replaced, not followed
                raise MobmanError(f"--out {self.path}: {name!r} is a file mobman did not "
                                  "write; --force writes among such files, never over them")
        self._written.update(names)
        _write_manifest(self._stage, self._written, self.run_id, False)

    def log_folder(self) -> Path | None:
        """Where a failed run's ``error.log`` goes: the new run's folder once it is open."""
        return self._stage

    def fail(self, error: BaseException) -> Path:
        """The run failed with ``error``. With results written (``summary.json``), they are
        kept: the error recorded in the summary, ``error.log`` listed, the run swapped in as
        an incomplete run; without, nothing is kept. Returns where the run is (or DIR).
        """
        stage = self._stage
        if stage is None or not (stage / "summary.json").exists():
            self.abort()
            return self.path
        with contextlib.suppress(OSError, ValueError, MobmanError):
            if (stage / "error.log").exists():
                self.note("error.log")
            summary = stage / "summary.json"
            data = loads_json(read_regular(summary, 1 << 28))
            data.update(completed=False, error=" ".join(str(error).split()))
            write_new(summary, json.dumps(data, indent=2).encode("utf-8"))
        self.commit()
        return self.path

    def abort(self) -> None:
        """Nothing of the new run is kept; DIR is as it was (a DIR mobman created goes)."""
        stage = self._stage
        if stage is not None and stage == self.path.resolve():
            for name in [*self._written, MANIFEST]:
                entry = stage / name
                if entry.is_dir() and not entry.is_symlink():
                    shutil.rmtree(entry, ignore_errors=True)
                else:
                    with contextlib.suppress(FileNotFoundError):
                        entry.unlink()
        elif stage is not None:
            shutil.rmtree(stage, ignore_errors=True)
        self._stage = None
        self.release()
        self._remove_created()

    def commit(self) -> None:
        """Swap the new run in for whatever DIR held (see the module docstring)."""
        stage = self._stage
        if stage is None:
            raise MobmanError("RunFolder.commit before open")
        p = self.path.resolve()
        _write_manifest(stage, self._written, self.run_id, True)
        if stage == p:
            pass  # written in place: complete now
        elif stage.parent == p:
            write_new(stage / JOURNAL, b"1")
            self._move_in(stage, p / f"{OLD}{self.run_id}", self._previous)
        else:
            try:
                _swap(stage, p)
            except OSError as exc:
                if exc.errno not in (errno.EBUSY, errno.EXDEV, errno.EPERM, errno.EACCES,
                                     errno.EINVAL):
                    raise
                # DIR cannot be swapped (a mount point ismount does not see): move in
                inside = p / f"{STAGING}{self.run_id}"
                os.replace(stage, inside)
                self._stage = inside
                write_new(inside / JOURNAL, b"1")
                self._move_in(inside, p / f"{OLD}{self.run_id}", self._previous)
            else:
                _delete_run(stage, self.notes)
        self._stage = None
        self._created = []
        self.release()

    @staticmethod
    def _move_in(stage: Path, old: Path, previous: dict | None) -> None:
        """Inside DIR, journalled in ``stage/.mobman-commit`` so that a crash is finished by
        the next run: (1) the previous run's listed entries into ``old``, (2) the new run's
        entries out of ``stage``, the new manifest last, then ``old`` and ``stage`` deleted.
        """
        p = stage.parent
        journal = stage / JOURNAL
        phase = journal.read_text(encoding="utf-8", errors="replace").strip() \
            if journal.exists() else "1"
        old.mkdir(exist_ok=True)
        if phase != "2":
            for name in (previous or {}).get("files", []):
                if os.path.lexists(p / name):
                    os.replace(p / name, old / name)
            write_new(journal, b"2")
        for entry in sorted(stage.iterdir()):
            if entry.name not in (MANIFEST, JOURNAL) and not _is_temporary(entry.name):
                if (p / entry.name).is_symlink():
                    (p / entry.name).unlink()  # a link planted under mobman's name
                os.replace(entry, p / entry.name)
        if (p / MANIFEST).is_symlink():
            (p / MANIFEST).unlink()
        os.replace(stage / MANIFEST, p / MANIFEST)
        shutil.rmtree(stage, ignore_errors=True)
        shutil.rmtree(old, ignore_errors=True)

    def release(self) -> None:
        """End the lock on DIR."""
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._fd)
            self._fd = None

    def _remove_created(self) -> None:
        for folder in self._created:  # innermost first, only if still empty
            with contextlib.suppress(OSError):
                folder.rmdir()
        self._created = []

    def close(self) -> None:
        """:meth:`commit` (the name of earlier versions)."""
        self.commit()


# ---------------------------------------------------------------------------- scenario.toml
def scenario_toml(data: Mapping[str, Any], base_dir: Path) -> str:
    """The resolved scenario as TOML text (relative URDF paths resolved against ``base_dir``),
    written by a TOML writer: every string (quotes, newlines, emoji, control characters) and
    number (``inf`` included) reads back as it was.
    """
    import tomli_w

    data = dict(data)
    robots = [_absolute_urdf(dict(r), base_dir) for r in data.pop("robots", [])]
    data["robots"] = robots
    try:
        body = tomli_w.dumps(_plain(data))
    except (TypeError, ValueError) as exc:
        raise MobmanError(f"scenario.toml: cannot write the scenario ({exc})") from None
    return "# the fully resolved scenario of this run (written by mobman)\n" + body


def _plain(v: Any) -> Any:
    """Tuples as lists, mappings as dicts, None (a default) left out: what TOML holds."""
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items() if x is not None}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def _absolute_urdf(robot: dict, base_dir: Path) -> dict:
    model = robot.get("model")
    if isinstance(model, Mapping) and isinstance(model.get("urdf"), str):
        urdf = model["urdf"]
        if not urdf.lstrip().startswith("<") and not os.path.isabs(urdf):
            robot["model"] = {**model, "urdf": str((base_dir / urdf).resolve())}
    return robot
