"""Train a learned driver: PPO self-play on the racing ParallelEnv, one policy shared by both cars.

The route is PettingZoo's own tutorial: the ParallelEnv (``end_together=True``, so that every
car's episode ends at the first crash, as SuperSuit needs) -> ``supersuit.pettingzoo_env_to_vec_env_v1``
(one vector slot per car, so both cars feed one policy) -> ``supersuit.concat_vec_envs_v1``
(``--copies`` races side by side, ``base_class="stable_baselines3"``) -> SB3 ``PPO("MlpPolicy")``.

Each race starts from the paper's Monte Carlo start (``paper_mc``, top speeds
``PAPER_MC_V_MAX``) on the L track and lasts ``--race-steps`` steps of 0.1 s. The policy acts
in ``[-1, 1]^2`` (:func:`agents.rl_driver.to_physical` maps it to ``[a, delta]``). Per-step
reward of a car: the env's (own progress minus the opponent's, m) plus ``--progress-weight``
times its own progress, minus ``--crash-penalty`` when the car touches the other or leaves the
track (a car losing a zero-sum race would otherwise learn to end it by crashing).

Writes ``OUT/driver_ppo.zip`` with ``OUT/driver_ppo.json`` (settings, steps, time),
``OUT/progress.csv`` (SB3's log), ``OUT/monitor.csv`` (every car-episode) and checkpoints;
``--minutes`` stops the run cleanly (and saves). ``--out`` defaults to a new
``train/runs/driver-<time>`` and never overwrites a model. Example (the shipped driver,
``train/models/README.md``)::

    python -m train.train_driver --minutes 25 --steps 3000000 --seed 0
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from gymnasium.spaces import Box
from pettingzoo.utils import BaseParallelWrapper

from agents.rl_driver import to_physical
from gne_racing_env.envs.racing_env import parallel_env
from gne_racing_env.racing.scenarios import PAPER_MC_V_MAX
from train.common import (build_callbacks, check_out, default_out, learn_and_save, run_training, say_rounding,
                          whole_updates)

MODEL_NAME = "driver_ppo.zip"
RACE_STEPS = 60
CRASH_PENALTY = 1.0
PROGRESS_WEIGHT = 0.5
LOOKAHEAD = (0.5, 1.0, 2.0)


class DriverTraining(BaseParallelWrapper):
    """The training view of a two-car race (module docstring): ``paper_mc`` starts, normalized
    actions, shaped rewards. Everything else is the wrapped env's."""

    def __init__(self, env, crash_penalty: float = CRASH_PENALTY, progress_weight: float = PROGRESS_WEIGHT):
        super().__init__(env)
        self.crash_penalty, self.progress_weight = float(crash_penalty), float(progress_weight)
        self._box = Box(-1.0, 1.0, (2,), np.float32)
        self._progress: dict[str, float] = {}

    def action_space(self, agent):
        return self._box

    def reset(self, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed, options={**(options or {}), "scenario": "paper_mc"})
        self._progress = {a: info["progress"] for a, info in infos.items()}
        return obs, infos

    def step(self, actions):
        params = self.env.unwrapped.params
        index = self.env.unwrapped.possible_agents.index
        physical = {a: to_physical(u, params[index(a)]) for a, u in actions.items()}
        obs, rewards, terms, truncs, infos = self.env.step(physical)
        for a, info in infos.items():
            rewards[a] += self.progress_weight * (info["progress"] - self._progress[a])
            self._progress[a] = info["progress"]
            if info["contact"] or info["off_track"]:
                rewards[a] -= self.crash_penalty
        return obs, rewards, terms, truncs, infos


def make_training_env(race_steps: int = RACE_STEPS, crash_penalty: float = CRASH_PENALTY,
                      progress_weight: float = PROGRESS_WEIGHT, track: str = "L"):
    """One training race (:class:`DriverTraining` around ``parallel_env(..., end_together=True)``)."""
    env = parallel_env(track=track, n_cars=2, v_max=PAPER_MC_V_MAX, max_steps=race_steps, end_together=True,
                       lookahead=LOOKAHEAD)
    return DriverTraining(env, crash_penalty, progress_weight)


def make_vec_env(copies: int, seed: int, **kwargs):
    """The SuperSuit vector env for SB3: ``copies`` races x 2 cars = ``2 copies`` slots, one process.

    SuperSuit's SB3 wrapper has no ``seed()`` and resets without a seed (SuperSuit 3.11), and its
    copies are clones with one random state: race copy ``i`` is seeded here with ``seed + i``
    through the inner ``ConcatVecEnv`` (later resets continue those streams)."""
    import supersuit as ss

    venv = ss.pettingzoo_env_to_vec_env_v1(make_training_env(**kwargs))
    venv = ss.concat_vec_envs_v1(venv, copies, num_cpus=0, base_class="stable_baselines3")
    venv.venv.reset(seed=seed)
    return venv


def ppo_kwargs(n_steps: int = 512) -> dict:
    """PPO settings (SB3's defaults but for a [64, 64] net and ``log_std_init = -0.5``, an action
    noise of 0.6 of the half range, so early races are not all spins off the track)."""
    return dict(n_steps=int(n_steps), batch_size=256, n_epochs=10, learning_rate=3e-4, gamma=0.99, gae_lambda=0.95,
                clip_range=0.2, ent_coef=0.0, policy_kwargs=dict(net_arch=[64, 64], log_std_init=-0.5))


def train(steps: int, seed: int, out: Path, copies: int = 2, race_steps: int = RACE_STEPS,
          crash_penalty: float = CRASH_PENALTY, progress_weight: float = PROGRESS_WEIGHT, minutes: float | None = None,
          n_steps: int = 512, progress: bool = True):
    """Train, save ``out / driver_ppo.zip`` and its summary; returns ``(model, summary)``.

    ``steps`` (env steps of one car, summed over the ``2 copies`` slots) is rounded up to whole
    PPO updates of ``n_steps x 2 copies``; ``out`` is checked first (:func:`train.common.check_out`)."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecMonitor

    if copies < 1 or race_steps < 1 or n_steps < 2:
        raise ValueError(f"copies, race_steps must be >= 1 and n_steps >= 2, got {copies}, {race_steps}, {n_steps}")
    if not (np.isfinite(crash_penalty) and crash_penalty >= 0 and np.isfinite(progress_weight)):
        raise ValueError(f"crash_penalty must be >= 0 and progress_weight finite, got {crash_penalty}, {progress_weight}")
    total = whole_updates(steps, n_steps * 2 * copies)
    out = check_out(out, MODEL_NAME)
    torch.set_num_threads(1)
    set_random_seed(seed)  # torch, numpy, random (PPO(seed=...) would call the missing venv.seed())
    venv = VecMonitor(make_vec_env(copies, seed, race_steps=race_steps, crash_penalty=crash_penalty,
                                   progress_weight=progress_weight), str(out / "monitor.csv"))
    hyper = ppo_kwargs(n_steps)
    model = PPO("MlpPolicy", venv, device="cpu", verbose=0, **hyper)
    model.set_logger(configure(str(out), ["csv"]))
    callbacks = build_callbacks(total, out, venv.num_envs, minutes, "driver_ppo") if progress else None
    summary = {"steps_requested": steps, "steps_planned": total, "seed": seed, "track": "L", "scenario": "paper_mc",
               "v_max": list(PAPER_MC_V_MAX), "race_steps": race_steps, "copies": copies, "lookahead": list(LOOKAHEAD),
               "crash_penalty": crash_penalty, "progress_weight": progress_weight,
               "action": "normalized [-1, 1]^2 -> [a_min, a_max] x [-delta_max, delta_max]"}
    return model, learn_and_save(model, venv, total, callbacks, out / MODEL_NAME, summary, hyper)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--steps", type=int, default=1_000_000,
                        help="car-steps to train (rounded up to whole PPO updates)")
    parser.add_argument("--minutes", type=float, default=None, help="stop (and save) after this wall time in minutes (None: no limit)")
    parser.add_argument("--seed", type=int, default=0, help="seed of PPO and the races")
    parser.add_argument("--copies", type=int, default=2, help="races side by side (2 cars each)")
    parser.add_argument("--race-steps", type=int, default=RACE_STEPS, help="steps of 0.1 s per race")
    parser.add_argument("--crash-penalty", type=float, default=CRASH_PENALTY, help="penalty of a contact or off-track")
    parser.add_argument("--progress-weight", type=float, default=PROGRESS_WEIGHT, help="weight of own progress")
    parser.add_argument("--n-steps", type=int, default=512, help="PPO rollout length per vector slot")
    parser.add_argument("--out", type=Path, default=None, help="run directory (None: a new train/runs/driver-<time>)")
    args = parser.parse_args(argv)
    out = args.out if args.out is not None else default_out("driver")

    def run():
        say_rounding("train_driver", args.steps, args.n_steps * 2 * args.copies, "steps")
        return train(args.steps, args.seed, out, args.copies, args.race_steps, args.crash_penalty,
                     args.progress_weight, args.minutes, args.n_steps)

    return run_training("train_driver", run, out, MODEL_NAME)


if __name__ == "__main__":
    sys.exit(main())
