"""DAQP's C interface, called directly: one workspace per QP, updated and solved in place.

``daqp.Model`` (the Python interface) converts every array it is given into a typed view and
returns a fresh solution, multipliers and a dict of statistics: on the few-variable QP of a
control step that costs about twenty times the solver's own work. The C functions it wraps
(``setup_daqp_main``, ``daqp_update_ldp``, ``daqp_solve``, exported by the same extension
module) take pointers to a problem, a workspace and a result; this module calls them through
:mod:`ctypes` on buffers allocated once, with the structures' layouts of the DAQP releases
listed in :data:`LAYOUTS` (from their C headers). Any other release is used through
``daqp.Model`` (:func:`direct_interface` returns None).
"""

from __future__ import annotations

import ctypes
import weakref
from importlib import metadata
from typing import Any

import numpy as np

#: DAQP releases whose C structures this module's definitions follow (their ``types.h`` and
#: ``api.h``), with the size of the workspace and the offset of its settings pointer [bytes]
LAYOUTS = {"0.11.0": (328, 224)}

_c_double_p = ctypes.POINTER(ctypes.c_double)
_c_int_p = ctypes.POINTER(ctypes.c_int)


class _Problem(ctypes.Structure):
    """``DAQPProblem``: ``min 0.5 x'Hx + f'x  s.t.  blower <= [x; A x] <= bupper``."""

    _fields_ = [("n", ctypes.c_int), ("m", ctypes.c_int), ("ms", ctypes.c_int),
                ("H", _c_double_p), ("f", _c_double_p), ("A", _c_double_p),
                ("bupper", _c_double_p), ("blower", _c_double_p), ("sense", _c_int_p),
                ("break_points", _c_int_p), ("nh", ctypes.c_int),
                ("problem_type", ctypes.c_int)]


class _Result(ctypes.Structure):
    """``DAQPResult``: the solution and multipliers are written where x and lam point."""

    _fields_ = [("x", _c_double_p), ("lam", _c_double_p), ("fval", ctypes.c_double),
                ("soft_slack", ctypes.c_double), ("exitflag", ctypes.c_int),
                ("iter", ctypes.c_int), ("nodes", ctypes.c_int),
                ("solve_time", ctypes.c_double), ("setup_time", ctypes.c_double)]


class _Settings(ctypes.Structure):
    """``DAQPSettings``."""

    _fields_ = [("primal_tol", ctypes.c_double), ("dual_tol", ctypes.c_double),
                ("zero_tol", ctypes.c_double), ("pivot_tol", ctypes.c_double),
                ("progress_tol", ctypes.c_double), ("cycle_tol", ctypes.c_int),
                ("iter_limit", ctypes.c_int), ("fval_bound", ctypes.c_double),
                ("eps_prox", ctypes.c_double), ("eta_prox", ctypes.c_double),
                ("rho_soft", ctypes.c_double), ("rel_subopt", ctypes.c_double),
                ("abs_subopt", ctypes.c_double), ("sing_tol", ctypes.c_double),
                ("refactor_tol", ctypes.c_double), ("time_limit", ctypes.c_double),
                ("w_soft", ctypes.c_double), ("eq_reduction", ctypes.c_int),
                ("presolve", ctypes.c_int)]


#: the update mask's bits (DAQP's ``DAQP_UPDATE_*``): the cost's factor, A, f, the bounds
UPDATE_RINV, UPDATE_M, UPDATE_V, UPDATE_D = 1, 2, 4, 8


def _library() -> Any | None:
    """The DAQP extension module as a C library, with the prototypes this module calls, or
    None for a release whose layouts are not in :data:`LAYOUTS`.
    """
    try:
        version = metadata.version("daqp")
    except metadata.PackageNotFoundError:
        return None
    if version not in LAYOUTS:
        return None
    import daqp

    lib = ctypes.CDLL(daqp.__file__)
    work = ctypes.c_void_p
    lib.allocate_daqp_settings.argtypes = [work]
    lib.allocate_daqp_settings.restype = None
    lib.setup_daqp_main.argtypes = [ctypes.POINTER(_Problem), work, _c_double_p, ctypes.c_int]
    lib.setup_daqp_main.restype = ctypes.c_int
    lib.daqp_update_ldp.argtypes = [ctypes.c_int, work, ctypes.POINTER(_Problem)]
    lib.daqp_update_ldp.restype = ctypes.c_int
    lib.daqp_solve.argtypes = [ctypes.POINTER(_Result), work]
    lib.daqp_solve.restype = None
    for name in ("free_daqp_workspace", "free_daqp_ldp"):
        getattr(lib, name).argtypes = [work]
        getattr(lib, name).restype = None
    lib.layout = LAYOUTS[version]
    # the per-step calls again, without prototypes: their arguments are ctypes objects built
    # once, passed as they are (a prototype converts each at every call)
    raw = ctypes.CDLL(daqp.__file__)
    lib.update_raw, lib.solve_raw = raw.daqp_update_ldp, raw.daqp_solve
    lib.update_raw.restype, lib.solve_raw.restype = ctypes.c_int, None
    return lib


_LIB: list[Any] = []


def direct_interface() -> Any | None:
    """The DAQP C library (loaded once), or None where only ``daqp.Model`` can be used."""
    if not _LIB:
        _LIB.append(_library())
    return _LIB[0]


def _free(lib: Any, work_buf: np.ndarray) -> None:
    """Free what DAQP allocated in the workspace (its settings, factors, working set)."""
    work = ctypes.c_void_p(work_buf.ctypes.data)
    lib.free_daqp_workspace(work)
    lib.free_daqp_ldp(work)


class DirectQP:
    """One QP in DAQP's C workspace: ``setup`` once, then ``update(mask)`` and ``solve()``
    on the same arrays, refilled in place by the caller.

    Args:
        lib: :func:`direct_interface`.
        H: cost matrix, (n, n) C-contiguous float64 (read at setup and when the mask has
            ``UPDATE_RINV``); f: cost vector, (n,).
        A: constraint rows, (m - n, n); bupper, blower: (m,) (the first n simple bounds);
        sense: (m,) int32 constraint types (5: equality).
        settings: DAQP settings by name (the ``daqp.Model.settings`` keys).

    Raises:
        RuntimeError: the setup failed (its exit flag in the message).

    """

    def __init__(self, lib: Any, H: np.ndarray, f: np.ndarray, A: np.ndarray,
                 bupper: np.ndarray, blower: np.ndarray, sense: np.ndarray,
                 settings: dict[str, Any]) -> None:
        size, settings_offset = lib.layout
        for arr, dtype in ((H, np.float64), (f, np.float64), (A, np.float64),
                           (bupper, np.float64), (blower, np.float64), (sense, np.int32)):
            if arr.dtype != dtype or not arr.flags.c_contiguous:
                raise ValueError("DAQP's arrays must be C-contiguous float64 (sense int32)")
        n, m = f.shape[0], bupper.shape[0]
        self._arrays = (H, f, A, bupper, blower, sense)  # kept alive: DAQP points into them
        self._work_buf = np.zeros(size, dtype=np.uint8)
        work = ctypes.c_void_p(self._work_buf.ctypes.data)
        lib.allocate_daqp_settings(work)
        s_ptr = ctypes.c_void_p.from_address(self._work_buf.ctypes.data + settings_offset).value
        self._settings = _Settings.from_address(s_ptr)
        names = {name for name, _ in _Settings._fields_}
        for key, value in settings.items():
            if key not in names:
                raise ValueError(f"daqp: unknown setting {key!r}")
            setattr(self._settings, key, value)
        qp = self._qp = _Problem(
            n, m, m - A.shape[0], H.ctypes.data_as(_c_double_p), f.ctypes.data_as(_c_double_p),
            A.ctypes.data_as(_c_double_p), bupper.ctypes.data_as(_c_double_p),
            blower.ctypes.data_as(_c_double_p), sense.ctypes.data_as(_c_int_p), None, 0, 0,
        )
        setup_time = ctypes.c_double(0.0)
        flag = lib.setup_daqp_main(ctypes.byref(qp), work, ctypes.byref(setup_time), 0)
        # freed with this object (the settings with the workspace; the buffer outlives it)
        weakref.finalize(self, _free, lib, self._work_buf)
        if flag < 0:
            raise RuntimeError(f"daqp: setup failed with exit flag {flag}")
        self.x = np.zeros(n)
        self.lam = np.zeros(m)
        self._res = _Result(self.x.ctypes.data_as(_c_double_p),
                            self.lam.ctypes.data_as(_c_double_p), 0.0, 0.0, 0, 0, 0, 0.0, 0.0)
        # the calls' arguments, built once
        self._update_args = (work, ctypes.pointer(qp))
        self._solve_args = (ctypes.pointer(self._res), work)
        self._update = lib.update_raw
        self._solve = lib.solve_raw

    def solve(self, mask: int) -> int:
        """Refresh what ``mask`` names from the arrays and solve; returns DAQP's exit flag
        (>= 1: solved; the solution in :attr:`x`, the multipliers in :attr:`lam`, both
        overwritten by the next solve).
        """
        self._update(mask, *self._update_args)  # a failed update: solve says so (its flag)
        self._solve(*self._solve_args)
        return self._res.exitflag

    def addresses(self) -> np.ndarray:
        """What a compiled kernel needs to update and solve this QP itself
        (:func:`mobman.control.kinematic.backends.daqp.fill_and_solve`), int64: the addresses of
        ``daqp_update_ldp`` and ``daqp_solve``, of the workspace, the problem and the result,
        and of the result's exit flag (valid while this object lives).
        """
        res = ctypes.addressof(self._res)
        return np.array([ctypes.cast(self._update, ctypes.c_void_p).value,
                         ctypes.cast(self._solve, ctypes.c_void_p).value,
                         self._work_buf.ctypes.data, ctypes.addressof(self._qp), res,
                         res + _Result.exitflag.offset], dtype=np.int64)

    def point_cost_at(self, H: np.ndarray, f: np.ndarray) -> None:
        """Read the cost from ``H`` and ``f`` from the next update on (C-contiguous float64,
        of the setup's shapes; kept alive by this object).
        """
        if not (H.dtype == np.float64 and f.dtype == np.float64 and H.flags.c_contiguous
                and f.flags.c_contiguous and H.shape == self._arrays[0].shape
                and f.shape == self._arrays[1].shape):
            raise ValueError("DAQP's cost must keep the setup's shapes, C-contiguous float64")
        self._arrays = (H, f, *self._arrays[2:])
        self._qp.H = H.ctypes.data_as(_c_double_p)
        self._qp.f = f.ctypes.data_as(_c_double_p)
