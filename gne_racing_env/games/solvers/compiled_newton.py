"""The semismooth Newton and interior-point loops in C, for MCPs whose ``F`` and Newton matrix are compiled.

:func:`~.semismooth_newton.semismooth_newton` calls compiled code three times per iteration
(the residual with its Fischer-Burmeister values, the Newton matrix, the sparse QR) and runs
its bookkeeping in Python between them. On the two-car racing game's warm continuation solves
(3.9 iterations each) that Python, with the wrappers around the calls, was about a third of a
solve. :class:`CompiledNewton` runs the loop itself in C (``newton_loop.c``): one call per solve,
calling the MCP's compiled library through function pointers and the QR of its Newton pattern,
compiled with the loop (one small library per pattern, cached like the others,
:mod:`~gne_racing_env.games.jit`).

The C loop is the Python loop's main path with the same evaluations, tests and limits; where
the Python loop would take a rare branch (the regularization ladder of a failed QR, the
Levenberg-Marquardt direction) it hands the current point back and the Python loop goes on
from there (see ``newton_loop.c``). :meth:`CompiledNewton.run_interior` does the same for
:func:`~.interior_point.interior_point`'s loop (the same arithmetic element by element: the
same iterates). ``GNE_RACING_NEWTON_LOOP=off`` keeps both loops in Python.
"""
from __future__ import annotations

import ctypes
import os
import time
from pathlib import Path

import numpy as np

from ..jit import BackgroundCompile, cached_library
from .base import DIVERGENCE_BOUND, Limits
from .linalg import _CasadiQR

#: The hand-written loop, appended to CasADi's code of the pattern's QR solve.
SOURCE = (Path(__file__).with_name("newton_loop.c")).read_text()
#: The loop's compiler flags.
FLAGS = ("-O2",)
#: ``ssn_solve``'s return codes (``newton_loop.c``), as MCP statuses; ``None``: hand back.
STATUSES = ("solved", "max_iterations", "time_limit", "stalled", "stalled", "stalled", "stalled",
            "diverged", "nonfinite", None)
_SLOTS = 16  # newton_loop.c's SSN_SLOTS

_dp = ctypes.POINTER(ctypes.c_double)
_ip = ctypes.POINTER(ctypes.c_longlong)


class _Problem(ctypes.Structure):
    """``ssn_problem`` of ``newton_loop.c``."""

    _fields_ = [("n", ctypes.c_longlong), ("nnz", ctypes.c_longlong), ("lb", _dp), ("ub", _dp), ("theta", _dp),
                ("fb", ctypes.c_void_p), ("jac", ctypes.c_void_p),
                ("fb_iw", _ip), ("jac_iw", _ip), ("qr_iw", _ip), ("fb_w", _dp), ("jac_w", _dp), ("qr_w", _dp),
                ("colptr", _ip), ("row", _ip), ("nzmap", _ip), ("perm", _ip),
                ("tol", ctypes.c_double), ("armijo", ctypes.c_double), ("rho", ctypes.c_double),
                ("power", ctypes.c_double), ("min_step", ctypes.c_double), ("divergence", ctypes.c_double),
                ("memory", ctypes.c_longlong), ("patience", ctypes.c_longlong), ("max_iter", ctypes.c_longlong),
                ("stage_iter", ctypes.c_longlong),
                ("time_limit", ctypes.c_double), ("start", ctypes.c_double), ("last", ctypes.c_double),
                ("longest", ctypes.c_double), ("work", _dp), ("iterations", ctypes.c_longlong)]


class _IPState(ctypes.Structure):
    """``ip_state`` of ``newton_loop.c``."""

    _fields_ = [("eps", ctypes.c_double), ("tau", ctypes.c_double), ("eta", ctypes.c_double),
                ("loosening", ctypes.c_double), ("stall_divergence", ctypes.c_double), ("best", ctypes.c_double),
                ("max_inner", ctypes.c_longlong), ("inner", ctypes.c_longlong), ("since_best", ctypes.c_longlong),
                ("patience", ctypes.c_longlong), ("cut", _dp), ("w", _dp), ("work", _dp)]


#: ``ip_solve``'s return codes, as MCP statuses; ``None``: hand back.
IP_STATUSES = ("solved", "max_iterations", "time_limit", "stalled", "diverged", "nonfinite", "diverged", None)


def compiled_for(fun, lb: np.ndarray, ub: np.ndarray) -> "CompiledNewton | None":
    """``fun``'s compiled loop if it has one and ``lb, ub`` are its MCP's own bounds, else ``None``."""
    compiled = getattr(fun, "compiled_newton", None)
    if compiled is None:
        return None
    own_lb, own_ub = fun.bounds
    return compiled if np.array_equal(own_lb, lb) and np.array_equal(own_ub, ub) else None


def enabled() -> bool:
    """Whether MCPs use the compiled loop (``GNE_RACING_NEWTON_LOOP``, default on)."""
    return os.environ.get("GNE_RACING_NEWTON_LOOP", "on").strip().lower() != "off"


def loop_functions(qr: _CasadiQR) -> list:
    """The CasADi functions compiled with the loop: the QR solve of one pattern, as ``ssn_qr``."""
    return [qr.function("ssn_qr")]


def build_now(qr: _CasadiQR) -> Path | None:
    """The loop library of ``qr``'s pattern, compiled now if not cached (``None``: no safe cache)."""
    return cached_library(loop_functions(qr), "newton_loop", FLAGS, SOURCE)


def build_in_background(qr: _CasadiQR) -> BackgroundCompile:
    """The loop library of ``qr``'s pattern, compiled in a detached process (:class:`BackgroundCompile`)."""
    return BackgroundCompile(loop_functions(qr), "newton_loop", FLAGS, SOURCE)


def _pointer(array: np.ndarray, kind):
    return array.ctypes.data_as(kind)


class CompiledNewton:
    """One MCP's compiled loop.

    Args:
        loop_library: the loop library of the MCP's Newton pattern (:func:`build_now`).
        mcp_library, fb_name, jac_name: the MCP's compiled library and its functions
            ``(z, theta) -> (F, Phi, da, db)`` and ``(z, theta, r, d) -> diag(r) J + diag(d)``.
        qr: the pattern's QR analysis (its permutation); ``indptr, indices``: the Newton
            matrix's CSC pattern (the diagonal included); ``lb, ub``: the MCP's bounds.

    Raises ``OSError`` if a library does not load and ``ValueError`` if a function needs more
    argument slots than the loop has. Not thread-safe (one set of buffers).
    """

    def __init__(self, loop_library: Path, mcp_library: Path, fb_name: str, jac_name: str, qr: _CasadiQR,
                 indptr: np.ndarray, indices: np.ndarray, n_theta: int, lb: np.ndarray, ub: np.ndarray):
        self._loop = ctypes.CDLL(str(loop_library))
        self._mcp = ctypes.CDLL(str(mcp_library))
        n, nnz = indptr.size - 1, indices.size
        self.n = n
        self._keep = []  # every buffer the struct points to

        def keep(array):
            self._keep.append(array)
            return array

        p = _Problem()
        p.n, p.nnz = n, nnz
        p.lb = _pointer(keep(np.ascontiguousarray(lb, dtype=float)), _dp)
        p.ub = _pointer(keep(np.ascontiguousarray(ub, dtype=float)), _dp)
        self._theta = keep(np.zeros(max(n_theta, 1)))
        p.theta = _pointer(self._theta, _dp)
        iws, ws = [], []
        for lib, name in ((self._mcp, fb_name), (self._mcp, jac_name), (self._loop, "ssn_qr")):
            sizes = [ctypes.c_longlong() for _ in range(4)]
            getattr(lib, f"{name}_work")(*[ctypes.byref(v) for v in sizes])
            if sizes[0].value > _SLOTS or sizes[1].value > _SLOTS:
                raise ValueError(f"{name} needs {sizes[0].value} / {sizes[1].value} argument slots, the loop has {_SLOTS}")
            iws.append(_pointer(keep(np.zeros(max(sizes[2].value, 1), dtype=np.int64)), _ip))
            ws.append(_pointer(keep(np.zeros(max(sizes[3].value, 1))), _dp))
        p.fb_iw, p.jac_iw, p.qr_iw = iws
        p.fb_w, p.jac_w, p.qr_w = ws
        p.fb = ctypes.cast(getattr(self._mcp, fb_name), ctypes.c_void_p)
        p.jac = ctypes.cast(getattr(self._mcp, jac_name), ctypes.c_void_p)
        for field, array in (("colptr", indptr), ("row", indices), ("nzmap", qr.nzmap), ("perm", qr.perm)):
            setattr(p, field, _pointer(keep(np.ascontiguousarray(array, dtype=np.int64)), _ip))
        p.work = _pointer(keep(np.zeros(14 * n + 2 * nnz)), _dp)
        p.divergence = DIVERGENCE_BOUND
        self._p = p
        self._z, self._F = np.zeros(n), np.zeros(n)
        self._solve = self._loop.ssn_solve
        self._solve.restype = ctypes.c_int
        self._solve.argtypes = [ctypes.POINTER(_Problem), _dp, _dp]
        self._zp, self._Fp = _pointer(self._z, _dp), _pointer(self._F, _dp)
        self._ip = _IPState()
        self._w = np.zeros(2 * n)
        self._ip.w = _pointer(self._w, _dp)
        self._ip.work = _pointer(keep(np.zeros(20 * n + 2 * nnz)), _dp)
        self._cut, self._cut_rate = np.zeros(0), None  # the interior point's tightening factors
        self._ip_solve = self._loop.ip_solve
        self._ip_solve.restype = ctypes.c_int
        self._ip_solve.argtypes = [ctypes.POINTER(_Problem), ctypes.POINTER(_IPState), _dp, _dp]

    def _limits_in(self, limits: Limits) -> float:
        """Copy the shared limits into the problem; returns the C clock's offset to ``perf_counter``."""
        p = self._p
        p.max_iter = limits.max_iter - limits.used
        offset = time.clock_gettime(time.CLOCK_MONOTONIC) - time.perf_counter()
        p.time_limit, p.start, p.last, p.longest = (limits.time_limit, limits.start + offset,
                                                    limits.last + offset, limits.longest)
        return offset

    def run_interior(self, z: np.ndarray, F: np.ndarray, w: np.ndarray, theta: np.ndarray, limits: Limits, *,
                     tol: float, eps: float, tau: float, eta: float, tightening: float, loosening: float,
                     max_inner: int, patience: int, stall_divergence: float, inner: int, best: float,
                     since_best: int) -> tuple:
        """The interior point's loop from its state ``(z, F, w, eps, inner, best, since_best)``
        (:func:`~.interior_point.interior_point`): ``(status, code, state)`` with the state reached
        (``status`` ``None``: continue in Python from it). ``limits`` is charged as in :meth:`run`."""
        p, s = self._p, self._ip
        self._theta[:theta.size] = theta
        self._z[:], self._F[:], self._w[:] = z, F, w
        if self._cut.size != max_inner + 1 or self._cut_rate != tightening:
            # scalar by scalar, as the Python loop computes them (numpy's vector exp may round differently)
            self._cut = np.array([0.0] + [1.0 - np.exp(-tightening * k) for k in range(1, max_inner + 1)])
            self._cut_rate = tightening
            s.cut = _pointer(self._cut, _dp)
        p.tol = tol
        s.eps, s.tau, s.eta, s.loosening, s.stall_divergence = eps, tau, eta, loosening, stall_divergence
        s.max_inner, s.inner, s.since_best, s.patience, s.best = max_inner, inner, since_best, patience, best
        offset = self._limits_in(limits)
        code = self._ip_solve(ctypes.byref(p), ctypes.byref(s), self._zp, self._Fp)
        limits.charge(p.iterations, p.last - offset, p.longest)
        state = (self._z.copy(), self._F.copy(), self._w.copy(), s.eps, s.inner, s.best, s.since_best)
        return IP_STATUSES[code], code, state

    def run(self, z0: np.ndarray, theta: np.ndarray, limits: Limits, *, tol: float, memory: int, armijo: float,
            rho: float, power: float, min_step: float, patience: int,
            stage_iter: int | None) -> tuple[str | None, int, np.ndarray, np.ndarray]:
        """Newton from ``z0`` at ``theta``: ``(status, code, z, F)`` (``status`` ``None``: continue in
        Python from ``z``; ``code``: ``ssn_solve``'s). ``limits`` is charged the iterations and
        the time, as the Python loop's :meth:`Limits.tick` would."""
        p = self._p
        self._theta[:theta.size] = theta
        self._z[:] = z0
        p.tol, p.armijo, p.rho, p.power, p.min_step = tol, armijo, rho, power, min_step
        p.memory, p.patience = memory, patience
        p.stage_iter = -1 if stage_iter is None else stage_iter
        offset = self._limits_in(limits)
        code = self._solve(ctypes.byref(p), self._zp, self._Fp)
        limits.charge(p.iterations, p.last - offset, p.longest)
        return STATUSES[code], code, self._z.copy(), self._F.copy()
