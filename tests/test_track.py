"""Track geometry: closure, Frenet round trips, CasADi/numpy agreement, boundaries, bad input."""
import casadi as ca
import numpy as np
import pytest

from gne_racing_env.racing import TRACK_NAMES, Track, make_track


@pytest.fixture(params=TRACK_NAMES)
def track(request):
    return make_track(request.param)


def test_builtin_names_and_kinds():
    assert set(TRACK_NAMES) == {"L", "straight", "curve"}
    assert make_track("L").closed and not make_track("straight").closed and not make_track("curve").closed
    assert make_track("L").width == 1.1 and make_track("straight").width == 1.0


def test_L_closes_within_1mm_and_360_degrees():
    t = make_track("L")
    assert t.length == pytest.approx(17.4614, abs=1e-9)
    gap = np.hypot(*(t.end_xy - t.xy_start[0]))
    assert gap < 1e-3
    assert np.degrees(t.end_theta) == pytest.approx(360.0, abs=0.01)
    x, y = t.centerline(np.array([0.0, t.length - 1e-12]))
    assert np.hypot(x[1] - x[0], y[1] - y[0]) < 1e-3


def test_curve_end_pose_closed_form():
    t = make_track("curve")  # 3 m straight, quarter left turn of radius 1 m, 5 m straight
    np.testing.assert_allclose(t.end_xy, [4.0, 6.0], atol=1e-12)
    assert t.end_theta == pytest.approx(np.pi / 2)
    x, y = t.centerline(3.0 + np.pi / 4)  # middle of the arc: centre (3, 1), angle -45 deg
    np.testing.assert_allclose([x, y], [3 + np.sin(np.pi / 4), 1 - np.cos(np.pi / 4)], atol=1e-12)


def test_auto_closed_detection_on_custom_tracks():
    assert Track([[2 * np.pi, 1.0]], 0.5).closed
    assert not Track([[np.pi, 1.0]], 0.5).closed
    assert not Track([[2 * np.pi, 1.0]], 0.5, closed=False).closed


def test_frenet_round_trip(track):
    rng = np.random.default_rng(1)
    n = 3000
    # Stay 1 cm clear of the seam of a loop: its 0.2 mm closure gap makes the seam ambiguous.
    s = rng.uniform(0.01, track.length - 0.01, n)
    e_y = rng.uniform(-track.half_width, track.half_width, n)
    e_psi = rng.uniform(-np.pi / 2, np.pi / 2, n)
    X, Y, psi = track.frenet_to_global(s, e_y, e_psi)
    s2, e_y2, e_psi2 = track.global_to_frenet(X, Y, psi)
    np.testing.assert_allclose(s2, s, atol=1e-6)
    np.testing.assert_allclose(e_y2, e_y, atol=1e-6)
    np.testing.assert_allclose(e_psi2, e_psi, atol=1e-6)
    X2, Y2, _ = track.frenet_to_global(s2, e_y2)
    np.testing.assert_allclose(np.hypot(X2 - X, Y2 - Y), 0.0, atol=1e-6)


def test_wrapping_on_the_loop():
    t = make_track("L")
    s = np.linspace(0.05, t.length - 0.05, 200)
    np.testing.assert_array_equal(t.kappa(s + t.length), t.kappa(s))
    np.testing.assert_allclose(t.heading(s - 2 * t.length), t.heading(s), atol=1e-9)
    np.testing.assert_allclose(np.column_stack(t.centerline(s + 3 * t.length)), np.column_stack(t.centerline(s)),
                               atol=1e-9)
    assert t.wrap(t.length + 1.5) == pytest.approx(1.5)
    assert make_track("straight").wrap(12.5) == 12.5
    # the signed gap: shortest on the loop, in [-L/2, L/2); element-wise on arrays, as on floats
    assert t.signed_gap(0.5, t.length - 0.5) == pytest.approx(1.0) and isinstance(t.signed_gap(0.5, 1.0), float)
    assert t.signed_gap(t.length - 0.5, 0.5) == pytest.approx(-1.0)
    gaps = t.signed_gap(1.0, s + 2 * t.length)
    np.testing.assert_array_equal(gaps, [t.signed_gap(1.0, b + 2 * t.length) for b in s])
    assert gaps.min() >= -t.length / 2 and gaps.max() < t.length / 2
    assert make_track("straight").signed_gap(1.0, np.array([3.0, -1.0])).tolist() == [-2.0, 2.0]


def test_kappa_values_and_heading_is_centerline_tangent(track):
    mids = track.s_start + track.segments[:, 0] / 2
    np.testing.assert_allclose(track.kappa(mids), [1 / r if r else 0.0 for r in track.segments[:, 1]])
    s = np.linspace(0.01, track.length - 0.01, 500)
    h = 1e-6
    xp, yp = track.centerline(s + h)
    xm, ym = track.centerline(s - h)
    theta = track.heading(s)
    np.testing.assert_allclose((xp - xm) / (2 * h), np.cos(theta), atol=1e-6)
    np.testing.assert_allclose((yp - ym) / (2 * h), np.sin(theta), atol=1e-6)


def test_open_tracks_extend_by_tangent_straights():
    t = make_track("straight")
    assert t.kappa(-1.0) == 0.0 and t.kappa(11.0) == 0.0
    s, e_y, _ = t.global_to_frenet(np.array([12.0, -1.0]), np.array([0.2, -0.1]))
    np.testing.assert_allclose(s, [12.0, -1.0])
    np.testing.assert_allclose(e_y, [0.2, -0.1])
    c = make_track("curve")
    x, y = c.centerline(c.length + 2.0)
    np.testing.assert_allclose([x, y], [4.0, 8.0], atol=1e-12)


def test_casadi_twins_match_numpy(track):
    S = ca.SX.sym("s")
    f = ca.Function("f", [S], [track.kappa_casadi(S), track.heading_casadi(S), *track.centerline_casadi(S)])
    s = np.linspace(-2.0, 2 * track.length + 2.0, 601)
    out = np.column_stack([np.asarray(o).ravel() for o in f.map(len(s))(s)])
    x, y = track.centerline(s)
    np.testing.assert_allclose(out[:, 0], track.kappa(s), atol=1e-12)
    np.testing.assert_allclose(out[:, 1], track.heading(s), atol=1e-9)
    np.testing.assert_allclose(out[:, 2], x, atol=1e-9)
    np.testing.assert_allclose(out[:, 3], y, atol=1e-9)


def test_scalar_fast_path_matches_vectorized(track):
    for s in np.linspace(-1.0, 1.5 * track.length, 97):
        kappa, theta = track.kappa_theta_scalar(float(s))
        assert kappa == track.kappa(s)
        assert theta == pytest.approx(float(track.heading(s)), abs=1e-12)


def test_boundaries_lie_at_half_width(track):
    left, right = track.boundaries(ds=0.05)
    assert left.shape == right.shape and left.shape[1] == 2
    assert np.max(np.hypot(*np.diff(left, axis=0).T)) <= 0.05 * (1 + track.half_width * np.max(np.abs(track.kappa_seg))) + 1e-12
    np.testing.assert_allclose(np.hypot(*(left - right).T), track.width, atol=1e-12)
    _, e_y_left, _ = track.global_to_frenet(left[1:-1, 0], left[1:-1, 1])
    _, e_y_right, _ = track.global_to_frenet(right[1:-1, 0], right[1:-1, 1])
    np.testing.assert_allclose(e_y_left, track.half_width, atol=1e-9)
    np.testing.assert_allclose(e_y_right, -track.half_width, atol=1e-9)


def test_bad_input():
    with pytest.raises(ValueError, match="available: L, straight, curve"):
        make_track("oval")
    with pytest.raises(ValueError, match="unknown track option"):
        make_track("L", radius=3)
    with pytest.raises(ValueError, match="lengths must be positive"):
        Track([[1.0, 0.0], [-1.0, 0.0]], 1.0)
    with pytest.raises(ValueError, match="half width"):
        Track([[1.0, 0.4]], 1.0)
    with pytest.raises(ValueError, match="width"):
        Track([[1.0, 0.0]], 0.0)
    with pytest.raises(ValueError, match="finite"):
        Track([[np.nan, 0.0]], 1.0)
    with pytest.raises(ValueError, match="pairs"):
        Track([1.0, 0.0], 1.0)
    with pytest.raises(ValueError, match="closed=True"):
        Track([[np.pi, 1.0]], 0.5, closed=True)
    with pytest.raises(ValueError, match="ds"):
        make_track("L").boundaries(ds=0)
