"""Josephy-Newton with Lemke pivoting: each iteration solves the MCP's linearization exactly.

At ``z_k`` the box MCP ``lb <= z <= ub ⟂ F(z)`` is replaced by the linear MCP (LMCP)

    lb <= z <= ub  ⟂  F(z_k) + J(z_k) (z - z_k),

solved exactly by Lemke's complementary pivoting; its solution is ``z_{k+1}`` (Josephy 1979;
the idea behind PATH, Dirkse & Ferris 1995). Where semismooth Newton linearizes with the
*current* activity and needs a line search while constraints switch on, a Josephy step finds
the linearization's whole new active set at once, and near a solution converges quadratically.
Lemke starts from the basis of ``z_k``'s activity (the min-map's), with the covering vector that
makes that basis feasible (PATH's warm start). Every solve with that basis is one Newton-type
system ``diag(r) J + diag(1 - r)`` (the held rows replaced by their bounds), which
:class:`~.linalg.NewtonSystem` solves by its cached sparse QR; later pivots are product-form
updates. Measured on the racing game's warm solves: no pivot at all in about half the steps
(the activity guess is the linearization's), at most 25 in 99% of the rest.

The LMCP as an LCP with free variables (``n`` rows of ``M z + q``, one extra row per doubly
bounded variable): a free ``z_j`` is always basic; a bounded ``z_j`` is shifted,
``y_j = z_j - lb_j >= 0``, with the complementary slack ``a_j >= 0``; a doubly bounded one
also gets ``v_j >= 0`` (its ``-w`` at the upper bound) with the slack ``s_j = ub_j - z_j >= 0``:

    M y + (M lb) + q + E v - a = 0   (a = w + v,  w = M z + q),     y + s = ub - lb  (box rows).

Variables with an upper bound only are solved for ``-z_j``. Not globalized by a line search:
a step whose Lemke path ends on a ray (the linearization of a nonconvex MCP need not have a
solution) is retried with a proximal term ``+ lam (z - z_k)`` (``lam`` from
:data:`PROXIMAL_LADDER`); if none solves the result is ``stalled`` and a portfolio moves on
(:func:`~.auto.solve_mcp` runs it as its last stages).
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import scipy.sparse as sp

from .base import DIVERGENCE_BOUND, Limits, MCPResult, check_bounds, check_point, checked_residual, natural_residual
from .linalg import NewtonSystem

#: Proximal weights tried, in turn, when a step's LMCP ends on a ray.
PROXIMAL_LADDER = (0.0, 1e-3, 1e-2, 1e-1, 1.0)


class LinearMCP:
    """Lemke's method for box LMCPs ``lb <= z <= ub ⟂ M z + q`` of one bound pattern.

    The standard form's variables: ``z`` (``y = z - lb`` for bounded entries), ``v`` (one per
    doubly bounded entry), ``a`` (one per entry, used for bounded ones), ``s`` (one per doubly
    bounded entry) and the artificial ``t``; its ``n + n_box`` rows are ``M y + E v - a =
    -q - M lb`` and ``y_box + s = ub - lb``. A basis holds one variable of each complementary
    pair (``z_j, a_j``), (``v_k, s_k``) and every free ``z_j``, in *positions*: ``j`` for
    the pair of ``z_j``, ``n + k`` for the ``k``-th box pair. The starting basis is an
    activity (:meth:`activity`), and every solve with it reduces to one ``n x n`` system
    with the held rows replaced by their bounds, ``H = diag(r) M + diag(1 - r)``
    (``r = 0`` on held rows): the Newton matrix a caller already factors.
    """

    def __init__(self, lb: np.ndarray, ub: np.ndarray):
        if np.any(~np.isfinite(lb) & np.isfinite(ub)):
            raise ValueError("LinearMCP needs every bounded variable to have a finite lower bound")
        self.lb, self.ub = lb, ub
        self.n = n = lb.size
        self.free = ~np.isfinite(lb)
        self.bounded = np.flatnonzero(~self.free)
        self.box = np.flatnonzero(np.isfinite(ub))
        self.lb0 = np.where(self.free, 0.0, lb)
        self.range = (ub - lb)[self.box]
        nx = self.box.size
        # variable ids: z_j = j, v_k = n + k, a_j = n + nx + j, s_k = 2 n + nx + k, t = 2 n + 2 nx
        self.V, self.A, self.S = n, n + nx, 2 * n + nx
        self.T = 2 * n + 2 * nx
        comp = np.full(self.T + 1, -1)
        comp[self.bounded], comp[self.A + self.bounded] = self.A + self.bounded, self.bounded
        ar = np.arange(nx)
        comp[self.V + ar], comp[self.S + ar] = self.S + ar, self.V + ar
        self.complement = comp  # -1: a free z_j or t

    def activity(self, z: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(at_lower, at_upper)`` masks of ``z``'s activity (``w = M z + q``) by the
        min-map: a bounded ``z_j`` is held at its lower bound when ``z_j - lb_j <= w_j``, at
        its upper bound when ``ub_j - z_j < -w_j``; every other ``z_j`` is basic."""
        lower = np.zeros(self.n, bool)
        upper = np.zeros(self.n, bool)
        b, x = self.bounded, self.box
        lower[b] = z[b] - self.lb[b] <= w[b]
        upper[x] = self.ub[x] - z[x] < -w[x]
        lower &= ~upper
        return lower, upper

    def solve(self, M: sp.csc_matrix, q: np.ndarray, lower: np.ndarray, upper: np.ndarray,
              solve_held: Callable[[np.ndarray], np.ndarray | None], max_pivots: int = 500,
              pivot_tol: float = 1e-10) -> tuple[np.ndarray | None, str, int]:
        """Lemke's method from the basis of the activity ``(lower, upper)``.

        ``solve_held(b)`` solves ``H y = b`` for that activity (``None`` if singular).
        Returns ``(z, status, pivots)``, status ``"solved"``, ``"ray"`` (the Lemke path
        left to infinity: no solution found), ``"max_pivots"`` or ``"singular"``.
        """
        n, box = self.n, self.box
        upper_box = upper[box]

        def initial_solve(c1: np.ndarray, c2: np.ndarray) -> np.ndarray | None:
            """``B0^{-1} (c1, c2)`` in positions, by one solve with ``H``."""
            b = np.where(lower, 0.0, c1)
            b[box[upper_box]] = c2[upper_box]
            y = solve_held(b)
            if y is None:
                return None
            My = M @ y
            x = np.empty(n + box.size)
            x[:n] = y
            x[:n][lower] = My[lower] - c1[lower]
            x[n:] = np.where(upper_box, c1[box] - My[box], c2 - y[box])
            return x

        basis = np.arange(n)
        basis[lower] += self.A
        basis = np.concatenate([basis, np.where(upper_box, self.V, self.S) + np.arange(box.size)])
        x = initial_solve(-q - M @ self.lb0, self.range)
        if x is None:
            return None, "singular", 0
        leaves = self.complement[basis] >= 0  # every position but a free z_j's
        if np.all(x[leaves] >= -pivot_tol * (1.0 + np.abs(x[leaves]))):
            return self._point(basis, x), "solved", 0
        etas: list[tuple[int, np.ndarray]] = []

        def column_solve(var: int) -> np.ndarray | None:
            """``B^{-1}`` times the standard form's column of variable ``var``."""
            c1, c2 = np.zeros(n), np.zeros(box.size)
            if var < n:
                lo, hi = M.indptr[var], M.indptr[var + 1]
                c1[M.indices[lo:hi]] = M.data[lo:hi]
                c2[box == var] = 1.0
            elif var < self.A:
                c1[box[var - self.V]] = 1.0
            elif var < self.S:
                c1[var - self.A] = -1.0
            else:
                c2[var - self.S] = 1.0
            col = initial_solve(c1, c2)
            if col is None:
                return None
            for r, e in etas:  # product form of the pivots so far
                cr = col[r] / e[r]
                col -= cr * e
                col[r] = cr
            return col

        # t enters with the covering column d = -B0 e (e = 1 where a variable may leave):
        # B0^{-1} d = -e, so t = -min x makes every basic variable nonnegative
        col = -leaves.astype(float)
        r = int(np.argmin(np.where(leaves, x, np.inf)))
        entering, pivots = self.T, 0
        while True:
            theta = x[r] / col[r]
            x -= theta * col
            x[r] = theta
            etas.append((r, col))
            leaving, basis[r] = basis[r], entering
            pivots += 1
            if leaving == self.T:
                return self._point(basis, x), "solved", pivots
            if pivots >= max_pivots:
                return None, "max_pivots", pivots
            entering = self.complement[leaving]
            col = column_solve(entering)
            if col is None:
                return None, "singular", pivots
            ok = leaves & (col > pivot_tol)
            if not ok.any():
                return None, "ray", pivots
            ratios = np.where(ok, x / np.where(ok, col, 1.0), np.inf)
            best = ratios.min()
            ties = np.flatnonzero(ratios <= best + 1e-12 * max(1.0, abs(best)))
            artificial = ties[basis[ties] == self.T]
            r = int(artificial[0]) if artificial.size else int(ties[np.argmax(np.abs(col[ties]))])

    def _point(self, basis: np.ndarray, x: np.ndarray) -> np.ndarray:
        """The LMCP's ``z`` from the basic solution."""
        values = np.zeros(self.T + 1)
        values[basis] = x
        return values[:self.n] + self.lb0


def josephy_newton(
    fun: Callable[[np.ndarray], np.ndarray],
    jac: Callable[[np.ndarray], sp.spmatrix],
    lb: np.ndarray,
    ub: np.ndarray,
    z0: np.ndarray,
    *,
    tol: float = 1e-8,
    max_iter: int = 20,
    time_limit: float = np.inf,
    max_pivots: int = 50,
    limits: Limits | None = None,
) -> MCPResult:
    """Solve the box MCP ``lb <= z <= ub ⟂ F(z)`` by Josephy-Newton steps (see the module doc).

    ``fun(z)`` returns ``F(z)``, ``jac(z)`` its sparse Jacobian. ``max_iter`` counts
    Josephy steps (each one LMCP; as a stage of :func:`~.auto.solve_mcp`'s shared budget,
    reaching it is ``"stalled"``); ``max_pivots``: Lemke pivots per step (99.8% of the racing
    game's LMCPs that solve need at most 50). Status ``"stalled"`` also when no proximal
    weight gives a step, ``"diverged"`` beyond :data:`~.base.DIVERGENCE_BOUND`. Fast from a
    start near a solution (a warm start); from a poor one the linearizations may have none.
    """
    # at its own step cap a stage of a shared budget has stalled; called alone, the budget is spent
    capped = "max_iterations" if limits is None else "stalled"
    if limits is None:  # called directly, not through solve_mcp
        z0 = check_point(z0, np.size(z0))
        lb, ub = check_bounds(lb, ub, z0.size)
        limits = Limits(max_iter, time_limit)
    flip = ~np.isfinite(lb) & np.isfinite(ub)
    if flip.any():  # z_j <= ub_j only: solve for -z_j >= -ub_j (F_j and J's row and column negated)
        sign = np.where(flip, -1.0, 1.0)
        res = josephy_newton(lambda y: sign * fun(sign * y), lambda y: _flipped(jac(sign * y), sign),
                             np.where(flip, -ub, lb), np.where(flip, np.inf, ub), sign * z0, tol=tol,
                             max_iter=max_iter, max_pivots=max_pivots, limits=limits)
        res.z = sign * res.z
        return res
    lmcp = LinearMCP(lb, ub)
    system = NewtonSystem(z0.size)
    begin = limits.elapsed()
    z = np.clip(z0, lb, ub)
    F = checked_residual(fun, z)
    residual = natural_residual(z, F, lb, ub)
    status, steps, message = capped, 0, f"no convergence in {max_iter} Josephy steps"
    while True:
        if not np.isfinite(F).all():
            status, message = "nonfinite", "F is not finite"
            break
        if residual <= tol:
            status, message = "solved", ""
            break
        if np.abs(z).max() > DIVERGENCE_BOUND or steps >= max_iter:
            break
        spent = limits.exceeded()
        if spent:
            status, message = spent, f"natural residual {residual:.3g} > tol {tol:.3g}"
            break
        limits.tick()
        steps += 1
        data = system.assemble(jac, z)
        lower, upper = lmcp.activity(z, F)
        r = (~(lower | upper)).astype(float)
        for lam in PROXIMAL_LADDER:
            shifted = system.scaled(data, np.ones(z.size), np.full(z.size, lam)) if lam else data
            M = system.matrix(shifted)
            held = system.scaled(shifted, r, 1.0 - r)
            step, outcome, _ = lmcp.solve(M, F - M @ z, lower, upper, lambda b, h=held: _exact_solve(system, h, b),
                                          max_pivots=max_pivots)
            if step is not None:
                break
        if step is None:
            status, message = "stalled", f"no linearization solved (last: {outcome})"
            break
        z, F, residual = _advance(fun, step, lb, ub)
    if np.abs(z).max() > DIVERGENCE_BOUND:
        status, message = "diverged", f"iterates diverged (|z| > {DIVERGENCE_BOUND:.0e})"
    return MCPResult(z, status == "solved", status, residual, steps, limits.elapsed() - begin,
                     "josephy_newton", message)


def _exact_solve(system: NewtonSystem, data: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """``A x = b`` for ``A``'s nonzeros ``data``; ``None`` if only a regularized ``A`` solves
    (a singular basis: Lemke's pivots need exact solves)."""
    x = system.solve(data, b)
    return x if system.last_eta == 0.0 else None


def _flipped(J, sign: np.ndarray) -> sp.csc_matrix:
    """``diag(sign) J diag(sign)``."""
    S = sp.diags(sign)
    return sp.csc_matrix(S @ sp.csc_matrix(J) @ S)


def _advance(fun, step: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """``(z, F(z), natural residual)`` at the step, put into its bounds."""
    z = np.clip(step, lb, ub)
    F = checked_residual(fun, z)
    return z, F, natural_residual(z, F, lb, ub)

