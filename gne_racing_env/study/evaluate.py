"""Evaluate the alpha meta-policy against fixed alphas on the whole opponent population.

Cases are held out from training: each is an opponent (:func:`sample_opponent`, its type
cycling through the population so that every type gets the same number of races) and a
paper Monte Carlo start (:func:`sample_paper_mc`), all drawn from one generator seeded with
``EvalConfig.seed`` (training envs use seeds ``0, 1, ...`` of their own streams; the
default evaluation seed is 1000). Every case is raced by every *strategy* from the same
start against the same opponent (a paired comparison):

- ``meta``: :class:`agents.MetaAlphaAgent` with the trained policy;
- ``alpha=<a>``: the GNE-MPC ego with fixed ``a`` for each of ``EvalConfig.alphas``;
- ``best_fixed``: for each opponent type, the fixed alpha with the most wins on that type
  (ties: the larger mean final gap), chosen in hindsight on these very races (an oracle the
  meta-policy has to match without knowing the type).

Outputs (:func:`run_evaluation`): ``results.json`` (per strategy and per opponent type:
wins, win rate with a 95% Wilson interval, crash rate with its interval, off-track rate,
mean final gap in m; McNemar tests of meta vs each fixed alpha; every race), ``table.md``,
``win_rate_by_opponent.png`` and ``meta_alpha_over_time.png``.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from agents import EGO, OPPONENT, GNEMPCAgent, MetaAlphaAgent
from agents.meta_alpha import DEFAULT_MODEL, RACE_STEPS, policy_k
from agents.opponents import ALL_TYPES, Opponent, OpponentSpec, parse_population, sample_opponent

from ..checks import positive_float, positive_int
from ..racing.scenarios import PAPER_MC_V_MAX, sample_paper_mc
from ..racing.track import make_track
from ..racing.vehicle import DT
from .plots import plot_meta_alphas, plot_win_rates
from .race import make_race_env, run_race
from .runner import run_jobs
from .stats import mcnemar_exact, outcome_rates

FIXED_ALPHAS = (0.05, 0.2, 1.0, 5.0)


@dataclass(frozen=True)
class EvalConfig:
    """What to evaluate. ``steps`` race steps of 0.1 s, ``k`` steps per policy decision
    (default: the policy's own, :func:`agents.meta_alpha.policy_k`)."""

    model: str = str(DEFAULT_MODEL)
    episodes: int = 100
    seed: int = 1000
    population: str = "mixed"
    alphas: tuple[float, ...] = FIXED_ALPHAS
    track: str = "L"
    steps: int = RACE_STEPS
    k: int | None = None
    v_max: tuple[float, float] = PAPER_MC_V_MAX

    def __post_init__(self):
        if self.k is None:
            object.__setattr__(self, "k", policy_k(self.model))
        for name in ("episodes", "steps", "k"):
            positive_int(name, getattr(self, name))
        if not self.alphas:
            raise ValueError("give at least one fixed alpha")
        for alpha in self.alphas:
            positive_float("fixed alpha", alpha)
        if not Path(self.model).is_file():
            raise ValueError(f"no trained alpha policy at {self.model}")
        parse_population(self.population)
        make_track(self.track)

    @property
    def strategies(self) -> list[str]:
        """Raced strategies: ``meta`` then ``alpha=<a>`` per fixed alpha."""
        return ["meta"] + [fixed_name(a) for a in self.alphas]


def fixed_name(alpha: float) -> str:
    return f"alpha={alpha:g}"


@dataclass(frozen=True)
class Case:
    """One evaluation race: its index, the opponent and the start ``{car: 6-state}``."""

    index: int
    opponent: OpponentSpec
    start: dict = field(repr=False)


def sample_cases(config: EvalConfig) -> list[Case]:
    """The held-out cases: opponent types in turn (stratified), alphas and starts seeded."""
    track = make_track(config.track)
    types = parse_population(config.population)
    rng = np.random.default_rng(config.seed)
    cases = []
    for i in range(config.episodes):
        spec = sample_opponent(rng, (types[i % len(types)],), config.steps)
        cases.append(Case(i, spec, sample_paper_mc(track, rng)))
    return cases


class Evaluator:
    """Races one case under every strategy; keeps its env, agents and policy between cases."""

    def __init__(self, config: EvalConfig):
        import torch  # the policy's (rl extra); one thread: a worker forked after torch started
        # its thread pool would otherwise deadlock, and the policy's MLP is tiny

        torch.set_num_threads(1)
        self.config = config
        self.env = make_race_env(config.track, v_max=config.v_max, steps=config.steps)
        params = self.env.params
        # no wall-clock budget: the races do not depend on the machine's load or worker count
        self.fixed = GNEMPCAgent(EGO, track=self.env.track, vehicle_params=params, time_limit=math.inf)
        self.meta = MetaAlphaAgent(config.model, EGO, track=self.env.track, k=config.k, steps=config.steps,
                                   game=self.fixed.game, time_limit=math.inf)
        self.opponent = Opponent(OPPONENT, self.env.track, params, game=self.fixed.game, time_limit=math.inf)

    def race(self, case: Case) -> dict:
        self.opponent.set_spec(case.opponent)
        record = {"index": case.index, "opponent": asdict(case.opponent),
                  "start": {a: np.asarray(x).tolist() for a, x in case.start.items()}}
        for name in self.config.strategies:
            if name == "meta":
                ego = self.meta
            else:
                ego = self.fixed
                ego.alpha = float(name.split("=")[1])
            result = run_race(self.env, {EGO: ego, OPPONENT: self.opponent}, case.start, steps=self.config.steps)
            record[name] = result.summary()
            if name == "meta":
                record[name]["alphas"] = list(self.meta.alphas)
        return record


def summarize(config: EvalConfig, records: list[dict]) -> dict:
    """The results document (module docstring) from the raced records."""
    types = sorted({r["opponent"]["kind"] for r in records}, key=ALL_TYPES.index)
    by_type = {t: [r for r in records if r["opponent"]["kind"] == t] for t in types}
    best = {t: max(config.alphas, key=lambda a: (sum(r[fixed_name(a)]["win"] for r in rows),
                                                 np.mean([r[fixed_name(a)]["final_gap"] for r in rows])))
            for t, rows in by_type.items()}
    # The hindsight oracle races each case with the best fixed alpha of the case's type.
    for r in records:
        r["best_fixed"] = r[fixed_name(best[r["opponent"]["kind"]])]
    names = config.strategies + ["best_fixed"]
    strategies = {}
    for name in names:
        strategies[name] = {"overall": outcome_rates([r[name] for r in records]),
                            "by_opponent": {t: outcome_rates([r[name] for r in rows]) for t, rows in by_type.items()}}
    meta_wins = [r["meta"]["win"] for r in records]
    paired = {}
    for name in names[1:]:
        test = mcnemar_exact([r[name]["win"] for r in records], meta_wins)
        paired[name] = {"both_win": test.both_win, "only_meta": test.only_b, "only_fixed": test.only_a,
                        "neither": test.neither, "p_value": test.p_value}
    meta_alphas = {t: float(np.exp(np.mean([np.log(a) for r in rows for a in r["meta"]["alphas"]])))
                   for t, rows in by_type.items()}
    return {"config": {**asdict(config), "alphas": list(config.alphas), "v_max": list(config.v_max)},
            "races": len(records), "opponent_types": types, "best_fixed_alpha": best,
            "meta_geometric_mean_alpha": meta_alphas, "strategies": strategies, "paired_vs_meta": paired,
            "records": records}


def markdown_table(results: dict) -> str:
    """Overall and per-opponent-type win rates (Wilson 95%), crash rates and mean gaps."""
    lines = [f"{results['races']} held-out races (seed {results['config']['seed']}), opponent types "
             f"{', '.join(results['opponent_types'])}; best fixed alpha per type in hindsight: "
             + ", ".join(f"{t} {a:g}" for t, a in results["best_fixed_alpha"].items()), "",
             "| ego strategy | win rate | 95% CI | crash rate | 95% CI | off-track | mean final gap (m) | "
             "McNemar p vs meta |", "|---|---|---|---|---|---|---|---|"]
    for name, s in results["strategies"].items():
        o = s["overall"]
        p = results["paired_vs_meta"].get(name)
        lines.append(f"| {name} | {o['win_rate']:.1%} | [{o['win_ci95'][0]:.1%}, {o['win_ci95'][1]:.1%}] | "
                     f"{o['crash_rate']:.1%} | [{o['crash_ci95'][0]:.1%}, {o['crash_ci95'][1]:.1%}] | "
                     f"{o['offtrack_rate']:.1%} | {o['mean_final_gap']:+.3f} | "
                     f"{'-' if p is None else format(p['p_value'], '.3g')} |")
    types = results["opponent_types"]
    lines += ["", "Win rate per opponent type (races per type: "
              + ", ".join(f"{t} {results['strategies']['meta']['by_opponent'][t]['races']}" for t in types) + ")", "",
              "| ego strategy | " + " | ".join(types) + " |", "|---|" + "---|" * len(types)]
    for name, s in results["strategies"].items():
        lines.append(f"| {name} | " + " | ".join(f"{s['by_opponent'][t]['win_rate']:.0%}" for t in types) + " |")
    lines += ["", "Meta-policy's geometric-mean alpha per opponent type: "
              + ", ".join(f"{t} {a:.3g}" for t, a in results["meta_geometric_mean_alpha"].items())]
    return "\n".join(lines) + "\n"


def run_evaluation(config: EvalConfig, out: Path, workers: int = 1, backend: str = "local",
                   progress: bool = True) -> dict:
    """Race every case, write ``results.json``, ``table.md``, ``win_rate_by_opponent.png`` and
    ``meta_alpha_over_time.png`` to ``out``.

    On Ctrl-C the cases finished so far are summarized and saved (``"complete": false``, no
    figures) before ``KeyboardInterrupt`` propagates.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    records: list[dict] = []
    try:
        for record in run_jobs(Evaluator, config, sample_cases(config), workers, backend, progress, "evaluation"):
            records.append(record)
    finally:
        if records:
            results = summarize(config, records)
            results["complete"] = len(records) == config.episodes
            (out / "results.json").write_text(json.dumps(results, indent=1))
            (out / "table.md").write_text(markdown_table(results))
    plot_win_rates(results, out / "win_rate_by_opponent.png")
    plot_meta_alphas(results, out / "meta_alpha_over_time.png", DT)
    return results
