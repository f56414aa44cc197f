"""``gne-race evaluate``: the alpha meta-policy vs fixed alphas (see :mod:`gne_racing_env.study.evaluate`)."""
from __future__ import annotations

import argparse
import os
from pathlib import Path

from agents.meta_alpha import DEFAULT_MODEL, RACE_STEPS

from ..study.evaluate import FIXED_ALPHAS, EvalConfig, markdown_table, run_evaluation
from ..study.runner import BACKENDS
from . import Command
from .options import check_output_dir, nonnegative_int, positive_int


def _add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL, help="trained policy .zip (the shipped one)")
    parser.add_argument("--episodes", type=int, default=100, help="held-out races")
    parser.add_argument("--seed", type=nonnegative_int, default=1000, help="seed of the held-out races")
    parser.add_argument("--population", default="mixed", help="opponent types: mixed, gne, fixed or a list")
    parser.add_argument("--alphas", type=float, nargs="+", default=list(FIXED_ALPHAS), help="fixed alphas to race")
    parser.add_argument("--steps", type=int, default=RACE_STEPS, help="race steps of 0.1 s")
    parser.add_argument("--k", type=int, default=None,
                        help="race steps per policy decision (None: as the policy was trained)")
    parser.add_argument("--workers", type=positive_int, default=os.cpu_count() or 1, help="parallel workers")
    parser.add_argument("--backend", choices=BACKENDS, default="local", help="local processes or Ray")
    parser.add_argument("--out", type=Path, default=Path("out/evaluate"), help="output directory")


def _run(args: argparse.Namespace) -> int:
    config = EvalConfig(model=str(args.model), episodes=args.episodes, seed=args.seed, population=args.population,
                        alphas=tuple(args.alphas), steps=args.steps, k=args.k)
    check_output_dir(args.out)
    results = run_evaluation(config, args.out, workers=args.workers, backend=args.backend)
    print(markdown_table(results))
    print(f"wrote {args.out / 'results.json'}, {args.out / 'table.md'}, {args.out / 'win_rate_by_opponent.png'} "
          f"and {args.out / 'meta_alpha_over_time.png'}")
    return 0


COMMAND = Command("evaluate", "the RL alpha meta-policy vs fixed alphas on the opponent population", _add_arguments, _run)
