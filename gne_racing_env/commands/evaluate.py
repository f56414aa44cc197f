"""``gne-race evaluate``: ego alpha strategies vs fixed alphas (see :mod:`gne_racing_env.study.evaluate`)."""
from __future__ import annotations

import argparse
import os
from pathlib import Path

from agents.meta_alpha import DEFAULT_MODEL, RACE_STEPS

from ..study.evaluate import FIXED_ALPHAS, STRATEGIES, EvalConfig, markdown_table, run_evaluation
from ..study.race import SCENARIOS
from ..study.runner import BACKENDS
from . import Command
from .options import add_collision_argument, check_output_dir, nonnegative_int, positive_float, positive_int


def _add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--strategies", default=",".join(STRATEGIES),
                        help=f"comma-separated ego strategies raced besides the fixed alphas, of "
                             f"{', '.join(STRATEGIES)} ('' for the fixed alphas only)")
    parser.add_argument("--alphas", type=positive_float, nargs="+", default=list(FIXED_ALPHAS),
                        help="fixed ego alphas to race (the ego's factor over the opponent's)")
    parser.add_argument("--scenario", choices=tuple(SCENARIOS), default="paper_mc", help="start scenario")
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL, help="the meta strategy's trained policy .zip")
    parser.add_argument("--episodes", type=positive_int, default=100,
                        help="held-out cases, each raced by every strategy")
    parser.add_argument("--seed", type=nonnegative_int, default=1000, help="seed of the held-out cases")
    parser.add_argument("--population", default="mixed", help="opponent types: mixed, gne, fixed or a list")
    parser.add_argument("--steps", type=positive_int, default=RACE_STEPS, help="race steps of 0.1 s")
    parser.add_argument("--k", type=positive_int, default=None,
                        help="race steps per meta policy decision (None: as the policy was trained)")
    parser.add_argument("--best-response", type=Path, default=None,
                        help="a response map's results.json (gne-race respond): the adaptive ego answers with "
                             "its best response (at --price when given) instead of its default rule")
    parser.add_argument("--price", type=float, default=None,
                        help="wins a contact costs: also score every race win - price * contact, and pick "
                             "--best-response's answers at this price")
    parser.add_argument("--bayes", action="store_true",
                        help="with --best-response: the adaptive ego plays the map's ego alpha with the best "
                             "score (win - price * contact) expected under its whole estimate of the opponent")
    parser.add_argument("--workers", type=positive_int, default=os.cpu_count() or 1, help="parallel workers")
    parser.add_argument("--backend", choices=BACKENDS, default="local", help="local processes or Ray")
    parser.add_argument("--out", type=Path, default=Path("out/evaluate"), help="output directory")
    add_collision_argument(parser)
    parser.add_argument("--reuse", type=Path, default=None,
                        help="a previous evaluation's results.json of the same cases: copy its races of the fixed "
                             "alphas (and of adaptive, if raced with the same options) instead of racing them again; "
                             "the copied races are those of the code that made them (no check)")


def _run(args: argparse.Namespace) -> int:
    strategies = tuple(name.strip() for name in args.strategies.split(",") if name.strip())
    config = EvalConfig(model=str(args.model), episodes=args.episodes, seed=args.seed, population=args.population,
                        strategies=strategies, alphas=tuple(args.alphas), scenario=args.scenario, steps=args.steps,
                        k=args.k, best_response=args.best_response, price=args.price, bayes=args.bayes,
                        collision=args.collision, reuse=args.reuse)
    check_output_dir(args.out)
    results = run_evaluation(config, args.out, workers=args.workers, backend=args.backend)
    print(markdown_table(results))
    print(f"wrote results.json, table.md and the figures (.png) to {args.out}")
    return 0


COMMAND = Command("evaluate", "ego alpha strategies (RL meta-policy, adaptive) vs fixed alphas on the opponent "
                  "population", _add_arguments, _run)
