"""Selecting one equilibrium (the paper's section VI) and the sensitivities it rests on.

:func:`sensitivity` differentiates the MCP solution ``z*(theta)`` implicitly. At ``z*``,
components at a bound with ``F_j`` strictly of the bound's sign (strongly active) stay fixed,
``dz_j = 0``; every other component keeps ``F_j = 0``, so
``J_FF dz_F = -(dF/dtheta)_F dtheta`` with ``J = dF/dz`` — for a two-player game with one
active shared row this is exactly the bordered system of the paper's Corollary 2. At a
weakly active component (``z_j`` at its bound and ``F_j = 0``) the solution map is only
directionally differentiable; the value returned is the derivative of the branch on which
the component stays free.

:func:`select` solves ``min_A J0(x*(A))`` with the GNE as lower level: either by gradients
(L-BFGS-B over the log-factors of players 2..M, ``A_1 = I`` fixed, gradients from
:func:`sensitivity`) or derivative-free over one scalar (bounded Brent).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.optimize as so
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .factors import alpha_factors, factor_matrix


def sensitivity(game, sol, wrt: str = "factors", active_tol: float = 1e-8) -> dict[str, np.ndarray]:
    """``dx*/dtheta`` at a converged solution, per player: ``{player: array (n_i, k)}``.

    ``wrt="factors"``: the ``k = M * m0`` factor entries, column ``p * m0 + j`` being the
    factor of ``game.players[p]`` on shared row ``j``. ``wrt=<parameter name>``: that
    parameter's ``k`` entries. ``active_tol`` (absolute, in the units of ``z`` and ``F``)
    decides which bounds count as active and which ``F_j`` as nonzero.
    Raises ``ValueError`` for an unconverged solution or a singular reduced Jacobian
    (e.g. a degenerate solution where LICQ fails), ``KeyError`` for an unknown ``wrt``.
    """
    if not sol.converged:
        raise ValueError(f"sensitivity needs a converged solution (status {sol.status!r})")
    columns = game.theta_slices()
    if wrt not in columns:
        raise KeyError(f"unknown wrt {wrt!r}; use 'factors' or one of {list(game.parameters)}")
    c = game.compiled()
    z, theta = game.pack(sol), game.theta(sol)
    F = np.asarray(c.mcp.residual(z, theta)).reshape(-1)
    J = sp.csc_matrix(c.mcp.jacobian(z, theta))
    dtheta = sp.csc_matrix(c.mcp.parameter_jacobian(z, theta))[:, columns[wrt]]
    at_lb = np.isfinite(c.lb) & (z - c.lb <= active_tol)
    at_ub = np.isfinite(c.ub) & (c.ub - z <= active_tol)
    fixed = (at_lb & (F > active_tol)) | (at_ub & (F < -active_tol))
    free = np.flatnonzero(~fixed)
    dz = np.zeros((z.size, dtheta.shape[1]))
    if free.size and dtheta.shape[1]:
        J_ff = J[free][:, free].tocsc()
        rhs = -dtheta[free].toarray()
        try:
            dz[free] = spla.splu(J_ff).solve(rhs)
        except RuntimeError as exc:
            raise ValueError(f"sensitivity undefined: reduced Jacobian is singular ({exc})") from None
        if not np.all(np.isfinite(dz)):
            raise ValueError("sensitivity undefined: reduced Jacobian is singular")
    offsets = np.cumsum([0] + c.n_x)
    return {name: dz[offsets[i]:offsets[i + 1]] for i, name in enumerate(game.players)}


@dataclass(frozen=True)
class SelectionResult:
    """Outcome of :func:`select`.

    ``factors`` the selected factors (``{player: entries}``), ``solution`` the GNE there,
    ``objective`` ``J0`` at it, ``scalar`` the optimal scalar (``method="scalar"`` only),
    ``success``/``message`` from the upper-level optimizer (or the lower-level failure),
    ``evaluations`` the number of lower-level solves.
    """

    factors: dict[str, np.ndarray]
    solution: object
    objective: float
    scalar: float | None
    success: bool
    message: str
    evaluations: int


class _LowerLevelFailure(Exception):
    pass


def select(game, objective, params=None, factor_bounds: tuple[float, float] = (1e-3, 1e3),
           method: str = "gradient", factors_of: Callable[[float], dict] | None = None,
           initial_factors=None, initial_guess=None, tol: float = 1e-10,
           max_evaluations: int = 200) -> SelectionResult:
    """Choose factors minimizing ``J0(x*)`` over the GNE they produce.

    ``objective``: a CasADi SX expression in the players' variables (and the parameters), or
    a Python callable ``f(solution) -> float``.

    ``method="gradient"``: L-BFGS-B over ``log`` of every factor entry of players 2..M with
    player 1's fixed at 1 (the rule ``A_1 = I``); ``factor_bounds`` bound those entries (they
    are ratios to player 1's). Gradients come from :func:`sensitivity` for an SX objective and
    from finite differences for a callable. Starts at ``initial_factors`` (default normalized).

    ``method="scalar"``: bounded Brent over one scalar ``t`` in ``factor_bounds`` mapped to
    factors by ``factors_of(t)`` (default, for two players, :func:`alpha_factors`).

    ``tol`` is L-BFGS-B's relative ``ftol``; at most ``max_evaluations`` lower-level solves
    are made, each warm-started from the previous one. A lower-level solve that fails (or the
    budget running out) stops the search: ``success=False`` with the best point found.
    """
    players = game.players
    m0 = game.n_shared
    if m0 == 0:
        raise ValueError("the game has no shared constraints: there is nothing to select")
    lo, hi = (float(b) for b in factor_bounds)
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo < hi):
        raise ValueError(f"factor_bounds must satisfy 0 < lo < hi < inf, got {factor_bounds}")
    J0, dJ0 = _objective(game, objective)
    state = {"start": initial_guess, "evaluations": 0, "best": None}

    def lower(factors):
        if state["evaluations"] >= max_evaluations:
            raise _LowerLevelFailure(f"max_evaluations={max_evaluations} lower-level solves reached")
        sol = game.solve(factors=factors, params=params, initial_guess=state["start"])
        state["evaluations"] += 1
        if not sol.converged:
            raise _LowerLevelFailure(f"lower-level GNE solve failed ({sol.status}) at factors {factors}")
        state["start"] = sol
        value = J0(sol)
        if state["best"] is None or value < state["best"][0]:
            state["best"] = (value, factors, sol)
        return sol, value

    if method == "gradient":
        free = players[1:]

        def to_factors(v):
            return {players[0]: np.ones(m0), **{n: np.exp(v[k * m0:(k + 1) * m0]) for k, n in enumerate(free)}}

        a0 = factor_matrix(initial_factors, players, m0)
        v0 = np.clip(np.log(a0[1:] / a0[0]).reshape(-1), np.log(lo), np.log(hi))

        def fun(v):
            factors = to_factors(v)
            sol, value = lower(factors)
            if dJ0 is None:
                return value
            dx = sensitivity(game, sol, wrt="factors")
            dfac = np.vstack([dx[n] for n in players])[:, m0:]  # columns of players 2..M
            return value, (dJ0(sol) @ dfac) * np.exp(v)

        run = lambda: so.minimize(fun, v0, jac=dJ0 is not None, method="L-BFGS-B",
                                  bounds=[(np.log(lo), np.log(hi))] * v0.size,
                                  options={"ftol": tol, "gtol": 1e-10})
    elif method == "scalar":
        if factors_of is None:
            factors_of = lambda t: alpha_factors(t, players)

        def fun(t):
            return lower(factors_of(float(t)))[1]

        run = lambda: so.minimize_scalar(fun, bounds=(lo, hi), method="bounded",
                                         options={"xatol": 1e-9})
    else:
        raise ValueError(f"method must be 'gradient' or 'scalar', got {method!r}")

    try:
        result = run()
        success, message = bool(result.success), str(result.message)
        scalar = float(result.x) if method == "scalar" else None
        final = factors_of(scalar) if method == "scalar" else to_factors(np.asarray(result.x))
        sol, value = lower(final)
    except _LowerLevelFailure as exc:
        if state["best"] is None:
            raise ValueError(f"selection failed: {exc}") from None
        value, final, sol = state["best"]
        success, message, scalar = False, str(exc), None
    factors = {n: e for n, e in zip(players, factor_matrix(final, players, m0))}
    return SelectionResult(factors, sol, float(value), scalar, success, message, state["evaluations"])


def _objective(game, objective):
    """``(J0(sol), dJ0/dx(sol) or None)`` from an SX expression or a callable of the solution."""
    if callable(objective) and not isinstance(objective, (ca.SX, ca.MX, ca.DM)):
        return (lambda sol: float(objective(sol))), None
    c = game.compiled()
    expr = game.expression(objective, "selection objective", [c.x_sym, c.p_sym])
    if expr.shape != (1, 1):
        raise ValueError(f"selection objective must be scalar, got shape {expr.shape}")
    f = ca.Function("J0", [c.x_sym, c.p_sym], [expr, ca.gradient(expr, c.x_sym)])

    def value(sol):
        return float(f(game.pack_x(sol.x), game.pack_params(sol.params))[0])

    def grad(sol):
        return np.asarray(f(game.pack_x(sol.x), game.pack_params(sol.params))[1]).reshape(-1)

    return value, grad
