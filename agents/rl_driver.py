"""The learned driver: a stable-baselines3 policy that steers and accelerates a car directly.

The policy is trained by ``train/train_driver.py`` (PPO self-play, one policy shared by both
cars, through PettingZoo -> SuperSuit -> SB3). It sees the racing env's own observation of
its car (:func:`gne_racing_env.racing.observation.observe`, rebuilt here from the states every
agent is given) and outputs a normalized action ``u`` in ``[-1, 1]^2``, mapped linearly to
the car's bounds by :func:`to_physical`: ``a`` in ``[a_min, a_max]`` (m/s^2) and ``delta``
in ``[-delta_max, delta_max]`` (rad). No game is solved: ``stats`` counts no solves.

Policies are code (``PPO.load`` unpickles them): load only models you trained or trust.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gne_racing_env.racing.observation import observe
from gne_racing_env.racing.track import make_track
from gne_racing_env.racing.vehicle import VehicleParams

from .base import SolveStats

#: The shipped driver: package data beside this module.
DEFAULT_DRIVER = Path(__file__).resolve().parent / "models" / "driver_ppo.zip"


def action_bounds(params: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` of a car's physical input ``[a, delta]`` (m/s^2, rad)."""
    return np.array([params.a_min, -params.delta_max]), np.array([params.a_max, params.delta_max])


def to_physical(u, params: VehicleParams) -> np.ndarray:
    """Normalized action ``u`` in ``[-1, 1]^2`` (clipped) -> ``[a, delta]`` within the car's bounds."""
    low, high = action_bounds(params)
    u = np.clip(np.asarray(u, dtype=float).reshape(2), -1.0, 1.0)
    return low + (u + 1.0) * 0.5 * (high - low)


def driver_summary(model_path: str | Path) -> dict:
    """What ``train/train_driver.py`` wrote beside the model (``<model>.json``), or ``{}``."""
    path = Path(model_path).with_suffix(".json")
    return json.loads(path.read_text()) if path.is_file() else {}


class RLDriverAgent:
    """Drives ``agent_id`` with a trained driver policy (module docstring).

    Args:
        model_path: the policy ``.zip`` (default: the shipped :data:`DEFAULT_DRIVER`), or pass a
            loaded SB3 ``model`` (agents can share one).
        agent_id: own car ``car_i``; n_cars: cars in the race (the observation lists the others
            in the order ``i+1, i+2, ...`` mod ``n_cars``).
        track: a :class:`Track` or a built-in name.
        vehicle_params: own car's :class:`VehicleParams` (its input bounds), or one per car.
        lookahead: the observation's curvature look-ahead (m); default: the training run's.

    Has the agents' interface: ``act(states)``, ``reset()``, ``stats`` and ``last_plan``
    (always ``{}``: the policy predicts no trajectory).
    """

    def __init__(self, model_path: str | Path | None = None, agent_id: str = "car_0", track="L", n_cars: int = 2,
                 vehicle_params=None, lookahead=None, model=None):
        if model is None:
            from stable_baselines3 import PPO

            path = Path(DEFAULT_DRIVER if model_path is None else model_path)
            if not path.is_file():
                raise ValueError(f"no trained driver at {path}")
            model = PPO.load(path, device="cpu")
            summary = driver_summary(path)
        else:
            summary = {}
        self.model, self.agent_id, self.track = model, agent_id, make_track(track)
        self.players = [f"car_{i}" for i in range(int(n_cars))]
        if agent_id not in self.players:
            raise KeyError(f"agent_id {agent_id!r} is not one of {self.players}")
        i = self.players.index(agent_id)
        self._others = [(i + k) % len(self.players) for k in range(1, len(self.players))]
        if isinstance(vehicle_params, (list, tuple)):
            vehicle_params = vehicle_params[i]
        self.params = vehicle_params or VehicleParams()
        self.lookahead = [float(d) for d in (lookahead if lookahead is not None
                                              else summary.get("lookahead", (0.5, 1.0, 2.0)))]
        expected = model.observation_space.shape
        size = 4 + 4 * len(self._others) + len(self.lookahead)
        if expected != (size,):
            raise ValueError(f"the driver observes {expected}, this race gives ({size},): "
                             f"check n_cars={n_cars} and lookahead={self.lookahead}")
        self.stats = SolveStats()
        self.last_plan: dict[str, np.ndarray] = {}

    def reset(self) -> None:
        """A new race (the policy keeps no memory; nothing to forget)."""

    def observation(self, states) -> np.ndarray:
        """The env's observation of own car from the cars' 6-states ``{car: [v, e_psi, s, e_y, X, Y]}``."""
        xs = [np.asarray(states[c], dtype=float).reshape(-1).tolist() for c in self.players]
        return observe(self.track, xs, self.players.index(self.agent_id), self._others, self.lookahead)

    def act(self, states) -> np.ndarray:
        """Own input ``[a, delta]`` (m/s^2, rad): the policy's deterministic action, scaled to the bounds."""
        action, _ = self.model.predict(self.observation(states), deterministic=True)
        self.stats.record("policy")
        return to_physical(action, self.params)
