"""The paper's racing dynamic game (section VII) as a :class:`~gne_racing_env.games.GNEP`.

Player ``car_i`` chooses its inputs and predicted states over ``N`` steps of ``dt`` seconds
(:class:`~.horizon.CarHorizon`) and minimizes

    J_i = -s^i_N + mean_{j != i} s^j_N + beta/2 sum_k ||u^i_k||^2

(for two cars the opponents' mean is the opponent's ``s_N``: the paper's cost) subject to its
own dynamics (equalities), lane rows (private inequalities keeping the body on the track),
speed / input bounds (variable bounds), and the shared
collision-avoidance rows, one per pair of cars and step ``k = 1..N``::

    d_safe^2 - (X^i_k - X^j_k)^2 - (Y^i_k - Y^j_k)^2 <= 0

ordered pair by pair ``(0,1), (0,2), .., (1,2), ..`` and, within a pair, by ``k``. The
parameters are every car's current 6-state ``[v, e_psi, s, e_y, X, Y]`` (only the Frenet
part is used) and, through the GNEP, the factors; the MCP is built once per game, so new
states or factors rebuild nothing.

On a closed track the cars' ``s`` are unwrapped relative to ``car_0`` before solving
(the opponent's ``s`` moved by a multiple of the track length to within half a lap of
``car_0``), so progress differences and costs are meaningful across the start line.
"""
from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from itertools import combinations

import casadi as ca
import numpy as np

from ..games import GNEP, Solution, alpha_factors, factor_matrix
from ..games.gnep import COLD_DUAL
from ..games.solvers.base import Stage
from .horizon import LANE_ROWS, S, STAGE_SIZE, CarHorizon
from .track import Track
from .vehicle import VehicleParams

#: Dynamics rows (Frenet states) per step and car.
_ROWS_PER_STEP = 4


@dataclass(frozen=True)
class RacingSolution:
    """One solve of a :class:`RacingGame`.

    ``states[car]``: predicted 6-states ``(N+1, 6)`` (row 0 the given state, ``s`` unwrapped
    as solved, ``X, Y`` from the track); ``inputs[car]``: ``(N, 2)`` ``[a, delta]``;
    ``costs[car]``: ``J_i`` at the solution; ``solution``: the underlying GNEP
    :class:`~gne_racing_env.games.Solution` (multipliers, residual, status, MCP time);
    ``start_time``: seconds spent computing the start (the cold start's NLP), so that
    ``solve_time`` is the whole wall time of the solve.
    """

    solution: Solution
    states: dict[str, np.ndarray]
    inputs: dict[str, np.ndarray]
    costs: dict[str, float]
    start_time: float = 0.0

    @property
    def converged(self) -> bool:
        return self.solution.converged

    @property
    def status(self) -> str:
        return self.solution.status

    @property
    def residual(self) -> float:
        return self.solution.residual

    @property
    def solve_time(self) -> float:
        return self.start_time + self.solution.solve_time

    @property
    def iterations(self) -> int:
        return self.solution.iterations

    @property
    def stages(self) -> tuple:
        """Every stage of the solve (:class:`~gne_racing_env.games.solvers.base.Stage` s): the cold
        start's NLP (``"potential_nlp"``) when there was one, then the MCP solver's stages."""
        start = (Stage("potential_nlp", "start", 0, np.inf, self.start_time),) if self.start_time else ()
        return start + tuple(self.solution.stages)

    def positions(self, car: str) -> np.ndarray:
        """Predicted global positions ``(N+1, 2)`` (m) of ``car``."""
        return self.states[car][:, 4:6].copy()

    def min_distance(self) -> float:
        """Smallest predicted centre distance (m) between any two cars over ``k = 1..N``."""
        cars = list(self.states)
        d = [np.min(np.hypot(*(self.states[a][1:, 4:6] - self.states[b][1:, 4:6]).T))
             for a, b in combinations(cars, 2)]
        return float(min(d))


class RacingGame:
    """The racing dynamic game of ``n_cars`` cars on ``track``.

    Args:
        track: a :class:`Track`.
        n_cars: number of cars (players ``car_0 .. car_{n-1}``), at least 2.
        horizon: prediction steps ``N``; dt: step length (s); beta: input-effort weight.
        d_safe: minimal centre distance (m) between two cars (two discs of ``d_safe/2``).
        vehicle_params: one :class:`VehicleParams` for every car, or a sequence of one per
            car (e.g. different top speeds); default ``VehicleParams()``.
        substeps: RK4 sub-steps per step in the prediction model.
        lane_margin: clearance (m) the predicted car bodies keep from the track edges
            (default 0: the paper's game; closed-loop agents keep a margin, see :mod:`agents.base`).
        jit: compile the game's MCP to C (:class:`~gne_racing_env.games.mcp.ParametricMCP`;
            default ``None``: in the background, once per machine and configuration, ~40 s
            for two cars; the solves use CasADi's virtual machine until it is ready).
    """

    def __init__(self, track: Track, n_cars: int = 2, horizon: int = 10, dt: float = 0.1, beta: float = 0.1,
                 d_safe: float = 0.4, vehicle_params: VehicleParams | Sequence[VehicleParams] | None = None,
                 substeps: int = 1, lane_margin: float = 0.0, jit: bool | None = None):
        if not isinstance(track, Track):
            raise ValueError(f"track must be a Track, got {type(track).__name__}")
        if isinstance(n_cars, bool) or not isinstance(n_cars, (int, np.integer)) or n_cars < 2:
            raise ValueError(f"n_cars must be an integer >= 2, got {n_cars!r}")
        for name, value in (("beta", beta), ("d_safe", d_safe)):
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        self.track, self.n_cars = track, int(n_cars)
        self.horizon, self.dt, self.beta, self.d_safe = int(horizon), float(dt), float(beta), float(d_safe)
        self.vehicle_params = _params_per_car(vehicle_params, self.n_cars)
        self.players: tuple[str, ...] = tuple(f"car_{i}" for i in range(self.n_cars))
        self.cars = {name: CarHorizon(track, p, horizon, dt, substeps, lane_margin)
                     for name, p in zip(self.players, self.vehicle_params)}
        self.pairs = list(combinations(self.players, 2))
        self._potential = None
        self.gnep = self._build(jit)

    def _build(self, jit: bool | None) -> GNEP:
        game = GNEP(jit)
        z = {name: game.add_player(name, car.size) for name, car in self.cars.items()}
        x0 = {name: game.add_parameter(f"x0_{name}", 6) for name in self.players}
        for name, car in self.cars.items():
            game.add_equality(name, car.dynamics(z[name], x0[name]))
            game.add_constraint(name, car.lane_rows(z[name]))
            game.add_bounds(name, car.lb, car.ub)
        progress = {name: car.progress(z[name]) for name, car in self.cars.items()}
        for name, car in self.cars.items():
            rivals = sum(progress[o] for o in self.players if o != name) / (self.n_cars - 1)
            game.set_cost(name, -progress[name] + rivals + self.beta / 2 * car.effort(z[name]))
        game.add_shared_constraint(self._shared_rows(z))
        game.compiled()  # build the MCP now, once
        return game

    def _shared_rows(self, z: dict) -> ca.SX:
        """Collision rows ``d_safe^2 - ||p^i_k - p^j_k||^2`` per pair and step ``k = 1..N``."""
        pos = {name: car.positions(z[name]) for name, car in self.cars.items()}
        return ca.vertcat(*[self.d_safe ** 2 - ca.sumsqr(pi - pj)
                            for a, b in self.pairs for pi, pj in zip(pos[a], pos[b])])

    @property
    def mcp(self):
        """The game's :class:`~gne_racing_env.games.mcp.ParametricMCP` (built on first use):
        its ``compiled`` / ``compiling`` / ``wait_compiled()`` tell whether solves run in C."""
        return self.gnep.compiled().mcp

    # ------------------------------------------------------------------ inputs
    def factors(self, alpha: float) -> dict[str, float]:
        """Two-car factors from the paper's ``alpha`` (``A_car_0 = I``, ``A_car_1 = alpha I``).

        ``alpha`` is ``car_1``'s factor over ``car_0``'s: ``< 1`` makes ``car_1`` more aggressive.
        """
        return alpha_factors(alpha, self.players)

    def unwrap(self, states) -> dict[str, np.ndarray]:
        """Validated 6-states ``{car: (6,)}``; on closed tracks ``s`` within half a lap of ``car_0``'s.

        ``states``: a dict car -> state or a sequence of states in player order.
        Raises ``KeyError`` for missing/unknown cars, ``ValueError`` for bad shapes or non-finite values.
        """
        if not isinstance(states, Mapping):
            states = list(states)
            if len(states) != self.n_cars:
                raise ValueError(f"expected {self.n_cars} states, got {len(states)}")
            states = dict(zip(self.players, states))
        unknown = set(states) - set(self.players)
        if unknown:
            raise KeyError(f"unknown cars {sorted(unknown)}; the game has {list(self.players)}")
        out = {}
        for name in self.players:
            if name not in states:
                raise KeyError(f"missing the state of {name!r}")
            x = np.asarray(states[name], dtype=float).reshape(-1)
            if x.shape != (6,) or not np.all(np.isfinite(x)):
                raise ValueError(f"state of {name!r} must be 6 finite numbers [v, e_psi, s, e_y, X, Y], got {states[name]!r}")
            out[name] = x.copy()
        if self.track.closed:
            L, ref = self.track.length, out[self.players[0]][2]
            for name in self.players[1:]:
                out[name][2] = ref + (out[name][2] - ref + L / 2) % L - L / 2
        return out

    # ------------------------------------------------------------------ starts
    def lane_keeping_start(self, states) -> Solution:
        """Every car's lane-keeping rollout at constant speed; ``mu = 0``, ``lambda = sigma = COLD_DUAL``.

        Returned as a :class:`Solution` so that the primal guess is used as given (a dict
        guess would be re-centred inside its bounds by a cold interior-point start).
        """
        x0 = self.unwrap(states)
        return self._guess({name: car.lane_keeping_rollout(x0[name]) for name, car in self.cars.items()},
                           {name: np.zeros(car.horizon * _ROWS_PER_STEP) for name, car in self.cars.items()},
                           {name: np.full(car.horizon * LANE_ROWS, COLD_DUAL) for name, car in self.cars.items()},
                           np.full(self.gnep.n_shared, COLD_DUAL))

    def cold_start(self, states, factors=None, primal: Solution | None = None) -> Solution:
        """A start for :meth:`solve` when no previous solution exists: the weighted-potential point.

        The game is a weighted potential game: ``J_i = phi_i(x^i) + (terms without x^i)`` with
        ``phi_i = -s^i_N + beta/2 sum ||u^i||^2``. With one scalar factor ``a_i`` per car, the
        KKT conditions of ``min sum_i phi_i / a_i`` subject to every car's constraints and the
        collision rows are player ``i``'s KKT conditions divided by ``a_i``, with
        ``(mu_i, lambda_i) = a_i (nu_i, eta_i)`` (the NLP's multipliers of car ``i``'s rows)
        and the common ``sigma`` equal to the NLP's collision multipliers. So that NLP (IPOPT,
        from the lane-keeping rollouts) yields a primal-dual point at or next to an equilibrium
        of exactly these factors, and the MCP solver only polishes it. Falls back to
        :meth:`lane_keeping_start` for per-row factors or when IPOPT fails. ``primal``: where
        IPOPT starts (e.g. :meth:`shift` of the previous solution; default the lane-keeping
        rollouts).
        """
        x0 = self.unwrap(states)
        a = factor_matrix(factors, self.players, self.gnep.n_shared)
        if not np.allclose(a, a[:, :1]):
            return self.lane_keeping_start(x0)
        nlp = self._potential_nlp()
        p = np.concatenate([x0[name] for name in self.players] + [a[:, 0]])
        start = self.lane_keeping_start(x0) if primal is None else primal
        r = nlp["solver"](x0=np.concatenate([start.x[name] for name in self.players]), p=p, lbx=nlp["lbx"],
                          ubx=nlp["ubx"], lbg=nlp["lbg"], ubg=nlp["ubg"])
        if not nlp["solver"].stats()["success"]:
            return self.lane_keeping_start(x0)
        x, lam = np.asarray(r["x"]).reshape(-1), np.asarray(r["lam_g"]).reshape(-1)
        sizes = [car.size for car in self.cars.values()]
        eq = [car.horizon * _ROWS_PER_STEP for car in self.cars.values()]
        ineq = [car.horizon * LANE_ROWS for car in self.cars.values()]
        xs = np.split(x, np.cumsum(sizes)[:-1])
        mus = np.split(lam[:sum(eq)], np.cumsum(eq)[:-1])
        lams = np.split(np.maximum(lam[sum(eq):sum(eq) + sum(ineq)], 0.0), np.cumsum(ineq)[:-1])
        return self._guess({name: xs[i] for i, name in enumerate(self.players)},
                           {name: a[i, 0] * mus[i] for i, name in enumerate(self.players)},
                           {name: a[i, 0] * lams[i] for i, name in enumerate(self.players)},
                           np.maximum(lam[sum(eq) + sum(ineq):], 0.0))

    def _potential_nlp(self) -> dict:
        """The weighted-potential NLP of :meth:`cold_start`, built once (IPOPT via CasADi)."""
        if self._potential is not None:
            return self._potential
        c = self.gnep.compiled()
        weights = ca.SX.sym("factors", self.n_cars)
        z = {name: self.gnep.variables(name) for name in self.players}
        objective = sum((-car.progress(z[name]) + self.beta / 2 * car.effort(z[name])) / weights[i]
                        for i, (name, car) in enumerate(self.cars.items()))
        x0 = [self.gnep.parameter(f"x0_{name}") for name in self.players]
        h = ca.vertcat(*[car.dynamics(z[name], x0[i]) for i, (name, car) in enumerate(self.cars.items())])
        g = ca.vertcat(*[car.lane_rows(z[name]) for name, car in self.cars.items()], self._shared_rows(z))
        nlp = {"x": c.x_sym, "p": ca.vertcat(*x0, weights), "f": objective, "g": ca.vertcat(h, g)}
        # IPOPT only starts the MCP solver, whose Newton steps converge fast from near a solution:
        # tol 1e-4 and the adaptive barrier update cut its iterations from 16 to 11 (median, L
        # track) for 1-4 more MCP iterations, ~10-20% less CPU per cold solve
        opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-4,
                "ipopt.mu_strategy": "adaptive", "ipopt.max_iter": 200}
        self._potential = {
            "solver": ca.nlpsol("racing_potential", "ipopt", nlp, opts),
            "lbx": np.concatenate([car.lb for car in self.cars.values()]),
            "ubx": np.concatenate([car.ub for car in self.cars.values()]),
            "lbg": np.concatenate([np.zeros(h.numel()), np.full(g.numel(), -np.inf)]),
            "ubg": np.zeros(h.numel() + g.numel()),
        }
        return self._potential

    def shift(self, previous: RacingSolution, states) -> Solution:
        """Warm start one step later: ``previous`` shifted by a step (primal and dual).

        Primal: :meth:`CarHorizon.shift` (a lane-keeping stage appended), with ``s`` moved by
        the multiple of the track length that matches the new (unwrapped) states. Duals:
        every per-step block shifted and its last entry repeated.
        """
        x0 = self.unwrap(states)
        sol, N = previous.solution, self.horizon
        x, mu, lam = {}, {}, {}
        for name, car in self.cars.items():
            z = car.shift(sol.x[name])
            if self.track.closed:
                L = self.track.length
                z[S::STAGE_SIZE] += L * np.round((x0[name][2] - sol.x[name][S]) / L)
            x[name] = z
            mu[name] = _shift_blocks(sol.equality_multipliers[name], _ROWS_PER_STEP)
            lam[name] = _shift_blocks(sol.inequality_multipliers[name], LANE_ROWS)
        sigma = np.concatenate([_shift_blocks(sol.sigma[p * N:(p + 1) * N], 1) for p in range(len(self.pairs))])
        return self._guess(x, mu, lam, sigma)

    def _guess(self, x, mu, lam, sigma) -> Solution:
        return Solution(x=x, sigma=sigma, multipliers={}, equality_multipliers=mu, inequality_multipliers=lam,
                        factors={}, params={}, converged=False, status="guess", residual=np.inf, iterations=0,
                        solve_time=0.0, method="guess")

    # ------------------------------------------------------------------ solving
    def solve(self, states, *, alpha: float | None = None, factors=None, initial_guess: Solution | None = None,
              method: str = "auto", tol: float = 1e-6, max_iter: int | None = None,
              time_limit: float | None = None, **options) -> RacingSolution:
        """Solve the game from the cars' current ``states``.

        Give either ``alpha`` (two cars, see :meth:`factors`) or ``factors`` (a GNEP factor
        specification; default normalized). ``initial_guess``: a :class:`Solution` from
        :meth:`cold_start` (default) or :meth:`shift`, or a previous ``RacingSolution``'s
        ``solution`` (continuation in the factors). ``tol``: MCP natural residual (inf-norm).
        Further ``options`` go to the MCP solver (:meth:`GNEP.solve`).
        A failed solve comes back with ``converged=False`` and a ``status``.
        """
        if alpha is not None and factors is not None:
            raise ValueError("give alpha or factors, not both")
        if alpha is not None:
            factors = self.factors(alpha)
        x0 = self.unwrap(states)
        start_time, guess = 0.0, initial_guess
        if guess is None:
            start = time.perf_counter()
            guess = self.cold_start(x0, factors)
            start_time = time.perf_counter() - start
        params = {f"x0_{name}": x0[name] for name in self.players}
        sol = self.gnep.solve(factors=factors, params=params, initial_guess=guess, method=method, tol=tol,
                              max_iter=max_iter, time_limit=time_limit, **options)
        return self.result(sol, start_time)

    def result(self, sol: Solution, start_time: float = 0.0) -> RacingSolution:
        """A GNEP :class:`Solution` of this game as a :class:`RacingSolution` (trajectories, costs)."""
        states, inputs = {}, {}
        for name, car in self.cars.items():
            states[name], inputs[name] = car.trajectory(sol.x[name], sol.params[f"x0_{name}"])
        return RacingSolution(sol, states, inputs, self.gnep.costs(sol), start_time)

    def verify(self, solution: RacingSolution, tol: float = 1e-6):
        """Best-response certificate of a solution (see :meth:`GNEP.verify`)."""
        return self.gnep.verify(solution.solution, tol=tol)


def _params_per_car(vehicle_params, n: int) -> list[VehicleParams]:
    if vehicle_params is None:
        return [VehicleParams()] * n
    if isinstance(vehicle_params, VehicleParams):
        return [vehicle_params] * n
    params = list(vehicle_params)
    if len(params) != n or not all(isinstance(p, VehicleParams) for p in params):
        raise ValueError(f"vehicle_params must be one VehicleParams or {n} of them, got {vehicle_params!r}")
    return params


def _shift_blocks(values: np.ndarray, block: int) -> np.ndarray:
    """Drop the first ``block`` entries and repeat the last ``block`` at the end."""
    values = np.asarray(values, dtype=float)
    return np.concatenate([values[block:], values[-block:]])
