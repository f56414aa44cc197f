"""MetaAlphaAgent: sees what AlphaSelect-v0/-v1 show the policy; PPO trains, saves, reloads, replays."""
import math

import gymnasium
import numpy as np
import pytest

from agents import EGO, OPPONENT, Opponent, OpponentSpec
from agents.meta_alpha import OBS_DIM, OBS_DIMS, MetaAlphaAgent, action_to_alpha
from gne_racing_env.study.alpha_select import CRASH_PENALTY_V1, AlphaSelectEnv
from gne_racing_env.study.race import run_race


class RecordingPolicy:
    """A deterministic stand-in for an SB3 model of the ``version`` observation: action =
    tanh(gap + lateral speed + 0.3 dv + half the estimator's entries), observations kept."""

    def __init__(self, version="v0"):
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (OBS_DIMS[version],), np.float32)
        self.seen = []

    def predict(self, obs, deterministic=True):
        self.seen.append(np.array(obs, copy=True))
        return np.array([np.tanh(obs[0] + obs[11] + 0.3 * obs[4] + 0.5 * np.sum(obs[OBS_DIM:]))], np.float32), None


@pytest.fixture(scope="module")
def envs():
    made = {version: AlphaSelectEnv(steps=8, version=version) for version in OBS_DIMS}
    yield made
    for e in made.values():
        e.close()


@pytest.mark.parametrize("version, k", [("v0", 1), ("v0", 3), ("v1", 3)])
def test_agent_builds_the_env_observation(envs, version, k):
    env = envs[version]
    env.k = k
    spec = OpponentSpec("switching", 0.1, 8.0, 3)
    policy = RecordingPolicy(version)
    obs, _ = env.reset(seed=4, options={"opponent": spec})
    start = env.race.states
    env_obs, env_alphas, done = [obs], [], False
    while not done:
        obs, _, done, _, info = env.step(policy.predict(obs)[0])
        env_alphas.append(info["alpha"])
        env_obs.append(obs)
    agent_policy = RecordingPolicy(version)
    # no wall-clock budget, as in the env: the estimator's replicas then solve the same way
    agent = MetaAlphaAgent(model=agent_policy, track=env.track, k=k, steps=8, vehicle_params=env.race.params,
                           time_limit=math.inf)
    assert agent.observer.version == version and (agent.observer.estimator is None) == (version == "v0")
    opponent = Opponent(OPPONENT, env.track, env.race.params)
    opponent.set_spec(spec)
    result = run_race(env.race, {EGO: agent, OPPONENT: opponent}, start, steps=8)
    decisions = len(agent_policy.seen)
    assert decisions == -(-result.steps // k)
    np.testing.assert_allclose(np.array(agent_policy.seen), np.array(env_obs[:decisions]), atol=1e-5)
    assert agent.alphas[::k] == pytest.approx(env_alphas[:decisions], rel=1e-6)
    assert agent.alphas[0] == pytest.approx(action_to_alpha(RecordingPolicy(version).predict(env_obs[0])[0]))
    env.k = 1


def test_agent_arguments():
    with pytest.raises(ValueError):
        MetaAlphaAgent("/nonexistent/alpha.zip")
    with pytest.raises(ValueError):
        MetaAlphaAgent(model=RecordingPolicy(), alpha=2.0)
    with pytest.raises(ValueError):
        MetaAlphaAgent(model=RecordingPolicy(), k=0)
    with pytest.raises(ValueError):
        MetaAlphaAgent(model_path=None)
    policy = RecordingPolicy()
    policy.observation_space = gymnasium.spaces.Box(-1.0, 1.0, (OBS_DIM + 1,), np.float32)
    with pytest.raises(ValueError, match="observes 17 numbers"):
        MetaAlphaAgent(model=policy)  # neither v0 nor v1


def test_default_agent_plays_the_shipped_policy():
    agent = MetaAlphaAgent()
    assert agent.k == 5  # the decision interval the shipped policy was trained with (its .json)
    assert agent.model.observation_space.shape == (OBS_DIM,) and agent.observer.version == "v0"


def _episode(model, seed, version="v0", steps=6):
    e = AlphaSelectEnv(steps=steps, version=version)
    obs, _ = e.reset(seed=seed)
    actions, rewards, done = [], [], False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, r, done, _, _ = e.step(action)
        actions.append(float(action[0]))
        rewards.append(r)
    return actions, rewards


def test_untrained_policy_plays_the_initial_alpha(envs):
    from stable_baselines3 import PPO

    from train.train_alpha import set_initial_alpha

    model = PPO("MlpPolicy", envs["v0"], n_steps=8, batch_size=8, seed=0, device="cpu")
    set_initial_alpha(model, 0.05)
    probe = np.random.default_rng(0).normal(scale=3.0, size=(32, 16)).astype(np.float32)
    actions, _ = model.predict(probe, deterministic=True)
    np.testing.assert_allclose([action_to_alpha(a) for a in actions], 0.05, rtol=1e-6)
    for bad in (0.0, 100.0, float("nan")):  # 100 is outside the action's range [0.02, 50]
        with pytest.raises(ValueError):
            set_initial_alpha(model, bad)


def test_imitation_starts_the_policy_at_the_adaptive_rule(envs):
    from stable_baselines3 import PPO

    from train.train_alpha import V0_RANGES, imitate, rule_actions

    answers = [(0.1, 5.0), (10.0, 0.05)]   # yield below 0.1, press above 10, log-linear between
    probe = np.zeros((5, 20), dtype=np.float32)
    probe[:, 16] = [np.log(0.02) / np.log(50), 0.0, np.log(20.0) / np.log(50), 0.0, np.log(20.0) / np.log(50)]
    probe[:, 18] = [1, 1, 1, 0, 1]
    probe[:, 19] = [0.05, 0.05, 0.05, 0.05, 0.9]  # the last one looks like no GNE agent: alpha 1
    expected = [5.0, float(np.exp(np.interp(0.0, np.log([0.1, 10.0]), np.log([5.0, 0.05])))), 0.05, 1.0, 1.0]
    np.testing.assert_allclose([action_to_alpha(a) for a in rule_actions(probe, answers)], expected, rtol=1e-9)
    model = PPO("MlpPolicy", envs["v1"], n_steps=8, batch_size=8, seed=0, device="cpu")
    assert imitate(model, answers, seed=0) < 2e-3
    probe[:, :16] = np.mean(V0_RANGES, axis=1)  # mid-range states
    actions, _ = model.predict(probe, deterministic=True)
    np.testing.assert_allclose(actions, rule_actions(probe, answers), atol=0.1)  # 0.1 in action: alpha x/ 1.5


@pytest.mark.parametrize("bad", [{"initial_alpha": 100.0}, {"crash_penalty": -1.0}, {"crash_penalty": float("nan")},
                                 {"env": "v2"}, {"env": "v0", "imitate_answers": [(1.0, 1.0)]},
                                 {"resume": "/nonexistent.zip"}])
def test_train_rejects_bad_settings_before_starting(tmp_path, bad):
    from train.train_alpha import train

    with pytest.raises(ValueError):
        train(steps=8, seed=0, out=tmp_path / "run", **bad)
    assert not (tmp_path / "run").exists()  # nothing started


def test_ppo_trains_saves_reloads_and_replays(tmp_path):
    from stable_baselines3 import PPO

    from train.train_alpha import DECISION_STEPS, MODEL_NAME, train

    model, summary = train(steps=96, seed=0, out=tmp_path, n_envs=1, race_steps=6, progress=False,
                           subprocess=False, n_steps=48, env="v0")
    assert summary["steps_done"] == 96 and summary["env"] == "AlphaSelect-v0" and summary["crash_penalty"] == 4
    assert (tmp_path / MODEL_NAME).is_file() and (tmp_path / "progress.csv").is_file()
    lengths = [int(line.split(",")[1]) for line in (tmp_path / "monitor.csv").read_text().splitlines()[2:]]
    assert all(1 <= n <= 6 for n in lengths) and 96 - 6 < sum(lengths) <= 96  # the last episode may be unfinished
    loaded = PPO.load(tmp_path / MODEL_NAME, device="cpu")
    probe = np.linspace(-1, 1, 16, dtype=np.float32)
    np.testing.assert_array_equal(model.predict(probe, deterministic=True)[0],
                                  loaded.predict(probe, deterministic=True)[0])
    first, second = _episode(loaded, 21), _episode(loaded, 21)
    assert first == second
    agent = MetaAlphaAgent(tmp_path / MODEL_NAME, steps=6)
    assert agent.model.observation_space.shape == (16,) and agent.observer.version == "v0"
    assert agent.k == summary["k"] == DECISION_STEPS  # read from the summary beside the model
    _, more = train(steps=96, seed=0, out=tmp_path / "more", n_envs=1, race_steps=6, progress=False,
                    subprocess=False, env="v0", resume=tmp_path / MODEL_NAME)
    assert more["steps_before"] == 96 and more["steps_done"] == 192 and more["ppo"]["n_steps"] == 48
    # this run's 96 steps, not the policy's 192 ("seconds" is rounded to 0.1 s; the run takes seconds)
    assert more["steps_per_second"] == pytest.approx(96 / more["seconds"], rel=0.1)
    with pytest.raises(ValueError, match="cannot resume"):  # a v0 policy does not fit v1's observation
        train(steps=96, seed=0, out=tmp_path / "v1", n_envs=1, race_steps=6, progress=False, subprocess=False,
              resume=tmp_path / MODEL_NAME)


def test_ppo_trains_v1_saves_reloads_replays_and_races(tmp_path, envs):
    from stable_baselines3 import PPO

    from train.train_alpha import MODEL_NAME, train

    # a few hundred decisions, one every step of 4-step races (50 races)
    _, summary = train(steps=200, seed=0, out=tmp_path, n_envs=1, k=1, race_steps=4, progress=False,
                       subprocess=False, n_steps=100)
    assert summary["env"] == "AlphaSelect-v1" and summary["crash_penalty"] == CRASH_PENALTY_V1
    assert summary["steps_done"] == 200
    loaded = PPO.load(tmp_path / MODEL_NAME, device="cpu")
    assert loaded.observation_space.shape == (OBS_DIMS["v1"],)
    first, second = _episode(loaded, 21, "v1", steps=4), _episode(loaded, 21, "v1", steps=4)
    assert first == second
    agent = MetaAlphaAgent(tmp_path / MODEL_NAME, steps=4, vehicle_params=envs["v1"].race.params)
    assert agent.k == summary["k"] == 1 and agent.observer.version == "v1"  # v1 from the observation size
    env = envs["v1"]
    env.reset(seed=5)
    start = env.race.states
    opponent = Opponent(OPPONENT, env.track, env.race.params)
    opponent.set_spec(OpponentSpec("normalized", 1.0, 1.0))
    runs = []
    for _ in range(2):  # the same race twice: the same alphas
        result = run_race(env.race, {EGO: agent, OPPONENT: opponent}, start, steps=4)
        runs.append(list(agent.alphas))
    assert len(runs[0]) == result.steps and runs[0] == runs[1]
    assert len(agent.observer.estimator.information) == result.steps - 1  # read every step after the first
    assert not agent.observer.estimator.continuation and agent.game.config.collision == "exact"


def test_v1_trained_with_options_plays_with_them(tmp_path):
    from train.train_alpha import MODEL_NAME, train

    _, summary = train(steps=8, seed=0, out=tmp_path, n_envs=1, k=1, race_steps=4, progress=False,
                       subprocess=False, n_steps=8, collision="linearized", continuation=True)
    assert summary["collision"] == "linearized" and summary["continuation"] is True
    # the agent plans and observes as the policy was trained, unless told otherwise
    agent = MetaAlphaAgent(tmp_path / MODEL_NAME, steps=4)
    assert agent.game.config.collision == "linearized" and agent.observer.estimator.continuation
    other = MetaAlphaAgent(tmp_path / MODEL_NAME, steps=4, continuation=False, config=agent.game.config)
    assert not other.observer.estimator.continuation
    with pytest.raises(ValueError, match="continuation is an option of the v1 estimator"):
        train(steps=8, seed=0, out=tmp_path / "v0", env="v0", continuation=True)
