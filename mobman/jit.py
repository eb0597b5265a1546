"""Compiled kernels: how mobman uses Numba, in one place.

The inner loop (a control step for every robot, a plant tick at 1 kHz) is small-matrix algebra
around Pinocchio's calls; written with NumPy its cost is the number of calls (a few us each),
not the flops. The layers therefore keep their NumPy-free arithmetic in ``@jit`` kernels: plain
loops compiled once by Numba (to machine code, cached on disk next to the module or in the user
cache), called with preallocated arrays. IEEE semantics are kept (no fast-math): the kernels
compute the same quantities as the reference NumPy formulation up to round-off.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

import numba
from numba.core import event

F = TypeVar("F", bound=Callable)

#: Time spent compiling Numba kernels in this process (cache loads are not counted).
_COMPILE_TIMER = event.TimingListener()
event.register("numba:compile", _COMPILE_TIMER)


def jit(fn: F) -> F:
    """Compile ``fn`` with Numba in nopython mode (cached; NumPy's error model: 1/0 = inf)."""
    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)


def compile_seconds() -> float:
    """Wall time [s] this process has spent so far compiling kernels (a first run after an
    install or an edit compiles them, later runs load them from the cache).
    """
    return _COMPILE_TIMER.duration if _COMPILE_TIMER.done else 0.0


@jit
def _noop(x: float) -> float:
    return x


def initialize() -> None:
    """Start Numba's code generator now (~0.3 s, once per process) rather than inside the
    first timed control step; :class:`mobman.world.simulation.Simulation` calls it when built.
    """
    _noop(0.0)
