"""What every MCP solver shares: the result type, the certificate measure, bound bookkeeping.

A box MCP is: find ``z`` with ``lb <= z <= ub`` such that, for every component ``j``,
``z_j = lb_j => F_j >= 0``, ``lb_j < z_j < ub_j => F_j = 0``, ``z_j = ub_j => F_j <= 0``.
Bounds may be infinite (``-inf``/``+inf``) and two-sided.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

#: Iterates beyond this inf-norm count as diverged (the signature of an infeasible problem).
DIVERGENCE_BOUND = 1e10


@dataclass
class MCPResult:
    """Outcome of an MCP solve.

    ``status`` is one of ``"solved"``, ``"max_iterations"``, ``"time_limit"``, ``"stalled"``
    (no progress possible: a local minimizer of the merit function or a singular system),
    ``"diverged"`` (iterates grew without bound while the residual did not fall: the
    signature of an MCP without solution, e.g. infeasible shared constraints; on nonconvex
    problems a poor start can produce it too, so it is not a proof),
    ``"nonfinite"`` (F returned NaN/inf where it had to be evaluated).
    ``residual`` is the natural residual ``||z - clip(z - F(z), lb, ub)||_inf`` at ``z``;
    ``solve_time`` is wall time in seconds. ``stages``: every stage a combined method
    (``solve_mcp(method="auto")``) ran, in order, as :class:`Stage` s (empty for a single method).
    """

    z: np.ndarray
    converged: bool
    status: str
    residual: float
    iterations: int
    solve_time: float
    method: str
    message: str = ""
    stages: tuple = ()


@dataclass(frozen=True)
class Stage:
    """One stage of a combined solve: ``method``, its ``status``, Newton ``iterations``,
    natural ``residual`` reached and wall ``seconds``."""

    method: str
    status: str
    iterations: int
    residual: float
    seconds: float


def natural_residual(z: np.ndarray, F: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> float:
    """``||z - clip(z - F, lb, ub)||_inf``; zero exactly at solutions of the MCP; inf if F is not finite."""
    if z.size == 0:
        return 0.0
    step = z - F
    np.maximum(step, lb, out=step)  # clip(z - F, lb, ub) with ufuncs only: the hot path
    np.minimum(step, ub, out=step)
    step -= z
    value = float(np.abs(step, out=step).max())
    return value if value < np.inf else float("inf")  # NaN and inf both count as inf


def check_bounds(lb, ub, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Broadcast bounds (``None`` = unbounded, scalars allowed) to float arrays of length ``n``.

    Raises ``ValueError`` on a wrong length, NaN, ``lb = +inf``, ``ub = -inf`` or ``lb > ub``.
    """
    lo = _as_bound(lb, n, -np.inf)
    hi = _as_bound(ub, n, np.inf)
    if lo.shape == hi.shape == (n,) and (lo <= hi).all() and lo.max(initial=-np.inf) < np.inf \
            and hi.min(initial=np.inf) > -np.inf:
        return lo, hi  # the common case in one pass (NaN fails lo <= hi); else say what is wrong
    for name, b in (("lb", lo), ("ub", hi)):
        if b.shape != (n,):
            raise ValueError(f"{name} must have {n} entries (one per MCP variable), got {b.size}")
        if np.isnan(b).any():
            raise ValueError(f"{name} contains NaN at index {int(np.flatnonzero(np.isnan(b))[0])}")
    if np.any(lo == np.inf) or np.any(hi == -np.inf):
        raise ValueError("lb must be < +inf and ub must be > -inf")
    bad = np.flatnonzero(lo > hi)
    if bad.size:
        j = int(bad[0])
        raise ValueError(f"lb > ub at index {j}: {lo[j]} > {hi[j]}")
    return lo, hi


def _as_bound(b, n: int, default: float) -> np.ndarray:
    if b is None:
        return np.full(n, default)
    arr = np.asarray(b, dtype=float)
    return np.full(n, float(arr)) if arr.ndim == 0 else arr.reshape(-1).copy()


def check_point(z, n: int, name: str = "z0") -> np.ndarray:
    """A finite float vector of length ``n`` (a copy), else ``ValueError``."""
    arr = np.asarray(z, dtype=float).reshape(-1).copy() if np.ndim(z) else np.asarray([z], dtype=float)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have {n} entries, got shape {np.shape(z)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf at index {int(np.flatnonzero(~np.isfinite(arr))[0])}")
    return arr


def checked_residual(fun, z: np.ndarray) -> np.ndarray:
    """``fun(z)`` as a float vector, ``ValueError`` unless it has ``z``'s shape (NaN is allowed:
    the solvers report it as a status)."""
    F = np.asarray(fun(z), dtype=float)
    if F.shape != z.shape:
        raise ValueError(f"F(z) must have shape {z.shape}, got {F.shape}")
    return F


class Limits:
    """Iteration and wall-clock budget of one solve (``time_limit`` in seconds), shared by
    every stage of a combined method: each Newton iteration calls :meth:`tick`.

    The time runs out when the next iteration, if it took as long as the longest one so far
    (:attr:`longest`, wall seconds, the work before the first one included), would end past
    the limit: a solve then stops before its limit instead of one iteration after it (measured
    with four cars on the exact collision rows, where a warm Newton iteration takes up to
    ~10 ms, stopping once the limit had passed overran a 0.1 s budget by up to 30 ms).
    """

    def __init__(self, max_iter: int, time_limit: float):
        if max_iter < 0:
            raise ValueError(f"max_iter must be >= 0, got {max_iter}")
        if not time_limit > 0:
            raise ValueError(f"time_limit must be > 0 seconds, got {time_limit}")
        self.max_iter = int(max_iter)
        self.time_limit = float(time_limit)
        self.start = self.last = time.perf_counter()  # last: the end of the latest iteration
        self.longest = 0.0
        self.used = 0

    def tick(self) -> None:
        now = time.perf_counter()
        self.longest, self.last = max(self.longest, now - self.last), now
        self.used += 1

    def charge(self, iterations: int, last: float, longest: float) -> None:
        """Account for ``iterations`` run elsewhere (the compiled loop), which ended at ``last``
        (``perf_counter`` seconds) with ``longest`` the longest iteration so far."""
        self.used += int(iterations)
        self.last, self.longest = last, longest

    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def exceeded(self) -> str | None:
        """``"max_iterations"``/``"time_limit"`` when the budget is spent (see the class
        docstring), else ``None``."""
        if self.used >= self.max_iter:
            return "max_iterations"
        if self.elapsed() + self.longest >= self.time_limit:
            return "time_limit"
        return None
