"""Closed-loop speed of the GNE-MPC agents: every ``agent.act`` call of real races, timed.

Races from seeded ``paper_mc`` starts (:func:`sample_paper_mc_cars`: two cars the paper's
start; for three and four cars each further car starts behind the previous one). Car ``i`` plays
GNE-MPC with ``alpha = 0.05`` for even ``i`` and the normalized ``alpha = 1`` for odd ``i``
(two cars: the Monte Carlo study's ego against its normalized opponent). Every agent's
``act`` is timed (wall ``time.perf_counter`` and CPU ``time.process_time``; CPU is the
steadier number on a shared machine). Figures per method: ``act`` after the first call of a
race (mean, median, p95, p99, max), the first call's median, the share of solve time in
calls over 10 ms, race steps per second (wall, env steps included), the fallback rate
(plans not solved), the time-limit count, the calls that took longer than the time budget,
and the agents' stage counts; ``--json`` also keeps the stages of the slowest calls. With
``--baseline`` the same races also run with ``--baseline-planner`` (default ``mcp``: the MCP
portfolio warm start, the agents' default) and ``--baseline-collision`` (default ``exact``),
and the table gets its ratios. ``--collision linearized`` races the game with linearized
collision rows (:class:`~gne_racing_env.racing.game.GameConfig`); a column is named
``planner/collision``.

    python benchmarks/closed_loop_bench.py [--cars 2] [--races 30] [--steps 60] [--seed 0]
        [--planner realtime] [--collision exact] [--baseline] [--json PATH]
"""
from __future__ import annotations

import argparse
import json
import time
from collections import Counter
from pathlib import Path

import numpy as np

from agents import GNEMPCAgent
from agents.base import closed_loop_config
from gne_racing_env.envs.racing_env import parallel_env
from gne_racing_env.racing.game import COLLISION_MODELS
from gne_racing_env.racing.scenarios import EXTRA_V_MAX, PAPER_MC_V_MAX, sample_paper_mc_cars
from gne_racing_env.racing.track import make_track

SLOWEST = 20  # calls after the first whose stages the JSON keeps, slowest first


def race(env, agents: dict, start: dict, steps: int) -> dict:
    """One race; per agent the wall and CPU seconds of every ``act`` call and the stages that call
    ran (``()`` when it planned nothing), and the race's wall time."""
    for agent in agents.values():
        agent.reset()
    env.reset(options={"initial_states": start})
    wall, cpu, stages = ({n: [] for n in agents} for _ in range(3))
    begin, taken = time.perf_counter(), 0
    while env.agents and taken < steps:
        states, actions = env.states, {}
        for name in env.agents:
            agent, planned = agents[name], agents[name].stats.solves
            w, c = time.perf_counter(), time.process_time()
            actions[name] = agent.act(states)
            wall[name].append(time.perf_counter() - w)
            cpu[name].append(time.process_time() - c)
            stages[name].append(agent.stats.stages[-1] if agent.stats.solves > planned else ())
        env.step(actions)
        taken += 1
    return {"wall": wall, "cpu": cpu, "stages": stages, "steps": taken, "seconds": time.perf_counter() - begin}


def call_record(wall: float, stages: tuple) -> dict:
    """One ``act`` call for the JSON: its wall ms and every stage it ran (method, status,
    iterations, ms)."""
    return {"ms": wall * 1e3, "stages": [[s.method, s.status, s.iterations, s.seconds * 1e3] for s in stages]}


def run(planner: str, n_cars: int, starts: list, steps: int, time_budget: float, collision: str = "exact") -> dict:
    """Race every start with agents of ``planner`` on the game with ``collision`` rows; the
    figures of one table column."""
    track = make_track("L")
    v_max = tuple(PAPER_MC_V_MAX) + (EXTRA_V_MAX,) * (n_cars - 2)
    env = parallel_env(track=track, n_cars=n_cars, v_max=v_max, max_steps=steps)
    first = GNEMPCAgent("car_0", track=track, n_cars=n_cars, vehicle_params=env.params, planner=planner,
                        time_limit=time_budget, config=closed_loop_config(collision))
    first.game.wait_compiled()
    agents = {f"car_{i}": first if i == 0 else
              GNEMPCAgent(f"car_{i}", alpha=1.0, game=first.game, planner=planner, time_limit=time_budget)
              for i in range(n_cars)}
    for i, agent in enumerate(agents.values()):
        agent.alpha = 0.05 if i % 2 == 0 else 1.0
    later, firsts, later_cpu, later_stages, steps_done, seconds = [], [], [], [], 0, 0.0
    for start in starts:
        r = race(env, agents, start, steps)
        for name in agents:
            if r["wall"][name]:
                firsts.append(r["wall"][name][0])
                later += r["wall"][name][1:]
                later_cpu += r["cpu"][name][1:]
                later_stages += r["stages"][name][1:]
        steps_done += r["steps"]
        seconds += r["seconds"]
    env.close()
    t, c = np.array(later) * 1e3, np.array(later_cpu) * 1e3
    solves = sum(a.stats.solves for a in agents.values())
    failures = sum(a.stats.failures for a in agents.values())
    stages = Counter(s.method for a in agents.values() for plan in a.stats.stages for s in plan)
    return {
        "planner": planner if collision == "exact" else f"{planner}/{collision}", "cars": n_cars, "races": len(starts), "calls": int(t.size),
        "mean_ms": float(t.mean()), "median_ms": float(np.median(t)), "p95_ms": float(np.percentile(t, 95)),
        "p99_ms": float(np.percentile(t, 99)), "max_ms": float(t.max()),
        "cpu_mean_ms": float(c.mean()), "cpu_p99_ms": float(np.percentile(c, 99)),
        "first_median_ms": float(np.median(firsts) * 1e3),
        "share_over_10ms": float(t[t > 10].sum() / t.sum()),
        "steps_per_s": steps_done / seconds, "solves": solves, "failures": failures,
        "fallback_rate": failures / max(solves, 1),
        "time_limits": sum(a.stats.time_limits for a in agents.values()),
        "over_budget": int(np.sum(t > time_budget * 1e3)),
        "stages": dict(stages),
        "slowest_calls": [call_record(later[i], later_stages[i]) for i in np.argsort(t)[::-1][:SLOWEST]],
    }


ROWS = [("act mean (ms)", "mean_ms", "{:.2f}"), ("act median (ms)", "median_ms", "{:.2f}"),
        ("act p95 (ms)", "p95_ms", "{:.1f}"), ("act p99 (ms)", "p99_ms", "{:.1f}"), ("act max (ms)", "max_ms", "{:.0f}"),
        ("act CPU mean (ms)", "cpu_mean_ms", "{:.2f}"), ("act CPU p99 (ms)", "cpu_p99_ms", "{:.1f}"),
        ("first call median (ms)", "first_median_ms", "{:.1f}"),
        ("share of time in calls > 10 ms", "share_over_10ms", "{:.1%}"),
        ("race steps per second", "steps_per_s", "{:.0f}"),
        ("fallback rate", "fallback_rate", "{:.2%}"), ("time-limit stops", "time_limits", "{:d}"),
        ("calls over the time budget", "over_budget", "{:d}")]


def table(results: list[dict]) -> str:
    """Markdown table: one column per method, ratio to the first method (the baseline) last."""
    head = "| figure | " + " | ".join(r["planner"] for r in results) + (" | ratio |" if len(results) > 1 else " |")
    lines = [head, "|---" * (len(results) + 1 + (len(results) > 1)) + "|"]
    for label, key, fmt in ROWS:
        cells = [fmt.format(r[key]) for r in results]
        ratio = ""
        if len(results) > 1 and isinstance(results[0][key], float) and results[0][key]:
            ratio = f" {results[-1][key] / results[0][key]:.2f} |"
        elif len(results) > 1:
            ratio = " |"
        lines.append(f"| {label} | " + " | ".join(cells) + " |" + ratio)
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cars", type=int, choices=(2, 3, 4), default=2)
    p.add_argument("--races", type=int, default=30)
    p.add_argument("--steps", type=int, default=60, help="steps of 0.1 s per race (default 60)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--planner", default="realtime", help="the agents' planner (default realtime)")
    p.add_argument("--baseline", action="store_true", help="also race --baseline-planner, as the ratio baseline")
    p.add_argument("--baseline-planner", default="mcp")
    p.add_argument("--collision", choices=COLLISION_MODELS, default="exact", help="the game's collision rows")
    p.add_argument("--baseline-collision", choices=COLLISION_MODELS, default="exact")
    p.add_argument("--time-budget", type=float, default=0.1, help="agents' per-step time budget (s)")
    p.add_argument("--json", type=Path, help="write the figures (and the slowest calls' stages) here")
    args = p.parse_args(argv)
    track = make_track("L")
    rng = np.random.default_rng(args.seed)
    starts = [sample_paper_mc_cars(track, rng, args.cars) for _ in range(args.races)]
    methods = ([(args.baseline_planner, args.baseline_collision)] if args.baseline else []) + [(args.planner, args.collision)]
    results = [run(planner, args.cars, starts, args.steps, args.time_budget, collision) for planner, collision in methods]
    print(f"{args.cars} cars, {args.races} races x {args.steps} steps, seed {args.seed}, L track, "
          f"time budget {args.time_budget:g} s\n")
    print(table(results))
    for r in results:
        print(f"stages run ({r['planner']}): {r['stages']}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
