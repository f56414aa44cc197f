"""Equilibrium certificate: each player's best response with the others held fixed.

For every player ``i`` the NLP ``min_{x^i} J_i(x^i, x^{-i}*)`` subject to ``h_i = 0``,
``g_i <= 0``, ``lb_i <= x^i <= ub_i`` and the shared ``s(x^i, x^{-i}*) <= 0`` is solved with
IPOPT (CasADi ``nlpsol``), started at the candidate ``x^i*``. An inequality row the candidate
violates by ``v > 0`` (e.g. within the MCP solver's tolerance) is relaxed to ``<= v`` so the
candidate stays feasible for its own best response; the violation itself is reported
(``feasibility``) and judged against ``tol``. The player's *gap* is
``J_i(x*) - J_i(best response)``: zero (up to solver tolerance) at an equilibrium, positive
when the player can improve unilaterally. IPOPT is a local method, so for a player whose
problem is not convex the certificate is local. The NLPs are built once per game and reused.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .ipopt import ipopt_solver

#: IPOPT statuses accepted as a computed best response.
_OK = {"Solve_Succeeded", "Solved_To_Acceptable_Level"}


@dataclass(frozen=True)
class CertificateReport:
    """Outcome of :func:`verify`.

    ``gaps[player] = J_i(x*) - J_i(best response)`` (cost units; > 0 means the player can
    improve); ``best_responses``/``best_costs`` the NLP solutions; ``statuses`` IPOPT's return
    status per player; ``feasibility`` the largest violation of any constraint or bound at
    ``x*`` (0 if feasible); ``kkt_residual`` the MCP natural residual (inf-norm) at the full
    primal-dual point. ``is_equilibrium``: feasible within ``tol``, every best response
    computed, and every gap ``<= tol * (1 + |J_i(x*)|)``.
    """

    gaps: dict[str, float]
    costs: dict[str, float]
    best_costs: dict[str, float]
    best_responses: dict[str, np.ndarray]
    statuses: dict[str, str]
    feasibility: float
    kkt_residual: float
    tol: float
    is_equilibrium: bool


def verify(game, sol, tol: float = 1e-6) -> CertificateReport:
    """Certify ``sol`` (a :class:`~gne_racing_env.games.gnep.Solution`, possibly edited) for ``game``."""
    if not tol > 0:
        raise ValueError(f"tol must be positive, got {tol}")
    c = game.compiled()
    x = game.pack_x(sol.x)
    p = game.pack_params(sol.params)
    z = game.pack(sol)
    kkt = float(c.mcp.natural_residual(z, game.theta(sol)))
    feasibility = max(0.0, float(c.violation(x, p)))
    costs = game.costs(sol)
    solvers = _best_response_nlps(game)
    offsets = np.cumsum([0] + c.n_x)
    gaps, best_costs, best, statuses = {}, {}, {}, {}
    for i, name in enumerate(game.players):
        nlp = solvers[name]
        own = slice(offsets[i], offsets[i + 1])
        others = np.concatenate([x[:own.start], x[own.stop:]])
        q = np.concatenate([others, p])
        # inequalities may keep the candidate's own (solver-tolerance) violation, so that the
        # feasible set always contains x^i* (feasibility is judged separately, above)
        ubg = np.maximum(nlp["ubg"], np.where(nlp["inequality"], np.asarray(nlp["g"](x[own], q)).reshape(-1), 0.0))
        r = nlp["solver"](x0=x[own], p=q, lbx=nlp["lbx"], ubx=nlp["ubx"], lbg=nlp["lbg"], ubg=ubg)
        statuses[name] = nlp["solver"].stats()["return_status"]
        best[name] = np.asarray(r["x"]).reshape(-1)
        best_costs[name] = float(r["f"])
        gaps[name] = costs[name] - best_costs[name]
    ok = (feasibility <= tol
          and all(s in _OK for s in statuses.values())
          and all(gaps[n] <= tol * (1.0 + abs(costs[n])) for n in gaps))
    return CertificateReport(gaps, costs, best_costs, best, statuses, feasibility, kkt, tol, bool(ok))


def _best_response_nlps(game) -> dict:
    """One IPOPT solver per player, parametrized by the other players' variables and the parameters."""
    return game.derived("best_response_nlps", lambda: _build_best_response_nlps(game))


def _build_best_response_nlps(game) -> dict:
    P = game.compiled().p_sym
    shared = game.shared_rows()
    problems = {name: game.player_problem(name) for name in game.players}
    out = {}
    for name, player in problems.items():
        others = [q.x for q in problems.values() if q is not player]
        h = ca.vertcat(*player.equalities) if player.equalities else ca.SX(0, 1)
        g = ca.vertcat(*player.inequalities) if player.inequalities else ca.SX(0, 1)
        cons = ca.vertcat(h, g, shared)
        q = ca.vertcat(*others, P)
        nlp = {"x": player.x, "p": q, "f": player.cost, "g": cons}
        out[name] = {
            "solver": ipopt_solver(f"best_response_{name}", nlp, tol=1e-10, acceptable_tol=1e-8, max_iter=1000,
                                   bound_relax_factor=0.0, constr_viol_tol=1e-10),
            "lbx": player.lb, "ubx": player.ub,
            "lbg": np.concatenate([np.zeros(h.numel()), np.full(g.numel() + shared.numel(), -np.inf)]),
            "ubg": np.zeros(cons.numel()),
            "inequality": np.arange(cons.numel()) >= h.numel(),
            "g": ca.Function(f"constraints_{name}", [player.x, q], [cons]),
        }
    return out
