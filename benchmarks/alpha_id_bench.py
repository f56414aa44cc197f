"""How well :class:`agents.AlphaEstimator` reads an opponent's alpha in closed-loop races.

A normalized GNE-MPC ego (``car_0``) races an opponent (``car_1``) from the paper's
Monte Carlo starts (``paper_mc``, top speeds ``PAPER_MC_V_MAX``), 6 s races (60 steps of
0.1 s). Opponent kinds, every kind from the same starts (seeds ``--seed .. --seed + N - 1``):

- GNE-MPC with a known alpha in {0.05, 0.2, 1, 5, 20} (its factor over the ego's);
- ``switching``: GNE-MPC that starts aggressive (alpha ~ logU[0.05, 0.3]) and turns yielding
  (logU[3, 20]) or the reverse, at a step drawn from 30-70% of the race
  (:func:`agents.opponents.sample_opponent`);
- ``blind``: the opponent-blind MPC, which is not a GNE agent (no true alpha).

Up to four estimators watch every race (:data:`ESTIMATORS`, ``--estimators``): ``exact`` fed
the exact states; ``all`` the same with every replica solving at every step (``min_weight=0``);
``fast`` fed the exact states and the ego's own plan from the previous states
as its ``reference``, predicting by continuation in alpha; ``noisy`` fed noisy states (1 cm on
``s`` and ``e_y`` -- i.e. on positions --, 0.01 rad on ``e_psi``; speed exact), each with the
matching observation noise (and, noisy, a larger input noise: :data:`NOISY_INPUT_NOISE`).
Per estimator and opponent kind:

- ``informative``: share of races that ever became informative (``est.informative``);
- ``err@0.5/1/2 s``: median ``|log alpha_hat - log alpha|`` once the race has had 5 / 10 / 20
  steps of *interaction* (steps at which the collision rows were active at the estimator's
  gate -- its first solve, or its reference --, i.e. the gate was open), over the races that got that far (count in brackets);
- ``cover@1 s``: share of those races whose 90% interval contains the true alpha at 1 s;
- ``switch delay``: seconds of interaction after the switch until the estimate is nearer (in
  log) to the new alpha than to the old one; median over the switches that got detected,
  and how many did;
- ``update ms``: CPU time per ``update`` (``time.process_time``), mean and p99;
- for the blind MPC: the final ``p_other`` (probability of "not a GNE agent") and the final
  alpha estimate, medians.

Targets: err@1 s <= 0.4; 90% coverage in [80%, 97%]; a switch detected within 1 s
of interaction; update mean <= 3 ms.

``--off-grid``: each start's fixed opponents play ``alpha * exp(U[-h, h])`` instead of ``alpha``,
``h`` half the log spacing of the estimator's default grid (0.49), drawn per start and kind before any
race. The bench's alphas 0.05 and 1 sit on (and 20 near) grid points of that grid, where an estimate in
the right cell is right to the cell's centre; off the grid the truth lies anywhere in its cell, as an
unknown opponent's would.

    python benchmarks/alpha_id_bench.py [--races 100] [--seed 0] [--workers 2] [--json out.json]
        [--collision linearized]

``--collision linearized`` plays every GNE game of the bench (ego, opponents, the estimators'
replicas) with linearized collision rows (:class:`~gne_racing_env.racing.game.GameConfig`).

Ctrl-C (or SIGTERM) stops the run and scores the starts whose races (every opponent kind) are finished.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import time

import numpy as np

from agents import EGO, OPPONENT, GNEMPCAgent, agent_game
from agents.base import closed_loop_config
from agents.alpha_estimator import ALPHA_RANGE, GRID_SIZE, AlphaEstimator
from agents.opponents import Opponent, OpponentSpec, sample_opponent
from gne_racing_env import parallel_env
from gne_racing_env.commands.options import check_output_file
from gne_racing_env.racing import PAPER_MC_V_MAX
from gne_racing_env.racing.game import COLLISION_MODELS
from gne_racing_env.study.runner import run_jobs

ALPHAS = (0.05, 0.2, 1.0, 5.0, 20.0)
STEPS = 60
CHECKPOINTS = {"0.5 s": 5, "1 s": 10, "2 s": 20}
POSITION_NOISE, HEADING_NOISE = 0.01, 0.01
#: The noisy estimator's input noise ``(a, delta)``: its replicas solve from noisy states, and
#: measured on paper_mc seeds 1-2 (alpha 1, 80 steps) a replica's steering then differs from the
#: opponent's by 0.042 rad (standard deviation; median 0.012, p90 0.068), acceleration by 0.003.
NOISY_INPUT_NOISE = (0.05, 0.04)
#: The estimators: ``exact`` (exact states, one replica solve per grid point from its own
#: history), ``fast`` (exact states, the ego's own plan as the reference and continuation in
#: alpha: ``AlphaEstimator(continuation=True)``), ``noisy`` (noisy states, as ``exact``),
#: ``all`` (as ``exact``, but every replica solves at every step: ``min_weight=0``).
ESTIMATORS = ("exact", "fast", "noisy", "all")


def noisy(track, states: dict, rng: np.random.Generator) -> dict:
    """States with ``N(0, 1 cm)`` on ``s`` and ``e_y``, ``N(0, 0.01 rad)`` on ``e_psi``; ``X, Y`` recomputed."""
    out = {}
    for car, x in states.items():
        y = np.array(x, dtype=float)
        y[1] += rng.normal(0.0, HEADING_NOISE)
        y[2] += rng.normal(0.0, POSITION_NOISE)
        y[3] += rng.normal(0.0, POSITION_NOISE)
        X, Y, _ = track.frenet_to_global(y[2], y[3])
        y[4], y[5] = float(X), float(Y)
        out[car] = y
    return out


def race(env, ego, opponent, estimators, seed: int) -> dict:
    """One race; per estimator the trace of (true alpha, estimate, interval, interaction, information)."""
    ego.reset()
    opponent.reset()
    env.reset(seed=seed, options={"scenario": "paper_mc"})
    rng = np.random.default_rng(10_000 + seed)
    traces = {name: [] for name in estimators}
    observed = {"exact": env.states}
    observed["noisy"] = noisy(env.track, observed["exact"], rng)
    observed["fast"] = observed["all"] = observed["exact"]
    for name, est in estimators.items():
        est.reset()
        est.update(observed[name])
    for step in range(STEPS):
        states = env.states
        truth = opponent.spec.alpha_at(step)
        env.step({EGO: ego.act(states), OPPONENT: opponent.act(states)})
        # the ego's plan from the previous states: the fast estimator's reference
        reference = ego.last_act_solution
        observed = {"exact": env.states}
        observed["noisy"] = noisy(env.track, observed["exact"], rng)
        observed["fast"] = observed["all"] = observed["exact"]
        for name, est in estimators.items():
            est.update(observed[name], reference=reference if name == "fast" else None)
            traces[name].append((truth, est.alpha, *est.interval(0.9), not est.last_gated, est.last_information,
                                 est.update_times[-1], est.informative, est.p_other))
        if not env.agents:
            break
    return traces


def score(traces: list[list[tuple]], switch_steps: list[int | None]) -> dict:
    """The table's numbers for one estimator and one opponent kind (see the module docstring)."""
    out = {"races": len(traces), "informative": float(np.mean([any(t[7] for t in tr) for tr in traces]))}
    for label, need in CHECKPOINTS.items():
        errors, covered = [], []
        for tr in traces:
            seen = np.cumsum([t[4] for t in tr])
            hit = np.flatnonzero(seen >= need)
            if hit.size and np.isfinite(tr[hit[0]][0]):
                truth, est, lo, hi = tr[hit[0]][:4]
                errors.append(abs(np.log(est) - np.log(truth)))
                covered.append(lo <= truth <= hi)
        out[f"err@{label}"] = float(np.median(errors)) if errors else None
        out[f"n@{label}"] = len(errors)
        out[f"cover@{label}"] = float(np.mean(covered)) if covered else None
    delays, switches = [], 0
    for tr, at in zip(traces, switch_steps):
        if at is None or at >= len(tr):
            continue
        switches += 1
        before, after = np.log(tr[at - 1][0]), np.log(tr[at][0])
        interaction = 0
        for t in tr[at:]:
            interaction += t[4]
            if abs(np.log(t[1]) - after) < abs(np.log(t[1]) - before):
                delays.append(interaction * 0.1)
                break
    out["switches"], out["detected"] = switches, len(delays)
    out["switch_delay_s"] = float(np.median(delays)) if delays else None
    times = np.array([t[6] for tr in traces for t in tr]) * 1e3
    out["update_ms_mean"], out["update_ms_p99"] = float(times.mean()), float(np.percentile(times, 99))
    out["p_other_final"] = float(np.median([tr[-1][8] for tr in traces]))
    out["alpha_final"] = float(np.median([tr[-1][1] for tr in traces]))
    return out


def _fmt(value, spec="{:.2f}"):
    return "–" if value is None else spec.format(value)


def table(results: dict) -> str:
    rows = ["| observations | opponent | races | informative | err@0.5 s | err@1 s | err@2 s | cover@1 s "
            "| switches detected, median delay | p_other, alpha_hat at the end | update ms mean / p99 |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    for obs, kinds in results.items():
        for kind, r in kinds.items():
            errs = [f"{_fmt(r[f'err@{c}'])} ({r[f'n@{c}']})" for c in CHECKPOINTS]
            switch = f"{r['detected']}/{r['switches']}, {_fmt(r['switch_delay_s'], '{:.1f} s')}" if r["switches"] else "–"
            rows.append(f"| {obs} | {kind} | {r['races']} | {r['informative']:.0%} | {' | '.join(errs)} "
                        f"| {_fmt(r['cover@1 s'], '{:.0%}')} | {switch} | {r['p_other_final']:.2f}, "
                        f"{r['alpha_final']:.2g} | {r['update_ms_mean']:.1f} / {r['update_ms_p99']:.0f} |")
    return "\n".join(rows)


def _interrupt(signum, frame):
    raise KeyboardInterrupt


class BenchWorker:
    """One process's env, game, ego, opponent and estimators (a study worker of
    :func:`~gne_racing_env.study.runner.run_jobs`); ``race(job)`` races one start against every
    opponent kind. No solve has a wall-clock limit (as in the studies), so the races and the
    estimates do not depend on the machine's load."""

    def __init__(self, config: dict):
        self.env = parallel_env(track="L", n_cars=2, v_max=PAPER_MC_V_MAX, max_steps=STEPS)
        game = agent_game(self.env.track, 2, self.env.params, closed_loop_config(config.get("collision", "exact")))
        game.mcp.wait_compiled()
        self.ego = GNEMPCAgent(EGO, alpha=1.0, game=game, time_limit=math.inf)
        self.opponent = Opponent(OPPONENT, self.env.track, self.env.params, game=game, time_limit=math.inf)
        self.game = game
        every = {"exact": {}, "fast": {"continuation": True}, "all": {"min_weight": 0.0},
                 "noisy": {"input_noise": NOISY_INPUT_NOISE,
                           "observation_noise": (1e-3, HEADING_NOISE, POSITION_NOISE)}}
        self.switch_rate = config.get("switch_rate")
        self.estimators = {name: self.estimator(**every[name]) for name in config["estimators"]}

    def estimator(self, **options) -> AlphaEstimator:
        """An estimator of the opponent on this worker's game, without wall-clock limits (and
        with the run's ``--switch-rate`` when given)."""
        if self.switch_rate is not None:
            options = {"switch_rate": self.switch_rate, **options}
        return AlphaEstimator(EGO, OPPONENT, game=self.game, time_limit=math.inf, **options)

    def race(self, job: tuple[int, dict]) -> dict:
        """``job = (seed, {kind: OpponentSpec})``: ``{kind: (traces per estimator, switch step)}``."""
        seed, specs = job
        out = {}
        for kind, spec in specs.items():
            self.opponent.set_spec(spec)
            out[kind] = (race(self.env, self.ego, self.opponent, self.estimators, seed), spec.switch_step)
        return out


def _kinds(off_grid: bool = False) -> dict:
    """The opponent kinds; ``None``: a switching opponent drawn per start. ``off_grid``: the fixed
    kinds named ``alpha ~ a`` (their alphas are jittered per start)."""
    kinds = {f"alpha {'~' if off_grid else '='} {a:g}": OpponentSpec("normalized", a, a) for a in ALPHAS}
    kinds["switching"] = None
    kinds["blind"] = OpponentSpec("blind")
    return kinds


def _off_grid(spec: OpponentSpec, rng: np.random.Generator) -> OpponentSpec:
    """A fixed-alpha ``spec`` with its alpha moved by ``exp(U[-h, h])`` (``--off-grid``); others as given."""
    if spec.kind == "blind":
        return spec
    half = np.log(ALPHA_RANGE[1] / ALPHA_RANGE[0]) / (GRID_SIZE - 1) / 2
    alpha = float(spec.alpha * np.exp(rng.uniform(-half, half)))
    return OpponentSpec(spec.kind, alpha, alpha)


def _write(path: str, records: list[dict], seed: int, complete: bool, settings: dict) -> dict:
    """Score the finished starts and, with ``path``, save them (atomically); returns the results."""
    results = {obs: {kind: score([r[kind][0][obs] for r in records], [r[kind][1] for r in records])
                     for kind in records[0]} for obs in records[0][next(iter(records[0]))][0]}
    if path:
        tmp = f"{path}.tmp"
        with open(tmp, "w") as f:
            json.dump({"races": len(records), "seed": seed, "steps": STEPS, "complete": complete, **settings,
                       "results": results}, f, indent=1)
        os.replace(tmp, path)
    return results


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--races", type=int, default=100, help="starts per opponent kind (default 100)")
    parser.add_argument("--seed", type=int, default=0, help="first start seed")
    parser.add_argument("--workers", type=int, default=1, help="parallel processes (same results for any number)")
    parser.add_argument("--estimators", default=",".join(ESTIMATORS),
                        help=f"comma-separated estimators to run, of {', '.join(ESTIMATORS)} (default: all)")
    parser.add_argument("--switch-rate", type=float, default=None,
                        help="every estimator's forgetting per step (default: AlphaEstimator's, 0.02)")
    parser.add_argument("--collision", choices=COLLISION_MODELS, default="exact",
                        help="the game's collision rows (ego, GNE opponents and estimators)")
    parser.add_argument("--off-grid", action="store_true",
                        help="the fixed opponents' alphas jittered within the estimator's grid cells (docstring)")
    parser.add_argument("--json", help="write the results (and the settings) to this JSON file; "
                                       "rewritten after every finished start")
    args = parser.parse_args(argv)
    if args.races < 1:
        parser.error("--races must be at least 1")
    if args.workers < 1:
        parser.error("--workers must be at least 1")
    names = [n.strip() for n in args.estimators.split(",") if n.strip()]
    if not names or set(names) - set(ESTIMATORS):
        parser.error(f"--estimators must name some of {', '.join(ESTIMATORS)}, got {args.estimators!r}")
    if args.json:
        try:
            check_output_file(args.json, "--json")
        except ValueError as exc:
            parser.error(str(exc))

    if args.switch_rate is not None and not 0.0 <= args.switch_rate < 1.0:
        parser.error(f"--switch-rate must be in [0, 1), got {args.switch_rate}")
    settings = {"estimators": names, "switch_rate": args.switch_rate, "collision": args.collision,
                "off_grid": args.off_grid}
    kinds = _kinds(args.off_grid)
    switch_rng = np.random.default_rng(args.seed)  # drawn before any race: the same for any --workers
    jitter_rng = np.random.default_rng([args.seed, 1])  # (apart: the same switches with or without --off-grid)
    jobs = [(args.seed + i, {kind: sample_opponent(switch_rng, ("switching",), race_steps=STEPS) if spec is None
                             else _off_grid(spec, jitter_rng) if args.off_grid else spec
                             for kind, spec in kinds.items()}) for i in range(args.races)]
    records, started = [], time.perf_counter()
    signal.signal(signal.SIGTERM, _interrupt)  # a background run (SIGINT ignored) stops on SIGTERM
    try:  # Ctrl-C (SIGINT) stops after the finished starts and scores them
        for record in run_jobs(BenchWorker, settings, jobs, workers=args.workers, desc="starts", unit="start"):
            records.append(record)
            _write(args.json, records, args.seed, complete=len(records) == len(jobs), settings=settings)
    except KeyboardInterrupt:
        print(f"\ninterrupted: scoring the {len(records)} finished starts")
    if not records:
        return
    results = _write(args.json, records, args.seed, complete=len(records) == len(jobs), settings=settings)
    print(f"\n{len(records)} paper_mc starts per opponent kind (seeds {args.seed}..{args.seed + len(records) - 1}), "
          f"6 s races, {time.perf_counter() - started:.0f} s wall, {args.workers} worker(s)\n")
    print(table(results))


if __name__ == "__main__":
    main()
