"""IPOPT through CasADi, silent: the one place its options are spelled.

IPOPT serves every NLP of the project: the best responses of the certificate, the racing
game's weighted-potential cold start and the opponent-blind / IBR baselines.
"""
from __future__ import annotations

import casadi as ca


def ipopt_solver(name: str, nlp: dict, **options) -> ca.Function:
    """``ca.nlpsol(name, "ipopt", nlp)`` printing nothing; ``options`` are IPOPT's own
    (``tol=1e-8``, ``max_iter=200``, ...), passed as ``ipopt.<option>``."""
    opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
            **{f"ipopt.{key}": value for key, value in options.items()}}
    return ca.nlpsol(name, "ipopt", nlp, opts)
