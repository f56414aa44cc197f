"""The PettingZoo racing env: API/seed tests, long random runs, observation/reward/termination values, bad input."""
import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

from gne_racing_env import parallel_env
from gne_racing_env.envs import env as aec_env
from gne_racing_env.racing import TRACK_NAMES, VehicleParams, make_track
from gne_racing_env.racing.scenarios import PAPER_MC_V_MAX, sample_paper_mc, sample_reliability_start


def frenet_state(track_name, v, s, e_y=0.0, e_psi=0.0):
    track = make_track(track_name)
    X, Y, _ = track.frenet_to_global(s, e_y)
    return [v, e_psi, s, e_y, float(X), float(Y)]


@pytest.mark.parametrize("track", TRACK_NAMES)
@pytest.mark.filterwarnings("ignore:reset options \\['options'\\]:UserWarning")  # the test passes {"options": 1}
@pytest.mark.parametrize("end_together", [False, True])
def test_pettingzoo_parallel_api(track, end_together):
    parallel_api_test(parallel_env(track=track, end_together=end_together), num_cycles=300)


def test_pettingzoo_seed_test_and_scenario_seeding():
    parallel_seed_test(lambda: parallel_env(track="L"), num_cycles=100)
    env = parallel_env(track="L", v_max=PAPER_MC_V_MAX)
    starts = [env.reset(seed=seed, options={"scenario": "paper_mc"})[1]["car_1"]["state"] for seed in (7, 7, 8)]
    np.testing.assert_array_equal(starts[0], starts[1])
    assert not np.array_equal(starts[0], starts[2])


@pytest.mark.filterwarnings("ignore:Agent's m.* observation space value is:UserWarning")  # unbounded on purpose
@pytest.mark.filterwarnings("ignore:reset options \\['options'\\]:UserWarning")  # the test passes {"options": 1}
def test_aec_wrapper_api():
    api_test(aec_env(track="L"), num_cycles=50)


@pytest.mark.parametrize("track", TRACK_NAMES)
def test_10000_random_steps(track):
    env = parallel_env(track=track, v_max=[3.0, 2.5])
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for agent in env.possible_agents:
        env.action_space(agent).seed(int(rng.integers(1 << 30)))
    episodes = 0
    for _ in range(10_000):
        live = list(env.agents)
        # random actions, a third of them beyond the bounds (clipped by the env)
        actions = {a: env.action_space(a).sample() * rng.choice([1.0, 3.0], p=[2 / 3, 1 / 3]) for a in live}
        obs, rewards, terms, truncs, infos = env.step(actions)
        assert set(obs) == set(rewards) == set(terms) == set(truncs) == set(infos) == set(live)
        for a in live:
            assert env.observation_space(a).contains(obs[a]) and np.all(np.isfinite(obs[a]))
            assert 0.0 <= infos[a]["state"][0] <= (3.0 if a == "car_0" else 2.5)
        if len(live) == 2:  # progress minus the opponent's: antisymmetric
            assert rewards["car_0"] == pytest.approx(-rewards["car_1"], abs=1e-12)
        if not env.agents:
            env.reset()
            episodes += 1
    assert episodes > 10


def test_observation_wraps_heading_errors():
    env = parallel_env(track="straight")
    states = {"car_0": frenet_state("straight", 1.0, 2.0, 0.0, 2 * np.pi + 0.1),
              "car_1": frenet_state("straight", 1.0, 5.0, 0.0, -0.2)}
    obs, _ = env.reset(options={"initial_states": states})
    assert obs["car_0"][1] == pytest.approx(0.1, abs=1e-6) and obs["car_0"][7] == pytest.approx(-0.3, abs=1e-6)
    assert env.states["car_0"][1] == pytest.approx(2 * np.pi + 0.1)  # the state itself is not wrapped


def test_observation_layout_on_the_loop():
    track = make_track("L")
    env = parallel_env(track="L", lookahead=(0.0, 3.0))
    states = {"car_0": frenet_state("L", 1.5, 0.5, 0.2, 0.1), "car_1": frenet_state("L", 2.0, track.length - 0.5, -0.1)}
    obs, infos = env.reset(options={"initial_states": states})
    s1 = track.length - 0.5
    np.testing.assert_allclose(obs["car_0"], [1.5, 0.1, 0.2, 0.5, -1.0, -0.3, 0.5, -0.1,
                                              track.kappa(0.5), track.kappa(3.5)], atol=1e-5)
    np.testing.assert_allclose(obs["car_1"], [2.0, 0.0, -0.1, s1, 1.0, 0.3, -0.5, 0.1,
                                              track.kappa(s1), track.kappa(s1 + 3.0)], atol=1e-5)
    assert obs["car_0"].dtype == np.float32 and obs["car_0"].shape == env.observation_space("car_0").shape
    assert infos["car_1"]["rank"] == 1 and infos["car_0"]["rank"] == 2  # unwrapped s decides the order


def test_reward_is_progress_minus_opponent_progress_closed_form():
    env = parallel_env(track="straight")
    states = {"car_0": frenet_state("straight", 1.0, 1.0, 0.25), "car_1": frenet_state("straight", 2.0, 2.0, -0.25)}
    env.reset(options={"initial_states": states})
    _, rewards, _, _, infos = env.step({"car_0": [2.0, 0.0], "car_1": [0.0, 0.0]})
    progress_0, progress_1 = 1.0 * 0.1 + 2.0 * 0.01 / 2, 2.0 * 0.1
    assert infos["car_0"]["progress"] == pytest.approx(progress_0, abs=1e-12)
    assert rewards["car_0"] == pytest.approx(progress_0 - progress_1, abs=1e-12)
    assert rewards["car_1"] == pytest.approx(progress_1 - progress_0, abs=1e-12)


def test_three_car_reward_subtracts_the_best_opponent_closed_form():
    env = parallel_env(track="straight", n_cars=3)
    speeds = {"car_0": 1.0, "car_1": 2.0, "car_2": 1.5}
    env.reset(options={"initial_states": {a: frenet_state("straight", v, 1.0 + 2.0 * i)
                                          for i, (a, v) in enumerate(speeds.items())}})
    _, rewards, _, _, _ = env.step({a: [0.0, 0.0] for a in env.agents})
    progress = {a: v * 0.1 for a, v in speeds.items()}  # constant speed on a straight
    for a in speeds:
        best_other = max(p for b, p in progress.items() if b != a)
        assert rewards[a] == pytest.approx(progress[a] - best_other, abs=1e-12)
    assert rewards == pytest.approx({"car_0": -0.1, "car_1": 0.05, "car_2": -0.05}, abs=1e-12)


def test_single_car_reward_is_progress():
    env = parallel_env(track="straight", n_cars=1)
    env.reset(options={"initial_states": {"car_0": [1.0, 0.0, 1.0, 0.0]}})
    _, rewards, _, _, _ = env.step({"car_0": [0.0, 0.0]})
    assert rewards == {"car_0": pytest.approx(0.1)}


def test_rear_end_contact_terminates_both():
    env = parallel_env(track="straight")
    states = {"car_0": frenet_state("straight", 3.0, 2.0), "car_1": frenet_state("straight", 0.5, 2.5)}
    env.reset(options={"initial_states": states})
    _, _, terms, truncs, infos = env.step({"car_0": [0.0, 0.0], "car_1": [0.0, 0.0]})
    # gap 0.5 - 0.37 = 0.13 m closes at 2.5 m/s in 0.052 s < 0.1 s
    assert terms == {"car_0": True, "car_1": True} and truncs == {"car_0": False, "car_1": False}
    assert infos["car_0"]["contact_with"] == ("car_1",) and infos["car_1"]["contact"]
    assert env.agents == []
    assert all(state[0] == 0.0 for state in env.states.values())  # crashed cars stop


def test_pickled_env_continues_identically_and_detects_contact():
    import pickle

    env = parallel_env(track="straight", render_mode="rgb_array")
    states = {"car_0": frenet_state("straight", 3.0, 2.0), "car_1": frenet_state("straight", 0.5, 2.8)}
    env.reset(options={"initial_states": states})
    env.render()
    copy = pickle.loads(pickle.dumps(env))
    actions = {"car_0": [0.5, 0.05], "car_1": [0.0, 0.0]}
    out, out_copy = env.step(actions), copy.step(actions)
    assert out[2] == out_copy[2] == {"car_0": False, "car_1": False}
    np.testing.assert_array_equal(out[0]["car_0"], out_copy[0]["car_0"])
    out, out_copy = env.step(actions), copy.step(actions)  # gap 0.43 m closes at 2.5+ m/s within 0.2 s
    assert out[2] == out_copy[2] == {"car_0": True, "car_1": True}
    np.testing.assert_array_equal(env.render(), copy.render())


def test_bump_mode_bounces_instead_of_terminating():
    env = parallel_env(track="straight", bump=True)
    states = {"car_0": frenet_state("straight", 3.0, 2.0), "car_1": frenet_state("straight", 0.5, 2.5)}
    env.reset(options={"initial_states": states})
    _, _, terms, _, infos = env.step({"car_0": [0.0, 0.0], "car_1": [0.0, 0.0]})
    assert terms == {"car_0": False, "car_1": False} and infos["car_0"]["contact"]
    assert infos["car_0"]["state"][0] < 3.0 and infos["car_1"]["state"][0] > 0.5
    assert infos["car_0"]["state"][0] + infos["car_1"]["state"][0] == pytest.approx(3.5)
    assert env.agents == ["car_0", "car_1"]


def test_off_track_terminates_only_that_car_and_others_race_on():
    env = parallel_env(track="straight")
    states = {"car_0": frenet_state("straight", 2.0, 1.0, 0.3), "car_1": frenet_state("straight", 2.0, 1.0, -0.3)}
    env.reset(options={"initial_states": states})
    for _ in range(10):
        _, _, terms, _, infos = env.step({a: ([0.0, 0.436] if a == "car_0" else [0.0, 0.0]) for a in env.agents})
        if terms.get("car_0"):
            break
    assert terms["car_0"] and infos["car_0"]["off_track"] and not terms["car_1"]
    assert env.agents == ["car_1"]
    _, rewards, _, _, _ = env.step({"car_1": [0.0, 0.0]})
    assert rewards["car_1"] == pytest.approx(0.2)  # opponent stopped: reward = own progress


def test_end_together_ends_every_car_at_the_first_crash():
    states = {"car_0": frenet_state("straight", 2.0, 1.0, 0.3), "car_1": frenet_state("straight", 2.0, 1.0, -0.3)}
    runs = {}
    for together in (False, True):
        env = parallel_env(track="straight", end_together=together)
        env.reset(options={"initial_states": states})
        steps = 0
        while "car_0" in env.agents:  # car_0 steers off the left edge; car_1 drives straight
            _, _, terms, truncs, infos = env.step({a: [0.0, 0.436 if a == "car_0" else 0.0] for a in env.agents})
            steps += 1
        runs[together] = (steps, terms, truncs, infos, list(env.agents))
    steps, terms, truncs, infos, agents = runs[True]
    assert steps == runs[False][0] and runs[False][4] == ["car_1"] and "ended_by" not in runs[False][3]["car_1"]
    assert terms == {"car_0": True, "car_1": False} and truncs == {"car_0": False, "car_1": True}
    assert infos["car_0"]["off_track"] and not infos["car_1"]["off_track"]
    assert infos["car_0"]["ended_by"] == infos["car_1"]["ended_by"] == ("car_0",) and agents == []
    env = parallel_env(track="L", end_together=True, max_steps=2)
    env.reset()
    _, _, _, truncs, infos = env.step({a: [0.0, 0.0] for a in env.agents})
    assert infos["car_0"]["ended_by"] == () and env.agents == ["car_0", "car_1"] and truncs == {"car_0": False,
                                                                                               "car_1": False}


def test_unknown_reset_options_warn_and_paper_mc_needs_the_paper_speeds():
    env = parallel_env(track="L", v_max=PAPER_MC_V_MAX)
    with pytest.warns(UserWarning, match=r"reset options \['scenaro'\] are not used"):
        _, infos = env.reset(seed=0, options={"scenaro": "paper_mc"})
    np.testing.assert_array_equal(infos["car_0"]["state"], env.reset(options={"scenario": "grid"})[1]["car_0"]["state"])
    with pytest.raises(ValueError, match=r"top speeds \(3.0, 2.85\) m/s, this env's are \(3.0, 3.0\): create it "
                                         r"with v_max=PAPER_MC_V_MAX"):
        parallel_env(track="L").reset(options={"scenario": "paper_mc"})


def test_truncation_and_finish():
    env = parallel_env(track="L", max_steps=3)
    env.reset()
    for k in range(3):
        _, _, terms, truncs, _ = env.step({a: [0.0, 0.0] for a in env.agents})
    assert truncs == {"car_0": True, "car_1": True} and not any(terms.values()) and env.agents == []
    with pytest.raises(ValueError, match="reset"):
        env.step({})
    env = parallel_env(track="straight", n_cars=1)
    env.reset(options={"initial_states": {"car_0": [2.0, 0.0, 9.9, 0.0]}})
    _, _, terms, _, infos = env.step({"car_0": [0.0, 0.0]})
    assert terms["car_0"] and infos["car_0"]["finished"] and not infos["car_0"]["off_track"]


def test_lap_counting_and_unwrapped_progress():
    track = make_track("L")
    env = parallel_env(track="L", n_cars=1)
    env.reset(options={"initial_states": {"car_0": frenet_state("L", 1.0, track.length - 0.05)}})
    _, _, _, _, infos = env.step({"car_0": [0.0, 0.0]})
    assert infos["car_0"]["state"][2] > track.length  # s keeps counting past the seam
    assert infos["car_0"]["lap"] == 0
    env.reset(options={"initial_states": {"car_0": frenet_state("L", 1.0, 0.5)}})
    env._s0[0] -= track.length  # as if one lap had been driven
    _, _, _, _, infos = env.step({"car_0": [0.0, 0.0]})
    assert infos["car_0"]["lap"] == 1


def test_states_property_and_per_car_params():
    slow = VehicleParams(v_max=1.2, a_max=1.0)
    env = parallel_env(track="L", vehicle_params=[VehicleParams(), slow])
    env.reset()
    assert set(env.states) == {"car_0", "car_1"} and env.states["car_0"].shape == (6,)
    np.testing.assert_allclose(env.action_space("car_1").high, [1.0, 0.436], rtol=1e-6)
    for _ in range(5):
        _, _, _, _, infos = env.step({"car_0": [2.1, 0.0], "car_1": [2.1, 0.0]})
    assert infos["car_1"]["state"][0] == pytest.approx(1.2)
    assert infos["car_0"]["state"][0] == pytest.approx(min(3.0, 1.0 + 2.1 * 0.5))
    env.states["car_0"][0] = 99.0  # a copy: the env is unaffected
    assert env.states["car_0"][0] != 99.0


def test_paper_mc_starts_respect_the_table():
    track = make_track("L")
    H = track.half_width
    rng = np.random.default_rng(5)
    for _ in range(300):
        st = sample_paper_mc(track, rng)
        ego, opp = st["car_0"], st["car_1"]
        assert 0.0 <= opp[2] <= track.length and -1.75 <= ego[2] - opp[2] <= -1.5
        assert 1.0 <= opp[0] <= 2.0 and 0.25 <= ego[0] - opp[0] <= 0.75
        assert -H / 3 <= ego[3] <= H / 3 and -H / 8 <= opp[3] - ego[3] <= H / 8
        assert ego[1] == opp[1] == 0.0
        for x in (ego, opp):
            X, Y, _ = track.frenet_to_global(x[2], x[3])
            assert np.hypot(X - x[4], Y - x[5]) < 1e-12
    assert PAPER_MC_V_MAX == (3.0, 2.85)
    env = parallel_env(track="L", v_max=PAPER_MC_V_MAX)
    obs, infos = env.reset(seed=3, options={"scenario": "paper_mc"})
    assert -1.75 <= obs["car_1"][4] <= -1.5 and infos["car_0"]["rank"] == 2


def test_reliability_starts_respect_ranges():
    track = make_track("L")
    H = track.half_width
    rng = np.random.default_rng(6)
    for _ in range(200):
        a, b = sample_reliability_start(track, rng).values()
        assert 1.5 <= a[0] <= 2.5 and 0.75 <= b[0] / a[0] <= 1.25 and abs(b[2] - a[2]) <= 0.55
        assert abs(a[3]) <= H - 0.1 and abs(b[3]) <= H - 0.1


def test_bad_actions_raise():
    env = parallel_env(track="L")
    env.reset()
    good = [0.0, 0.0]
    for actions, match in [({"car_0": good}, "missing"),
                           ({"car_0": good, "car_1": [np.nan, 0.0]}, "finite"),
                           ({"car_0": good, "car_1": [0.0, 0.0, 1.0]}, "car_1"),
                           ({"car_0": good, "car_1": 1.0}, "car_1"),
                           ({"car_0": "fast", "car_1": good}, "car_0"),
                           ({"car_0": good, "car_1": good, "car_7": good}, "unknown"),
                           ([good, good], "dict")]:
        with pytest.raises(ValueError, match=match):
            env.step(actions)
    _, _, _, _, infos = env.step({"car_0": [100.0, -5.0], "car_1": [-100.0, 5.0]})  # clipped
    assert infos["car_0"]["state"][0] == pytest.approx(1.0 + 2.1 * 0.1)
    assert infos["car_1"]["state"][0] == pytest.approx(1.0 - 2.1 * 0.1)


def test_bad_reset_options_raise_and_contact_start_is_opt_in():
    env = parallel_env(track="straight")
    ok = frenet_state("straight", 1.0, 5.0)
    with pytest.raises(ValueError, match="missing"):
        env.reset(options={"initial_states": {"car_0": ok}})
    with pytest.raises(ValueError, match="shape"):
        env.reset(options={"initial_states": {"car_0": ok, "car_1": [1.0, 0.0]}})
    with pytest.raises(ValueError, match="finite"):
        env.reset(options={"initial_states": {"car_0": ok, "car_1": [np.nan, 0, 2, 0]}})
    with pytest.raises(ValueError, match="off the track"):
        env.reset(options={"initial_states": {"car_0": ok, "car_1": [1.0, 0.0, 2.0, 0.45]}})
    with pytest.raises(ValueError, match="Frenet pose"):
        env.reset(options={"initial_states": {"car_0": ok, "car_1": [1.0, 0.0, 2.0, 0.0, 2.0, 0.3]}})
    with pytest.raises(ValueError, match="speed"):
        env.reset(options={"initial_states": {"car_0": ok, "car_1": [5.0, 0.0, 2.0, 0.0]}})
    with pytest.raises(ValueError, match="unknown scenario"):
        env.reset(options={"scenario": "rolling"})
    with pytest.raises(ValueError, match="2 cars"):
        parallel_env(n_cars=3).reset(options={"scenario": "paper_mc"})
    touching = {"car_0": ok, "car_1": frenet_state("straight", 1.0, 5.2)}
    with pytest.raises(ValueError, match="allow_contact"):
        env.reset(options={"initial_states": touching})
    with pytest.warns(UserWarning, match="unknown_key"):
        _, infos = env.reset(options={"initial_states": touching, "allow_contact": True, "unknown_key": 1})
    assert infos["car_0"]["contact_with"] == ("car_1",)
    _, _, terms, _, _ = env.step({"car_0": [0.0, 0.0], "car_1": [0.0, 0.0]})
    assert terms == {"car_0": True, "car_1": True}


def test_bad_constructor_arguments():
    with pytest.raises(ValueError, match="available"):
        parallel_env(track="monza")
    with pytest.raises(ValueError, match="n_cars"):
        parallel_env(n_cars=0)
    with pytest.raises(ValueError, match="render_mode"):
        parallel_env(render_mode="ascii")
    with pytest.raises(ValueError, match="v_max"):
        parallel_env(v_max=[3.0, 2.0, 1.0])
    with pytest.raises(ValueError, match="vehicle_params"):
        parallel_env(vehicle_params=[VehicleParams()])
    with pytest.raises(KeyError):
        parallel_env().observation_space("car_9")
