"""Baseline racing agents: normalized GNE, opponent-blind MPC, iterated best response.

- :class:`NormalizedAgent`: the GNE-MPC agent with ``alpha = 1`` (Rosen's normalized
  equilibrium, what racing games usually compute).
- :class:`BlindMPCAgent`: an MPC that ignores the opponents' decisions: every opponent is
  predicted at constant speed in its lane (``e_y``, ``v`` held, ``e_psi = 0``), and the
  collision rows against those predictions are the agent's own constraints. One NLP.
- :class:`IBRAgent`: iterated best response (Wang et al. 2021, Spica et al. 2020): starting
  from the constant-speed predictions, every car in turn replaces its plan by its best
  response to the others' current plans, until no plan moves by more than ``tol`` metres
  or ``max_iterations`` rounds; the agent applies its own last best response.

A best response is :class:`BestResponseMPC`: the player's problem of the racing game with
the other cars' predicted positions as parameters (its cost without the constant rival
term), solved warm as an MCP from the agent's shifted previous solution, IPOPT otherwise.
"""
from __future__ import annotations

import time
from collections.abc import Sequence

import casadi as ca
import numpy as np

from gne_racing_env.checks import positive_int
from gne_racing_env.games import GNEP, Solution
from gne_racing_env.games.ipopt import Deadline, ipopt_solver
from gne_racing_env.racing.game import WARM_NEWTON_ITER, GameConfig, RacingGame
from gne_racing_env.racing.horizon import LANE_ROWS, shift_blocks
from gne_racing_env.racing.track import Track
from gne_racing_env.racing.vehicle import VehicleParams

from .base import CLOSED_LOOP_GAME, MPCAgent, Plan, agent_game
from .gne_mpc import BUDGET_RESERVE, VM_BUDGET_FACTOR, GNEMPCAgent

#: Natural-residual tolerance (inf-norm) of :class:`BestResponseMPC`'s warm solves.
WARM_TOL = 1e-8
#: The time limit (s) of a solve whose budget is spent (the solvers take only positive limits).
_AT_ONCE = 1e-9


class BestResponseMPC:
    """Car ``car``'s best response to fixed trajectories of the other cars of ``game``.

    ``min -s_N + beta/2 sum ||u_k||^2`` over the car's horizon variables, subject to its
    dynamics, lane rows and bounds and ``d_safe^2 - ||p_k - q^j_k||^2 <= 0`` for every other car ``j``
    and ``k = 1..N``, where ``q^j_k`` are given positions (m).

    Two solvers of the one problem:

    - warm (a :class:`~gne_racing_env.games.Solution` as the guess, e.g. :meth:`shift` of the
      previous one): its KKT conditions, a one-player :class:`~gne_racing_env.games.GNEP`, solved
      by the MCP portfolio of the racing game's warm solves (Newton capped at
      :data:`~gne_racing_env.racing.game.WARM_NEWTON_ITER` iterations, then the interior point)
      from the guess's primal and dual values, to the natural residual :data:`WARM_TOL`;
    - cold (no guess or a primal one), or when the warm solve fails: IPOPT through CasADi from the
      guess (default the lane-keeping rollout), compiled to C in the background
      (:class:`~gne_racing_env.games.jit.CompiledNlpsol`).

    A ``time_limit`` (wall seconds) bounds both: the warm solve stops at it, IPOPT gets what is
    left and stops at it too (an iteration callback, :class:`~gne_racing_env.games.ipopt.Deadline`);
    the solution's ``status`` is then ``"time_limit"``.

    Measured on 300 blind-MPC steps of five paper_mc races (docs/realtime.md, "Seventeenth round"):
    IPOPT from the shifted plan took a median 6.8 ms (14 iterations), the warm solve 1.0 ms, and the
    blind agent's median step fell from 9-10 ms to 1.3-1.9 ms (IBR's from 60-68 ms to 11 ms).
    """

    def __init__(self, game: RacingGame, car: str, warm: bool = True):
        model = game.cars[car]
        self.game, self.car, self.model = game, car, model
        #: Solve warm starts as an MCP first (``False``: IPOPT only, the baseline of
        #: ``benchmarks/baseline_agents_bench.py``).
        self.warm = bool(warm)
        self.n_others = game.n_cars - 1
        N = model.horizon
        self.gnep = GNEP()
        z = self.gnep.add_player(car, model.size)
        x0 = self.gnep.add_parameter("x0", 6)
        others = self.gnep.add_parameter("others", 2 * N * self.n_others)
        own = model.positions(z)
        collision = [game.d_safe ** 2 - ca.sumsqr(own[k] - others[2 * (j * N + k):2 * (j * N + k) + 2])
                     for j in range(self.n_others) for k in range(N)]
        dyn, lane = model.dynamics(z, x0), model.lane_rows(z)
        cost = -model.progress(z) + game.beta / 2 * model.effort(z)
        self.gnep.set_cost(car, cost)
        self.gnep.add_equality(car, dyn)
        self.gnep.add_constraint(car, ca.vertcat(lane, *collision))
        self.gnep.add_bounds(car, model.lb, model.ub)
        self.gnep.compiled()  # the MCP built now, not inside a race step
        nlp = {"x": z, "p": ca.vertcat(x0, others), "f": cost, "g": ca.vertcat(dyn, lane, *collision)}
        self.deadline = Deadline()
        self.solver = ipopt_solver(f"best_response_{car}", nlp, self.deadline, compiled=True, tol=1e-8, max_iter=200)
        self.n_dynamics, self.n_lane = dyn.numel(), lane.numel()
        self.lbg = np.concatenate([np.zeros(dyn.numel()), np.full(lane.numel() + len(collision), -np.inf)])
        self.ubg = np.zeros(dyn.numel() + lane.numel() + len(collision))

    def solve(self, x0: np.ndarray, others: Sequence[np.ndarray], guess: np.ndarray | Solution | None = None,
              time_limit: float | None = None) -> tuple[bool, Solution, float]:
        """``(success, solution, seconds)`` for the 6-state ``x0`` and the others' positions ``(N, 2)``
        each (k = 1..N); ``solution.x[car]`` is the plan ``z`` and ``solution.status`` says how it ended
        (``"solved"``, ``"failed"`` or ``"time_limit"``). ``guess``: a :class:`Solution` (a warm solve
        first), a primal ``z`` or ``None`` (IPOPT only, from ``z`` or the lane-keeping rollout).
        ``time_limit``: wall seconds for the whole call (``None``: none). Raises ``ValueError`` for
        non-finite or malformed ``x0`` or positions."""
        start = time.perf_counter()
        x0 = np.asarray(x0, dtype=float)
        p = np.concatenate([x0.reshape(-1)] + [np.asarray(q, dtype=float).reshape(-1) for q in others])
        if x0.shape != (6,) or len(others) != self.n_others or p.size != 6 + 2 * self.model.horizon * self.n_others:
            raise ValueError(f"BestResponseMPC.solve: x0 must be a 6-state and others {self.n_others} arrays of "
                             f"({self.model.horizon}, 2) positions; got x0 {x0.shape}, {len(others)} others")
        if not np.all(np.isfinite(p)):
            raise ValueError("BestResponseMPC.solve: x0 and the others' positions must be finite")
        if isinstance(guess, Solution) and self.warm:
            sol = self.gnep.solve(params={"x0": x0, "others": p[6:]}, initial_guess=guess, tol=WARM_TOL,
                                  warm_newton_iter=WARM_NEWTON_ITER, fallbacks=False,
                                  time_limit=None if time_limit is None else max(time_limit, _AT_ONCE))
            if sol.converged or sol.status == "time_limit":
                return sol.converged, sol, time.perf_counter() - start
        if isinstance(guess, Solution):
            guess = guess.x[self.car]
        z0 = self.model.lane_keeping_rollout(x0) if guess is None else guess
        self.deadline.start(None if time_limit is None else time_limit - (time.perf_counter() - start))
        r = self.solver(x0=z0, p=p, lbx=self.model.lb, ubx=self.model.ub, lbg=self.lbg, ubg=self.ubg)
        stats = self.solver.stats()
        status = "solved" if stats["success"] else "time_limit" if stats["return_status"] == "User_Requested_Stop" \
            else "failed"
        sol = self._kkt_point(np.asarray(r["x"]).reshape(-1), np.asarray(r["lam_g"]).reshape(-1), status)
        return status == "solved", sol, time.perf_counter() - start

    def shift(self, sol: Solution) -> Solution:
        """Warm start one step later: the plan shifted (:meth:`CarHorizon.shift`) and every per-step
        block of multipliers shifted, its last step repeated."""
        lam, N = sol.inequality_multipliers[self.car], self.model.horizon
        lam = np.concatenate([shift_blocks(lam[:self.n_lane], LANE_ROWS)]
                             + [shift_blocks(lam[self.n_lane + j * N:self.n_lane + (j + 1) * N], 1)
                                for j in range(self.n_others)])
        return self._guess(self.model.shift(sol.x[self.car]),
                           shift_blocks(sol.equality_multipliers[self.car], self.n_dynamics // N), lam)

    def _kkt_point(self, z: np.ndarray, lam_g: np.ndarray, status: str) -> Solution:
        """IPOPT's primal and constraint multipliers (a guess of the next warm solve), ended ``status``."""
        return self._guess(z, lam_g[:self.n_dynamics], np.maximum(lam_g[self.n_dynamics:], 0.0), status, "ipopt")

    def _guess(self, z: np.ndarray, mu: np.ndarray, lam: np.ndarray, status: str = "guess",
               method: str = "guess") -> Solution:
        return Solution(x={self.car: z}, sigma=np.zeros(0), multipliers={}, equality_multipliers={self.car: mu},
                        inequality_multipliers={self.car: lam}, factors={}, params={}, converged=status == "solved",
                        status=status, residual=np.inf, iterations=0, solve_time=0.0, method=method)


def constant_speed_positions(game: RacingGame, car: str, x: np.ndarray) -> np.ndarray:
    """Positions ``(N, 2)`` (m) at ``k = 1..N`` of ``car`` driving on at speed ``v`` in its lane ``e_y``."""
    k = np.arange(1, game.horizon + 1)
    X, Y, _ = game.track.frenet_to_global(x[2] + k * game.dt * x[0], np.full(k.size, x[3]))
    return np.column_stack([X, Y])


class _BestResponseAgent(MPCAgent):
    """An MPC agent whose plans are best responses (shared by the blind and IBR agents).

    ``time_limit``: the per-step budget (wall seconds) shared by every best response of one step,
    as :class:`GNEMPCAgent`'s: ``None`` (default) is the step ``dt`` (0.1 s) once the planners run
    compiled, :data:`~agents.gne_mpc.VM_BUDGET_FACTOR` steps before; ``math.inf`` none (the studies:
    their races then do not depend on the machine). A plan stopped by it has status
    ``"time_limit"`` (counted in ``stats.time_limits``) and the agent falls back.
    """

    def __init__(self, agent_id: str, game: RacingGame, time_limit: float | None = None):
        super().__init__(agent_id, game)
        if time_limit is not None and not time_limit > 0:
            raise ValueError(f"time_limit must be > 0 seconds or None, got {time_limit!r}")
        self.time_limit = time_limit
        self._previous: dict[str, Solution | np.ndarray] = {}  # a plan alone after a failure

    def _forget(self) -> None:
        self._previous = {}

    def _positions(self, car: str, z: np.ndarray, x0: np.ndarray) -> np.ndarray:
        return self.game.cars[car].trajectory(z, x0)[0][:, 4:6]

    def _guess(self, planner: BestResponseMPC) -> Solution | np.ndarray | None:
        """``planner``'s previous solution shifted a step (``None`` before the first); after a failed
        step only its plan (:meth:`_failed`)."""
        previous = self._previous.get(planner.car)
        if isinstance(previous, Solution):
            return planner.shift(previous)
        return None if previous is None else planner.model.shift(previous)

    def _planners(self) -> list[BestResponseMPC]:
        raise NotImplementedError

    def budget(self) -> float:
        """This step's time budget in seconds (see ``time_limit``)."""
        if self.time_limit is not None:
            return float(self.time_limit)
        compiled = all(p.solver.compiled and p.gnep.compiled().mcp.compiled for p in self._planners())
        return self.game.dt * (1.0 if compiled else VM_BUDGET_FACTOR)

    def _deadline(self) -> float:
        """The ``perf_counter`` time by which a step begun now must end its solves: the budget less
        :data:`~agents.gne_mpc.BUDGET_RESERVE` for the work after a stopped solve."""
        return time.perf_counter() + self.budget() - BUDGET_RESERVE

    def _failed(self) -> None:
        """After a failed plan the next step starts IPOPT from the last good plans, without the warm
        solve: measured on five blind-MPC races, failures come in runs (the car cannot keep clear of
        the constant-speed prediction), and a warm solve from a plan some steps old failed too, adding
        ~13 ms to IPOPT's failure."""
        self._previous = {car: p.x[car] if isinstance(p, Solution) else p for car, p in self._previous.items()}


class BlindMPCAgent(_BestResponseAgent):
    """MPC against constant-speed opponents (see the module docstring); arguments as :class:`GNEMPCAgent`."""

    def __init__(self, agent_id: str = "car_0", track: Track | str = "L", n_cars: int = 2,
                 vehicle_params: VehicleParams | Sequence[VehicleParams] | None = None,
                 config: GameConfig = CLOSED_LOOP_GAME, game: RacingGame | None = None,
                 time_limit: float | None = None):
        super().__init__(agent_id, agent_game(track, n_cars, vehicle_params, config, game), time_limit)
        self.planner = BestResponseMPC(self.game, agent_id)

    def _planners(self) -> list[BestResponseMPC]:
        return [self.planner]

    def _plan(self, x) -> Plan:
        deadline = self._deadline()
        others = [c for c in self.game.players if c != self.agent_id]
        predicted = {c: constant_speed_positions(self.game, c, x[c]) for c in others}
        ok, sol, seconds = self.planner.solve(x[self.agent_id], [predicted[c] for c in others],
                                              self._guess(self.planner), deadline - time.perf_counter())
        if ok:
            self._previous[self.agent_id] = sol
        else:
            self._failed()
        z = sol.x[self.agent_id]
        positions = {c: np.vstack([x[c][4:6], predicted[c]]) for c in others}
        positions[self.agent_id] = self._positions(self.agent_id, z, x[self.agent_id])
        status = "solved" if ok else "time_limit" if sol.status == "time_limit" else "nlp_failed"
        return Plan(ok, status, self.game.cars[self.agent_id].inputs(z), positions, seconds)


class IBRAgent(_BestResponseAgent):
    """Iterated best response between every car's MPC (see the module docstring).

    Extra args: ``max_iterations`` rounds (every car responds once per round), ``tol`` (m):
    the largest change of any predicted position that still counts as converged.
    ``rounds`` records how many rounds each step took, ``converged`` how many steps converged.
    """

    def __init__(self, agent_id: str = "car_0", track: Track | str = "L", n_cars: int = 2,
                 vehicle_params: VehicleParams | Sequence[VehicleParams] | None = None,
                 config: GameConfig = CLOSED_LOOP_GAME, max_iterations: int = 5, tol: float = 1e-3,
                 game: RacingGame | None = None, time_limit: float | None = None):
        super().__init__(agent_id, agent_game(track, n_cars, vehicle_params, config, game), time_limit)
        self.max_iterations, self.tol = positive_int("max_iterations", max_iterations), float(tol)
        self.planners = {c: BestResponseMPC(self.game, c) for c in self.game.players}
        self.rounds: list[int] = []
        self.converged = 0

    def _planners(self) -> list[BestResponseMPC]:
        return list(self.planners.values())

    def _plan(self, x) -> Plan:
        cars = self.game.players
        order = [c for c in cars if c != self.agent_id] + [self.agent_id]  # the agent responds last
        plans = {c: constant_speed_positions(self.game, c, x[c]) for c in cars}
        guess = {c: self._guess(self.planners[c]) for c in cars}
        ok = {c: False for c in cars}
        seconds, rounds, moved, deadline, stopped = 0.0, 0, np.inf, self._deadline(), False
        while rounds < self.max_iterations and moved > self.tol and not stopped:
            rounds, moved = rounds + 1, 0.0
            for c in order:
                good, sol, t = self.planners[c].solve(x[c], [plans[o] for o in cars if o != c], guess[c],
                                                      deadline - time.perf_counter())
                seconds += t
                stopped = sol.status == "time_limit"
                if stopped:  # the budget is spent: the last round's plans stand
                    break
                ok[c] = good
                if good:
                    new = self._positions(c, sol.x[c], x[c])[1:]
                    moved = max(moved, float(np.max(np.abs(new - plans[c]))))
                    plans[c], guess[c] = new, sol
                else:  # its next round starts IPOPT from the plan (see _failed)
                    moved = np.inf
                    if isinstance(guess[c], Solution):
                        guess[c] = guess[c].x[c]
        self.rounds.append(rounds)
        self.converged += int(moved <= self.tol)
        me = self.agent_id
        if ok[me]:
            self._previous = {c: guess[c] for c in cars if guess[c] is not None}
        else:
            self._failed()
        positions = {c: np.vstack([x[c][4:6], plans[c]]) for c in cars}
        inputs = self.game.cars[me].inputs(guess[me].x[me]) if ok[me] else np.zeros((self.game.horizon, 2))
        status = "solved" if ok[me] else "time_limit" if stopped else "nlp_failed"
        return Plan(ok[me], status, inputs, positions, seconds)


class NormalizedAgent(GNEMPCAgent):
    """The GNE-MPC agent fixed at the normalized equilibrium (``alpha = 1``)."""

    def __init__(self, agent_id: str = "car_0", track: Track | str = "L", **kwargs):
        if "alpha" in kwargs:
            raise ValueError("NormalizedAgent plays alpha = 1; use GNEMPCAgent for another alpha")
        super().__init__(agent_id, track, alpha=1.0, **kwargs)
