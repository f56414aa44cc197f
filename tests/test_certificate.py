"""Best-response certificate: true equilibria accepted, perturbed points rejected with the right gap."""
import dataclasses

import numpy as np
import pytest

from gne_racing_env.games import verify
from gne_racing_env.games.examples import facchinei, harker, harker_corner, harker_shared_branch, three_cars


def moved(sol, **x):
    return dataclasses.replace(sol, x={**sol.x, **{k: np.atleast_1d(np.asarray(v, float)) for k, v in x.items()}})


def test_accepts_non_normalized_equilibria():
    game = facchinei()
    for factors in ({"P1": 1.0, "P2": 1.0}, {"P1": 1.0, "P2": 9.0}, {"P1": 4.0, "P2": 1.0}):
        report = game.verify(game.solve(factors=factors))
        assert report.is_equilibrium
        assert max(abs(g) for g in report.gaps.values()) < 1e-7
        assert report.kkt_residual < 1e-8 and report.feasibility < 1e-8
    game = three_cars()
    report = verify(game, game.solve(factors={"P1": 1.0, "P2": 0.2, "P3": 3.0}))
    assert report.is_equilibrium and set(report.statuses.values()) <= {"Solve_Succeeded", "Solved_To_Acceptable_Level"}


def test_rejects_a_feasible_perturbation_with_the_closed_form_gap():
    game = facchinei()
    sol = game.solve()                        # (3/4, 1/4)
    report = game.verify(moved(sol, P1=0.7))  # feasible, but P1's best response is 0.75
    assert not report.is_equilibrium
    assert report.gaps["P1"] == pytest.approx(0.3 ** 2 - 0.25 ** 2, abs=1e-7)
    assert report.best_responses["P1"][0] == pytest.approx(0.75, abs=1e-6)
    # and P2 can now grow y to 0.3: gap (1/4 - 1/2)^2 - (0.3 - 1/2)^2
    assert report.gaps["P2"] == pytest.approx(0.0625 - 0.04, abs=1e-7)
    assert report.kkt_residual > 1e-3


def test_rejects_an_infeasible_point():
    game = facchinei()
    report = game.verify(moved(game.solve(), P1=0.8))   # x + y = 1.05 > 1
    assert not report.is_equilibrium
    assert report.feasibility == pytest.approx(0.05, abs=1e-8)   # the MCP was solved to tol 1e-8


def test_certificate_is_independent_of_the_factors_harker():
    game = harker()
    sol = harker_shared_branch(game, [4.0])[0]
    assert game.verify(sol).is_equilibrium
    corner = harker_corner(game, [4.0])[0]
    assert game.verify(corner).is_equilibrium                  # (10, 5): a GNE although LICQ fails
    # every (t, 15 - t) with 9 <= t <= 10 is a GNE, whatever factors produced the Solution
    assert game.verify(moved(sol, P1=9.5, P2=5.5)).is_equilibrium
    # (8.5, 6.5): player 1's best response to x2 = 6.5 is 25/3, the gap (8.5 - 25/3)^2 = 1/36
    report = game.verify(moved(sol, P1=8.5, P2=6.5))
    assert not report.is_equilibrium
    assert report.gaps["P1"] == pytest.approx(1 / 36, abs=1e-7)
    with pytest.raises(ValueError):
        game.verify(sol, tol=0.0)


def test_violation_within_tolerance_does_not_break_best_responses():
    # x2 - x3 <= 0 is constant for car 1; a 1e-9 violation (solver tolerance) must not make
    # car 1's best-response NLP infeasible
    game = three_cars()
    sol = game.solve()
    nudged = moved(sol, P2=sol.x["P2"] + np.array([1e-9, 0.0]), P3=sol.x["P3"] - np.array([1e-9, 0.0]))
    report = game.verify(nudged)
    assert report.feasibility == pytest.approx(2e-9 + max(0.0, sol.x["P2"][0] - sol.x["P3"][0]), abs=1e-9)
    assert report.is_equilibrium
    assert set(report.statuses.values()) <= {"Solve_Succeeded", "Solved_To_Acceptable_Level"}


def test_a_failed_best_response_is_never_certified(monkeypatch):
    """IPOPT stopped at 0 iterations returns the start point: zero gaps, yet nothing is proven."""
    import casadi as ca

    nlpsol = ca.nlpsol

    def no_iterations(name, plugin, nlp, opts):
        return nlpsol(name, plugin, nlp, {**opts, "ipopt.max_iter": 0})

    monkeypatch.setattr(ca, "nlpsol", no_iterations)
    game = facchinei()
    report = game.verify(moved(game.solve(), P1=0.7))  # not an equilibrium: P1's best response is 0.75
    assert report.statuses == {"P1": "Maximum_Iterations_Exceeded", "P2": "Maximum_Iterations_Exceeded"}
    assert report.gaps == {"P1": 0.0, "P2": 0.0} and report.feasibility == 0.0
    assert not report.is_equilibrium
