"""Exceptions raised on purpose by mobman; all derive from :class:`MobmanError`."""

from __future__ import annotations

from collections.abc import Iterable


class MobmanError(Exception):
    """Base class of every error mobman raises on purpose."""


class URDFError(MobmanError):
    """A robot description is malformed, unsafe or non-physical.

    Attributes:
        source: the file path (or ``"<string>"``) the description came from.
        problem: what is wrong, in words.

    """

    def __init__(self, source: str, problem: str) -> None:
        self.source = source
        self.problem = problem
        super().__init__(f"{source}: {problem}")


class RobotSpecError(MobmanError):
    """A robot specification (bundled name or dict) is invalid."""


class FrameNotFoundError(RobotSpecError):
    """A frame or joint name is not in the model; lists the names that exist."""

    def __init__(self, kind: str, name: str, available: list[str]) -> None:
        self.name = name
        self.available = available
        shown = ", ".join(available[:40]) + (" ..." if len(available) > 40 else "")
        super().__init__(f"no {kind} named {name!r}; available: {shown}")


class FormationError(MobmanError):
    """A formation (prism) is degenerate or its parameters are invalid."""


class ScenarioError(MobmanError):
    """A scenario file or value is invalid; ``field`` names the dotted key."""

    def __init__(self, field: str, problem: str, source: str | None = None) -> None:
        self.field = field
        self.problem = problem
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}[{field}] {problem}")


class SolverError(MobmanError):
    """A numerical solver (QP backend) failed or is unknown."""


class SimulationError(MobmanError):
    """The closed loop left its valid domain (non-finite state, breakdown)."""


class VizError(MobmanError):
    """The viewer could not be started or fed (bad address, missing meshes, ...)."""


class ControlError(MobmanError):
    """An input of the controller (time, measured state, laser scan) is invalid; the message
    names the argument and the robot.
    """


class ResourceError(MobmanError):
    """The operating system refused a file, a folder or memory (disk full, read-only, name
    too long, out of memory, ...); the message names the path and the cause.
    """


class InternalError(MobmanError):
    """An unexpected exception inside mobman (a bug); ``log_path`` holds its traceback."""

    def __init__(self, message: str, log_path: object) -> None:
        self.log_path = log_path
        super().__init__(message)


def did_you_mean(name: object, options: Iterable[str]) -> str:
    """``" (did you mean 'x'?)"`` for the closest of ``options`` to ``name``, else ``""``."""
    import difflib

    if not isinstance(name, str):
        return ""
    close = difflib.get_close_matches(name, list(options), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""
