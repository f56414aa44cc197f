"""``AlphaSelect-v0`` and ``AlphaSelect-v1``: choose the ego's aggressiveness ``alpha`` online
against an unknown opponent.

A single-agent Gymnasium env over the two-car racing env. The ego (``car_0``) is a
GNE-MPC agent (:class:`agents.GNEMPCAgent`) whose ``alpha`` (own factor over the
opponent's; ``< 1`` aggressive, ``> 1`` yielding) is the action, re-chosen every
``k`` race steps of 0.1 s. The opponent (``car_1``) is drawn per episode from an opponent
population (:mod:`agents.opponents`: fixed-alpha GNE-MPC agents over a log
range, agents that switch aggressiveness mid-race, the opponent-blind MPC), the start from
the paper's Monte Carlo sampler (:func:`sample_paper_mc`, top speeds :data:`PAPER_MC_V_MAX`),
both from the env's seeded generator. The two versions (``version=``) differ in the
observation and in the default crash penalty; ``v1`` also reads the opponent with an
:class:`agents.AlphaEstimator` (which costs time, see ``train/models/README.md``).

**Action**: one float in ``[-1, 1]``, mapped log-uniformly to ``alpha`` in
``[ALPHA_MIN, ALPHA_MAX] = [0.02, 50]`` (:func:`agents.meta_alpha.action_to_alpha`; ``0`` is
``alpha = 1``). Non-finite actions raise ``ValueError``; finite ones outside ``[-1, 1]`` are clipped.

**Observation** (float32; 16 entries in ``v0``, 20 in ``v1``), built by
:class:`agents.meta_alpha.AlphaObserver` (made by :func:`agents.meta_alpha.make_observer`,
as :class:`agents.MetaAlphaAgent` makes its own, so a policy sees the same thing in races)::

    idx   name        meaning                                               units, scaling
    [0]   gap         s_ego - s_opp, the shortest signed distance along     m
                      the track (> 0: the ego is ahead)
    [1]   e_y_ego     ego lateral offset (left positive)                    over the half width H
    [2]   e_y_opp     opponent lateral offset                               over H
    [3]   v_ego       ego speed                                             m/s
    [4]   dv          v_opp - v_ego                                         m/s
    [5]   e_psi_ego   ego heading error                                     rad
    [6]   e_psi_opp   opponent heading error                                rad
    [7:10] kappa      track curvature at s_ego + 0.5, 1, 2 m                1/m
    [10]  acc_opp     the opponent's acceleration over the last step        m/s^2
    [11]  yield_opp   the opponent's lateral speed away from the ego over   m/s
                      the last step (> 0: it moves out of the ego's way)
    [12]  acc_ema     exponential average of acc_opp (weight                m/s^2
                      EMA_WEIGHT = 0.5 on the newest)
    [13]  yield_ema   exponential average of yield_opp                      m/s
    [14]  action      the ego's current alpha as an action value            log alpha / log 50,
                      (alpha_to_action)                                     in [-1, 1], 0 = alpha 1
    [15]  time_left   race steps left over the race length                  1 at the start, 0 at the end
    -- v1 only: the AlphaEstimator's reading of the opponent, updated after reset and after every race step
    [16]  alpha_hat   log of the estimate of the opponent's alpha (its      log alpha / log 50,
                      factor over the ego's; the consistent answer is the   in [-1, 1]; 0 at the prior
                      ego action -obs[16])
    [17]  width       log(high / low) of its 90% credible interval          over log 50: 1.80 at the
                                                                            prior, 0 when certain
    [18]  informative 1 once a step has told the estimator something        0 or 1
                      (INFORMATIVE_NATS; latches for the race), else 0
    [19]  p_other     probability that the opponent is not a GNE agent at   in [0, 1]; 0.05 at
                      all (the estimator's "other" hypothesis: e.g. the     the prior
                      opponent-blind MPC)

The behaviour entries [10:14] are 0 before the first step.

**Reward** per decision (m and unitless bonuses): the change of the gap ``s_ego - s_opp``
over the decision's race steps; at the end of the race ``+WIN_REWARD`` (1) for a win (ego
ahead, no contact, on the track) and ``-WIN_REWARD`` otherwise; ``-crash_penalty`` more when
the ego touches the opponent or leaves the track (the episode then ends at once). A race's
return is therefore ``final gap - initial gap +- 1`` (``- crash_penalty`` after a crash).

The default crash penalty is the version's (:data:`DEFAULT_CRASH_PENALTY`):

- ``v0``: :data:`CRASH_PENALTY` = 4 (the shipped policy's task).
- ``v1``: :data:`CRASH_PENALTY_V1` = 10, so that no measured strategy that crashes more than the
  normalized agent (alpha = 1) scores more. The goal is to win more than every fixed alpha at
  a crash rate no higher than the normalized agent's, so a crash has to cost more than the
  return it can buy. Measured on the 300 held-out races of ``train/models/evaluation`` (every
  strategy from the same starts), each strategy that crashed more than alpha = 1 gained
  return without the penalty (gap gain +- 1) at a rate per extra crash of 2.3 (the shipped
  meta-policy), 6.1 (alpha = 0.05: +0.20 per race for +3.3 points of crashes) and 7.9 (the
  best fixed alpha per opponent type, in hindsight). With 4 each of the latter two scored above
  alpha = 1; with 10 all three score below it (for alpha = 0.05: 0.20 - 10 x 0.033 = -0.13
  per race). In one race a crash then costs ten times the win bonus. The exchange rates are
  estimates (the one of alpha = 0.05 has a 95% upper bound of ~11), so "cannot come out
  ahead" holds for the measured trades, not for every conceivable one. The price: at a 5%
  crash rate the penalty adds 10^2 x 0.05 x 0.95 = 4.8 to a race's return variance (0.8
  with 4; the return's variance without it is ~2).

**Episode**: ``steps`` race steps (default :data:`RACE_STEPS` = 60, 6 s: from the paper's
starts the 2 s race of the paper cannot be won by any alpha -- see the README's Monte Carlo
section -- while 6 s races leave about a fifth of them to play for), i.e.
``ceil(steps / k)`` decisions; it *terminates* at the end of the race (the time left is
observed, so this is a true terminal state) or at an ego crash / off-track.

**Info**: ``alpha`` (used at the last decision), ``gap`` (m), ``opponent`` (its type),
``crash``, ``offtrack`` and, at the end, ``win``.

**Reset** ``options``: ``opponent`` (an :class:`OpponentSpec`) and/or ``initial_states``
(``{car: 6-state}``) replace the random draws.
"""
from __future__ import annotations

import math
import numbers

import gymnasium
import numpy as np
from gymnasium.spaces import Box

from agents import EGO, OPPONENT, GNEMPCAgent
from agents.base import closed_loop_config
from agents.meta_alpha import RACE_STEPS, action_to_alpha, make_observer
from agents.opponents import Opponent, OpponentSpec, parse_population, sample_opponent

from ..checks import positive_int
from ..envs import parallel_env
from ..racing.scenarios import PAPER_MC_V_MAX, sample_paper_mc
from ..racing.track import Track, make_track

WIN_REWARD = 1.0
#: ``AlphaSelect-v0``'s crash penalty; ``v1``'s (module docstring: why 10).
CRASH_PENALTY, CRASH_PENALTY_V1 = 4.0, 10.0
DEFAULT_CRASH_PENALTY = {"v0": CRASH_PENALTY, "v1": CRASH_PENALTY_V1}


def check_crash_penalty(value) -> float:
    """``value`` as a crash penalty (a finite number >= 0), else ``ValueError``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (np.isfinite(value) and value >= 0):
        raise ValueError(f"crash_penalty must be a finite number >= 0, got {value!r}")
    return float(value)


def crash_penalty_of(version: str, value=None) -> float:
    """The crash penalty of ``AlphaSelect-<version>``: ``value`` checked (:func:`check_crash_penalty`),
    or the version's :data:`DEFAULT_CRASH_PENALTY` when ``None``; ``ValueError`` for an unknown version."""
    if version not in DEFAULT_CRASH_PENALTY:
        raise ValueError(f"version must be one of {', '.join(DEFAULT_CRASH_PENALTY)}, got {version!r}")
    return check_crash_penalty(DEFAULT_CRASH_PENALTY[version] if value is None else value)


class AlphaSelectEnv(gymnasium.Env):
    """Pick the ego's alpha every ``k`` steps (see the module docstring for spaces and rewards).

    Args:
        track: a built-in track name or a :class:`Track` (default the L track).
        k: race steps per decision (>= 1). steps: race steps per episode (>= 1).
        population: opponent types, a name of :data:`agents.opponents.POPULATIONS`
            or a comma-separated list (default ``"mixed"``, all types).
        v_max: top speeds (m/s) of ego and opponent. render_mode: ``None`` or ``"rgb_array"``.
        crash_penalty: the extra terminal penalty of an ego crash or off-track (>= 0; ``None``:
            the version's :data:`DEFAULT_CRASH_PENALTY`).
        version: ``"v0"`` (``AlphaSelect-v0``) or ``"v1"`` (``AlphaSelect-v1``: the estimator's
            entries in the observation).
        collision: the racing game's collision rows, ``"exact"`` or ``"linearized"``
            (:class:`~gne_racing_env.racing.game.GameConfig`; linearized races are about twice as fast).
        continuation: ``v1`` only: the estimator predicts the interacting steps by continuation in
            alpha (``AlphaEstimator(continuation=True)``, cheaper; see docs/reading_the_opponent.md).

    Attributes: ``observer`` (its ``estimator``: the ``v1`` :class:`agents.AlphaEstimator`).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, track: Track | str = "L", k: int = 1, steps: int = RACE_STEPS, population="mixed",
                 v_max=PAPER_MC_V_MAX, render_mode: str | None = None, crash_penalty: float | None = None,
                 version: str = "v0", collision: str = "exact", continuation: bool = False):
        self.crash_penalty, self.version = crash_penalty_of(version, crash_penalty), version
        config = closed_loop_config(collision)  # ValueError for an unknown collision model
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.k, self.steps = positive_int("k", k), positive_int("steps", steps)
        self.population = parse_population(population)
        self.render_mode = render_mode
        self.race = parallel_env(track=make_track(track), n_cars=2,
                                 v_max=v_max, max_steps=self.steps, render_mode=render_mode)
        self.track = self.race.track
        # no wall-clock budget: an episode does not depend on the machine's load
        self.ego = GNEMPCAgent(EGO, track=self.track, vehicle_params=self.race.params, time_limit=math.inf,
                               config=config)
        self.opponent = Opponent(OPPONENT, self.track, self.race.params, game=self.ego.game, time_limit=math.inf)
        # the estimator shares the ego's game and, like the agents, has no wall-clock budget
        self.observer = make_observer(version, self.ego.game, EGO, OPPONENT, time_limit=math.inf,
                                      continuation=continuation)
        self.action_space = Box(-1.0, 1.0, (1,), np.float32)
        self.observation_space = Box(-np.inf, np.inf, (self.observer.dim,), np.float32)
        self._t, self._done = 0, True

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        spec = options.get("opponent")
        if spec is None:
            spec = sample_opponent(self.np_random, self.population, self.steps)
        elif not isinstance(spec, OpponentSpec):
            raise ValueError(f"options['opponent'] must be an OpponentSpec, got {type(spec).__name__}")
        start = options.get("initial_states")
        if start is None:
            start = sample_paper_mc(self.track, self.np_random)
        self.opponent.set_spec(spec)
        self.opponent.reset()
        self.ego.reset()
        self.ego.alpha = 1.0
        _, infos = self.race.reset(options={"initial_states": start})
        states = self.race.states
        self.observer.reset(states)
        self._initial_gap = self._gap = self.track.signed_gap(states[EGO][2], states[OPPONENT][2])
        self._progress = {car: 0.0 for car in (EGO, OPPONENT)}
        self._t, self._done = 0, False
        info = {"alpha": self.ego.alpha, "gap": self._gap, "opponent": spec.kind, "crash": False, "offtrack": False}
        return self.observer.observation(self.ego.alpha, 1.0), info

    def step(self, action):
        if self._done:
            raise ValueError("the episode is over: call reset()")
        self.ego.alpha = action_to_alpha(action)
        gap_before, crash, offtrack = self._gap, False, False
        for _ in range(min(self.k, self.steps - self._t)):
            states = self.race.states
            actions = {car: (self.ego if car == EGO else self.opponent).act(states) for car in self.race.agents}
            _, _, _, _, infos = self.race.step(actions)
            self._t += 1
            for car, info in infos.items():
                self._progress[car] = info["progress"]
            # the ego's plan from the states before the step: the estimator's reference
            self.observer.update(self.race.states, reference=self.ego.last_act_solution)
            crash, offtrack = bool(infos[EGO]["contact"]), bool(infos[EGO]["off_track"])
            if crash or offtrack or EGO not in self.race.agents:  # crashed, or finished an open track
                break
        self._gap = self._initial_gap + self._progress[EGO] - self._progress[OPPONENT]
        reward = self._gap - gap_before
        over = crash or offtrack or self._t >= self.steps or EGO not in self.race.agents
        info = {"alpha": self.ego.alpha, "gap": self._gap, "opponent": self.opponent.spec.kind, "crash": crash,
                "offtrack": offtrack}
        if over:
            win = self._gap > 0 and not crash and not offtrack
            reward += WIN_REWARD if win else -WIN_REWARD
            reward -= self.crash_penalty if (crash or offtrack) else 0.0
            info["win"] = win
        self._done = over
        obs = self.observer.observation(self.ego.alpha, 1.0 - self._t / self.steps)
        return obs, float(reward), over, False, info

    def render(self):
        return self.race.render() if self.render_mode == "rgb_array" else None

    def close(self):
        self.race.close()
