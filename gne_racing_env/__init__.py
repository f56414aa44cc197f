"""gne-racing: non-normalized Generalized Nash Equilibria and game-theoretic racing.

Layers, each importing only from the ones above it in this list (a test checks it):
    games    -- racing-agnostic GNEP builder, parametric MCP, our own MCP solvers, certificates
    racing   -- tracks, the kinematic bicycle, contact, start samplers, the racing dynamic game
    envs     -- the PettingZoo racing env and its rendering (simulation only)
    agents   -- (top-level package) GNE-MPC and baseline controllers, opponents, the meta-policy agent
    study    -- experiments built from agents: races, Monte Carlo, evaluation, sweeps, the
                AlphaSelect task env, plots
    commands -- the ``gne-race`` subcommands (``cli``)

The racing env is importable from the top level (loaded on first use, so that
``import gne_racing_env.games`` stays light)::

    from gne_racing_env import parallel_env
    env = parallel_env(track="L", n_cars=2, render_mode=None)

Importing the package registers the Gymnasium ids ``AlphaSelect-v0`` and ``AlphaSelect-v1``
(the task env's module, :mod:`gne_racing_env.study.alpha_select`, loads on ``gymnasium.make``).
"""
import gymnasium as _gymnasium

__version__ = "0.1.0"

for _version in ("v0", "v1"):
    if f"AlphaSelect-{_version}" not in _gymnasium.registry:
        _gymnasium.register(id=f"AlphaSelect-{_version}", entry_point="gne_racing_env.study.alpha_select:AlphaSelectEnv",
                            kwargs={"version": _version})
del _version

_LAZY = {"parallel_env": "envs", "env": "envs", "RacingEnv": "envs", "save_episode": "envs",
         "Track": "racing", "make_track": "racing", "TRACK_NAMES": "racing", "Vehicle": "racing",
         "VehicleParams": "racing"}
__all__ = ["__version__", *_LAZY]


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
