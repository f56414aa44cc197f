"""Semismooth Newton method on the Fischer–Burmeister reformulation of a box MCP.

With ``phi(a, b) = a + b - sqrt(a^2 + b^2)`` (``phi = 0  <=>  a >= 0, b >= 0, a b = 0``) the
MCP is the square nonsmooth system ``Phi(z) = 0`` with, per component,

- free (``lb = -inf, ub = inf``):  ``Phi = F``;
- lower bound only:                ``Phi = phi(z - lb, F)``;
- upper bound only:                ``Phi = -phi(ub - z, -F)``;
- both bounds (Billups 1995):      ``Phi = phi(z - lb, -phi(ub - z, -F))``.

Every row of an element of the generalized Jacobian is ``da_j e_j + db_j J_j``, so the Newton
matrix is ``diag(db) J + diag(da)`` on ``J``'s pattern. Globalization: the Newton direction is
used when it passes the descent test ``grad' d <= -rho ||d||^p`` (``rho = 1e-10, p = 2.1``),
else a Levenberg–Marquardt direction, else steepest descent; a nonmonotone Armijo line
search on the merit ``psi = 0.5 ||Phi||^2`` (reference: the largest of the last
``memory`` merits, after Grippo, Lampariello and Lucidi). Fast near a solution: the polishing
stage after the interior point and the warm-started solver in receding-horizon use.

For an MCP whose compiled functions come with a compiled loop (``fun.compiled_newton``, see
:mod:`.compiled_newton`) the loop runs in C, one call per solve, and hands back to this one
only for its rare branches (regularization ladder, Levenberg-Marquardt).
"""
from __future__ import annotations

from typing import Callable

import casadi as ca
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .base import DIVERGENCE_BOUND, Limits, MCPResult, check_bounds, check_point, checked_residual, natural_residual
from .linalg import NewtonSystem

_KINK = 1.0 - 1.0 / np.sqrt(2.0)  # generalized derivative of phi at (0, 0), both arguments


def _phi(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``phi(a, b)`` and its partial derivatives (an element of the generalized gradient)."""
    r = np.hypot(a, b)
    pos = r > 0
    rs = np.where(pos, r, 1.0)
    return a + b - r, np.where(pos, 1.0 - a / rs, _KINK), np.where(pos, 1.0 - b / rs, _KINK)


class FischerBurmeister:
    """``Phi(z)`` and the diagonals ``da, db`` of its generalized Jacobian ``diag(db) J + diag(da)``.

    The components are split once by which bounds are finite (the four cases of the module
    doc), so an evaluation runs ``phi`` on each group only. :meth:`value` gives ``Phi``
    alone (the line search's trial points); calling the instance gives ``(Phi, da, db)``.
    """

    def __init__(self, lb: np.ndarray, ub: np.ndarray):
        lo, up = np.isfinite(lb), np.isfinite(ub)
        self.lower = np.flatnonzero(lo & ~up)   # lb <= z:        phi(z - lb, F)
        self.upper = np.flatnonzero(up & ~lo)   # z <= ub:       -phi(ub - z, -F)
        self.both = np.flatnonzero(lo & up)     # lb <= z <= ub:  phi(z - lb, -phi(ub - z, -F))
        self.free = np.flatnonzero(~lo & ~up)   # F = 0
        self.lb_lower, self.ub_upper = lb[self.lower], ub[self.upper]
        self.lb_both, self.ub_both = lb[self.both], ub[self.both]

    def _both_inner(self, z: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``ub - z`` and ``-F`` on the doubly bounded components (the inner ``phi``'s arguments)."""
        return self.ub_both - z[self.both], -F[self.both]

    def value(self, z: np.ndarray, F: np.ndarray) -> np.ndarray:
        """``Phi(z)`` given ``F = F(z)``."""
        Phi = F.copy()
        a, b = z[self.lower] - self.lb_lower, F[self.lower]
        Phi[self.lower] = a + b - np.hypot(a, b)
        a, b = self.ub_upper - z[self.upper], -F[self.upper]
        Phi[self.upper] = -(a + b - np.hypot(a, b))
        if self.both.size:
            a, b = self._both_inner(z, F)
            c = -(a + b - np.hypot(a, b))
            a = z[self.both] - self.lb_both
            Phi[self.both] = a + c - np.hypot(a, c)
        return Phi

    def __call__(self, z: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Phi, da, db)`` given ``F = F(z)``."""
        Phi, da, db = F.copy(), np.zeros(z.size), np.ones(z.size)
        v, pa, pb = _phi(z[self.lower] - self.lb_lower, F[self.lower])
        Phi[self.lower], da[self.lower], db[self.lower] = v, pa, pb
        v, pa, pb = _phi(self.ub_upper - z[self.upper], -F[self.upper])
        Phi[self.upper], da[self.upper], db[self.upper] = -v, pa, pb
        if self.both.size:
            v, ca_, cb = _phi(*self._both_inner(z, F))
            v, pa, pb = _phi(z[self.both] - self.lb_both, -v)
            Phi[self.both], da[self.both], db[self.both] = v, pa + pb * ca_, pb * cb
        return Phi, da, db


def fischer_burmeister_casadi(z, F, lb: np.ndarray, ub: np.ndarray):
    """:class:`FischerBurmeister` for CasADi columns ``z`` and ``F = F(z)``: ``(Phi, da, db)``.

    The same arithmetic in the same order (``hypot``, ``1 - a / r``, the kink at ``r = 0``),
    so a compiled residual that returns them gives the numpy evaluation's values.
    """
    fb = FischerBurmeister(lb, ub)
    n = z.numel()
    Phi, da, db = type(z)(F), type(z).zeros(n), type(z).ones(n)

    def phi(a, b):
        r = ca.hypot(a, b)
        rs = ca.if_else(r > 0, r, 1.0)
        return a + b - r, ca.if_else(r > 0, 1.0 - a / rs, _KINK), ca.if_else(r > 0, 1.0 - b / rs, _KINK)

    if fb.lower.size:
        i = fb.lower.tolist()
        Phi[i], da[i], db[i] = phi(z[i] - fb.lb_lower, F[i])
    if fb.upper.size:
        i = fb.upper.tolist()
        v, pa, pb = phi(fb.ub_upper - z[i], -F[i])
        Phi[i], da[i], db[i] = -v, pa, pb
    if fb.both.size:
        i = fb.both.tolist()
        v, ca_, cb = phi(fb.ub_both - z[i], -F[i])
        v, pa, pb = phi(z[i] - fb.lb_both, -v)
        Phi[i], da[i], db[i] = v, pa + pb * ca_, pb * cb
    return Phi, da, db


def _fused_evaluation(fun, lb: np.ndarray, ub: np.ndarray):
    """``fun.fischer_burmeister`` (``z -> (F, Phi, da, db)`` in one evaluation) if ``fun`` has
    one for these bounds, else ``None``."""
    fused = getattr(fun, "fischer_burmeister", None)
    if fused is None:
        return None
    own_lb, own_ub = fun.bounds
    return fused if np.array_equal(own_lb, lb) and np.array_equal(own_ub, ub) else None


def semismooth_newton(
    fun: Callable[[np.ndarray], np.ndarray],
    jac: Callable[[np.ndarray], sp.spmatrix],
    lb: np.ndarray,
    ub: np.ndarray,
    z0: np.ndarray,
    *,
    tol: float = 1e-8,
    max_iter: int = 100,
    time_limit: float = np.inf,
    memory: int = 5,
    armijo: float = 1e-4,
    rho: float = 1e-10,
    power: float = 2.1,
    min_step: float = 1e-10,
    regularization: float = 0.0,
    linear_solver: str = "auto",
    patience: int = 30,
    stage_iter: int | None = None,
    verbose: bool = False,
    limits: Limits | None = None,
) -> MCPResult:
    """Solve the box MCP ``lb <= z <= ub ⟂ F(z)`` by semismooth Newton on Fischer–Burmeister.

    ``fun(z)`` returns ``F(z)``, ``jac(z)`` its sparse Jacobian; a ``fun`` with
    ``fischer_burmeister(z) -> (F, Phi, da, db)`` for ``bounds == (lb, ub)`` (a
    :class:`~gne_racing_env.games.mcp.ParametricMCP`'s, compiled with ``F``) is evaluated
    once per point instead of ``F`` and then :class:`FischerBurmeister` (the same values).
    ``memory``: length of the
    nonmonotone merit history (1 = monotone Armijo); ``armijo``: sufficient-decrease
    constant; ``rho, power``: the descent test; ``min_step``: smallest line-search step;
    ``regularization``: always-on ``eta`` of the Newton matrix; ``linear_solver``:
    ``"auto"``, ``"qr"``, ``"dense"`` or ``"superlu"`` (see :mod:`.linalg`); ``patience``:
    iterations without a 10% improvement of the best natural residual before giving up
    (``"stalled"``); ``stage_iter``: give up (``"stalled"``) after this many iterations
    (``None``: only ``patience`` and the shared limits stop it); ``verbose``: print one line per iteration.
    A solved ``z`` lies within its bounds exactly.
    """
    if limits is None:  # called directly, not through solve_mcp
        z0 = check_point(z0, np.size(z0))
        lb, ub = check_bounds(lb, ub, z0.size)
        limits = Limits(max_iter, time_limit)
    n = z0.size
    system = NewtonSystem(n, regularization, linear_solver)
    z = z0.copy()
    it = 0

    def result(status: str, z: np.ndarray, F: np.ndarray | None, message: str = "") -> MCPResult:
        res = natural_residual(z, F, lb, ub) if F is not None else float("inf")
        return MCPResult(z=z.copy(), converged=status == "solved", status=status, residual=res,
                         iterations=it, solve_time=limits.elapsed(), method="semismooth_newton", message=message)

    fused = _fused_evaluation(fun, lb, ub)
    # (a fused evaluation means these are the MCP's own bounds: its compiled loop applies)
    compiled = getattr(fun, "compiled_newton", None) if fused is not None else None
    if compiled is not None and not regularization and linear_solver in ("auto", "qr") and not verbose:
        before = limits.used
        status, code, z, F = compiled.run(z, fun.theta, limits, tol=tol, memory=memory, armijo=armijo, rho=rho,
                                          power=power, min_step=min_step, patience=patience, stage_iter=stage_iter)
        it = limits.used - before
        if status is not None:
            nat = natural_residual(z, F, lb, ub)
            message = _COMPILED_MESSAGES[code].format(nat=nat, tol=tol, stage_iter=stage_iter, patience=patience,
                                                      min_step=min_step, bound=DIVERGENCE_BOUND)
            return result(status, z, None if code == _NONFINITE else F, message)
        # else a rare branch (the regularization ladder, Levenberg-Marquardt): on in Python from z
    fb = None if fused is not None else FischerBurmeister(lb, ub)
    if fused is not None:
        F, Phi, da, db = fused(z)
    else:
        F = checked_residual(fun, z)
        Phi, da, db = fb(z, F)
    if not np.isfinite(F).all():
        return result("nonfinite", z, None, "F is not finite at the start point")
    psi = 0.5 * float(Phi @ Phi)
    history = [psi]
    best, since_best = np.inf, 0
    while True:
        nat = natural_residual(z, F, lb, ub)
        if nat <= tol:
            # solved if z, put exactly into its bounds, still is (else iterate on)
            zc = np.clip(z, lb, ub)
            if np.array_equal(zc, z):
                return result("solved", z, F)
            Fc = fun(zc)
            if natural_residual(zc, Fc, lb, ub) <= tol:
                return result("solved", zc, Fc)
        stop = limits.exceeded()
        if stop:
            return result(stop, z, F, f"natural residual {nat:.3g} > tol {tol:.3g}")
        if stage_iter is not None and it >= stage_iter:
            return result("stalled", z, F, f"natural residual {nat:.3g} after the stage's {stage_iter} iterations")
        if nat < 0.9 * best:
            best, since_best = nat, 0
        elif since_best >= patience:
            return result("stalled", z, F, f"natural residual not below {best:.3g} for {patience} iterations")
        since_best += 1
        data = system.assemble(jac, z, row_scale=db, diag=da)
        grad = system.transpose_times(data, Phi)
        if not grad.any():
            return result("stalled", z, F, "zero merit gradient: a stationary point of 0.5||Phi||^2, not a solution")
        d, kind = system.solve(data, -Phi), "newton"
        slope = _descent(grad, d, rho, power)
        if slope is None:
            d, kind = _levenberg_marquardt(system.matrix(data), Phi, grad, psi), "levenberg-marquardt"
            slope = _descent(grad, d, rho, power)
            if slope is None:
                d, kind = -grad, "steepest descent"
                slope = -float(grad @ grad)
        reference = max(history)
        t = 1.0
        while True:
            z_t = z + t * d
            if fused is not None:
                F_t, Phi_t, da_t, db_t = fused(z_t)
            else:
                F_t = fun(z_t)
            if np.isfinite(F_t).all():
                if fused is None:
                    Phi_t = fb.value(z_t, F_t)
                psi_t = 0.5 * float(Phi_t @ Phi_t)
                if psi_t <= reference + armijo * t * slope:
                    break
            t *= 0.5
            if t < min_step:
                return result("stalled", z, F, f"line search failed (step < {min_step:g}); merit {psi:.3g}")
        it += 1
        limits.tick()
        if verbose:
            print(f"fb {it:4d}  merit {psi:8.2e}  nat {nat:8.2e}  step {t:6.4f}  direction {kind}")
        z, F, psi = z_t, F_t, psi_t
        Phi, da, db = (Phi_t, da_t, db_t) if fused is not None else fb(z, F)
        history.append(psi)
        if len(history) > memory:
            history.pop(0)
        if np.abs(z).max() > DIVERGENCE_BOUND:
            return result("diverged", z, F, f"iterates diverged (|z| > {DIVERGENCE_BOUND:.0e}): "
                                              "the MCP likely has no solution")


#: Messages of the compiled loop's stops (``newton_loop.c``'s codes), as the Python loop's.
_COMPILED_MESSAGES = {
    0: "", 1: "natural residual {nat:.3g} > tol {tol:.3g}", 2: "natural residual {nat:.3g} > tol {tol:.3g}",
    3: "natural residual {nat:.3g} after the stage's {stage_iter} iterations",
    4: "natural residual not improved by 10% for {patience} iterations (now {nat:.3g})",
    5: "zero merit gradient: a stationary point of 0.5||Phi||^2, not a solution",
    6: "line search failed (step < {min_step:g}); natural residual {nat:.3g}",
    7: "iterates diverged (|z| > {bound:.0e}): the MCP likely has no solution",
    8: "F is not finite at the start point"}
_NONFINITE = 8


def _descent(grad: np.ndarray, d: np.ndarray | None, rho: float, power: float) -> float | None:
    """The slope ``grad' d`` if ``d`` passes the descent test ``grad' d <= -rho ||d||^power``."""
    if d is None:
        return None
    slope = float(grad @ d)
    return slope if slope <= -rho * float(d @ d) ** (0.5 * power) else None


def _levenberg_marquardt(H: sp.csc_matrix, Phi: np.ndarray, grad: np.ndarray, psi: float) -> np.ndarray | None:
    """``-(H'H + mu I)^{-1} H' Phi`` with ``mu = min(1, sqrt(2 psi))``: a descent direction
    for the merit that stays defined when ``H`` is singular."""
    mu = max(min(1.0, np.sqrt(2.0 * psi)), 1e-12)
    N = (H.T @ H + mu * sp.identity(H.shape[0], format="csc")).tocsc()
    try:
        d = spla.splu(N).solve(-grad)
    except RuntimeError:
        return None
    return d if np.isfinite(d).all() else None
