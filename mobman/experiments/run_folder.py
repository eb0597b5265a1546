"""The run folder of ``mobman run --out DIR``: never a mixture of two runs, never a user's file
deleted, and the resolved scenario written next to the results.

- An absent or empty DIR is used as it is. A DIR holding a previous mobman run (its manifest,
  ``.mobman-run.json``, lists the files mobman wrote) is replaced as a whole: the old run is moved
  aside (``.DIR.previous-<pid>``) before anything is written, so that a crash leaves the new run's
  checkpoints in DIR and the old run beside it, never a mixture; the old run is deleted when the
  new one is complete. A previous run folder holding files mobman did not write, or any other
  non-empty folder, is refused unless ``force`` (the new files are then written among the old
  ones, and nothing else is touched).
- ``scenario.toml``: the fully resolved scenario (overrides applied, defaults filled, relative
  URDF paths made absolute): ``mobman run DIR/scenario.toml`` runs the same experiment.
"""

from __future__ import annotations

import contextlib
import fnmatch
import json
import os
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mobman.errors import MobmanError
from mobman.files import loads_json, read_regular, write_new

__all__ = ["MANIFEST", "RunFolder", "scenario_toml"]

#: the file that marks a folder as a mobman run and lists what mobman wrote there
MANIFEST = ".mobman-run.json"


class RunFolder:
    """The output folder of one run (see the module docstring).

    Args:
        path: DIR.
        force: write into a non-empty folder that is not a (clean) mobman run.

    Raises:
        MobmanError: DIR is a file, or a non-empty folder that is not a mobman run (or holds
            files mobman did not write) and not ``force``.

    """

    def __init__(self, path: str | os.PathLike, force: bool = False) -> None:
        self.path = Path(path)
        self._previous: Path | None = None
        self._written: set[str] = set()
        self._opened = False
        p = self.path
        if p.exists() and not p.is_dir():
            raise MobmanError(f"--out {p}: exists and is not a directory")
        entries = sorted(x.name for x in p.iterdir()) if p.is_dir() else []
        self._replace = False
        if entries and not force:
            listed = _manifest_files(p)
            if listed is None:
                raise MobmanError(
                    f"--out {p}: the folder is not empty and holds no mobman run ({len(entries)} "
                    f"entries, e.g. {entries[0]!r}); choose another folder or pass --force to "
                    "write among its files"
                )
            foreign = [e for e in entries if e != MANIFEST and not _is_temporary(e)
                       and not any(fnmatch.fnmatchcase(e, pat) for pat in listed)]
            links = [e for e in entries if (p / e).is_symlink()]
            if links:
                raise MobmanError(
                    f"--out {p}: holds symbolic links ({', '.join(links[:5])}); mobman writes "
                    "only files it creates: remove them"
                )
            if foreign:
                raise MobmanError(
                    f"--out {p}: holds a previous mobman run and files mobman did not write "
                    f"({', '.join(foreign[:5])}); move them away or pass --force"
                )
            self._replace = True

    def open(self) -> Path:
        """Make DIR ready for writing (the previous run moved aside); returns it."""
        p = self.path
        if self._replace:
            aside = p.parent / f".{p.name}.previous-{os.getpid()}"
            if aside.exists():
                shutil.rmtree(aside)
            os.replace(p, aside)
            self._previous = aside
        try:
            p.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise MobmanError(f"--out {p}: cannot create the directory ({exc.strerror})") from None
        self._opened = True
        self.note()
        return p

    def note(self, *names: str) -> None:
        """Record files mobman writes in DIR (relative names or ``*.png``-like patterns) and
        rewrite the manifest (before writing them: a crash leaves nothing unlisted).
        """
        self._written.update(names)
        write_new(self.path / MANIFEST, json.dumps(
            {"mobman_run": 1, "files": sorted(self._written)}, indent=1).encode("utf-8"))

    def log_folder(self) -> Path | None:
        """Where a failed run's ``error.log`` goes: DIR once it is open, else None."""
        return self.path if self._opened else None

    def fail(self, error: BaseException) -> None:
        """The run failed with ``error``: list its ``error.log`` and record the error in the
        summary written so far (the folder stays a consistent, incomplete run).
        """
        if not self._opened:
            return
        with contextlib.suppress(OSError, ValueError, MobmanError):
            if (self.path / "error.log").exists():
                self.note("error.log")
            summary = self.path / "summary.json"
            if summary.exists():
                data = loads_json(read_regular(summary, 1 << 28))
                data.update(completed=False, error=" ".join(str(error).split()))
                write_new(summary, json.dumps(data, indent=2).encode("utf-8"))

    def close(self) -> None:
        """The new run is complete: delete the previous one."""
        if self._previous is not None and self._previous.exists():
            shutil.rmtree(self._previous)
        self._previous = None


def _is_temporary(name: str) -> bool:
    """A temporary file of :func:`mobman.files.write_new` (left by a killed run)."""
    return name.startswith(".") and name.endswith(".tmp")


def _manifest_files(folder: Path) -> set[str] | None:
    """The top-level entries (names or patterns) a mobman run wrote in ``folder``, or None if
    it is none.
    """
    try:
        data = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    files = data.get("files") if isinstance(data, dict) else None
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        return None
    return {f.split("/", 1)[0] for f in files}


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
