"""Replay the warm MCP solves of closed-loop races: an exact A/B test of solver changes.

Closed-loop timings move with the machine's load and, through the races, with every change
of the solver's path. This bench separates the two: ``--record`` races GNE-MPC
``alpha = 0.05`` against ``alpha = 1`` (the closed-loop bench's pair) from seeded
``paper_mc`` starts and saves every warm solve the agents ran (the MCP's parameters and
start, the solver options) to an ``.npz`` file; ``--replay`` solves each of them again with
today's code and reports CPU time per solve (mean, median, p95, p99, max), the solved count
and, with ``--compare`` (a previous replay's ``--save``), how many solutions are bitwise
identical and how many agree to 1e-9.

    python benchmarks/warm_solve_replay.py --record warm.npz [--races 10] [--seed 5] [--collision linearized]
    python benchmarks/warm_solve_replay.py --replay warm.npz [--save out.npz] [--compare ref.npz]
        [--newton-cap 15 | --first josephy_newton]

A recording of the game with linearized collision rows (``--collision linearized``) keeps that
in the file (``collision``), and its replay builds the same game.
"""
from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from agents import GNEMPCAgent
from agents.base import closed_loop_config
from gne_racing_env.envs.racing_env import parallel_env
from gne_racing_env.games.mcp import ParametricMCP
from gne_racing_env.racing.game import COLLISION_MODELS
from gne_racing_env.racing.scenarios import PAPER_MC_V_MAX, sample_paper_mc_cars
from gne_racing_env.racing.track import make_track

from closed_loop_bench import run as closed_loop_run

#: Solver options of a warm solve that are saved with it (the rest are the defaults).
OPTIONS = ("method", "tol", "max_iter", "time_limit", "warm_newton_iter")


def record(path: Path, races: int, seed: int, collision: str = "exact") -> int:
    """Race and save every warm solve; returns their number."""
    solves = []
    original = ParametricMCP.solve

    def recording(mcp, theta=None, z0=None, **options):
        if options.get("warm_start"):
            solves.append((np.array(mcp._theta(theta)), np.array(z0), [options.get(k, np.nan) for k in OPTIONS[1:]],
                           options.get("method", "auto")))
        return original(mcp, theta, z0, **options)

    track = make_track("L")
    rng = np.random.default_rng(seed)
    starts = [sample_paper_mc_cars(track, rng, 2) for _ in range(races)]
    ParametricMCP.solve = recording
    try:
        closed_loop_run("mcp", 2, starts, 60, math.inf, collision)
    finally:
        ParametricMCP.solve = original
    np.savez_compressed(path, theta=np.array([s[0] for s in solves]), z0=np.array([s[1] for s in solves]),
                        options=np.array([s[2] for s in solves]), method=np.array([s[3] for s in solves]),
                        collision=np.array(collision))
    return len(solves)


def replay(path: Path, newton_cap: int | None = None, first: str | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CPU seconds, solved flags and solutions of every recorded solve, with today's code.

    ``newton_cap``: instead of the recorded method, semismooth Newton for at most that many
    iterations, then (if it fails) the portfolio's cold order from the same start (the interior
    point first): the portfolio without the rest of a stalled warm Newton stage. ``first``: a
    method of :func:`~gne_racing_env.games.solvers.solve_mcp` (e.g. ``josephy_newton``) from the
    recorded start first, then (if it fails) the recorded solve."""
    data = np.load(path)
    env = parallel_env(track="L", n_cars=2, v_max=PAPER_MC_V_MAX)  # the recorded game's cars
    collision = str(data["collision"]) if "collision" in data.files else "exact"
    game = GNEMPCAgent("car_0", track=env.track, vehicle_params=env.params,
                       config=closed_loop_config(collision)).game
    env.close()
    game.wait_compiled()
    mcp = game.gnep.compiled().mcp
    cpu, solved, z = [], [], []
    for theta, z0, values, method in zip(data["theta"], data["z0"], data["options"], data["method"]):
        options = {k: (int(v) if k in ("max_iter", "warm_newton_iter") else float(v))
                   for k, v in zip(OPTIONS[1:], values) if np.isfinite(v)}
        begin = time.process_time()
        if first is not None:
            res = mcp.solve(theta, z0, method=first, warm_start=True, **options)
            if not res.converged:
                res = mcp.solve(theta, z0, method=str(method), warm_start=True, **options)
        elif newton_cap is None:
            res = mcp.solve(theta, z0, method=str(method), warm_start=True, **options)
        else:
            options = {k: v for k, v in options.items() if k != "max_iter"}
            res = mcp.solve(theta, z0, method="semismooth_newton", warm_start=True, max_iter=newton_cap, **options)
            if not res.converged:
                res = mcp.solve(theta, z0, method="auto", warm_start=False, **options)
        cpu.append(time.process_time() - begin)
        solved.append(res.converged)
        z.append(res.z)
    return np.array(cpu), np.array(solved), np.array(z)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--record", type=Path, help="race and save the warm solves here (.npz)")
    p.add_argument("--races", type=int, default=10)
    p.add_argument("--seed", type=int, default=5)
    p.add_argument("--collision", choices=COLLISION_MODELS, default="exact", help="the recorded game's collision rows")
    p.add_argument("--replay", type=Path, help="replay the warm solves saved here")
    p.add_argument("--save", type=Path, help="save the replay's solutions here (.npz)")
    p.add_argument("--compare", type=Path, help="a previous replay's --save: count identical solutions")
    p.add_argument("--newton-cap", type=int, help="replay as: Newton for at most this many iterations, "
                                                   "then the interior point from the start (see replay())")
    p.add_argument("--first", help="replay as: this solve_mcp method first (e.g. josephy_newton), then the "
                                    "recorded solve if it fails")
    args = p.parse_args(argv)
    if args.first and args.newton_cap:
        p.error("give --first or --newton-cap, not both")
    if not (args.record or args.replay):
        p.error("give --record PATH or --replay PATH")
    if args.record:
        n = record(args.record, args.races, args.seed, args.collision)
        print(f"recorded {n} warm solves of {args.races} races (seed {args.seed}) to {args.record}")
    if args.replay:
        cpu, solved, z = replay(args.replay, args.newton_cap, args.first)
        ms = cpu * 1e3
        print(f"| solves | solved | CPU total (s) | mean (ms) | median | p95 | p99 | max |\n|---|---|---|---|---|---|---|---|\n"
              f"| {ms.size} | {solved.sum()} | {cpu.sum():.2f} | {ms.mean():.2f} | {np.median(ms):.2f} | "
              f"{np.percentile(ms, 95):.1f} | {np.percentile(ms, 99):.1f} | {ms.max():.0f} |")
        if args.save:
            np.savez_compressed(args.save, z=z, cpu=cpu)
        if args.compare:
            ref = np.load(args.compare)
            same = int(np.all(z == ref["z"], axis=1).sum())
            gap = np.abs(z - ref["z"]).max(axis=1)
            close, near = int((gap < 1e-9).sum()), int((gap < 1e-4).sum())
            print(f"against {args.compare}: {same}/{z.shape[0]} bitwise identical, {close} within 1e-9, "
                  f"{near} within 1e-4 (the same solution); "
                  f"CPU total {cpu.sum():.2f} s vs {ref['cpu'].sum():.2f} s ({cpu.sum() / ref['cpu'].sum():.2f}x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
