"""MetaAlphaAgent: sees what AlphaSelect-v0 shows the policy; PPO trains, saves, reloads, replays."""
import numpy as np
import pytest

from agents.meta_alpha import MetaAlphaAgent
from agents import EGO, OPPONENT, Opponent, OpponentSpec
from agents.meta_alpha import OBS_DIM, action_to_alpha
from gne_racing_env.study.alpha_select import AlphaSelectEnv
from gne_racing_env.study.race import run_race


class RecordingPolicy:
    """A deterministic stand-in for an SB3 model: action = tanh(gap + lateral speed), observations kept."""

    def __init__(self):
        self.seen = []

    def predict(self, obs, deterministic=True):
        self.seen.append(np.array(obs, copy=True))
        return np.array([np.tanh(obs[0] + obs[11] + 0.3 * obs[4])], np.float32), None


@pytest.fixture(scope="module")
def env():
    e = AlphaSelectEnv(steps=8)
    yield e
    e.close()


@pytest.mark.parametrize("k", [1, 3])
def test_agent_builds_the_env_observation(env, k):
    env.k = k
    spec = OpponentSpec("switching", 0.1, 8.0, 3)
    policy = RecordingPolicy()
    obs, _ = env.reset(seed=4, options={"opponent": spec})
    start = env.race.states
    env_obs, env_alphas, done = [obs], [], False
    while not done:
        obs, _, done, _, info = env.step(policy.predict(obs)[0])
        env_alphas.append(info["alpha"])
        env_obs.append(obs)
    agent_policy = RecordingPolicy()
    agent = MetaAlphaAgent(model=agent_policy, track=env.track, k=k, steps=8, vehicle_params=env.race.params)
    opponent = Opponent(OPPONENT, env.track, env.race.params)
    opponent.set_spec(spec)
    result = run_race(env.race, {EGO: agent, OPPONENT: opponent}, start, steps=8)
    decisions = len(agent_policy.seen)
    assert decisions == -(-result.steps // k)
    np.testing.assert_allclose(np.array(agent_policy.seen), np.array(env_obs[:decisions]), atol=1e-5)
    assert agent.alphas[::k] == pytest.approx(env_alphas[:decisions], rel=1e-6)
    assert agent.alphas[0] == pytest.approx(action_to_alpha(np.tanh(env_obs[0][0] + 0.3 * env_obs[0][4])))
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


def test_default_agent_plays_the_shipped_policy():
    agent = MetaAlphaAgent()
    assert agent.k == 5  # the decision interval the shipped policy was trained with (its .json)
    assert agent.model.observation_space.shape == (OBS_DIM,)


def _episode(model, seed):
    e = AlphaSelectEnv(steps=6)
    obs, _ = e.reset(seed=seed)
    actions, rewards, done = [], [], False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, r, done, _, _ = e.step(action)
        actions.append(float(action[0]))
        rewards.append(r)
    return actions, rewards


def test_untrained_policy_plays_the_initial_alpha(env):
    from stable_baselines3 import PPO

    from train.train_alpha import set_initial_alpha

    model = PPO("MlpPolicy", env, n_steps=8, batch_size=8, seed=0, device="cpu")
    set_initial_alpha(model, 0.05)
    probe = np.random.default_rng(0).normal(scale=3.0, size=(32, 16)).astype(np.float32)
    actions, _ = model.predict(probe, deterministic=True)
    np.testing.assert_allclose([action_to_alpha(a) for a in actions], 0.05, rtol=1e-6)
    for bad in (0.0, 100.0, float("nan")):  # 100 is outside the action's range [0.02, 50]
        with pytest.raises(ValueError):
            set_initial_alpha(model, bad)


@pytest.mark.parametrize("bad", [{"initial_alpha": 100.0}, {"crash_penalty": -1.0}, {"crash_penalty": float("nan")}])
def test_train_rejects_bad_settings_before_starting(tmp_path, bad):
    from train.train_alpha import train

    with pytest.raises(ValueError):
        train(steps=8, seed=0, out=tmp_path / "run", **bad)
    assert not (tmp_path / "run").exists()  # nothing started


def test_ppo_trains_saves_reloads_and_replays(tmp_path):
    from stable_baselines3 import PPO

    from train.train_alpha import DECISION_STEPS, MODEL_NAME, train

    model, summary = train(steps=96, seed=0, out=tmp_path, n_envs=1, race_steps=6, progress=False,
                           subprocess=False, n_steps=48)
    assert summary["steps_done"] == 96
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
    assert agent.model.observation_space.shape == (16,)
    assert agent.k == summary["k"] == DECISION_STEPS  # read from the summary beside the model


def test_train_alpha_refuses_an_out_with_a_model_and_rounds_steps_to_whole_updates(tmp_path, capsys):
    from train.train_alpha import MODEL_NAME, main

    shipped = tmp_path / "models"
    shipped.mkdir()
    (shipped / MODEL_NAME).write_bytes(b"shipped")
    assert main(["--steps", "64", "--out", str(shipped)]) == 2
    err = capsys.readouterr().err
    assert f"train_alpha: error: --out {shipped} already holds {MODEL_NAME}" in err
    assert "--steps 64 rounded up to 1024 (whole PPO updates of 1024 decisions)" in err
    assert (shipped / MODEL_NAME).read_bytes() == b"shipped" and sorted(p.name for p in shipped.iterdir()) == [MODEL_NAME]
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["--steps", "8", "--n-envs", "1", "--n-steps", "8", "--out", str(blocker)]) == 2
    assert capsys.readouterr().err == f"train_alpha: error: --out {blocker} is a file, not a directory\n"
