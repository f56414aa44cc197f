"""Would a paired baseline reduce the variance of AlphaSelect's returns? Measured on an evaluation.

``gne-race evaluate`` races every case under every fixed alpha from the same start against the
same opponent. From its ``results.json`` this prints, per fixed alpha, the variance of the
return that ``AlphaSelect`` would have paid for that race (``final gap - initial gap``, ``+1``
for a win and ``-1`` otherwise, ``- crash_penalty`` after a crash). It also prints the variance
of the return minus that of a reference alpha raced from the same start: the "advantage
against a reference alpha from the same start". Pairing pays only where the second variance is
the smaller one, i.e. where the two returns correlate by more than about one half. Also printed:
the returns' correlations, and the share of the variance that the start explains (one-way
analysis of variance over the fixed alphas, each alpha's mean removed).

    python -m train.return_variance docs/evaluate_adaptive_paper_mc_600/results.json --crash-penalty 2
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def race_return(race: dict, crash_penalty: float) -> float:
    """The return ``AlphaSelect`` pays for one race summary (its module docstring, "Reward")."""
    return race["final_gap"] - race["initial_gap"] + (1.0 if race["win"] else -1.0) - crash_penalty * race["crash"]


def returns(results: dict, crash_penalty: float) -> tuple[list[str], np.ndarray]:
    """The fixed-alpha strategies' names and their returns ``(races, strategies)``."""
    names = [f"alpha={a:g}" for a in results["config"]["alphas"]]
    return names, np.array([[race_return(r[n], crash_penalty) for n in names] for r in results["records"]])


def report(results: dict, crash_penalty: float, references: list[str]) -> str:
    names, R = returns(results, crash_penalty)
    for ref in references:
        if ref not in names:
            raise ValueError(f"reference {ref!r} is not a fixed alpha of this evaluation ({', '.join(names)})")
    lines = [f"{len(R)} races, crash penalty {crash_penalty:g}", "",
             "| strategy | return variance | " + " | ".join(f"minus {ref}: variance, correlation" for ref in references)
             + " |", "|---|---|" + "---|" * len(references)]
    for j, name in enumerate(names):
        cells = []
        for ref in references:
            k = names.index(ref)
            cells.append("–" if k == j else f"{np.var(R[:, j] - R[:, k]):.2f}, {np.corrcoef(R[:, j], R[:, k])[0, 1]:+.2f}")
        lines.append(f"| {name} | {np.var(R[:, j]):.2f} | " + " | ".join(cells) + " |")
    centred = R - R.mean(axis=0)
    lines += ["", f"share of the variance explained by the start: {centred.mean(axis=1).var() / centred.var():.2f}"]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path, help="an evaluation's results.json (gne-race evaluate)")
    parser.add_argument("--crash-penalty", type=float, default=10.0, help="AlphaSelect's crash penalty")
    parser.add_argument("--references", nargs="+", default=["alpha=1", "alpha=0.05"],
                        help="reference strategies of the paired baseline")
    args = parser.parse_args(argv)
    try:
        print(report(json.loads(args.results.read_text()), args.crash_penalty, args.references))
    except (OSError, ValueError, KeyError) as exc:
        print(f"return_variance: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
