"""Environments: the PettingZoo racing ParallelEnv, its contact model and rendering, and the
Gymnasium alpha-selection env ``AlphaSelect-v0`` (registered by ``import gne_racing_env``)."""
from .racing_env import RacingEnv, env, parallel_env
from .rendering import Renderer, save_episode

__all__ = ["RacingEnv", "env", "parallel_env", "Renderer", "save_episode"]
