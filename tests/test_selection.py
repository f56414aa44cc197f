"""Sensitivities (implicit differentiation of the MCP) and bi-level selection of an equilibrium."""
import casadi as ca
import numpy as np
import pytest

from gne_racing_env.games import GNEP, select, sensitivity
from gne_racing_env.games.examples import (SELECTION_BOUNDS, facchinei, harker, harker_corner,
                                           three_cars, three_cars_closed_form, three_cars_objective)


def fd_factors(game, factors, player, row=0, h=1e-6, params=None):
    """Central finite difference of every player's x in one factor entry."""
    out = []
    for sign in (1, -1):
        f = {k: np.array(v, float) for k, v in factors.items()}
        f[player] = f[player].copy()
        f[player][row] += sign * h
        sol = game.solve(factors=f, params=params, tol=1e-12)
        assert sol.converged
        out.append(np.concatenate([sol.x[p] for p in game.players]))
    return (out[0] - out[1]) / (2 * h)


def stacked(sens, game):
    return np.vstack([sens[p] for p in game.players])


def test_factor_sensitivity_example1_closed_form_and_fd():
    game = facchinei()
    a1, a2 = 1.0, 3.0
    sol = game.solve(factors={"P1": a1, "P2": a2})
    d = stacked(sensitivity(game, sol), game)     # (2 variables, 2 factor entries)
    s = 2 * (a1 + a2) ** 2
    np.testing.assert_allclose(d, [[-a2 / s, a1 / s], [a2 / s, -a1 / s]], atol=1e-9)
    factors = {"P1": [a1], "P2": [a2]}
    for col, player in enumerate(game.players):
        np.testing.assert_allclose(d[:, col], fd_factors(game, factors, player), atol=1e-6)


def test_factor_sensitivity_three_cars_with_equalities_matches_fd():
    game = three_cars()
    factors = {"P1": [1.0], "P2": [0.7], "P3": [2.0]}
    d = stacked(sensitivity(game, game.solve(factors=factors)), game)
    for col, player in enumerate(game.players):
        np.testing.assert_allclose(d[:, col], fd_factors(game, factors, player), atol=1e-6)
    assert np.allclose(d[:, 0], 0.0)   # car 1's factor moves nothing


def test_parameter_sensitivity_with_a_strongly_active_bound_matches_fd():
    game = GNEP()
    x = game.add_player("P1", 2)
    y = game.add_player("P2", 1)
    t = game.add_parameter("t", 2)
    game.set_cost("P1", (x[0] - t[0]) ** 2 + (x[1] - 2 * t[1]) ** 2 + x[0] * y)
    game.set_cost("P2", (y - t[1]) ** 2 + 0.5 * y * x[1])
    game.add_bounds("P1", ub=[np.inf, 0.5])        # x1 <= 0.5, strongly active below
    game.add_shared_constraint(x[0] + y - 1.0)
    params = {"t": np.array([2.0, 1.5])}
    sol = game.solve(params=params, factors={"P2": 2.0}, tol=1e-12)
    assert sol.converged and sol.x["P1"][1] == pytest.approx(0.5) and sol.sigma[0] > 1e-3
    d = stacked(sensitivity(game, sol, wrt="t"), game)
    h = 1e-6
    for j in range(2):
        xs = []
        for sign in (1, -1):
            p = {"t": params["t"] + sign * h * np.eye(2)[j]}
            s = game.solve(params=p, factors={"P2": 2.0}, initial_guess=sol, tol=1e-12)
            xs.append(np.concatenate([s.x[q] for q in game.players]))
        np.testing.assert_allclose(d[:, j], (xs[0] - xs[1]) / (2 * h), atol=1e-6)
    assert d[1] == pytest.approx(np.zeros(2))     # the bounded entry stays at its bound


def test_corner_without_licq_has_zero_sensitivity():
    game = harker()
    sol = harker_corner(game, [4.0])[0]
    d = stacked(sensitivity(game, sol), game)
    np.testing.assert_allclose(d, 0.0, atol=1e-12)


def test_sensitivity_bad_input():
    game = facchinei()
    sol = game.solve()
    with pytest.raises(KeyError, match="speed"):
        sensitivity(game, sol, wrt="speed")
    import dataclasses
    with pytest.raises(ValueError, match="converged"):
        sensitivity(game, dataclasses.replace(sol, converged=False, status="stalled"))


def test_select_example1_true_optimum_is_the_normalized_point():
    game = facchinei()
    x, y = game.variables("P1"), game.variables("P2")
    J0 = (x - 1) ** 2 + (y - 0.5) ** 2
    grad = select(game, J0, method="gradient", initial_factors={"P2": 5.0})
    assert grad.success
    assert grad.factors["P2"][0] / grad.factors["P1"][0] == pytest.approx(1.0, abs=1e-5)
    assert grad.objective == pytest.approx(1 / 8, abs=1e-10)
    assert grad.solution.x["P1"][0] == pytest.approx(0.75, abs=1e-5)
    scalar = select(game, J0, method="scalar", factor_bounds=SELECTION_BOUNDS,
                    factors_of=lambda a: {"P1": a, "P2": 1 - a})
    assert scalar.scalar == pytest.approx(0.5, abs=1e-6)
    assert scalar.solution.x["P2"][0] == pytest.approx(0.25, abs=1e-6)
    # a callable objective of the Solution gives the same optimum
    costs = select(game, lambda s: sum(game.costs(s).values()), method="scalar",
                   factor_bounds=SELECTION_BOUNDS, factors_of=lambda a: {"P1": a, "P2": 1 - a})
    assert costs.scalar == pytest.approx(0.5, abs=1e-6)
    # not the paper's claim a* = 1 (x = y = 1/2): J0 there is 1/4, twice the optimum
    assert 0.25 > scalar.objective


def test_select_three_cars_runs_to_the_boundary():
    game = three_cars()
    lo, hi = SELECTION_BOUNDS
    res = select(game, three_cars_objective(game), method="scalar", factor_bounds=(lo, hi),
                 factors_of=lambda a: {"P1": 1.0, "P2": a, "P3": 1 - a})
    assert res.scalar == pytest.approx(hi, abs=1e-6)
    closed = three_cars_closed_form(1.0, hi, 1 - hi)
    for i in (1, 2, 3):
        assert res.solution.x[f"P{i}"][0] == pytest.approx(closed[f"x{i}"], abs=1e-6)
    # gradient method over (alpha_2, alpha_3) relative to car 1: also a -> 1 within the bounds
    g = select(game, three_cars_objective(game), method="gradient", factor_bounds=(1e-2, 1e2))
    a = g.factors["P2"][0] / (g.factors["P2"][0] + g.factors["P3"][0])
    assert a == pytest.approx(1e2 / (1e2 + 1e-2), abs=1e-6)
    assert g.solution.x["P2"][0] == pytest.approx(1.5 - 0.75 * a, abs=1e-6)


def test_select_bad_input():
    game = facchinei()
    x = game.variables("P1")
    with pytest.raises(ValueError, match="method"):
        select(game, x ** 2, method="newton")
    with pytest.raises(ValueError, match="factor_bounds"):
        select(game, x ** 2, factor_bounds=(0.0, 1.0))
    solo = GNEP()
    z = solo.add_player("P1", 1)
    solo.set_cost("P1", z ** 2)
    with pytest.raises(ValueError, match="shared"):
        select(solo, z ** 2)
    with pytest.raises(ValueError, match="scalar"):
        select(game, ca.vertcat(x, x))


def test_corollary2_own_cost_never_worsens_as_own_factor_shrinks():
    """Separable strongly convex costs, one quadratic block-diagonal shared row: dJ_i/da_i >= 0."""
    rng = np.random.default_rng(3)
    game = GNEP()
    xs = [game.add_player(f"P{i}", 2) for i in range(3)]
    targets = rng.uniform(1.0, 2.0, size=(3, 2))
    for i, x in enumerate(xs):
        game.set_cost(f"P{i}", ca.sumsqr(x - targets[i]) + 0.3 * x[0] ** 2)
    game.add_shared_constraint(sum(0.5 * ca.sumsqr(x) for x in xs) - 1.0)
    for _ in range(3):
        factors = {f"P{i}": float(a) for i, a in enumerate(rng.uniform(0.2, 5.0, size=3))}
        sol = game.solve(factors=factors)
        assert sol.converged and sol.sigma[0] > 1e-6
        d = sensitivity(game, sol)
        for i, x in enumerate(xs):
            grad_own = 2 * (sol.x[f"P{i}"] - targets[i]) + np.array([0.6 * sol.x[f"P{i}"][0], 0.0])
            assert grad_own @ d[f"P{i}"][:, i] >= -1e-12
