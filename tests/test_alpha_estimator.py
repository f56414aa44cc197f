"""AlphaEstimator: recovers a known alpha, stays at the prior without interaction, follows a switch, bad inputs.

Scripted races on the L track's first straight: a normalized GNE-MPC ego (car_0) beside and
behind a slower GNE-MPC opponent (car_1), so the collision rows are active from the first
step. A 5-point grid over [0.02, 50] (0.02, 0.141, 1, 7.07, 50) keeps the tests fast; the
opponent plays grid alphas, whose replicas reproduce its solves. Each test runs the estimator
both ways: replicas solving from their own history, and ``fast`` (the ego's own plan as the
reference, continuation in alpha from it).
"""
import math

import numpy as np
import pytest

from agents import AdaptiveGNEAgent, AlphaEstimator, GNEMPCAgent, alpha_estimator
from gne_racing_env import parallel_env
from gne_racing_env.racing.game import RacingGame
from gne_racing_env.racing.track import make_track
from agents.alpha_estimator import CONTINUATION_MIN_WEIGHT, CONTINUATION_NEWTON_ITER, MIN_WEIGHT
from agents.base import CLOSED_LOOP_GAME

#: No wall-clock limits: what the solvers return must not depend on the machine's load.
NO_LIMIT = math.inf
GRID = np.exp(np.linspace(np.log(0.02), np.log(50.0), 5))
#: Side by side on the first straight, the ego 0.45 m behind and faster: interacting at once.
CLOSE = {"car_0": [2.2, 0.0, 0.2, -0.12], "car_1": [1.6, 0.0, 0.65, 0.08]}
#: The opponent 5 m ahead: the collision rows stay inactive for the whole race.
FAR = {"car_0": [1.5, 0.0, 0.2, -0.12], "car_1": [1.5, 0.0, 5.2, 0.08]}


@pytest.fixture(scope="module")
def game():
    return RacingGame(make_track("L"), config=CLOSED_LOOP_GAME)


def run(game, start, alphas, steps, fast=False):
    """Race ``steps`` steps, the opponent playing ``alphas[t]`` at step t; the estimator's trace.
    ``fast``: the estimator predicts by continuation from the ego's plan (its reference)."""
    env = parallel_env(track="L", n_cars=2)
    ego = GNEMPCAgent("car_0", alpha=1.0, game=game, time_limit=NO_LIMIT)
    opponent = GNEMPCAgent("car_1", alpha=alphas[0], game=game, time_limit=NO_LIMIT)
    est = AlphaEstimator("car_0", "car_1", game=game, grid_size=5, time_limit=NO_LIMIT, continuation=fast)
    env.reset(options={"initial_states": start})
    est.reset()
    est.update(env.states)
    trace = []
    for t in range(steps):
        opponent.alpha = alphas[t]
        states = env.states
        env.step({"car_0": ego.act(states), "car_1": opponent.act(states)})
        reference = ego.last_act_solution if fast else None
        est.update(env.states, reference=reference)
        trace.append((est.alpha, est.interval(0.9), est.last_information, est.informative))
    return est, trace


def test_the_grid_and_the_prior_are_log_uniform_over_the_range(game):
    est = AlphaEstimator("car_0", "car_1", game=game, grid_size=5)
    est.reset()
    np.testing.assert_allclose(est.grid, GRID)
    np.testing.assert_allclose(est.prior, [1 / 8, 1 / 4, 1 / 4, 1 / 4, 1 / 8])
    assert est.alpha == pytest.approx(1.0)                       # median of log-uniform [0.02, 50]
    low, high = est.interval(0.9)                                # log-uniform quantiles 5% and 95%
    assert low == pytest.approx(0.02 * 2500 ** 0.05) and high == pytest.approx(0.02 * 2500 ** 0.95)
    assert est.log_std == pytest.approx(np.log(2500) / np.sqrt(12))
    assert not est.informative


@pytest.mark.parametrize("fast", [False, True], ids=["replicas", "fast"])
def test_recovers_a_known_alpha_in_an_interacting_race(game, fast):
    est, trace = run(game, CLOSE, [GRID[1]] * 6, 6, fast)
    alpha, (low, high), first_information, informative = trace[0]
    assert informative and first_information > 0.5              # the first step already told it most
    for alpha, (low, high), _, _ in trace:
        assert low <= GRID[1] <= high and high < 1.0             # the interval holds it and excludes the prior mean
        assert abs(np.log(alpha / GRID[1])) < 0.4
    assert est.posterior.argmax() == 1 and est.posterior[1] > 0.9
    assert est.p_other < 0.01                                    # it is a GNE agent


def test_the_point_estimate_is_the_posterior_median(game):
    est = AlphaEstimator("car_0", "car_1", game=game, grid_size=5)
    est.reset()
    est.posterior = np.eye(5)[1]                                 # all weight in one grid point's cell
    assert est.alpha == pytest.approx(GRID[1])                   # the cell's centre (in log) is its grid point
    est.posterior = np.array([0.0, 0.5, 0.5, 0.0, 0.0])
    assert est.alpha == pytest.approx(np.sqrt(GRID[1] * GRID[2]))  # the edge between the two cells
    est.posterior = np.array([0.3, 0.0, 0.0, 0.0, 0.7])          # median 2/7 into the last cell
    lo, hi = (np.log(GRID[3]) + np.log(GRID[4])) / 2, np.log(50.0)
    assert est.alpha == pytest.approx(np.exp(lo + 2 / 7 * (hi - lo)))
    assert est.interval(0.4)[0] < est.alpha < est.interval(0.4)[1]


def test_continuation_solves_are_capped_newton_solves(game, monkeypatch):
    solves = []
    solve = game.solve

    def recorded(states, **options):
        sol = solve(states, **options)
        solves.append(sol)
        return sol

    monkeypatch.setattr(game, "solve", recorded)
    est = AlphaEstimator("car_0", "car_1", game=game, grid_size=5, time_limit=NO_LIMIT, continuation=True)
    est.reset()
    env = parallel_env(track="L", n_cars=2)
    ego = GNEMPCAgent("car_0", alpha=1.0, game=game, time_limit=NO_LIMIT)
    opponent = GNEMPCAgent("car_1", alpha=GRID[1], game=game, time_limit=NO_LIMIT)
    env.reset(options={"initial_states": CLOSE})
    est.update(env.states)
    for _ in range(3):
        states = env.states
        env.step({"car_0": ego.act(states), "car_1": opponent.act(states)})
        solves.clear()
        est.update(env.states, reference=ego.last_act_solution)
        assert solves, "an interacting step solves at least one grid point"
        for sol in solves:
            assert [stage.method for stage in sol.solution.stages] == ["semismooth_newton"]
            assert sol.solution.iterations <= CONTINUATION_NEWTON_ITER


def close_continuation_race(game):
    """A ``continuation`` estimator on the CLOSE start after its first update, and ``act()``: one
    env step of the ego (alpha 1) and the opponent (GRID[1]), returning the new states and the
    ego's plan from the previous ones (the estimator's reference)."""
    est = AlphaEstimator("car_0", "car_1", game=game, grid_size=5, time_limit=NO_LIMIT, continuation=True)
    env = parallel_env(track="L", n_cars=2)
    ego = GNEMPCAgent("car_0", alpha=1.0, game=game, time_limit=NO_LIMIT)
    opponent = GNEMPCAgent("car_1", alpha=GRID[1], game=game, time_limit=NO_LIMIT)
    env.reset(options={"initial_states": CLOSE})
    est.reset()
    est.update(env.states)

    def act():
        states = env.states
        env.step({"car_0": ego.act(states), "car_1": opponent.act(states)})
        return env.states, ego.last_act_solution

    return est, act


def test_the_continuation_walk_steps_over_the_grid_points_it_does_not_need(game, monkeypatch):
    est, act = close_continuation_race(game)
    assert est.min_weight == CONTINUATION_MIN_WEIGHT
    assert AlphaEstimator("car_0", "car_1", game=game, grid_size=5).min_weight == MIN_WEIGHT
    states, reference = act()
    solved = []
    solve = game.solve

    def recorded(states, **options):
        solved.append(options["factors"]["car_1"])
        return solve(states, **options)

    monkeypatch.setattr(game, "solve", recorded)
    est.posterior = np.array([0.6, 0.05, 0.05, 0.05, 0.25])       # the ends needed, the middle not
    est.update(states, reference=reference)                     # the reference: the ego's alpha = 1 = GRID[2]
    assert not est.last_gated
    assert solved == [GRID[4], GRID[0]]                         # up then down from GRID[2], one solve each
    pred = est.last_predictions
    np.testing.assert_array_equal(pred[1], pred[0 if np.isfinite(pred[0]).all() else 2])


def test_continuation_without_a_reference_seeds_from_a_capped_warm_solve(game, monkeypatch):
    """No reference (e.g. the ego did not plan): the most probable replica's capped warm solve
    seeds the walk; when it fails the step tells nothing and the filter only forgets."""
    est, act = close_continuation_race(game)

    def step():
        return est.update(act()[0])                              # no reference

    for _ in range(4):
        step()
    assert est.informative and est.posterior.argmax() == 1      # it reads the opponent without one
    solves = est.solves
    monkeypatch.setattr(alpha_estimator, "CONTINUATION_NEWTON_ITER", 0)  # every capped solve fails
    posterior, p_other, h = est.posterior.copy(), est.p_other, est.switch_rate
    assert step() == 0.0 and est.last_information == 0.0
    assert est.solves == solves + 1 and np.isnan(est.last_predictions).all()  # the seed only, no full plan
    belief = (1 - h) * (1 - p_other) * posterior + h * (1 - est.p_other_prior) * est.prior
    np.testing.assert_allclose(est.posterior, belief / belief.sum(), rtol=1e-12)
    assert est.p_other == pytest.approx((1 - h) * p_other + h * est.p_other_prior, rel=1e-12)


@pytest.mark.parametrize("fast", [False, True], ids=["replicas", "fast"])
def test_stays_at_the_prior_without_interaction(game, fast):
    est, trace = run(game, FAR, [GRID[1]] * 5, 5, fast)
    assert not est.informative and est.last_gated
    assert all(info == pytest.approx(0.0, abs=1e-12) for _, _, info, _ in trace)
    np.testing.assert_allclose(est.posterior, est.prior, atol=1e-12)
    assert est.alpha == pytest.approx(1.0)
    assert est.interval(0.9) == pytest.approx((0.02 * 2500 ** 0.05, 0.02 * 2500 ** 0.95))
    assert est.solves == (0 if fast else 5)                      # one gate solve per step (or the ego's), no grid


@pytest.mark.parametrize("fast", [False, True], ids=["replicas", "fast"])
def test_follows_a_switch_from_aggressive_to_yielding(game, fast):
    est, trace = run(game, CLOSE, [GRID[1]] * 8 + [GRID[3]] * 8, 16, fast)
    alpha, (low, high), _, _ = trace[7]
    assert low <= GRID[1] <= high and alpha < 0.3                # aggressive before the switch
    alpha, (low, high), _, _ = trace[-1]
    assert alpha > 1.0 and low > GRID[1]                         # yielding after it, the old alpha excluded


def test_bad_inputs_raise_value_errors(game):
    est = AlphaEstimator("car_0", "car_1", game=game, grid_size=5)
    with pytest.raises(ValueError, match="reset"):
        est.update({car: np.r_[state, 0.0, 0.0] for car, state in FAR.items()})
    with pytest.raises(ValueError, match="reset"):
        est.alpha
    env = parallel_env(track="L", n_cars=2)
    env.reset(options={"initial_states": FAR})
    est.reset()
    states = env.states
    bad = {car: x.copy() for car, x in states.items()}
    bad["car_1"][3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        est.update(bad)
    with pytest.raises(ValueError, match="car_1"):
        est.update({"car_0": states["car_0"]})
    with pytest.raises(ValueError, match="dict"):
        est.update([states["car_0"], states["car_1"]])
    with pytest.raises(ValueError, match="level"):
        est.interval(1.0)
    ego = GNEMPCAgent("car_0", game=game, time_limit=NO_LIMIT)
    est.update(states)
    env.step({"car_0": ego.act(states), "car_1": np.zeros(2)})
    ego.act(env.states)
    with pytest.raises(ValueError, match="previous states"):      # a plan from the new states, not the previous
        est.update(env.states, reference=ego.last_solution)
    with pytest.raises(ValueError, match="converged RacingSolution"):
        est.update(env.states, reference="plan")
    for kwargs in ({"opponent": "car_7"}, {"opponent": "car_0"}, {"grid_size": 1}, {"alpha_range": (5, 1)},
                   {"switch_rate": 1.0}, {"input_noise": (0.0, 0.01)}, {"p_other": 0.0}):
        with pytest.raises(ValueError):
            AlphaEstimator(**{"ego": "car_0", "opponent": "car_1", "game": game, **kwargs})


def test_the_adaptive_agent_answers_the_estimate_with_consistent_beliefs(game):
    env = parallel_env(track="L", n_cars=2)
    agent = AdaptiveGNEAgent("car_0", "car_1", game=game, time_limit=NO_LIMIT,
                             estimator_options={"grid_size": 5, "time_limit": NO_LIMIT})
    opponent = GNEMPCAgent("car_1", alpha=GRID[1], game=game, time_limit=NO_LIMIT)
    env.reset(options={"initial_states": CLOSE})
    agent.reset()
    for _ in range(4):
        states = env.states
        env.step({"car_0": agent.act(states), "car_1": opponent.act(states)})
    assert [h["alpha"] for h in agent.history][0] == 1.0          # nothing known at the start: normalized
    last = agent.history[-1]
    assert last["informative"] and last["low"] <= GRID[1] <= last["high"]
    assert agent.alpha == pytest.approx(1.0 / last["alpha_hat"])   # consistent: ours = 1 / theirs
    assert agent.alpha > 3.0                                       # it yields to the aggressive opponent
    assert agent.factors == {"car_0": agent.alpha, "car_1": 1.0}
    agent.reset()
    assert agent.alpha == 1.0 and agent.history == [] and not agent.estimator.informative


def test_the_adaptive_agent_is_an_agent_kind_of_the_races():
    from gne_racing_env.study.race import make_agent, make_race_env, run_race
    env = make_race_env("L", steps=3)
    agent = make_agent("adaptive", "car_0", env.track, 0.05, env.params)
    assert isinstance(agent, AdaptiveGNEAgent) and agent.estimator.opponent == "car_1" and agent.alpha == 1.0
    opponent = make_agent("gne", "car_1", env.track, 1.0, env.params)
    for planner in (agent, opponent, *agent.estimator.replicas):
        planner.time_limit = NO_LIMIT
    result = run_race(env, {"car_0": agent, "car_1": opponent}, FAR, steps=3)
    assert result.steps == 3 and result.failures["car_0"] == 0 and len(agent.history) == 3
    assert all(h["alpha"] == 1.0 and not h["informative"] for h in agent.history)   # apart: nothing learned
    answering = make_agent("adaptive", "car_0", env.track, 0.05, env.params, best_response=[(0.1, 20.0), (10.0, 0.05)])
    assert answering.best_response is not None and agent.best_response is None


def test_the_race_command_checks_best_response_arguments(tmp_path):
    from gne_racing_env.cli import main
    from pathlib import Path
    answers = str(Path(__file__).resolve().parents[1] / "docs" / "respond_paper_mc_200" / "results.json")
    common = ["race", "--steps", "1", "--no-gif"]
    assert main(common + ["--best-response", answers]) == 2                  # the ego is not adaptive
    assert main(common + ["--ego-agent", "adaptive", "--price", "1"]) == 2   # a price without a map
    assert main(common + ["--ego-agent", "adaptive", "--best-response", answers, "--price", "0.5"]) == 2
    assert main(common + ["--ego-agent", "adaptive", "--bayes"]) == 2          # --bayes without a map


def _believe(agent, k):
    """Make the agent's estimator certain of grid cell ``k`` (informative, a GNE opponent)."""
    est = agent.estimator
    est.posterior = np.eye(len(est.grid))[k]
    est.informative, est.p_other = True, 0.0
    return est.alpha


def test_the_adaptive_agent_answers_with_a_given_best_response(game):
    from pathlib import Path
    from agents.adaptive import load_best_response
    step = [(0.1, 20.0), (10.0, 0.05)]   # yield below 0.1, press above 10, log-linear between
    agent = AdaptiveGNEAgent("car_0", "car_1", game=game, best_response=step, alpha_bounds=(0.02, 50.0),
                             estimator_options={"grid_size": 5})
    for k, expected in ((0, 20.0), (4, 0.05)):
        _believe(agent, k)
        assert agent.choose_alpha() == pytest.approx(expected)
    alpha_hat = _believe(agent, 2)                     # the middle cell: alpha_hat = 1
    t = (np.log(alpha_hat) - np.log(0.1)) / (np.log(10.0) - np.log(0.1))
    assert agent.choose_alpha() == pytest.approx(np.exp((1 - t) * np.log(20.0) + t * np.log(0.05)))
    agent.estimator.informative = False               # nothing known: the default alpha
    assert agent.choose_alpha() == 1.0
    pilot = Path(__file__).resolve().parents[1] / "docs" / "respond_paper_mc_pilot" / "results.json"
    table = load_best_response(pilot)
    assert len(table) == 7 and table[3] == (1.0, 1.0) and table[0] == (0.02, 50.0)
    for bad in ([], [(1.0, 0.0)], [(1.0, 2.0), (1.0, 3.0)], [(1.0,)], "fast"):
        with pytest.raises(ValueError, match="best_response"):
            AdaptiveGNEAgent("car_0", "car_1", game=game, best_response=bad, estimator_options={"grid_size": 5})
    with pytest.raises(ValueError, match="no response map"):
        load_best_response(pilot.parent / "missing.json")
    corner = pilot.parent.parent / "respond_corner_200" / "results.json"
    assert load_best_response(corner, price=1.0) == [(a, 0.02) for a, _ in load_best_response(corner)]
    with pytest.raises(ValueError, match="price 3"):
        load_best_response(corner, price=3.0)
    with pytest.raises(ValueError, match="no response map"):
        load_best_response(pilot, price=1.0)              # the pilot's map predates the priced headroom


def test_refilter_reproduces_the_filter_from_recorded_predictions(game):
    """benchmarks/alpha_id_refilter.py reruns the filter on recorded predictions: with the recording
    estimator's own noise model it gives the same estimates, bit for bit."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent.parent / "benchmarks"))
    from alpha_id_refilter import refilter

    env = parallel_env(track="L", n_cars=2)
    ego = GNEMPCAgent("car_0", alpha=1.0, game=game, time_limit=NO_LIMIT)
    opponent = GNEMPCAgent("car_1", alpha=GRID[1], game=game, time_limit=NO_LIMIT)
    est = AlphaEstimator("car_0", "car_1", game=game, grid_size=5, time_limit=NO_LIMIT, min_weight=0.0)
    env.reset(options={"initial_states": CLOSE})
    est.reset()
    est.update(env.states)
    states, predictions, interacting, alphas = [[env.states["car_0"], env.states["car_1"]]], [], [], []
    for _ in range(4):
        now = env.states
        env.step({"car_0": ego.act(now), "car_1": opponent.act(now)})
        est.update(env.states)
        states.append([env.states["car_0"], env.states["car_1"]])
        predictions.append(est.last_predictions.copy())
        interacting.append(not est.last_gated)
        alphas.append((est.alpha, est.interval(0.9)))
    recorded = {"states": np.array(states), "predictions": np.array(predictions),
                "interacting": np.array(interacting), "truth": np.full(4, GRID[1])}
    again = AlphaEstimator("car_0", "car_1", game=game, grid_size=5)
    trace = refilter(again, recorded)
    assert [(t[1], (t[2], t[3])) for t in trace] == alphas and all(interacting)
    assert again.solves == 0  # the predictions were the recorded ones
    sharper = refilter(AlphaEstimator("car_0", "car_1", game=game, grid_size=5, input_noise=(0.05, 0.001)), recorded)
    assert sharper[-1][3] / sharper[-1][2] < trace[-1][3] / trace[-1][2]  # less input noise: a narrower interval


def test_the_bayes_response_maximizes_the_maps_expected_score(game):
    """Two ego alphas, two opponent columns: pressing (0.05) scores 0.4 against a yielding
    opponent (10) and -0.2 against an aggressive one (0.1); yielding (20) scores 0.1 against
    both. Expected under a belief ``p`` on the aggressive column: ``0.4 - 0.6 p`` against 0.1,
    so the answer turns from pressing to yielding at ``p = 0.5``."""
    from pathlib import Path
    from agents.adaptive import ResponseScores, load_response_scores
    scores = ResponseScores(np.array([0.05, 20.0]), np.array([0.1, 10.0]), np.array([[-0.2, 0.4], [0.1, 0.1]]))
    log_alpha = np.log([0.1, 10.0])
    np.testing.assert_allclose(scores.expected(log_alpha, [0.25, 0.75]), [0.25, 0.1])
    assert scores.bayes_response(log_alpha, [0.4, 0.6]) == 0.05 and scores.bayes_response(log_alpha, [0.6, 0.4]) == 20.0
    np.testing.assert_allclose(scores.expected(np.log([1.0]), [1.0]), [0.1, 0.1])   # halfway in log: the mean
    np.testing.assert_allclose(scores.expected(np.log([0.01, 100.0]), [0.5, 0.5]), [0.1, 0.1])  # constant beyond
    agent = AdaptiveGNEAgent("car_0", "car_1", game=game, best_response=scores, alpha_bounds=(0.02, 50.0),
                             estimator_options={"grid_size": 5})
    agent.estimator.reset()
    est = agent.estimator    # the prior over [0.02, 50]: cells 0-1 below 0.1 ... a press on balance
    expected_prior = scores.expected(est.log_grid, est.posterior)
    assert agent.choose_alpha() == (0.05 if expected_prior[0] > expected_prior[1] else 20.0)
    _believe(agent, 0)                                # certain of 0.02: yield
    assert agent.choose_alpha() == 20.0
    _believe(agent, 4)                                # certain of 50: press
    assert agent.choose_alpha() == 0.05
    agent.estimator.p_other = 0.9                     # not a GNE agent: the default alpha
    assert agent.choose_alpha() == 1.0
    paper = load_response_scores(Path(__file__).resolve().parents[1] / "docs" / "respond_paper_mc_200" / "results.json",
                                 price=1.0)
    assert paper.scores.shape == (7, 7)
    assert paper.scores[0, 0] == pytest.approx(0.02 - 0.195)   # ego 0.02 vs 0.02: 4 wins, 39 contacts of 200
    for bad in (dict(ego_alphas=[1.0], opponent_alphas=[1.0, 2.0], scores=[[0.0]]),
                dict(ego_alphas=[1.0], opponent_alphas=[2.0, 1.0], scores=[[0.0, 0.0]])):
        with pytest.raises(ValueError):
            ResponseScores(**{k: np.array(v) for k, v in bad.items()})
    with pytest.raises(ValueError, match="contact price"):
        load_response_scores("x.json", price=-1.0)
