"""IPOPT through CasADi, silent: the one place its options are spelled.

IPOPT serves every NLP of the project: the best responses of the certificate, the racing
game's weighted-potential cold start and the opponent-blind / IBR baselines.
"""
from __future__ import annotations

import math
import sys

import casadi as ca

from .jit import CompiledNlpsol
from .solvers.base import Limits

#: The time limit (s) standing for a spent one: ``Limits`` takes only positive limits.
_AT_ONCE = 1e-12

class Deadline(ca.Callback):
    """An IPOPT iteration callback that stops a solve before it would pass a wall-clock deadline.

    Called after every iteration, it stops the solve by the MCP solvers' rule
    (:class:`~gne_racing_env.games.solvers.base.Limits`): when the next iteration, if it took as
    long as the longest one so far, would end past the deadline (measured in three-car
    closed-loop races, stopping once the deadline had passed overran a 0.1 s budget by 3-7 ms:
    the iteration in progress). IPOPT then ends with status ``User_Requested_Stop``
    (``stats()["success"]`` false). :meth:`start` sets the deadline before each call; ``None`` or
    ``inf`` means none. It reads none of the iterate (every input is empty, so CasADi copies
    nothing), so one serves any NLP; keep a reference for as long as the solver lives.
    """

    def __init__(self):
        ca.Callback.__init__(self)
        self.limits = Limits(sys.maxsize, math.inf)
        self.construct("deadline", {})

    def start(self, time_limit: float | None) -> None:
        """Stop the next solve ``time_limit`` wall seconds from now (``None``: never; ``<= 0``:
        after its first iteration)."""
        seconds = math.inf if time_limit is None else max(time_limit, _AT_ONCE)
        self.limits = Limits(sys.maxsize, seconds)

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "stop"

    def get_sparsity_in(self, i):
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        self.limits.tick()
        return [1 if self.limits.exceeded() == "time_limit" else 0]


def ipopt_solver(name: str, nlp: dict, deadline: Deadline | None = None, compiled: bool = False,
                 **options) -> ca.Function | CompiledNlpsol:
    """``ca.nlpsol(name, "ipopt", nlp)`` printing nothing; ``options`` are IPOPT's own
    (``tol=1e-8``, ``max_iter=200``, ...), passed as ``ipopt.<option>``; ``deadline``: a
    :class:`Deadline` that can stop a solve; ``compiled``: a :class:`~.jit.CompiledNlpsol`
    (its functions compiled to C by the project's policy; for the NLPs solved every race step)."""
    opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
            **{f"ipopt.{key}": value for key, value in options.items()}}
    if deadline is not None:
        opts["iteration_callback"] = deadline
    return CompiledNlpsol(name, "ipopt", nlp, opts) if compiled else ca.nlpsol(name, "ipopt", nlp, opts)
