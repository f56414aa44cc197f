"""Rendering: pixel colours where cars, track and plans are, plans used once, GIF round trip, bad input."""
import importlib.util

import gymnasium
import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")

from gne_racing_env import parallel_env  # noqa: E402
from gne_racing_env.envs import save_episode  # noqa: E402
from gne_racing_env.envs.palette import CAR_COLORS  # noqa: E402
from gne_racing_env.envs.rendering import BACKGROUND, SURFACE, Renderer  # noqa: E402
from gne_racing_env.racing import make_track  # noqa: E402


def pixel(frame, renderer, xy):
    col, row = np.round(renderer.to_pixels(np.asarray(xy, dtype=float))).astype(int)
    return tuple(int(c) for c in frame[row, col])


@pytest.fixture()
def race():
    env = parallel_env(track="L", render_mode="rgb_array")
    env.reset()
    return env


def test_frame_shows_cars_track_and_background(race):
    frame = race.render()
    r = race._renderer
    assert frame.dtype == np.uint8 and frame.shape == (r.size[1], r.size[0], 3)
    track = race.track
    for i, (agent, state) in enumerate(race.states.items()):
        assert pixel(frame, r, state[4:6]) == CAR_COLORS[i], agent
    X, Y, _ = track.frenet_to_global(8.0, track.half_width / 2)  # on the asphalt, no car near
    assert pixel(frame, r, [X, Y]) == SURFACE
    X, Y, _ = track.frenet_to_global(8.0, track.half_width + 0.2)  # beside the track
    assert pixel(frame, r, [X, Y]) == BACKGROUND


def test_pixel_mapping_scale_and_orientation():
    r = Renderer(make_track("straight"), width_px=500)
    a, b, c = r.to_pixels(np.array([[1.0, 0.0], [3.0, 0.0], [1.0, 0.5]]))
    assert b[0] - a[0] == pytest.approx(2.0 * r.scale) and b[1] == pytest.approx(a[1])
    assert c[1] == pytest.approx(a[1] - 0.5 * r.scale)  # +Y is up on screen
    assert r.size[0] == 500 and r.size[1] == 100  # aspect clipped to width / 5


def test_plan_overlay_is_drawn_once(race):
    track = race.track
    s = np.linspace(6.0, 8.0, 15)
    X, Y, _ = track.frenet_to_global(s, 0.25)
    race.set_plan("car_1", np.column_stack([X, Y]))
    r = Renderer(track)
    with_plan = race.render()
    middle = [X[7], Y[7]]
    assert pixel(with_plan, r, middle) == CAR_COLORS[1]
    assert pixel(race.render(), r, middle) == SURFACE  # used for one frame only
    race.set_plan("car_1", np.column_stack([X, Y]))
    race.set_plan("car_1", None)
    assert pixel(race.render(), r, middle) == SURFACE


def test_gif_round_trip(tmp_path, race):
    import imageio.v3 as iio

    frames = []
    for _ in range(4):
        race.step({a: [1.0, 0.1] for a in race.agents})
        frames.append(race.render())
    path = save_episode(frames, tmp_path / "race.gif", fps=5)
    back = iio.imread(path, index=None)
    assert back.shape[0] == 4 and back.shape[1:3] == frames[0].shape[:2]
    np.testing.assert_array_equal(back[..., :3], np.stack(frames))  # few colours: the palette is exact
    assert iio.immeta(path, index=0)["duration"] == 200  # ms per frame at 5 fps


def test_save_episode_bad_input(tmp_path, race):
    frame = race.render()
    with pytest.raises(ValueError, match="no frames"):
        save_episode([], tmp_path / "x.gif")
    with pytest.raises(ValueError, match="extension"):
        save_episode([frame], tmp_path / "x.avi")
    with pytest.raises(ValueError, match="one shape"):
        save_episode([frame, frame[:10]], tmp_path / "x.gif")
    with pytest.raises(ValueError, match="fps"):
        save_episode([frame], tmp_path / "x.gif", fps=0)
    if importlib.util.find_spec("imageio_ffmpeg") is None:
        with pytest.raises(ValueError, match="imageio-ffmpeg"):
            save_episode([frame], tmp_path / "x.mp4")


def test_human_mode_draws_a_window_and_closes():
    import matplotlib.pyplot as plt

    env = parallel_env(track="curve", render_mode="human")
    before = len(plt.get_fignums())
    env.reset()  # human mode renders on reset and step
    env.step({a: [0.5, 0.0] for a in env.agents})
    assert env.render() is None and len(plt.get_fignums()) == before + 1
    env.close()
    assert len(plt.get_fignums()) == before


def test_render_without_mode_and_bad_plans(race):
    env = parallel_env(track="L")
    env.reset()
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None
    with pytest.raises(KeyError, match="unknown agent"):
        race.set_plan("car_5", np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        race.set_plan("car_0", np.zeros((3, 3)))
    with pytest.raises(ValueError, match="finite"):
        race.set_plan("car_0", np.full((3, 2), np.nan))


def _box_rows(frame, color, cols=slice(0, 40)):
    """Rows of the frame whose left columns hold ``color`` (the caption box's height)."""
    return int(np.all(frame[:, cols] == color, axis=-1).any(axis=1).sum())


def test_labels_ego_ring_and_caption(race):
    from gne_racing_env.envs.rendering import HIGHLIGHT, TEXT, TEXT_BOX

    plain = race.render()
    race.set_label("car_0", "car_0 EGO: GNE-MPC, alpha 0.05", ego=True)
    race.set_label("car_1", "car_1: blind MPC")
    labelled = race.render()
    r = race._renderer
    x0, x1 = race.states["car_0"], race.states["car_1"]
    assert pixel(labelled, r, x0[4:6]) == CAR_COLORS[0] and pixel(labelled, r, x1[4:6]) == CAR_COLORS[1]
    # the ring, 6 cm outside car_0's box: white pixels ahead of its nose, none ahead of car_1's
    psi = race._psi(race._x)
    for i, x, ringed in ((0, x0, True), (1, x1, False)):
        ray = [x[4:6] + d * np.array([np.cos(psi[i]), np.sin(psi[i])]) for d in np.linspace(0.19, 0.3, 23)]
        assert any(pixel(labelled, r, p) == HIGHLIGHT for p in ray) is ringed
    for color in (CAR_COLORS[0], CAR_COLORS[1]):  # each label box has its car's colour as its border
        assert np.all(labelled == color, axis=-1).sum() > np.all(plain == color, axis=-1).sum() + 100
    assert _box_rows(labelled, TEXT_BOX) == _box_rows(plain, TEXT_BOX) > 0  # the time line alone
    race.set_caption("gap s_ego - s_opp = -1.00 m", "ego loses")
    captioned = race.render()
    assert _box_rows(captioned, TEXT_BOX) > 2 * _box_rows(plain, TEXT_BOX)
    assert np.all(captioned[:60, :200] == TEXT, axis=-1).sum() > np.all(plain[:60, :200] == TEXT, axis=-1).sum()
    race.set_label("car_0", None, ego=False)
    race.set_label("car_1", None)
    race.reset()  # the caption goes with the race
    np.testing.assert_array_equal(race.render(), plain)
    with pytest.raises(KeyError, match="unknown agent"):
        race.set_label("car_7", "x")


def test_recorded_race_labels_cars_and_ends_with_the_outcome():
    from agents import BlindMPCAgent
    from gne_racing_env.envs.rendering import TEXT_BOX
    from gne_racing_env.study.race import describe, make_race_env, outcome_text, run_race
    from gne_racing_env.racing.scenarios import sample_paper_mc

    env = make_race_env("L", render_mode="rgb_array", steps=3)
    agents = {a: BlindMPCAgent(a, track=env.track, vehicle_params=env.params) for a in env.possible_agents}
    result = run_race(env, agents, sample_paper_mc(env.track, np.random.default_rng(0)), steps=3, record=True)
    assert len(result.frames) == result.steps + 1 == 4
    heights = [_box_rows(f, TEXT_BOX) for f in result.frames]
    assert heights[0] == heights[1] == heights[2] < heights[3]  # time + gap, then + the outcome line
    assert describe("car_0", agents["car_0"]) == "car_0 EGO: blind MPC"
    assert outcome_text(False, True, False) == "ego loses (crash)"
    assert outcome_text(True, False, False, True) == "ego WINS (opponent off track)"
    from agents import GNEMPCAgent

    assert describe("car_1", GNEMPCAgent("car_1", alpha=0.2, game=agents["car_0"].game)) == "car_1: GNE-MPC, alpha 0.2"
    from agents import MetaAlphaAgent

    class Policy:  # always the action of alpha = 50, on the v0 observation
        observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (16,), np.float32)

        def predict(self, obs, deterministic=True):
            return np.array([1.0], np.float32), None

    meta = MetaAlphaAgent(agent_id="car_0", model=Policy(), game=agents["car_0"].game, steps=3)
    assert describe("car_0", meta) == "car_0 EGO: meta-policy GNE-MPC, alpha –"  # nothing picked yet
    meta.act(sample_paper_mc(env.track, np.random.default_rng(0)))
    assert describe("car_0", meta) == "car_0 EGO: meta-policy GNE-MPC, alpha 50"
