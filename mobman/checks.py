"""Validation of user-supplied numbers: errors name the field (ScenarioError)."""

from __future__ import annotations

import math
import numbers
from types import MethodType
from typing import Any

import numpy as np

from mobman.errors import MobmanError, ScenarioError


def finite(field: str, value: Any) -> float:
    """``value`` as a finite float (bools are refused)."""
    if isinstance(value, bool):
        raise ScenarioError(field, f"must be a number, got {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ScenarioError(field, f"must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise ScenarioError(field, f"must be finite, got {value!r}")
    return number


def positive(field: str, value: Any, allow_zero: bool = False) -> float:
    """``value`` as a finite float > 0 (>= 0 with ``allow_zero``)."""
    number = finite(field, value)
    if number < 0.0 or (number == 0.0 and not allow_zero):
        raise ScenarioError(
            field, f"must be {'non-negative' if allow_zero else 'positive'}, got {value!r}"
        )
    return number


def real_positive(field: str, value: Any, allow_zero: bool = False) -> float:
    """:func:`positive` for a value that must already be a real number: text, bools and other
    types are refused rather than converted.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ScenarioError(field, f"must be a number, got {value!r}")
    return positive(field, value, allow_zero)


def positive_array(field: str, value: Any, shape: int | tuple[int, ...]) -> np.ndarray:
    """``value`` (a number or an array) broadcast to ``shape``, finite and > 0; a copy."""
    try:
        a = np.broadcast_to(np.asarray(value, dtype=float), shape).copy()
    except (TypeError, ValueError):
        raise ScenarioError(
            field, f"expected a number or an array of shape {shape}, got {value!r}"
        ) from None
    if not np.all(np.isfinite(a)) or np.any(a <= 0.0):
        raise ScenarioError(field, f"must be positive and finite, got {value!r}")
    return a


def finite_array(field: str, value: Any, shape: tuple[int | None, ...]) -> np.ndarray:
    """``value`` as a finite float array of the given shape (None: any length)."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ScenarioError(field, f"must be an array of numbers, got {value!r}") from None
    if a.ndim != len(shape) or any(
        s is not None and s != d for s, d in zip(shape, a.shape, strict=True)
    ):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise ScenarioError(field, f"must have shape {want}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ScenarioError(field, "must be finite")
    return a


#: float64, the dtype every kernel argument has (``a.dtype is F64`` is the cheap test)
F64 = np.dtype(np.float64)


_ALL_REAL = object()


def first_non_real(value: Any) -> Any:
    """The first element of ``value`` (a number, or a nested list / tuple / array) that is not
    a real number: a bool, text, bytes, a date, a complex number, None, any other object; or
    ``_ALL_REAL`` when there is none. A NumPy array is judged by its dtype (integers and
    floats only), a list element by element (``[True, 1.0]`` would become a float array).
    """
    stack = [value]
    while stack:
        x = stack.pop()
        if isinstance(x, np.ndarray):
            if x.dtype.kind not in "fiu":
                return x.flat[0] if x.size else x
            continue
        if isinstance(x, (list, tuple)):
            stack.extend(reversed(x))
            continue
        if isinstance(x, (bool, np.bool_)) or not isinstance(x, numbers.Real):
            return x
    return _ALL_REAL


def as_float64(value: Any, n: int, name: str, error: type[MobmanError] = MobmanError,
               numbers_only: bool = False) -> np.ndarray:
    """``value`` converted to a contiguous float64 array (any shape: callers check theirs).

    Complex values are refused (not silently truncated); with ``numbers_only`` so are booleans,
    text and dates. The messages start with ``name`` and say ``n`` numbers were expected.
    """
    try:
        kind = np.asarray(value).dtype.kind
    except (TypeError, ValueError):  # ragged nesting, ...
        kind = "O"
    if kind == "c":
        raise error(f"{name} must be {n} real numbers, got complex values")
    if numbers_only:
        bad = first_non_real(value)
        if bad is not _ALL_REAL:
            raise error(f"{name} must be {n} real numbers, got {bad!r} in {value!r}"[:400])
    try:
        return np.ascontiguousarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise error(f"{name} must be {n} numbers, got {value!r}") from None


def kernel_vector(value: Any, n: int, name: str, error: type[MobmanError] = MobmanError
                  ) -> np.ndarray:
    """``value`` as the 1-D float64 array of length n a compiled kernel may index blindly.

    The kernels do not check bounds: every public entry point passes its vectors through
    here (a no-op for a correct array; hot paths test
    ``type(a) is np.ndarray and a.dtype is F64 and a.shape == (n,)`` inline first) so that a
    wrong length is an ``error`` naming ``name``, not a read or write past a buffer's end.
    """
    if type(value) is np.ndarray and value.dtype is F64 and value.shape == (n,):
        return value
    a = as_float64(value, n, name, error)
    if a.shape != (n,):
        raise error(f"{name} must have shape ({n},), got {a.shape}")
    return a


def own_method(obj: Any, method: Any, func: Any) -> bool:
    """Whether ``method`` (what ``obj.name`` gives) is ``func`` bound to ``obj``: the method
    neither replaced on the instance nor on its class. The fused fast paths test their layers
    with it; reading the instance's ``__dict__`` instead would turn every later attribute
    read of the object into the interpreter's slow lookup.
    """
    return type(method) is MethodType and method.__func__ is func and method.__self__ is obj
