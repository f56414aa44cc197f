"""The paper's examples: closed forms over factor grids, both Harker equilibria, the CLI table."""
import json

import numpy as np
import pytest

from gne_racing_env.cli import COMMANDS, main
from gne_racing_env.games import examples as ex
from gne_racing_env.games import jumps


def test_facchinei_grid():
    game = ex.facchinei()
    for a1, a2 in ex.FACCHINEI_GRID + [(1.0, 1e-2), (1e-2, 1.0)]:
        sol = game.solve(factors={"P1": a1, "P2": a2})
        a = a1 / (a1 + a2)
        assert sol.converged
        assert sol.x["P1"][0] == pytest.approx(1 - a / 2, abs=1e-6)
        assert sol.x["P2"][0] == pytest.approx(a / 2, abs=1e-6)
        assert sol.sigma[0] == pytest.approx(1 / (a1 + a2), abs=1e-6)


def test_three_cars_grid_and_normalized_value():
    game = ex.three_cars()
    normalized = game.solve()
    assert normalized.x["P2"][0] == pytest.approx(1.125, abs=1e-9)
    assert normalized.x["P3"][0] == pytest.approx(1.125, abs=1e-9)
    for a1, a2, a3 in ex.THREE_CARS_GRID:
        sol = game.solve(factors={"P1": a1, "P2": a2, "P3": a3})
        a = a2 / (a2 + a3)
        expected = {"P1": [1.0, 1.0], "P2": [1.5 - 0.75 * a, 1 - 0.75 * a], "P3": [1.5 - 0.75 * a, 0.75 * (1 - a)]}
        for p, v in expected.items():
            np.testing.assert_allclose(sol.x[p], v, atol=1e-6)
        assert game.verify(sol).is_equilibrium


def test_harker_both_equilibria_from_different_starts():
    game = ex.harker()
    shared = ex.harker_shared_branch(game)
    free = ex.harker_free_branch(game)
    for alpha, s, f in zip(ex.HARKER_GRID, shared, free):
        d = 8 * alpha - 9
        assert s.converged and f.converged
        assert s.x["P1"][0] == pytest.approx((72 * alpha - 69) / d, abs=1e-6)
        assert s.x["P2"][0] == pytest.approx((48 * alpha - 66) / d, abs=1e-6)
        assert s.sigma[0] == pytest.approx(8 / d, abs=1e-6)
        np.testing.assert_allclose([f.x["P1"][0], f.x["P2"][0], f.sigma[0]], [5.0, 9.0, 0.0], atol=1e-6)
    # the normalized solution (alpha = 1 < 21/8) is the free one
    normalized = game.solve()
    np.testing.assert_allclose([normalized.x["P1"][0], normalized.x["P2"][0]], [5.0, 9.0], atol=1e-6)
    with pytest.raises(ValueError):
        ex.harker_shared_closed_form(2.0)


def test_harker_corner_is_a_third_mcp_solution():
    game = ex.harker()
    for alpha, sol in zip(ex.HARKER_GRID, ex.harker_corner(game)):
        assert sol.converged
        np.testing.assert_allclose([sol.x["P1"][0], sol.x["P2"][0]], [10.0, 5.0], atol=1e-6)
        assert sol.sigma[0] == pytest.approx(7 / (4 * alpha), abs=1e-6)
    assert game.verify(sol).is_equilibrium


def test_examples_command_json(tmp_path, capsys):
    assert {"examples", "demo"} <= {command.name for command in COMMANDS}
    path = tmp_path / "out" / "examples.json"
    assert main(["examples", "--json", str(path)]) == 0
    out = capsys.readouterr().out
    assert "| example |" in out and "facchinei_selection" in out
    records = json.loads(path.read_text())
    assert {r["example"] for r in records} == {"facchinei", "three_cars", "harker_shared", "harker_free",
                                               "harker_corner", "facchinei_selection", "three_cars_selection"}
    for r in records:
        assert {"example", "factors", "computed", "expected", "max_abs_error"} <= set(r)
        assert r["max_abs_error"] <= 1e-6, r
    sel = {r["example"]: r for r in records if r["example"].endswith("selection")}
    # the true optimum of Example 1 is a = 1/2, flagged against the paper's a* = 1
    assert sel["facchinei_selection"]["computed"]["a"] == pytest.approx(0.5, abs=1e-6)
    assert sel["facchinei_selection"]["paper_claim"]["a"] == 1.0 and "slip" in sel["facchinei_selection"]["note"]
    assert sel["three_cars_selection"]["computed"]["x2"] == pytest.approx(1.5 - 0.75 * ex.SELECTION_BOUNDS[1], abs=1e-6)


def test_examples_command_bad_tol(capsys):
    assert main(["examples", "--tol", "-1"]) == 2
    assert "--tol" in capsys.readouterr().err


def test_trace_follows_the_shared_branch_and_jumps_where_it_ends():
    game = ex.harker()
    alphas = [3.0, 2.8, 2.7, 1.0]   # the shared branch exists for alpha >= 21/8 only
    sols = game.trace([{"P2": a} for a in alphas], initial_guess={"P1": 9.5, "P2": 5.5})
    assert all(s.converged for s in sols)
    for a, s in zip(alphas[:3], sols):
        assert s.x["P1"][0] == pytest.approx(ex.harker_shared_closed_form(a)["x1"], abs=1e-6)
        assert s.iterations <= 10 or a == alphas[0]     # warm-started continuation is cheap
    np.testing.assert_allclose([sols[3].x["P1"][0], sols[3].x["P2"][0]], ex.HARKER_FREE, atol=1e-6)
    assert jumps(sols, threshold=1.0) == [3]
