"""Evaluate ego alpha strategies against fixed alphas on the whole opponent population.

Cases are held out from training: each is an opponent (:func:`sample_opponent`, its type
cycling through the population so that every type gets the same number of races) and a start
of the scenario (:data:`~.race.SCENARIOS`: ``paper_mc``, the paper's Monte Carlo start with the
ego trailing and faster, top speeds (3.0, 2.85) m/s; ``corner``, the two cars side by side 1-2 m
before a turn of the L track, equal speeds and top speeds), all drawn from one generator seeded
with ``EvalConfig.seed`` (training envs use seeds ``0, 1, ...`` of their own streams; the
default evaluation seed is 1000). Every case is raced by every *strategy* from the same start
against the same opponent (a paired comparison). ``alpha`` is the ego's own shared-multiplier
factor over the opponent's (``< 1`` aggressive, ``1`` normalized, ``> 1`` yielding). The strategies:

- ``meta`` (optional): :class:`agents.MetaAlphaAgent` with the trained policy (re-picks alpha
  every ``k`` steps);
- ``adaptive`` (optional): :class:`agents.AdaptiveGNEAgent` (re-sets alpha every step from its
  :class:`~agents.AlphaEstimator`'s estimate of the opponent's) with its default rule, or with
  ``EvalConfig.best_response`` (a response map's ``results.json``) that map's answers: its best
  response, or with ``EvalConfig.price`` its answers at that contact price;
- ``alpha=<a>``: the GNE-MPC ego with fixed ``a`` for each of ``EvalConfig.alphas`` (always);
- ``best_fixed``: for each opponent type, the fixed alpha with the most wins on that type
  (ties: the larger mean final gap), chosen in hindsight on these very races (an oracle the
  other strategies have to match without knowing the type).

Races are ``EvalConfig.steps`` steps of 0.1 s with no wall-clock budget (``time_limit=inf``):
the results do not depend on the machine's load or the worker count. That makes them reusable:
with ``EvalConfig.reuse`` (a previous evaluation's ``results.json`` of the same cases: the fields
of :data:`CASE_FIELDS` equal, every shared case's opponent and start equal) the races of its fixed
alphas, and of ``adaptive`` when :data:`ADAPTIVE_FIELDS` are equal too, are copied instead of
raced; ``meta`` (a policy file can change under the same name) is always raced.

Paired tests (exact McNemar on the wins of the same cases): every strategy against the **best
single alpha** -- the one fixed alpha with the most wins over all races (ties: the larger mean
final gap), chosen in hindsight on these very races, which flatters it -- and, when ``meta`` is
raced, every strategy against ``meta`` (``adaptive`` vs ``meta`` among them).

With a contact price ``p`` (``EvalConfig.price``, in wins) every race also scores ``win - p * crash``
(``crash``: car-car contact; leaving the track is not priced), and ``priced`` holds each strategy's mean score with its
95% interval and its paired difference against the best-scoring fixed alpha (chosen in hindsight),
plus ``best_priced``: per opponent type the best-scoring fixed alpha, in hindsight.

Outputs (:func:`run_evaluation`): ``results.json`` with ``strategies.NAME.overall`` and
``strategies.NAME.by_opponent.TYPE`` (wins, win rate with a 95% Wilson interval, crash rate
with its interval, off-track rate, mean final gap ``s_ego - s_opp`` in m), ``best_fixed_alpha``
(per type), ``best_single_alpha``, ``paired_vs_best_single_alpha.NAME`` and
``paired_vs_meta.NAME`` (:func:`paired_test`), ``geometric_mean_alpha.NAME.TYPE`` of ``meta`` and
``adaptive``, and every race in ``records[i].NAME`` (:meth:`~.race.RaceResult.summary`, plus for
``meta`` and ``adaptive`` the alpha played at every step, ``alphas``, and for ``adaptive`` its
estimate of the opponent's alpha, ``alpha_hat``); ``table.md``; ``win_rate_by_opponent.png``
and, when ``meta`` or ``adaptive`` is raced, ``alpha_over_time.png``.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from agents import EGO, OPPONENT, AdaptiveGNEAgent, GNEMPCAgent, MetaAlphaAgent
from agents.base import closed_loop_config
from agents.adaptive import ResponseScores, load_best_response, load_response_scores
from agents.meta_alpha import DEFAULT_MODEL, RACE_STEPS, policy_k
from agents.opponents import ALL_TYPES, Opponent, OpponentSpec, parse_population, sample_opponent

from ..checks import positive_float, positive_int
from ..racing.track import make_track
from ..racing.vehicle import DT
from .plots import plot_alphas_over_time, plot_win_rates
from .race import SCENARIOS, make_race_env, run_race
from .runner import run_jobs
from .stats import mcnemar_exact, mean_ci95, outcome_rates

#: Strategies whose ego picks its own alpha while it races (raced besides the fixed alphas).
STRATEGIES = ("meta", "adaptive")
#: The default grid of fixed ego alphas.
FIXED_ALPHAS = (0.02, 0.05, 0.2, 1.0, 5.0, 20.0)
#: :class:`EvalConfig` fields (with their values in evaluations made before the field existed)
#: that make two evaluations' cases and races the same, so that one can reuse the other's races.
CASE_FIELDS = {"seed": None, "population": None, "scenario": "paper_mc", "track": "L", "steps": None,
               "collision": "exact"}
#: ... and that the ``adaptive`` strategy's races depend on besides.
ADAPTIVE_FIELDS = {"best_response": None, "price": None, "bayes": False}


@dataclass(frozen=True)
class EvalConfig:
    """What to evaluate: ``episodes`` cases of ``scenario`` on ``track`` against ``population``
    (seed ``seed``), races of ``steps`` steps of 0.1 s, raced by ``strategies`` (a subset of
    :data:`STRATEGIES`, in order; empty: the fixed alphas only) and by every fixed alpha of
    ``alphas``. ``model`` is the ``meta`` policy (needed only when ``meta`` is raced), ``k`` its
    steps per decision (default: the policy's own, :func:`agents.meta_alpha.policy_k`).
    ``best_response`` (a response map's ``results.json``, only with ``adaptive``) gives the adaptive
    ego that map's answers (at contact price ``price`` when given), or with ``bayes`` its Bayes
    response to the map's scores at that price (:class:`agents.adaptive.ResponseScores`);
    ``price`` (wins per contact, >= 0) also adds the priced scores to the results. ``collision``:
    every GNE game's collision rows, ``"exact"`` or ``"linearized"``
    (:class:`~gne_racing_env.racing.game.GameConfig`). ``reuse``: a previous evaluation's
    ``results.json`` whose races of the same cases are copied (module docstring; ``ValueError`` if
    its cases cannot be the same)."""

    model: str = str(DEFAULT_MODEL)
    episodes: int = 100
    seed: int = 1000
    population: str = "mixed"
    strategies: tuple[str, ...] = STRATEGIES
    alphas: tuple[float, ...] = FIXED_ALPHAS
    scenario: str = "paper_mc"
    track: str = "L"
    steps: int = RACE_STEPS
    k: int | None = None
    best_response: str | None = None
    price: float | None = None
    bayes: bool = False
    collision: str = "exact"
    reuse: str | None = None

    def __post_init__(self):
        closed_loop_config(self.collision)  # ValueError for an unknown collision model
        if self.k is None:
            object.__setattr__(self, "k", policy_k(self.model))
        for name in ("episodes", "steps", "k"):
            positive_int(name, getattr(self, name))
        object.__setattr__(self, "strategies", tuple(self.strategies))
        for name in self.strategies:
            if name not in STRATEGIES:
                raise ValueError(f"unknown strategy {name!r}; use {' and/or '.join(STRATEGIES)} "
                                 "(the fixed alphas are given separately, as alphas)")
        if len(set(self.strategies)) != len(self.strategies):
            raise ValueError(f"strategies must not repeat a name, got {self.strategies}")
        alphas = tuple(positive_float("fixed alpha", a) for a in self.alphas)
        if not alphas:
            raise ValueError("give at least one fixed alpha")
        if len({fixed_name(a) for a in alphas}) != len(alphas):
            raise ValueError(f"fixed alphas must not repeat a value, got {alphas}")
        object.__setattr__(self, "alphas", alphas)
        if self.scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {self.scenario!r}; use one of {', '.join(SCENARIOS)}")
        if "meta" in self.strategies and not Path(self.model).is_file():
            raise ValueError(f"no trained alpha policy at {self.model}")
        parse_population(self.population)
        make_track(self.track)
        if self.price is not None and not (math.isfinite(self.price) and self.price >= 0):
            raise ValueError(f"the contact price must be a finite number of wins >= 0, got {self.price!r}")
        if self.bayes and self.best_response is None:
            raise ValueError("bayes answers with a response map's scores: give best_response too")
        if self.best_response is not None:
            if "adaptive" not in self.strategies:
                raise ValueError("best_response is the adaptive strategy's: race adaptive or drop it")
            object.__setattr__(self, "best_response", str(self.best_response))
            self.answers()
        if self.reuse is not None:
            object.__setattr__(self, "reuse", str(self.reuse))
            self.reused_names()

    def previous(self) -> dict:
        """The ``reuse`` file's results (``ValueError`` if it is not an evaluation's ``results.json``)."""
        try:
            previous = json.loads(Path(self.reuse).read_text())
        except (OSError, ValueError) as exc:
            raise ValueError(f"reuse: cannot read {self.reuse} ({exc})") from None
        if not isinstance(previous, dict) or "config" not in previous or "records" not in previous:
            raise ValueError(f"reuse: {self.reuse} is not a gne-race evaluate results.json")
        return previous

    def reused_names(self, previous: dict | None = None) -> tuple[str, ...]:
        """The raced strategies whose races the ``reuse`` evaluation holds (empty without it;
        ``previous``: its :meth:`previous` when already read); ``ValueError`` when its cases
        differ from these (a field of :data:`CASE_FIELDS`)."""
        if self.reuse is None:
            return ()
        old = (previous or self.previous())["config"]
        for name, default in CASE_FIELDS.items():
            if old.get(name, default) != getattr(self, name):
                raise ValueError(f"reuse: {self.reuse} has {name} = {old.get(name, default)!r}, not "
                                 f"{getattr(self, name)!r}: its races are not these")
        names = {fixed_name(a) for a in old.get("alphas", ())}
        if "adaptive" in old.get("strategies", ()) and all(
                old.get(name, default) == getattr(self, name) for name, default in ADAPTIVE_FIELDS.items()):
            names.add("adaptive")
        return tuple(name for name in self.raced if name in names)

    def answers(self) -> list[tuple[float, float]] | ResponseScores | None:
        """The adaptive ego's ``(opponent alpha, ego alpha)`` answers, or with ``bayes`` the map's
        scores (``None``: its default rule)."""
        if self.best_response is None:
            return None
        if self.bayes:
            return load_response_scores(self.best_response, self.price or 0.0)
        return load_best_response(self.best_response, self.price)

    @property
    def v_max(self) -> tuple[float, float] | None:
        """Top speeds (m/s) of ego and opponent in the scenario (``None``: the env's equal default)."""
        return SCENARIOS[self.scenario][1]

    @property
    def raced(self) -> list[str]:
        """Raced strategy names: ``strategies``, then ``alpha=<a>`` per fixed alpha."""
        return list(self.strategies) + [fixed_name(a) for a in self.alphas]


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
    sampler = SCENARIOS[config.scenario][0]
    rng = np.random.default_rng(config.seed)
    cases = []
    for i in range(config.episodes):
        spec = sample_opponent(rng, (types[i % len(types)],), config.steps)
        cases.append(Case(i, spec, sampler(track, rng)))
    return cases


def alpha_trace(ego) -> dict:
    """What an ego that picks its own alpha played in its last race: ``alphas`` (one per step),
    and for the adaptive ego its estimate of the opponent's alpha ``alpha_hat`` (one per step);
    ``{}`` for a fixed alpha."""
    if isinstance(ego, AdaptiveGNEAgent):
        return {"alphas": [h["alpha"] for h in ego.history], "alpha_hat": [h["alpha_hat"] for h in ego.history]}
    if isinstance(ego, MetaAlphaAgent):
        return {"alphas": list(ego.alphas)}
    return {}


class Evaluator:
    """Races one case under every strategy; keeps its env and agents (one shared game) between cases."""

    def __init__(self, config: EvalConfig):
        self.config = config
        previous = None if config.reuse is None else config.previous()  # (read once: it holds every race)
        self.reused = config.reused_names(previous)
        self.previous = {} if previous is None else {r["index"]: r for r in previous["records"]}
        self.env = make_race_env(config.track, v_max=config.v_max, steps=config.steps)
        track, params = self.env.track, self.env.params
        # no wall-clock budget: the races do not depend on the machine's load or worker count
        self.fixed = GNEMPCAgent(EGO, track=track, vehicle_params=params, time_limit=math.inf,
                                 config=closed_loop_config(config.collision))
        self.fixed_alphas = {fixed_name(a): a for a in config.alphas}
        self.egos = {name: self._make_ego(name) for name in config.strategies}
        self.opponent = Opponent(OPPONENT, track, params, game=self.fixed.game, time_limit=math.inf)

    def _make_ego(self, name: str):
        """The ego of strategy ``meta`` or ``adaptive``, sharing the fixed ego's game."""
        track, params, game = self.env.track, self.env.params, self.fixed.game
        if name == "adaptive":
            return AdaptiveGNEAgent(EGO, OPPONENT, track=track, vehicle_params=params, game=game,
                                    best_response=self.config.answers(), time_limit=math.inf,
                                    estimator_options={"time_limit": math.inf})
        import torch  # the policy's (rl extra); one thread: a worker forked after torch started
        # its thread pool would otherwise deadlock, and the policy's MLP is tiny

        torch.set_num_threads(1)
        return MetaAlphaAgent(self.config.model, EGO, track=track, k=self.config.k, steps=self.config.steps,
                              game=game, time_limit=math.inf)

    def race(self, case: Case) -> dict:
        self.opponent.set_spec(case.opponent)
        record = {"index": case.index, "opponent": asdict(case.opponent),
                  "start": {a: np.asarray(x).tolist() for a, x in case.start.items()}}
        previous = self.previous.get(case.index)
        # (compared as JSON text: the blind opponent's alpha is nan, and a tuple is saved as a list)
        if previous is not None and any(json.dumps(previous[key], sort_keys=True)
                                        != json.dumps(record[key], sort_keys=True) for key in ("opponent", "start")):
            raise ValueError(f"reuse: case {case.index} of {self.config.reuse} has another opponent or start")
        for name in self.config.raced:
            if previous is not None and name in self.reused and name in previous:
                record[name] = previous[name]
                continue
            if name in self.fixed_alphas:
                self.fixed.alpha = self.fixed_alphas[name]
            ego = self.egos.get(name, self.fixed)
            result = run_race(self.env, {EGO: ego, OPPONENT: self.opponent}, case.start, steps=self.config.steps)
            record[name] = {**result.summary(), **alpha_trace(ego)}
        return record


def best_alpha(alphas, records: list[dict]) -> float:
    """The fixed alpha with the most wins in ``records`` (ties: the larger mean final gap)."""
    return max(alphas, key=lambda a: (sum(r[fixed_name(a)]["win"] for r in records),
                                      np.mean([r[fixed_name(a)]["final_gap"] for r in records])))


def paired_test(records: list[dict], name: str, reference: str) -> dict:
    """Exact McNemar test of strategy ``name`` against ``reference`` on the wins of the same cases:
    ``both_win``, ``only_strategy`` (``name`` won, ``reference`` lost), ``only_reference``,
    ``neither``, the two-sided ``p_value``, and the paired win-rate difference ``win_difference``
    (``name``'s minus ``reference``'s) with its 95% interval ``win_difference_ci95``
    (:func:`~.stats.mean_ci95` of the per-case differences)."""
    wins = np.array([[r[name]["win"], r[reference]["win"]] for r in records], dtype=float)
    test = mcnemar_exact(wins[:, 0], wins[:, 1])
    return {"both_win": test.both_win, "only_strategy": test.only_a, "only_reference": test.only_b,
            "neither": test.neither, "p_value": test.p_value, "win_difference": float(np.mean(wins[:, 0] - wins[:, 1])),
            "win_difference_ci95": mean_ci95(wins[:, 0] - wins[:, 1])}


def summarize(config: EvalConfig, records: list[dict]) -> dict:
    """The results document (module docstring) from the raced records."""
    types = sorted({r["opponent"]["kind"] for r in records}, key=ALL_TYPES.index)
    by_type = {t: [r for r in records if r["opponent"]["kind"] == t] for t in types}
    best = {t: best_alpha(config.alphas, rows) for t, rows in by_type.items()}
    # The hindsight oracle races each case with the best fixed alpha of the case's type.
    for r in records:
        r["best_fixed"] = r[fixed_name(best[r["opponent"]["kind"]])]
    names = config.raced + ["best_fixed"]
    strategies = {}
    for name in names:
        strategies[name] = {"overall": outcome_rates([r[name] for r in records]),
                            "by_opponent": {t: outcome_rates([r[name] for r in rows]) for t, rows in by_type.items()}}
    single = best_alpha(config.alphas, records)
    references = {"best_single_alpha": fixed_name(single)}
    if "meta" in config.strategies:
        references["meta"] = "meta"
    paired = {f"paired_vs_{key}": {name: paired_test(records, name, ref) for name in names if name != ref}
              for key, ref in references.items()}
    priced = {} if config.price is None else {"priced": priced_scores(config, records, by_type)}
    geometric = {name: {t: float(np.exp(np.mean([np.log(a) for r in rows for a in r[name]["alphas"]])))
                        for t, rows in by_type.items()} for name in config.strategies}
    return {"config": {**asdict(config), "strategies": list(config.strategies), "alphas": list(config.alphas),
                       "v_max": None if config.v_max is None else list(config.v_max)},
            "races": len(records), "opponent_types": types, "best_fixed_alpha": best, "best_single_alpha": single,
            "geometric_mean_alpha": geometric, "strategies": strategies, **paired, **priced, "records": records}


def priced_scores(config: EvalConfig, records: list[dict], by_type: dict[str, list[dict]]) -> dict:
    """Scores ``win - price * crash`` (module docstring); adds ``best_priced`` to every record."""
    price = config.price

    def score(name: str, rows: list[dict]) -> np.ndarray:
        return np.array([float(r[name]["win"]) - price * float(r[name]["crash"]) for r in rows])

    def best(rows: list[dict]) -> float:
        return max(config.alphas, key=lambda a: score(fixed_name(a), rows).mean())

    per_type = {t: best(rows) for t, rows in by_type.items()}
    for r in records:
        r["best_priced"] = r[fixed_name(per_type[r["opponent"]["kind"]])]
    single = best(records)
    reference = score(fixed_name(single), records)
    scores = {}
    for name in config.raced + ["best_fixed", "best_priced"]:
        own = score(name, records)
        scores[name] = {"score": float(own.mean()), "score_ci95": mean_ci95(own),
                        "minus_best_single": float((own - reference).mean()),
                        "minus_best_single_ci95": mean_ci95(own - reference)}
    return {"price": price, "best_single_alpha": single, "best_fixed_alpha": per_type, "scores": scores}


def _p_value(test: dict | None) -> str:
    return "-" if test is None else format(test["p_value"], ".3g")


def _difference(test: dict | None) -> str:
    """A paired win-rate difference with its 95% interval, in points (``-`` for none)."""
    if test is None:
        return "-"
    low, high = test["win_difference_ci95"]
    return f"{100 * test['win_difference']:+.1f} [{100 * low:+.1f}, {100 * high:+.1f}]"


def markdown_table(results: dict) -> str:
    """Overall and per-opponent-type win rates (Wilson 95%), crash rates, mean gaps, McNemar p-values
    and paired win differences (points) against the best single alpha."""
    c = results["config"]
    single = results["best_single_alpha"]
    vs_meta = "paired_vs_meta" in results
    lines = [f"{results['races']} held-out {c['scenario']} races of {c['steps'] * DT:g} s (seed {c['seed']}), "
             f"opponent types {', '.join(results['opponent_types'])}; best fixed alpha per type in hindsight "
             "(best_fixed): " + ", ".join(f"{t} {a:g}" for t, a in results["best_fixed_alpha"].items())
             + f"; best single alpha in hindsight (most wins over all races, picked on these races): {single:g}", "",
             "| ego strategy | win rate | 95% CI | crash rate | 95% CI | off-track | mean final gap (m) | "
             f"wins minus {fixed_name(single)} (points, paired, 95% CI) | "
             f"McNemar p vs {fixed_name(single)} |" + (" McNemar p vs meta |" if vs_meta else ""),
             "|---|---|---|---|---|---|---|---|---|" + ("---|" if vs_meta else "")]
    for name, s in results["strategies"].items():
        o = s["overall"]
        row = (f"| {name} | {o['win_rate']:.1%} | [{o['win_ci95'][0]:.1%}, {o['win_ci95'][1]:.1%}] | "
               f"{o['crash_rate']:.1%} | [{o['crash_ci95'][0]:.1%}, {o['crash_ci95'][1]:.1%}] | "
               f"{o['offtrack_rate']:.1%} | {o['mean_final_gap']:+.3f} | "
               f"{_difference(results['paired_vs_best_single_alpha'].get(name))} | "
               f"{_p_value(results['paired_vs_best_single_alpha'].get(name))} |")
        lines.append(row + (f" {_p_value(results['paired_vs_meta'].get(name))} |" if vs_meta else ""))
    types = results["opponent_types"]
    per_type = next(iter(results["strategies"].values()))["by_opponent"]
    lines += ["", "Win rate per opponent type (races per type: "
              + ", ".join(f"{t} {per_type[t]['races']}" for t in types) + ")", "",
              "| ego strategy | " + " | ".join(types) + " |", "|---|" + "---|" * len(types)]
    for name, s in results["strategies"].items():
        lines.append(f"| {name} | " + " | ".join(f"{s['by_opponent'][t]['win_rate']:.0%}" for t in types) + " |")
    if "priced" in results:
        p = results["priced"]
        lines += ["", f"Score per race, win - {p['price']:g} x contact (best_priced: the best-scoring fixed alpha per "
                  "type in hindsight: " + ", ".join(f"{t} {a:g}" for t, a in p["best_fixed_alpha"].items()) + ")", "",
                  f"| ego strategy | score | 95% CI | minus {fixed_name(p['best_single_alpha'])} (paired) | 95% CI |",
                  "|---|---|---|---|---|"]
        for name, s in p["scores"].items():
            lines.append(f"| {name} | {s['score']:+.3f} | [{s['score_ci95'][0]:+.3f}, {s['score_ci95'][1]:+.3f}] | "
                         f"{s['minus_best_single']:+.3f} | [{s['minus_best_single_ci95'][0]:+.3f}, "
                         f"{s['minus_best_single_ci95'][1]:+.3f}] |")
    for name, alphas in results["geometric_mean_alpha"].items():
        lines += ["", f"Geometric-mean alpha of {name} per opponent type: "
                  + ", ".join(f"{t} {a:.3g}" for t, a in alphas.items())]
    return "\n".join(lines) + "\n"


def run_evaluation(config: EvalConfig, out: Path, workers: int = 1, backend: str = "local",
                   progress: bool = True) -> dict:
    """Race every case, write ``results.json``, ``table.md``, ``win_rate_by_opponent.png`` and
    (when ``meta`` or ``adaptive`` is raced) ``alpha_over_time.png`` to ``out``.

    On Ctrl-C the cases finished so far are summarized and saved (``"complete": false``, no
    figures) before ``KeyboardInterrupt`` propagates.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    records: list[dict] = []
    try:
        for record in run_jobs(Evaluator, config, sample_cases(config), workers, backend, progress, "evaluation",
                               "case"):
            records.append(record)
    finally:
        if records:
            results = summarize(config, records)
            results["complete"] = len(records) == config.episodes
            (out / "results.json").write_text(json.dumps(results, indent=1))
            (out / "table.md").write_text(markdown_table(results))
    plot_win_rates(results, out / "win_rate_by_opponent.png")
    if config.strategies:
        plot_alphas_over_time(results, out / "alpha_over_time.png", DT)
    return results
