"""The kinematic bicycle in the Frenet frame of a track (``docs/racing.md``), numpy and CasADi from one definition.

State ``x = [v, e_psi, s, e_y, X, Y]``: speed (m/s), heading error to the centre line
(rad), arc length (m, may be unwrapped progress on loops), lateral offset (m, left
positive), global position (m). Input ``u = [a, delta]``: acceleration (m/s^2) and front
steering angle (rad, left positive)::

    beta   = atan(l_r / (l_f + l_r) * tan(delta))
    v'     = a
    s'     = v cos(e_psi + beta) / (1 - e_y kappa(s))
    e_y'   = v sin(e_psi + beta)
    e_psi' = v sin(beta) / l_r - kappa(s) s'
    X'     = v cos(theta(s) + e_psi + beta)
    Y'     = v sin(theta(s) + e_psi + beta)

:func:`vehicle_derivative` is the only place these equations are written; it runs on
numpy arrays (state on the last axis, any leading batch shape) and on CasADi symbols.
Time discretization is classic RK4 on ``dt / substeps`` with the input held (:func:`rk4`);
the simulator (:meth:`Vehicle.step`) evaluates that RK4, with inputs clipped to their
bounds and ``v`` clipped to ``[0, v_max]`` after every sub-step, as a CasADi SX function
called through a ``FunctionBuffer``: for two cars it is ~70x faster than the same RK4 on
numpy arrays, whose per-call overhead dominates at this size (``benchmarks/env_bench.py``).
"""
from __future__ import annotations

from contextlib import suppress
from dataclasses import dataclass, fields

import casadi as ca
import numpy as np

from ..checks import positive_int
from ..games.buffered import BufferedFunction
from ..games.jit import compile_functions, jit_mode
from .track import Track

__all__ = ["STATE_NAMES", "INPUT_NAMES", "VehicleParams", "vehicle_derivative", "rk4", "Vehicle"]

STATE_NAMES = ("v", "e_psi", "s", "e_y", "X", "Y")
INPUT_NAMES = ("a", "delta")
#: Closed-loop step (s) of the simulator, the env and the games' prediction: the paper's 0.1 s (10 Hz).
DT = 0.1
_CASADI_TYPES = (ca.SX, ca.MX, ca.DM)


@dataclass(frozen=True)
class VehicleParams:
    """Car parameters, SI units (BARC 1/10-scale car, ``docs/racing.md``).

    ``l_f``/``l_r``: centre of mass to front/rear axle (m); ``length``/``width``: body box for
    contact (m); ``a_min``/``a_max``: acceleration bounds (m/s^2); ``delta_max``: steering
    bound (rad, symmetric); ``v_max``: top speed (m/s), speeds are kept in ``[0, v_max]``.
    """

    l_f: float = 0.13
    l_r: float = 0.13
    length: float = 0.37
    width: float = 0.195
    a_min: float = -2.1
    a_max: float = 2.1
    delta_max: float = 0.436
    v_max: float = 3.0

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or not np.isfinite(value):
                raise ValueError(f"VehicleParams.{f.name} must be a finite number, got {value!r}")
        for name in ("l_f", "l_r", "length", "width", "a_max", "delta_max", "v_max"):
            if getattr(self, name) <= 0:
                raise ValueError(f"VehicleParams.{name} must be positive, got {getattr(self, name)}")
        if self.a_min >= 0:
            raise ValueError(f"VehicleParams.a_min must be negative, got {self.a_min}")
        if self.delta_max >= np.pi / 2:
            raise ValueError(f"VehicleParams.delta_max must be below pi/2, got {self.delta_max}")

    @property
    def input_low(self) -> np.ndarray:
        """Lower input bounds ``[a_min, -delta_max]``."""
        return np.array([self.a_min, -self.delta_max])

    @property
    def input_high(self) -> np.ndarray:
        """Upper input bounds ``[a_max, delta_max]``."""
        return np.array([self.a_max, self.delta_max])


def vehicle_derivative(x, u, track: Track, params: VehicleParams = VehicleParams()):
    """Time derivative of the state (units of the state per second).

    Args:
        x: state ``[v, e_psi, s, e_y, X, Y]``; a CasADi SX/MX/DM column, or a numpy array
            with the state on the last axis (shape ``(..., 6)``).
        u: input ``[a, delta]``, CasADi column or numpy ``(..., 2)``.
        track: supplies ``kappa(s)`` and ``theta(s)`` (their ``_casadi`` forms for symbols).
        params: the car's ``l_f`` and ``l_r``.

    Returns:
        ``x'`` of the same kind as ``x``: a ``(6, 1)`` CasADi column, or numpy ``(..., 6)``.
    """
    symbolic = isinstance(x, _CASADI_TYPES) or isinstance(u, _CASADI_TYPES)
    if symbolic:
        m, kappa_of, theta_of = ca, track.kappa_casadi, track.heading_casadi
        v, e_psi, s, e_y = x[0], x[1], x[2], x[3]
        a, delta = u[0], u[1]
    else:
        m, kappa_of, theta_of = np, track.kappa, track.heading
        x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
        if x.shape[-1:] != (6,) or u.shape[-1:] != (2,):
            raise ValueError(f"x must have 6 entries and u 2 on the last axis, got {x.shape} and {u.shape}")
        v, e_psi, s, e_y = x[..., 0], x[..., 1], x[..., 2], x[..., 3]
        a, delta = u[..., 0], u[..., 1]
    beta = m.arctan(params.l_r / (params.l_f + params.l_r) * m.tan(delta))
    kappa, theta = kappa_of(s), theta_of(s)
    s_dot = v * m.cos(e_psi + beta) / (1 - e_y * kappa)
    derivative = (a + 0 * v,
                  v * m.sin(beta) / params.l_r - kappa * s_dot,
                  s_dot,
                  v * m.sin(e_psi + beta),
                  v * m.cos(theta + e_psi + beta),
                  v * m.sin(theta + e_psi + beta))
    if symbolic:
        return ca.vertcat(*derivative)
    return np.stack(np.broadcast_arrays(*derivative), axis=-1)


def rk4(f, x, u, dt: float, substeps: int, after_substep=None):
    """Classic RK4 of ``x' = f(x, u)`` over ``dt`` (s) in ``substeps`` equal steps, ``u`` held.

    Works on anything supporting ``+`` and scalar ``*`` (numpy arrays, CasADi symbols);
    ``after_substep(x)`` (e.g. a speed clip) is applied after every sub-step.
    """
    h = dt / substeps
    for _ in range(substeps):
        k1 = f(x, u)
        k2 = f(x + (h / 2) * k1, u)
        k3 = f(x + (h / 2) * k2, u)
        k4 = f(x + h * k3, u)
        x = x + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
        if after_substep is not None:
            x = after_substep(x)
    return x


def _check_steps(dt, substeps):
    dt = float(dt)
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be a positive number of seconds, got {dt}")
    return dt, positive_int("substeps", substeps)


#: The simulator functions built so far in this process, by geometry (:meth:`Vehicle._simulator`).
_SIMULATORS: dict[tuple, ca.Function] = {}


class Vehicle:
    """A car model on a track: the simulator step and the CasADi prediction model.

    Args:
        track: the :class:`Track` the Frenet coordinates refer to.
        params: :class:`VehicleParams`.
        dt: step length (s). substeps: RK4 sub-steps per step.
    """

    def __init__(self, track: Track, params: VehicleParams = VehicleParams(), dt: float = DT, substeps: int = 10):
        if not isinstance(track, Track):
            raise ValueError(f"track must be a Track, got {type(track).__name__}")
        if not isinstance(params, VehicleParams):
            raise ValueError(f"params must be VehicleParams, got {type(params).__name__}")
        self.track, self.params = track, params
        self.dt, self.substeps = _check_steps(dt, substeps)
        self._limits = np.array([params.a_min, params.a_max, params.delta_max, params.v_max])
        self._batched: dict[int, BufferedFunction] = {}
        self._sim: ca.Function | None = None  # built at the first step (not needed for the prediction model)

    def __getstate__(self):
        """Pickle/deepcopy without the simulator (it holds C buffers); taken again at the first step."""
        return {k: v for k, v in self.__dict__.items() if k not in ("_sim", "_batched")}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._batched, self._sim = {}, None

    def derivative(self, x, u):
        """:func:`vehicle_derivative` with this car's track and parameters."""
        return vehicle_derivative(x, u, self.track, self.params)

    def _simulator(self) -> ca.Function:
        """:meth:`_build_simulator`'s function, built once per process for each geometry (building
        it takes ~0.3 s: an env or estimator made again reuses it)."""
        t = self.track
        key = (type(t).__name__, t.segments.tobytes(), t.width, t.closed, self.params, self.dt, self.substeps)
        sim = _SIMULATORS.get(key)
        if sim is None:
            sim = _SIMULATORS[key] = self._build_simulator()
        return sim

    def _build_simulator(self) -> ca.Function:
        """``sim(x[6], u[2], limits[4]) -> x_next``: RK4 with input and speed clipping.

        ``limits = [a_min, a_max, delta_max, v_max]`` is an input so that cars differing only
        in their limits (e.g. top speed) share one batched call. Compiled to C as
        :func:`~gne_racing_env.games.jit.jit_mode` says (the L track's, ~4,500 instructions:
        once per machine and geometry, ~2 s; then 4 us a car-step instead of 15 us, the same
        numbers bitwise), else CasADi's virtual machine.
        """
        x, u, lim = ca.SX.sym("x", 6), ca.SX.sym("u", 2), ca.SX.sym("limits", 4)
        u_clipped = ca.vertcat(ca.fmin(ca.fmax(u[0], lim[0]), lim[1]), ca.fmin(ca.fmax(u[1], -lim[2]), lim[2]))

        def clip_speed(z):
            return ca.vertcat(ca.fmin(ca.fmax(z[0], 0), lim[3]), z[1:])

        x_next = rk4(self.derivative, x, u_clipped, self.dt, self.substeps, clip_speed)
        # cse: the track lookups of kappa and theta share their wrap and comparisons (-22% ops)
        sim = ca.Function("vehicle_sim", [x, u, lim], [x_next], ["x", "u", "limits"], ["x_next"], {"cse": True})
        if jit_mode([sim]) == "now":
            with suppress(RuntimeError, OSError):  # no compiler, no cache: the virtual machine
                (sim,) = compile_functions([sim], "vehicle_sim")
        return sim

    def step_batch(self, x: np.ndarray, u: np.ndarray, limits: np.ndarray | None = None) -> np.ndarray:
        """Advance ``n`` cars of this geometry one step: ``x (n, 6)``, ``u (n, 2)``, ``limits (n, 4)``
        (``[a_min, a_max, delta_max, v_max]`` per car; default this vehicle's).

        No input validation (the env's hot path); use :meth:`step` otherwise. Evaluates the
        batched simulator through a CasADi ``FunctionBuffer`` bound to preallocated arrays
        (row-major ``(n, 6)`` is CasADi's column-major ``(6, n)``), which removes the call
        overhead of argument conversion.
        """
        n = x.shape[0]
        if limits is None:
            limits = np.broadcast_to(self._limits, (n, 4))
        slot = self._batched.get(n)
        if slot is None:
            if self._sim is None:
                self._sim = self._simulator()
            slot = self._batched[n] = BufferedFunction(self._sim.map(n), [(n, 6), (n, 2), (n, 4)], (n, 6))
        return slot(x, u, limits)

    def step(self, x, u) -> np.ndarray:
        """One simulator step of ``dt`` (s): state ``(6,)`` or ``(n, 6)``, input ``(2,)`` or ``(n, 2)``.

        Inputs are clipped to the parameters' bounds and the speed to ``[0, v_max]`` after
        every RK4 sub-step. Returns the next state(s) in the shape of ``x``.

        Raises:
            ValueError: wrong shapes or non-finite values.
        """
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        single = x.ndim == 1
        x2, u2 = np.atleast_2d(x), np.atleast_2d(u)
        if x2.ndim != 2 or x2.shape[1] != 6 or u2.ndim != 2 or u2.shape != (x2.shape[0], 2):
            raise ValueError(f"expected x (6,) or (n, 6) and u (2,) or (n, 2), got {x.shape} and {u.shape}")
        if not (np.all(np.isfinite(x2)) and np.all(np.isfinite(u2))):
            raise ValueError("state and input must be finite")
        out = self.step_batch(x2, u2)
        return out[0] if single else out

    def discrete_dynamics_casadi(self, substeps: int | None = None) -> ca.Function:
        """The prediction model ``f(x[6], u[2]) -> x_next`` as a CasADi SX Function.

        The same RK4 of the same derivative as :meth:`step`, over ``dt`` with ``substeps``
        sub-steps (default: this vehicle's), but without clipping: bounds belong to the
        optimization problem that uses the model.
        """
        _, substeps = _check_steps(self.dt, self.substeps if substeps is None else substeps)
        x, u = ca.SX.sym("x", 6), ca.SX.sym("u", 2)
        x_next = rk4(self.derivative, x, u, self.dt, substeps)
        return ca.Function("vehicle_dynamics", [x, u], [x_next], ["x", "u"], ["x_next"], {"cse": True})
