"""The ``corner`` reset scenario: two cars nearly side by side, equal speeds, 1-2 m before a turn."""
import numpy as np
import pytest

from gne_racing_env import parallel_env
from gne_racing_env.racing import corner_turns, make_track, sample_corner, start_is_clear
from gne_racing_env.racing.scenarios import CORNER_MIN_DISTANCE


def test_corner_turns_are_the_turns_after_a_long_straight():
    L = make_track("L")
    np.testing.assert_allclose(corner_turns(L), [2.251, 2.251 + 3.6207 + 0.901 + 1.6025 + 0.15 + 3.8584 + 2.2545])
    assert corner_turns(make_track("curve")) == [3.0]
    assert corner_turns(make_track("straight")) == []
    with pytest.raises(ValueError, match="no turn"):
        sample_corner(make_track("straight"), np.random.default_rng(0))


@pytest.mark.parametrize("track", ["L", "curve"])
def test_corner_starts_have_the_specified_geometry_and_are_clear(track):
    env = parallel_env(track=track, n_cars=2)
    turns = np.array(corner_turns(env.track))
    sides = set()
    for seed in range(40):
        env.reset(seed=seed, options={"scenario": "corner"})
        x = env.states
        a, b = x["car_0"], x["car_1"]
        assert start_is_clear(env.track, x)
        assert a[0] == b[0] and 1.5 <= a[0] <= 2.0                     # equal speeds
        assert abs(env.track.signed_gap(a[2], b[2])) <= 0.37 / 2       # within half a car length
        mid = env.track.wrap(b[2] + env.track.signed_gap(a[2], b[2]) / 2)
        ahead = np.min(np.mod(turns - mid, env.track.length))              # distance to the next turn
        assert 1.0 <= ahead <= 2.0                                     # 1-2 m before a turn
        assert a[3] * b[3] < 0 and 0.15 <= min(abs(a[3]), abs(b[3])) and max(abs(a[3]), abs(b[3])) <= 0.40
        assert np.hypot(*(a[4:6] - b[4:6])) >= CORNER_MIN_DISTANCE   # the agents' games are feasible
        assert a[1] == b[1] == 0.0
        sides.add(bool(a[3] > 0))
    assert sides == {True, False}                                      # either car may take the inside


def test_corner_starts_are_seeded():
    env = parallel_env(track="L", n_cars=2)
    draws = []
    for seed in (3, 3, 4):
        env.reset(seed=seed, options={"scenario": "corner"})
        draws.append(np.array([env.states[c] for c in ("car_0", "car_1")]))
    np.testing.assert_array_equal(draws[0], draws[1])
    assert not np.allclose(draws[0], draws[2])
    with pytest.raises(ValueError, match="2 cars"):
        parallel_env(track="L", n_cars=3).reset(seed=0, options={"scenario": "corner"})
