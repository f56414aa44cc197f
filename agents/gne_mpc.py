"""The GNE-MPC agent: solve the racing dynamic game every step, apply the first input.

``alpha`` is the project's one convention (``docs/racing.md``): the agent's own
shared-multiplier factor over its opponents' (``alpha < 1`` more aggressive, ``1`` the
normalized equilibrium, ``> 1`` more yielding). The agent believes every opponent plays factor 1.
"""
from __future__ import annotations

from collections.abc import Sequence

from gne_racing_env.checks import positive_float
from gne_racing_env.racing.game import GameConfig, RacingGame, RacingSolution
from gne_racing_env.racing.track import Track
from gne_racing_env.racing.vehicle import VehicleParams

from .base import CLOSED_LOOP_GAME, MPCAgent, Plan, agent_game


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
        tol: MCP natural-residual tolerance; time_limit: wall seconds per solve attempt.
        game: an already built :class:`RacingGame` to reuse (then the game arguments are
            ignored); agents of one configuration can share it (solves are sequential).
    """

    def __init__(self, agent_id: str = "car_0", track: Track | str = "L", alpha: float = 1.0, n_cars: int = 2,
                 vehicle_params: VehicleParams | Sequence[VehicleParams] | None = None,
                 config: GameConfig = CLOSED_LOOP_GAME, tol: float = 1e-6, time_limit: float = 0.5,
                 game: RacingGame | None = None):
        super().__init__(agent_id, agent_game(track, n_cars, vehicle_params, config, game))
        self.alpha = alpha
        self.tol, self.time_limit = float(tol), float(time_limit)
        self.last_solution: RacingSolution | None = None

    @property
    def alpha(self) -> float:
        return self._alpha

    @alpha.setter
    def alpha(self, value: float) -> None:
        """Set a new aggressiveness (takes effect at the next step; rebuilds nothing)."""
        self._alpha = positive_float("alpha", value)
        self.factors = self.game.alpha_factors(self.agent_id, self._alpha)

    def _forget(self) -> None:
        self.last_solution = None

    def _plan(self, x) -> Plan:
        spent, sol = 0.0, None
        if self.last_solution is not None and self.last_solution.converged:
            sol = self._solve(x, self.game.shift(self.last_solution, x))
            spent += sol.solve_time
        if sol is None or not sol.converged:
            sol = self._solve(x, None)
            spent += sol.solve_time
        if sol.converged:
            self.last_solution = sol
        return Plan(sol.converged, sol.status, sol.inputs[self.agent_id],
                    {car: sol.positions(car) for car in self.game.players}, spent)

    def _solve(self, x, guess) -> RacingSolution:
        return self.game.solve(x, factors=self.factors, initial_guess=guess, tol=self.tol,
                               time_limit=self.time_limit)
