"""AlphaSelect-v0/-v1: action map, observation builder, opponent population, the env's contract."""
import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import gne_racing_env  # noqa: F401  (registers AlphaSelect-v0 and -v1)
from agents.meta_alpha import (ALPHA_MAX, ALPHA_MIN, EMA_WEIGHT, LOG_ALPHA_SCALE, OBS_DIM, OBS_DIMS, AlphaObserver,
                               action_to_alpha, alpha_to_action, make_observer)
from agents.opponents import (ALPHA_RANGES, OPPONENT_TYPES, OpponentSpec, parse_population, sample_opponent,
                              switch_steps)
from gne_racing_env.racing.track import make_track
from gne_racing_env.study.alpha_select import (CRASH_PENALTY, CRASH_PENALTY_V1, WIN_REWARD, AlphaSelectEnv,
                                               crash_penalty_of)


@pytest.fixture(scope="module")
def env():
    e = gymnasium.make("AlphaSelect-v0", steps=20).unwrapped  # short races keep the suite fast
    yield e
    e.close()


@pytest.fixture(scope="module")
def env_v1():
    e = gymnasium.make("AlphaSelect-v1", steps=6).unwrapped
    yield e
    e.close()


# ---------------------------------------------------------------- action map
def test_action_map_closed_form_and_round_trip():
    assert action_to_alpha(-1.0) == pytest.approx(ALPHA_MIN)
    assert action_to_alpha(1.0) == pytest.approx(ALPHA_MAX)
    assert action_to_alpha(0.0) == pytest.approx(np.sqrt(ALPHA_MIN * ALPHA_MAX)) == pytest.approx(1.0)
    assert action_to_alpha(np.array([0.5], np.float32)) == pytest.approx(0.02 * 2500 ** 0.75, rel=1e-6)
    assert action_to_alpha(7.0) == pytest.approx(ALPHA_MAX)  # clipped
    for u in np.linspace(-1, 1, 9):
        assert alpha_to_action(action_to_alpha(u)) == pytest.approx(u, abs=1e-12)


@pytest.mark.parametrize("bad", [np.nan, np.inf, [0.1, 0.2], "x"])
def test_action_map_rejects_bad_input(bad):
    with pytest.raises(ValueError):
        action_to_alpha(bad)


# ---------------------------------------------------------------- observation builder
def _state(track, v, s, e_y):
    X, Y, _ = track.frenet_to_global(s, e_y)
    return np.array([v, 0.0, s, e_y, float(X), float(Y)])


def test_observer_layout_and_behaviour_estimates():
    track = make_track("L")
    H = track.half_width
    obs = AlphaObserver(track, dt=0.1)
    obs.reset({"car_0": _state(track, 2.0, 1.0, 0.0), "car_1": _state(track, 1.0, 2.5, 0.1)})
    first = obs.observation(alpha=1.0, time_left=1.0)
    assert first.shape == (OBS_DIM,) and first.dtype == np.float32
    np.testing.assert_allclose(first[:5], [-1.5, 0.0, 0.1 / H, 2.0, -1.0], rtol=1e-6)
    np.testing.assert_allclose(first[7:10], [track.kappa(1.0 + d) for d in (0.5, 1.0, 2.0)], rtol=1e-6)
    np.testing.assert_array_equal(first[10:14], 0.0)
    assert first[14] == 0.0 and first[15] == 1.0
    # opponent speeds up 1.0 -> 1.2 m/s and moves 2 cm further left (away from the ego) in 0.1 s
    obs.update({"car_0": _state(track, 2.0, 1.2, 0.0), "car_1": _state(track, 1.2, 2.61, 0.12)})
    o = obs.observation(alpha=ALPHA_MAX, time_left=0.5)
    np.testing.assert_allclose(o[10:14], [2.0, 0.2, EMA_WEIGHT * 2.0, EMA_WEIGHT * 0.2], rtol=1e-5)
    assert o[14] == pytest.approx(1.0) and o[15] == pytest.approx(0.5)
    # ... then brakes to 1.0 and moves back towards the ego: negative yield
    obs.update({"car_0": _state(track, 2.0, 1.4, 0.0), "car_1": _state(track, 1.0, 2.72, 0.1)})
    o = obs.observation(alpha=1.0, time_left=0.0)
    np.testing.assert_allclose(o[10:14], [-2.0, -0.2, EMA_WEIGHT * -2.0 + (1 - EMA_WEIGHT) * EMA_WEIGHT * 2.0,
                                          EMA_WEIGHT * -0.2 + (1 - EMA_WEIGHT) * EMA_WEIGHT * 0.2], rtol=1e-5)


def test_observer_bad_input():
    track = make_track("L")
    obs = AlphaObserver(track)
    with pytest.raises(ValueError):
        obs.observation(1.0, 1.0)
    with pytest.raises(KeyError):
        obs.reset({"car_0": _state(track, 1, 0, 0)})
    with pytest.raises(ValueError):
        obs.reset({"car_0": _state(track, 1, 0, 0), "car_1": [np.nan] * 6})


def test_make_observer_versions():
    from agents import GNEMPCAgent

    game = GNEMPCAgent("car_0").game
    v0, v1 = make_observer("v0", game), make_observer("v1", game, time_limit=3.0)
    assert (v0.version, v0.dim, v0.estimator) == ("v0", OBS_DIM, None)
    assert (v1.version, v1.dim) == ("v1", OBS_DIMS["v1"]) == ("v1", OBS_DIM + 4)
    assert v1.estimator.game is game and v1.estimator.replicas[0].time_limit == 3.0
    with pytest.raises(ValueError, match="unknown observation version"):
        make_observer("v2", game)
    assert make_observer("v1", game, continuation=True).estimator.continuation
    with pytest.raises(ValueError, match="continuation is an option of the v1"):
        make_observer("v0", game, continuation=True)


def test_collision_and_continuation_options():
    e = AlphaSelectEnv(steps=3, version="v1", collision="linearized", continuation=True)
    assert e.ego.game.config.collision == "linearized" and e.opponent.gne.game is e.ego.game
    assert e.observer.estimator.continuation and e.observer.estimator.game is e.ego.game
    e.reset(seed=2)
    done = False
    while not done:
        obs, _, done, _, _ = e.step(np.zeros(1, np.float32))
    assert np.all(np.isfinite(obs)) and e.ego.stats.solves == 3
    with pytest.raises(ValueError, match="collision"):
        AlphaSelectEnv(collision="soft")
    with pytest.raises(ValueError, match="continuation is an option of the v1"):
        AlphaSelectEnv(continuation=True)


# ---------------------------------------------------------------- opponent population
def test_population_names_and_errors():
    assert parse_population("mixed") == OPPONENT_TYPES
    assert parse_population("blind, yielding") == ("blind", "yielding")
    for bad in ("nope", "", "blind,robot"):
        with pytest.raises(ValueError):
            parse_population(bad)


@pytest.mark.parametrize("race_steps", [20, 60])
def test_sampled_opponents_stay_in_their_ranges(race_steps):
    rng = np.random.default_rng(0)
    seen, switches = set(), set()
    for _ in range(300):
        spec = sample_opponent(rng, race_steps=race_steps)
        seen.add(spec.kind)
        if spec.kind in ALPHA_RANGES:
            lo, hi = ALPHA_RANGES[spec.kind]
            assert lo <= spec.alpha <= hi and spec.alpha_after == spec.alpha and spec.switch_step is None
        elif spec.kind == "switching":
            switches.add(spec.switch_step)
            assert (spec.alpha < 1) != (spec.alpha_after < 1)  # aggressive <-> yielding
            assert spec.alpha_at(spec.switch_step - 1) == spec.alpha
            assert spec.alpha_at(spec.switch_step) == spec.alpha_after
        else:
            assert np.isnan(spec.alpha)
    assert seen == set(OPPONENT_TYPES)
    first, last = switch_steps(race_steps)
    assert (first, last) == {20: (6, 14), 60: (18, 42)}[race_steps]
    assert min(switches) >= first and max(switches) <= last and len(switches) > (last - first) // 2
    a = [sample_opponent(np.random.default_rng(5)) for _ in range(3)]
    assert a[0] == a[1] == a[2]


# ---------------------------------------------------------------- the env
def test_registered_and_check_env(env):
    assert "AlphaSelect-v0" in gymnasium.registry
    check_env(env, skip_render_check=True)
    assert env.action_space.shape == (1,) and env.observation_space.shape == (OBS_DIM,)
    assert env.crash_penalty == CRASH_PENALTY and env.observer.estimator is None


def test_v1_registered_and_check_env(env_v1):
    assert "AlphaSelect-v1" in gymnasium.registry
    check_env(env_v1, skip_render_check=True)
    assert env_v1.observation_space.shape == (OBS_DIM + 4,) and env_v1.crash_penalty == CRASH_PENALTY_V1
    assert env_v1.observer.estimator.game is env_v1.ego.game  # the estimator shares the ego's game


def test_v1_extends_v0_with_the_estimate(env_v1):
    v0 = AlphaSelectEnv(steps=6)
    obs0, info0 = v0.reset(seed=7)
    obs1, info1 = env_v1.reset(seed=7)
    assert info0 == info1  # the same opponent and start
    np.testing.assert_array_equal(obs1[:OBS_DIM], obs0)
    est = env_v1.observer.estimator
    low, high = est.interval(0.9)
    assert obs1[16] == pytest.approx(0.0, abs=1e-6)  # the prior: alpha_hat = 1
    assert obs1[17] == pytest.approx(np.log(high / low) / LOG_ALPHA_SCALE) == pytest.approx(1.80, abs=0.01)
    assert obs1[18] == 0.0 and obs1[19] == pytest.approx(est.p_other_prior)
    done, steps = False, 0
    while not done:
        action = np.array([0.5 - steps], np.float32)
        (obs0, r0, done, _, info0), (obs1, r1, done1, _, info1) = v0.step(action), env_v1.step(action)
        steps += 1
        np.testing.assert_allclose(obs1[:OBS_DIM], obs0, atol=1e-6)  # reading the opponent changes no race
        assert done1 == done and info0 == info1
        assert r0 - r1 == pytest.approx((CRASH_PENALTY_V1 - CRASH_PENALTY) if info0["crash"] or info0["offtrack"] else 0.0)
        np.testing.assert_allclose(obs1[16:], [np.log(est.alpha) / LOG_ALPHA_SCALE,
                                               np.log(np.divide(*est.interval(0.9)[::-1])) / LOG_ALPHA_SCALE,
                                               float(est.informative), est.p_other], rtol=1e-5)
    assert len(est.information) == env_v1.race.steps  # updated after reset and after every race step
    v0.close()


def test_reset_is_seeded(env):
    o1, i1 = env.reset(seed=3)
    o2, i2 = env.reset(seed=3)
    np.testing.assert_array_equal(o1, o2)
    assert i1["opponent"] == i2["opponent"]
    states = env.race.states
    assert o1[0] == pytest.approx(env.track.signed_gap(states["car_0"][2], states["car_1"][2]), abs=1e-6)
    assert o1[15] == 1.0 and o1[14] == 0.0


def test_rewards_telescope_to_the_gap_plus_terminal_terms(env):
    obs, info = env.reset(seed=11, options={"opponent": OpponentSpec("yielding", 10.0, 10.0)})
    gap0, total, t, done = info["gap"], 0.0, 0, False
    while not done:
        obs, r, done, truncated, info = env.step(np.array([-0.5 if t % 2 else 0.3], np.float32))
        assert not truncated and info["opponent"] == "yielding"
        total, t = total + r, t + 1
        assert obs[15] == pytest.approx(1 - t / 20) or info["crash"] or info["offtrack"]
    terminal = (WIN_REWARD if info["win"] else -WIN_REWARD) - (CRASH_PENALTY if info["crash"] or info["offtrack"]
                                                               else 0.0)
    assert total == pytest.approx(info["gap"] - gap0 + terminal, abs=1e-9)
    assert info["win"] == (info["gap"] > 0 and not info["crash"] and not info["offtrack"])
    assert info["alpha"] == pytest.approx(action_to_alpha(-0.5 if (t - 1) % 2 else 0.3), rel=1e-6)
    with pytest.raises(ValueError):
        env.step(np.zeros(1, np.float32))  # the episode is over


def test_bad_action_and_bad_arguments(env):
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step(np.array([np.nan], np.float32))
    with pytest.raises(ValueError):
        env.reset(options={"opponent": "blind"})
    for kwargs in ({"k": 0}, {"steps": 2.5}, {"population": "robots"}, {"render_mode": "human"},
                   {"crash_penalty": -1.0}, {"crash_penalty": float("nan")}, {"version": "v2"}):
        with pytest.raises(ValueError):
            AlphaSelectEnv(**kwargs)
    assert crash_penalty_of("v1") == CRASH_PENALTY_V1 and crash_penalty_of("v1", 2) == 2.0


def test_k_steps_per_decision():
    e = AlphaSelectEnv(k=3, steps=7, population="blind")
    e.reset(seed=2)
    left = []
    done = False
    while not done:
        obs, _, done, _, info = e.step(np.zeros(1, np.float32))
        left.append(float(obs[15]))
    if not (info["crash"] or info["offtrack"]):
        np.testing.assert_allclose(left, [4 / 7, 1 / 7, 0.0], rtol=1e-6)  # decisions cover 3, 3, 1 steps
        assert e.race.steps == 7
