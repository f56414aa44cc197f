"""Online estimation of an opponent's ``alpha`` from the states it drives through.

The model (``docs/racing.md``, "One alpha"): the opponent is a GNE-MPC agent
(:class:`~agents.gne_mpc.GNEMPCAgent`) that believes we play factor 1 and plays its own
factor ``alpha`` — ITS factor over OURS (``< 1`` aggressive, ``1`` normalized, ``> 1``
yielding) — and that may switch ``alpha`` at any time. ``alpha`` enters its game only
through the shared collision rows: while their multipliers ``sigma`` are zero, one solution
solves the game for every factor, so the opponent's input says nothing about ``alpha``.

Method: a discrete Bayesian filter (hidden Markov model) over a log-uniform grid of
``alpha`` (default 9 points over ``[0.02, 50]``), plus one "not a GNE agent" hypothesis.

- **Prediction** (the per-grid game solves). For every grid point the estimator keeps a
  replica of the opponent: a :class:`GNEMPCAgent` on the opponent's car with that alpha,
  playing the same game (:data:`~agents.base.CLOSED_LOOP_GAME` unless ``game``/``config``
  say otherwise), warm-started from its own previous solution. ``update(states)`` asks every
  replica what it would have done at the *previous* states — the same computation as the
  opponent's own when the alpha is right, projections, clipping and fallbacks included.
  **Gate**: the replica of the most probable alpha solves first; when its collision
  multipliers are all zero (``max sigma <= SIGMA_INACTIVE``) its input is every replica's
  (they are handed its solution as their next warm start) and the step costs one solve.
  Otherwise only the replicas with posterior weight ``>= min_weight`` solve; the others
  take the prediction of the nearest grid point that did (piecewise-constant in log alpha).
- **A reference** (``update(states, reference=ego.last_solution)``): the ego's own solve of
  the same game from the previous states (any factors). When its collision multipliers are
  all zero it is the gate, and the step costs no solve at all.
- **Continuation** (``continuation=True``): while the rows are active, the grid points that
  need a prediction are solved by continuation in alpha from one seed -- the reference when
  given (no replica solve), else the most probable replica's own solve -- walking outward
  along the grid, each solve warm-started from the previous one's solution at the same states
  (semismooth Newton only, :data:`CONTINUATION_NEWTON_ITER` iterations at most). The walk
  steps over the grid points below ``min_weight`` (:data:`CONTINUATION_MIN_WEIGHT` by default)
  instead of solving them on its way.
  Measured on a paper_mc race (seed 1, opponent alpha 0.2): ~5.7 ms per grid point against
  ~15 ms for a replica's solve from its own shifted history, the same first steering within
  3 mrad in 88% of the grid points (the rest mostly at alphas 20 and 50, on other solution
  branches). The replica at the right alpha is then no longer the opponent's own computation
  unless it is the seed. Without a reference (e.g. the ego did not plan) the seed is the most
  probable replica's capped warm solve (the same semismooth Newton, from its previous solution
  shifted; its full plan only before it has one). When that fails, the step carries no
  information: the filter only forgets. A full plan there, cold start included, cost 106-164
  ms (alpha_id bench, blind MPC), and one solve per replica from its own history up to ~6 s (a
  training race against the blind MPC, every replica at its 0.5 s limit).
- **Likelihood**. Each predicted input is pushed through the simulator step
  (:meth:`~gne_racing_env.racing.vehicle.Vehicle.step`, the env's 10-sub-step RK4, with its
  input and speed clipping) from the previous observed state and compared with the observed
  next state on ``[v, e_psi, s, e_y]``: Gaussian, covariance
  ``2 R + B Q B'`` with ``R`` the observation noise (speed, heading, position; the previous
  and the next state are both observed), ``B = d x_next / d u`` (finite differences) and
  ``Q`` the input noise that covers the grid's spacing and model mismatch. Comparing states,
  not recovered inputs, keeps the speed clip exact: at top speed any larger acceleration
  gives the same state and the filter learns nothing from it, as it should.
- **Not a GNE agent**: a hypothesis whose input is the posterior-mean prediction with a broad
  input noise (``other_input_noise``). An opponent that ignores the coupling (the
  opponent-blind MPC) drives the probability of this hypothesis, :attr:`p_other`, up once
  the collision rows are active, and leaves the grid posterior near where it was.
- **Forgetting**: before every update the belief is mixed with the prior,
  ``p <- (1 - h) p + h prior`` with ``h = switch_rate`` per step (a Markov switch model), so
  a switched opponent is followed, and a belief drifts back toward the prior without
  information.

The point estimate :attr:`alpha` is the posterior median, :meth:`interval` a central
credible interval. Per step the filter reports what it learned: :attr:`last_information` is the
Kullback-Leibler divergence (nats) of the alpha posterior from its prediction;
:attr:`informative` latches once a step carried more than ``INFORMATIVE_NATS``.
Units: SI; alpha is dimensionless, intervals are in alpha (not log alpha).
"""
from __future__ import annotations

import time
from collections.abc import Mapping, Sequence

import numpy as np

from gne_racing_env.checks import positive_float, positive_int
from gne_racing_env.racing.game import GameConfig, RacingGame, RacingSolution
from gne_racing_env.racing.track import Track
from gne_racing_env.racing.vehicle import Vehicle, VehicleParams

from .base import CLOSED_LOOP_GAME, agent_game
from .gne_mpc import GNEMPCAgent

#: The prior's alpha range (log-uniform): the project's alpha range.
ALPHA_RANGE = (0.02, 50.0)
#: Grid points over :data:`ALPHA_RANGE` by default (log spacing 0.98: 0.02, 0.053, 0.14, ..., 50).
GRID_SIZE = 9
#: Collision multipliers at or below this count as inactive (the gate; solver noise is ~1e-16).
SIGMA_INACTIVE = 1e-8
#: A step that moved the alpha posterior by more than this (KL, nats) was informative.
INFORMATIVE_NATS = 0.01
#: The natural-residual tolerance of the continuation solves (``continuation=True``; at least
#: ``tol``). They predict inputs, and the filter compares those with ``input_noise`` (3 mrad of
#: steering): measured on the alpha_id bench's 20 starts, 1e-4 instead of 1e-6 gives the same
#: estimates at a 0.78x update time, and 1e-3 is no faster (docs/reading_the_opponent.md).
CONTINUATION_TOL = 1e-4
#: Newton iterations a continuation solve may take (``continuation=True``); one that has not
#: converged by then ends its direction of the walk, without the MCP portfolio's interior point.
#: Measured on 1,507 recorded continuation solves (linearized rows): 93% converge within 15
#: iterations, and the 7% that do not cost the portfolio 20 ms each in its interior point. On the
#: alpha_id bench's 100 starts per kind the update mean falls to 0.75-0.9x and its p99 to half,
#: err@1 s moves by at most 0.05, and the 90% coverage for alpha 0.05 and 0.2 rises from 91-94% to
#: 98-99%: the portfolio's rescues narrowed those intervals (docs/reading_the_opponent.md).
CONTINUATION_NEWTON_ITER = 15
#: ``min_weight``'s default: while the collision rows are active, the replicas below this
#: posterior weight copy the nearest solved replica's prediction instead of solving.
MIN_WEIGHT = 0.02
#: ``min_weight``'s default with ``continuation=True``, whose walk steps over the points below
#: it. Measured on the alpha_id bench (docs/reading_the_opponent.md): against 0.02 and a walk
#: through every grid point on its way, the update takes 0.5-0.74x the time (100 starts per
#: opponent kind: 1.3-2.7 ms for the GNE opponents, 1.7-3.5 ms in a slower hour), err@1 s stays
#: within 0.06 of the old one and coverage within two races. 0.2 learns nothing: it lies above
#: every weight of the 9-point prior.
CONTINUATION_MIN_WEIGHT = 0.1
#: Finite-difference step of ``d x_next / d u`` ([m/s^2, rad]).
_FD_STEP = np.array([1e-4, 1e-5])
#: Compared state components: the first four, v, e_psi, s, e_y.
_COMPARED = 4


class AlphaEstimator:
    """Bayesian filter over ``log alpha`` of ``opponent`` (see the module docstring).

    Args:
        ego, opponent: our car and the opponent's (``car_i`` names of the game).
        track, vehicle_params, config: the game the opponent is believed to play (as
            :func:`~agents.base.agent_game`); ``game``: share an already built
            :class:`RacingGame` instead (the other game arguments are then ignored).
        grid_size: number of log-uniform grid points over ``alpha_range``.
        alpha_range: ``(low, high)`` of the log-uniform prior.
        switch_rate: probability per step (0.1 s) that the opponent re-draws its alpha from
            the prior (the forgetting); 0 never forgets.
        input_noise: ``(a, delta)`` standard deviations (m/s^2, rad) of the opponent's input
            around the prediction of the right grid point (grid spacing, model mismatch).
        observation_noise: ``(speed, heading, position)`` standard deviations (m/s, rad, m)
            of the observed states; a small floor for exact observations.
        p_other: prior probability that the opponent is not a GNE agent at all.
        other_input_noise: ``(a, delta)`` standard deviations of that hypothesis's input.
        outlier_rate: probability that one step's input of a GNE opponent is an outlier for
            its own alpha (a fallback, another solution branch), scored with the broad model.
        min_weight: while the collision rows are active, only the replicas with at least this
            posterior weight solve (and the most probable one); the others take the prediction
            of the nearest replica (in the grid) that solved, and are warm-started from the first
            replica's solution. 0 solves them all. ``None``: :data:`MIN_WEIGHT`, or
            :data:`CONTINUATION_MIN_WEIGHT` with ``continuation``.
        continuation: predict the active steps by continuation in alpha from one seed (module
            docstring) instead of one solve per replica from its own history.
        substeps: RK4 sub-steps of the simulator the states come from (the env's 10).
        tol, time_limit: the replicas' solver tolerance and per-solve wall limit (s), as the
            opponent's :class:`GNEMPCAgent`.

    Attributes (diagnostics; set by :meth:`reset` and :meth:`update`):
        grid, prior, posterior: the grid of alphas, the prior weights, the current weights
        (given that the opponent is a GNE agent); p_other: probability that it is not;
        last_information / information: KL (nats) of the latest / every update;
        last_gated: whether the latest update was one gate solve (collision rows inactive);
        last_predictions: ``(K, 2)`` predicted opponent inputs of the latest update;
        replicas: the grid's :class:`GNEMPCAgent`; solves: replica solves so far;
        update_times: CPU seconds of every :meth:`update` (``time.process_time``).
    """

    def __init__(self, ego: str = "car_0", opponent: str = "car_1", track: Track | str = "L",
                 vehicle_params: VehicleParams | Sequence[VehicleParams] | None = None,
                 game: RacingGame | None = None, config: GameConfig = CLOSED_LOOP_GAME, grid_size: int = GRID_SIZE,
                 alpha_range: tuple[float, float] = ALPHA_RANGE, switch_rate: float = 0.02,
                 input_noise: tuple[float, float] = (0.05, 0.003),
                 observation_noise: tuple[float, float, float] = (1e-3, 1e-3, 1e-3),
                 p_other: float = 0.05, other_input_noise: tuple[float, float] = (1.0, 0.1),
                 outlier_rate: float = 0.05, min_weight: float | None = None, continuation: bool = False,
                 substeps: int = 10, tol: float = 1e-6, time_limit: float = 0.5):
        self.game = agent_game(track, 2, vehicle_params, config, game)
        for name, car in (("ego", ego), ("opponent", opponent)):
            if car not in self.game.players:
                raise ValueError(f"{name} {car!r} is not a car of the game: {list(self.game.players)}")
        if ego == opponent:
            raise ValueError(f"ego and opponent must differ, both are {ego!r}")
        self.ego, self.opponent = ego, opponent
        low, high = (positive_float("alpha_range[0]", alpha_range[0]), positive_float("alpha_range[1]", alpha_range[1]))
        if not low < high:
            raise ValueError(f"alpha_range must be (low, high) with low < high, got {alpha_range!r}")
        n = positive_int("grid_size", grid_size)
        if n < 2:
            raise ValueError(f"grid_size must be at least 2, got {n}")
        if not 0.0 <= switch_rate < 1.0:
            raise ValueError(f"switch_rate must be in [0, 1), got {switch_rate!r}")
        for name, value in (("p_other", p_other), ("outlier_rate", outlier_rate)):
            if not 0.0 < value < 1.0:
                raise ValueError(f"{name} must be in (0, 1), got {value!r}")
        if min_weight is None:
            min_weight = CONTINUATION_MIN_WEIGHT if continuation else MIN_WEIGHT
        if not 0.0 <= min_weight < 1.0:
            raise ValueError(f"min_weight must be in [0, 1), got {min_weight!r}")
        self.outlier_rate, self.min_weight = float(outlier_rate), float(min_weight)
        self.continuation, self.tol, self.time_limit = bool(continuation), float(tol), time_limit
        self.range = (low, high)
        self.log_grid = np.linspace(np.log(low), np.log(high), n)
        #: The grid of alphas (the opponent's factor over ours).
        self.grid = np.exp(self.log_grid)
        # cells of the piecewise-uniform density over log alpha: edges at the midpoints
        self._edges = np.concatenate([[self.log_grid[0]], (self.log_grid[1:] + self.log_grid[:-1]) / 2,
                                      [self.log_grid[-1]]])
        widths = np.diff(self._edges)
        #: Prior weights of the grid points (log-uniform over the range: cell widths).
        self.prior = widths / widths.sum()
        self.switch_rate, self.p_other_prior = float(switch_rate), float(p_other)
        self._q = np.square([positive_float("input_noise", v) for v in input_noise])  # (diagonals)
        self._q_other = np.square([positive_float("other_input_noise", v) for v in other_input_noise])
        speed, heading, position = (positive_float("observation_noise", v) for v in observation_noise)
        self._r = 2.0 * np.diag(np.square([speed, heading, position, position]))
        params = self.game.vehicle_params[self.game.players.index(opponent)]
        self._sim = Vehicle(self.game.track, params, self.game.dt, substeps)
        self._low, self._high = params.input_low, params.input_high
        self.replicas = [GNEMPCAgent(opponent, alpha=float(a), game=self.game, tol=tol, time_limit=time_limit)
                         for a in self.grid]
        self._started = False
        self.update_times: list[float] = []
        self.solves = 0

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """A new race: belief back to the prior, replicas' warm starts forgotten.

        ``update_times`` and ``solves`` keep counting across races.
        """
        self.posterior = self.prior.copy()
        self.p_other = self.p_other_prior
        self._prev: dict[str, np.ndarray] | None = None
        for replica in self.replicas:
            replica.reset()
        self.informative = False
        self.last_information = 0.0
        self.information: list[float] = []
        self.last_predictions = np.full((len(self.grid), 2), np.nan)
        self.last_gated = False
        self._started = True

    @property
    def alpha(self) -> float:
        """Point estimate of the opponent's alpha: the posterior median (1 at the default prior).

        The median minimizes the expected ``|log alpha_hat - log alpha|``, the error the
        alpha_id bench scores. Measured there (100 starts per opponent kind): err@1 s 0.04-0.36
        against 0.09-0.44 for the posterior geometric mean, which is pulled toward the prior's
        centre by the weight left in the far cells (docs/reading_the_opponent.md).
        """
        return self._quantile(0.5)

    @property
    def log_std(self) -> float:
        """Posterior standard deviation of ``log alpha`` (piecewise-uniform cells)."""
        self._require_reset()
        lo, hi = self._edges[:-1], self._edges[1:]
        second = (lo ** 2 + lo * hi + hi ** 2) / 3
        mean = self._cell_means() @ self.posterior
        return float(np.sqrt(max(second @ self.posterior - mean ** 2, 0.0)))

    def interval(self, level: float = 0.9) -> tuple[float, float]:
        """Central ``level`` credible interval ``(low, high)`` of alpha.

        The posterior is a density uniform in ``log alpha`` within each grid point's cell
        (edges halfway between grid points, the end cells ending at the range); at the prior
        this is the log-uniform prior's interval, e.g. ``(0.0295, 33.9)`` for 0.9 over
        ``[0.02, 50]``.
        """
        if not 0.0 < level < 1.0:
            raise ValueError(f"level must be in (0, 1), got {level!r}")
        return self._quantile((1 - level) / 2), self._quantile((1 + level) / 2)

    def _quantile(self, q: float) -> float:
        """The ``q`` quantile of alpha under the piecewise-uniform posterior (see :meth:`interval`)."""
        self._require_reset()
        cdf = np.concatenate([[0.0], np.cumsum(self.posterior)])
        return float(np.exp(np.interp(q, cdf, self._edges)))

    def _cell_means(self) -> np.ndarray:
        return (self._edges[:-1] + self._edges[1:]) / 2

    def _require_reset(self) -> None:
        if not self._started:
            raise ValueError("AlphaEstimator: call reset() before update() or reading the estimate")

    # ------------------------------------------------------------------ filtering
    def update(self, states: Mapping, reference: RacingSolution | None = None) -> float:
        """Take the cars' 6-states ``{car: [v, e_psi, s, e_y, X, Y]}`` after a reset or an env step.

        The first call after :meth:`reset` only stores the states; every later one compares
        the opponent's move since the previous call with each grid point's prediction.
        ``reference``: a converged solve of this estimator's game from the *previous* states
        (those of the previous call), e.g. the ego's ``last_solution`` before it plans again;
        it saves solves (module docstring) and changes nothing else.
        Returns :attr:`last_information` (nats). Raises ``ValueError`` before :meth:`reset`,
        for a missing or unknown car, for non-finite or malformed states, or for a reference
        that is not a converged solve from the previous states.
        """
        self._require_reset()
        if not isinstance(states, Mapping):
            raise ValueError(f"states must be a dict {{car: 6-state}}, got {type(states).__name__}")
        try:
            x = self.game.unwrap(states)
        except KeyError as exc:
            raise ValueError(f"AlphaEstimator.update: {exc.args[0]}") from None
        start = time.process_time()
        self.last_information = 0.0
        if self._prev is not None:
            self._filter(self._prev, x, reference)  # (a bad reference raises before any change)
        self._prev = x
        self.update_times.append(time.process_time() - start)
        return self.last_information

    def _filter(self, prev: dict[str, np.ndarray], x: dict[str, np.ndarray], reference) -> None:
        predictions = self._predict(prev, reference)
        # forgetting: the opponent may have re-drawn its alpha (and its kind) from the prior
        h = self.switch_rate
        belief = (1 - self.p_other) * self.posterior
        belief = (1 - h) * belief + h * (1 - self.p_other_prior) * self.prior
        other = (1 - h) * self.p_other + h * self.p_other_prior
        predicted = belief / belief.sum()
        if predictions is None:  # nothing predicted (see _predict): the forgetting alone
            self.last_predictions = np.full((len(self.grid), 2), np.nan)
            self.posterior, self.p_other = predicted, float(other / (other + belief.sum()))
            self.last_information = 0.0
            self.information.append(0.0)
            return
        self.last_predictions = predictions
        loglik, loglik_other = self._loglik(prev[self.opponent], x[self.opponent], predictions)
        with np.errstate(divide="ignore"):
            log_joint = np.log(belief) + loglik
        log_other = np.log(other) + loglik_other
        top = log_joint.max()
        self.posterior = np.exp(log_joint - top)
        self.posterior /= self.posterior.sum()
        log_grid_total = top + np.log(np.sum(np.exp(log_joint - top)))
        self.p_other = float(np.exp(log_other - np.logaddexp(log_grid_total, log_other)))  # no overflow
        nonzero = self.posterior > 0
        kl = np.sum(self.posterior[nonzero] * np.log(self.posterior[nonzero] / predicted[nonzero]))
        self.last_information = max(float(kl), 0.0)  # KL >= 0; rounding gives -1e-17
        self.information.append(self.last_information)
        self.informative |= self.last_information > INFORMATIVE_NATS

    def _predict(self, prev: dict[str, np.ndarray], reference) -> np.ndarray | None:
        """Every grid point's input ``(K, 2)`` at the previous states (module docstring);
        ``None`` when continuation has no seed (the step tells nothing)."""
        pilot = self.replicas[0]
        # the opponent plans from these states (not off track, no contact): only needed with a
        # reference or for continuation
        planned = (reference is not None or self.continuation) and pilot.start_status(prev) == "ok"
        if reference is not None and planned:  # (else the opponent brakes: the replicas say so, unsolved)
            self._check_reference(reference, pilot.project(prev))
            if np.max(reference.solution.sigma, initial=0.0) <= SIGMA_INACTIVE:
                return self._gate(reference)
        need = self.posterior >= self.min_weight
        if self.continuation and planned and reference is not None:
            self.last_gated = False
            return self._nearest(self._continue(pilot.project(prev), reference, self._log_alpha(reference), need))
        first = int(np.argmax(self.posterior))
        pilot = self.replicas[first]
        if self.continuation and planned and pilot.last_solution is not None:
            return self._continue_from_pilot(pilot.project(prev), pilot, first, need)
        u = np.full((len(self.replicas), 2), np.nan)
        u[first] = pilot.act(prev)
        self.solves += 1
        sol = pilot.last_solution
        self.last_gated = bool(pilot.stats.last_status == "solved" and sol is not None
                               and np.max(sol.solution.sigma, initial=0.0) <= SIGMA_INACTIVE)
        if self.continuation and planned and pilot.stats.last_status == "solved" and not self.last_gated:
            chained = self._continue(pilot.project(prev), sol, self.log_grid[first], need)
            chained[first] = u[first]
            return self._nearest(chained)
        if self.continuation and planned and pilot.stats.last_status != "solved":
            # the pilot fell back: every grid point predicts its input (the step tells nothing
            # about alpha) instead of one solve per replica from its own history
            return np.tile(u[first], (len(self.replicas), 1))
        for k, replica in enumerate(self.replicas):
            if k == first:
                continue
            if self.last_gated:
                u[k] = u[first]
            elif need[k]:
                u[k] = replica.act(prev)
                self.solves += 1
                continue
            # the pilot's solution is the next warm start of the replicas that did not solve:
            # continuation in the factors from the current state
            replica.last_solution = sol
        return self._nearest(u)

    def _continue_from_pilot(self, x: dict[str, np.ndarray], pilot: GNEMPCAgent, k: int,
                             need: np.ndarray) -> np.ndarray | None:
        """Continuation without a reference: the seed is ``pilot``'s (grid point ``k``) capped warm
        solve from the projected states ``x``; ``None`` when it fails."""
        seed = self._capped_solve(x, k, self.game.shift(pilot.last_solution, x))
        if not seed.converged:
            self.last_gated = False
            return None
        if np.max(seed.solution.sigma, initial=0.0) <= SIGMA_INACTIVE:
            return self._gate(seed)
        self.last_gated = False
        return self._nearest(self._continue(x, seed, self.log_grid[k], need))

    def _gate(self, sol: RacingSolution) -> np.ndarray:
        """A solve with inactive collision rows (the gate): its input is every grid point's
        prediction, and it is every replica's next warm start."""
        self.last_gated = True
        for replica in self.replicas:
            replica.last_solution = sol
        return np.tile(self._applied(sol), (len(self.replicas), 1))

    def _capped_solve(self, x: dict[str, np.ndarray], k: int, guess) -> RacingSolution:
        """Grid point ``k``'s game from the projected states ``x`` by semismooth Newton from
        ``guess`` (a :class:`~gne_racing_env.games.Solution`), to :data:`CONTINUATION_TOL` in at most
        :data:`CONTINUATION_NEWTON_ITER` iterations."""
        self.solves += 1
        return self.game.solve(x, factors=self.game.alpha_factors(self.opponent, float(self.grid[k])),
                               initial_guess=guess, method="semismooth_newton", tol=max(self.tol, CONTINUATION_TOL),
                               max_iter=CONTINUATION_NEWTON_ITER, time_limit=self.time_limit)

    def _continue(self, x: dict[str, np.ndarray], seed, seed_log_alpha: float, need: np.ndarray) -> np.ndarray:
        """Inputs ``(K, 2)`` (``nan``: not solved) by continuation in alpha from ``seed`` (a solve
        from the projected states ``x`` at ``log alpha = seed_log_alpha``): outward along the
        grid from the seed's nearest grid point through the points that ``need`` one (the others
        are stepped over), each solve a semismooth Newton warm-started from the previous one (to
        :data:`CONTINUATION_TOL`, at most :data:`CONTINUATION_NEWTON_ITER` iterations); a failed
        solve ends its direction. At least one entry is finite."""
        k0 = int(np.argmin(np.abs(self.log_grid - seed_log_alpha)))
        need = need.copy()
        need[k0] = True
        u = np.full((len(self.grid), 2), np.nan)
        reached = {}
        if abs(self.log_grid[k0] - seed_log_alpha) < 1e-12:
            u[k0], reached[k0] = self._applied(seed), seed
        for path in (range(k0, len(self.grid)), range(k0, -1, -1)):
            guess = seed
            for k in (k for k in path if need[k]):
                if k not in reached:
                    sol = self._capped_solve(x, k, guess.solution)
                    if not sol.converged:
                        break
                    u[k], reached[k] = self._applied(sol), sol
                guess = reached[k]
        for k, replica in enumerate(self.replicas):
            replica.last_solution = reached.get(k, seed)
        if not reached:  # an off-grid seed and every solve failed: the seed's input stands for the grid
            u[k0] = self._applied(seed)
        return u

    def _nearest(self, u: np.ndarray) -> np.ndarray:
        """Each grid point's input, or the nearest (in the grid) solved one's where it has none."""
        solved = np.flatnonzero(np.isfinite(u[:, 0]))
        nearest = solved[np.argmin(np.abs(np.arange(len(u))[:, None] - solved[None, :]), axis=1)]
        return u[nearest]

    def _applied(self, sol: RacingSolution) -> np.ndarray:
        """The opponent's first input of a solve, clipped as the agent applies it."""
        return np.clip(sol.inputs[self.opponent][0], self._low, self._high)

    def _log_alpha(self, sol: RacingSolution) -> float:
        """``log`` of the opponent's factor over ours in a solve."""
        factors = sol.solution.factors
        return float(np.log(np.mean(factors[self.opponent]) / np.mean(factors[self.ego])))

    def _check_reference(self, reference, x: dict[str, np.ndarray]) -> None:
        """``ValueError`` unless ``reference`` is a converged solve from the projected states ``x``."""
        if not isinstance(reference, RacingSolution) or not reference.converged:
            raise ValueError("reference must be a converged RacingSolution of the estimator's game")
        params = reference.solution.params  # its start states (the trajectories' first rows)
        for car, state in x.items():
            start = params.get(f"x0_{car}")
            if start is None or np.abs(start[:4] - state[:4]).max() > 1e-9:
                raise ValueError("reference was not solved from the previous states given to update()")

    def _loglik(self, prev: np.ndarray, observed: np.ndarray, predictions: np.ndarray):
        """Gaussian log-likelihoods of the observed next state under each prediction and under "other"."""
        k = len(predictions)
        u = np.clip(predictions, self._low, self._high)
        # a run of equal inputs simulated once (grid points often share one: a gated step, nearest
        # fills); the last simulated input is "other"'s, the posterior-mean prediction
        first = np.ones(k, dtype=bool)
        first[1:] = np.any(u[1:] != u[:-1], axis=1)
        row = np.cumsum(first) - 1
        m = int(row[-1]) + 2
        steps = np.empty((3 * m, 2))
        steps[:m - 1] = u[first]
        steps[m - 1] = self.posterior @ u
        steps[m:2 * m] = steps[:m] + [_FD_STEP[0], 0.0]
        steps[2 * m:] = steps[:m] + [0.0, _FD_STEP[1]]
        nxt = self._sim.step_batch(np.broadcast_to(prev, (3 * m, 6)), steps)  # (finite: checked by update)
        base = nxt[:m, :_COMPARED]
        d_a = (nxt[m:2 * m, :_COMPARED] - base) / _FD_STEP[0]  # columns of B = d x_next / d u
        d_delta = (nxt[2 * m:, :_COMPARED] - base) / _FD_STEP[1]
        residual = observed[:_COMPARED] - base
        residual[:, 2] = self.game.track.signed_gap(observed[2], base[:, 2])
        # 2R + B Q B' with Q diagonal: the grid's input noise, "other"'s for the last input
        q_a, q_delta = np.full(m, self._q[0]), np.full(m, self._q[1])
        q_a[-1], q_delta[-1] = self._q_other
        cov = self._r + ((q_a[:, None] * d_a)[:, :, None] * d_a[:, None, :]
                         + (q_delta[:, None] * d_delta)[:, :, None] * d_delta[:, None, :])
        sol = np.linalg.solve(cov, residual[:, :, None])[:, :, 0]
        _, logdet = np.linalg.slogdet(cov)
        loglik = -0.5 * (np.sum(residual * sol, axis=1) + logdet)
        other = float(loglik[-1])
        # a step's input may be an outlier for the right alpha (a fallback, another solution
        # branch): each grid point's likelihood is a mixture with the broad one
        robust = np.logaddexp(np.log1p(-self.outlier_rate) + loglik[row], np.log(self.outlier_rate) + other)
        return robust, other
