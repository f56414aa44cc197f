"""Factor specifications: validation, the two normalization rules, the alpha convention."""
import numpy as np
import pytest

from gne_racing_env.games import alpha_factors, factor_matrix, normalize_first, normalize_sum

PLAYERS = ["P1", "P2", "P3"]


def test_default_is_all_ones_and_missing_players_default_to_one():
    np.testing.assert_array_equal(factor_matrix(None, PLAYERS, 2), np.ones((3, 2)))
    a = factor_matrix({"P2": 3.0, "P3": [0.5, 2.0]}, PLAYERS, 2)
    np.testing.assert_array_equal(a, [[1, 1], [3, 3], [0.5, 2.0]])


@pytest.mark.parametrize("bad", [0.0, -1.0, np.nan, np.inf, [1.0, 0.0], [1.0, -2.0]])
def test_non_positive_or_non_finite_factor_is_value_error(bad):
    with pytest.raises(ValueError, match="strictly positive"):
        factor_matrix({"P2": bad}, PLAYERS, 2)


def test_wrong_length_unknown_player_and_non_mapping():
    with pytest.raises(ValueError, match="3 entries"):
        factor_matrix({"P1": [1.0, 2.0, 3.0]}, PLAYERS, 2)
    with pytest.raises(KeyError, match="P9"):
        factor_matrix({"P9": 1.0}, PLAYERS, 2)
    with pytest.raises(ValueError, match="dict"):
        factor_matrix(2.0, PLAYERS, 2)
    with pytest.raises(ValueError, match="numeric"):
        factor_matrix({"P1": "big"}, PLAYERS, 2)


def test_normalization_rules_keep_ratios():
    spec = {"P1": [2.0, 4.0], "P2": [1.0, 4.0], "P3": [1.0, 8.0]}
    first = normalize_first(spec, PLAYERS, 2)
    np.testing.assert_allclose(first["P1"], [1, 1])
    np.testing.assert_allclose(first["P2"], [0.5, 1.0])
    np.testing.assert_allclose(first["P3"], [0.5, 2.0])
    total = normalize_sum(spec, PLAYERS, 2)
    np.testing.assert_allclose(sum(total.values()), [1, 1])
    np.testing.assert_allclose(total["P1"], [0.5, 0.25])
    # the paper's Example 1 variable a = alpha_1/(alpha_1+alpha_2) is player 1's sum-normalized entry
    assert normalize_sum({"P1": 1.0, "P2": 3.0}, ["P1", "P2"], 1)["P1"][0] == pytest.approx(0.25)


def test_alpha_factors_is_second_over_first():
    assert alpha_factors(0.05, ["opponent", "ego"]) == {"opponent": 1.0, "ego": 0.05}
    with pytest.raises(ValueError):
        alpha_factors(0.0, ["a", "b"])
    with pytest.raises(ValueError):
        alpha_factors(np.nan, ["a", "b"])
    with pytest.raises(ValueError, match="two players"):
        alpha_factors(1.0, PLAYERS)
