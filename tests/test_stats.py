import math

import pytest

from gne_racing_env.study.stats import mcnemar_exact, wilson_interval


def test_wilson_matches_closed_form():
    k, n, z = 43, 100, 1.959963984540054
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx(centre - half, abs=1e-9)
    assert hi == pytest.approx(centre + half, abs=1e-9)


def test_wilson_edges_and_bad_input():
    assert wilson_interval(0, 0) == (0.0, 1.0)
    lo, hi = wilson_interval(0, 10)
    assert lo == pytest.approx(0.0, abs=1e-12) and 0 < hi < 0.35
    with pytest.raises(ValueError):
        wilson_interval(5, 3)


def test_mcnemar_exact_counts_and_p_value():
    # 10 discordant pairs, all in favour of B: p = 2 * 0.5**10
    a = [True] * 5 + [False] * 10 + [False] * 3
    b = [True] * 5 + [True] * 10 + [False] * 3
    cmp = mcnemar_exact(a, b)
    assert (cmp.both_win, cmp.only_a, cmp.only_b, cmp.neither) == (5, 0, 10, 3)
    assert cmp.p_value == pytest.approx(2 * 0.5**10, rel=1e-12)
    assert mcnemar_exact([True, False], [True, False]).p_value == 1.0
    with pytest.raises(ValueError):
        mcnemar_exact([True], [True, False])


def test_wilson_interval_honours_the_confidence_closed_form():
    z, k, n = 2.5758, 7, 40  # z of a two-sided 99% interval
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    low, high = wilson_interval(k, n, confidence=0.99)
    assert low == pytest.approx(centre - half, abs=2e-5) and high == pytest.approx(centre + half, abs=2e-5)
    low95, high95 = wilson_interval(k, n)
    assert low < low95 and high > high95
