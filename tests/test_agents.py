"""GNE-MPC agents and baselines: closed-loop races, start checks, fallbacks, plans."""
import math
from dataclasses import replace

import numpy as np
import pytest

from agents import BestResponseMPC, BlindMPCAgent, GNEMPCAgent, IBRAgent, NormalizedAgent
from agents.baselines import WARM_TOL, constant_speed_positions
from agents.gne_mpc import VM_BUDGET_FACTOR
from gne_racing_env.games import Solution
from gne_racing_env import parallel_env
from gne_racing_env.racing.game import RacingGame
from gne_racing_env.racing.scenarios import PAPER_MC_V_MAX
from gne_racing_env.study.sweep import frenet_state
from gne_racing_env.racing.track import TRACK_NAMES, make_track
from gne_racing_env.racing.vehicle import VehicleParams

PAPER_PARAMS = [VehicleParams(v_max=v) for v in PAPER_MC_V_MAX]


@pytest.fixture(scope="module")
def games():
    return {name: RacingGame(make_track(name), vehicle_params=PAPER_PARAMS) for name in TRACK_NAMES}


@pytest.mark.parametrize("track", TRACK_NAMES)
def test_two_gne_agents_race_20_steps_from_paper_mc(games, track):
    game = games[track]
    env = parallel_env(track=track, v_max=PAPER_MC_V_MAX)
    env.reset(seed=7, options={"scenario": "paper_mc"})
    ego = GNEMPCAgent("car_0", alpha=0.05, game=game)
    opp = NormalizedAgent("car_1", game=game)
    steps = 0
    while env.agents and steps < 20:
        actions = {}
        for agent in (ego, opp):
            if agent.agent_id in env.agents:
                actions[agent.agent_id] = agent.act(env.states)
                assert np.all(np.isfinite(actions[agent.agent_id]))
                for car, xy in agent.last_plan.items():
                    env.set_plan(car, xy)
        _, _, terms, _, infos = env.step(actions)
        steps += 1
        for car, done in terms.items():  # neither car touches the other or leaves the track
            assert not infos[car]["contact"] and not infos[car]["off_track"]
            assert not done or infos[car]["finished"]  # the only way out: the end of an open track
    if env.track.closed:
        assert steps == 20 and env.agents == ["car_0", "car_1"]
    for agent in (ego, opp):
        assert sum(agent.stats.statuses.values()) == len(agent.stats.solve_times) + agent.stats.statuses["contact"] \
            + agent.stats.statuses["off_track"]
        assert agent.stats.failures <= agent.stats.solves
        assert agent.stats.statuses["solved"] == agent.stats.solves - agent.stats.failures
        assert agent.stats.statuses["solved"] >= 0.8 * agent.stats.solves


def test_a_start_in_contact_gives_a_clear_status_and_a_safe_action(games):
    game = games["straight"]
    track = game.track
    states = {"car_0": frenet_state(track, 1.5, 2.0, 0.0), "car_1": frenet_state(track, 1.5, 2.25, 0.05)}
    env = parallel_env(track="straight", v_max=PAPER_MC_V_MAX)
    env.reset(seed=0, options={"initial_states": states, "allow_contact": True})
    behind, ahead = GNEMPCAgent("car_0", game=game), GNEMPCAgent("car_1", game=game)
    u_behind, u_ahead = behind.act(env.states), ahead.act(env.states)
    assert behind.stats.last_status == ahead.stats.last_status == "contact"
    assert behind.stats.solves == 0 and behind.stats.failures == 0
    assert u_behind[0] == pytest.approx(PAPER_PARAMS[0].a_min)  # the car behind brakes
    assert u_ahead[0] == 0.0  # the car ahead keeps its speed
    assert u_behind[1] == pytest.approx(0.0) and u_ahead[1] == pytest.approx(0.0)  # lane held on a straight


def test_a_start_off_the_track_gives_a_clear_status_and_steers_back(games):
    game = games["straight"]
    track = game.track
    states = {"car_0": frenet_state(track, 1.5, 2.0, 0.6), "car_1": frenet_state(track, 1.5, 4.0, 0.0)}
    agent = GNEMPCAgent("car_0", game=game)
    u = agent.act(states)
    assert agent.stats.last_status == "off_track" and agent.stats.solves == 0
    assert u[0] == pytest.approx(PAPER_PARAMS[0].a_min) and u[1] < 0  # brake, steer right towards the track
    other = GNEMPCAgent("car_1", game=game)  # the opponent is off the track: planned from its projection
    other.act(states)
    assert other.stats.last_status == "solved"


def test_solver_failures_fall_back_to_the_shifted_plan_then_brake(games, monkeypatch):
    game = games["straight"]
    track = game.track
    states = {"car_0": frenet_state(track, 1.0, 1.0, 0.15), "car_1": frenet_state(track, 2.0, 0.3, -0.1)}
    agent = GNEMPCAgent("car_1", alpha=0.5, game=game)
    agent.act(states)
    plan = agent.last_solution.inputs["car_1"].copy()
    solve = game.solve

    def failing(*args, **kwargs):
        sol = solve(*args, **kwargs)
        return replace(sol, solution=replace(sol.solution, converged=False, status="max_iterations"))

    monkeypatch.setattr(game, "solve", failing)
    for k in range(1, game.horizon):
        np.testing.assert_allclose(agent.act(states), plan[k])
        assert agent.stats.last_status == "fallback_shifted"
    u = agent.act(states)
    assert agent.stats.last_status == "fallback_brake" and u[0] == pytest.approx(PAPER_PARAMS[1].a_min)
    assert agent.stats.failures == game.horizon and agent.stats.solves == game.horizon + 1
    assert len(agent.stats.solve_times) == game.horizon + 1


def test_second_act_warm_starts_from_the_shifted_previous_solution(games, monkeypatch):
    game = games["straight"]
    track = game.track
    states = {"car_0": frenet_state(track, 1.0, 1.0, 0.15), "car_1": frenet_state(track, 2.0, 0.3, -0.1)}
    agent = GNEMPCAgent("car_1", alpha=0.5, game=game)
    agent.act(states)
    first = agent.last_solution
    later = {"car_0": frenet_state(track, 1.0, 1.1, 0.15), "car_1": frenet_state(track, 2.0, 0.5, -0.1)}
    expected = game.shift(first, agent.project(game.unwrap(later)))
    guesses, solve = [], game.solve

    def spy(*args, **kwargs):
        guesses.append(kwargs.get("initial_guess"))
        return solve(*args, **kwargs)

    monkeypatch.setattr(game, "solve", spy)
    agent.act(later)
    assert agent.stats.last_status == "solved" and len(guesses) == 1  # warm solve converged, no cold retry
    guess = guesses[0]
    assert guess is not None
    for car in game.players:
        np.testing.assert_array_equal(guess.x[car], expected.x[car])
    np.testing.assert_array_equal(guess.sigma, expected.sigma)
    assert agent.last_solution.iterations <= 10  # a warm start: a few Newton steps


def test_agent_plan_follows_its_alpha(games):
    """On the straight example the aggressive car keeps its lane: less lateral motion at small alpha."""
    game = games["straight"]
    track = game.track
    states = {"car_0": frenet_state(track, 1.0, 1.0, 0.15), "car_1": frenet_state(track, 2.0, 0.3, -0.1)}
    sway = {}
    for alpha in (0.05, 20.0):
        agent = GNEMPCAgent("car_1", alpha=alpha, game=game)
        agent.act(states)
        y = agent.last_solution.states["car_1"][:, 3]
        sway[alpha] = np.ptp(y)
        assert set(agent.last_plan) == {"car_0", "car_1"} and agent.last_plan["car_1"].shape == (11, 2)
    assert sway[0.05] < sway[20.0]


def test_blind_mpc_avoids_the_constant_speed_prediction(games):
    game = games["straight"]
    track = game.track
    states = {"car_0": frenet_state(track, 1.0, 1.0, 0.15), "car_1": frenet_state(track, 2.0, 0.3, -0.1)}
    agent = BlindMPCAgent("car_1", game=game)
    u = agent.act(states)
    assert agent.stats.last_status == "solved" and np.all(np.isfinite(u))
    own, opp = agent.last_plan["car_1"], agent.last_plan["car_0"]
    np.testing.assert_allclose(opp[:, 0], 1.0 + 0.1 * np.arange(11) * 1.0)  # constant speed, own lane
    np.testing.assert_allclose(opp[:, 1], 0.15)
    assert np.min(np.hypot(*(own[1:] - opp[1:]).T)) >= 0.4 - 1e-6


def test_the_best_response_warm_solve_is_ipopts_solution_one_step_later(games):
    """The warm MCP solve (KKT conditions from the shifted primal and duals) lands on the local
    solution IPOPT finds from the same shifted plan, in a fraction of the iterations."""
    game = games["straight"]
    track = game.track
    planner = BestResponseMPC(game, "car_1")
    x = frenet_state(track, 2.0, 0.3, -0.1)
    ego = lambda s: constant_speed_positions(game, "car_0", frenet_state(track, 1.0, s, 0.15))
    ok, first, _ = planner.solve(x, [ego(1.0)])
    assert ok and first.method == "ipopt" and first.status == "solved"  # no warm start yet
    x_next = game.cars["car_1"].frenet_states(first.x["car_1"], x)[1]
    x_next = frenet_state(track, x_next[0], x_next[2], x_next[3], x_next[1])
    ok, warm, _ = planner.solve(x_next, [ego(1.1)], planner.shift(first))
    assert ok and warm.method.startswith("auto") and warm.residual <= WARM_TOL
    ok, cold, _ = planner.solve(x_next, [ego(1.1)], planner.shift(first).x["car_1"])
    assert ok and cold.method == "ipopt"
    np.testing.assert_allclose(warm.x["car_1"], cold.x["car_1"], atol=1e-5)
    for bad_x0, bad_others in ((np.full(6, np.nan), [ego(1.1)]), (x_next[:4], [ego(1.1)]), (x_next, [ego(1.1)[:3]]),
                               (x_next, [])):
        with pytest.raises(ValueError, match="BestResponseMPC.solve"):
            planner.solve(bad_x0, bad_others, planner.shift(first))
    shifted = planner.shift(first)
    assert shifted.equality_multipliers["car_1"].size == planner.n_dynamics
    np.testing.assert_array_equal(shifted.equality_multipliers["car_1"][:-4],
                                  first.equality_multipliers["car_1"][4:])


def test_after_a_failed_plan_the_blind_mpc_restarts_ipopt_from_its_last_good_plan(games):
    game = games["straight"]
    track = game.track
    agent = BlindMPCAgent("car_1", game=game)
    free = {"car_0": frenet_state(track, 1.0, 3.0, 0.15), "car_1": frenet_state(track, 2.0, 0.3, -0.1)}
    agent.act(free)
    assert agent.stats.last_status == "solved" and isinstance(agent._previous["car_1"], Solution)
    # a stopped car 0.385 m ahead in the same lane (bodies apart): no plan keeps d_safe at the next step
    blocked = {"car_0": frenet_state(track, 0.0, 0.785, -0.1), "car_1": frenet_state(track, 2.0, 0.4, -0.1)}
    agent.act(blocked)
    assert agent.stats.last_status == "fallback_shifted" and agent.stats.failures == 1
    previous = agent._previous["car_1"]
    assert isinstance(previous, np.ndarray)  # the plan only: the next guess is primal, IPOPT first
    assert isinstance(agent._guess(agent.planner), np.ndarray)


@pytest.mark.parametrize("kind", [BlindMPCAgent, IBRAgent])
def test_the_baselines_stop_at_their_time_budget(games, kind):
    game = games["straight"]
    track = game.track
    states = {"car_0": frenet_state(track, 1.0, 1.0, 0.15), "car_1": frenet_state(track, 2.0, 0.3, -0.1)}
    agent = kind("car_1", game=game, time_limit=1e-4)
    u = agent.act(states)
    assert agent.stats.last_status == "fallback_brake" and agent.stats.time_limits == 1 and np.all(np.isfinite(u))
    compiled = all(p.solver.compiled and p.gnep.compiled().mcp.compiled for p in agent._planners())
    assert kind("car_1", game=game).budget() == pytest.approx(game.dt * (1.0 if compiled else VM_BUDGET_FACTOR))
    assert kind("car_1", game=game, time_limit=math.inf).budget() == math.inf
    for bad in (0.0, -1.0):
        with pytest.raises(ValueError, match="time_limit"):
            kind("car_1", game=game, time_limit=bad)


def test_ibr_converges_to_mutual_best_responses_on_the_straight(games):
    game = games["straight"]
    track = game.track
    states = {"car_0": frenet_state(track, 1.0, 1.0, 0.15), "car_1": frenet_state(track, 2.0, 0.3, -0.1)}
    agent = IBRAgent("car_1", max_iterations=10, tol=1e-4, game=game)
    agent.act(states)
    assert agent.stats.last_status == "solved" and agent.converged == 1 and agent.rounds[-1] <= 10
    plans = agent.last_plan
    assert np.min(np.hypot(*(plans["car_0"][1:] - plans["car_1"][1:]).T)) >= 0.4 - 1e-6
    # a converged IBR point is a GNE: no car improves against the other's final plan
    for car in game.players:
        other = [c for c in game.players if c != car][0]
        ok, sol, _ = agent.planners[car].solve(states[car], [plans[other][1:]])
        z = sol.x[car]
        best = -z[-2] + 0.05 * np.sum(z.reshape(-1, 6)[:, :2] ** 2)
        mine = agent.planners[car].solver(x0=z, p=np.concatenate([states[car], plans[other][1:].ravel()]),
                                          lbx=game.cars[car].lb, ubx=game.cars[car].ub,
                                          lbg=agent.planners[car].lbg, ubg=agent.planners[car].ubg)
        assert ok and float(mine["f"]) == pytest.approx(best, abs=1e-6)


def test_bad_agent_arguments_are_rejected(games):
    game = games["straight"]
    with pytest.raises(ValueError):
        GNEMPCAgent("car_0", alpha=0.0, game=game)
    with pytest.raises(ValueError):
        NormalizedAgent("car_0", alpha=0.5, game=game)
    with pytest.raises(KeyError):
        GNEMPCAgent("car_7", game=game)
    with pytest.raises(ValueError):
        IBRAgent("car_0", max_iterations=0, game=game)
    agent = GNEMPCAgent("car_0", game=game)
    with pytest.raises(KeyError):
        agent.act({"car_0": np.zeros(6)})
