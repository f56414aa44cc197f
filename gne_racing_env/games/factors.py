"""Shared-multiplier factors: the diagonals of the paper's matrices ``A_i``.

Player ``i`` prices the shared constraints ``s(x) <= 0`` with the effective multiplier
``A_i sigma``, where ``sigma >= 0`` (one entry per shared row) is common to all players and
``A_i = diag(a_i)`` has strictly positive entries. All ``a_i`` equal gives the normalized
(Rosen / variational) equilibrium. Factors are dimensionless and have no absolute scale:
multiplying every ``a_i`` by ``c > 0`` and ``sigma`` by ``1/c`` leaves the equilibrium and
every effective multiplier unchanged, so a normalization rule may fix the scale
(:func:`normalize_first`, :func:`normalize_sum`).

A *factor specification* is a dict ``{player: value}`` whose value is a positive scalar
(the same factor on every shared row) or a sequence with one positive entry per shared row.
Players left out get factor 1.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

FactorSpec = Mapping[str, "float | Sequence[float] | np.ndarray"]


def factor_matrix(factors: FactorSpec | None, players: Sequence[str], n_shared: int) -> np.ndarray:
    """Validate a factor specification and return it as an array of shape ``(M, n_shared)``.

    Row ``p`` is the diagonal of ``A_p`` for ``players[p]``. ``None`` means all ones
    (normalized). Raises ``KeyError`` for a player not in ``players`` and ``ValueError`` for a
    non-mapping, a wrong length, or an entry that is not finite and strictly positive.
    """
    out = np.ones((len(players), n_shared))
    if factors is None:
        return out
    if not isinstance(factors, Mapping):
        raise ValueError(f"factors must be a dict player -> factor, got {type(factors).__name__}")
    index = {name: p for p, name in enumerate(players)}
    for name, value in factors.items():
        if name not in index:
            raise KeyError(f"unknown player {name!r} in factors; players are {list(players)}")
        if type(value) is float and 0.0 < value < math.inf:  # the common case, without numpy per entry
            out[index[name]] = value
            continue
        try:
            entries = np.asarray(value, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise ValueError(f"factor of player {name!r} must be numeric, got {value!r}") from None
        if entries.size == 1:
            entries = np.full(n_shared, entries[0]) if n_shared else entries[:0]
        elif entries.size != n_shared:
            raise ValueError(
                f"factor of player {name!r} has {entries.size} entries; the game has "
                f"{n_shared} shared rows (give a scalar or one entry per row)")
        if not np.all(np.isfinite(entries)) or np.any(entries <= 0.0):
            raise ValueError(f"factors must be finite and strictly positive; player {name!r} has {value!r}")
        out[index[name]] = entries
    return out


def normalize_first(factors: FactorSpec, players: Sequence[str], n_shared: int) -> dict[str, np.ndarray]:
    """The same equilibrium with the paper's rule ``A_1 = I``: every row divided by player 1's.

    ``players[0]`` is "player 1". Returns ``{player: entries}`` (arrays of length ``n_shared``).
    """
    a = factor_matrix(factors, players, n_shared)
    return {name: a[p] / a[0] for p, name in enumerate(players)}


def normalize_sum(factors: FactorSpec, players: Sequence[str], n_shared: int) -> dict[str, np.ndarray]:
    """The same equilibrium with the rule ``sum_i (A_i)_jj = 1`` for every shared row ``j``.

    For two players with scalar factors this gives the paper's ``a = alpha_1/(alpha_1+alpha_2)``
    as player 1's entry (Example 1) and ``1 - a`` as player 2's.
    """
    a = factor_matrix(factors, players, n_shared)
    total = a.sum(axis=0)
    return {name: a[p] / total for p, name in enumerate(players)}


def alpha_factors(alpha: float, players: Sequence[str]) -> dict[str, float]:
    """Factors of a two-player game from one scalar ``alpha`` (``A_1 = I``, ``A_2 = alpha I``).

    ``alpha`` is the factor of the SECOND player (``players[1]``, the "ego") divided by the
    factor of the first (``players[0]``, the opponent) on every shared row — the paper's racing
    convention, and the project's one ``alpha``: an agent's own factor over its opponent's; the second
    player is the agent. ``alpha = 1`` is the normalized equilibrium; ``alpha < 1`` lowers the
    second player's price on the shared constraints, i.e. makes it more aggressive;
    ``alpha > 1`` makes it more yielding. Raises ``ValueError`` unless there are exactly two
    players and ``alpha`` is finite and strictly positive.
    """
    if len(players) != 2:
        raise ValueError(f"alpha_factors needs exactly two players, got {list(players)}")
    alpha = float(alpha)
    if not np.isfinite(alpha) or alpha <= 0.0:
        raise ValueError(f"alpha must be finite and strictly positive, got {alpha}")
    return {players[0]: 1.0, players[1]: alpha}
