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
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..envs.alpha_select import RACE_STEPS
from ..racing.scenarios import PAPER_MC_V_MAX, sample_paper_mc
from ..racing.track import make_track
from .opponents import ALL_TYPES, Opponent, OpponentSpec, parse_population, sample_opponent
from .race import EGO, OPPONENT, make_race_env, run_race
from .stats import mcnemar_exact, wilson_interval

#: The shipped policy (in the source tree; ``gne-race evaluate --model`` overrides it).
DEFAULT_MODEL = Path(__file__).resolve().parents[2] / "train" / "models" / "alpha_ppo.zip"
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
            from agents.meta_alpha import policy_k

            object.__setattr__(self, "k", policy_k(self.model))
        for name in ("episodes", "steps", "k"):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not self.alphas or not all(np.isfinite(a) and a > 0 for a in self.alphas):
            raise ValueError(f"fixed alphas must be positive numbers, got {self.alphas}")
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
        from agents import GNEMPCAgent
        from agents.meta_alpha import MetaAlphaAgent

        self.config = config
        self.env = make_race_env(config.track, v_max=config.v_max, steps=config.steps)
        params = self.env.params
        self.fixed = GNEMPCAgent(EGO, track=self.env.track, vehicle_params=params)
        self.meta = MetaAlphaAgent(config.model, EGO, track=self.env.track, k=config.k, steps=config.steps,
                                   game=self.fixed.game)
        self.opponent = Opponent(OPPONENT, self.env.track, params, game=self.fixed.game)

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


_EVALUATOR: Evaluator | None = None


def _init_worker(config: EvalConfig) -> None:
    global _EVALUATOR
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    _EVALUATOR = Evaluator(config)


def _race_in_worker(case: Case) -> dict:
    return _EVALUATOR.race(case)


def race_cases(config: EvalConfig, cases, workers: int = 1, progress: bool = True) -> list[dict]:
    """One record per case (in case order), raced on ``workers`` processes."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    bar = tqdm(total=len(cases), desc="evaluation", unit="case", disable=not progress)
    records = []
    try:
        if workers == 1:
            evaluator = Evaluator(config)
            for case in cases:
                records.append(evaluator.race(case))
                bar.update()
        else:
            with ProcessPoolExecutor(workers, initializer=_init_worker, initargs=(config,)) as pool:
                for record in pool.map(_race_in_worker, cases):
                    records.append(record)
                    bar.update()
    finally:
        bar.close()
    return records


def _rates(rows: list[dict]) -> dict:
    n = len(rows)
    wins = sum(r["win"] for r in rows)
    crashes = sum(r["crash"] for r in rows)
    return {"races": n, "wins": wins, "win_rate": wins / n if n else float("nan"),
            "win_ci95": list(wilson_interval(wins, n)), "crashes": crashes,
            "crash_rate": crashes / n if n else float("nan"), "crash_ci95": list(wilson_interval(crashes, n)),
            "offtrack_rate": float(np.mean([r["offtrack"] for r in rows])) if n else float("nan"),
            "mean_final_gap": float(np.mean([r["final_gap"] for r in rows])) if n else float("nan")}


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
        strategies[name] = {"overall": _rates([r[name] for r in records]),
                            "by_opponent": {t: _rates([r[name] for r in rows]) for t, rows in by_type.items()}}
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


def plot_win_rates(results: dict, path: Path) -> None:
    """Grouped bars per opponent type and strategy: win rate with Wilson 95% error bars (top)
    and mean final gap ``s_ego - s_opp`` in m (bottom)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    types = results["opponent_types"] + ["all"]
    names = list(results["strategies"])
    width = 0.8 / len(names)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(max(7, 1.6 * len(types)), 6.5), sharex=True)
    for j, name in enumerate(names):
        s = results["strategies"][name]
        rows = [s["by_opponent"][t] for t in types[:-1]] + [s["overall"]]
        rate = np.array([r["win_rate"] for r in rows])
        ci = np.array([r["win_ci95"] for r in rows])
        x = np.arange(len(types)) + (j - (len(names) - 1) / 2) * width
        color = "black" if name == "meta" else f"C{j}"
        top.bar(x, rate, width, yerr=[rate - ci[:, 0], ci[:, 1] - rate], capsize=2, label=name, color=color)
        bottom.bar(x, [r["mean_final_gap"] for r in rows], width, color=color)
    top.set_ylabel("ego win rate")
    top.set_ylim(0, 1)
    top.set_title("Meta-policy vs fixed alpha per opponent type (95% Wilson intervals)")
    top.legend(fontsize=8, ncol=3)
    bottom.axhline(0.0, color="grey", lw=0.8)
    bottom.set_ylabel("mean final gap (m)")
    bottom.set_xticks(np.arange(len(types)), types)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_meta_alphas(results: dict, path: Path) -> None:
    """The meta-policy's alpha over the race (log scale), one panel per opponent type: every
    race thin, the median over the races still running bold; for switching opponents coloured by which way
    they switch. Shows whether the policy tells the opponents apart and reacts to a switch."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    types = results["opponent_types"]
    dt = 0.1
    fig, axes = plt.subplots(1, len(types), figsize=(2.8 * len(types), 3.2), sharey=True, squeeze=False)
    for ax, kind in zip(axes[0], types):
        records = [r for r in results["records"] if r["opponent"]["kind"] == kind]
        groups = {"": records}
        if kind == "switching":
            groups = {"aggressive -> yielding": [r for r in records if r["opponent"]["alpha"] < 1],
                      "yielding -> aggressive": [r for r in records if r["opponent"]["alpha"] >= 1]}
        for j, (label, rows) in enumerate(groups.items()):
            color = "black" if not label else f"C{j}"
            runs = [np.asarray(r["meta"]["alphas"]) for r in rows if r["meta"]["alphas"]]
            for a in runs:
                ax.plot(dt * np.arange(a.size), a, color=color, lw=0.4, alpha=0.25)
            if runs:
                padded = np.full((len(runs), max(a.size for a in runs)), np.nan)
                for i, a in enumerate(runs):
                    padded[i, :a.size] = a
                ax.plot(dt * np.arange(padded.shape[1]), np.nanmedian(padded, axis=0), color=color, lw=2,
                        label=label or None)
        if kind == "switching":
            ax.legend(fontsize=7)
        ax.axhline(1.0, color="grey", lw=0.8, ls="--")
        ax.set_yscale("log")
        ax.set_title(kind)
        ax.set_xlabel("time (s)")
    axes[0][0].set_ylabel("meta-policy alpha")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_evaluation(config: EvalConfig, out: Path, workers: int = 1, progress: bool = True) -> dict:
    """Race every case, write ``results.json``, ``table.md``, ``win_rate_by_opponent.png`` and
    ``meta_alpha_over_time.png`` to ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    records = race_cases(config, sample_cases(config), workers, progress)
    results = summarize(config, records)
    (out / "results.json").write_text(json.dumps(results, indent=1))
    (out / "table.md").write_text(markdown_table(results))
    plot_win_rates(results, out / "win_rate_by_opponent.png")
    plot_meta_alphas(results, out / "meta_alpha_over_time.png")
    return results
