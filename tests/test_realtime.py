"""The real-time GNE-MPC planner: per-step time budget, same equilibria as the MCP portfolio, N cars.

Performance lives in ``benchmarks/closed_loop_bench.py``; these tests check values only.
"""
import math
import time

import numpy as np
import pytest

from agents import GNEMPCAgent
from gne_racing_env.games.ipopt import Deadline
from gne_racing_env.racing import game as racing_game
from gne_racing_env.commands.race import race_from_args
from gne_racing_env.racing.scenarios import sample_paper_mc, sample_paper_mc_cars, start_is_clear
from gne_racing_env.study.race import make_race_env
from gne_racing_env.racing.track import make_track


@pytest.fixture(scope="module")
def game():
    return GNEMPCAgent("car_0", track="L").game


def test_time_budget_ends_in_time_limit_and_the_fallback(game):
    start = sample_paper_mc(game.track, np.random.default_rng(3))
    agent = GNEMPCAgent("car_0", alpha=0.05, game=game, time_limit=1e-5)
    u = agent.act(start)
    assert agent.stats.solves == 1 and agent.stats.failures == 1 and agent.stats.time_limits == 1
    assert agent.stats.last_status == "fallback_brake"
    assert agent.stats.stages[-1][-1].status == "time_limit"  # every stage is reported, the last one stopped
    assert u[0] == pytest.approx(game.vehicle_params[0].a_min)
    generous = GNEMPCAgent("car_0", alpha=0.05, game=game, time_limit=math.inf)
    generous.act(start)
    assert generous.stats.failures == 0 and generous.stats.time_limits == 0


def test_the_cold_starts_ipopt_stops_at_the_time_limit(game):
    x0 = game.unwrap(sample_paper_mc(game.track, np.random.default_rng(3)))
    factors = game.alpha_factors("car_0", 0.05)
    solver = game._potential_nlp()["solver"]  # (its stats say why it ended)
    stopped = game.cold_start(x0, factors, time_limit=1e-9)
    assert solver.stats()["return_status"] == "User_Requested_Stop" and stopped.status == "time_limit"
    lane = game.lane_keeping_start(x0)  # what a cold start falls back to
    assert all(np.array_equal(stopped.x[car], lane.x[car]) for car in game.players)
    full = game.cold_start(x0, factors, time_limit=math.inf)
    assert solver.stats()["success"] and not np.array_equal(full.x["car_0"], lane.x["car_0"])
    # the whole solve: its IPOPT stopped, it reports the time limit without starting the MCP solver
    sol = game.solve(x0, factors=factors, time_limit=1e-9)
    assert not sol.converged and sol.status == "time_limit"
    assert [(s.method, s.status) for s in sol.stages] == [("potential_nlp", "time_limit")]


def test_the_deadline_stops_ipopt_before_an_iteration_would_pass_it():
    deadline = Deadline()
    assert deadline.eval([]) == [0]  # no deadline set: never
    deadline.start(10.0)
    assert deadline.eval([]) == [0]  # a fast iteration: 10 s left
    deadline.limits.last -= 20.0  # an iteration that took 20 s: the next one would end past the deadline
    assert deadline.eval([]) == [1]
    assert deadline.eval([]) == [1]  # a fast one after it: the next may take as long as the longest
    deadline.start(10.0)  # a new solve forgets the old one's iterations
    assert deadline.eval([]) == [0]
    deadline.start(0.0)  # no time at all: stop after the first iteration
    assert deadline.eval([]) == [1]


@pytest.mark.parametrize("warm_newton_iter", [racing_game.WARM_NEWTON_ITER, 1])
def test_realtime_plans_are_certified_equilibria_of_the_reference_planner(warm_newton_iter, monkeypatch):
    """Closed loop with the real-time planner; at every step the MCP portfolio (the reference
    planner) from the same shifted solution finds the same equilibrium, and it certifies.
    With one Newton iteration every warm step goes through the potential-NLP restart."""
    monkeypatch.setattr(racing_game, "WARM_NEWTON_ITER", warm_newton_iter)
    env = make_race_env("L", steps=6)
    start = sample_paper_mc(env.track, np.random.default_rng(11))
    agent = GNEMPCAgent("car_0", track=env.track, alpha=0.05, vehicle_params=env.params, time_limit=math.inf,
                        planner="realtime")
    reference = GNEMPCAgent("car_0", alpha=0.05, game=agent.game, time_limit=math.inf, planner="mcp")
    opponent = GNEMPCAgent("car_1", alpha=1.0, game=agent.game, time_limit=math.inf)
    env.reset(options={"initial_states": start})
    for step in range(6):
        states = env.states
        previous = agent.last_solution
        u = agent.act(states)
        assert agent.stats.last_status == "solved"
        restarted = any(s.method.startswith("potential_nlp") for s in agent.stats.stages[-1])
        assert restarted == (step == 0 or warm_newton_iter == 1)
        sol = agent.last_solution
        assert sol.residual <= agent.tol
        assert agent.game.verify(sol, tol=1e-5).is_equilibrium
        reference.last_solution = previous
        reference.act(states)
        for car in agent.game.players:
            np.testing.assert_allclose(sol.inputs[car], reference.last_solution.inputs[car], atol=1e-4)
        env.step({"car_0": u, "car_1": opponent.act(states)})


@pytest.mark.parametrize("n_cars", [3])
def test_n_car_starts_and_race_solve_and_certify(n_cars, tmp_path):
    track = make_track("L")
    start = sample_paper_mc_cars(track, np.random.default_rng(0), n_cars)
    assert sorted(start) == [f"car_{i}" for i in range(n_cars)] and start_is_clear(track, start)
    assert sample_paper_mc_cars(track, np.random.default_rng(0), 2).keys() == {"car_0", "car_1"}
    agent = GNEMPCAgent("car_0", track=track, alpha=0.05, n_cars=n_cars, time_limit=math.inf)
    agent.act(start)
    assert agent.stats.last_status == "solved"
    report = agent.game.verify(agent.last_solution, tol=1e-5)
    assert report.is_equilibrium and report.kkt_residual <= agent.tol
    assert race_from_args("L", ("gne", 0.05), ("gne", 1.0), seed=0, steps=2, gif=None, cars=n_cars) == 0


def test_linearized_collision_rows_race_certified_and_apart(tmp_path):
    """Closed loop with linearized collision rows: every step solves, certifies as an equilibrium
    of the game linearized at its warm start, and plans the cars at least d_safe apart; a
    three-car race runs from the command's entry point."""
    from agents.base import closed_loop_config
    env = make_race_env("L", steps=8)
    start = sample_paper_mc(env.track, np.random.default_rng(11))
    config = closed_loop_config("linearized")
    ego = GNEMPCAgent("car_0", track=env.track, alpha=0.05, vehicle_params=env.params, time_limit=math.inf,
                      config=config)
    opponent = GNEMPCAgent("car_1", alpha=1.0, game=ego.game, time_limit=math.inf)
    env.reset(options={"initial_states": start})
    for _ in range(8):
        states = env.states
        actions = {"car_0": ego.act(states), "car_1": opponent.act(states)}
        for agent in (ego, opponent):
            sol = agent.last_solution
            assert agent.stats.last_status == "solved" and sol.residual <= agent.tol
            assert "normal_car_0_car_1" in sol.solution.params
            assert agent.game.verify(sol, tol=1e-5).is_equilibrium
            assert sol.min_distance() >= ego.game.d_safe - 1e-6
        env.step(actions)
    assert race_from_args("L", ("gne", 0.05), ("gne", 1.0), seed=0, steps=2, gif=None, cars=3,
                          collision="linearized") == 0


def test_the_closed_loop_bench_keeps_every_stage_of_its_slowest_calls():
    """benchmarks/closed_loop_bench.py: the slowest calls come slowest first, each with the stages
    it ran, and their stages fit inside the call."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).parent.parent / "benchmarks"))
    import closed_loop_bench
    track = make_track("L")
    starts = [sample_paper_mc_cars(track, np.random.default_rng(seed), 2) for seed in (0, 1)]
    result = closed_loop_bench.run("mcp", 2, starts, steps=3, time_budget=math.inf)
    slowest = result["slowest_calls"]
    assert len(slowest) == result["calls"] == 2 * 2 * (3 - 1)  # two races, two agents, after the first call
    assert [c["ms"] for c in slowest] == sorted((c["ms"] for c in slowest), reverse=True)
    assert slowest[0]["ms"] == pytest.approx(result["max_ms"])
    for call in slowest:
        assert call["stages"] and all(len(stage) == 4 for stage in call["stages"])
        assert call["stages"][-1][1] == "solved"  # no budget: every plan solves
        assert sum(stage[3] for stage in call["stages"]) <= call["ms"]


def test_a_warm_solve_out_of_time_starts_no_cold_start(game, monkeypatch):
    """A warm solve that ran out of time ends the plan in the fallback, even when the agent's own
    clock says some budget is left (the solvers stop an iteration early): a cold start begun then
    would overrun the budget."""
    start = sample_paper_mc(game.track, np.random.default_rng(3))
    agent = GNEMPCAgent("car_0", alpha=0.05, game=game, time_limit=math.inf)
    agent.act(start)
    assert agent.stats.last_status == "solved"
    real, cold = agent._solve, []

    def out_of_time_when_warm(x, guess, deadline, fallbacks=True):
        cold.append(guess is None)
        return real(x, guess, deadline if guess is None else time.perf_counter() + 1e-9, fallbacks)

    monkeypatch.setattr(agent, "_solve", out_of_time_when_warm)
    agent.act(start)
    assert cold == [False] and agent.stats.last_status == "fallback_shifted"
    assert agent.stats.time_limits == 1
