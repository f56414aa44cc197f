"""``gne-race respond``: the alpha response map (see :mod:`gne_racing_env.study.respond`)."""
from __future__ import annotations

import argparse
import os
from pathlib import Path

from ..study.respond import DEFAULT_ALPHAS, SCENARIOS, RespondConfig, markdown_table, run_respond
from ..study.runner import BACKENDS
from . import Command
from .options import add_collision_argument, check_output_dir, nonnegative_int, positive_float, positive_int


def _add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", choices=tuple(SCENARIOS), default="corner", help="start scenario")
    parser.add_argument("--starts", type=positive_int, default=200, help="starts, each raced in every cell")
    parser.add_argument("--seed", type=nonnegative_int, default=0, help="seed of the starts")
    parser.add_argument("--steps", type=positive_int, default=60, help="closed-loop steps of 0.1 s")
    parser.add_argument("--alphas", type=positive_float, nargs="+", default=list(DEFAULT_ALPHAS),
                        help="the grid of ego and opponent alphas (must contain 1)")
    parser.add_argument("--workers", type=positive_int, default=os.cpu_count() or 1, help="parallel workers")
    parser.add_argument("--backend", choices=BACKENDS, default="local", help="local processes or Ray")
    parser.add_argument("--out", type=Path, default=Path("out/respond"), help="output directory")
    add_collision_argument(parser)
    parser.add_argument("--resume", action="store_true",
                        help="keep the finished starts of the map in --out (same scenario, seed, steps and alphas; "
                             "--starts may be more) and race the rest")


def _run(args: argparse.Namespace) -> int:
    alphas = tuple(args.alphas)
    config = RespondConfig(scenario=args.scenario, starts=args.starts, seed=args.seed, steps=args.steps,
                           ego_alphas=alphas, opponent_alphas=alphas, collision=args.collision)
    check_output_dir(args.out)
    results = run_respond(config, args.out, workers=args.workers, backend=args.backend, resume=args.resume)
    print(markdown_table(results))
    print(f"wrote {args.out / 'results.json'}, {args.out / 'table.md'} and {args.out / 'response_map.png'}")
    return 0


COMMAND = Command("respond", "the alpha response map: ego alpha x opponent alpha from the same starts",
                  _add_arguments, _run)
