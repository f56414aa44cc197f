"""Racing agents: the GNE-MPC agent and its baselines (normalized, opponent-blind MPC, IBR).

Every agent maps the cars' 6-states ``{car: [v, e_psi, s, e_y, X, Y]}`` to its own input
``[a, delta]`` with ``act(states)``, and exposes ``stats`` and ``last_plan``.
"""
from .base import MPCAgent, Plan, SolveStats
from .baselines import BestResponseMPC, BlindMPCAgent, IBRAgent, NormalizedAgent
from .gne_mpc import GNEMPCAgent

__all__ = ["BestResponseMPC", "BlindMPCAgent", "GNEMPCAgent", "IBRAgent", "MPCAgent", "NormalizedAgent", "Plan",
           "SolveStats"]
