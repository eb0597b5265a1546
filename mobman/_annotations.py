"""Evaluated field types for the constructors of mobman's NamedTuples."""

from __future__ import annotations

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
    """
    cls.__new__.__annotations__ = typing.get_type_hints(cls)
    return cls
