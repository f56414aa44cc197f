"""``gne-race race`` (one custom race) and ``gne-race demo`` (the README's main job).

Both race ego ``car_0`` against opponent ``car_1`` (``race --cars 3|4``: against two or three
GNE-MPC opponents) from a seeded ``paper_mc`` start, print the
outcome and solver statistics, and save a GIF of the race with the agents' predicted
trajectories.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from gne_racing_env.cli import command
from gne_racing_env.study.race import AGENT_KINDS



def _positive(text: str) -> float:
    value = float(text)
    if not np.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def _add_race_arguments(parser: argparse.ArgumentParser, demo: bool = False) -> None:
    parser.add_argument("--seed", type=int, default=0, help="seed of the paper_mc start (default 0)")
    parser.add_argument("--steps", type=int, default=20 if not demo else 30,
                        help="closed-loop steps of 0.1 s")
    parser.add_argument("--gif", type=Path, default=Path("race.gif"), help="where to save the race GIF")
    parser.add_argument("--no-gif", action="store_true", help="do not render or save a GIF")
    if demo:
        return
    parser.add_argument("--track", default="L", help="track name: L, straight, curve (default L)")
    parser.add_argument("--ego-alpha", type=_positive, default=0.05, help="ego aggressiveness (default 0.05)")
    parser.add_argument("--opponent-alpha", type=_positive, default=1.0, help="opponent alpha (default 1)")
    parser.add_argument("--ego-agent", choices=AGENT_KINDS, default="gne", help="ego agent type")
    parser.add_argument("--opponent-agent", choices=AGENT_KINDS, default="gne", help="opponent agent type")
    parser.add_argument("--cars", type=int, choices=(2, 3, 4), default=2,
                        help="cars in the race (default 2); with 3 or 4 every car after car_0 is an "
                             "opponent (GNE-MPC only)")


def race_from_args(track: str, ego: tuple, opponent: tuple, seed: int, steps: int, gif: Path | None,
                   cars: int = 2) -> int:
    """Race, print the outcome, save the GIF. ``ego``/``opponent`` are ``(kind, alpha)``;
    ``cars``: 2, or 3-4 GNE-MPC cars (every car after ``car_0`` plays ``opponent``), from
    :func:`~gne_racing_env.racing.scenarios.sample_paper_mc_cars`."""
    from gne_racing_env.envs.racing_env import parallel_env
    from gne_racing_env.racing.scenarios import EXTRA_V_MAX, PAPER_MC_V_MAX, sample_paper_mc_cars
    from gne_racing_env.racing.track import make_track
    from gne_racing_env.study.race import EGO, make_agent, run_race

    if steps < 1:
        raise ValueError(f"--steps must be >= 1, got {steps}")
    if cars > 2 and (ego[0], opponent[0]) != ("gne", "gne"):
        raise ValueError(f"--cars {cars} races GNE-MPC agents only (--ego-agent gne --opponent-agent gne)")
    env = parallel_env(track=make_track(track), n_cars=cars, v_max=PAPER_MC_V_MAX + (EXTRA_V_MAX,) * (cars - 2),
                       render_mode="rgb_array" if gif else None, max_steps=steps)
    start = sample_paper_mc_cars(env.track, np.random.default_rng(seed), cars)
    if cars == 2:
        agents = {name: make_agent(kind, name, env.track, alpha, env.params, steps)
                  for name, (kind, alpha) in ((EGO, ego), ("car_1", opponent))}
    else:
        from agents import GNEMPCAgent

        first = GNEMPCAgent(EGO, track=env.track, alpha=ego[1], n_cars=cars, vehicle_params=env.params)
        agents = {EGO: first, **{name: GNEMPCAgent(name, alpha=opponent[1], game=first.game)
                                 for name in env.possible_agents[1:]}}
    result = run_race(env, agents, start, steps=steps, record=gif is not None)
    outcome = "ego WINS" if result.win else "ego loses"
    why = " (crash)" if result.crash else " (off track)" if result.offtrack else ""
    print(f"track {track}, seed {seed}: ego {ego[0]} alpha={ego[1]:g} vs {cars - 1} opponent(s) {opponent[0]} "
          f"alpha={opponent[1]:g}, {result.steps} steps of {env.dt:g} s")
    print(f"{outcome}{why}: gap s_ego - s_opp {result.initial_gap:+.3f} m -> {result.final_gap:+.3f} m")
    for name in agents:
        times = np.array(result.solve_times[name]) * 1e3
        if times.size:
            print(f"  {name}: {result.solves[name]} solves, {result.failures[name]} failures, solve time "
                  f"median {np.median(times):.1f} ms, p95 {np.percentile(times, 95):.1f} ms, max {times.max():.1f} ms")
    if any(agent.game.mcp.compiling for agent in agents.values() if hasattr(agent, "game")):
        print("  (solved in CasADi's virtual machine: the game's C version is compiling in the background, "
              "~40 s once per machine; later runs use it)")
    if gif is not None:
        from gne_racing_env.envs.rendering import save_episode

        gif.parent.mkdir(parents=True, exist_ok=True)
        save_episode(result.frames, gif, fps=1.0 / env.dt)
        print(f"saved {gif}")
    env.close()
    return 0


def _run_race(args: argparse.Namespace) -> int:
    return race_from_args(args.track, (args.ego_agent, args.ego_alpha), (args.opponent_agent, args.opponent_alpha),
                          args.seed, args.steps, None if args.no_gif else args.gif, args.cars)


def _run_demo(args: argparse.Namespace) -> int:
    return race_from_args("L", ("gne", 0.05), ("gne", 1.0), args.seed, args.steps,
                          None if args.no_gif else args.gif)


command("race", "one race between two agents (GNE-MPC or a baseline) with a GIF", _add_race_arguments)(_run_race)
command("demo", "the main job: ego alpha=0.05 vs a normalized opponent on the L track, saved as race.gif",
        lambda p: _add_race_arguments(p, demo=True))(_run_demo)
