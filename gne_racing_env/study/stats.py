"""Statistics for head-to-head racing studies.

Win rates get Wilson score intervals; a paired comparison of two strategies raced from the
same starts gets the exact McNemar test (a two-sided binomial test on the discordant pairs).
Both come from ``scipy.stats`` rather than hand-written formulas.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.stats import binomtest


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion; ``(0, 1)`` when there are no trials."""
    if successes < 0 or trials < 0 or successes > trials:
        raise ValueError(f"need 0 <= successes <= trials, got {successes} of {trials}")
    if trials == 0:
        return (0.0, 1.0)
    ci = binomtest(successes, trials).proportion_ci(confidence_level=confidence, method="wilson")
    return (float(ci.low), float(ci.high))


@dataclass(frozen=True)
class PairedComparison:
    """Outcome counts of two strategies on the same starts, and the exact McNemar p-value.

    ``only_b`` counts starts that strategy B won and A lost; ``p_value`` tests the null
    hypothesis that A and B win equally often (two-sided).
    """

    both_win: int
    only_a: int
    only_b: int
    neither: int
    p_value: float


def mcnemar_exact(wins_a, wins_b) -> PairedComparison:
    """Exact McNemar test for paired binary outcomes ``wins_a[k]``, ``wins_b[k]`` of start ``k``."""
    a = np.asarray(wins_a, dtype=bool)
    b = np.asarray(wins_b, dtype=bool)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"paired outcomes need equal 1-D shapes, got {a.shape} and {b.shape}")
    only_a = int(np.sum(a & ~b))
    only_b = int(np.sum(~a & b))
    discordant = only_a + only_b
    p = 1.0 if discordant == 0 else float(binomtest(only_b, discordant, 0.5).pvalue)
    return PairedComparison(
        both_win=int(np.sum(a & b)), only_a=only_a, only_b=only_b, neither=int(np.sum(~a & ~b)), p_value=p
    )


def outcome_rates(rows: list[dict]) -> dict:
    """Rates of race outcomes (records with ``win``, ``crash``, ``offtrack``, ``final_gap``):
    ``races``, ``wins``, ``win_rate`` with its 95% Wilson interval ``win_ci95``, ``crashes``,
    ``crash_rate`` with ``crash_ci95``, ``offtrack_rate`` and ``mean_final_gap`` (m); rates are
    NaN when there are no rows."""
    n = len(rows)
    wins = sum(bool(r["win"]) for r in rows)
    crashes = sum(bool(r["crash"]) for r in rows)
    nan = float("nan")
    return {"races": n, "wins": wins, "win_rate": wins / n if n else nan,
            "win_ci95": list(wilson_interval(wins, n)), "crashes": crashes,
            "crash_rate": crashes / n if n else nan, "crash_ci95": list(wilson_interval(crashes, n)),
            "offtrack_rate": float(np.mean([r["offtrack"] for r in rows])) if n else nan,
            "mean_final_gap": float(np.mean([r["final_gap"] for r in rows])) if n else nan}


def mean_ci95(values) -> list[float]:
    """95% interval of the mean of ``values`` (e.g. per-start paired differences; normal
    approximation); NaN bounds for fewer than two values."""
    values = np.asarray(values, dtype=float)
    half = 1.96 * values.std(ddof=1) / math.sqrt(values.size) if values.size > 1 else float("nan")
    return [float(values.mean() - half), float(values.mean() + half)]
