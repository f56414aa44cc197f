"""The GNE-MPC agent: solve the racing dynamic game every step, apply the first input.

``alpha`` is the project's one convention (``docs/racing.md``): the agent's own
shared-multiplier factor over its opponents' (``alpha < 1`` more aggressive, ``1`` the
normalized equilibrium, ``> 1`` more yielding). The agent believes every opponent plays factor 1.
"""
from __future__ import annotations

import time
from collections.abc import Mapping, Sequence

import numpy as np

from gne_racing_env.checks import positive_float
from gne_racing_env.racing.game import GameConfig, RacingGame, RacingSolution
from gne_racing_env.racing.track import Track
from gne_racing_env.racing.vehicle import VehicleParams

from .base import CLOSED_LOOP_GAME, MPCAgent, Plan, agent_game


#: The default time budget in steps while the game runs in CasADi's virtual machine.
VM_BUDGET_FACTOR = 10.0
#: Wall seconds of the time budget kept for the work after a stopped solve: IPOPT ends its
#: iteration and builds its output after the stop (~1 ms), then the failed result and the
#: fallback are built (~1.5 ms); measured in three-car closed-loop races (docs/realtime.md).
BUDGET_RESERVE = 0.003
#: The agent's planners (see :class:`GNEMPCAgent`).
PLANNERS = ("mcp", "realtime")


class GNEMPCAgent(MPCAgent):
    """Receding-horizon GNE agent owning one compiled :class:`RacingGame`.

    Every step it solves the game from the observed states, warm-started (primal and dual)
    from its previous solution shifted by one step; when that fails, from a cold start
    (:meth:`RacingGame.cold_start`); when both fail, :class:`~.base.MPCAgent`'s fallback.

    Args:
        agent_id: own car, ``car_0`` .. ``car_{n-1}``.
        track: a :class:`Track` or a built-in track name.
        alpha: own factor / opponents' factor, finite and > 0.
        n_cars, vehicle_params, config: the game (see :class:`RacingGame`; ``config``
            defaults to :data:`~.base.CLOSED_LOOP_GAME`, not the paper's 0.4 m collision
            distance); ``vehicle_params`` is what the agent believes about every car.
        tol: MCP natural-residual tolerance.
        time_limit: the per-step time budget (wall seconds), shared by every attempt of one
            step (warm and cold), :data:`BUDGET_RESERVE` of it kept for the work after a stopped
            solve. A plan that would exceed it stops with status ``"time_limit"``
            and the agent uses its fallback (counted in ``stats.failures`` and
            ``stats.time_limits``). Default ``None``: the step ``dt`` (0.1 s: a 10 Hz controller)
            when the game runs compiled, :data:`VM_BUDGET_FACTOR` steps while it runs in CasADi's
            virtual machine (about 8x slower: during the background compile or with
            ``GNE_RACING_JIT=small``). ``math.inf`` makes the races independent of the machine's
            speed (the Monte Carlo and evaluation studies). The cold start's NLP (IPOPT, median
            ~15 ms) stops at the budget too (an iteration callback); the realtime planner's
            FATROP is not interruptible: the budget is checked before it starts.
        planner: ``"mcp"`` (default: the MCP portfolio from the shifted solution, then a cold
            start) or ``"realtime"`` (:meth:`RacingGame.warm_solve`: capped Newton, then FATROP
            on the weighted-potential NLP; see :meth:`_plan`). Measured (docs/realtime.md):
            ``realtime`` cuts the two-car p95 of ``act`` to a third, not its mean or p99, falls
            back more, and its restarts land on other equilibria than the portfolio's
            continuation: in 200 paired 6 s Monte Carlo races the aggressive ego crashed 19
            times instead of 4. Opt-in until its restart tracks the current equilibrium.
        game: an already built :class:`RacingGame` to reuse (then the game arguments are
            ignored); agents of one configuration can share it (solves are sequential).
    """

    def __init__(self, agent_id: str = "car_0", track: Track | str = "L", alpha: float = 1.0, n_cars: int = 2,
                 vehicle_params: VehicleParams | Sequence[VehicleParams] | None = None,
                 config: GameConfig = CLOSED_LOOP_GAME, tol: float = 1e-6, time_limit: float | None = None,
                 game: RacingGame | None = None, planner: str = "mcp"):
        super().__init__(agent_id, agent_game(track, n_cars, vehicle_params, config, game))
        self.alpha = alpha
        if planner not in PLANNERS:
            raise ValueError(f"planner must be one of {PLANNERS}, got {planner!r}")
        if time_limit is not None and not time_limit > 0:
            raise ValueError(f"time_limit must be > 0 seconds or None, got {time_limit!r}")
        self.tol, self.time_limit, self.planner = float(tol), time_limit, planner
        self.last_solution: RacingSolution | None = None

    @property
    def alpha(self) -> float:
        return self._alpha

    @alpha.setter
    def alpha(self, value: float) -> None:
        """Set a new aggressiveness (takes effect at the next step; rebuilds nothing)."""
        self._alpha = positive_float("alpha", value)
        self.factors = self.game.alpha_factors(self.agent_id, self._alpha)

    @property
    def last_act_solution(self) -> RacingSolution | None:
        """The solve of the latest :meth:`act`, from that call's states; ``None`` when that call
        did not solve (a fallback) or nothing was planned since :meth:`reset`. It is what an
        :class:`~agents.alpha_estimator.AlphaEstimator` takes as its ``reference`` at the next step."""
        return self.last_solution if self.stats.last_status == "solved" else None

    def budget(self) -> float:
        """This step's time budget in seconds (see ``time_limit``)."""
        if self.time_limit is not None:
            return float(self.time_limit)
        return self.game.dt * (1.0 if self.game.mcp.compiled else VM_BUDGET_FACTOR)

    def _forget(self) -> None:
        self.last_solution = None

    def _plan(self, x) -> Plan:
        """Warm solve from the previous solution shifted by a step (``realtime``:
        :meth:`RacingGame.warm_solve`; ``mcp``: the MCP portfolio), then, at a race's first
        step, after a failed step, or when the warm solve failed (not out of time) with time
        left, a cold start (IPOPT on the weighted-potential NLP from the lane-keeping rollouts,
        then the MCP portfolio); every attempt within this step's :meth:`budget`."""
        self.game.prepare(self.planner == "realtime")  # the NLP solvers, once, outside the budget
        begin = time.perf_counter()
        deadline, sol, stages = begin + self.budget() - BUDGET_RESERVE, None, []
        if self.last_solution is not None and self.last_solution.converged:
            shifted = self.game.shift(self.last_solution, x)
            if self.planner == "realtime":
                sol = self.game.warm_solve(x, shifted, factors=self.factors, tol=self.tol,
                                           time_limit=max(deadline - time.perf_counter(), 1e-6))
            else:  # linearized rows: a failed warm start goes to the cold start, not the fallback stages
                sol = self._solve(x, shifted, deadline, fallbacks=self.game.config.collision == "exact")
            stages += sol.stages
        if sol is None or (not sol.converged and sol.status != "time_limit" and time.perf_counter() < deadline):
            sol = self._solve(x, None, deadline)
            stages += sol.stages
        if sol.converged:
            self.last_solution = sol
        return Plan(sol.converged, sol.status, sol.inputs[self.agent_id], _PlannedPositions(sol),
                    time.perf_counter() - begin, tuple(stages))

    def _solve(self, x, guess, deadline: float, fallbacks: bool = True) -> RacingSolution:
        return self.game.solve(x, factors=self.factors, initial_guess=guess, tol=self.tol,
                               time_limit=max(deadline - time.perf_counter(), 1e-6), fallbacks=fallbacks)


class _PlannedPositions(Mapping):
    """``{car: (N+1, 2)}`` predicted positions of a solve, computed when read (a race that is not
    rendered reads none)."""

    def __init__(self, solution: RacingSolution):
        self._solution = solution

    def __getitem__(self, car: str) -> np.ndarray:
        return self._solution.positions(car)

    def __iter__(self):
        return iter(self._solution.game.players)

    def __len__(self) -> int:
        return len(self._solution.game.players)
