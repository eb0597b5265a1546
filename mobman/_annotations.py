"""Evaluated field types and field docstrings for mobman's NamedTuples."""

from __future__ import annotations

import inspect
import re
import typing

_T = typing.TypeVar("_T", bound=type)


def resolved_fields(cls: _T) -> _T:
    """Class decorator: give a ``typing.NamedTuple``'s constructor its fields' evaluated types.

    In a module with ``from __future__ import annotations``, ``typing.NamedTuple`` gives the
    generated ``__new__`` its fields' annotations as ``ForwardRef`` strings, and ``__new__``
    belongs to no module (its ``__module__`` is ``namedtuple_<name>``), so nothing can resolve
    them: ``inspect.signature``, ``help()`` and pdoc show ``ForwardRef('np.ndarray')`` and
    pdoc warns (mitmproxy/pdoc issue 765). The types are evaluated once, in the class's module,
    when the class is made: every name a field uses must be defined above the class.

    Each field's docstring (``help()``, API references) becomes its entry in the class
    docstring's Google-style ``Attributes:`` section, instead of "Alias for field number N".
    """
    cls.__new__.__annotations__ = typing.get_type_hints(cls)
    fields = getattr(cls, "_fields", ())
    for names, text in section_entries(inspect.getdoc(cls) or ""):
        for name in names:
            if name in fields:
                getattr(cls, name).__doc__ = text
    return cls


_ENTRY = re.compile(r"^(\*{0,2}[A-Za-z_]\w*(?:\s*,\s*[A-Za-z_]\w*)*)\s*(?:\([^)]*\))?:\s*(.*)$")


def section_entries(doc: str, section: str = "Attributes") -> list[tuple[list[str], str]]:
    """(names, text) of every entry of a Google-style docstring section (``Attributes:``,
    ``Args:``; ``a, b: text`` names both), continuation lines joined.
    """
    lines = (doc or "").splitlines()
    out: list[tuple[list[str], str]] = []
    inside, base = False, 0
    for line in lines:
        stripped = line.strip()
        indent = len(line) - len(line.lstrip())
        if not inside:
            if stripped == f"{section}:":
                inside, base = True, indent
            continue
        if not stripped:
            continue
        if indent <= base:
            break
        m = _ENTRY.match(stripped) if indent == base + 4 else None
        if m:
            out.append(([n.strip() for n in m.group(1).split(",")], m.group(2)))
        elif out:
            out[-1] = (out[-1][0], f"{out[-1][1]} {stripped}")
    return out
