"""The paper's paired Monte Carlo study on the L track (section VII, Table "MC results").

Every start is sampled once from the paper's table (:func:`sample_paper_mc`, seeded) and
raced twice: the ego (``car_0``, faster, trailing) plays ``alpha = 1`` (*normalized*) and
``alpha = ego_alpha`` (*non-normalized*), the opponent (``car_1``) plays
``opponent_alpha`` in both. Each car re-solves its own game every step. Starts are drawn
before any race runs and every race is deterministic, so the results do not depend on the
number of workers or on the backend. ``collision="linearized"`` races every car on the game
with linearized collision rows (:class:`~gne_racing_env.racing.game.GameConfig`).
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from agents import EGO, OPPONENT, GNEMPCAgent
from agents.base import agent_game, closed_loop_config

from ..checks import positive_float, positive_int
from ..racing.scenarios import PAPER_MC_V_MAX, sample_paper_mc
from ..racing.track import make_track
from .plots import plot_starts
from .race import make_race_env, run_race
from .runner import run_jobs
from .stats import mcnemar_exact, outcome_rates

STRATEGIES = ("normalized", "non_normalized")


@dataclass(frozen=True)
class StudyConfig:
    """What to race. Speeds in m/s; ``steps`` closed-loop steps of the env's ``dt`` (0.1 s)."""

    runs: int = 100
    seed: int = 0
    ego_alpha: float = 0.05
    opponent_alpha: float = 1.0
    track: str = "L"
    steps: int = 20
    v_max: tuple[float, float] = PAPER_MC_V_MAX
    #: Wall-clock limit of one solve (s). Solves are always capped in iterations; the default
    #: (no wall-clock limit) keeps the results independent of machine load and worker count.
    time_limit: float = math.inf
    #: The agents' collision rows: ``"exact"`` or ``"linearized"``.
    collision: str = "exact"

    def __post_init__(self):
        positive_int("runs", self.runs)
        closed_loop_config(self.collision)  # ValueError for an unknown collision model
        positive_int("steps", self.steps)
        for name in ("ego_alpha", "opponent_alpha"):
            positive_float(name.replace("_", "-"), getattr(self, name))
        make_track(self.track)  # unknown names raise ValueError listing the built-ins

    def alphas(self, strategy: str) -> tuple[float, float]:
        """``(ego alpha, opponent alpha)`` of a strategy."""
        return (1.0 if strategy == "normalized" else self.ego_alpha, self.opponent_alpha)


def sample_starts(config: StudyConfig) -> list[dict[str, np.ndarray]]:
    """The study's starts, one per run, from one generator seeded with ``config.seed``."""
    track = make_track(config.track)
    rng = np.random.default_rng(config.seed)
    return [sample_paper_mc(track, rng) for _ in range(config.runs)]


class PairRacer:
    """Races one start under both strategies; keeps its env and agents between races.

    Every agent plays one shared :class:`~gne_racing_env.racing.game.RacingGame`: when the ego
    and the opponent hold the same beliefs (the normalized pair), each step's game is solved
    once for both (:meth:`~gne_racing_env.games.GNEP.solve` reuses an identical solve)."""

    def __init__(self, config: StudyConfig):
        self.config = config
        self.env = make_race_env(config.track, v_max=config.v_max, steps=config.steps)
        game = agent_game(self.env.track, 2, self.env.params, closed_loop_config(config.collision))
        ego_alphas = {config.alphas(s)[0] for s in STRATEGIES}
        self.egos = {a: GNEMPCAgent(EGO, alpha=a, game=game, time_limit=config.time_limit) for a in ego_alphas}
        self.opponent = GNEMPCAgent(OPPONENT, alpha=config.opponent_alpha, game=game, time_limit=config.time_limit)

    def race(self, job: tuple[int, dict]) -> dict:
        """The record of job ``(index, start)``: the start and each strategy's race summary."""
        index, start = job
        record = {"index": index, "start": {a: np.asarray(x).tolist() for a, x in start.items()}}
        for strategy in STRATEGIES:
            ego = self.egos[self.config.alphas(strategy)[0]]
            result = run_race(self.env, {EGO: ego, OPPONENT: self.opponent}, start, steps=self.config.steps)
            record[strategy] = result.summary()
        return record


def summarize(config: StudyConfig, races: list[dict]) -> dict:
    """The results document: per-strategy rates with Wilson intervals, the paired McNemar test."""
    n = len(races)
    out = {"runs": n, "seed": config.seed, "track": config.track, "complete": n == config.runs,
           "config": {**asdict(config), "v_max": list(config.v_max),
                      "time_limit": None if math.isinf(config.time_limit) else config.time_limit},
           "strategies": {}}
    wins = {}
    for strategy in STRATEGIES:
        rows = [r[strategy] for r in races]
        wins[strategy] = np.array([r["win"] for r in rows], dtype=bool)
        solves = sum(r["solves"][EGO] for r in rows)
        failures = sum(r["failures"][EGO] for r in rows)
        out["strategies"][strategy] = {
            "alpha": config.alphas(strategy)[0],
            "opponent_alpha": config.opponent_alpha,
            **outcome_rates(rows),
            "solver_failure_rate": failures / solves if solves else 0.0,
        }
    paired = mcnemar_exact(wins["normalized"], wins["non_normalized"])
    out["paired"] = {"both_win": paired.both_win, "only_non_normalized": paired.only_b,
                     "only_normalized": paired.only_a, "neither": paired.neither, "p_value": paired.p_value}
    out["races"] = races
    return out


def run_study(config: StudyConfig, out_dir, workers: int = 1, backend: str = "local", progress: bool = True) -> dict:
    """Race the study, write ``out_dir/results.json`` and ``out_dir/starts.png``; return the results.

    On Ctrl-C the races finished so far are summarized and saved (``"complete": false``)
    before ``KeyboardInterrupt`` propagates.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    races: list[dict] = []
    try:
        for record in run_jobs(PairRacer, config, enumerate(sample_starts(config)), workers, backend, progress):
            races.append(record)
    finally:
        results = summarize(config, races)
        (out_dir / "results.json").write_text(json.dumps(results, indent=1))
        if races:
            plot_starts(make_track(config.track), races, out_dir / "starts.png",
                        {s: config.alphas(s)[0] for s in STRATEGIES})
    return results
