"""Closed-loop speed of the baseline agents (opponent-blind MPC, iterated best response).

Races from seeded ``paper_mc`` starts: the normalized GNE-MPC agent (``car_0``) against the
baseline on ``car_1``, both on the closed-loop game (``--collision`` rows for the GNE agent; the
baselines' best responses keep the exact collision discs). Every baseline ``act`` after the first
of a race is timed in CPU seconds (``time.process_time``): mean, median, p95, p99, max; plus the
plans that failed and, for IBR, the rounds per step and the steps that converged. Every agent races
twice: with its best responses solved warm as an MCP (the default, :class:`~agents.BestResponseMPC`)
and with IPOPT only (``warm=False``, the baseline); the ratios are warm over IPOPT.

``--time-budget`` is the baselines' per-step budget (default: none, ``math.inf``; the agents' own
default is the step, 0.1 s).

    python benchmarks/baseline_agents_bench.py [--agents blind,ibr] [--races 5] [--seed 0]
        [--collision linearized] [--time-budget S] [--json PATH]
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from agents import GNEMPCAgent
from agents.base import EGO, OPPONENT, closed_loop_config
from agents.baselines import BlindMPCAgent, IBRAgent
from gne_racing_env.commands.options import check_output_file
from gne_racing_env.envs.racing_env import parallel_env
from gne_racing_env.racing.game import COLLISION_MODELS
from gne_racing_env.racing.scenarios import PAPER_MC_V_MAX

AGENTS = {"blind": BlindMPCAgent, "ibr": IBRAgent}


def run(kind: str, warm: bool, races: int, seed: int, collision: str, time_budget: float = math.inf,
        steps: int = 60) -> dict:
    """Race ``races`` starts (seeds ``seed, seed + 1, ...``) against the baseline ``kind`` (its best
    responses warm as an MCP, or IPOPT only); its figures."""
    env = parallel_env(track="L", n_cars=2, v_max=PAPER_MC_V_MAX, max_steps=steps)
    config = closed_loop_config(collision)
    ego = GNEMPCAgent(EGO, track=env.track, vehicle_params=env.params, config=config, alpha=1.0)
    baseline = AGENTS[kind](OPPONENT, track=env.track, vehicle_params=env.params, config=config,
                            time_limit=time_budget)
    ego.game.wait_compiled()
    planners = baseline.planners.values() if kind == "ibr" else [baseline.planner]
    for planner in planners:  # compiled code first, as the GNE agent's
        planner.warm = warm
        planner.solver.wait_compiled()
        planner.gnep.compiled().mcp.wait_compiled()
    cpu = []
    for race in range(races):
        env.reset(seed=seed + race, options={"scenario": "paper_mc"})
        ego.reset()
        baseline.reset()
        for step in range(steps):
            states = env.states
            own = ego.act(states)
            start = time.process_time()
            theirs = baseline.act(states)
            if step:
                cpu.append(time.process_time() - start)
            env.step({EGO: own, OPPONENT: theirs})
            if not env.agents:
                break
    env.close()
    ms = np.array(cpu) * 1e3
    out = {"agent": kind, "solver": "warm MCP, IPOPT" if warm else "IPOPT only", "races": races, "calls": int(ms.size), "mean": float(ms.mean()),
           "median": float(np.median(ms)), "p95": float(np.percentile(ms, 95)),
           "p99": float(np.percentile(ms, 99)), "max": float(ms.max()),
           "solves": baseline.stats.solves, "failures": baseline.stats.failures,
           "time_limits": baseline.stats.time_limits}
    if kind == "ibr":
        out.update(rounds=float(np.mean(baseline.rounds)), converged=baseline.converged, steps=len(baseline.rounds))
    return out


def table(rows: list[dict]) -> str:
    """Rows in pairs (warm, IPOPT only) per agent; the warm row's ratios are over its pair's."""
    lines = ["| agent | best responses | calls | mean ms | median | p95 | p99 | max | failed plans | "
             "IBR rounds (converged) | mean / median / p95 vs IPOPT only |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for warm, ipopt in zip(rows[::2], rows[1::2]):
        for r in (warm, ipopt):
            ibr = f"{r['rounds']:.2f} ({r['converged']}/{r['steps']})" if "rounds" in r else "–"
            ratio = " / ".join(f"{r[k] / ipopt[k]:.2f}x" for k in ("mean", "median", "p95")) if r is warm else "–"
            lines.append(f"| {r['agent']} | {r['solver']} | {r['calls']} | {r['mean']:.1f} | {r['median']:.1f} | "
                         f"{r['p95']:.1f} | {r['p99']:.1f} | {r['max']:.0f} | {r['failures']} of {r['solves']} "
                         f"({r['time_limits']} at the budget) | "
                         f"{ibr} | {ratio} |")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", default="blind,ibr", help=f"comma-separated, of {', '.join(AGENTS)}")
    parser.add_argument("--races", type=int, default=5, help="paper_mc starts (60 steps each)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first start")
    parser.add_argument("--collision", choices=COLLISION_MODELS, default="linearized",
                        help="the GNE agent's collision rows")
    parser.add_argument("--time-budget", type=float, default=math.inf,
                        help="the baselines' per-step budget in seconds (default: none)")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = parser.parse_args(argv)
    kinds = [k.strip() for k in args.agents.split(",") if k.strip()]
    unknown = sorted(set(kinds) - set(AGENTS))
    if unknown or not kinds:
        parser.error(f"--agents: unknown {unknown}; choose from {', '.join(AGENTS)}")
    if args.races < 1:
        parser.error("--races must be at least 1")
    if args.json is not None:
        try:
            check_output_file(args.json, "--json")
        except ValueError as exc:
            parser.error(str(exc))
    if not args.time_budget > 0:
        parser.error("--time-budget must be > 0 seconds")
    rows = [run(kind, warm, args.races, args.seed, args.collision, args.time_budget)
            for kind in kinds for warm in (True, False)]
    print(table(rows))
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
