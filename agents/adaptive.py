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

This is a simple rule, not yet grounded in the alpha response map (not
built yet); the rule's pieces are arguments so that the map can set them.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from gne_racing_env.checks import positive_float
from gne_racing_env.racing.game import GameConfig, RacingGame
from gne_racing_env.racing.track import Track
from gne_racing_env.racing.vehicle import VehicleParams

from .alpha_estimator import AlphaEstimator
from .base import CLOSED_LOOP_GAME, EGO, OPPONENT
from .gne_mpc import GNEMPCAgent


class AdaptiveGNEAgent(GNEMPCAgent):
    """A :class:`GNEMPCAgent` whose alpha follows its estimate of the opponent's (module docstring).

    Args:
        agent_id, opponent: own car and the car it reads.
        track, vehicle_params, config, game, tol, time_limit: as :class:`GNEMPCAgent`; the
            estimator shares the agent's game.
        default_alpha: alpha while nothing is known or the opponent is not a GNE agent.
        alpha_bounds: ``(low, high)`` clip of the consistent answer ``1 / alpha_hat``.
        other_threshold: ``p_other`` above which the opponent counts as not a GNE agent.
        estimator_options: keyword arguments of :class:`AlphaEstimator` (grid, noise, ...).

    Attributes:
        estimator: the :class:`AlphaEstimator`; history: one dict per step since
        :meth:`reset`, ``{"alpha_hat", "low", "high", "p_other", "informative", "alpha"}``
        (the estimate, its 90% interval, and the alpha the agent then played).
    """

    def __init__(self, agent_id: str = EGO, opponent: str = OPPONENT, track: Track | str = "L",
                 vehicle_params: VehicleParams | Sequence[VehicleParams] | None = None,
                 config: GameConfig = CLOSED_LOOP_GAME, game: RacingGame | None = None, default_alpha: float = 1.0,
                 alpha_bounds: tuple[float, float] = (0.05, 20.0), other_threshold: float = 0.5,
                 tol: float = 1e-6, time_limit: float = 0.5, estimator_options: dict | None = None):
        super().__init__(agent_id, track=track, alpha=default_alpha, vehicle_params=vehicle_params, config=config,
                         tol=tol, time_limit=time_limit, game=game)
        low, high = positive_float("alpha_bounds[0]", alpha_bounds[0]), positive_float("alpha_bounds[1]", alpha_bounds[1])
        if not low <= high:
            raise ValueError(f"alpha_bounds must be (low, high) with low <= high, got {alpha_bounds!r}")
        if not 0.0 < other_threshold <= 1.0:
            raise ValueError(f"other_threshold must be in (0, 1], got {other_threshold!r}")
        self.default_alpha = positive_float("default_alpha", default_alpha)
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
        if not est.informative or est.p_other > self.other_threshold:
            return self.default_alpha
        return float(np.clip(1.0 / est.alpha, *self.alpha_bounds))

    def act(self, states) -> np.ndarray:
        """Update the estimate with ``states``, re-set alpha, then act as :class:`GNEMPCAgent`."""
        self.estimator.update(states)
        self.alpha = self.choose_alpha()
        est = self.estimator
        low, high = est.interval(0.9)
        self.history.append({"alpha_hat": est.alpha, "low": low, "high": high, "p_other": est.p_other,
                             "informative": est.informative, "alpha": self.alpha})
        return super().act(states)
