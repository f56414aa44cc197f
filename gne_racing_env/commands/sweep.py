"""``gne-race sweep``: the paper's straight / curved-track examples over a log-spaced alpha grid."""
from __future__ import annotations

import argparse
from pathlib import Path

from ..study.sweep import alpha_grid, alpha_sweep, write_sweep
from . import Command
from .options import check_output_dir, positive_int


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--track", choices=("straight", "curve"), default="straight", help="track of the example")
    p.add_argument("--out", type=Path, required=True, help="output directory for the PNG figures and sweep.json")
    p.add_argument("--n-alpha", type=positive_int, default=33, help="number of log-spaced alpha values")
    p.add_argument("--alpha-min", type=float, default=1e-2, help="smallest alpha, < 1")
    p.add_argument("--alpha-max", type=float, default=1e2, help="largest alpha, > 1")


def _run(args: argparse.Namespace) -> int:
    alphas = alpha_grid(args.n_alpha, args.alpha_min, args.alpha_max)
    check_output_dir(args.out)
    result = alpha_sweep(args.track, alphas, progress=True)
    paths = write_sweep(result, args.out)
    print("| alpha of car_1 | status | certified | J car_0 | J car_1 |\n|---:|---|---|---:|---:|")
    for a, s, c in zip(result.alphas, result.solutions, result.certified):
        print(f"| {a:.4g} | {s.status} | {'yes' if c else 'no'} | {s.costs['car_0']:+.4f} | {s.costs['car_1']:+.4f} |")
    jumps = ", ".join(f"{result.alphas[k - 1]:.3g} -> {result.alphas[k]:.3g}" for k in result.jumps) or "none"
    print(f"\n{sum(s.converged for s in result.solutions)}/{len(result.alphas)} solved, "
          f"{sum(result.certified)} certified; solution jumps between alpha {jumps}")
    for path in paths:
        print(f"wrote {path}")
    return 0 if all(s.converged for s in result.solutions) else 1


COMMAND = Command("sweep", "solve the two-car racing game over car_1's alpha (its factor over car_0's), certify, plot",
                  _add_arguments, _run)
