"""Racing agents: the GNE-MPC agent, its baselines (normalized, opponent-blind MPC, IBR), the
alpha meta-policy agent and the learned driver (:class:`RLDriverAgent`).

Every agent maps the cars' 6-states ``{car: [v, e_psi, s, e_y, X, Y]}`` to its own input
``[a, delta]`` with ``act(states)``, and exposes ``stats`` and ``last_plan``.
"""
from .base import CLOSED_LOOP_D_SAFE, CLOSED_LOOP_LANE_MARGIN, MPCAgent, Plan, SolveStats, closed_loop_game
from .baselines import BestResponseMPC, BlindMPCAgent, IBRAgent, NormalizedAgent
from .gne_mpc import GNEMPCAgent
from .meta_alpha import MetaAlphaAgent
from .rl_driver import RLDriverAgent

__all__ = ["BestResponseMPC", "BlindMPCAgent", "CLOSED_LOOP_D_SAFE", "CLOSED_LOOP_LANE_MARGIN", "GNEMPCAgent",
           "IBRAgent", "MetaAlphaAgent", "MPCAgent", "NormalizedAgent", "Plan", "RLDriverAgent", "SolveStats", "closed_loop_game"]
