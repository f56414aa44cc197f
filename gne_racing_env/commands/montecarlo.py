"""``gne-race montecarlo``: the paper's paired Monte Carlo study (see :mod:`gne_racing_env.study.montecarlo`)."""
from __future__ import annotations

import argparse
import os
from pathlib import Path

from ..study.montecarlo import STRATEGIES, StudyConfig, run_study
from ..study.runner import BACKENDS
from . import Command
from .options import add_collision_argument, check_output_dir, nonnegative_int, positive_int


def _add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", type=int, default=100, help="number of starts")
    parser.add_argument("--seed", type=nonnegative_int, default=0, help="seed of the starts")
    parser.add_argument("--ego-alpha", type=float, default=0.05, help="ego alpha of the non-normalized strategy")
    parser.add_argument("--opponent-alpha", type=float, default=1.0, help="opponent alpha")
    parser.add_argument("--track", default="L", help="track name")
    parser.add_argument("--steps", type=int, default=20, help="closed-loop steps of 0.1 s")
    parser.add_argument("--workers", type=positive_int, default=os.cpu_count() or 1, help="parallel workers")
    parser.add_argument("--backend", choices=BACKENDS, default="local", help="local processes or Ray")
    parser.add_argument("--out", type=Path, default=Path("out/montecarlo"), help="output directory")
    add_collision_argument(parser)


def _run(args: argparse.Namespace) -> int:
    config = StudyConfig(runs=args.runs, seed=args.seed, ego_alpha=args.ego_alpha,
                         opponent_alpha=args.opponent_alpha, track=args.track, steps=args.steps,
                         collision=args.collision)
    check_output_dir(args.out)
    results = run_study(config, args.out, workers=args.workers, backend=args.backend)
    print(f"{results['runs']} paired races on {config.track}, seed {config.seed}, opponent alpha "
          f"{config.opponent_alpha:g}")
    print("| ego strategy | alpha | win rate | 95% CI | crash | off-track | mean final gap (m) | solver failures |")
    print("|---|---|---|---|---|---|---|---|")
    for strategy in STRATEGIES:
        r = results["strategies"][strategy]
        lo, hi = r["win_ci95"]
        print(f"| {strategy} | {r['alpha']:g} | {r['win_rate']:.1%} | [{lo:.1%}, {hi:.1%}] | {r['crash_rate']:.1%} | "
              f"{r['offtrack_rate']:.1%} | {r['mean_final_gap']:+.3f} | {r['solver_failure_rate']:.2%} |")
    p = results["paired"]
    print(f"paired: both win {p['both_win']}, only non-normalized {p['only_non_normalized']}, only normalized "
          f"{p['only_normalized']}; exact McNemar p = {p['p_value']:.3g}")
    print(f"wrote {args.out / 'results.json'} and {args.out / 'starts.png'}")
    return 0


COMMAND = Command("montecarlo", "the paper's paired Monte Carlo study: normalized vs non-normalized ego",
                  _add_arguments, _run)
