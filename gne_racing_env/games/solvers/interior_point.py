"""Primal-dual interior-point method for box MCPs (after MixedComplementarityProblems.jl).

Each finite bound gets a multiplier: ``w_l >= 0`` for ``z >= lb`` and ``w_u >= 0`` for
``z <= ub``. The barrier-perturbed system, for a barrier parameter ``eps > 0``, is

    F(z) - w_l + w_u = 0,   (z - lb) w_l = eps,   (ub - z) w_u = eps,

with ``z`` strictly inside its box and ``w > 0``. Its solutions tend to the MCP's as
``eps -> 0`` (``w_l - w_u`` is then ``F``). Newton on it, with the multiplier updates
eliminated, needs the reduced matrix ``J + diag(w_l/(z-lb) + w_u/(ub-z)) + eta I``
(``eta``: a small always-on regularization): it has ``J``'s pattern, so a step is one
sparse factorization. Fraction-to-the-boundary steps (``tau = 0.995``) keep the iterates
interior, with two step lengths as in MixedComplementarityProblems.jl: the bounded
components of ``z`` move by their gaps' rule, the free components together with the
multipliers ``w`` by the multipliers' rule (``w`` plays the slack ``s`` of that package).

Inner loop: Newton at fixed ``eps`` until the perturbed residual is ``<= eps`` (at most
``max_inner`` steps). Outer loop: ``eps <- eps (1 - exp(-tightening k))`` after an inner
loop of ``k`` steps (few steps: a big cut, many: a small one); a failed inner loop loosens
``eps`` by ``1 + loosening`` (capped at 1). Cold start: ``eps = 1``, bounded components 1
inside their bounds; warm start: ``eps`` small, the start kept, multipliers from ``F``.
The solve stops when the natural residual of ``z`` is ``<= tol``; it gives up
(``"stalled"``) after ``patience`` iterations without progress, as ``"diverged"`` when the
iterates meanwhile grew huge.

For an MCP with a compiled loop (:mod:`.compiled_newton`) the loop after the start runs in C,
with the same iterates; a Newton matrix its QR does not solve hands back to this loop.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import scipy.sparse as sp

from . import compiled_newton
from .base import DIVERGENCE_BOUND, Limits, MCPResult, check_bounds, check_point, checked_residual, natural_residual
from .linalg import NewtonSystem

#: Iterates this large when progress stalls count as diverging (likely an MCP without solution).
STALL_DIVERGENCE = 1e6


def _fraction_to_boundary(v: np.ndarray, dv: np.ndarray, tau: float) -> float:
    """Largest step in (0, 1] with ``v + a dv >= (1 - tau) v`` for positive ``v``."""
    neg = dv < 0
    if not neg.any():
        return 1.0
    return min(1.0, tau * float((v[neg] / -dv[neg]).min()))


def _amax(v: np.ndarray) -> float:
    """``max |v|`` (0 for an empty ``v``)."""
    return float(np.abs(v).max()) if v.size else 0.0


def interior_start(z0: np.ndarray, lb: np.ndarray, ub: np.ndarray, margin: float) -> np.ndarray:
    """``z0`` moved at least ``margin`` inside finite bounds (to the midpoint of narrow boxes)."""
    lo = np.where(np.isfinite(lb), lb + margin, -np.inf)
    hi = np.where(np.isfinite(ub), ub - margin, np.inf)
    z = np.clip(z0, lo, hi)
    narrow = lo > hi
    z[narrow] = 0.5 * (lb[narrow] + ub[narrow])
    return z


def interior_point(
    fun: Callable[[np.ndarray], np.ndarray],
    jac: Callable[[np.ndarray], sp.spmatrix],
    lb: np.ndarray,
    ub: np.ndarray,
    z0: np.ndarray,
    *,
    tol: float = 1e-8,
    max_iter: int = 300,
    time_limit: float = np.inf,
    warm_start: bool = False,
    eps0: float | None = None,
    tau: float = 0.995,
    max_inner: int = 20,
    regularization: float = 1e-6,
    linear_solver: str = "auto",
    tightening: float = 0.1,
    loosening: float = 0.5,
    patience: int = 40,
    verbose: bool = False,
    margin: float | None = None,
    limits: Limits | None = None,
) -> MCPResult:
    """Solve the box MCP ``lb <= z <= ub ⟂ F(z)`` by the primal-dual interior-point method.

    ``fun(z)`` returns ``F(z)`` (shape ``(n,)``), ``jac(z)`` its sparse Jacobian.
    ``eps0``: initial barrier parameter (default 1 cold, ``max(tol, 1e-6)`` warm);
    ``margin``: how far inside the bounds a start is moved (default 1 cold, ``sqrt(eps0)``
    warm); ``regularization``: the always-on ``eta`` of the Newton matrix;
    ``tightening``/``loosening``: rates of the ``eps`` updates; ``linear_solver``:
    ``"auto"``, ``"qr"``, ``"dense"`` or ``"superlu"`` (see :mod:`.linalg`); ``patience``:
    iterations without a 10% improvement of the best natural residual before giving up
    (``"stalled"``); ``verbose``: print one line per iteration.
    """
    if limits is None:  # called directly, not through solve_mcp
        z0 = check_point(z0, np.size(z0))
        lb, ub = check_bounds(lb, ub, z0.size)
        limits = Limits(max_iter, time_limit)
    n = z0.size
    # the bounds stacked as [lower of every component; upper of every component]: gap
    # sign (z - c) > 0 and multiplier w > 0 per finite bound; a missing bound has mask 0,
    # gap 1 and multiplier 0, so it drops out of every formula (no index bookkeeping)
    has = np.concatenate([np.isfinite(lb), np.isfinite(ub)])
    mask = has.astype(float)
    sign = np.concatenate([np.ones(n), -np.ones(n)])
    c = np.where(has, np.concatenate([lb, ub]), 0.0)

    def gaps(z: np.ndarray) -> np.ndarray:
        return np.where(has, sign * (np.concatenate((z, z)) - c), 1.0)

    if eps0 is None:
        eps0 = max(tol, 1e-6) if warm_start else 1.0
    if margin is None:
        margin = min(1.0, np.sqrt(eps0)) if warm_start else 1.0
    z = interior_start(z0, lb, ub, margin)
    bounded = has[:n] | has[n:]
    system = NewtonSystem(n, regularization, linear_solver)
    it = 0

    def result(status: str, F: np.ndarray | None, message: str = "") -> MCPResult:
        res = natural_residual(z, F, lb, ub) if F is not None else float("inf")
        return MCPResult(z=z.copy(), converged=status == "solved", status=status, residual=res,
                         iterations=it, solve_time=limits.elapsed(), method="interior_point", message=message)

    F = checked_residual(fun, z)
    if not np.isfinite(F).all():
        return result("nonfinite", None, "F is not finite at the (interior) start point")
    eps = float(eps0)
    gap = gaps(z)
    # warm: multipliers from F (w_lower - w_upper ~ F), complementarity ~ eps
    w = eps / gap
    if warm_start:
        np.maximum(sign * np.concatenate((F, F)), w, out=w)
    w *= mask
    inner = 0
    best, since_best = np.inf, 0
    compiled = compiled_newton.compiled_for(fun, lb, ub)
    if compiled is not None and linear_solver in ("auto", "qr") and not verbose:
        before = limits.used
        status, code, state = compiled.run_interior(
            z, F, w, fun.theta, limits, tol=tol, eps=eps, tau=tau, eta=regularization, tightening=tightening,
            loosening=loosening, max_inner=max_inner, patience=patience, stall_divergence=STALL_DIVERGENCE,
            inner=inner, best=best, since_best=since_best)
        it = limits.used - before
        z, F, w, eps, inner, best, since_best = state
        gap = gaps(z)
        if status is not None:
            nat = natural_residual(z, F, lb, ub)
            size = max(_amax(z), _amax(w))
            return result(status, F, _COMPILED_MESSAGES[code].format(
                nat=nat, tol=tol, best=best, patience=patience, size=size, bound=DIVERGENCE_BOUND))
        # else a Newton matrix the QR does not solve: on in Python (the regularization ladder)
    while True:
        nat = natural_residual(z, F, lb, ub)
        if nat <= tol:
            return result("solved", F)
        stop = limits.exceeded()
        if stop:
            return result(stop, F, f"natural residual {nat:.3g} > tol {tol:.3g}")
        if nat < 0.9 * best:
            best, since_best = nat, 0
        elif since_best >= patience:
            size = max(_amax(z), _amax(w))
            if size > STALL_DIVERGENCE:
                return result("diverged", F, f"the residual stalls at {best:.3g} while the iterates grow "
                                               f"(|z|, |w| = {size:.1e}): the MCP likely has no solution")
            return result("stalled", F, f"natural residual not below {best:.3g} for {patience} iterations")
        since_best += 1
        r = F - (w[:n] - w[n:])
        comp = gap * w - eps * mask
        kkt = max(_amax(r), _amax(comp))
        if kkt <= eps or inner >= max_inner:
            # outer update: tighten eps after a converged inner loop, loosen it after a failed one
            if kkt <= eps:
                eps = max(eps * (1.0 - np.exp(-tightening * max(inner, 1))), 1e-3 * tol * tol)
            else:
                eps = min(eps * (1.0 + loosening), 1.0)
            inner = 0
            comp = gap * w - eps * mask
        # reduced Newton system: (J + D + eta I) dz = -r - (comp/gap)_lower + (comp/gap)_upper
        q = w / gap
        cg = comp / gap
        dz = system.solve(system.assemble(jac, z, diag=q[:n] + q[n:]), cg[n:] - cg[:n] - r)
        if dz is None:
            return result("stalled", F, "Newton matrix singular even after regularization")
        dgap = np.concatenate((dz, -dz)) * mask
        dw = (-comp - w * dgap) / gap
        # bounded components step by their gaps' rule, free ones together with the multipliers
        a_b = _fraction_to_boundary(gap, dgap, tau)
        a_w = _fraction_to_boundary(w, dw, tau)
        z_new = z + np.where(bounded, a_b, a_w) * dz
        F_new = fun(z_new)
        it += 1
        limits.tick()
        inner += 1
        if verbose:
            print(f"ip {it:4d}  eps {eps:8.2e}  kkt {kkt:8.2e}  nat {nat:8.2e}  a_bounded {a_b:5.3f}"
                  f"  a_free {a_w:5.3f}  reg {system.last_eta:7.1e}")
        if not np.isfinite(F_new).all():
            return result("nonfinite", F, "F became NaN/inf at an interior-point iterate")
        z, F = z_new, F_new
        w += a_w * dw
        gap = gaps(z)
        size = max(_amax(z), _amax(w))
        if size > DIVERGENCE_BOUND:
            return result("diverged", F, f"iterates diverged (|z|, |w| > {DIVERGENCE_BOUND:.0e}): "
                                           "the MCP likely has no solution")


#: Messages of the compiled loop's stops (``newton_loop.c``'s ``ip_solve`` codes), as the Python loop's.
_COMPILED_MESSAGES = {
    0: "", 1: "natural residual {nat:.3g} > tol {tol:.3g}", 2: "natural residual {nat:.3g} > tol {tol:.3g}",
    3: "natural residual not below {best:.3g} for {patience} iterations",
    4: "the residual stalls at {best:.3g} while the iterates grow (|z|, |w| = {size:.1e}): the MCP likely has "
       "no solution",
    5: "F became NaN/inf at an interior-point iterate",
    6: "iterates diverged (|z|, |w| > {bound:.0e}): the MCP likely has no solution"}
