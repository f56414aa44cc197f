"""The RL meta-policy agent: a GNE-MPC agent whose ``alpha`` a trained policy picks online.

The policy is a stable-baselines3 model trained on the ``AlphaSelect-v0`` or ``AlphaSelect-v1``
task (:mod:`gne_racing_env.study.alpha_select`, ``train/train_alpha.py``). Every ``k`` steps the
agent builds the task's observation from the states it sees with :class:`AlphaObserver`
(the task env builds its observer with the same :func:`make_observer`, so the policy sees the
same thing in both), asks the policy for a deterministic action and sets
``alpha = action_to_alpha(action)``; then it plays the GNE-MPC step with that alpha. Which
observation a policy needs (:data:`OBS_DIMS`: ``v0``, the cars' states; ``v1``, also the
:class:`~agents.alpha_estimator.AlphaEstimator`'s reading of the opponent) follows from its
observation size (:func:`observation_version`). Works in ``parallel_env`` loops and in
:func:`gne_racing_env.study.race.run_race` (which calls :meth:`reset` before every race).
The default policy (:data:`DEFAULT_MODEL`, a ``v0`` policy) ships with the package.

**Action**: one float in ``[-1, 1]``, mapped log-uniformly to ``alpha`` in
``[ALPHA_MIN, ALPHA_MAX] = [0.02, 50]`` (:func:`action_to_alpha`; ``0`` is ``alpha = 1``).
Non-finite actions raise ``ValueError``; finite ones outside ``[-1, 1]`` are clipped.

**Observation**: float32, :data:`OBS_DIMS` entries (16 for ``v0``, 20 for ``v1``); the layout,
units and scaling are documented in :mod:`gne_racing_env.study.alpha_select`.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from gne_racing_env.checks import positive_int
from gne_racing_env.racing.game import RacingGame
from gne_racing_env.racing.track import Track
from gne_racing_env.racing.vehicle import DT

from .alpha_estimator import AlphaEstimator
from .base import EGO, OPPONENT, closed_loop_config
from .gne_mpc import GNEMPCAgent

ALPHA_MIN, ALPHA_MAX = 0.02, 50.0
#: Length of the ``v0`` observation (the cars' states only).
OBS_DIM = 16
#: Observation lengths by version: ``v1`` adds the estimator's four entries to ``v0``'s.
OBS_DIMS = {"v0": OBS_DIM, "v1": OBS_DIM + 4}
#: ``log alpha`` over this is the action scale of :func:`alpha_to_action`: ``[-1, 1]`` over
#: ``[ALPHA_MIN, ALPHA_MAX]`` (the range is symmetric about 1 in log space).
LOG_ALPHA_SCALE = math.log(ALPHA_MAX / ALPHA_MIN) / 2
#: Default race length in steps of 0.1 s (6 s).
RACE_STEPS = 60
LOOKAHEAD = (0.5, 1.0, 2.0)
EMA_WEIGHT = 0.5
#: The shipped policy: package data beside this module (``gne-race evaluate --model`` overrides it).
DEFAULT_MODEL = Path(__file__).resolve().parent / "models" / "alpha_ppo.zip"


def action_to_alpha(action) -> float:
    """``alpha = ALPHA_MIN (ALPHA_MAX / ALPHA_MIN)^((u + 1) / 2)`` for ``u`` clipped to ``[-1, 1]``.

    Accepts a number or a length-1 array; raises ``ValueError`` if it is not one finite number.
    """
    u = np.asarray(action, dtype=float).reshape(-1)
    if u.shape != (1,) or not np.isfinite(u[0]):
        raise ValueError(f"the action must be one finite number in [-1, 1], got {action!r}")
    u = min(max(float(u[0]), -1.0), 1.0)
    return ALPHA_MIN * (ALPHA_MAX / ALPHA_MIN) ** ((u + 1.0) / 2.0)


def alpha_to_action(alpha: float) -> float:
    """Inverse of :func:`action_to_alpha` (``alpha`` clipped to ``[ALPHA_MIN, ALPHA_MAX]``)."""
    alpha = float(alpha)
    if not np.isfinite(alpha) or alpha <= 0:
        raise ValueError(f"alpha must be finite and > 0, got {alpha}")
    alpha = min(max(alpha, ALPHA_MIN), ALPHA_MAX)
    return 2.0 * math.log(alpha / ALPHA_MIN) / math.log(ALPHA_MAX / ALPHA_MIN) - 1.0


class AlphaObserver:
    """Builds the alpha policy's observation (:mod:`gne_racing_env.study.alpha_select`) from a
    stream of states.

    Call :meth:`reset` with the start states, :meth:`update` with the states after every race
    step (``dt`` s apart), :meth:`observation` whenever a decision is due. The env and
    :class:`agents.MetaAlphaAgent` both build it with :func:`make_observer`, so the policy sees
    the same thing in both. With an ``estimator`` (an :class:`AlphaEstimator` of ``opponent``,
    the ``v1`` observation) the observer feeds it the same states and appends its reading.
    """

    def __init__(self, track: Track, dt: float = DT, ego: str = EGO, opponent: str = OPPONENT,
                 estimator: AlphaEstimator | None = None):
        self.track, self.dt, self.ego, self.opponent = track, float(dt), ego, opponent
        self.estimator = estimator
        self.version = "v0" if estimator is None else "v1"
        self.reset(None)

    @property
    def dim(self) -> int:
        """Length of the observation (:data:`OBS_DIMS` of :attr:`version`)."""
        return OBS_DIMS[self.version]

    def reset(self, states) -> None:
        """Start a race from ``states`` (``{car: 6-state}``; ``None`` only clears)."""
        self._previous = None if states is None else self._pair(states)
        self._behaviour = np.zeros(4)  # acc, yield, acc_ema, yield_ema
        if self.estimator is not None:
            self.estimator.reset()
            if states is not None:
                self.estimator.update(states)

    def _pair(self, states) -> tuple[np.ndarray, np.ndarray]:
        try:
            ego = np.asarray(states[self.ego], dtype=float).reshape(-1)
            opp = np.asarray(states[self.opponent], dtype=float).reshape(-1)
        except KeyError as exc:
            raise KeyError(f"states must contain {self.ego!r} and {self.opponent!r}, got {sorted(states)}") from exc
        if ego.shape != (6,) or opp.shape != (6,) or not (np.isfinite(ego).all() and np.isfinite(opp).all()):
            raise ValueError("states must be finite 6-states [v, e_psi, s, e_y, X, Y]")
        return ego, opp

    def update(self, states, reference=None) -> None:
        """Take the states one race step after the previous ones; updates the opponent's behaviour.
        ``reference``: the ego's solve from the previous states, for the estimator
        (:meth:`AlphaEstimator.update`; saves its solves)."""
        ego, opp = self._pair(states)
        if self._previous is None:
            raise ValueError("AlphaObserver.update before reset")
        _, opp_before = self._previous
        acc = (opp[0] - opp_before[0]) / self.dt
        away = 1.0 if opp[3] >= ego[3] else -1.0
        lateral = away * (opp[3] - opp_before[3]) / self.dt
        b = self._behaviour
        self._behaviour = np.array([acc, lateral, EMA_WEIGHT * acc + (1 - EMA_WEIGHT) * b[2],
                                    EMA_WEIGHT * lateral + (1 - EMA_WEIGHT) * b[3]])
        self._previous = (ego, opp)
        if self.estimator is not None:
            self.estimator.update(states, reference=reference)

    def observation(self, alpha: float, time_left: float) -> np.ndarray:
        """The observation for the latest states, the ego's current ``alpha`` and ``time_left`` in [0, 1]."""
        if self._previous is None:
            raise ValueError("AlphaObserver.observation before reset")
        ego, opp = self._previous
        H = self.track.half_width
        kappa = [self.track.kappa_theta_scalar(ego[2] + d)[0] for d in LOOKAHEAD]
        row = [self.track.signed_gap(ego[2], opp[2]), ego[3] / H, opp[3] / H, ego[0], opp[0] - ego[0],
               ego[1], opp[1], *kappa, *self._behaviour, alpha_to_action(alpha), time_left]
        if self.estimator is not None:
            row += self._estimate()
        return np.array(row, dtype=np.float32)

    def _estimate(self) -> list[float]:
        """The ``v1`` entries: log alpha_hat and its 90% interval's log width, both over
        :data:`LOG_ALPHA_SCALE`, ``informative`` (0 or 1) and ``p_other``."""
        est = self.estimator
        low, high = est.interval(0.9)
        return [math.log(est.alpha) / LOG_ALPHA_SCALE, math.log(high / low) / LOG_ALPHA_SCALE,
                float(est.informative), est.p_other]


def make_observer(version: str, game: RacingGame, ego: str = EGO, opponent: str = OPPONENT,
                  time_limit: float | None = None, continuation: bool = False) -> AlphaObserver:
    """The observer of observation ``version`` (a key of :data:`OBS_DIMS`) for ``ego`` on
    ``game``'s track; for ``v1`` with an :class:`AlphaEstimator` of ``opponent`` that shares
    ``game`` (its replicas' per-solve wall limit ``time_limit`` s; ``None``: the estimator's default;
    ``continuation``: the estimator's continuation in alpha, ``v1`` only)."""
    if version not in OBS_DIMS:
        raise ValueError(f"unknown observation version {version!r}; use one of {', '.join(OBS_DIMS)}")
    if continuation and version != "v1":
        raise ValueError(f"continuation is an option of the v1 observation's estimator, not of {version}")
    estimator = None
    if version == "v1":
        limit = {} if time_limit is None else {"time_limit": time_limit}
        estimator = AlphaEstimator(ego, opponent, game=game, continuation=continuation, **limit)
    return AlphaObserver(game.track, game.dt, ego, opponent, estimator)


def observation_version(model) -> str:
    """The observation (``v0`` or ``v1``) a policy was trained on, from its observation size
    (``model.observation_space``, as every SB3 model has); ``ValueError`` for another size."""
    size = int(np.prod(model.observation_space.shape))
    for version, dim in OBS_DIMS.items():
        if size == dim:
            return version
    raise ValueError(f"the policy observes {size} numbers; known observations: {OBS_DIMS}")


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


def trained_with(model_path: str | Path | None, key: str, default):
    """The setting ``key`` the policy was trained with (its :func:`training_summary`), else
    ``default`` (no summary, or one written before the setting existed)."""
    return default if model_path is None else training_summary(model_path).get(key, default)


def policy_k(model_path: str | Path | None) -> int:
    """Race steps per decision the policy was trained with (:func:`trained_with`), else 1."""
    return int(trained_with(model_path, "k", 1))


class MetaAlphaAgent(GNEMPCAgent):
    """GNE-MPC agent whose alpha comes from a trained policy every ``k`` steps.

    Args:
        model_path: the policy ``.zip`` (default the shipped :data:`DEFAULT_MODEL`), or pass
            an already loaded ``model``.
        agent_id: own car (the ego the policy was trained as, ``car_0``); opponent: the other car.
        track: a :class:`Track` or a built-in name.
        k: steps between alpha decisions (the env's ``k``); default: the ``k`` the policy was
            trained with (:func:`policy_k`).
        continuation: a ``v1`` policy's estimator option (``AlphaEstimator(continuation=)``);
            default: the policy's own (:func:`trained_with`), so it observes as in training.
        steps: the race length in steps (the observation's time left is ``1 - t / steps``).
        model: a loaded SB3 model to use instead of ``model_path`` (agents can share one); its
            observation size says which observation it needs (:func:`observation_version`).
        **kwargs: passed to :class:`GNEMPCAgent` (``vehicle_params``, ``game``, ``config``,
            ``time_limit``, ...); a ``v1`` policy's estimator shares the game and the ``time_limit``.
            Without ``game`` or ``config`` the game has the collision rows the policy was trained on.

    ``alphas`` lists the alpha used at every step of the current race; ``observer`` is the
    :class:`AlphaObserver` (``observer.estimator`` the estimator of a ``v1`` policy).
    """

    def __init__(self, model_path: str | Path | None = DEFAULT_MODEL, agent_id: str = EGO, track="L",
                 k: int | None = None, steps: int = RACE_STEPS, opponent: str = OPPONENT, model=None,
                 continuation: bool | None = None, **kwargs):
        if "alpha" in kwargs:
            raise ValueError("MetaAlphaAgent takes its alpha from the policy; do not pass alpha")
        if k is None:
            k = policy_k(model_path)
        k, steps = positive_int("k", k), positive_int("steps", steps)
        if model is None:
            if model_path is None:
                raise ValueError("give model_path or model")
            model = load_policy(model_path)
        if "game" not in kwargs and "config" not in kwargs:
            kwargs["config"] = closed_loop_config(trained_with(model_path, "collision", "exact"))
        super().__init__(agent_id, track=track, alpha=1.0, **kwargs)
        self.model, self.k, self.steps = model, k, steps
        if continuation is None:
            continuation = bool(trained_with(model_path, "continuation", False))
        self.observer = make_observer(observation_version(model), self.game, agent_id, opponent, self.time_limit,
                                      continuation=continuation)
        self.alphas: list[float] = []
        self._t = 0

    def reset(self) -> None:
        """A new race: alpha back to 1, the observation history (and estimator) and step counter cleared."""
        super().reset()
        self.alpha, self._t, self.alphas = 1.0, 0, []
        self.observer.reset(None)

    def act(self, states) -> np.ndarray:
        """Update the observation, re-pick alpha if a decision is due, play the GNE-MPC step."""
        if self._t == 0:
            self.observer.reset(states)
        else:  # with the own plan from the previous states as the estimator's reference, as the env does
            self.observer.update(states, reference=self.last_act_solution)
        if self._t % self.k == 0:
            obs = self.observer.observation(self.alpha, max(0.0, 1.0 - self._t / self.steps))
            action, _ = self.model.predict(obs, deterministic=True)
            self.alpha = action_to_alpha(action)
        self._t += 1
        self.alphas.append(self.alpha)
        return super().act(states)
