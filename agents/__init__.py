"""Racing agents: controllers that map every car's state to their own input.

The GNE-MPC agent and its baselines (normalized, opponent-blind MPC, IBR), the opponent
population of the alpha studies, the RL meta-policy agent, and the online estimator of an
opponent's alpha (:class:`AlphaEstimator`) and the agent that adapts to it (:class:`AdaptiveGNEAgent`). Every agent maps the cars'
6-states ``{car: [v, e_psi, s, e_y, X, Y]}`` to its own input ``[a, delta]`` with
``act(states)``, and exposes ``stats`` and ``last_plan``. ``alpha`` is always the agent's own
shared-multiplier factor over its opponents' (``< 1`` more aggressive, ``1`` normalized).
"""
from .adaptive import AdaptiveGNEAgent
from .alpha_estimator import AlphaEstimator
from .base import (CLOSED_LOOP_D_SAFE, CLOSED_LOOP_GAME, CLOSED_LOOP_LANE_MARGIN, EGO, OPPONENT, MPCAgent, Plan,
                   SolveStats, agent_game)
from .baselines import BestResponseMPC, BlindMPCAgent, IBRAgent, NormalizedAgent
from .gne_mpc import GNEMPCAgent
from .meta_alpha import MetaAlphaAgent
from .opponents import Opponent, OpponentSpec
from .rl_driver import RLDriverAgent

__all__ = ["AdaptiveGNEAgent", "AlphaEstimator", "BestResponseMPC", "BlindMPCAgent", "CLOSED_LOOP_D_SAFE", "CLOSED_LOOP_GAME", "CLOSED_LOOP_LANE_MARGIN",
           "EGO", "GNEMPCAgent", "IBRAgent", "MetaAlphaAgent", "MPCAgent", "NormalizedAgent", "OPPONENT", "Opponent",
           "OpponentSpec", "Plan", "RLDriverAgent", "SolveStats", "agent_game"]
