"""The opponent population of the alpha-selection study: who ``car_1`` is in a race.

An opponent is an :class:`OpponentSpec` (a *type* and its alphas, drawn per race from a
seeded generator) played by an :class:`Opponent` agent. ``alpha`` is the project's one
convention: the opponent's own shared-multiplier factor over the ego's (``< 1`` aggressive, ``1``
normalized, ``> 1`` yielding). The types (:data:`OPPONENT_TYPES`):

=============  ==================================================================
``aggressive``  GNE-MPC, fixed ``alpha ~ logU[0.05, 0.3]``
``normalized``  GNE-MPC, fixed ``alpha ~ logU[0.5, 2]``
``yielding``    GNE-MPC, fixed ``alpha ~ logU[3, 20]``
``switching``   GNE-MPC that starts aggressive (``logU[0.05, 0.3]``) and turns yielding
                (``logU[3, 20]``) at a step drawn uniformly from 30-70 % of the race
                (:data:`SWITCH_WINDOW`; steps 6..14 of a 20-step race), or the reverse
                (a fair coin)
``blind``       the opponent-blind MPC baseline (:class:`~agents.baselines.BlindMPCAgent`)
``rl``          the shipped learned driver (:class:`~agents.rl_driver.RLDriverAgent`); not in ``mixed``
                (the alpha policy was trained and evaluated without it), ask for it by name
=============  ==================================================================

A *population* is a tuple of type names drawn uniformly; ``"mixed"`` is the first five.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .baselines import BlindMPCAgent
from .gne_mpc import GNEMPCAgent
from .rl_driver import RLDriverAgent

#: Type name -> log-uniform alpha range of the fixed-alpha GNE types.
ALPHA_RANGES = {"aggressive": (0.05, 0.3), "normalized": (0.5, 2.0), "yielding": (3.0, 20.0)}
OPPONENT_TYPES = ("aggressive", "normalized", "yielding", "switching", "blind")
#: Every type :func:`parse_population` accepts: the population's and the learned driver.
ALL_TYPES = OPPONENT_TYPES + ("rl",)
#: Named populations for ``--population``; a comma-separated list of types works too.
POPULATIONS = {"mixed": OPPONENT_TYPES, "gne": ("aggressive", "normalized", "yielding"),
               "fixed": ("aggressive", "normalized", "yielding", "blind")}
#: Fractions of the race between which a switching opponent changes its alpha (inclusive).
SWITCH_WINDOW = (0.3, 0.7)


def switch_steps(race_steps: int) -> tuple[int, int]:
    """First and last step (inclusive, 0-based) at which a switching opponent may change its
    alpha in a race of ``race_steps`` steps: :data:`SWITCH_WINDOW` of it, rounded."""
    return round(SWITCH_WINDOW[0] * race_steps), round(SWITCH_WINDOW[1] * race_steps)


@dataclass(frozen=True)
class OpponentSpec:
    """One opponent: ``kind`` (a type of :data:`OPPONENT_TYPES`), its ``alpha`` up to step
    ``switch_step`` and ``alpha_after`` from then on (equal to ``alpha`` and ``switch_step``
    ``None`` unless switching). The blind type has no alpha (``nan``)."""

    kind: str
    alpha: float = float("nan")
    alpha_after: float = float("nan")
    switch_step: int | None = None

    def alpha_at(self, step: int) -> float:
        """The opponent's alpha at race step ``step`` (0-based)."""
        if self.switch_step is not None and step >= self.switch_step:
            return self.alpha_after
        return self.alpha


def parse_population(population: str | tuple[str, ...]) -> tuple[str, ...]:
    """Types of a population: a name of :data:`POPULATIONS`, a comma-separated list of types,
    or a tuple of types. Unknown names raise ``ValueError``."""
    if isinstance(population, str):
        types = POPULATIONS.get(population, tuple(t.strip() for t in population.split(",") if t.strip()))
    else:
        types = tuple(population)
    unknown = [t for t in types if t not in ALL_TYPES]
    if not types or unknown:
        raise ValueError(f"unknown opponent population {population!r}; use one of {', '.join(POPULATIONS)} "
                         f"or a comma-separated list of {', '.join(ALL_TYPES)}")
    return types


def _log_uniform(rng: np.random.Generator, low: float, high: float) -> float:
    return float(np.exp(rng.uniform(np.log(low), np.log(high))))


def sample_opponent(rng: np.random.Generator, population=OPPONENT_TYPES, race_steps: int = 20) -> OpponentSpec:
    """Draw an opponent: a type uniformly from ``population``, then its alphas and, if it
    switches, its switch step within a race of ``race_steps`` steps (module docstring)."""
    types = parse_population(population)
    kind = types[int(rng.integers(len(types)))]
    if kind in ("blind", "rl"):
        return OpponentSpec(kind)
    if kind == "switching":
        first, second = ("aggressive", "yielding") if rng.uniform() < 0.5 else ("yielding", "aggressive")
        first_step, last_step = switch_steps(race_steps)
        return OpponentSpec(kind, _log_uniform(rng, *ALPHA_RANGES[first]), _log_uniform(rng, *ALPHA_RANGES[second]),
                            int(rng.integers(first_step, last_step + 1)))
    alpha = _log_uniform(rng, *ALPHA_RANGES[kind])
    return OpponentSpec(kind, alpha, alpha)


class Opponent:
    """The ``car_1`` agent playing an :class:`OpponentSpec`; reconfigured per race by :meth:`set_spec`.

    It owns one GNE-MPC agent (its alpha set every step from the spec's schedule, which
    rebuilds nothing), one opponent-blind MPC and (loaded when first needed) the learned
    driver, and delegates ``act``/``stats``/``last_plan`` to the one the spec names. Counts its
    own steps since :meth:`reset`, so it works with :func:`gne_racing_env.study.race.run_race`.

    Args:
        agent_id: the opponent's car; track: a :class:`Track`; vehicle_params: one per car;
        game: an optional :class:`RacingGame` to share with the ego's GNE-MPC agent;
        time_limit: the GNE-MPC and blind agents' per-step budget (:class:`GNEMPCAgent`; the
            studies pass ``math.inf`` so that their races do not depend on the machine's load).
    """

    def __init__(self, agent_id: str, track, vehicle_params, game=None, time_limit: float | None = None):
        self.gne = GNEMPCAgent(agent_id, track=track, vehicle_params=vehicle_params, game=game, time_limit=time_limit)
        self.blind = BlindMPCAgent(agent_id, track=track, vehicle_params=vehicle_params, game=self.gne.game,
                                   time_limit=time_limit)
        self._rl, self._rl_args = None, (agent_id, track, vehicle_params)
        self.spec = OpponentSpec("normalized", 1.0, 1.0)
        self.step_count = 0

    def set_spec(self, spec: OpponentSpec) -> None:
        """Play ``spec`` from the next race on (call :meth:`reset` too when starting a race)."""
        if spec.kind not in ALL_TYPES:
            raise ValueError(f"unknown opponent type {spec.kind!r}; available: {', '.join(ALL_TYPES)}")
        self.spec = spec

    @property
    def agent(self):
        """The agent currently driving: the blind MPC, the learned driver or the GNE-MPC."""
        if self.spec.kind == "rl":
            if self._rl is None:
                agent_id, track, params = self._rl_args
                self._rl = RLDriverAgent(agent_id=agent_id, track=track, vehicle_params=params)
            return self._rl
        return self.blind if self.spec.kind == "blind" else self.gne

    @property
    def stats(self):
        return self.agent.stats

    @property
    def last_plan(self):
        return self.agent.last_plan

    def reset(self) -> None:
        """A new race: step counter to 0, warm starts forgotten."""
        self.step_count = 0
        self.gne.reset()
        self.blind.reset()

    def act(self, states) -> np.ndarray:
        """Input ``[a, delta]`` (m/s^2, rad) for the cars' 6-states, per the spec's schedule."""
        if self.spec.kind not in ("blind", "rl"):
            self.gne.alpha = self.spec.alpha_at(self.step_count)
        self.step_count += 1
        return self.agent.act(states)
