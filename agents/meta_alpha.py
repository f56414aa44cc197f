"""The RL meta-policy agent: a GNE-MPC agent whose ``alpha`` a trained policy picks online.

The policy is a stable-baselines3 model trained on ``AlphaSelect-v0``
(``train/train_alpha.py``). Every ``k`` steps the agent builds the env's observation from
the states it sees, with the env's own :class:`~gne_racing_env.envs.alpha_select.AlphaObserver`,
asks the policy for a deterministic action and sets ``alpha = action_to_alpha(action)``;
then it plays the GNE-MPC step with that alpha. Works in ``parallel_env`` loops and in
:func:`gne_racing_env.study.race.run_race` (which calls :meth:`reset` before every race).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gne_racing_env.envs.alpha_select import RACE_STEPS, AlphaObserver, action_to_alpha

from .gne_mpc import GNEMPCAgent


def load_policy(model_path: str | Path):
    """A saved SB3 PPO model (``.zip``) on the CPU; ``ValueError`` if the file is missing."""
    from stable_baselines3 import PPO

    path = Path(model_path)
    if not path.is_file():
        raise ValueError(f"no trained alpha policy at {path}")
    return PPO.load(path, device="cpu")


def training_summary(model_path: str | Path) -> dict:
    """What ``train/train_alpha.py`` wrote beside the policy (``<model>.json``: its ``k``,
    ``race_steps``, PPO settings, ...), or ``{}`` when there is none."""
    path = Path(model_path).with_suffix(".json")
    return json.loads(path.read_text()) if path.is_file() else {}


def policy_k(model_path: str | Path | None) -> int:
    """Race steps per decision the policy was trained with (its :func:`training_summary`), else 1."""
    return 1 if model_path is None else int(training_summary(model_path).get("k", 1))


class MetaAlphaAgent(GNEMPCAgent):
    """GNE-MPC agent whose alpha comes from a trained policy every ``k`` steps.

    Args:
        model_path: the policy ``.zip`` (or pass an already loaded ``model``).
        agent_id: own car (the ego the policy was trained as, ``car_0``); opponent: the other car.
        track: a :class:`Track` or a built-in name.
        k: steps between alpha decisions (the env's ``k``); default: the ``k`` the policy was
            trained with (:func:`policy_k`).
        steps: the race length in steps (the observation's time left is ``1 - t / steps``).
        model: a loaded SB3 model to use instead of ``model_path`` (agents can share one).
        **kwargs: passed to :class:`GNEMPCAgent` (``vehicle_params``, ``game``, ...).

    ``alphas`` lists the alpha used at every step of the current race.
    """

    def __init__(self, model_path: str | Path | None = None, agent_id: str = "car_0", track="L", k: int | None = None,
                 steps: int = RACE_STEPS, opponent: str = "car_1", model=None, **kwargs):
        if "alpha" in kwargs:
            raise ValueError("MetaAlphaAgent takes its alpha from the policy; do not pass alpha")
        if k is None:
            k = policy_k(model_path)
        for name, value in (("k", k), ("steps", steps)):
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if model is None:
            if model_path is None:
                raise ValueError("give model_path or model")
            model = load_policy(model_path)
        super().__init__(agent_id, track=track, alpha=1.0, **kwargs)
        self.model, self.k, self.steps = model, int(k), int(steps)
        self.observer = AlphaObserver(self.game.track, self.game.dt, ego=agent_id, opponent=opponent)
        self.alphas: list[float] = []
        self._t = 0

    def reset(self) -> None:
        """A new race: alpha back to 1, the observation history and step counter cleared."""
        super().reset()
        self.alpha, self._t, self.alphas = 1.0, 0, []
        self.observer.reset(None)

    def act(self, states) -> np.ndarray:
        """Update the observation, re-pick alpha if a decision is due, play the GNE-MPC step."""
        if self._t == 0:
            self.observer.reset(states)
        else:
            self.observer.update(states)
        if self._t % self.k == 0:
            obs = self.observer.observation(self.alpha, max(0.0, 1.0 - self._t / self.steps))
            action, _ = self.model.predict(obs, deterministic=True)
            self.alpha = action_to_alpha(action)
        self._t += 1
        self.alphas.append(self.alpha)
        return super().act(states)
