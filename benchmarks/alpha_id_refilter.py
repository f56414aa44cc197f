"""Tune :class:`agents.AlphaEstimator`'s noise model without solving a game again.

The estimator's cost is its predictions (one game solve per grid point and interacting step);
its filter is cheap. ``--record`` races the opponents of ``alpha_id_bench.py`` (the same
kinds, starts and switches) against a normalized ego, with an estimator whose every replica
predicts at every step (``min_weight=0``), and saves the states, each step's grid predictions
and whether the collision rows were active. The predictions then no longer depend on the
belief, so ``--refilter`` reruns the filter on them, exactly, for any noise model
(``input_noise``, ``switch_rate``, ``outlier_rate``, ``p_other``). It prints the bench's
table, one block per setting.

    python benchmarks/alpha_id_refilter.py --record preds.npz [--races 20] [--seed 0] [--workers 2]
    python benchmarks/alpha_id_refilter.py --refilter preds.npz --steering-noise 0.003 0.0015 [--switch-rate 0.02]

With the recording's own noise model the refilter gives the bench's ``all`` estimator exactly.
The default estimator (``exact``) leaves out the replicas of weight below 0.02: they copy a
neighbour's prediction and restart from its solution. So a refiltered setting is not the
``exact`` estimator's: confirm a chosen setting with ``alpha_id_bench.py`` itself.
"""
from __future__ import annotations

import argparse
import itertools

import numpy as np

from agents import EGO, OPPONENT, agent_game
from agents.alpha_estimator import AlphaEstimator
from agents.opponents import sample_opponent
from gne_racing_env import parallel_env
from gne_racing_env.commands.options import check_output_file
from gne_racing_env.racing import PAPER_MC_V_MAX
from gne_racing_env.study.runner import run_jobs

from alpha_id_bench import STEPS, BenchWorker, _kinds, score, table


class RecordWorker(BenchWorker):
    """The bench's env and agents with an all-replica estimator; ``race(job)`` records one start."""

    def __init__(self, config: dict):
        super().__init__({"estimators": []})
        self.recorder = self.estimator(min_weight=0.0)

    def race(self, job) -> dict:
        """``job = (seed, {kind: OpponentSpec})``: per kind the states ``(T + 1, 2, 6)``, the grid
        predictions ``(T, K, 2)``, the interaction flags and true alphas ``(T,)``, the switch step."""
        seed, specs = job
        out = {}
        for kind, spec in specs.items():
            self.opponent.set_spec(spec)
            self.ego.reset()
            self.opponent.reset()
            est = self.recorder
            self.env.reset(seed=seed, options={"scenario": "paper_mc"})
            est.reset()
            est.update(self.env.states)
            states, predictions, interacting, truth = [_stack(self.env.states)], [], [], []
            for step in range(STEPS):
                now = self.env.states
                truth.append(spec.alpha_at(step))
                self.env.step({EGO: self.ego.act(now), OPPONENT: self.opponent.act(now)})
                est.update(self.env.states)
                states.append(_stack(self.env.states))
                predictions.append(est.last_predictions.copy())
                interacting.append(not est.last_gated)
                if not self.env.agents:
                    break
            out[kind] = {"states": np.array(states), "predictions": np.array(predictions),
                         "interacting": np.array(interacting), "truth": np.array(truth, dtype=float),
                         "switch_step": -1 if spec.switch_step is None else spec.switch_step}
        return out


def _stack(states: dict) -> np.ndarray:
    return np.array([states[EGO], states[OPPONENT]], dtype=float)


def record(path: str, races: int, seed: int, workers: int) -> None:
    kinds = _kinds()
    switch_rng = np.random.default_rng(seed)  # as alpha_id_bench.py: the same switches
    jobs = [(seed + i, {kind: sample_opponent(switch_rng, ("switching",), race_steps=STEPS) if spec is None
                        else spec for kind, spec in kinds.items()}) for i in range(races)]
    arrays = {}
    for i, rec in enumerate(run_jobs(RecordWorker, {}, jobs, workers=workers, desc="starts", unit="start")):
        for kind, r in rec.items():
            for key, value in r.items():
                arrays[f"{i}|{kind}|{key}"] = np.asarray(value)
    np.savez_compressed(path, **arrays)
    print(f"recorded {races} starts x {len(kinds)} opponent kinds to {path}")


def load(path: str) -> list[dict]:
    """Per start ``{kind: {states, predictions, interacting, truth, switch_step}}``."""
    data = np.load(path)
    starts: dict[int, dict] = {}
    for name in data.files:
        i, kind, key = name.split("|")
        starts.setdefault(int(i), {}).setdefault(kind, {})[key] = data[name]
    return [starts[i] for i in sorted(starts)]


def refilter(estimator: AlphaEstimator, r: dict) -> list[tuple]:
    """The bench's trace of one recorded race (see ``alpha_id_bench.race``) under ``estimator``'s
    filter, with the recorded predictions in place of the replicas' solves."""
    states = [{EGO: s[0], OPPONENT: s[1]} for s in r["states"]]
    estimator.reset()
    estimator.update(states[0])
    trace = []
    for t, predicted in enumerate(r["predictions"]):
        estimator._predict = lambda prev, reference, predicted=predicted: predicted
        estimator.update(states[t + 1])
        trace.append((r["truth"][t], estimator.alpha, *estimator.interval(0.9), bool(r["interacting"][t]),
                      estimator.last_information, estimator.update_times[-1], estimator.informative,
                      estimator.p_other))
    del estimator._predict
    return trace


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--record", help="race and save the predictions here (.npz)")
    parser.add_argument("--races", type=int, default=20, help="starts per opponent kind (default 20)")
    parser.add_argument("--seed", type=int, default=0, help="first start seed")
    parser.add_argument("--workers", type=int, default=1, help="parallel processes for --record")
    parser.add_argument("--refilter", help="rerun the filter on the predictions saved here")
    parser.add_argument("--acceleration-noise", type=float, nargs="+", default=[0.05],
                        help="input noise on the acceleration (m/s^2); several: a sweep")
    parser.add_argument("--steering-noise", type=float, nargs="+", default=[0.003],
                        help="input noise on the steering (rad); several: a sweep")
    parser.add_argument("--switch-rate", type=float, nargs="+", default=[0.02], help="forgetting per step")
    parser.add_argument("--outlier-rate", type=float, nargs="+", default=[0.05], help="outlier probability")
    args = parser.parse_args(argv)
    if not (args.record or args.refilter):
        parser.error("give --record PATH or --refilter PATH")
    if args.record:
        try:
            check_output_file(args.record, "--record")
        except ValueError as exc:
            parser.error(str(exc))
        if args.races < 1 or args.workers < 1:
            parser.error("--races and --workers must be at least 1")
        record(args.record, args.races, args.seed, args.workers)
    if args.refilter:
        starts = load(args.refilter)
        env = parallel_env(track="L", n_cars=2, v_max=PAPER_MC_V_MAX, max_steps=STEPS)
        game = agent_game(env.track, 2, env.params)
        results = {}
        for a, d, h, o in itertools.product(args.acceleration_noise, args.steering_noise, args.switch_rate,
                                            args.outlier_rate):
            est = AlphaEstimator(EGO, OPPONENT, game=game, input_noise=(a, d), switch_rate=h, outlier_rate=o)
            label = f"noise ({a:g}, {d:g}), switch {h:g}, outlier {o:g}"
            results[label] = {kind: score([refilter(est, s[kind]) for s in starts],
                                          [None if s[kind]["switch_step"] < 0 else int(s[kind]["switch_step"])
                                           for s in starts])
                              for kind in starts[0]}
        print(f"{len(starts)} recorded starts per opponent kind ({args.refilter}); update ms: the filter alone\n")
        print(table(results))


if __name__ == "__main__":
    main()
