"""Environments: the PettingZoo racing ParallelEnv, its contact model and rendering."""
from .racing_env import RacingEnv, env, parallel_env
from .rendering import Renderer, save_episode

__all__ = ["RacingEnv", "env", "parallel_env", "Renderer", "save_episode"]
