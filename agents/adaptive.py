"""The adaptive GNE-MPC agent: read the opponent's alpha, answer with consistent beliefs.

Every step the agent feeds the cars' states to its :class:`~agents.alpha_estimator.AlphaEstimator`
and re-sets its own alpha before it plans (rebuilding nothing):

- while the estimator has learned nothing (``not informative``), or believes the opponent is
  not a GNE agent (``p_other > other_threshold``, e.g. the opponent-blind MPC), it plays
  ``default_alpha`` (1: the normalized equilibrium, the safest in the project's evaluation:
  2.7% contact against the population, README);
- otherwise it plays the *consistent* answer ``1 / alpha_hat`` clipped to ``alpha_bounds``:
  if the opponent prices the collision rows ``alpha_hat`` times our price, our factor over
  its factor is ``1 / alpha_hat``, both cars then solve for the same equilibrium and each
  predicts the other's plan (an aggressive opponent is yielded to, a yielding one pressed).

- or, given ``best_response`` (pairs ``(opponent alpha, ego alpha)``, e.g. the best response
  of an alpha response map or its answers with contact priced, :func:`load_best_response`), that
  response at ``alpha_hat``:
  piecewise linear in ``log alpha`` between the pairs, constant beyond the end ones, then
  clipped to ``alpha_bounds``;
- or, given a map's scores (:class:`ResponseScores`, :func:`load_response_scores`: the mean
  ``win - price * contact`` of every ego alpha against every opponent alpha), the **Bayes
  response**: the ego alpha of the map with the highest score expected under the estimator's
  whole posterior over the opponent's alpha, from the first step on (before anything is learned
  the posterior is the prior, and the answer is the best single alpha against it). It replaces
  the point estimate's answer, which jumps across a step of the map's best response with every
  move of ``alpha_hat``, and the fixed ``default_alpha`` while nothing is known. ``default_alpha``
  stays the answer to an opponent that is not a GNE agent (the map holds none).

The consistent answer agrees in direction with the best response of the 16-start pilot map on
the paper's start (``docs/respond_paper_mc_pilot``: yield to aggressive opponents, press yielding
ones) in six of its seven columns; a map of at least 200 starts per cell is what
``best_response`` is meant for.
"""
from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gne_racing_env.checks import positive_float
from gne_racing_env.racing.game import GameConfig, RacingGame
from gne_racing_env.racing.track import Track
from gne_racing_env.racing.vehicle import VehicleParams

from .alpha_estimator import AlphaEstimator
from .base import CLOSED_LOOP_GAME, EGO, OPPONENT
from .gne_mpc import GNEMPCAgent


#: The default clip ``(low, high)`` of the agent's answers.
ALPHA_BOUNDS = (0.05, 20.0)
#: The default ``p_other`` above which the opponent counts as not a GNE agent.
OTHER_THRESHOLD = 0.5


class AdaptiveGNEAgent(GNEMPCAgent):
    """A :class:`GNEMPCAgent` whose alpha follows its estimate of the opponent's (module docstring).

    Args:
        agent_id, opponent: own car and the car it reads.
        track, vehicle_params, config, game, tol, time_limit: as :class:`GNEMPCAgent`; the
            estimator shares the agent's game.
        default_alpha: alpha while nothing is known or the opponent is not a GNE agent.
        alpha_bounds: ``(low, high)`` clip of the consistent answer ``1 / alpha_hat``.
        other_threshold: ``p_other`` above which the opponent counts as not a GNE agent.
        best_response: ``[(opponent_alpha, ego_alpha), ...]`` to answer with instead of
            ``1 / alpha_hat``, or a :class:`ResponseScores` for the Bayes response (module
            docstring); ``None``: the consistent answer.
        estimator_options: keyword arguments of :class:`AlphaEstimator` (grid, noise, ...).

    Attributes:
        estimator: the :class:`AlphaEstimator`; history: one dict per step since
        :meth:`reset`, ``{"alpha_hat", "low", "high", "p_other", "informative", "alpha"}``
        (the estimate, its 90% interval, and the alpha the agent then played).
    """

    def __init__(self, agent_id: str = EGO, opponent: str = OPPONENT, track: Track | str = "L",
                 vehicle_params: VehicleParams | Sequence[VehicleParams] | None = None,
                 config: GameConfig = CLOSED_LOOP_GAME, game: RacingGame | None = None, default_alpha: float = 1.0,
                 alpha_bounds: tuple[float, float] = ALPHA_BOUNDS, other_threshold: float = OTHER_THRESHOLD,
                 best_response: "Sequence[tuple[float, float]] | ResponseScores | None" = None,
                 tol: float = 1e-6, time_limit: float = 0.5, estimator_options: dict | None = None):
        super().__init__(agent_id, track=track, alpha=default_alpha, vehicle_params=vehicle_params, config=config,
                         tol=tol, time_limit=time_limit, game=game)
        low, high = positive_float("alpha_bounds[0]", alpha_bounds[0]), positive_float("alpha_bounds[1]", alpha_bounds[1])
        if not low <= high:
            raise ValueError(f"alpha_bounds must be (low, high) with low <= high, got {alpha_bounds!r}")
        if not 0.0 < other_threshold <= 1.0:
            raise ValueError(f"other_threshold must be in (0, 1], got {other_threshold!r}")
        self.default_alpha = positive_float("default_alpha", default_alpha)
        self.best_response = (best_response if best_response is None or isinstance(best_response, ResponseScores)
                              else log_table(best_response))
        self.alpha_bounds, self.other_threshold = (low, high), float(other_threshold)
        self.estimator = AlphaEstimator(agent_id, opponent, game=self.game, **(estimator_options or {}))
        self.history: list[dict] = []
        self.estimator.reset()

    def reset(self) -> None:
        """A new race: estimator at its prior, alpha back to ``default_alpha``, history cleared."""
        super().reset()
        self.estimator.reset()
        self.alpha = self.default_alpha
        self.history = []

    def choose_alpha(self) -> float:
        """The rule of the module docstring, from the estimator's current belief."""
        est = self.estimator
        if est.p_other > self.other_threshold:
            return self.default_alpha
        if isinstance(self.best_response, ResponseScores):
            return float(np.clip(self.best_response.bayes_response(est.log_grid, est.posterior), *self.alpha_bounds))
        if not est.informative:
            return self.default_alpha
        if self.best_response is None:
            return float(np.clip(1.0 / est.alpha, *self.alpha_bounds))
        return float(answer_at(self.best_response, est.alpha, self.alpha_bounds))

    def act(self, states) -> np.ndarray:
        """Update the estimate with ``states`` (and the agent's own previous solve as the
        estimator's ``reference``), re-set alpha, then act as :class:`GNEMPCAgent`."""
        self.estimator.update(states, reference=self.last_act_solution)
        self.alpha = self.choose_alpha()
        est = self.estimator
        low, high = est.interval(0.9)
        self.history.append({"alpha_hat": est.alpha, "low": low, "high": high, "p_other": est.p_other,
                             "informative": est.informative, "alpha": self.alpha})
        return super().act(states)


@dataclass(frozen=True)
class ResponseScores:
    """A response map's mean score per race, ``win - price * contact`` (in wins), of every ego
    alpha (rows of ``scores``) against every opponent alpha (columns), for the Bayes response."""

    ego_alphas: np.ndarray
    opponent_alphas: np.ndarray
    scores: np.ndarray

    def __post_init__(self):
        ego, opponent = np.asarray(self.ego_alphas, float), np.asarray(self.opponent_alphas, float)
        scores = np.asarray(self.scores, float)
        if scores.shape != (ego.size, opponent.size) or not ego.size or not opponent.size:
            raise ValueError(f"scores must be (ego alphas, opponent alphas) = ({ego.size}, {opponent.size}), "
                             f"got {scores.shape}")
        if not (np.isfinite(scores).all() and (ego > 0).all() and (opponent > 0).all() and np.isfinite(ego).all()
                and np.isfinite(opponent).all() and (np.diff(opponent) > 0).all()):
            raise ValueError("alphas must be positive and finite (opponent alphas increasing), scores finite")
        object.__setattr__(self, "ego_alphas", ego)
        object.__setattr__(self, "opponent_alphas", opponent)
        object.__setattr__(self, "scores", scores)

    def expected(self, log_alpha: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """Expected score of every ego alpha against an opponent whose ``log alpha`` is at
        ``log_alpha`` with probabilities ``weights`` (each row linear in ``log`` opponent alpha
        between the map's columns, constant beyond its ends)."""
        columns = np.log(self.opponent_alphas)
        return np.array([np.interp(log_alpha, columns, row) for row in self.scores]) @ np.asarray(weights, float)

    def bayes_response(self, log_alpha: np.ndarray, weights: np.ndarray) -> float:
        """The ego alpha with the highest :meth:`expected` score (ties: the first, most aggressive)."""
        return float(self.ego_alphas[int(np.argmax(self.expected(log_alpha, weights)))])


def answer_at(table: tuple[np.ndarray, np.ndarray], alpha_hat, bounds: tuple[float, float]):
    """The answer of a :func:`log_table` at the opponent alpha(s) ``alpha_hat``: log-linear between
    its pairs, constant beyond the end ones, clipped to ``bounds``."""
    opponent, ego = table
    return np.clip(np.exp(np.interp(np.log(alpha_hat), opponent, ego)), *bounds)


def log_table(pairs: Sequence[tuple[float, float]]) -> tuple[np.ndarray, np.ndarray]:
    """``(log opponent alphas, log ego alphas)`` of ``pairs``, sorted; ``ValueError`` on bad pairs."""
    try:
        table = np.array(pairs, dtype=float)
    except (TypeError, ValueError):
        table = np.empty((0, 0))
    if table.ndim != 2 or table.shape[1:] != (2,) or len(table) == 0:
        raise ValueError(f"best_response must be (opponent_alpha, ego_alpha) pairs, got {pairs!r}")
    if not (np.isfinite(table).all() and (table > 0).all()):
        raise ValueError(f"best_response alphas must be positive and finite, got {pairs!r}")
    table = table[np.argsort(table[:, 0])]
    if len(np.unique(table[:, 0])) != len(table):
        raise ValueError(f"best_response has an opponent alpha twice: {pairs!r}")
    return np.log(table[:, 0]), np.log(table[:, 1])


def load_best_response(path: str | Path, price: float | None = None) -> list[tuple[float, float]]:
    """The best response ``[(opponent_alpha, ego_alpha), ...]`` of a response map's
    ``results.json`` (``gne-race respond``), for :class:`AdaptiveGNEAgent`'s ``best_response``:
    the map's ``best_response`` (most wins within the normalized pair's contact rate), or with
    ``price`` the answers of its priced headroom at that contact price (in wins, e.g. ``1.0``:
    the best mean ``win - price * contact``)."""
    try:
        results = json.loads(Path(path).read_text())
        if price is None:
            rows = results["best_response"]
        else:
            priced = {float(p["price"]): p["answers"] for p in results["priced_headroom"]}
            if float(price) not in priced:
                raise KeyError(f"price {price:g} (the map has {', '.join(f'{k:g}' for k in priced)})")
            rows = priced[float(price)]
        return [(float(r["opponent_alpha"]), float(r["ego_alpha"])) for r in rows]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"no response map's best response in {path}: {exc}") from None


def load_response_scores(path: str | Path, price: float = 0.0) -> ResponseScores:
    """The :class:`ResponseScores` of a response map's ``results.json`` (``gne-race respond``):
    every cell's ``win_rate - price * crash_rate`` (``price`` in wins per contact, >= 0)."""
    if not (np.isfinite(price) and price >= 0):
        raise ValueError(f"the contact price must be a finite number of wins >= 0, got {price!r}")
    try:
        results = json.loads(Path(path).read_text())
        ego, opponent = results["config"]["ego_alphas"], results["config"]["opponent_alphas"]
        cells = {(c["ego_alpha"], c["opponent_alpha"]): c for c in results["cells"].values()}
        scores = [[cells[e, o]["win_rate"] - price * cells[e, o]["crash_rate"] for o in opponent] for e in ego]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"no response map's cells in {path}: {exc}") from None
    return ResponseScores(np.array(ego), np.array(opponent), np.array(scores))
