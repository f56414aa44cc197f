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

**Linearized collision rows** (``GameConfig(collision="linearized")``): each row is replaced
by its half-plane at a linearization point,

    2 d_safe (d_safe - n^{ij}_k . (p^i_k - p^j_k)) <= 0,

with the unit normals ``n^{ij}_k`` runtime parameters (``normal_car_i_car_j``, ``2 N``
entries ``[n_x, n_y]`` per step) that :meth:`RacingGame.solve` sets from the initial guess's
positions (:meth:`RacingGame.collision_normals`): one step of sequential convexification
per solve. The half-plane keeps the cars apart (``||p^i - p^j|| >= n . (p^i - p^j) >=
d_safe``) and fixes on which side of each other they plan, which is the solution branch the
exact rows let a solve jump off. At a fixed point (normals along the solution's own
``p^i_k - p^j_k``) a row is active exactly when the exact one is, with the same gradient,
so the point is a GNE of the exact game with the same ``sigma``.

On a closed track the cars' ``s`` are unwrapped relative to ``car_0`` before solving
(the opponent's ``s`` moved by a multiple of the track length to within half a lap of
``car_0``), so progress differences and costs are meaningful across the start line.
"""
from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from contextlib import suppress
from dataclasses import dataclass, field, replace
from functools import cached_property
from itertools import combinations

import casadi as ca
import numpy as np

from ..checks import positive_float, positive_int
from ..games import GNEP, Solution, factor_matrix
from ..games.buffered import BufferedFunction
from ..games.gnep import COLD_DUAL
from ..games.ipopt import Deadline, ipopt_solver
from ..games.jit import CompiledNlpsol, compile_functions, jit_mode
from ..games.solvers.base import Stage
from .horizon import LANE_ROWS, S, STAGE_SIZE, V, CarHorizon, shift_blocks
from .track import Track
from .vehicle import DT, VehicleParams

#: Dynamics rows (Frenet states) per step and car.
_ROWS_PER_STEP = 4
#: Semismooth-Newton iterations :meth:`RacingGame.warm_solve` gives the shifted warm start (and
#: the first Newton stage of every warm ``auto`` solve with linearized collision rows).
#: Measured (20 paper_mc races, 2,360 warm solves of the MCP portfolio): 90% of the warm Newton
#: solves that succeed take <= 14 iterations, 99% <= 33; the ones that stall crawl for a median
#: 45 iterations (36 ms) while collision rows switch on.
WARM_NEWTON_ITER = 15
#: The collision-row models of :class:`GameConfig` (module docstring).
COLLISION_MODELS = ("exact", "linearized")


@dataclass(frozen=True)
class GameConfig:
    """The racing game's settings other than the track and the cars (SI units).

    ``horizon``: prediction steps ``N``; ``dt``: step length (s); ``beta``: input-effort
    weight; ``d_safe``: minimal centre distance (m) between two cars (two discs of
    ``d_safe/2``); ``substeps``: RK4 sub-steps per step in the prediction model;
    ``lane_margin``: clearance (m) the predicted car bodies keep from the track edges;
    ``collision``: ``"exact"`` (the paper's rows) or ``"linearized"`` (half-planes at the
    initial guess, see the module docstring).
    The defaults are the paper's game (:data:`PAPER_GAME`); the closed-loop agents play
    :data:`agents.base.CLOSED_LOOP_GAME`.
    """

    horizon: int = 10
    dt: float = DT
    beta: float = 0.1
    d_safe: float = 0.4
    substeps: int = 1
    lane_margin: float = 0.0
    collision: str = "exact"

    def __post_init__(self):
        object.__setattr__(self, "horizon", positive_int("horizon", self.horizon))
        object.__setattr__(self, "substeps", positive_int("substeps", self.substeps))
        for name in ("dt", "beta", "d_safe"):
            object.__setattr__(self, name, positive_float(name, getattr(self, name)))
        if not (np.isfinite(self.lane_margin) and self.lane_margin >= 0):
            raise ValueError(f"lane_margin must be a non-negative number of metres, got {self.lane_margin!r}")
        if self.collision not in COLLISION_MODELS:
            raise ValueError(f"collision must be one of {COLLISION_MODELS}, got {self.collision!r}")


#: The paper's racing game (section VII): N = 10, dt = 0.1 s, beta = 0.1, d_safe = 0.4 m, no edge margin.
PAPER_GAME = GameConfig()


@dataclass(frozen=True)
class RacingSolution:
    """One solve of a :class:`RacingGame`.

    ``solution``: the underlying GNEP :class:`~gne_racing_env.games.Solution` (multipliers,
    residual, status, MCP time); ``game``: the game solved; ``start_time``: seconds spent
    computing the start (the cold start's NLP), so that ``solve_time`` is the whole wall time
    of the solve. Computed on first access (a closed loop reads only the first input):
    ``inputs[car]``: ``(N, 2)`` ``[a, delta]``; ``states[car]``: predicted 6-states
    ``(N+1, 6)`` (row 0 the given state, ``s`` unwrapped as solved, ``X, Y`` from the track);
    ``costs[car]``: ``J_i`` at the solution.
    """

    solution: Solution
    game: RacingGame = field(repr=False, compare=False)
    start_time: float = 0.0

    @cached_property
    def inputs(self) -> dict[str, np.ndarray]:
        return {name: car.inputs(self.solution.x[name]) for name, car in self.game.cars.items()}

    @cached_property
    def states(self) -> dict[str, np.ndarray]:
        return self.game.trajectories(self.solution)

    @cached_property
    def costs(self) -> dict[str, float]:
        return self.game.gnep.costs(self.solution)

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
        """Every stage of the solve (:class:`~gne_racing_env.games.solvers.base.Stage` s, in order):
        the cold start's NLP (``"potential_nlp"``) when :meth:`RacingGame.solve` computed one,
        then the MCP solver's stages (:meth:`RacingGame.warm_solve` records its own NLP)."""
        if self.start_time and not any(s.method.startswith("potential_nlp") for s in self.solution.stages):
            return (Stage("potential_nlp", "start", 0, np.inf, self.start_time),) + tuple(self.solution.stages)
        return tuple(self.solution.stages)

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
        vehicle_params: one :class:`VehicleParams` for every car, or a sequence of one per
            car (e.g. different top speeds); default ``VehicleParams()``.
        config: the :class:`GameConfig` (default :data:`PAPER_GAME`); keyword ``overrides``
            (``horizon=4``, ``d_safe=0.45``, ...) replace single fields of it.
        jit: compile the game's MCP to C (:class:`~gne_racing_env.games.mcp.ParametricMCP`;
            default ``None``: in the background, once per machine and configuration, ~1 min
            for two cars; the solves use CasADi's virtual machine until it is ready).
    """

    def __init__(self, track: Track, n_cars: int = 2,
                 vehicle_params: VehicleParams | Sequence[VehicleParams] | None = None,
                 config: GameConfig = PAPER_GAME, jit: bool | None = None, **overrides):
        if not isinstance(track, Track):
            raise ValueError(f"track must be a Track, got {type(track).__name__}")
        if isinstance(n_cars, bool) or not isinstance(n_cars, (int, np.integer)) or n_cars < 2:
            raise ValueError(f"n_cars must be an integer >= 2, got {n_cars!r}")
        if not isinstance(config, GameConfig):
            raise ValueError(f"config must be a GameConfig, got {type(config).__name__}")
        self.config = replace(config, **overrides)
        self.track, self.n_cars = track, int(n_cars)
        self.vehicle_params = _params_per_car(vehicle_params, self.n_cars)
        self.players: tuple[str, ...] = tuple(f"car_{i}" for i in range(self.n_cars))
        c = self.config
        self.cars = {name: CarHorizon(track, p, c.horizon, c.dt, c.substeps, c.lane_margin)
                     for name, p in zip(self.players, self.vehicle_params)}
        self.pairs = list(combinations(self.players, 2))
        self._potential = self._stagewise = None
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
        if self.config.collision == "linearized":
            normals = {pair: game.add_parameter(_normal_name(pair), 2 * self.horizon) for pair in self.pairs}
            game.add_shared_constraint(self._linearized_rows(z, normals))
            self._normals = self._normals_function(z)
        else:
            game.add_shared_constraint(self._shared_rows(z))
        game.compiled()  # build the MCP now, once
        return game

    def _shared_rows(self, z: dict) -> ca.SX:
        """Collision rows ``d_safe^2 - ||p^i_k - p^j_k||^2`` per pair and step ``k = 1..N``
        (the MCP's with ``collision="exact"``; the NLP starts' always)."""
        pos = {name: car.positions(z[name]) for name, car in self.cars.items()}
        return ca.vertcat(*[self.d_safe ** 2 - ca.sumsqr(pi - pj)
                            for a, b in self.pairs for pi, pj in zip(pos[a], pos[b])])

    def _linearized_rows(self, z: dict, normals: dict) -> ca.SX:
        """Half-plane rows ``2 d_safe (d_safe - n_k . (p^i_k - p^j_k))`` (module docstring)."""
        pos = {name: car.positions(z[name]) for name, car in self.cars.items()}
        d = self.d_safe
        return ca.vertcat(*[2 * d * (d - ca.dot(normals[(a, b)][2 * k:2 * k + 2], pi - pj))
                            for a, b in self.pairs for k, (pi, pj) in enumerate(zip(pos[a], pos[b]))])

    def _normals_function(self, z: dict) -> BufferedFunction:
        """:meth:`collision_normals` as one CasADi function of every car's variables (the
        track's positions as in the rows). Compiled to C as
        :func:`~gne_racing_env.games.jit.jit_mode` says (two cars on the L track: ~6,200
        instructions, ~3 us a call against ~26 us in the virtual machine and ~120 us in numpy)."""
        pos = {name: car.positions(z[name]) for name, car in self.cars.items()}
        outputs = []
        for a, b in self.pairs:
            units = []
            for pi, pj in zip(pos[a], pos[b]):
                dp = pi - pj
                r = ca.norm_2(dp)
                units.append(ca.if_else(r > 1e-9, dp / ca.fmax(r, 1e-9), ca.DM([1.0, 0.0])))
            outputs.append(ca.vertcat(*units))
        normals = ca.Function("collision_normals", [z[name] for name in self.players], outputs, {"cse": True})
        if jit_mode([normals]) == "now":
            with suppress(RuntimeError, OSError):  # no compiler, no cache: the virtual machine
                (normals,) = compile_functions([normals], "collision_normals")
        return BufferedFunction(normals)

    def collision_normals(self, x: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The linearized rows' parameters at the primal ``x`` (``{car: variables}``): per pair
        ``normal_car_i_car_j``, the unit vectors ``(p^i_k - p^j_k) / ||p^i_k - p^j_k||`` of
        steps ``k = 1..N`` flattened (``[1, 0]`` where the two positions coincide). ``{}`` for
        the exact rows."""
        if self.config.collision != "linearized":
            return {}
        values = self._normals.all_outputs(*[x[name] for name in self.players])
        return {_normal_name(pair): v for pair, v in zip(self.pairs, values)}

    @property
    def horizon(self) -> int:
        return self.config.horizon

    @property
    def dt(self) -> float:
        return self.config.dt

    @property
    def beta(self) -> float:
        return self.config.beta

    @property
    def d_safe(self) -> float:
        return self.config.d_safe

    @property
    def mcp(self):
        """The game's :class:`~gne_racing_env.games.mcp.ParametricMCP` (built on first use):
        its ``compiled`` / ``compiling`` / ``wait_compiled()`` tell whether solves run in C."""
        return self.gnep.compiled().mcp

    # ------------------------------------------------------------------ inputs
    def alpha_factors(self, car: str, alpha: float) -> dict[str, float]:
        """Per-car factors in which ``car`` plays ``alpha`` (its factor over every other car's, all 1).

        ``alpha`` is the agent's: ``< 1`` makes ``car`` more aggressive, ``1`` is the
        normalized equilibrium. The paper's racing ``alpha`` is ``alpha_factors("car_1", alpha)``.
        """
        if car not in self.players:
            raise KeyError(f"unknown car {car!r}; the game has {list(self.players)}")
        alpha = positive_float("alpha", alpha)
        return {name: (alpha if name == car else 1.0) for name in self.players}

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
            ref = out[self.players[0]][2]
            for name in self.players[1:]:
                out[name][2] = ref + self.track.signed_gap(out[name][2], ref)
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

    def cold_start(self, states, factors=None, time_limit: float | None = None) -> Solution:
        """A start for :meth:`solve` when no previous solution exists: the weighted-potential point.

        The game is a weighted potential game: ``J_i = phi_i(x^i) + (terms without x^i)`` with
        ``phi_i = -s^i_N + beta/2 sum ||u^i||^2``. With one scalar factor ``a_i`` per car, the
        KKT conditions of ``min sum_i phi_i / a_i`` subject to every car's constraints and the
        collision rows are player ``i``'s KKT conditions divided by ``a_i``, with
        ``(mu_i, lambda_i) = a_i (nu_i, eta_i)`` (the NLP's multipliers of car ``i``'s rows)
        and the common ``sigma`` equal to the NLP's collision multipliers. So that NLP (IPOPT,
        from the lane-keeping rollouts) yields a primal-dual point at or next to an equilibrium
        of exactly these factors, and the MCP solver only polishes it. Falls back to
        :meth:`lane_keeping_start` for per-row factors or when IPOPT fails; when IPOPT is
        stopped by ``time_limit`` (wall seconds; ``None``: no limit), that start has
        ``status="time_limit"`` and :meth:`solve` reports it as is: no time is left to polish it
        (measured in three-car closed-loop races with a 0.1 s budget, every solve over the budget
        was a Newton stage started after such a stop, with ~1e-6 s left). When IPOPT finds the
        NLP infeasible (its constraints are the game's, with the exact collision rows, whose
        feasible set holds the linearized rows'), that start comes back with
        ``status="infeasible"``, and :meth:`solve` reports it without running the MCP solver:
        measured in closed-loop races, the MCP portfolio solved 1 of 18 such starts, after
        ~0.3-0.6 s each.
        """
        x0 = self.unwrap(states)
        lane = self.lane_keeping_start(x0)
        a = factor_matrix(factors, self.players, self.gnep.n_shared)
        if not np.allclose(a, a[:, :1]):
            return lane
        nlp = self._potential_nlp()
        p = np.concatenate([x0[name] for name in self.players] + [a[:, 0]])
        nlp["deadline"].start(time_limit)
        r = nlp["solver"](x0=np.concatenate([lane.x[name] for name in self.players]), p=p, lbx=nlp["lbx"],
                          ubx=nlp["ubx"], lbg=nlp["lbg"], ubg=nlp["ubg"])
        stats = nlp["solver"].stats()
        if not stats["success"]:
            status = {"Infeasible_Problem_Detected": "infeasible", "User_Requested_Stop": "time_limit"}
            return replace(lane, status=status.get(stats["return_status"], lane.status))
        return self._kkt_point(np.asarray(r["x"]).reshape(-1), np.asarray(r["lam_g"]).reshape(-1), a[:, 0])

    def _kkt_point(self, x: np.ndarray, lam: np.ndarray, a: np.ndarray) -> Solution:
        """The MCP point of a KKT point ``(x, lam)`` of the weighted-potential NLP with factors ``a``
        (``lam`` in :meth:`_potential_nlp`'s row order): ``(mu_i, lambda_i) = a_i (nu_i, eta_i)``
        and ``sigma`` the collision multipliers (:meth:`cold_start`)."""
        sizes = [car.size for car in self.cars.values()]
        eq = [car.horizon * _ROWS_PER_STEP for car in self.cars.values()]
        ineq = [car.horizon * LANE_ROWS for car in self.cars.values()]
        xs = np.split(x, np.cumsum(sizes)[:-1])
        mus = np.split(lam[:sum(eq)], np.cumsum(eq)[:-1])
        lams = np.split(np.maximum(lam[sum(eq):sum(eq) + sum(ineq)], 0.0), np.cumsum(ineq)[:-1])
        return self._guess({name: xs[i] for i, name in enumerate(self.players)},
                           {name: a[i] * mus[i] for i, name in enumerate(self.players)},
                           {name: a[i] * lams[i] for i, name in enumerate(self.players)},
                           np.maximum(lam[sum(eq) + sum(ineq):], 0.0))

    def _weighted_potential(self, z: dict, weights: ca.SX) -> ca.SX:
        """The weighted potential ``sum_i phi_i(x^i) / a_i`` (:meth:`cold_start`) of variables ``z``."""
        return sum((-car.progress(z[name]) + self.beta / 2 * car.effort(z[name])) / weights[i]
                   for i, (name, car) in enumerate(self.cars.items()))

    def _potential_nlp(self) -> dict:
        """The weighted-potential NLP of :meth:`cold_start`, built once (IPOPT via CasADi, its
        functions compiled in the background like the MCP's: two cars, 43 ms per cold start in
        CasADi's virtual machine, 10 ms compiled)."""
        if self._potential is not None:
            return self._potential
        c = self.gnep.compiled()
        weights = ca.SX.sym("factors", self.n_cars)
        z = {name: self.gnep.variables(name) for name in self.players}
        objective = self._weighted_potential(z, weights)
        x0 = [self.gnep.parameter(f"x0_{name}") for name in self.players]
        h = ca.vertcat(*[car.dynamics(z[name], x0[i]) for i, (name, car) in enumerate(self.cars.items())])
        g = ca.vertcat(*[car.lane_rows(z[name]) for name, car in self.cars.items()], self._shared_rows(z))
        nlp = {"x": c.x_sym, "p": ca.vertcat(*x0, weights), "f": objective, "g": ca.vertcat(h, g)}
        # IPOPT only starts the MCP solver, whose Newton steps converge fast from near a solution:
        # tol 1e-4 and the adaptive barrier update cut its iterations from 16 to 11 (median, L
        # track) for 1-4 more MCP iterations, ~10-20% less CPU per cold solve
        deadline = Deadline()
        self._potential = {
            "solver": ipopt_solver("racing_potential", nlp, deadline, compiled=True, tol=1e-4, mu_strategy="adaptive",
                                   max_iter=200),
            "deadline": deadline,
            "lbx": np.concatenate([car.lb for car in self.cars.values()]),
            "ubx": np.concatenate([car.ub for car in self.cars.values()]),
            "lbg": np.concatenate([np.zeros(h.numel()), np.full(g.numel(), -np.inf)]),
            "ubg": np.zeros(h.numel() + g.numel()),
        }
        return self._potential

    def stagewise_start(self, states, factors, primal: Solution) -> Solution | None:
        """The weighted-potential point of :meth:`cold_start`, solved by FATROP from ``primal``.

        Same NLP, same KKT map to the MCP, but with the variables and rows in stage order
        (:meth:`_stagewise_nlp`) so that FATROP's structure-exploiting interior point (a
        Riccati recursion per iteration) applies; compiled to C like the MCP. Measured on 80
        warm steps where semismooth Newton failed (2 cars, compiled): CPU median 6.2 ms, p90
        9.0, max 21 ms against IPOPT's 14.7 / 33 / 227 ms, 78 of 80 solved. ``None`` for
        per-row factors or when FATROP fails.
        """
        x0 = self.unwrap(states)
        a = factor_matrix(factors, self.players, self.gnep.n_shared)
        if not np.allclose(a, a[:, :1]):
            return None
        nlp = self._stagewise_nlp()
        src = nlp["x_source"]
        own, init = src >= 0, np.concatenate([x0[name][:_ROWS_PER_STEP] for name in self.players])
        fixed = init[np.maximum(-1 - src, 0)]  # the initial states: variables fixed by their bounds
        start = np.concatenate([primal.x[name] for name in self.players])
        lbx = np.where(own, nlp["lbx"][np.maximum(src, 0)], fixed)
        ubx = np.where(own, nlp["ubx"][np.maximum(src, 0)], fixed)
        solver = nlp["solver"]
        r = solver(x0=np.where(own, start[np.maximum(src, 0)], fixed), p=a[:, 0], lbx=lbx, ubx=ubx,
                   lbg=nlp["lbg"], ubg=nlp["ubg"])
        if not solver.stats()["success"]:
            return None
        w = np.asarray(r["x"]).reshape(-1)
        x = np.empty(start.size)
        x[src[own]] = w[own]
        lam = np.empty(nlp["row_source"].size)
        lam[nlp["row_source"]] = np.asarray(r["lam_g"]).reshape(-1)
        return self._kkt_point(x, lam, a[:, 0])

    def _stagewise_nlp(self) -> dict:
        """:meth:`_potential_nlp` in FATROP's stage order, built once.

        Variables ``[X_0, U_0, X_1, U_1, .., U_{N-1}, X_N]`` with ``X_k`` every car's Frenet state
        at step ``k`` (``X_0``: variables fixed by their bounds to the current states) and
        ``U_k`` every car's input; rows per stage: the gap-closing dynamics
        ``X_{k+1} - f(X_k, U_k) = 0``, then the lane and collision rows on ``X_k`` (``<= 0``;
        those on ``X_N`` last).
        ``x_source`` / ``row_source`` map them to :meth:`_potential_nlp`'s variables
        (``-1 - j``: initial-state entry ``j``) and rows. FATROP runs in CasADi's virtual
        machine until its functions are compiled (:mod:`~gne_racing_env.games.jit` policy: in
        the background, ~1 min once per machine for two cars).
        """
        if self._stagewise is not None:
            return self._stagewise
        names, N, M = self.players, self.horizon, self.n_cars
        z = {name: self.gnep.variables(name) for name in names}
        weights = ca.SX.sym("factors", M)
        objective = self._weighted_potential(z, weights)
        lane = {name: car.lane_rows(z[name]) for name, car in self.cars.items()}
        shared = self._shared_rows(z)
        size, eq_rows, lane_rows = self.cars[names[0]].size, N * _ROWS_PER_STEP, N * LANE_ROWS
        first_lane, first_shared = M * eq_rows, M * (eq_rows + lane_rows)
        w, w_src, g, g_src = [], [], [], []
        for i, name in enumerate(names):
            w.append(ca.SX.sym(f"x0_{name}", _ROWS_PER_STEP))
            w_src += [-1 - (_ROWS_PER_STEP * i + j) for j in range(_ROWS_PER_STEP)]
        state = list(w)

        def path_rows(k: int) -> None:  # lane and collision rows of step k (1..N)
            for i, name in enumerate(names):
                g.append(lane[name][LANE_ROWS * (k - 1):LANE_ROWS * k])
                g_src.extend(first_lane + i * lane_rows + LANE_ROWS * (k - 1) + np.arange(LANE_ROWS))
            for pair in range(len(self.pairs)):
                g.append(shared[pair * N + k - 1])
                g_src.append(first_shared + pair * N + k - 1)

        for k in range(N):
            stage = slice(k * STAGE_SIZE, (k + 1) * STAGE_SIZE)
            for part in (slice(0, V), slice(V, STAGE_SIZE)):  # U_k of every car, then X_{k+1}
                for i, name in enumerate(names):
                    w.append(z[name][stage][part])
                    w_src.extend(i * size + k * STAGE_SIZE + np.arange(STAGE_SIZE)[part])
            for i, (name, car) in enumerate(self.cars.items()):
                u, x_next = z[name][stage][:V], z[name][stage][V:]
                g.append(x_next - car.step(ca.vertcat(state[i], 0, 0), u)[:_ROWS_PER_STEP])
                g_src.extend(i * eq_rows + _ROWS_PER_STEP * k + np.arange(_ROWS_PER_STEP))
            if k >= 1:  # after the gap-closing rows of stage k: its path rows (on X_k)
                path_rows(k)
            state = [z[name][stage][V:] for name in names]
        path_rows(N)
        g_src = np.asarray(g_src)
        equality = g_src < first_lane
        nlp = {"x": ca.vertcat(*w), "p": weights, "f": objective, "g": ca.vertcat(*g)}
        opts = {"print_time": False, "structure_detection": "auto", "equality": equality.tolist(),
                "fatrop": {"print_level": 0, "tol": 1e-4, "max_iter": 200}}
        solver = CompiledNlpsol("racing_stagewise", "fatrop", nlp, opts)
        self._stagewise = {
            "solver": solver,
            "x_source": np.asarray(w_src), "row_source": g_src,
            "lbx": np.concatenate([car.lb for car in self.cars.values()]),
            "ubx": np.concatenate([car.ub for car in self.cars.values()]),
            "lbg": np.where(equality, 0.0, -np.inf), "ubg": np.zeros(g_src.size),
        }
        return self._stagewise

    def prepare(self, warm_solve: bool = True) -> None:
        """Build the NLP solvers of :meth:`cold_start` (and of :meth:`warm_solve`) now, once per
        game (~0.5 s and ~1 s for two cars; later calls return at once), not inside a timed solve."""
        self._potential_nlp()
        if warm_solve:
            self._stagewise_nlp()

    def wait_compiled(self, timeout: float = 900.0, poll: float = 0.5) -> bool:
        """Wait up to ``timeout`` s for the game's compiled code (the MCP, the weighted-potential
        NLP of :meth:`cold_start` and its stage-wise form of :meth:`stagewise_start`); returns
        whether all three run compiled."""
        deadline = time.monotonic() + timeout
        mcp = self.mcp.wait_compiled(timeout)
        self.prepare()
        return mcp and all([self._potential_nlp()["solver"].wait_compiled(deadline - time.monotonic(), poll),
                            self._stagewise_nlp()["solver"].wait_compiled(deadline - time.monotonic(), poll)])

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
            mu[name] = shift_blocks(sol.equality_multipliers[name], _ROWS_PER_STEP)
            lam[name] = shift_blocks(sol.inequality_multipliers[name], LANE_ROWS)
        sigma = np.concatenate([shift_blocks(sol.sigma[p * N:(p + 1) * N], 1) for p in range(len(self.pairs))])
        return self._guess(x, mu, lam, sigma)

    def _guess(self, x, mu, lam, sigma) -> Solution:
        return Solution(x=x, sigma=sigma, multipliers={}, equality_multipliers=mu, inequality_multipliers=lam,
                        factors={}, params={}, converged=False, status="guess", residual=np.inf, iterations=0,
                        solve_time=0.0, method="guess")

    # ------------------------------------------------------------------ solving
    def solve(self, states, *, factors=None, initial_guess: Solution | None = None,
              method: str = "auto", tol: float = 1e-6, max_iter: int | None = None,
              time_limit: float | None = None, fallbacks: bool = True) -> RacingSolution:
        """Solve the game from the cars' current ``states``.

        ``factors``: per-car factors (``{"car_0": 1.0, "car_1": 0.05}``, or any GNEP factor
        specification; :meth:`alpha_factors` builds them from one car's alpha; default
        normalized). ``initial_guess``: a :class:`Solution` from
        :meth:`cold_start` (default) or :meth:`shift`, or a previous ``RacingSolution``'s
        ``solution`` (continuation in the factors); linearized collision rows are linearized
        at its positions. A warm ``auto`` solve caps its first Newton stage at
        :data:`WARM_NEWTON_ITER` iterations, then runs the interior point warm from the same start
        (:func:`~gne_racing_env.games.solvers.solve_mcp`). ``tol``: MCP natural residual
        (inf-norm); ``fallbacks=False``: ``auto`` without its fallback stages (for a caller with a
        better second attempt, e.g. a cold start).
        ``time_limit``: wall seconds for the whole solve, a cold start's IPOPT included (stopped at
        the limit). A failed solve comes back with ``converged=False`` and a ``status``; a cold
        start whose NLP IPOPT found infeasible or stopped at ``time_limit`` (:meth:`cold_start`)
        with ``"infeasible"`` or ``"time_limit"`` at once.
        """
        x0 = self.unwrap(states)
        start_time, guess = 0.0, initial_guess
        if guess is None:
            start = time.perf_counter()
            guess = self.cold_start(x0, factors, time_limit)
            start_time = time.perf_counter() - start
            if time_limit is not None:  # the cold start's time counts against the limit
                time_limit = max(time_limit - start_time, 1e-6)
        params = {f"x0_{name}": x0[name] for name in self.players}
        params.update(self.collision_normals(guess.x))
        if initial_guess is None and guess.status in ("infeasible", "time_limit"):
            ran = (Stage("potential_nlp", guess.status, 0, np.inf, start_time),)
            return self.result(self.gnep.unsolved(guess, guess.status, factors, params, ran, start_time), start_time)
        sol = self.gnep.solve(factors=factors, params=params, initial_guess=guess, method=method, tol=tol,
                              max_iter=max_iter, time_limit=time_limit, warm_newton_iter=WARM_NEWTON_ITER,
                              fallbacks=fallbacks)
        return self.result(sol, start_time)

    def warm_solve(self, states, shifted: Solution, *, factors=None, tol: float = 1e-6,
                   time_limit: float = np.inf, newton_iter: int | None = None) -> RacingSolution:
        """The real-time warm solve from ``shifted`` (:meth:`shift` of the previous solution).

        1. Semismooth Newton from ``shifted`` for at most ``newton_iter`` iterations (default
           :data:`WARM_NEWTON_ITER`);
        2. if that fails, the weighted-potential NLP solved by FATROP from the shifted primal
           (:meth:`stagewise_start`; if FATROP fails, IPOPT's :meth:`cold_start`), polished by
           the MCP portfolio (``method="auto"``): the same factored equilibrium conditions, so
           the result is a GNE of the same factors (certify with :meth:`verify`).

        All within ``time_limit`` wall seconds (a stage that would exceed it stops with status
        ``"time_limit"``; FATROP is not interruptible and starts only with time left, IPOPT stops
        at the limit). The
        result's :attr:`RacingSolution.stages` lists every stage run, and its ``solve_time``
        the whole wall time. For per-row factors step 2 is the MCP portfolio from the
        lane-keeping start.
        """
        begin = time.perf_counter()
        x0 = self.unwrap(states)
        sol = self.solve(x0, factors=factors, initial_guess=shifted, method="semismooth_newton", tol=tol,
                         max_iter=WARM_NEWTON_ITER if newton_iter is None else newton_iter, time_limit=time_limit)
        left = time_limit - (time.perf_counter() - begin)
        if sol.converged or left <= 0:
            return sol
        stages = list(sol.stages)
        start = time.perf_counter()
        guess = self.stagewise_start(x0, factors, shifted)
        stages.append(Stage("potential_nlp/fatrop", "failed" if guess is None else "start", 0, np.inf,
                            time.perf_counter() - start))
        if guess is None:
            start = time.perf_counter()
            guess = self.cold_start(x0, factors, max(time_limit - (start - begin), 1e-6))
            stopped = guess.status == "time_limit"
            stages.append(Stage("potential_nlp", "time_limit" if stopped else "start", 0, np.inf,
                                time.perf_counter() - start))
            if stopped:  # no time left to polish it (see cold_start)
                return self.result(self.gnep.unsolved(guess, "time_limit", factors, sol.solution.params,
                                                      tuple(stages)), time.perf_counter() - begin)
        left = max(time_limit - (time.perf_counter() - begin), 1e-6)
        polished = self.solve(x0, factors=factors, initial_guess=guess, tol=tol, time_limit=left)
        stages += polished.solution.stages
        return RacingSolution(replace(polished.solution, stages=tuple(stages)), self,
                              time.perf_counter() - begin - polished.solution.solve_time)

    def result(self, sol: Solution, start_time: float = 0.0) -> RacingSolution:
        """A GNEP :class:`Solution` of this game as a :class:`RacingSolution` (trajectories, costs)."""
        return RacingSolution(sol, self, start_time)

    def trajectories(self, sol: Solution) -> dict[str, np.ndarray]:
        """Every car's predicted 6-states ``(N+1, 6)`` in a solution (one track lookup for all cars)."""
        frenet = np.stack([car.frenet_states(sol.x[name], sol.params[f"x0_{name}"]) for name, car in self.cars.items()])
        X, Y, _ = self.track.frenet_to_global(frenet[:, :, 2], frenet[:, :, 3])  # [v, e_psi, s, e_y]
        return {name: np.column_stack([frenet[i], X[i], Y[i]]) for i, name in enumerate(self.players)}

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


def _normal_name(pair: tuple[str, str]) -> str:
    """The GNEP parameter of a pair's linearized collision normals."""
    return f"normal_{pair[0]}_{pair[1]}"
