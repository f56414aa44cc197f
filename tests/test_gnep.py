"""The GNEP builder: layout, factors, bounds, parameters, warm starts, bad input."""
import casadi as ca
import numpy as np
import pytest

from gne_racing_env.games import GNEP, Solution
from gne_racing_env.games.examples import facchinei


def two_row_game():
    """min ||x - 1||^2, min ||y - 1||^2 (x, y in R^2), shared x_j + y_j <= 1 for j = 1, 2."""
    game = GNEP()
    x = game.add_player("P1", 2)
    y = game.add_player("P2", 2)
    game.set_cost("P1", ca.sumsqr(x - 1))
    game.set_cost("P2", ca.sumsqr(y - 1))
    game.add_shared_constraint(x + y - 1)
    return game


def test_per_row_factors_closed_form_and_effective_multipliers():
    game = two_row_game()
    sol = game.solve(factors={"P1": [1.0, 3.0], "P2": [3.0, 1.0]})
    assert sol.converged and sol.status == "solved" and sol.residual <= 1e-8
    # row j: sigma_j = 2/(a1j + a2j), x_j = 1 - a1j/(a1j + a2j)
    np.testing.assert_allclose(sol.x["P1"], [0.75, 0.25], atol=1e-9)
    np.testing.assert_allclose(sol.x["P2"], [0.25, 0.75], atol=1e-9)
    np.testing.assert_allclose(sol.sigma, [0.5, 0.5], atol=1e-9)
    np.testing.assert_allclose(sol.multipliers["P1"], [0.5, 1.5], atol=1e-9)
    np.testing.assert_allclose(sol.multipliers["P2"], [1.5, 0.5], atol=1e-9)
    np.testing.assert_array_equal(sol.factors["P1"], [1.0, 3.0])


def test_common_scaling_of_factors_scales_sigma_only():
    game = facchinei()
    a = game.solve(factors={"P1": 1.0, "P2": 3.0})
    b = game.solve(factors={"P1": 2.0, "P2": 6.0})
    np.testing.assert_allclose(a.x["P1"], b.x["P1"], atol=1e-9)
    np.testing.assert_allclose(b.sigma, a.sigma / 2, atol=1e-9)
    np.testing.assert_allclose(a.multipliers["P2"], b.multipliers["P2"], atol=1e-9)
    # default factors are normalized: (3/4, 1/4), sigma = 1/2
    n = game.solve()
    np.testing.assert_allclose([n.x["P1"][0], n.x["P2"][0], n.sigma[0]], [0.75, 0.25, 0.5], atol=1e-9)


def test_private_inequality_equality_and_their_multipliers():
    game = GNEP()
    x = game.add_player("P1", 2)
    y = game.add_player("P2", 1)
    game.set_cost("P1", (x[0] - 2) ** 2 + (x[1] - 1) ** 2 + x[0] * y)  # cost may see y
    game.set_cost("P2", (y - 1) ** 2)
    game.add_constraint("P1", x[0] - 0.2)       # x0 <= 0.2, active (unconstrained optimum 0.45)
    game.add_equality("P1", x[1] - 3 * x[0])    # x1 = 3 x0
    sol = game.solve()
    assert sol.converged
    # L = J + mu (x1 - 3 x0) + lam (x0 - 0.2): 2(x1 - 1) + mu = 0, 2(x0 - 2) + y - 3 mu + lam = 0
    np.testing.assert_allclose(sol.x["P1"], [0.2, 0.6], atol=1e-9)
    np.testing.assert_allclose(sol.x["P2"], [1.0], atol=1e-9)
    assert sol.equality_multipliers["P1"][0] == pytest.approx(0.8, abs=1e-8)
    assert sol.inequality_multipliers["P1"][0] == pytest.approx(5.0, abs=1e-8)
    assert sol.sigma.size == 0 and sol.multipliers["P1"].size == 0


def test_bounds_are_box_bounds_of_the_mcp_without_multipliers():
    game = GNEP()
    x = game.add_player("P1", 3)
    game.set_cost("P1", ca.sumsqr(x - ca.DM([3.0, -3.0, 0.5])))
    game.add_bounds("P1", [-np.inf, -1.0, 0.0], [1.0, np.inf, 2.0])
    game.add_bounds("P1", ub=[2.0, np.inf, 0.25])   # repeated calls intersect
    sol = game.solve()
    np.testing.assert_allclose(sol.x["P1"], [1.0, -1.0, 0.25], atol=1e-9)
    c = game.compiled()
    assert c.lb.size == 3  # no multipliers for bounds
    with pytest.raises(ValueError, match="empty box"):
        game.add_bounds("P1", lb=[0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="NaN"):
        game.add_bounds("P1", lb=np.nan)
    with pytest.raises(ValueError, match="entries"):
        game.add_bounds("P1", lb=[0.0, 0.0])


def parametric_game():
    game = GNEP()
    x = game.add_player("P1", 1)
    y = game.add_player("P2", 1)
    t = game.add_parameter("target", 2)
    game.set_cost("P1", (x - t[0]) ** 2)
    game.set_cost("P2", (y - t[1]) ** 2)
    game.add_shared_constraint(x + y - 1)
    return game


def test_parameters_change_without_rebuilding():
    game = parametric_game()
    a = game.solve(params={"target": [1.0, 0.5]}, factors={"P2": 3.0})
    mcp = game.compiled().mcp
    b = game.solve(params={"target": [2.0, 2.0]}, factors={"P2": 3.0})
    assert game.compiled().mcp is mcp
    # x = t0 - a1 sigma/2, y = t1 - a2 sigma/2, x + y = 1 -> sigma = 2 (t0 + t1 - 1)/(a1 + a2)
    for sol, (t0, t1) in ((a, (1.0, 0.5)), (b, (2.0, 2.0))):
        sigma = 2 * (t0 + t1 - 1) / 4.0
        np.testing.assert_allclose([sol.x["P1"][0], sol.x["P2"][0]], [t0 - sigma / 2, t1 - 3 * sigma / 2], atol=1e-9)
    np.testing.assert_array_equal(b.params["target"], [2.0, 2.0])


def test_bad_parameters():
    game = parametric_game()
    with pytest.raises(KeyError, match="target"):
        game.solve()
    with pytest.raises(ValueError, match="target"):
        game.solve(params={"target": [1.0, np.nan]})
    with pytest.raises(ValueError, match="target"):
        game.solve(params={"target": [1.0, 2.0, 3.0]})
    with pytest.raises(ValueError, match="target"):
        game.solve(params={"target": 1.0})  # a size-2 parameter needs two entries
    with pytest.raises(KeyError, match="speed"):
        game.solve(params={"target": [1.0, 1.0], "speed": 2.0})


def test_bad_factors_and_players():
    game = facchinei()
    for bad in (0.0, -1.0, np.nan, np.inf):
        with pytest.raises(ValueError):
            game.solve(factors={"P1": bad})
    with pytest.raises(ValueError):
        game.solve(factors={"P1": [1.0, 2.0]})
    with pytest.raises(KeyError, match="P7"):
        game.solve(factors={"P7": 1.0})
    with pytest.raises(KeyError, match="P7"):
        game.set_cost("P7", 1.0)
    with pytest.raises(KeyError, match="P7"):
        game.solve(initial_guess={"P7": [0.0]})
    with pytest.raises(ValueError, match="entries"):
        game.solve(initial_guess={"P1": [0.0, 1.0]})
    with pytest.raises(ValueError, match="already exists"):
        game.add_player("P1", 1)
    with pytest.raises(ValueError, match="positive integer"):
        game.add_player("P3", 0)


def test_declaration_errors():
    game = GNEP()
    x = game.add_player("P1", 2)
    y = game.add_player("P2", 1)
    stranger = ca.SX.sym("stranger")
    with pytest.raises(ValueError, match="not allowed"):
        game.add_constraint("P1", x[0] + y)          # private constraint on another player's variable
    with pytest.raises(ValueError, match="not allowed"):
        game.add_equality("P2", y - x[1])
    with pytest.raises(ValueError, match="stranger"):
        game.set_cost("P1", x[0] * stranger)
    with pytest.raises(ValueError, match="scalar"):
        game.set_cost("P1", x)
    with pytest.raises(ValueError, match="MX"):
        game.set_cost("P1", ca.MX.sym("m"))
    game.set_cost("P1", ca.sumsqr(x))
    with pytest.raises(ValueError, match="no cost"):
        game.solve()


def test_infeasible_game_reports_failure_without_exception():
    game = GNEP()
    x = game.add_player("P1", 1)
    y = game.add_player("P2", 1)
    game.set_cost("P1", (x - 1) ** 2)
    game.set_cost("P2", (y - 1) ** 2)
    game.add_bounds("P1", lb=0.0)
    game.add_bounds("P2", lb=0.0)
    game.add_shared_constraint(x + y + 1)   # x + y <= -1 with x, y >= 0
    sol = game.solve(time_limit=5.0)
    assert not sol.converged
    assert sol.status != "solved" and isinstance(sol.status, str)
    assert sol.solve_time < 6.0


def test_warm_start_from_solution_and_dict():
    game = two_row_game()
    cold = game.solve(factors={"P2": 2.0})
    warm = game.solve(factors={"P2": 2.1}, initial_guess=cold)
    again = game.solve(factors={"P2": 2.1})
    assert warm.converged and warm.iterations <= again.iterations
    np.testing.assert_allclose(warm.x["P1"], again.x["P1"], atol=1e-8)
    primal = game.solve(factors={"P2": 2.1}, initial_guess={"P1": [0.6, 0.6]})
    np.testing.assert_allclose(primal.x["P1"], again.x["P1"], atol=1e-8)
    # 1 - a1/(a1+a2) with a = (1, 2.1)
    np.testing.assert_allclose(again.x["P1"], [1 - 1 / 3.1] * 2, atol=1e-9)


def test_the_same_problem_twice_is_solved_once_and_nothing_else_is_reused():
    game = parametric_game()
    first = game.solve(factors={"P2": 2.0}, params={"target": [2.0, 2.0]}, time_limit=5.0)
    again = game.solve(factors={"P2": 2.0}, params={"target": [2.0, 2.0]}, time_limit=1.0)
    assert again is first  # the time limit is not part of the problem
    # targets (2, 2) beyond the shared row x + y <= 1: sigma = 6 / (a1 + a2), x = 2 - 3 a1 / (a1 + a2)
    np.testing.assert_allclose(first.x["P1"], [2 - 3 / 3], atol=1e-9)
    for changed in ({"factors": {"P2": 2.5}}, {"params": {"target": [2.0, 1.9]}}, {"initial_guess": first},
                    {"tol": 1e-10}, {"method": "interior_point"}):
        options = {"factors": {"P2": 2.0}, "params": {"target": [2.0, 2.0]}, **changed}
        assert game.solve(**options) is not first
    game._last_solve = None
    fresh = game.solve(factors={"P2": 2.0}, params={"target": [2.0, 2.0]})
    assert fresh is not first and np.array_equal(fresh.x["P1"], first.x["P1"]) and np.array_equal(fresh.sigma, first.sigma)


def test_changing_the_game_rebuilds_and_rejects_stale_warm_starts():
    game = facchinei()
    old = game.solve()
    z = game.add_player("P3", 1)
    game.set_cost("P3", (z - 2) ** 2)
    new = game.solve()
    assert new.converged and new.x["P3"][0] == pytest.approx(2.0, abs=1e-9)
    with pytest.raises(KeyError, match="P3"):
        game.solve(initial_guess=old)


def test_costs_at_a_solution():
    game = facchinei()
    sol = game.solve(factors={"P1": 1.0, "P2": 3.0})   # a = 1/4: x = 7/8, y = 1/8
    costs = game.costs(sol)
    assert costs["P1"] == pytest.approx(1 / 64, abs=1e-9)
    assert costs["P2"] == pytest.approx(9 / 64, abs=1e-9)
    assert isinstance(sol, Solution)
