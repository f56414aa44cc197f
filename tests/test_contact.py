"""pymunk contact model: overlapping vs 1 cm apart, boundaries, presence, and the bump response."""
import numpy as np
import pytest

from gne_racing_env.racing.contact import ContactModel, bump
from gne_racing_env.racing import Track, make_track
from gne_racing_env.racing.scenarios import _detect, cars_in_contact, start_is_clear
from gne_racing_env.racing.vehicle import VehicleParams

LENGTH, WIDTH = 0.37, 0.195


@pytest.fixture(scope="module")
def straight():
    return make_track("straight")


@pytest.fixture()
def model(straight):
    return ContactModel(straight, [(LENGTH, WIDTH)] * 2)


@pytest.mark.parametrize("psi", [0.0, 0.7, -2.0])
def test_overlap_detected_and_1cm_gap_not(psi):
    wide = Track([[10.0, 0.0]], width=4.0)
    model = ContactModel(wide, [(LENGTH, WIDTH)] * 2)
    ahead = np.array([np.cos(psi), np.sin(psi)])
    for gap, touching in [(-0.01, True), (0.01, False), (-0.2, True), (0.3, False), (0.001, False)]:
        centres = np.array([5.0, 0.0]) + np.outer([0.0, LENGTH + gap], ahead)  # nose to tail
        model.set_poses(centres[:, 0], centres[:, 1], [psi, psi])
        contacts, touches = model.detect([0, 1])
        assert bool(contacts) == touching, gap
        assert not touches.any()
        if gap == -0.01:
            (c,) = contacts
            assert (c.i, c.j) == (0, 1)
            np.testing.assert_allclose(c.normal, ahead, atol=1e-9)  # from car 0 towards car 1
            assert c.depth == pytest.approx(0.01, abs=1e-9)


def test_side_by_side_1cm_apart_is_clear(model):
    model.set_poses([3.0, 3.0], [0.0, WIDTH + 0.01], [0.0, 0.0])
    assert model.detect([0, 1])[0] == []
    model.set_poses([3.0, 3.0], [0.0, WIDTH - 0.01], [0.0, 0.0])
    assert len(model.detect([0, 1])[0]) == 1


def test_boundary_contact(model, straight):
    H = straight.half_width
    model.set_poses([3.0, 6.0], [H - WIDTH / 2 - 0.01, -H + WIDTH / 2 - 0.01], [0.0, 0.0])
    contacts, touches = model.detect([0, 1])
    assert contacts == [] and touches.tolist() == [False, True]
    # rotated so a corner crosses the left boundary
    model.set_poses([3.0, 6.0], [H - 0.15, 0.0], [np.pi / 2, 0.0])
    assert model.detect([0])[1].tolist() == [True, False]


def test_absent_cars_touch_nothing(model):
    model.set_poses([3.0, 3.1], [0.0, 0.0], [0.0, 0.0])
    model.set_present(1, False)
    assert model.detect([0])[0] == []
    model.set_present(1, True)
    assert len(model.detect([0])[0]) == 1


def test_bump_separates_and_exchanges_momentum(straight):
    # car 0 at 2 m/s rear-ends car 1 at 1 m/s, 2 cm overlap
    states = np.array([[2.0, 0.0, 3.0, 0.0, 3.0, 0.0],
                       [1.0, 0.0, 3.0 + LENGTH - 0.02, 0.0, 3.0 + LENGTH - 0.02, 0.0]])
    model = ContactModel(straight, [(LENGTH, WIDTH)] * 2)
    model.set_poses(states[:, 4], states[:, 5], [0.0, 0.0])
    contacts, _ = model.detect([0, 1])
    out = bump(states, contacts, straight, v_max=3.0, restitution=0.5, margin=1e-3)
    # equal masses, e = 0.5: v0' = 1.5 - 0.5 * 0.5 = 1.25, v1' = 1.5 + 0.25 = 1.75
    np.testing.assert_allclose(out[:, 0], [1.25, 1.75])
    np.testing.assert_allclose(out[:, 4], [3.0 - 0.011, 3.0 + LENGTH - 0.02 + 0.011])
    np.testing.assert_allclose(out[:, 2], out[:, 4])  # Frenet s follows X on the straight
    model.set_poses(out[:, 4], out[:, 5], [0.0, 0.0])
    assert model.detect([0, 1])[0] == []
    assert (out[1, 4] - out[0, 4]) - LENGTH == pytest.approx(0.002)  # 2 x margin apart
    # total momentum is conserved
    assert out[:, 0].sum() == pytest.approx(3.0)


def test_bump_keeps_unwrapped_progress_on_loop():
    track = make_track("L")
    s0 = 2 * track.length + 1.0  # two laps done
    X, Y, _ = track.frenet_to_global(np.array([s0, s0 + LENGTH - 0.03]), 0.0)
    states = np.column_stack([[2.0, 1.0], [0.0, 0.0], [s0, s0 + LENGTH - 0.03], [0.0, 0.0], X, Y])
    model = ContactModel(track, [(LENGTH, WIDTH)] * 2)
    model.set_poses(X, Y, track.heading(states[:, 2]))
    out = bump(states, model.detect([0, 1])[0], track, v_max=3.0)
    assert out[0, 2] == pytest.approx(s0 - 0.016, abs=1e-9)
    assert out[1, 2] == pytest.approx(s0 + LENGTH - 0.03 + 0.016, abs=1e-9)


def test_start_is_clear(straight):
    def state(s, e_y):
        return [1.0, 0.0, s, e_y, s, e_y]
    assert start_is_clear(straight, [state(2.0, 0.0), state(2.0 + LENGTH + 0.01, 0.0)])
    assert not start_is_clear(straight, [state(2.0, 0.0), state(2.0 + LENGTH - 0.01, 0.0)])
    assert not start_is_clear(straight, [state(2.0, 0.45), state(5.0, 0.0)])  # body over the edge


def test_cars_in_contact_skips_pymunk_only_where_the_boxes_cannot_touch():
    """The circumscribed-circle pre-check agrees with the pymunk boxes on 2,000 random poses,
    most of them within a car length (where only the boxes decide)."""
    track = make_track("L")
    params = VehicleParams()
    rng = np.random.default_rng(0)
    touching = 0
    for _ in range(2000):
        s, e_y = rng.uniform(0, track.length), rng.uniform(-0.3, 0.3)
        ds, dy = rng.uniform(-0.6, 0.6), rng.uniform(-0.5, 0.5)
        rows = []
        for si, yi, psi in ((s, e_y, rng.uniform(-0.5, 0.5)), (s + ds, e_y + dy, rng.uniform(-0.5, 0.5))):
            X, Y, _ = track.frenet_to_global(si, yi)
            rows.append([1.0, psi, si, yi, float(X), float(Y)])
        expected = bool(_detect(track, rows, [params, params])[1])
        assert cars_in_contact(track, rows, params) == expected
        touching += expected
    assert 100 < touching < 1900
