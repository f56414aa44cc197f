"""A small pilot of the alpha response map on the ``corner`` start (not the map itself).

Ego (``car_0``) strategies: GNE-MPC with alpha in ``--alphas`` and :class:`agents.AdaptiveGNEAgent`;
opponents (``car_1``): GNE-MPC with alpha in ``--alphas`` and the opponent-blind MPC. Every cell
races the same ``--starts`` corner starts (``env.reset(seed=i, options={"scenario": "corner"})``,
equal top speeds 3 m/s), ``--steps`` steps of 0.1 s. Per cell: wins (the ego ahead at the end
without contact or leaving the track, as :func:`gne_racing_env.study.race.run_race`), contacts,
ego off-track, and the mean final gap (m). Prints a markdown table of ``wins / contacts``.

    python benchmarks/corner_map_pilot.py [--starts 12] [--steps 30] [--alphas 0.05,1,20] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np
from tqdm import tqdm

from agents import EGO, OPPONENT, AdaptiveGNEAgent, BlindMPCAgent, GNEMPCAgent, agent_game
from gne_racing_env import parallel_env
from gne_racing_env.study.race import run_race


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=12)
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--alphas", default="0.05,1,20")
    parser.add_argument("--json")
    args = parser.parse_args(argv)
    alphas = [float(a) for a in args.alphas.split(",")]

    env = parallel_env(track="L", n_cars=2, max_steps=args.steps)
    game = agent_game(env.track, 2, env.params)
    game.mcp.wait_compiled()
    starts = []
    for i in range(args.starts):
        env.reset(seed=i, options={"scenario": "corner"})
        starts.append(env.states)
    egos = {f"{a:g}": GNEMPCAgent(EGO, alpha=a, game=game) for a in alphas}
    egos["adaptive"] = AdaptiveGNEAgent(EGO, OPPONENT, game=game)
    opponents = {f"{a:g}": GNEMPCAgent(OPPONENT, alpha=a, game=game) for a in alphas}
    opponents["blind"] = BlindMPCAgent(OPPONENT, game=game)
    cells, started = {}, time.perf_counter()
    with tqdm(total=len(egos) * len(opponents) * len(starts), desc="races") as bar:
        for e, ego in egos.items():
            for o, opp in opponents.items():
                rows = []
                for x in starts:
                    r = run_race(env, {EGO: ego, OPPONENT: opp}, x, steps=args.steps)
                    rows.append((r.win, r.crash, r.offtrack, r.final_gap))
                    bar.update()
                w, c, off, gap = (np.array(v) for v in zip(*rows))
                cells[(e, o)] = {"wins": int(w.sum()), "contacts": int(c.sum()), "offtrack": int(off.sum()),
                                 "mean_gap": float(gap.mean())}
    print(f"\n{args.starts} corner starts, {args.steps * 0.1:g} s races, {time.perf_counter() - started:.0f} s wall; "
          "cells: ego wins / contacts (ego off track)\n")
    print("| ego alpha \\ opponent | " + " | ".join(opponents) + " |")
    print("|---|" + "---|" * len(opponents))
    for e in egos:
        print(f"| {e} | " + " | ".join(f"{cells[(e, o)]['wins']} / {cells[(e, o)]['contacts']} "
                                      f"({cells[(e, o)]['offtrack']})" for o in opponents) + " |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"starts": args.starts, "steps": args.steps,
                       "cells": [{"ego": e, "opponent": o, **v} for (e, o), v in cells.items()]}, f, indent=1)


if __name__ == "__main__":
    main()
