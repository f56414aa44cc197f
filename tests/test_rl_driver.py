"""The PettingZoo -> SuperSuit -> SB3 route (PettingZoo's own tutorial), the driver training
script and the learned-driver agent."""
import json

import numpy as np
import pytest

pytest.importorskip("supersuit")
import supersuit as ss  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402

from agents import GNEMPCAgent, RLDriverAgent  # noqa: E402
from agents.rl_driver import to_physical  # noqa: E402
from gne_racing_env import parallel_env  # noqa: E402
from gne_racing_env.racing import PAPER_MC_V_MAX, VehicleParams  # noqa: E402
from gne_racing_env.study.race import make_race_env, run_race  # noqa: E402


def _crash_soon(venv, steps=400):
    """Step a SuperSuit vector env with hard-left steering (both cars leave the track)."""
    venv.reset(seed=0)
    for _ in range(steps):
        venv.step(np.tile([0.0, 0.436], (venv.num_envs, 1)).astype(np.float32))


def test_without_end_together_supersuit_refuses_a_crashed_car():
    venv = ss.pettingzoo_env_to_vec_env_v1(parallel_env(track="L", n_cars=2))
    with pytest.raises(AssertionError, match="varying numbers of active agents"):
        _crash_soon(venv)


def test_supersuit_sb3_tutorial_route_trains_saves_loads_predicts(tmp_path):
    env = parallel_env(track="L", n_cars=2, end_together=True, max_steps=50)
    venv = ss.pettingzoo_env_to_vec_env_v1(env)
    venv = ss.concat_vec_envs_v1(venv, 2, num_cpus=0, base_class="stable_baselines3")
    assert venv.num_envs == 4  # 2 copies x 2 cars, one shared policy
    from stable_baselines3.common.vec_env import VecMonitor

    venv = VecMonitor(venv, str(tmp_path / "monitor"))
    model = PPO("MlpPolicy", venv, n_steps=256, batch_size=256, n_epochs=2, device="cpu", verbose=0)
    model.learn(total_timesteps=3000)
    assert model.num_timesteps == 3072  # whole rollouts of 256 x 4
    rows = [line.split(",") for line in (tmp_path / "monitor.monitor.csv").read_text().splitlines()[2:]]
    lengths = [int(r[1]) for r in rows]
    assert lengths and all(1 <= n <= 50 for n in lengths)
    # both cars of a race end at the same step: every episode length comes in pairs
    assert all(lengths.count(n) % 2 == 0 for n in set(lengths))
    model.save(tmp_path / "driver.zip")
    loaded = PPO.load(tmp_path / "driver.zip", device="cpu")
    obs = venv.reset()
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    assert loaded.predict(obs, deterministic=True)[0].shape == (4, 2)
    venv.close()


def test_to_physical_maps_the_unit_box_to_the_bounds():
    p = VehicleParams()
    np.testing.assert_allclose(to_physical([-1, -1], p), [p.a_min, -p.delta_max])
    np.testing.assert_allclose(to_physical([1, 1], p), [p.a_max, p.delta_max])
    np.testing.assert_allclose(to_physical([0, 0.5], p), [(p.a_min + p.a_max) / 2, 0.5 * p.delta_max])
    np.testing.assert_allclose(to_physical([7, -3], p), [p.a_max, -p.delta_max])  # clipped


def test_train_driver_round_trip_and_the_agent_sees_the_env_observation(tmp_path, capsys):
    from train.train_driver import MODEL_NAME, main

    out = tmp_path / "run"
    assert main(["--steps", "1000", "--n-steps", "64", "--race-steps", "20", "--out", str(out)]) == 0
    assert "--steps 1000 rounded up to 1024 (whole PPO updates of 256 steps)" in capsys.readouterr().err
    summary = json.loads((out / "driver_ppo.json").read_text())
    assert summary["steps_done"] == summary["steps_planned"] == 1024 and summary["lookahead"] == [0.5, 1.0, 2.0]
    assert "time/total_timesteps" in (out / "progress.csv").read_text().splitlines()[0]
    # never overwrite a model
    assert main(["--steps", "64", "--n-steps", "16", "--out", str(out)]) == 2
    assert f"--out {out} already holds {MODEL_NAME}" in capsys.readouterr().err

    env = parallel_env(track="L", n_cars=2, v_max=PAPER_MC_V_MAX)
    _, _ = env.reset(seed=3, options={"scenario": "paper_mc"})
    drivers = {a: RLDriverAgent(out / MODEL_NAME, a, track=env.track, vehicle_params=env.params)
               for a in env.possible_agents}
    for _ in range(5):
        states = env.states
        obs, *_ = env.step({a: drivers[a].act(states) for a in env.agents}) if env.agents else (None,)
        if obs is None or not env.agents:
            break
        for a in env.agents:  # the agent rebuilds exactly the env's observation from the states
            np.testing.assert_array_equal(drivers[a].observation(env.states), obs[a])
    action = drivers["car_0"].act(env.states)
    assert env.action_space("car_0").contains(action.astype(np.float32))


def test_rl_driver_races_a_gne_mpc_opponent_in_run_race(tmp_path):
    model = PPO("MlpPolicy", "Pendulum-v1", device="cpu")  # wrong observation size
    with pytest.raises(ValueError, match=r"the driver observes \(3,\), this race gives \(11,\)"):
        RLDriverAgent(agent_id="car_0", model=model)
    env = make_race_env("L", steps=10)
    from train.train_driver import make_vec_env

    venv = make_vec_env(1, 0, race_steps=10)
    driver_model = PPO("MlpPolicy", venv, device="cpu")
    venv.close()
    ego = RLDriverAgent(agent_id="car_0", model=driver_model, track=env.track, vehicle_params=env.params)
    opponent = GNEMPCAgent("car_1", track=env.track, vehicle_params=env.params)
    from gne_racing_env.racing.scenarios import sample_paper_mc

    start = sample_paper_mc(env.track, np.random.default_rng(0))
    result = run_race(env, {"car_0": ego, "car_1": opponent}, start, steps=10)
    assert result.solves["car_0"] == 0 and result.solves["car_1"] == result.steps >= 1
    acted = ego.stats.statuses["policy"]  # the ego acts while it is on the track and clear
    assert acted == result.steps if not (result.offtrack or result.crash) else 1 <= acted <= result.steps


def test_the_shipped_driver_plays_in_the_studies_and_the_race_command():
    from agents.rl_driver import DEFAULT_DRIVER, driver_summary
    from agents.opponents import Opponent, OpponentSpec, parse_population, sample_opponent
    from gne_racing_env.study.race import describe, make_agent

    assert DEFAULT_DRIVER.is_file() and driver_summary(DEFAULT_DRIVER)["scenario"] == "paper_mc"
    assert parse_population("normalized,rl") == ("normalized", "rl") and "rl" not in parse_population("mixed")
    assert sample_opponent(np.random.default_rng(0), ("rl",)) == OpponentSpec("rl")
    env = make_race_env("L", steps=5)
    opponent = Opponent("car_1", env.track, env.params)
    opponent.set_spec(OpponentSpec("rl"))
    assert isinstance(opponent.agent, RLDriverAgent) and describe("car_1", opponent) == "car_1: RL driver"
    ego = make_agent("rl", "car_0", env.track, 1.0, env.params)
    assert isinstance(ego, RLDriverAgent) and describe("car_0", ego) == "car_0 EGO: RL driver"
    from gne_racing_env.racing.scenarios import sample_paper_mc

    result = run_race(env, {"car_0": ego, "car_1": opponent}, sample_paper_mc(env.track, np.random.default_rng(1)),
                      steps=5)
    assert result.steps >= 1 and result.solves == {"car_0": 0, "car_1": 0}  # nobody solves a game
