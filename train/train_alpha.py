"""Train the alpha meta-policy: PPO (stable-baselines3) on ``AlphaSelect-v1`` (or ``-v0``).

``--env v1`` (the default) trains on ``AlphaSelect-v1`` (the observation includes the opponent
estimator's reading, crash penalty 10), ``--env v0`` on ``AlphaSelect-v0`` (the shipped
policy's task); ``MetaAlphaAgent`` tells the two apart by the saved policy's observation size.
Runs ``--n-envs`` copies of the env, each in its own subprocess (``SubprocVecEnv``; ``--n-envs 1``
runs in the main process). The envs step in lockstep and one decision costs 10 ms to over a
second (a cold start, the estimator's solves while the cars interact), so with one env per core a
core idles whenever its env finishes a step before the other's. The default, :data:`DEFAULT_ENVS`,
is three per core of this 2-core machine (``train/models/README.md``, "Training throughput").
The run logs SB3's progress table to ``OUT/progress.csv`` and every episode to
``OUT/monitor.csv``, shows a tqdm bar (decisions, with the races finished so far), saves
checkpoints to ``OUT/checkpoints/`` and the final policy to ``OUT/alpha_ppo.zip``.
``--minutes`` stops the run cleanly (and saves) after a wall-clock budget. ``--steps`` is
rounded up to whole PPO updates (SB3 collects whole rollouts). ``--out`` defaults to a new
``train/runs/alpha-<time>`` and never overwrites a model (the shipped one is in ``train/models``).

Example (how the shipped model was made, see ``train/models/README.md``)::

    python -m train.train_alpha --env v0 --steps 200000 --minutes 90 --seed 0
"""
from __future__ import annotations

import argparse
import numbers
import os
import sys
from pathlib import Path

import gymnasium
import numpy as np

from agents.adaptive import ALPHA_BOUNDS, OTHER_THRESHOLD, answer_at, load_best_response, log_table
from agents.meta_alpha import ALPHA_MAX, ALPHA_MIN, LOG_ALPHA_SCALE, RACE_STEPS, alpha_to_action
from agents.opponents import parse_population
from agents.base import closed_loop_config
from gne_racing_env.commands.options import add_collision_argument
from gne_racing_env.study.alpha_select import DEFAULT_CRASH_PENALTY, crash_penalty_of
from train.common import (build_callbacks, check_out, default_out, learn_and_save, run_training, say_rounding,
                          whole_updates)

MODEL_NAME = "alpha_ppo.zip"
#: Race steps per alpha decision when training. Every step (the env's default ``k = 1``) an
#: exploring policy jitters alpha so much that it loses races a constant alpha wins: in
#: 60-step races against normalized opponents a constant alpha = 1 won 4 of 12 (seeds 0-11),
#: the exploring k = 1 policy 0 of its first 42 training races against that type.
DECISION_STEPS = 5
#: Alpha of the untrained policy's mean action. The best constant alpha in 6 s races
#: against the mixed population (300 held-out races: alpha = 0.05 won 17.0%, 0.2 10.0%,
#: 1 12.0%, 5 6.0%; train/models/README.md), so PPO learns *departures* from the best
#: fixed strategy instead of first having to find it from alpha = 1.
INITIAL_ALPHA = 0.05
#: Envs (subprocesses) by default. Measured on 22 Dec 2026 (v1, linearized rows, continuation
#: estimator, 3-minute runs): 2 / 4 / 6 / 8 envs finished 306-313 / 345 / 371 / 367 races; in
#: 6 minutes 2 envs 614, 6 envs 739 (1.20x). (On 20 Dec, with slower solves, four envs had not
#: made PPO updates faster.)
DEFAULT_ENVS = 6


def make_env(rank: int, seed: int, population: str, k: int, steps: int, crash_penalty: float, env: str = "v1",
             collision: str = "exact", continuation: bool = False):
    """A thunk building one ``AlphaSelect-<env>`` (imports inside, for the subprocesses)."""

    def thunk():
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        import gne_racing_env  # noqa: F401  (registers AlphaSelect-v0 and -v1)

        made = gymnasium.make(f"AlphaSelect-{env}", population=population, k=k, steps=steps,
                              crash_penalty=crash_penalty, collision=collision, continuation=continuation)
        made.reset(seed=seed + rank)
        return made

    return thunk


def ppo_kwargs(n_envs: int, n_steps: int | None = None) -> dict:
    """The PPO hyper-parameters: conservative updates on large rollouts, because a race's
    return is mostly luck of the start and the opponent.

    Measured on the shipped evaluation's 300 paired races: the return has variance ~2.4
    while fixed alphas differ by only ~0.1-0.3 in mean return, and pairing races does not
    help (correlation 0.3-0.4 between two alphas' returns from the same start). SB3-style
    defaults (256 decisions per update, 10 epochs, lr 3e-4) chased that noise: started at
    alpha = 0.05, the training win rate fell from 17.6% to 13.4% within 1,000 races while
    the policy's alpha jittered between 0.02 and 0.4. So: ``n_steps`` per env giving 1,024
    decisions per update (about 85 races of 12 decisions at ``k = 5``), 4 epochs of
    minibatches of 128 at lr 1e-4, updates stopped early past a KL of 1.5 x 0.01; a small
    [64, 64] MLP (a small zip) whose action noise (``log_std_init = -1.5``: one standard
    deviation is 0.22 in action units, alpha times or over 2.4) does not drown the race in
    alpha jitter."""
    n_steps = max(32, 1024 // n_envs) if n_steps is None else int(n_steps)
    if n_steps < 2:
        raise ValueError(f"n_steps must be >= 2, got {n_steps}")
    return dict(n_steps=n_steps, batch_size=min(128, n_steps * n_envs), n_epochs=4,
                learning_rate=1e-4, gamma=0.99, gae_lambda=0.95, clip_range=0.2, ent_coef=0.0, target_kl=0.01,
                policy_kwargs=dict(net_arch=[64, 64], log_std_init=-1.5))


def check_initial_alpha(alpha) -> float:
    """``alpha`` as the untrained policy's alpha: a number in the action's range
    ``[ALPHA_MIN, ALPHA_MAX]`` (outside it the policy could not play it), else ``ValueError``."""
    if isinstance(alpha, bool) or not isinstance(alpha, numbers.Real) or not ALPHA_MIN <= alpha <= ALPHA_MAX:
        raise ValueError(f"initial alpha must be a number in [{ALPHA_MIN}, {ALPHA_MAX}], got {alpha!r}")
    return float(alpha)


def set_initial_alpha(model, alpha: float) -> None:
    """Make the untrained policy's mean action ``alpha_to_action(alpha)`` in every state
    (``alpha`` checked by :func:`check_initial_alpha`).

    SB3 initializes the action head with tiny weights (orthogonal, gain 0.01) and a zero bias,
    so its mean action is ~0 (alpha = 1) everywhere; this sets the bias to the action of
    ``alpha`` and zeroes the weights, so the mean is exactly that action until training moves it.
    """
    import torch

    head = model.policy.action_net
    with torch.no_grad():
        head.weight.zero_()
        head.bias.fill_(alpha_to_action(check_initial_alpha(alpha)))


#: Ranges of the v0 observation entries for :func:`imitate` (module ``alpha_select``'s layout):
#: gap, e_y ego / opp, v ego, dv, e_psi ego / opp, three curvatures, acc / yield of the opponent
#: and their averages, the current action, the time left.
V0_RANGES = [(-4.0, 4.0), (-1.0, 1.0), (-1.0, 1.0), (0.0, 3.2), (-1.5, 1.5), (-0.6, 0.6), (-0.6, 0.6),
             (-2.0, 2.0), (-2.0, 2.0), (-2.0, 2.0), (-4.0, 4.0), (-1.5, 1.5), (-4.0, 4.0), (-1.5, 1.5),
             (-1.0, 1.0), (0.0, 1.0)]


def rule_actions(obs: np.ndarray, answers) -> np.ndarray:
    """The adaptive rule's action for v1 observations ``(n, 20)``: alpha 1 (action 0) until the
    estimate is informative (``obs[:, 18]``) or when the opponent looks like no GNE agent
    (``p_other``, ``obs[:, 19]``, above :data:`~agents.adaptive.OTHER_THRESHOLD`), else the
    answers ``[(opponent alpha, ego alpha)]`` at ``alpha_hat`` (``obs[:, 16]``), log-linear
    between them, clipped to :data:`ALPHA_BOUNDS`; as :meth:`agents.AdaptiveGNEAgent.choose_alpha`."""
    answer = answer_at(log_table(answers), np.exp(obs[:, 16] * LOG_ALPHA_SCALE), ALPHA_BOUNDS)
    actions = np.array([alpha_to_action(a) for a in answer])
    return np.where((obs[:, 18] > 0.5) & (obs[:, 19] <= OTHER_THRESHOLD), actions, 0.0)[:, None]


def imitate(model, answers, samples: int = 8192, epochs: int = 300, seed: int = 0) -> float:
    """Fit the policy's mean action to :func:`rule_actions` (behaviour cloning before PPO), on
    ``samples`` synthetic v1 observations: v0 entries uniform over :data:`V0_RANGES`, log
    alpha_hat uniform over [-1, 1], widths over [0, 1.8], informative 0 or 1, p_other 0 or 1
    (the estimator's is nearly always close to one of them). The v0 entries
    vary so that the fit does not depend on them. Returns the final mean squared error
    (action units)."""
    import torch

    rng = np.random.default_rng(seed)
    low, high = np.array(V0_RANGES).T
    obs = np.hstack([rng.uniform(low, high, (samples, len(V0_RANGES))), rng.uniform(-1.0, 1.0, (samples, 1)),
                     rng.uniform(0.0, 1.8, (samples, 1)), rng.integers(0, 2, (samples, 2))]).astype(np.float32)
    target = torch.as_tensor(rule_actions(obs, answers), dtype=torch.float32)
    x = torch.as_tensor(obs)
    policy = model.policy
    params = [*policy.mlp_extractor.policy_net.parameters(), *policy.action_net.parameters()]
    optimizer = torch.optim.Adam(params, lr=3e-3)
    for _ in range(epochs):
        latent, _ = policy.mlp_extractor(policy.extract_features(x, policy.pi_features_extractor))
        loss = torch.mean((policy.action_net(latent) - target) ** 2)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return float(loss.detach())


def train(steps: int, seed: int, out: Path, population: str = "mixed", n_envs: int = DEFAULT_ENVS,
          k: int = DECISION_STEPS, race_steps: int = RACE_STEPS, minutes: float | None = None, progress: bool = True,
          subprocess: bool = True,
          n_steps: int | None = None, initial_alpha: float = INITIAL_ALPHA, crash_penalty: float | None = None,
          env: str = "v1", imitate_answers=None, resume: Path | None = None, collision: str = "exact",
          continuation: bool = False):
    """Train on ``AlphaSelect-<env>`` and save ``out / alpha_ppo.zip``; returns ``(model, summary dict)``.

    ``steps`` is rounded up to whole PPO updates (``n_steps x n_envs``); ``out`` is checked
    first (:func:`train.common.check_out`: a model there is never overwritten).
    ``initial_alpha``: the untrained policy's alpha (:func:`set_initial_alpha`);
    ``crash_penalty``: the env's crash penalty (``None``: the version's default,
    :data:`~gne_racing_env.study.alpha_select.DEFAULT_CRASH_PENALTY`); ``imitate_answers``
    (``v1`` only): start PPO from the adaptive rule with these ``(opponent alpha, ego alpha)``
    answers instead of ``initial_alpha`` (:func:`imitate`); ``resume``: continue training the
    policy saved there (its PPO settings; the steps count on from its own) instead of a new one.
    ``collision`` and ``continuation``: the env's racing game and estimator options
    (:class:`~gne_racing_env.study.alpha_select.AlphaSelectEnv`); the summary keeps them, and
    :class:`agents.MetaAlphaAgent` reads ``continuation`` from it."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor


    if steps < 1 or n_envs < 1:
        raise ValueError(f"steps and n_envs must be >= 1, got {steps}, {n_envs}")
    parse_population(population)  # fail early on a bad name
    check_initial_alpha(initial_alpha)  # and on a bad alpha or penalty, before any subprocess starts
    crash_penalty = crash_penalty_of(env, crash_penalty)
    if imitate_answers is not None and env != "v1":
        raise ValueError("imitating the adaptive rule needs the estimate in the observation: use env v1")
    if resume is not None and imitate_answers is not None:
        raise ValueError("resume continues a trained policy: do not imitate too")
    closed_loop_config(collision)  # ValueError for an unknown collision model
    if continuation and env != "v1":
        raise ValueError("continuation is an option of the v1 estimator: use env v1")
    if resume is not None and not Path(resume).is_file():
        raise ValueError(f"no policy to resume at {resume}")
    hyper = ppo_kwargs(n_envs, n_steps)
    out = check_out(out, MODEL_NAME)
    torch.set_num_threads(1)  # the envs need the cores; the [64, 64] MLP does not
    thunks = [make_env(i, seed, population, k, race_steps, crash_penalty, env, collision, continuation)
              for i in range(n_envs)]
    venv = SubprocVecEnv(thunks) if subprocess and n_envs > 1 else DummyVecEnv(thunks)
    venv = VecMonitor(venv, str(out / "monitor.csv"), info_keywords=("win", "crash", "opponent"))
    imitation = None
    if resume is None:
        model = PPO("MlpPolicy", venv, seed=seed, device="cpu", verbose=0, **hyper)
        set_initial_alpha(model, initial_alpha)
        imitation = None if imitate_answers is None else imitate(model, imitate_answers, seed=seed)
    else:
        try:
            model = PPO.load(resume, env=venv, device="cpu")
        except ValueError as exc:  # e.g. a v0 policy on v1
            venv.close()
            raise ValueError(f"cannot resume {resume} on AlphaSelect-{env}: {exc}") from None
        hyper = {**hyper, **{key: getattr(model, key) for key in ("n_steps", "batch_size", "n_epochs", "gamma",
                                                                   "gae_lambda", "ent_coef", "target_kl")}}
    total = whole_updates(steps, hyper["n_steps"] * n_envs)
    model.set_logger(configure(str(out), ["csv"]))
    callbacks = build_callbacks(total, out, n_envs, minutes, "alpha_ppo") if progress else None
    summary = {"env": f"AlphaSelect-{env}", "steps_requested": steps, "steps_planned": total, "seed": seed,
               "population": population, "n_envs": n_envs, "k": k, "race_steps": race_steps,
               "initial_alpha": initial_alpha, "crash_penalty": crash_penalty, "collision": collision,
               "continuation": bool(continuation),
               "imitated": None if imitate_answers is None else [list(map(float, p)) for p in imitate_answers],
               "imitation_mse": imitation, "resumed_from": None if resume is None else str(resume),
               "steps_before": int(model.num_timesteps)}
    return model, learn_and_save(model, venv, total, callbacks, out / MODEL_NAME, summary, hyper)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--env", choices=sorted(DEFAULT_CRASH_PENALTY), default="v1",
                        help="AlphaSelect-v1 (observation with the opponent estimate) or -v0")
    parser.add_argument("--steps", type=int, default=100_000,
                        help="total env steps (decisions), rounded up to whole PPO updates")
    parser.add_argument("--seed", type=int, default=0, help="seed of PPO and of the envs (env i gets seed + i)")
    parser.add_argument("--population", default="mixed", help="opponent population: mixed, gne, fixed or a "
                                                              "comma-separated list of types")
    parser.add_argument("--n-envs", type=int, default=DEFAULT_ENVS,
                        help="parallel envs, one subprocess each (SubprocVecEnv; 1: in this process)")
    parser.add_argument("--k", type=int, default=DECISION_STEPS,
                        help="race steps per alpha decision (alpha held k x 0.1 s)")
    parser.add_argument("--race-steps", type=int, default=RACE_STEPS,
                        help="race steps of 0.1 s per episode")
    parser.add_argument("--initial-alpha", type=float, default=INITIAL_ALPHA,
                        help="alpha of the untrained policy (0.05: the best fixed alpha)")
    parser.add_argument("--crash-penalty", type=float, default=None,
                        help="extra terminal penalty of a crash (None: the env's, v0 4, v1 10)")
    parser.add_argument("--n-steps", type=int, default=None, help="PPO rollout length per env (None: 1024 / n-envs, at least 32)")
    parser.add_argument("--minutes", type=float, default=None, help="stop (and save) after this wall time in minutes (None: no limit)")
    parser.add_argument("--imitate", type=Path, default=None,
                        help="a response map's results.json: start from the adaptive rule answering with its "
                             "best response (at --price) instead of --initial-alpha (v1)")
    parser.add_argument("--price", type=float, default=None, help="with --imitate: the map's answers at this "
                                                                   "contact price (wins)")
    parser.add_argument("--resume", type=Path, default=None,
                        help="continue training this saved policy (.zip) for --steps more decisions")
    add_collision_argument(parser)
    parser.add_argument("--continuation", action="store_true",
                        help="v1: the estimator predicts by continuation in alpha (cheaper; the policy keeps it)")
    parser.add_argument("--out", type=Path, default=None, help="run directory (None: a new train/runs/alpha-<time>)")
    args = parser.parse_args(argv)
    out = args.out if args.out is not None else default_out("alpha")

    def run():
        if args.price is not None and args.imitate is None:
            raise ValueError("--price picks --imitate's answers: give --imitate too")
        answers = None if args.imitate is None else load_best_response(args.imitate, args.price)
        if args.steps >= 1 and args.n_envs >= 1 and args.resume is None:  # (resumed: the policy's own n_steps)
            per_update = ppo_kwargs(args.n_envs, args.n_steps)["n_steps"] * args.n_envs
            say_rounding("train_alpha", args.steps, per_update, "decisions")
        return train(args.steps, args.seed, out, args.population, args.n_envs, args.k, args.race_steps,
                     args.minutes, n_steps=args.n_steps, initial_alpha=args.initial_alpha,
                     crash_penalty=args.crash_penalty, env=args.env, imitate_answers=answers,
                     resume=args.resume, collision=args.collision, continuation=args.continuation)

    return run_training("train_alpha", run, out, MODEL_NAME)


if __name__ == "__main__":
    sys.exit(main())
