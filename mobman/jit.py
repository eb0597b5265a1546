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
from llvmlite import ir
from numba.core import event, types
from numba.extending import intrinsic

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


# ---------------------------------------------------------------------------- C calls
# A kernel calls a C function by its address (an int64 argument, e.g. from ``ctypes``), so that
# the call needs no Python and the kernel stays cacheable (no address is compiled in).
@intrinsic
def call_c_int(typingctx, address, a, b, c):  # noqa: ARG001 - Numba's intrinsic signature
    """``int f(int a, void *b, void *c)`` at ``address`` (all four int64): its result."""
    sig = types.int32(address, a, b, c)

    def codegen(context, builder, signature, args):
        i8p = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.IntType(32), [ir.IntType(32), i8p, i8p])
        fn = builder.inttoptr(args[0], fnty.as_pointer())
        return builder.call(fn, [builder.trunc(args[1], ir.IntType(32)),
                                 builder.inttoptr(args[2], i8p),
                                 builder.inttoptr(args[3], i8p)])

    return sig, codegen


@intrinsic
def call_c_void(typingctx, address, a, b):  # noqa: ARG001 - Numba's intrinsic signature
    """``void f(void *a, void *b)`` at ``address`` (all three int64)."""
    sig = types.none(address, a, b)

    def codegen(context, builder, signature, args):
        i8p = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [i8p, i8p])
        fn = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(fn, [builder.inttoptr(args[1], i8p), builder.inttoptr(args[2], i8p)])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def load_int32(typingctx, address):  # noqa: ARG001 - Numba's intrinsic signature
    """The C ``int`` stored at ``address`` (int64)."""
    sig = types.int32(address)

    def codegen(context, builder, signature, args):
        ptr = builder.inttoptr(args[0], ir.IntType(32).as_pointer())
        return builder.load(ptr)

    return sig, codegen


def compiled_entry(kernel: Callable, *args: object) -> Callable:
    """The compiled entry point of ``kernel`` for the Numba types of ``args`` (compiled, or
    loaded from the cache, now if need be).

    Calling it skips Numba's type dispatch and argument checks (about a third of a small
    kernel's call): only for a caller whose arguments always have exactly those types, e.g.
    buffers made once, arrays a library call returns for a fixed model, floats made with
    ``float``. Any other argument is undefined behaviour.
    """
    sig = tuple(numba.typeof(a) for a in args)
    found = kernel.overloads.get(sig)
    if found is None:
        kernel.compile(sig)
        found = kernel.overloads[sig]
    return found.entry_point
