"""Branches of the GNE set: continuation along a sequence of factors.

By the paper's Corollary 1 the factors parametrize the equilibrium set, so solving along a
path of factors, each solve warm-started (primal and dual) from the last converged one,
follows one branch of equilibria; where that branch ends the solver lands elsewhere, which
shows up as a jump in ``x`` (:func:`jumps`).
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np


def trace(game, factors_list: Iterable, params=None, initial_guess=None, **options) -> list:
    """Solve ``game`` for every factor specification in ``factors_list``, in order.

    Each solve starts from the last *converged* solution (the first from ``initial_guess``);
    a failed solve is kept in the list with its status and does not become a start.
    ``options`` go to :meth:`GNEP.solve` (``method``, ``tol``, ``max_iter``, ``time_limit``).
    Returns one :class:`~gne_racing_env.games.gnep.Solution` per entry.
    """
    solutions = []
    start = initial_guess
    for factors in factors_list:
        sol = game.solve(factors=factors, params=params, initial_guess=start, **options)
        solutions.append(sol)
        if sol.converged:
            start = sol
    return solutions


def jumps(solutions: Sequence, threshold: float) -> list[int]:
    """Indices ``k`` where ``max |x_k - x_{k-1}|`` over all players exceeds ``threshold``.

    Only consecutive converged solutions are compared (a failed solve is skipped).
    """
    out, last = [], None
    for k, sol in enumerate(solutions):
        if not sol.converged:
            continue
        x = np.concatenate([np.ravel(v) for v in sol.x.values()])
        if last is not None and np.max(np.abs(x - last), initial=0.0) > threshold:
            out.append(k)
        last = x
    return out
