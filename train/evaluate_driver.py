"""How the learned driver fares against GNE-MPC agents from the paper's Monte Carlo starts.

The starts are the Monte Carlo study's (:func:`gne_racing_env.study.montecarlo.sample_starts`:
``--runs`` starts from one generator seeded with ``--seed``, L track, top speeds
``PAPER_MC_V_MAX``), so ``--seed 0 --runs 1000 --steps 60`` races exactly the starts of
``docs/montecarlo_6s_1000`` and each race pairs with the GNE-MPC egos' races there
(``--paired-with``: exact McNemar tests). ``--role ego``: the driver is ``car_0`` (the
faster trailing ego) against a GNE-MPC opponent of ``--opponent-alpha``; ``--role opponent``:
the driver is ``car_1`` against a GNE-MPC ego of ``--ego-alpha``. Outcomes are the ego's
(:func:`gne_racing_env.study.race.run_race`): win = ahead at the end with no contact and on
the track. Writes ``OUT/results.json`` (every race; rewritten every 50 races, ``"complete":
false`` until the end) and ``OUT/table.md`` (rates with 95% Wilson intervals).

    python -m train.evaluate_driver --runs 1000 --seed 0 --steps 60 --out out/driver_eval \\
        --paired-with docs/montecarlo_6s_1000/results.json
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from agents.rl_driver import DEFAULT_DRIVER


def rates(records: list[dict]) -> dict:
    """Win / contact / off-track counts and rates with 95% Wilson intervals, mean final gap (m)."""
    from gne_racing_env.study.stats import wilson_interval

    n = len(records)
    out = {"races": n, "mean_final_gap": float(np.mean([r["final_gap"] for r in records])) if n else float("nan")}
    for key in ("win", "crash", "offtrack", "opponent_offtrack"):
        k = sum(bool(r[key]) for r in records)
        out[key] = {"count": k, "rate": k / n if n else float("nan"), "ci95": list(wilson_interval(k, n))}
    return out


def table(summary: dict, paired: dict) -> str:
    """The markdown table of :func:`rates` rows (``summary``: label -> rates), McNemar beside."""
    lines = ["| strategy | races | win [95% CI] | contact [95% CI] | ego off track | opponent off track | "
             "mean final gap | McNemar p vs the driver |", "|---|---|---|---|---|---|---|---|"]

    def pct(x):
        return f"{100 * x['rate']:.1f}% [{100 * x['ci95'][0]:.1f}, {100 * x['ci95'][1]:.1f}]"

    for label, r in summary.items():
        p = paired.get(label)
        lines.append(f"| {label} | {r['races']} | {pct(r['win'])} | {pct(r['crash'])} | {100 * r['offtrack']['rate']:.1f}% | "
                     f"{100 * r['opponent_offtrack']['rate']:.1f}% | {r['mean_final_gap']:+.3f} m | "
                     f"{'–' if p is None else f'{p:.2g}'} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--model", type=Path, default=DEFAULT_DRIVER, help="the driver .zip")
    parser.add_argument("--runs", type=int, default=100, help="starts")
    parser.add_argument("--seed", type=int, default=0, help="seed of the starts (the Monte Carlo study's)")
    parser.add_argument("--steps", type=int, default=60, help="race steps of 0.1 s")
    parser.add_argument("--role", choices=("ego", "opponent"), default="ego", help="the driver's car")
    parser.add_argument("--opponent-alpha", type=float, default=1.0, help="GNE-MPC opponent's alpha (role ego)")
    parser.add_argument("--ego-alpha", type=float, default=1.0, help="GNE-MPC ego's alpha (role opponent)")
    parser.add_argument("--paired-with", type=Path, default=None,
                        help="a montecarlo results.json of the same starts, to pair with (role ego)")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    args = parser.parse_args(argv)
    try:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "results.json").touch()
    except OSError as exc:
        print(f"evaluate_driver: error: --out {args.out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    reference = json.loads(args.paired_with.read_text()) if args.paired_with else None
    if reference is not None:
        config = reference["config"]
        if (config["seed"], config["steps"], config["track"]) != (args.seed, args.steps, "L") or \
                reference["runs"] < args.runs:
            print(f"evaluate_driver: error: --paired-with {args.paired_with} raced other starts "
                  f"(seed {config['seed']}, steps {config['steps']}, {reference['runs']} runs)", file=sys.stderr)
            return 2

    from agents import GNEMPCAgent, RLDriverAgent
    from gne_racing_env.study.montecarlo import StudyConfig, sample_starts
    from gne_racing_env.study.race import EGO, OPPONENT, make_race_env, run_race
    from gne_racing_env.study.stats import mcnemar_exact

    starts = sample_starts(StudyConfig(runs=args.runs, seed=args.seed, steps=args.steps))
    env = make_race_env("L", steps=args.steps)
    driver_car, gne_car = (EGO, OPPONENT) if args.role == "ego" else (OPPONENT, EGO)
    alpha = args.opponent_alpha if args.role == "ego" else args.ego_alpha
    agents = {driver_car: RLDriverAgent(args.model, driver_car, track=env.track, vehicle_params=env.params),
              gne_car: GNEMPCAgent(gne_car, track=env.track, alpha=alpha, vehicle_params=env.params)}
    label = "RL driver (ego)" if args.role == "ego" else f"GNE-MPC ego alpha={alpha:g} vs the RL driver"
    records = []

    def write(complete: bool) -> dict:
        summary = {label: rates(records)}
        paired = {}
        if reference is not None and args.role == "ego":
            driver_wins = [r["win"] for r in records]
            for strategy in ("normalized", "non_normalized"):
                other = [race[strategy] for race in reference["races"][:len(records)]]
                name = f"GNE-MPC ego alpha={1.0 if strategy == 'normalized' else reference['config']['ego_alpha']:g}"
                summary[name] = rates(other)
                paired[name] = mcnemar_exact(driver_wins, [r["win"] for r in other]).p_value
        results = {"complete": complete, "model": str(args.model), "role": args.role, "gne_alpha": alpha,
                   "runs": args.runs, "seed": args.seed, "steps": args.steps, "summary": summary,
                   "mcnemar_p_vs_driver": paired, "races": records}
        (args.out / "results.json").write_text(json.dumps(results, indent=1))
        (args.out / "table.md").write_text(table(summary, paired))
        return results

    for index, start in enumerate(tqdm(starts, desc="races", unit="race", mininterval=5)):
        record = run_race(env, agents, start, steps=args.steps).summary()
        records.append({"index": index, **record})
        if len(records) % 50 == 0:
            write(False)
    write(True)
    print((args.out / "table.md").read_text(), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
