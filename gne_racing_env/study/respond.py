"""The alpha response map: which ego alpha answers which opponent alpha, from the same starts.

Every start (drawn once from the scenario's sampler, seeded) is raced once per cell of the grid
``ego_alphas x opponent_alphas``: the ego (``car_0``) a GNE-MPC agent playing the cell's ego
alpha, the opponent (``car_1``) one playing the cell's opponent alpha (each alpha the agent's
own factor over the other's). So every cell sees the same starts (a paired design) and a cell's
outcome differs from another's only through the alphas. Races have no wall-clock budget
(``time_limit=inf``): the map does not depend on the machine's load or the worker count.

Scenarios (:data:`~.race.SCENARIOS`): ``paper_mc`` (the paper's start, ego trailing and faster,
top speeds :data:`PAPER_MC_V_MAX`) and ``corner`` (:func:`sample_corner`: side by side before a
turn, equal speeds and top speeds).

From the map (:func:`summarize`):

- per cell: win (ahead at the end without contact or leaving the track), contact and off-track
  rates with 95% Wilson intervals, mean final gap ``s_ego - s_opp`` (m);
- the **best response** ``alpha*(alpha_opp)``: the ego alpha with the most wins against that
  opponent alpha among those whose contact rate is no higher than the normalized pair's (ego 1
  vs opponent 1; ties: the larger mean final gap, then alpha 1). Contact is a constraint, not a price: an
  alpha that wins more by crashing more is not an answer;
- the **headroom of knowing the opponent**: against opponents drawn uniformly from the grid,
  the win rate of playing the best response to each (an oracle that knows the opponent's alpha,
  chosen in hindsight) minus that of the best single ego alpha (among those within the same
  contact limit against every opponent alpha), with a 95% interval from the per-start paired
  differences (normal approximation);
- the same headroom with contact **priced** instead (:data:`CONTACT_PRICES`): a race scores
  ``win - price * contact``, the oracle plays the best-scoring ego alpha against each opponent
  alpha, the fixed choice is the best-scoring single alpha, any contact rate allowed (ties: the
  first, most aggressive, alpha of the grid). Price 1: a contact costs as much as a win gains.
  Choosing the answers and the fixed alpha on the same starts that score them favours the
  oracle (the best of several noisy cells), so it is also **cross-validated**: chosen on the
  even-numbered starts and scored on the odd ones, and the other way round (``headroom_cv``).
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from agents import EGO, OPPONENT, GNEMPCAgent
from agents.base import closed_loop_config

from ..checks import positive_float, positive_int
from ..envs import parallel_env
from ..racing.track import make_track
from .plots import plot_response_map
from .race import SCENARIOS, run_race
from .runner import run_jobs
from .stats import mean_ci95, outcome_rates

#: Prices of a contact, in wins, of the priced headroom (module docstring; 0: contact ignored).
CONTACT_PRICES = (0.0, 1.0, 2.0)
#: The default grid: 7 log-spaced alphas over [0.02, 50] with 1 (normalized) in the middle.
DEFAULT_ALPHAS = tuple(float(a) for a in np.round(np.logspace(np.log10(0.02), np.log10(50), 7), 4))


@dataclass(frozen=True)
class RespondConfig:
    """What to race: ``starts`` starts of ``scenario`` on ``track`` (seed ``seed``), ``steps``
    closed-loop steps of 0.1 s, every pair of ``ego_alphas x opponent_alphas`` (each must
    contain 1, the normalized pair being the contact reference); ``collision``: the game's
    collision rows, ``"exact"`` or ``"linearized"`` (:class:`~gne_racing_env.racing.game.GameConfig`)."""

    scenario: str = "corner"
    starts: int = 200
    seed: int = 0
    steps: int = 60
    track: str = "L"
    ego_alphas: tuple[float, ...] = DEFAULT_ALPHAS
    opponent_alphas: tuple[float, ...] = DEFAULT_ALPHAS
    collision: str = "exact"

    def __post_init__(self):
        closed_loop_config(self.collision)  # ValueError for an unknown collision model
        if self.scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {self.scenario!r}; use one of {', '.join(SCENARIOS)}")
        positive_int("starts", self.starts)
        positive_int("steps", self.steps)
        for name in ("ego_alphas", "opponent_alphas"):
            alphas = tuple(positive_float(name, a) for a in getattr(self, name))
            if 1.0 not in alphas:
                raise ValueError(f"{name} must contain 1 (the normalized pair is the contact reference), got {alphas}")
            if len(set(alphas)) != len(alphas):
                raise ValueError(f"{name} must not repeat a value, got {alphas}")
            object.__setattr__(self, name, alphas)
        make_track(self.track)

    @property
    def v_max(self):
        return SCENARIOS[self.scenario][1]


def cell_name(ego_alpha: float, opponent_alpha: float) -> str:
    return f"ego={ego_alpha:g},opp={opponent_alpha:g}"


def sample_starts(config: RespondConfig) -> list[dict[str, np.ndarray]]:
    """The map's starts, one generator seeded with ``config.seed``."""
    track, rng = make_track(config.track), np.random.default_rng(config.seed)
    sampler = SCENARIOS[config.scenario][0]
    return [sampler(track, rng) for _ in range(config.starts)]


class CellRacer:
    """Races one start in every cell; keeps its env and the two agents (one shared game)."""

    def __init__(self, config: RespondConfig):
        self.config = config
        self.env = parallel_env(track=config.track, n_cars=2, v_max=config.v_max, max_steps=config.steps)
        self.ego = GNEMPCAgent(EGO, track=self.env.track, vehicle_params=self.env.params, time_limit=math.inf,
                               config=closed_loop_config(config.collision))
        self.opponent = GNEMPCAgent(OPPONENT, game=self.ego.game, time_limit=math.inf)

    def race(self, job: tuple[int, dict]) -> dict:
        """The record of job ``(index, start)``: the start and each cell's race summary."""
        index, start = job
        record = {"index": index, "start": {car: np.asarray(x).tolist() for car, x in start.items()}, "cells": {}}
        for a in self.config.ego_alphas:
            for b in self.config.opponent_alphas:
                self.ego.alpha, self.opponent.alpha = a, b
                result = run_race(self.env, {EGO: self.ego, OPPONENT: self.opponent}, start, steps=self.config.steps)
                record["cells"][cell_name(a, b)] = result.summary()
        return record


def summarize(config: RespondConfig, records: list[dict]) -> dict:
    """The results document (module docstring) from the raced records."""
    egos, opps = config.ego_alphas, config.opponent_alphas
    cells = {cell_name(a, b): {"ego_alpha": a, "opponent_alpha": b,
                               **outcome_rates([r["cells"][cell_name(a, b)] for r in records])}
             for a in egos for b in opps}
    reference = cells[cell_name(1.0, 1.0)]["crash_rate"]
    best = {}
    for b in opps:
        allowed = [a for a in egos if cells[cell_name(a, b)]["crash_rate"] <= reference] or [1.0]
        best[b] = max(allowed, key=lambda a: (cells[cell_name(a, b)]["wins"], cells[cell_name(a, b)]["mean_final_gap"],
                                               a == 1.0))
    wins = np.array([[[r["cells"][cell_name(a, b)]["win"] for b in opps] for a in egos] for r in records], dtype=float)
    safe = [i for i, a in enumerate(egos) if all(cells[cell_name(a, b)]["crash_rate"] <= reference for b in opps)] \
        or [egos.index(1.0)]
    fixed = max(safe, key=lambda i: (wins[:, i, :].mean(), i == egos.index(1.0)))
    oracle_per_start = np.mean([wins[:, egos.index(best[b]), j] for j, b in enumerate(opps)], axis=0)
    diff = oracle_per_start - wins[:, fixed, :].mean(axis=1)
    headroom = {"oracle_win_rate": float(oracle_per_start.mean()), "best_fixed_alpha": egos[fixed],
                "best_fixed_win_rate": float(wins[:, fixed, :].mean()), "headroom": float(diff.mean()),
                "headroom_ci95": mean_ci95(diff)}
    contacts = np.array([[[r["cells"][cell_name(a, b)]["crash"] for b in opps] for a in egos] for r in records],
                        dtype=float)
    return {"config": {**asdict(config), "ego_alphas": list(egos), "opponent_alphas": list(opps)},
            "starts": len(records), "complete": len(records) == config.starts,
            "reference_crash_rate": reference, "cells": cells,
            "best_response": [{"opponent_alpha": b, "ego_alpha": best[b]} for b in opps],
            "headroom": headroom, "priced_headroom": [_priced_headroom(wins, contacts, egos, opps, price)
                                                      for price in CONTACT_PRICES],
            "records": records}


def _priced_headroom(wins: np.ndarray, contacts: np.ndarray, egos, opps, price: float) -> dict:
    """The headroom when a race scores ``win - price * contact`` (module docstring); ``wins`` and
    ``contacts`` are ``(starts, ego alphas, opponent alphas)`` arrays of 0/1."""
    score = wins - price * contacts
    answers, fixed = _choices(score)
    diff = _oracle_minus_fixed(score, answers, fixed)
    even = np.arange(len(score)) % 2 == 0
    folds = [_oracle_minus_fixed(score[test], *_choices(score[pick]))
             for pick, test in ((even, ~even), (~even, even)) if pick.any() and test.any()]
    held_out = np.concatenate(folds) if folds else np.zeros(0)  # one start: no fold
    oracle = diff + score[:, fixed, :].mean(axis=1)
    return {"price": price, "answers": [{"opponent_alpha": b, "ego_alpha": egos[i]} for b, i in zip(opps, answers)],
            "oracle_score": float(oracle.mean()),
            "oracle_contact_rate": float(np.mean([contacts[:, i, j] for j, i in enumerate(answers)])),
            "best_fixed_alpha": egos[fixed], "best_fixed_score": float(score[:, fixed, :].mean()),
            "best_fixed_contact_rate": float(contacts[:, fixed, :].mean()),
            "headroom": float(diff.mean()), "headroom_ci95": mean_ci95(diff),
            "headroom_cv": float(held_out.mean()) if held_out.size else float("nan"),
            "headroom_cv_ci95": mean_ci95(held_out) if held_out.size else [float("nan")] * 2}


def _choices(score: np.ndarray) -> tuple[np.ndarray, int]:
    """Per opponent alpha the best-scoring ego alpha (index), and the best-scoring single one."""
    return score.mean(axis=0).argmax(axis=0), int(score.mean(axis=(0, 2)).argmax())


def _oracle_minus_fixed(score: np.ndarray, answers: np.ndarray, fixed: int) -> np.ndarray:
    """Per start: the mean score of ``answers`` (one per opponent alpha) minus that of ``fixed``."""
    oracle = np.mean([score[:, i, j] for j, i in enumerate(answers)], axis=0)
    return oracle - score[:, fixed, :].mean(axis=1)


def markdown_table(results: dict) -> str:
    """Win rate per cell (rows ego alpha, columns opponent alpha), the best responses, the headroom."""
    egos, opps = results["config"]["ego_alphas"], results["config"]["opponent_alphas"]
    cells = results["cells"]
    lines = [f"{results['starts']} {results['config']['scenario']} starts (seed {results['config']['seed']}), "
             f"{results['config']['steps'] * 0.1:g} s races; cell: ego wins % / contact %", "",
             "| ego alpha \\ opponent alpha | " + " | ".join(f"{b:g}" for b in opps) + " |",
             "|---|" + "---|" * len(opps)]
    for a in egos:
        row = [f"{100 * cells[cell_name(a, b)]['win_rate']:.0f} / {100 * cells[cell_name(a, b)]['crash_rate']:.0f}"
               for b in opps]
        lines.append(f"| {a:g} | " + " | ".join(row) + " |")
    h = results["headroom"]
    lines += ["", "Best response (most wins at a contact rate <= the normalized pair's "
              f"{100 * results['reference_crash_rate']:.1f}%): "
              + ", ".join(f"{r['opponent_alpha']:g} -> {r['ego_alpha']:g}" for r in results["best_response"]),
              f"Headroom of knowing the opponent: oracle {100 * h['oracle_win_rate']:.1f}% vs best fixed alpha "
              f"{h['best_fixed_alpha']:g} {100 * h['best_fixed_win_rate']:.1f}%: {100 * h['headroom']:+.1f} points "
              f"[{100 * h['headroom_ci95'][0]:+.1f}, {100 * h['headroom_ci95'][1]:+.1f}]"]
    for p in results.get("priced_headroom", []):
        lines.append(f"Contact priced at {p['price']:g} win(s): oracle {100 * p['oracle_score']:.1f} (answers "
                     + ", ".join(f"{r['opponent_alpha']:g} -> {r['ego_alpha']:g}" for r in p["answers"])
                     + f"; contact {100 * p['oracle_contact_rate']:.1f}%) vs best fixed alpha {p['best_fixed_alpha']:g} "
                     f"{100 * p['best_fixed_score']:.1f} (contact {100 * p['best_fixed_contact_rate']:.1f}%): "
                     f"{100 * p['headroom']:+.1f} points [{100 * p['headroom_ci95'][0]:+.1f}, "
                     f"{100 * p['headroom_ci95'][1]:+.1f}]; cross-validated {100 * p['headroom_cv']:+.1f} "
                     f"[{100 * p['headroom_cv_ci95'][0]:+.1f}, {100 * p['headroom_cv_ci95'][1]:+.1f}]")
    return "\n".join(lines) + "\n"


def _resumed_records(config: RespondConfig, path: Path, starts: list[dict]) -> list[dict]:
    """The finished starts of a previous map in ``path`` (its ``results.json``), checked to be
    this map's: the same configuration but for the number of starts, and the same start states.
    ``ValueError`` (one line) if they are not."""
    try:
        previous = json.loads(path.read_text())
        old, records = previous["config"], previous["records"]
    except (OSError, ValueError, KeyError) as exc:
        raise ValueError(f"cannot resume from {path}: {exc}") from None
    new = {**asdict(config), "ego_alphas": list(config.ego_alphas), "opponent_alphas": list(config.opponent_alphas)}
    made_with = {f.name: f.default for f in fields(RespondConfig)}  # a map older than a field used its default
    differ = [k for k in new if k != "starts" and old.get(k, made_with.get(k)) != new[k]]
    if differ:
        raise ValueError(f"cannot resume from {path}: its map has another {', '.join(differ)} "
                         f"({', '.join(f'{old.get(k)!r}' for k in differ)})")
    kept = [r for r in records if r["index"] < config.starts]
    for r in kept:
        if not all(np.array_equal(np.asarray(r["start"][car]), np.asarray(starts[r["index"]][car]).tolist())
                   for car in r["start"]):
            raise ValueError(f"cannot resume from {path}: its start {r['index']} is not this map's")
    return kept


def _save(config: RespondConfig, records: list[dict], out: Path) -> dict:
    """Summarize ``records`` and write ``results.json`` (atomically), ``table.md`` and the heatmaps."""
    results = summarize(config, sorted(records, key=lambda r: r["index"]))
    partial = out / "results.json.partial"
    partial.write_text(json.dumps(results, indent=1))
    partial.replace(out / "results.json")
    (out / "table.md").write_text(markdown_table(results))
    plot_response_map(results, out / "response_map.png")
    return results


def run_respond(config: RespondConfig, out_dir, workers: int = 1, backend: str = "local", progress: bool = True,
                resume: bool = False, save_every: float = 300.0) -> dict:
    """Race the map; write ``results.json``, ``table.md`` and ``response_map.png`` to ``out_dir``.

    The finished starts (every cell of each) are saved every ``save_every`` seconds
    (``"complete": false`` until the last), and on Ctrl-C before ``KeyboardInterrupt``
    propagates. ``resume=True`` keeps the finished starts of ``out_dir/results.json`` (the same
    map, see :func:`_resumed_records`; more starts than it had are allowed) and races the rest.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    starts = sample_starts(config)
    records = _resumed_records(config, out / "results.json", starts) if resume else []
    done = {r["index"] for r in records}
    todo = [(i, start) for i, start in enumerate(starts) if i not in done]
    results, last_save = None, time.monotonic()
    try:
        for record in run_jobs(CellRacer, config, todo, workers, backend, progress, "starts (every cell)", "start"):
            records.append(record)
            if time.monotonic() - last_save >= save_every:
                _save(config, records, out)
                last_save = time.monotonic()
    finally:
        if records:
            results = _save(config, records, out)
    return results
