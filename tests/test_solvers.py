"""Our MCP solvers on problems with known answers, certificates, and the interacting game."""
import time

import numpy as np
import pytest
import scipy.optimize as so
import scipy.sparse as sp

from gne_racing_env.games.mcp import ParametricMCP
from gne_racing_env.games.solvers import (MCPResult, interior_point, josephy_newton, natural_residual,
                                          semismooth_newton, solve_mcp)
from gne_racing_env.games.solvers.auto import FALLBACK_STAGES
from gne_racing_env.games.solvers.base import Limits
from gne_racing_env.games.solvers.josephy_newton import LinearMCP
from gne_racing_env.games.solvers.problems import infeasible_mcp, interacting_game, path_lcp, random_monotone_lcp

METHODS = ["auto", "interior_point", "semismooth_newton", "josephy_newton"]


@pytest.fixture(scope="module")
def game():
    return interacting_game(horizon=10)


@pytest.mark.parametrize("method", METHODS)
def test_paths_lcp(method):
    M, q, z_star = path_lcp()
    res = ParametricMCP.linear(M, q, lb=0).solve(method=method, tol=1e-10)
    assert isinstance(res, MCPResult) and res.converged and res.status == "solved"
    np.testing.assert_allclose(res.z, z_star, atol=1e-8)
    assert res.residual <= 1e-10 and res.iterations > 0 and res.solve_time > 0


@pytest.mark.parametrize("linear_solver", ["qr", "dense", "superlu"])
def test_paths_lcp_with_every_linear_solver_and_a_jacobian_without_diagonal(linear_solver):
    """A user Jacobian whose sparse pattern lacks diagonal entries (M's zeros dropped)."""
    M, q, z_star = path_lcp()
    mcp = ParametricMCP.from_functions(lambda z: M @ z + q, lambda z: sp.csc_matrix(M), lb=np.zeros(4), ub=np.inf)
    assert sp.csc_matrix(M).nnz < 16
    for method in ("interior_point", "semismooth_newton"):
        res = mcp.solve(tol=1e-10, method=method, linear_solver=linear_solver)
        assert res.converged
        np.testing.assert_allclose(res.z, z_star, atol=1e-8)


@pytest.mark.parametrize("method", METHODS)
def test_random_monotone_lcps_satisfy_complementarity(method):
    rng = np.random.default_rng(3)
    for k in range(20):
        n = int(rng.integers(5, 30))
        M, q = random_monotone_lcp(rng, n, rank=n if k % 2 else n // 2)  # every other one singular
        res = ParametricMCP.linear(M, q, lb=0).solve(method=method, tol=1e-9)
        assert res.converged, (k, res.status, res.message)
        z, w = res.z, M @ res.z + q
        assert z.min() >= 0 and w.min() >= -1e-9 and np.max(np.minimum(z, np.abs(w))) <= 1e-9


def _random_box_qp(rng, n=12, p_lower=0.7):
    """``(M, q, lb, ub)``: symmetric positive definite ``M``, a lower bound on about ``p_lower``
    of the entries and an upper bound on about 70% of them (some only one, some neither)."""
    B = rng.standard_normal((n, n))
    M = B @ B.T + 0.5 * np.eye(n)
    q = 3 * rng.standard_normal(n)
    lb = np.where(rng.random(n) < p_lower, -rng.random(n), -np.inf)
    ub = np.where(rng.random(n) < 0.7, rng.random(n), np.inf)
    return M, q, lb, ub


@pytest.mark.parametrize("method", METHODS)
def test_box_lcp_matches_a_bound_constrained_qp(method):
    """Symmetric positive definite M: the box LCP is the KKT system of min 0.5 z'Mz + q'z on the box."""
    rng = np.random.default_rng(5)
    for _ in range(10):
        M, q, lb, ub = _random_box_qp(rng)
        n = q.size
        res = ParametricMCP.linear(M, q, lb=lb, ub=ub).solve(method=method, tol=1e-10)
        ref = so.minimize(lambda z: 0.5 * z @ M @ z + q @ z, np.clip(np.zeros(n), lb, ub), jac=lambda z: M @ z + q,
                          bounds=list(zip(lb, ub)), method="L-BFGS-B", options=dict(gtol=1e-12, ftol=1e-15))
        assert res.converged
        assert np.all(res.z >= lb) and np.all(res.z <= ub)
        np.testing.assert_allclose(res.z, ref.x, atol=1e-5)


@pytest.mark.parametrize("method", METHODS)
def test_degenerate_solution_is_reached(method):
    """F(z) = (z1^2, z2 - 1) on z1 >= 0, z2 in [1, 3]: at z* = (0, 1) both z1 and F1 vanish
    (no strict complementarity, singular Jacobian) and z2 sits on its bound with F2 = 0."""
    mcp = ParametricMCP.from_functions(lambda z: np.array([z[0] ** 2, z[1] - 1]),
                                       lambda z: np.diag([2 * z[0], 1.0]), lb=[0, 1], ub=[np.inf, 3])
    res = mcp.solve(z0=[2.0, 2.5], method=method, tol=1e-8)
    assert res.converged and res.residual <= 1e-8
    np.testing.assert_allclose(res.z, [0, 1], atol=1e-4)


@pytest.mark.parametrize("method", METHODS)
def test_infeasible_problem_fails_honestly_and_quickly(method):
    start = time.perf_counter()
    res = infeasible_mcp().solve(method=method, time_limit=5.0)
    assert not res.converged and res.status in ("diverged", "stalled", "max_iterations")
    assert res.residual > 1e-3 and time.perf_counter() - start < 5.0


def test_a_failed_capped_warm_start_goes_on_to_the_fallbacks_not_to_an_uncapped_newton():
    """``warm_newton_iter``: capped Newton, then the interior point warm and cold; then (with
    fallbacks) the first fallback stage at once, no uncapped Newton from the same start in between."""
    mcp = infeasible_mcp()
    alone = mcp.solve(z0=[1.0, 1.0, 1.0], warm_start=True, warm_newton_iter=3, fallbacks=False)
    assert not alone.converged
    assert [(s.method, s.iterations) for s in alone.stages][:1] == [("semismooth_newton", 3)]
    assert [s.method for s in alone.stages[1:]] == ["interior_point", "interior_point"]
    full = mcp.solve(z0=[1.0, 1.0, 1.0], warm_start=True, warm_newton_iter=3)
    method = {"newton": "semismooth_newton", "josephy": "josephy_newton"}
    assert [s.method for s in full.stages] == ["semismooth_newton", "interior_point", "interior_point"] + [
        method.get(kind, kind) for kind, _, _ in FALLBACK_STAGES]


def test_after_a_failed_capped_newton_the_warm_interior_point_keeps_the_solution_near_the_start():
    """``F(z) = (z - 1)(z - 3)`` on ``[0, 4]`` has the solutions 0 (at the bound), 1 and 3. From 1.4,
    with Newton capped at one iteration, the warm interior point (``WARM_INTERIOR``) ends at 1, the
    solution next to the start; the cold interior point from the same start follows its central
    path to the bound."""
    F = lambda z: (z - 1.0) * (z - 3.0)  # noqa: E731
    J = lambda z: np.array([[2.0 * z[0] - 4.0]])  # noqa: E731
    lb, ub, z0 = np.array([0.0]), np.array([4.0]), np.array([1.4])
    warm = solve_mcp(F, J, lb, ub, z0, warm_start=True, warm_newton_iter=1, fallbacks=False, tol=1e-10)
    assert warm.converged and warm.z == pytest.approx([1.0], abs=1e-9)
    assert [(s.method, s.status) for s in warm.stages[:2]] == [("semismooth_newton", "stalled"),
                                                                ("interior_point", "solved")]
    cold = interior_point(F, J, lb, ub, z0, tol=1e-8)
    assert cold.converged and cold.z == pytest.approx([0.0], abs=1e-7)
    assert warm.stages[1].iterations < cold.iterations


def test_infeasible_problem_is_diagnosed_by_the_interior_point():
    res = infeasible_mcp().solve(method="auto")
    assert res.status == "diverged" and "likely has no solution" in res.message


@pytest.mark.parametrize("method", METHODS)
def test_nonfinite_residual_returns_a_status(method):
    F = lambda z: np.where(z > 0.5, np.nan, z - 1.0)  # noqa: E731  NaN on the way to the root z = 1
    res = solve_mcp(F, lambda z: np.eye(1), -np.inf, np.inf, np.zeros(1), method=method)
    assert not res.converged and res.status in ("nonfinite", "stalled")
    res0 = solve_mcp(lambda z: np.full(1, np.inf), lambda z: np.eye(1), 0, 1, np.zeros(1), method=method)
    assert not res0.converged and res0.status == "nonfinite"


def test_limits_give_their_status(game):
    theta = game.sample_theta(np.random.default_rng(0), "head_on")
    z0 = game.rollout_guess(theta)
    assert game.mcp.solve(theta, z0, max_iter=2).status == "max_iterations"
    res = game.mcp.solve(theta, z0, time_limit=1e-4)
    assert res.status == "time_limit" and res.solve_time < 0.1


def test_the_time_runs_out_when_the_next_iteration_would_end_past_the_limit():
    limits = Limits(max_iter=100, time_limit=10.0)
    assert limits.exceeded() is None
    limits.last -= 6.0  # an iteration of 6 s
    limits.tick()
    assert limits.longest >= 6.0 and limits.exceeded() is None  # ~0 s spent + 6 s < 10 s
    limits.start -= 5.0  # 5 s spent: the next 6 s iteration would end past the limit
    assert limits.exceeded() == "time_limit"
    assert Limits(max_iter=1, time_limit=10.0).exceeded() is None


def test_raw_solvers_check_their_input():
    with pytest.raises(ValueError, match="lb > ub"):
        interior_point(lambda z: z, lambda z: np.eye(2), [1, 1], [0, 0], np.zeros(2))
    with pytest.raises(ValueError, match="NaN or inf"):
        semismooth_newton(lambda z: z, lambda z: np.eye(2), None, None, [np.nan, 0])
    with pytest.raises(ValueError, match="unknown options"):
        solve_mcp(lambda z: z, lambda z: np.eye(2), None, None, np.zeros(2), tau=0.9)
    with pytest.raises(ValueError, match="Jacobian must be"):
        solve_mcp(lambda z: z, lambda z: np.eye(3), None, None, np.ones(2))
    with pytest.raises(ValueError, match="F\\(z\\) must have shape"):
        solve_mcp(lambda z: z[:1], lambda z: np.eye(2), None, None, np.ones(2))


def _check_game_solution(game, theta, res, tol):
    """KKT certificate of the interacting game: residual, bounds, and collision avoidance."""
    assert res.converged, (res.status, res.message)
    assert res.residual <= tol
    assert natural_residual(res.z, game.mcp.residual(res.z, theta), game.mcp.lb, game.mcp.ub) <= tol
    N = game.horizon
    p = [res.z[i * game.n_x + 2 * N:(i + 1) * game.n_x].reshape(N, 4)[:, :2] for i in range(2)]
    distance = np.linalg.norm(p[0] - p[1], axis=1)
    assert distance.min() >= game.d_safe - 1e-6
    sigma = res.z[-N:]
    assert sigma.min() >= 0
    return int(np.sum(sigma > 1e-6))


@pytest.mark.parametrize("scenario", ["head_on", "lane_change"])
def test_interacting_game_random_instances_are_solved_cold(game, scenario):
    """Random instances with unequal factors, cold (coasting rollout, zero multipliers)."""
    rng = np.random.default_rng(11)
    active = 0
    for _ in range(40):
        theta = game.sample_theta(rng, scenario)
        res = game.mcp.solve(theta, game.rollout_guess(theta), tol=1e-8)
        active += _check_game_solution(game, theta, res, 1e-8) > 0
    assert active >= 20  # the coupling is really active


@pytest.mark.parametrize("method", ["auto", "josephy_newton"])
def test_interacting_game_warm_start_from_a_nearby_solution(game, method):
    rng = np.random.default_rng(12)
    for _ in range(10):
        theta = game.sample_theta(rng, "head_on")
        sol = game.mcp.solve(theta, game.rollout_guess(theta))
        nearby = theta.copy()
        nearby[:8] += 1e-3 * rng.standard_normal(8)  # slightly different initial states
        warm = game.mcp.solve(nearby, sol.z, warm_start=True, method=method)
        _check_game_solution(game, nearby, warm, 1e-8)
        assert warm.iterations <= 5


def test_a_capped_warm_newton_stage_hands_over_to_the_interior_point(game):
    """``warm_newton_iter``: the warm start's first Newton stage stops after that many iterations
    ("stalled"), the interior point takes over, and the solve still ends at a solution."""
    rng = np.random.default_rng(12)
    theta = game.sample_theta(rng, "head_on")
    sol = game.mcp.solve(theta, game.rollout_guess(theta))
    far = theta.copy()
    far[:8] += 0.05 * rng.standard_normal(8)   # a start that needs a few Newton steps
    free = game.mcp.solve(far, sol.z, warm_start=True)
    assert free.stages[0].method == "semismooth_newton" and free.stages[0].iterations >= 2
    capped = game.mcp.solve(far, sol.z, warm_start=True, warm_newton_iter=1)
    assert [(s.method, s.status, s.iterations) for s in capped.stages[:1]] == [("semismooth_newton", "stalled", 1)]
    assert capped.stages[1].method == "interior_point"
    _check_game_solution(game, far, capped, 1e-8)
    with pytest.raises(ValueError, match="warm_newton_iter"):
        game.mcp.solve(far, sol.z, warm_start=True, warm_newton_iter=0)


def _complementary_solutions(M, q):
    """Every solution of the LCP ``0 <= z ⟂ M z + q >= 0`` by enumerating the 2^n active sets."""
    n = q.size
    found = []
    for mask in range(2 ** n):
        basic = np.array([(mask >> j) & 1 for j in range(n)], bool)
        z = np.zeros(n)
        if basic.any():
            z[basic] = np.linalg.solve(M[np.ix_(basic, basic)], -q[basic])
        if z.min() >= -1e-12 and (M @ z + q).min() >= -1e-12:
            found.append(z)
    return found


def test_lemke_finds_the_unique_solution_of_p_matrix_lcps():
    """Nonsymmetric P-matrices (positive definite symmetric part): one solution each, which
    Lemke reaches from any starting activity, in a handful of pivots."""
    rng = np.random.default_rng(8)
    for k in range(20):
        n = 6
        B, S = rng.standard_normal((n, n)), rng.standard_normal((n, n))
        M = B @ B.T + 0.1 * np.eye(n) + (S - S.T)
        q = rng.standard_normal(n)
        (z_star,) = _complementary_solutions(M, q)
        lmcp = LinearMCP(np.zeros(n), np.full(n, np.inf))
        guess = rng.random(n) * (rng.random(n) < 0.5)
        lower, upper = lmcp.activity(guess, M @ guess + q)
        Ms = sp.csc_matrix(M)
        held = lower | upper
        H = np.where(held[:, None], np.eye(n), M)
        z, status, pivots = lmcp.solve(Ms, q, lower, upper, lambda b: np.linalg.solve(H, b))
        assert status == "solved", (k, status)
        np.testing.assert_allclose(z, z_star, atol=1e-9)
        assert pivots <= 4 * n


def test_lemke_reports_a_ray_when_the_lcp_has_no_solution():
    """``w = -z - 1 >= 0`` has no solution with ``z >= 0``: the Lemke path leaves to infinity,
    and Josephy-Newton says it stalled instead of returning a point."""
    M, q = np.array([[-1.0]]), np.array([-1.0])
    lmcp = LinearMCP(np.zeros(1), np.full(1, np.inf))
    z, status, _ = lmcp.solve(sp.csc_matrix(M), q, np.array([True]), np.array([False]), lambda b: b.copy())
    assert z is None and status == "ray"
    res = josephy_newton(lambda z: M @ z + q, lambda z: M, 0.0, np.inf, np.zeros(1))
    assert not res.converged and res.status == "stalled" and "no linearization solved" in res.message


def test_josephy_newton_is_exact_on_a_box_lcp_in_one_step_and_handles_upper_bounds_only():
    """A linear MCP is its own linearization: one Josephy step solves it exactly, whatever
    the activity changes. ``z <= 1`` alone (no lower bound) is solved by flipping signs."""
    M, q, lb, ub = _random_box_qp(np.random.default_rng(4), p_lower=0.5)
    res = josephy_newton(lambda z: M @ z + q, lambda z: M, lb, ub, np.zeros(q.size), tol=1e-10)
    ref = ParametricMCP.linear(M, q, lb=lb, ub=ub).solve(method="interior_point", tol=1e-10)
    assert res.converged and res.iterations == 1
    np.testing.assert_allclose(res.z, ref.z, atol=1e-8)
    assert np.any(~np.isfinite(lb) & np.isfinite(ub) & (np.abs(res.z - ub) < 1e-12))  # an upper-only bound is active


@pytest.mark.parametrize("linear_solver", ["qr", "dense"])
def test_results_depend_only_on_the_inputs(game, linear_solver):
    """Solving A, then B, then A again gives A's result bit for bit: nothing a solve leaves
    behind (cached pattern analyses and QR buffers, compiled functions, parameter buffers)
    changes the numbers of the next."""
    rng = np.random.default_rng(21)
    theta_a, theta_b = game.sample_theta(rng, "head_on"), game.sample_theta(rng, "lane_change")
    opts = dict(ip_linear_solver=linear_solver, newton_linear_solver=linear_solver)
    first = game.mcp.solve(theta_a, game.rollout_guess(theta_a), **opts)
    other = game.mcp.solve(theta_b, game.rollout_guess(theta_b), **opts)
    again = game.mcp.solve(theta_a, game.rollout_guess(theta_a), **opts)
    assert first.converged and other.converged and np.max(np.abs(first.z - other.z)) > 0.1
    np.testing.assert_array_equal(again.z, first.z)
    assert (again.status, again.iterations, again.residual, again.method) == \
        (first.status, first.iterations, first.residual, first.method)


def test_a_singular_newton_system_is_regularized_not_answered_with_the_previous_solution():
    """CasADi's sparse QR fails on a numerically singular matrix and leaves its outputs as they
    were; the solve must see the failure (regularization ladder), whatever was solved before."""
    from gne_racing_env.games.solvers.linalg import NewtonSystem

    full = sp.csc_matrix(np.ones((3, 3)))  # one pattern for both systems
    regular = sp.csc_matrix(np.array([[4.0, 1.0, 0.5], [1.0, 3.0, 1.0], [0.5, 1.0, 2.0]]))
    singular = sp.csc_matrix(np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [2.0, 1.0, 3.0]]))  # rank 2
    b_singular = np.array([1.0, 1.0, 2.0])  # consistent: in the range
    answers = []
    for before in (np.array([1.0, 2.0, 3.0]), np.array([-5.0, 0.0, 7.0])):
        system = NewtonSystem(3, linear_solver="qr")
        data = system.assemble(lambda z: regular.toarray() * 1.0, np.zeros(3))
        assert full.nnz == data.size
        np.testing.assert_allclose(regular @ system.solve(data, before), before, atol=1e-12)
        x = system.solve(system.assemble(lambda z: singular.toarray() * 1.0, np.zeros(3)), b_singular)
        assert system.last_eta > 0  # the failure was seen: a regularized solve
        np.testing.assert_allclose(singular @ x, b_singular, atol=1e-6)
        answers.append(x)
    np.testing.assert_array_equal(answers[0], answers[1])  # independent of the previous system
