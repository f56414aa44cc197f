"""Simulation: the PettingZoo racing ParallelEnv and its rendering (no solver runs here)."""
from .racing_env import RacingEnv, env, parallel_env
from .rendering import Renderer, save_episode

__all__ = ["RacingEnv", "env", "parallel_env", "Renderer", "save_episode"]
