"""``gne-race race`` (one custom race) and ``gne-race demo`` (the README's main job).

Both race ego ``car_0`` against opponent ``car_1`` (``race --cars 3|4``: against two or three
GNE-MPC opponents) from a seeded ``paper_mc`` start (on an open track, before its turn:
:func:`~gne_racing_env.racing.scenarios.open_track_start_range`), print the
outcome and solver statistics, and save a GIF of the race with the agents' predicted
trajectories.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from agents import EGO, OPPONENT, GNEMPCAgent
from agents.adaptive import load_best_response, load_response_scores
from agents.base import closed_loop_config
from agents.meta_alpha import DEFAULT_MODEL

from ..envs.racing_env import parallel_env
from ..envs.rendering import save_episode
from ..racing.scenarios import (EXTRA_V_MAX, PAPER_MC_V_MAX, open_track_start_range, sample_paper_mc,
                                sample_paper_mc_cars)
from ..racing.track import make_track
from ..study.race import AGENT_KINDS, make_agent, run_race
from . import Command
from .options import add_collision_argument, check_output_file, nonnegative_int, positive_float, positive_int


def _add_race_arguments(parser: argparse.ArgumentParser, demo: bool = False) -> None:
    parser.add_argument("--seed", type=nonnegative_int, default=0, help="seed of the paper_mc start")
    parser.add_argument("--steps", type=positive_int, default=20 if not demo else 30,
                        help="closed-loop steps of 0.1 s")
    parser.add_argument("--gif", type=Path, default=Path("race.gif"), help="where to save the race GIF")
    parser.add_argument("--no-gif", action="store_true", help="do not render or save a GIF")
    if demo:
        return
    parser.add_argument("--track", default="L", help="track name: L, straight, curve")
    parser.add_argument("--ego-alpha", type=positive_float, default=0.05, help="ego aggressiveness")
    parser.add_argument("--opponent-alpha", type=positive_float, default=1.0, help="opponent alpha")
    parser.add_argument("--ego-agent", choices=AGENT_KINDS, default="gne", help="ego agent type")
    parser.add_argument("--opponent-agent", choices=AGENT_KINDS, default="gne", help="opponent agent type")
    parser.add_argument("--best-response", type=Path, default=None,
                        help="a response map's results.json (gne-race respond): an adaptive agent answers with "
                             "its best response (at --price when given) instead of its default rule")
    parser.add_argument("--price", type=float, default=None,
                        help="with --best-response: the map's answers at this contact price (wins)")
    parser.add_argument("--bayes", action="store_true",
                        help="with --best-response: the adaptive car plays the map's alpha with the best score "
                             "(win - price * contact) expected under its whole estimate of the other car")
    parser.add_argument("--cars", type=int, choices=(2, 3, 4), default=2,
                        help="cars in the race (default 2); with 3 or 4 every car after car_0 is an "
                             "opponent (GNE-MPC only)")
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL,
                        help="the meta agent's trained alpha policy (.zip; it plans on the collision rows it was "
                             "trained with)")
    add_collision_argument(parser)


def race_from_args(track: str, ego: tuple, opponent: tuple, seed: int, steps: int, gif: Path | None,
                   cars: int = 2, best_response=None, collision: str = "exact", model=DEFAULT_MODEL) -> int:
    """Race, print the outcome, save the GIF. ``ego``/``opponent`` are ``(kind, alpha)``;
    ``cars``: 2, or 3-4 GNE-MPC cars (every car after ``car_0`` plays ``opponent``), from
    :func:`~gne_racing_env.racing.scenarios.sample_paper_mc_cars`; ``best_response``: the
    ``(opponent alpha, own alpha)`` answers of an ``adaptive`` agent (``None``: its default rule);
    ``collision``: the GNE-MPC agents' collision rows (``exact`` or ``linearized``); ``model``: a
    ``meta`` agent's policy."""
    if cars > 2 and (ego[0], opponent[0]) != ("gne", "gne"):
        raise ValueError(f"--cars {cars} races GNE-MPC agents only (--ego-agent gne --opponent-agent gne)")
    if best_response is not None and "adaptive" not in (ego[0], opponent[0]):
        raise ValueError("--best-response is an adaptive agent's: use --ego-agent adaptive (or --opponent-agent)")
    if gif is not None:
        check_output_file(gif, "--gif")
    env = parallel_env(track=make_track(track), n_cars=cars, v_max=PAPER_MC_V_MAX + (EXTRA_V_MAX,) * (cars - 2),
                       render_mode="rgb_array" if gif else None, max_steps=steps)
    rng = np.random.default_rng(seed)
    if cars == 2:
        start = sample_paper_mc(env.track, rng, open_track_start_range(env.track))
        agents = {name: make_agent(kind, name, env.track, alpha, env.params, steps, best_response, collision, model)
                  for name, (kind, alpha) in ((EGO, ego), (OPPONENT, opponent))}
    else:
        start = sample_paper_mc_cars(env.track, rng, cars)
        first = GNEMPCAgent(EGO, track=env.track, alpha=ego[1], n_cars=cars, vehicle_params=env.params,
                            config=closed_loop_config(collision))
        agents = {EGO: first, **{name: GNEMPCAgent(name, alpha=opponent[1], game=first.game)
                                 for name in env.possible_agents[1:]}}
    result = run_race(env, agents, start, steps=steps, record=gif is not None)
    outcome = "ego WINS" if result.win else "ego loses"
    why = " (crash)" if result.crash else " (off track)" if result.offtrack else ""
    rivals = f"opponent {_played(opponent, agents[OPPONENT])}" if cars == 2 else \
        f"{cars - 1} opponents {_played(opponent, agents[OPPONENT])}"
    print(f"track {track}, seed {seed}: ego {_played(ego, agents[EGO])} vs {rivals}, "
          f"{result.steps} steps of {env.dt:g} s")
    print(f"{outcome}{why}: gap s_ego - s_opp {result.initial_gap:+.3f} m -> {result.final_gap:+.3f} m")
    for name in agents:
        times = np.array(result.solve_times[name]) * 1e3
        if times.size:
            print(f"  {name}: {result.solves[name]} solves, {result.failures[name]} failures, solve time "
                  f"median {np.median(times):.1f} ms, p95 {np.percentile(times, 95):.1f} ms, max {times.max():.1f} ms")
    if any(agent.game.mcp.compiling for agent in agents.values() if hasattr(agent, "game")):
        print("  (solved in CasADi's virtual machine: the game's C version is compiling in the background, "
              "~1 min once per machine; later runs use it)")
    if gif is not None:
        save_episode(result.frames, gif, fps=1.0 / env.dt)
        print(f"saved {gif}")
    env.close()
    return 0


def _played(spec: tuple, agent) -> str:
    """``kind`` and the alpha the agent actually played: the given one (``gne``), the range and
    geometric mean of a policy's picks (``meta``) or of the adaptive rule's (``adaptive``), none
    for agents without one."""
    kind, alpha = spec
    if kind == "gne":
        return f"gne alpha={alpha:g}"
    if kind == "meta":
        picked, by = np.asarray(agent.alphas, dtype=float), "the policy"
    elif kind == "adaptive":
        picked, by = np.array([h["alpha"] for h in agent.history], dtype=float), "its estimate of the opponent"
    else:
        return kind
    if not picked.size:
        return kind
    return (f"{kind} alpha {picked.min():.3g}-{picked.max():.3g} (geometric mean "
            f"{float(np.exp(np.mean(np.log(picked)))):.3g}, picked by {by})")


def _run_race(args: argparse.Namespace) -> int:
    if (args.price is not None or args.bayes) and args.best_response is None:
        raise ValueError("--price and --bayes pick --best-response's answers: give --best-response too")
    if args.best_response is None:
        answers = None
    elif args.bayes:
        answers = load_response_scores(args.best_response, args.price or 0.0)
    else:
        answers = load_best_response(args.best_response, args.price)
    return race_from_args(args.track, (args.ego_agent, args.ego_alpha), (args.opponent_agent, args.opponent_alpha),
                          args.seed, args.steps, None if args.no_gif else args.gif, args.cars, answers, args.collision,
                          args.model)


def _run_demo(args: argparse.Namespace) -> int:
    return race_from_args("L", ("gne", 0.05), ("gne", 1.0), args.seed, args.steps,
                          None if args.no_gif else args.gif)


def _add_demo_arguments(parser: argparse.ArgumentParser) -> None:
    _add_race_arguments(parser, demo=True)


RACE = Command("race", "one race between two agents (GNE-MPC or a baseline) with a GIF", _add_race_arguments, _run_race)
DEMO = Command("demo", "the main job: ego alpha=0.05 vs a normalized opponent on the L track, saved as race.gif",
               _add_demo_arguments, _run_demo)
