"""Kinematic bicycle: closed forms, numpy/CasADi agreement, Frenet/global consistency, clipping, bad input."""
import casadi as ca
import numpy as np
import pytest

from gne_racing_env.racing import Vehicle, VehicleParams, make_track, vehicle_derivative
from gne_racing_env.games.jit import compiler_available
from gne_racing_env.racing.vehicle import rk4


def start_state(track, v, s, e_y=0.0, e_psi=0.0):
    X, Y, _ = track.frenet_to_global(s, e_y)
    return np.array([v, e_psi, s, e_y, float(X), float(Y)])


def test_straight_line_constant_acceleration_closed_form():
    track = make_track("straight")
    car = Vehicle(track, VehicleParams(v_max=10.0))
    x = start_state(track, v=0.5, s=1.0, e_y=0.2)
    a = 1.3
    for k in range(1, 21):
        x = car.step(x, [a, 0.0])
        t = 0.1 * k
        np.testing.assert_allclose(x, [0.5 + a * t, 0.0, 1.0 + 0.5 * t + a * t * t / 2, 0.2,
                                       1.0 + 0.5 * t + a * t * t / 2, 0.2], atol=1e-12)


def test_constant_steering_traces_radius_lr_over_sin_beta():
    """Global heading rate v sin(beta)/l_r at speed v: path radius R = l_r / sin(beta)."""
    params = VehicleParams()
    track = make_track("straight")
    car = Vehicle(track, params)
    delta = 0.3
    beta = np.arctan(params.l_r / (params.l_f + params.l_r) * np.tan(delta))
    radius = params.l_r / np.sin(beta)
    v = 2.0
    x = start_state(track, v=v, s=2.0)
    psi0 = beta  # direction of travel at t = 0 is theta + e_psi + beta = beta
    centre = x[4:6] + radius * np.array([-np.sin(psi0), np.cos(psi0)])
    path = [x[4:6]]
    n_steps = int(np.ceil(2 * np.pi * radius / v / car.dt))  # a full revolution
    for _ in range(n_steps):
        x = car.step(x, [0.0, delta])
        path.append(x[4:6])
    distances = np.hypot(*(np.array(path) - centre).T)
    np.testing.assert_allclose(distances, radius, rtol=1e-8)
    assert radius == pytest.approx(0.8505, abs=1e-4)  # by hand: 0.13 / sin(atan(tan(0.3) / 2))


def test_casadi_and_numpy_dynamics_agree():
    track = make_track("L")
    car = Vehicle(track)
    f = car.discrete_dynamics_casadi()
    rng = np.random.default_rng(2)
    for _ in range(50):
        s = rng.uniform(-5, 25)
        x = start_state(track, v=rng.uniform(0.5, 2.5), s=s, e_y=rng.uniform(-0.4, 0.4), e_psi=rng.uniform(-0.3, 0.3))
        u = rng.uniform([-1.5, -0.4], [1.5, 0.4])  # keeps v inside [0, v_max]: no clipping
        x_ca = np.asarray(f(x, u)).ravel()
        np.testing.assert_allclose(x_ca, car.step(x, u), atol=1e-12, rtol=0)
        np.testing.assert_allclose(x_ca, rk4(car.derivative, x, u, car.dt, car.substeps), atol=1e-12, rtol=0)
    xs, us = ca.SX.sym("x", 6), ca.SX.sym("u", 2)
    dx = ca.Function("dx", [xs, us], [vehicle_derivative(xs, us, track)])
    np.testing.assert_allclose(np.asarray(dx(x, u)).ravel(), vehicle_derivative(x, u, track), atol=1e-14)
    assert f.size_in(0) == (6, 1) and f.size_in(1) == (2, 1) and f.size_out(0) == (6, 1)
    assert car.discrete_dynamics_casadi(substeps=2)(x, u).shape == (6, 1)


def test_frenet_states_stay_consistent_with_global_position():
    """Integrating the Frenet equations and X, Y together keeps them on the same pose."""
    track = make_track("L")
    car = Vehicle(track)
    rng = np.random.default_rng(3)
    x = start_state(track, v=1.5, s=0.5)
    worst = 0.0
    for _ in range(140):  # 14 s: more than a lap
        # a simple lane keeper so the car stays on the track
        delta = np.clip(np.arctan(2 * 0.13 * track.kappa(x[2])) - 1.5 * x[3] - 1.2 * x[1], -0.436, 0.436)
        x = car.step(x, [rng.uniform(-0.5, 0.5), delta])
        X, Y, _ = track.frenet_to_global(x[2], x[3])
        worst = max(worst, float(np.hypot(X - x[4], Y - x[5])))
        assert abs(x[3]) < track.half_width
    assert x[2] > track.length  # s is unwrapped progress
    assert worst < 2e-3


def test_batched_step_matches_single_steps():
    track = make_track("curve")
    car = Vehicle(track)
    xs = np.stack([start_state(track, 1.0, 2.5, 0.1), start_state(track, 2.0, 4.0, -0.2, 0.1)])
    us = np.array([[0.5, 0.2], [-1.0, -0.1]])
    batched = car.step(xs, us)
    np.testing.assert_array_equal(batched[0], car.step(xs[0], us[0]))
    np.testing.assert_array_equal(batched[1], car.step(xs[1], us[1]))
    np.testing.assert_allclose(vehicle_derivative(xs, us, track)[1], vehicle_derivative(xs[1], us[1], track))


def test_speed_and_input_clipping():
    track = make_track("straight")
    car = Vehicle(track, VehicleParams(v_max=2.0))
    x = car.step(start_state(track, v=0.1, s=1.0), [-2.1, 0.0])  # would reach -0.11 m/s
    assert x[0] == 0.0
    assert 1.0 < x[2] < 1.0 + 0.1 * 0.1  # stopped, never reversed
    x = car.step(start_state(track, v=1.95, s=1.0), [2.1, 0.0])
    assert x[0] == 2.0
    np.testing.assert_array_equal(car.step(start_state(track, 1.0, 1.0), [50.0, 3.0]),
                                  car.step(start_state(track, 1.0, 1.0), [2.1, 0.436]))


def test_bad_input():
    track = make_track("L")
    car = Vehicle(track)
    with pytest.raises(ValueError, match="expected x"):
        car.step(np.zeros(5), np.zeros(2))
    with pytest.raises(ValueError, match="finite"):
        car.step(np.array([1, 0, 0, 0, 0, np.nan]), np.zeros(2))
    with pytest.raises(ValueError, match="last axis"):
        vehicle_derivative(np.zeros(4), np.zeros(2), track)
    with pytest.raises(ValueError, match="v_max"):
        VehicleParams(v_max=-1.0)
    with pytest.raises(ValueError, match="a_min"):
        VehicleParams(a_min=1.0)
    with pytest.raises(ValueError, match="finite"):
        VehicleParams(l_f=float("nan"))
    with pytest.raises(ValueError, match="substeps"):
        Vehicle(track, substeps=0)
    with pytest.raises(ValueError, match="dt"):
        Vehicle(track, dt=-0.1)
    with pytest.raises(ValueError, match="Track"):
        Vehicle("L")


def test_the_compiled_simulator_steps_as_the_virtual_machine(monkeypatch):
    rng = np.random.default_rng(0)
    track = make_track("L")
    compiled = Vehicle(track)
    compiled.step(start_state(track, 1.0, 0.5), np.zeros(2))    # (built at the first step)
    assert compiled._sim.is_a("External") == compiler_available()
    assert Vehicle(track).step(start_state(track, 1.0, 0.5), np.zeros(2)) is not None
    assert Vehicle(track)._simulator() is compiled._sim           # built once per process and geometry
    monkeypatch.setenv("GNE_RACING_JIT", "off")
    interpreted = Vehicle(track)
    interpreted._sim = interpreted._build_simulator()             # (the process's is the compiled one)
    assert not interpreted._sim.is_a("External")
    s = rng.uniform(0.0, track.length, 50)
    x = np.column_stack([rng.uniform(0, 3, 50), rng.uniform(-0.3, 0.3, 50), s, rng.uniform(-0.3, 0.3, 50),
                         np.zeros(50), np.zeros(50)])
    u = rng.uniform([-3, -0.5], [3, 0.5], (50, 2))              # beyond the input box too: clipped
    np.testing.assert_array_equal(compiled.step(x, u), interpreted.step(x, u))
