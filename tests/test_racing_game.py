"""The racing dynamic game: equilibria of the paper's examples, the model, warm starts, bad input."""
import numpy as np
import pytest

from gne_racing_env.games.jit import compiler_available
from gne_racing_env.games.solvers.base import natural_residual
from gne_racing_env.racing.game import GameConfig, RacingGame
from gne_racing_env.racing.horizon import E_Y, KAPPA_BLEND, S, CarHorizon, SmoothedTrack
from gne_racing_env.racing.scenarios import sample_reliability_start
from gne_racing_env.study.sweep import alpha_grid, alpha_sweep, frenet_state
from gne_racing_env.racing.track import make_track
from gne_racing_env.racing.vehicle import VehicleParams


@pytest.fixture(scope="module")
def straight_game():
    return RacingGame(make_track("straight"))


@pytest.fixture(scope="module")
def curve_game():
    return RacingGame(make_track("curve"))


@pytest.fixture(scope="module")
def l_game():
    return RacingGame(make_track("L"))


def test_straight_sweep_is_continuous_and_costs_follow_corollary_2(straight_game):
    result = alpha_sweep("straight", alpha_grid(13), game=straight_game)
    assert all(s.converged for s in result.solutions)
    assert all(result.certified)
    assert result.jumps == []
    x = np.array([np.concatenate([s.solution.x[c] for c in ("car_0", "car_1")]) for s in result.solutions])
    assert np.max(np.abs(np.diff(x, axis=0))) < 0.05  # neighbours a factor 2.15 apart move < 5 cm
    # alpha = factor(car_1) / factor(car_0): growing alpha shrinks car_0's relative factor.
    j0, j1 = result.costs("car_0"), result.costs("car_1")
    assert np.all(np.diff(j0) <= 1e-7) and np.all(np.diff(j1) >= -1e-7)
    assert j0[0] - j0[-1] > 0.02 and j1[-1] - j1[0] > 0.005
    # the collision row binds: the cars pass at exactly d_safe, on either side of the lane
    for s in result.solutions:
        assert s.min_distance() == pytest.approx(0.4, abs=1e-5)
        assert s.states["car_0"][-1, 3] > 0 > s.states["car_1"][-1, 3]
    # alpha -> 0: car_1 (aggressive) keeps its lane, car_0 yields; alpha -> inf the reverse
    lat = {c: [np.ptp(s.states[c][:, 3]) for s in (result.solutions[0], result.solutions[-1])] for c in ("car_0", "car_1")}
    assert lat["car_1"][0] < lat["car_1"][1] and lat["car_0"][0] > lat["car_0"][1]


def test_curve_has_two_solution_types_and_a_cost_jump(curve_game):
    result = alpha_sweep("curve", game=curve_game)  # the default 33-point grid, 0.01 .. 100
    assert all(s.converged for s in result.solutions)
    assert len(result.jumps) == 1
    k = result.jumps[0]
    # type 1 (small alpha, car_1 aggressive): car_1 overtakes on the inside of the turn, well ahead
    # after 1 s; type 2 (large alpha, car_0 aggressive): car_0 holds car_1 back, level at best
    gap = np.array([s.states["car_1"][-1, 2] - s.states["car_0"][-1, 2] for s in result.solutions])
    assert np.all(gap[:k] > 0.5) and np.all(gap[k:] < 0.2)
    assert all(s.states["car_1"][-1, 3] > s.states["car_0"][-1, 3] + 0.2 for s in result.solutions[:k])
    j0, j1 = result.costs("car_0"), result.costs("car_1")
    assert j0[k - 1] - j0[k] > 0.5 and j1[k] - j1[k - 1] > 0.5
    assert 1.0 < result.alphas[k - 1] < result.alphas[k] < 20.0
    # within the first branch, continuous; the certificate (local best responses) holds mostly
    x = np.array([np.concatenate([s.solution.x[c] for c in ("car_0", "car_1")]) for s in result.solutions[:k]])
    assert np.max(np.abs(np.diff(x, axis=0))) < 0.2
    assert sum(result.certified) >= 0.75 * len(result.certified)


def test_solution_is_feasible_and_matches_the_simulator(l_game):
    rng = np.random.default_rng(3)
    start = sample_reliability_start(l_game.track, rng)
    sol = l_game.solve(start)
    assert sol.converged and sol.residual <= 1e-6
    assert sol.min_distance() >= 0.4 - 1e-6
    for car, model in l_game.cars.items():
        x, u = sol.states[car], sol.inputs[car]
        assert np.all(np.abs(x[1:, 3]) <= model.e_y_max + 1e-9)
        assert np.all((x[1:, 0] >= -1e-9) & (x[1:, 0] <= model.params.v_max + 1e-9))
        # one step of the 10-sub-step simulator (exact curvature) from every predicted state:
        # equal away from segment joins, within the curvature blend's error (kappa w ln 2) near them
        sim = np.array([model.vehicle.step(x[k], u[k]) for k in range(l_game.horizon)])
        err = np.max(np.abs(sim[:, :4] - x[1:, :4]), axis=1)
        joins = np.concatenate([l_game.track.s_start, [l_game.track.length]])
        near = [np.min(np.abs(joins - l_game.track.wrap(x[k:k + 2, 2])[:, None])) < 0.3 for k in range(l_game.horizon)]
        assert np.all(err[~np.array(near)] < 1e-4)
        assert np.all(err < 0.9 * KAPPA_BLEND * np.log(2) + 1e-3)
        assert np.max(np.hypot(*(sim[:, 4:] - x[1:, 4:]).T)) < 1e-2


def test_costs_are_the_papers(l_game):
    sol = l_game.solve(sample_reliability_start(l_game.track, np.random.default_rng(5)))
    for car, other in (("car_0", "car_1"), ("car_1", "car_0")):
        expected = -sol.states[car][-1, 2] + sol.states[other][-1, 2] + 0.05 * np.sum(sol.inputs[car] ** 2)
        assert sol.costs[car] == pytest.approx(expected, abs=1e-9)


def test_a_solutions_trajectories_are_computed_when_read_and_equal_each_cars(l_game):
    sol = l_game.solve(sample_reliability_start(l_game.track, np.random.default_rng(5)))
    assert not {"states", "inputs", "costs"} & set(vars(sol))  # nothing built before it is read
    for car, model in l_game.cars.items():
        states, inputs = model.trajectory(sol.solution.x[car], sol.solution.params[f"x0_{car}"])
        np.testing.assert_array_equal(sol.states[car], states)  # one lookup for all cars: the same numbers
        np.testing.assert_array_equal(sol.inputs[car], inputs)
        np.testing.assert_array_equal(sol.positions(car), states[:, 4:6])
    assert sol.costs == l_game.gnep.costs(sol.solution)


def test_shifted_warm_start_converges_in_a_few_iterations(l_game):
    rng = np.random.default_rng(11)
    start = sample_reliability_start(l_game.track, rng)
    first = l_game.solve(start, factors=l_game.alpha_factors("car_1", 0.5))
    assert first.converged
    assert l_game.mcp is l_game.gnep.compiled().mcp  # the shortcut names the solved problem
    nxt = {c: l_game.cars[c].vehicle.step(start[c], first.inputs[c][0]) for c in l_game.players}
    guess = l_game.shift(first, nxt)
    np.testing.assert_allclose(guess.x["car_0"][:-6], first.solution.x["car_0"][6:])
    again = l_game.solve(nxt, factors=l_game.alpha_factors("car_1", 0.5), initial_guess=guess)
    assert again.converged and again.iterations <= 30
    # the shifted plan predicted the new solution's first stages closely
    assert np.max(np.abs(again.states["car_0"][1:5, 2] - first.states["car_0"][2:6, 2])) < 0.05


#: Side by side on the L track's first straight, car_0 0.45 m behind and faster: the collision rows bind.
CLOSE = {"car_0": [2.2, 0.0, 0.2, -0.12, 0.0, 0.0], "car_1": [1.6, 0.0, 0.65, 0.08, 0.0, 0.0]}


def test_linearized_collision_rows_converge_to_the_exact_equilibrium(l_game, monkeypatch):
    """Sequential convexification: each solve linearizes the collision rows at its initial guess;
    re-solving from the previous solution converges to the exact game's GNE (same sigma), and
    every iterate keeps the cars d_safe apart (the half-planes are inner approximations)."""
    linear = RacingGame(l_game.track, config=GameConfig(collision="linearized"))
    factors = l_game.alpha_factors("car_1", 0.2)
    exact = l_game.solve(CLOSE, factors=factors)
    assert exact.converged and exact.solution.sigma.max() > 0.05          # the rows bind
    sol = linear.solve(CLOSE, factors=factors, initial_guess=linear.lane_keeping_start(CLOSE))
    errors = []
    for _ in range(8):
        assert sol.converged and sol.min_distance() >= linear.d_safe - 1e-6
        errors.append(max(np.abs(sol.solution.x[c] - exact.solution.x[c]).max() for c in linear.players))
        sol = linear.solve(CLOSE, factors=factors, initial_guess=sol.solution)
    assert errors[0] > 0.05 and errors[-1] < 1e-5                          # from 5 cm off to the exact GNE
    assert all(b < 0.5 * a for a, b in zip(errors[:5], errors[1:6]))       # a linear rate
    np.testing.assert_allclose(sol.solution.sigma, exact.solution.sigma, atol=1e-4)
    # the fixed point solves the exact game's MCP
    c = l_game.gnep.compiled()
    params = {k: v for k, v in sol.solution.params.items() if k.startswith("x0_")}
    z, theta = l_game.gnep.pack(sol.solution), l_game.gnep._theta(sol.solution.factors, params)[0]
    assert natural_residual(z, np.asarray(c.mcp.residual(z, theta)).reshape(-1), c.lb, c.ub) < 1e-5
    normals = linear.collision_normals(sol.solution.x)["normal_car_0_car_1"].reshape(-1, 2)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0)
    # the unit vectors from car_1's to car_0's predicted positions (the track's frame conversion)
    pos = {}
    for car, x in sol.solution.x.items():
        stages = x.reshape(linear.horizon, -1)
        X, Y, _ = linear.track.frenet_to_global(stages[:, S], stages[:, E_Y])
        pos[car] = np.column_stack([X, Y])
    dp = pos["car_0"] - pos["car_1"]
    np.testing.assert_allclose(normals, dp / np.linalg.norm(dp, axis=1, keepdims=True), atol=1e-12)
    same = {car: sol.solution.x["car_0"] for car in linear.players}          # coinciding positions
    np.testing.assert_array_equal(linear.collision_normals(same)["normal_car_0_car_1"].reshape(-1, 2),
                                  np.tile([1.0, 0.0], (linear.horizon, 1)))
    assert l_game.collision_normals(sol.solution.x) == {}                  # exact rows: no parameters
    # compiled to C (when a compiler is there), bitwise as CasADi's virtual machine computes them
    assert linear._normals.fn.is_a("External") == compiler_available()
    monkeypatch.setenv("GNE_RACING_JIT", "off")
    interpreted = linear._normals_function({car: linear.gnep.variables(car) for car in linear.players})
    assert not interpreted.fn.is_a("External")
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = {car: v + rng.normal(0.0, 0.3, v.size) for car, v in sol.solution.x.items()}
        np.testing.assert_array_equal(linear.collision_normals(x)["normal_car_0_car_1"],
                                      interpreted.all_outputs(*x.values())[0])
    with pytest.raises(ValueError, match="collision"):
        GameConfig(collision="convex")


def test_closed_track_unwraps_s_across_the_start_line(l_game):
    L = l_game.track.length
    ahead = frenet_state(l_game.track, 2.0, 0.2, 0.2)
    behind = frenet_state(l_game.track, 2.0, L - 0.5, -0.2)
    x = l_game.unwrap({"car_0": ahead, "car_1": behind})
    assert x["car_1"][2] == pytest.approx(-0.5)
    sol = l_game.solve({"car_0": ahead, "car_1": behind})
    assert sol.converged
    gap = sol.states["car_0"][-1, 2] - sol.states["car_1"][-1, 2]
    assert 0.0 < gap < 1.5 and sol.costs["car_1"] > 0 > sol.costs["car_0"]


def test_three_cars_use_the_opponents_mean_progress():
    track = make_track("straight")
    game = RacingGame(track, n_cars=3, horizon=4)
    start = {"car_0": frenet_state(track, 1.0, 2.0, 0.0), "car_1": frenet_state(track, 1.5, 1.0, 0.25),
             "car_2": frenet_state(track, 1.5, 1.0, -0.25)}
    sol = game.solve(start)
    assert sol.converged and sol.min_distance() >= 0.4 - 1e-6
    assert game.gnep.n_shared == 3 * 4
    sN = {c: sol.states[c][-1, 2] for c in game.players}
    for car in game.players:
        rivals = np.mean([sN[o] for o in game.players if o != car])
        assert sol.costs[car] == pytest.approx(-sN[car] + rivals + 0.05 * np.sum(sol.inputs[car] ** 2), abs=1e-9)


def test_smoothed_curvature_equals_the_track_away_from_joins():
    import casadi as ca

    track = make_track("L")
    s = ca.SX.sym("s")
    kappa = ca.Function("kappa", [s], [SmoothedTrack(track).kappa_casadi(s)])
    grid = np.linspace(-2.0, 2 * track.length, 4001)
    joins = np.concatenate([track.s_start + k * track.length for k in range(-1, 3)])
    far = np.min(np.abs(grid[:, None] - joins[None, :]), axis=1) > 0.5
    np.testing.assert_allclose(np.array(kappa(grid)).ravel()[far], track.kappa(grid)[far], atol=1e-4)
    mid = float(kappa(track.s_start[1]))  # a join: the mean of its neighbours
    assert mid == pytest.approx(track.kappa_seg[1] / 2, abs=1e-6)


def test_an_infeasible_start_is_reported_at_once_not_searched(straight_game):
    """Cars 0.2 m apart side by side (d_safe 0.4 m) cannot separate within one step: the cold
    start's NLP is infeasible, and the solve says so without running the MCP portfolio (which,
    run anyway from the lane-keeping start, fails too)."""
    track = straight_game.track
    overlapping = {"car_0": frenet_state(track, 1.0, 1.0, 0.0), "car_1": frenet_state(track, 1.0, 1.0, 0.2)}
    sol = straight_game.solve(overlapping)
    assert not sol.converged and sol.status == "infeasible"
    assert [(s.method, s.status) for s in sol.stages] == [("potential_nlp", "infeasible")]
    assert sol.inputs["car_0"].shape == (straight_game.horizon, 2)   # the lane-keeping start's inputs
    searched = straight_game.solve(overlapping, initial_guess=straight_game.lane_keeping_start(overlapping))
    assert not searched.converged and len(searched.stages) > 3


def test_bad_input_is_rejected(straight_game):
    track = straight_game.track
    good = {"car_0": frenet_state(track, 1.0, 1.0, 0.1), "car_1": frenet_state(track, 1.0, 0.0, -0.1)}
    with pytest.raises(KeyError):
        straight_game.solve({"car_0": good["car_0"]})
    with pytest.raises(KeyError):
        straight_game.solve({**good, "car_9": good["car_0"]})
    with pytest.raises(ValueError):
        straight_game.solve({**good, "car_1": [np.nan] * 6})
    with pytest.raises(ValueError):
        straight_game.solve({**good, "car_1": [1.0, 2.0]})
    with pytest.raises(ValueError):
        straight_game.solve(good, factors={"car_0": 1.0, "car_1": 0.0})
    with pytest.raises(ValueError):
        straight_game.alpha_factors("car_1", 0.0)
    with pytest.raises(KeyError):
        straight_game.alpha_factors("car_7", 1.0)
    with pytest.raises(ValueError):
        RacingGame(track, n_cars=1)
    with pytest.raises(ValueError):
        RacingGame(track, vehicle_params=[VehicleParams()])
    with pytest.raises(ValueError):
        CarHorizon(track, VehicleParams(width=1.2))
