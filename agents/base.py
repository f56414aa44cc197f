"""What every MPC racing agent shares: the act loop, start checks, fallbacks and solve statistics.

An agent sees every car's 6-state ``[v, e_psi, s, e_y, X, Y]`` (a dict keyed ``car_0``,
``car_1``, ...), plans over a horizon, and returns its own first input ``[a, delta]``
(m/s^2, rad). Subclasses implement :meth:`MPCAgent._plan`; this class does the rest:

1. Start checks. ``"off_track"``: the agent's own centre is off the track (``|e_y| >
   half_width``); ``"contact"``: two car bodies touch (:func:`cars_in_contact`). Cars
   closer than ``d_safe`` but not touching are planned as usual (the collision rows start
   at the next step). Neither status is a solver failure: the agent does not
   plan, records the status and returns the safe action. A car between the lane bound of
   the prediction model (``half_width - width/2``) and the track edge, or an opponent off
   the track, is planned from its state projected onto that bound (``e_y`` clipped): the
   model keeps the body inside, the simulator may let it brush past by millimetres.
2. Plan; on a solver failure (counted in ``stats.failures``) fall back to the last good plan
   shifted by the steps since it was made, and when that is used up to the safe action.

Safe action: hold the lane (curvature feed-forward, heading-error correction) and brake
at ``a_min`` — or, with another car within ``d_safe`` behind and none ahead, keep the speed
(``a = 0``) so that the cars separate.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from gne_racing_env.racing.game import GameConfig, RacingGame
from gne_racing_env.racing.horizon import CarHorizon
from gne_racing_env.racing.scenarios import cars_in_contact
from gne_racing_env.racing.track import Track, make_track

#: The two cars of the paper's races and of every study: the ego (trailing, faster) and its opponent.
EGO, OPPONENT = "car_0", "car_1"


#: How far inside the lane bound (m) a state beyond it is projected.
PROJECTION_MARGIN = 1e-3
#: Collision distance (m, between car centres) of the closed-loop agents' games. The paper's
#: 0.4 m (two 0.2 m discs) does not cover the 0.37 x 0.195 m car boxes (half-diagonal 0.209 m,
#: so angled boxes touch at up to 0.418 m), and the agents' one-sub-step prediction drifts from
#: the 10-sub-step simulation by about 1 cm per step: with 0.4 m, 8 of 40 normalized 4 s races
#: (seed 1) ended in box contact at centre distances of 0.39 m; 0.45 m keeps the boxes apart.
#: Open-loop studies of the game itself (the sweeps) keep the paper's 0.4 m.
CLOSED_LOOP_D_SAFE = 0.45
#: Clearance (m) the closed-loop agents' predicted bodies keep from the track edges. The
#: prediction (one RK4 sub-step, curvature blended at segment joins) drifts from the simulation
#: by about 1 cm per step: with no margin, 11 of 40 normalized 6 s races (seed 1) ended with the
#: ego's body corner just past the edge (e.g. 0.8 mm out, leaving a curve at the edge).
CLOSED_LOOP_LANE_MARGIN = 0.03
#: The racing game as the closed-loop agents play it: the paper's game with the collision
#: distance :data:`CLOSED_LOOP_D_SAFE` and the edge clearance :data:`CLOSED_LOOP_LANE_MARGIN`.
CLOSED_LOOP_GAME = GameConfig(d_safe=CLOSED_LOOP_D_SAFE, lane_margin=CLOSED_LOOP_LANE_MARGIN)


def closed_loop_config(collision: str = "exact") -> GameConfig:
    """:data:`CLOSED_LOOP_GAME` with the collision rows ``collision`` (``"exact"`` or ``"linearized"``,
    :class:`~gne_racing_env.racing.game.GameConfig`; ``ValueError`` for any other)."""
    return replace(CLOSED_LOOP_GAME, collision=collision)


@dataclass
class SolveStats:
    """Counters of one agent.

    ``solves``: planning problems attempted; ``failures``: of those, not solved (a fallback
    action was used); ``solve_times``: wall seconds of every attempted plan (fallback
    retries included); ``statuses``: how often each step status occurred (``"solved"``,
    ``"fallback_shifted"``, ``"fallback_brake"``, ``"contact"``, ``"off_track"``);
    ``last_status``: the latest one; ``time_limits``: of the failures, plans stopped by the
    agent's per-step time budget (status ``"time_limit"``); ``stages``: for every attempted
    plan, every solver stage it ran (:class:`~gne_racing_env.games.solvers.base.Stage` s, in
    order, across warm and cold attempts; empty for planners that do not report stages).
    """

    solves: int = 0
    failures: int = 0
    solve_times: list[float] = field(default_factory=list)
    statuses: Counter = field(default_factory=Counter)
    last_status: str = "none"
    time_limits: int = 0
    stages: list[tuple] = field(default_factory=list)

    def record(self, status: str) -> None:
        self.statuses[status] += 1
        self.last_status = status


@dataclass(frozen=True)
class Plan:
    """A planner's answer: own ``inputs (N, 2)``, predicted positions ``(N+1, 2)`` per car (any
    mapping, e.g. one that computes them when read), status, wall seconds, and the solver stages
    run (see :attr:`SolveStats.stages`)."""

    converged: bool
    status: str
    inputs: np.ndarray
    positions: Mapping[str, np.ndarray]
    solve_time: float
    stages: tuple = ()


def agent_game(track: Track | str = "L", n_cars: int = 2, vehicle_params=None,
               config: GameConfig = CLOSED_LOOP_GAME, game: RacingGame | None = None) -> RacingGame:
    """The game an agent plays: ``game`` when given (agents of one configuration share it;
    the other arguments are then ignored), else a new :class:`RacingGame` on ``track`` (a
    :class:`Track` or a built-in name) with ``config`` (default :data:`CLOSED_LOOP_GAME`)."""
    if game is not None:
        if not isinstance(game, RacingGame):
            raise ValueError(f"game must be a RacingGame, got {type(game).__name__}")
        return game
    return RacingGame(make_track(track), n_cars=n_cars, vehicle_params=vehicle_params, config=config)


class MPCAgent(ABC):
    """Base of the receding-horizon agents (see the module docstring).

    Attributes:
        agent_id: own car (``car_i``); game: the :class:`RacingGame` that fixes the model
        (cars, horizon, bounds); stats: :class:`SolveStats`; :attr:`last_plan`: the predicted
        positions of every car from the latest successful plan.
    """

    def __init__(self, agent_id: str, game: RacingGame):
        if agent_id not in game.players:
            raise KeyError(f"agent_id {agent_id!r} is not a car of this game: {list(game.players)}")
        self.agent_id, self.game = agent_id, game
        self.car: CarHorizon = game.cars[agent_id]
        self.stats = SolveStats()
        self._shown: Plan | None = None  # the latest successful plan: last_plan's
        self._good: Plan | None = None
        self._age = 0

    def reset(self) -> None:
        """Forget the previous plan (a new race); statistics are kept."""
        self._shown, self._good, self._age = None, None, 0
        self._forget()

    def act(self, states) -> np.ndarray:
        """Own input ``[a, delta]`` for the cars' current 6-states ``{car: state}``.

        Raises ``KeyError``/``ValueError`` for missing cars or malformed states.
        """
        x = self.game.unwrap(states)
        start = self.start_status(x)
        if start != "ok":
            self.stats.record(start)
            self._good = None
            return self.safe_action(x)
        x = self.project(x)
        self.stats.solves += 1
        plan = self._plan(x)
        self.stats.solve_times.append(plan.solve_time)
        self.stats.stages.append(plan.stages)
        if plan.converged:
            self._shown, self._good, self._age = plan, plan, 0
            self.stats.record("solved")
            return np.clip(plan.inputs[0], self.car.params.input_low, self.car.params.input_high)
        self.stats.failures += 1
        self.stats.time_limits += plan.status == "time_limit"
        self._age += 1
        if self._good is not None and self._age < self.game.horizon:
            self.stats.record("fallback_shifted")
            return self._good.inputs[self._age].copy()
        self.stats.record("fallback_brake")
        return self.safe_action(self.game.unwrap(states))

    @property
    def last_plan(self) -> dict[str, np.ndarray]:
        """``{car: (N+1, 2)}`` predicted positions (m) of every car from the latest successful plan
        (for ``env.set_plan``; new arrays, computed when read), ``{}`` before the first."""
        if self._shown is None:
            return {}
        return {car: np.array(p, dtype=float) for car, p in self._shown.positions.items()}

    # ------------------------------------------------------------------ checks and safety
    def start_status(self, x: dict[str, np.ndarray]) -> str:
        """``"off_track"``, ``"contact"`` or ``"ok"`` for unwrapped states ``x`` (see module docstring)."""
        if abs(x[self.agent_id][3]) > self.game.track.half_width:
            return "off_track"
        if cars_in_contact(self.game.track, x, list(self.game.vehicle_params)):
            return "contact"
        return "ok"

    def project(self, x: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """States with ``e_y`` clipped into each car's lane bound (``PROJECTION_MARGIN`` inside)."""
        out = {}
        for car, state in x.items():
            bound = self.game.cars[car].e_y_max - PROJECTION_MARGIN
            out[car] = state.copy()
            out[car][3] = np.clip(state[3], -bound, bound)
        return out

    def safe_action(self, x: dict[str, np.ndarray]) -> np.ndarray:
        """Hold the lane and brake; keep the speed when the only close car is behind."""
        own = x[self.agent_id]
        close = [x[c][2] - own[2] for c in self.game.players
                 if c != self.agent_id and np.hypot(*(x[c][4:6] - own[4:6])) < self.game.d_safe]
        a = 0.0 if close and all(ds < 0 for ds in close) else self.car.params.a_min
        return self.car.lane_keeping(own, a)

    # ------------------------------------------------------------------ subclass hooks
    @abstractmethod
    def _plan(self, x: dict[str, np.ndarray]) -> Plan:
        """Solve the agent's planning problem from unwrapped states ``x``."""

    def _forget(self) -> None:
        """Drop planner warm starts (called by :meth:`reset`)."""
