"""``RacingEnv``: a PettingZoo ParallelEnv of kinematic-bicycle cars racing on a track.

Agents ``car_0 .. car_{n-1}``. Units are SI throughout (m, s, rad, m/s, m/s^2).

**Actions** ``[a, delta]``: acceleration (m/s^2) in ``[a_min, a_max]`` and steering (rad) in
``[-delta_max, delta_max]`` of the car's :class:`VehicleParams` (default ``[-2.1, 2.1]`` and
``[-0.436, 0.436]``), a float32 Box. Out-of-bound actions are clipped; actions that are not
2 finite numbers raise ``ValueError``, as does a missing action for a live agent or an
unknown agent name. Actions for agents that are already done are ignored.

**Dynamics**: :class:`Vehicle` (RK4, ``substeps`` sub-steps over ``dt``), speed kept in
``[0, v_max]``. A car that is done stops where it is (``v = 0``).

**Observation** of agent ``i`` (float32, unbounded Box, length ``4 + 4 (n-1) + K``)::

    [0] v_i          own speed (m/s)
    [1] e_psi_i      own heading error (rad, wrapped to [-pi, pi))
    [2] e_y_i        own lateral offset (m, left positive)
    [3] s_i          own position along the track (m; in [0, L) on a loop)
    then for each other car j = i+1, i+2, ... (mod n), 4 entries:
        s_j - s_i    (m; on a loop the shortest signed distance, in [-L/2, L/2))
        e_y_j - e_y_i, v_j - v_i, e_psi_j - e_psi_i (wrapped to [-pi, pi))
    then kappa(s_i + d) for d in ``lookahead`` (1/m), default d = 0.5, 1.0, 2.0 m.

**Reward** of agent ``i`` over a step: its progress ``s_i(t+1) - s_i(t)`` (m) minus the
largest progress among the other cars over the same step (a stopped car's progress is 0).
With one car the reward is its progress.

**Terminations**: a car whose box touches another car's box (both are terminated, unless
``bump=True``: then they bounce off, see :func:`contact.bump`, and race on), a car off the
track (its box touches a boundary or its centre lies outside), and on open tracks a car that
reached the end (``s >= length``, ``info["finished"]``). Crashed cars stay on the track as
stopped obstacles; finished cars leave it. **Truncation**: all live cars after ``max_steps``.

**Ending together** (``end_together=True``; default ``False``): the episode of every car ends
at the first step at which any car is done. The cars that are done are *terminated* (as
above), the others are *truncated* at that step, and every car's ``info["ended_by"]`` names
the cars whose termination ended it (``()`` on other steps). ``env.agents`` then holds all
cars or none, as SuperSuit's ``pettingzoo_env_to_vec_env_v1`` (the PettingZoo -> SB3 route)
requires; without it a crashed car leaves ``env.agents`` and the others race on.

**Infos** per agent: ``state`` (6-state ``[v, e_psi, s, e_y, X, Y]``, ``s`` unwrapped),
``progress`` (m since reset), ``rank`` (1 = furthest ahead in unwrapped ``s``), ``contact``,
``contact_with`` (agent names), ``off_track``, ``finished``, ``lap`` (whole laps since reset,
0 on open tracks). ``env.states`` gives every car's state (agents solving games need them).

**Reset** ``options`` (other keys are ignored with a ``UserWarning``):
    ``initial_states``: ``{agent: [v, e_psi, s, e_y]`` or a full 6-state``}`` for every car;
        ``X, Y`` of a 6-state must match the Frenet pose within 1 mm.
    ``scenario``: ``"grid"`` (default: deterministic staggered grid), ``"paper_mc"`` (the
        paper's random Monte Carlo start, two cars; the env must be created with the paper's
        top speeds ``v_max=PAPER_MC_V_MAX``, else ``ValueError``), ``"reliability"`` (the solver
        study's random start) or ``"corner"`` (two cars nearly side by side, equal speeds, 1-2 m
        before a turn, lateral offsets random: :func:`~gne_racing_env.racing.scenarios.sample_corner`;
        two cars).
    ``allow_contact``: accept a start with cars in contact (default ``False``: ``ValueError``);
        ``info["contact"]`` reports it and the cars terminate at their first step if they
        still touch. Starts off the track, non-finite or with ``v`` outside ``[0, v_max]``
        always raise ``ValueError``.
"""
from __future__ import annotations

from dataclasses import replace

import warnings

import gymnasium
import numpy as np
from gymnasium.spaces import Box
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from ..checks import positive_int
from ..racing.contact import ContactModel, bump
from ..racing.observation import observe
from ..racing.scenarios import PAPER_MC_V_MAX, SCENARIOS, TWO_CAR_SCENARIOS
from ..racing.track import make_track
from ..racing.vehicle import DT, Vehicle, VehicleParams
from .palette import car_color
from .rendering import Renderer

__all__ = ["RacingEnv", "parallel_env", "env", "observe", "RESET_OPTIONS"]

_XY_TOL = 1e-3  # m, consistency of a given 6-state's X, Y with its Frenet pose
#: The keys ``reset(options=...)`` understands (see the module docstring).
RESET_OPTIONS = ("initial_states", "scenario", "allow_contact")


class RacingEnv(ParallelEnv):
    """Multi-car racing (see the module docstring for spaces, rewards and rules).

    Args:
        track: a built-in track name (``make_track``) or a :class:`Track`.
        n_cars: number of cars (>= 1).
        render_mode: ``None``, ``"rgb_array"`` or ``"human"``.
        dt: step length (s). substeps: RK4 sub-steps per step.
        max_steps: steps before truncation.
        vehicle_params: one :class:`VehicleParams` for every car or a list, one per car.
        v_max: optional top speed(s) (m/s), a number or one per car, replacing the params'.
        lookahead: distances (m) ahead at which the observation gives the curvature.
        bump: resolve car-car contact by a bump instead of terminating the cars.
        end_together: end every car's episode when any car is done (module docstring).
        render_width: frame width (px).
    """

    metadata = {"name": "gne_racing_v0", "render_modes": ["human", "rgb_array"], "render_fps": 10,
                "is_parallelizable": True}

    def __init__(self, track="L", n_cars: int = 2, render_mode: str | None = None, dt: float = DT,
                 substeps: int = 10, max_steps: int = 300, vehicle_params=None, v_max=None,
                 lookahead=(0.5, 1.0, 2.0), bump: bool = False, end_together: bool = False,
                 render_width: int = 800):
        self.track = make_track(track)
        n = self.n_cars = positive_int("n_cars", n_cars)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self.max_steps = positive_int("max_steps", max_steps)
        self.bump = bool(bump)
        self.end_together = bool(end_together)
        self.params = self._resolve_params(vehicle_params, v_max, n)
        self.lookahead = np.asarray(lookahead, dtype=float).reshape(-1)
        if not np.all(np.isfinite(self.lookahead)):
            raise ValueError("lookahead distances must be finite")

        # One simulator per car geometry (l_f, l_r); limits are a per-car input.
        self._groups: list[tuple[Vehicle, np.ndarray]] = []
        by_geometry: dict[tuple, list[int]] = {}
        for i, p in enumerate(self.params):
            by_geometry.setdefault((p.l_f, p.l_r), []).append(i)
        for members in by_geometry.values():
            self._groups.append((Vehicle(self.track, self.params[members[0]], dt, substeps), np.array(members)))
        self.dt = self._groups[0][0].dt
        self.metadata = {**self.metadata, "render_fps": 1.0 / self.dt}  # real time
        self._limits = np.array([[p.a_min, p.a_max, p.delta_max, p.v_max] for p in self.params])
        self._v_max = self._limits[:, 3].copy()
        self._contact = ContactModel(self.track, [(p.length, p.width) for p in self.params])

        self.possible_agents = [f"car_{i}" for i in range(n)]
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._obs_dim = 4 + 4 * (n - 1) + len(self.lookahead)
        self._lookahead_list = self.lookahead.tolist()
        self._observation_spaces = {a: Box(-np.inf, np.inf, (self._obs_dim,), np.float32)
                                    for a in self.possible_agents}
        self._action_spaces = {
            a: Box(np.array([p.a_min, -p.delta_max], np.float32), np.array([p.a_max, p.delta_max], np.float32),
                   dtype=np.float32) for a, p in zip(self.possible_agents, self.params)}
        # Index of car j in agent i's observation: others in the order i+1, i+2, ... (mod n).
        self._others_list = [[(i + k) % n for k in range(1, n)] for i in range(n)]
        self._no_contacts = [()] * n

        self.np_random, _ = seeding.np_random(None)
        self.agents: list[str] = []
        self._x = np.zeros((n, 6))
        self._s0 = np.zeros(n)
        self._live = np.zeros(n, dtype=bool)
        self._finished = np.zeros(n, dtype=bool)
        self._steps = 0
        self._plans: dict[int, np.ndarray] = {}
        self._labels: dict[int, str] = {}
        self._ego: int | None = None
        self._caption: tuple[str, ...] = ()
        self._renderer: Renderer | None = None
        self._render_width = render_width

    # ------------------------------------------------------------------ set-up helpers
    @staticmethod
    def _resolve_params(vehicle_params, v_max, n) -> list[VehicleParams]:
        if vehicle_params is None:
            params = [VehicleParams()] * n
        elif isinstance(vehicle_params, VehicleParams):
            params = [vehicle_params] * n
        else:
            params = list(vehicle_params)
            if len(params) != n or not all(isinstance(p, VehicleParams) for p in params):
                raise ValueError(f"vehicle_params must be a VehicleParams or a list of {n} of them")
        if v_max is not None:
            v = np.broadcast_to(np.asarray(v_max, dtype=float), (n,)) if np.ndim(v_max) == 0 else np.asarray(v_max, float)
            if v.shape != (n,):
                raise ValueError(f"v_max must be a number or {n} numbers, got {v_max!r}")
            params = [replace(p, v_max=float(vi)) for p, vi in zip(params, v)]
        return params

    def observation_space(self, agent):
        """The agent's observation Box (the same object every call)."""
        return self._observation_spaces[agent]

    def action_space(self, agent):
        """The agent's action Box ``[a, delta]`` (the same object every call)."""
        return self._action_spaces[agent]

    # ------------------------------------------------------------------ reset
    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start a race; returns ``(observations, infos)``. See the module docstring for ``options``."""
        if seed is not None:
            self.np_random, _ = seeding.np_random(seed)
        options = options or {}
        if not isinstance(options, dict):
            raise ValueError(f"options must be a dict, got {type(options).__name__}")
        unknown = sorted(map(str, options.keys() - set(RESET_OPTIONS)))
        if unknown:
            warnings.warn(f"reset options {unknown} are not used (known: {', '.join(RESET_OPTIONS)})",
                          UserWarning, stacklevel=2)
        if "initial_states" in options:
            given = options["initial_states"]
            if not isinstance(given, dict):
                raise ValueError("options['initial_states'] must be a dict {agent: state}")
            unknown = set(given) - set(self.possible_agents)
            missing = [a for a in self.possible_agents if a not in given]
            if unknown or missing:
                raise ValueError(f"initial_states must give exactly the agents {self.possible_agents}; "
                                 f"missing {missing}, unknown {sorted(map(str, unknown))}")
            states = {a: self._full_state(a, given[a]) for a in self.possible_agents}
        else:
            name = options.get("scenario", "grid")
            if name not in SCENARIOS:
                raise ValueError(f"unknown scenario {name!r}; available: {', '.join(SCENARIOS)}")
            if name in TWO_CAR_SCENARIOS and self.n_cars != 2:
                raise ValueError(f"scenario {name!r} is defined for 2 cars, the env has {self.n_cars}")
            if name == "paper_mc" and tuple(self._v_max) != PAPER_MC_V_MAX:
                raise ValueError(f"scenario 'paper_mc' races at the paper's top speeds {PAPER_MC_V_MAX} m/s, this env's "
                                 f"are {tuple(self._v_max.tolist())}: create it with v_max=PAPER_MC_V_MAX "
                                 "(from gne_racing_env.racing)")
            states = SCENARIOS[name](self.track, self.np_random, self.n_cars)
        x = np.array([states[a] for a in self.possible_agents], dtype=float)
        self._check_start(x, bool(options.get("allow_contact", False)))

        self._x = x
        self._s0 = x[:, 2].copy()
        self._live[:] = True
        self._finished[:] = False
        self._steps = 0
        self._plans = {}
        self._caption = ()
        self.agents = list(self.possible_agents)
        contacts, off_track = self._detect(range(self.n_cars))
        with_whom = self._contact_lists(contacts)
        observations = self._observations()
        infos = {a: self._info(i, with_whom[i], bool(off_track[i])) for i, a in enumerate(self.agents)}
        if self.render_mode == "human":
            self.render()
        return observations, infos

    def _full_state(self, agent, state) -> np.ndarray:
        try:
            x = np.asarray(state, dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"initial state of {agent} is not numeric: {state!r}") from exc
        if x.shape not in ((4,), (6,)):
            raise ValueError(f"initial state of {agent} must be [v, e_psi, s, e_y] or a 6-state, got shape {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"initial state of {agent} must be finite, got {x}")
        X, Y, _ = self.track.frenet_to_global(x[2], x[3])
        if x.shape == (6,):
            gap = float(np.hypot(X - x[4], Y - x[5]))
            if gap > _XY_TOL:
                raise ValueError(f"initial state of {agent}: X, Y are {gap:.4f} m from the Frenet pose (s, e_y)")
            return x
        return np.array([*x, float(X), float(Y)])

    def _check_start(self, x: np.ndarray, allow_contact: bool) -> None:
        """Speeds within limits, every car on the track, no contact unless allowed (puts all cars back in the world)."""
        bad_v = [a for a, v, vm in zip(self.possible_agents, x[:, 0], self._v_max) if not 0.0 <= v <= vm]
        if bad_v:
            raise ValueError(f"initial speed outside [0, v_max] for {bad_v}")
        for i in range(self.n_cars):
            self._contact.set_present(i, True)
        contacts, off_track = self._detect(range(self.n_cars), x)
        if any(off_track):
            raise ValueError(f"cars start off the track: {[a for a, off in zip(self.possible_agents, off_track) if off]}")
        if contacts and not allow_contact:
            pairs = [(self.possible_agents[c.i], self.possible_agents[c.j]) for c in contacts]
            raise ValueError(f"cars start in contact: {pairs}; pass options['allow_contact']=True to allow it")

    # ------------------------------------------------------------------ step
    def step(self, actions: dict):
        """Advance every live car by ``dt``; returns ``(obs, rewards, terminations, truncations, infos)``."""
        if not self.agents:
            raise ValueError("no live agents: call reset() first")
        if not isinstance(actions, dict):
            raise ValueError(f"actions must be a dict {{agent: [a, delta]}}, got {type(actions).__name__}")
        unknown = actions.keys() - self._index.keys()
        if unknown:
            raise ValueError(f"actions for unknown agents {sorted(map(str, unknown))}")
        live = [self._index[a] for a in self.agents]
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"missing actions for live agents {missing}")
        u = np.zeros((self.n_cars, 2))
        try:
            given = np.array([actions[a] for a in self.agents], dtype=float)
            valid = given.shape == (len(live), 2) and bool(np.isfinite(given).all())
        except (TypeError, ValueError):
            valid = False
        if not valid:
            self._raise_bad_action(actions)
        u[live] = given

        s_before = self._x[:, 2].tolist()
        if len(live) == self.n_cars and len(self._groups) == 1:  # the common case: no fancy indexing
            x = self._groups[0][0].step_batch(self._x, u, self._limits)
        else:
            x = self._x.copy()
            for vehicle, members in self._groups:
                rows = members[self._live[members]]
                if len(rows):
                    x[rows] = vehicle.step_batch(x[rows], u[rows], self._limits[rows])
        self._x = x
        self._steps += 1

        contacts, off_track = self._detect(live)
        if self.bump and contacts:
            self._x = bump(self._x, contacts, self.track, self._v_max)
            _, off_track = self._detect(live)
        s_after = self._x[:, 2].tolist()
        rewards = self._rewards([a - b for a, b in zip(s_after, s_before)], live)

        crashed = list(off_track)
        if not self.bump:
            for c in contacts:
                crashed[c.i] = crashed[c.j] = True
        end = np.inf if self.track.closed else self.track.length
        finished = [s >= end for s in s_after]
        done = [c or f for c, f in zip(crashed, finished)]
        truncate = self._steps >= self.max_steps
        with_whom = self._contact_lists(contacts)

        agents = self.agents
        if self.end_together:
            ended_by = tuple(a for a, i in zip(agents, live) if done[i])
            truncate = truncate or bool(ended_by)
        observations = self._observations(live)
        terminations = {a: bool(done[i]) for a, i in zip(agents, live)}
        truncations = {a: truncate and not done[i] for a, i in zip(agents, live)}
        infos = {a: self._info(i, with_whom[i], off_track[i]) for a, i in zip(agents, live)}
        if self.end_together:
            for info in infos.values():
                info["ended_by"] = ended_by
        for i in live:  # cars that are done stop; finished ones leave the track
            if done[i]:
                self._live[i] = False
                self._x[i, 0] = 0.0
                if finished[i]:
                    self._finished[i] = True
                    self._contact.set_present(i, False)
        self.agents = [a for a, i in zip(agents, live) if not (done[i] or truncate)]
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def _raise_bad_action(self, actions):
        for agent in self.agents:
            try:
                a = np.asarray(actions[agent], dtype=float)
            except (TypeError, ValueError):
                a = None
            if a is None or a.shape != (2,) or not np.isfinite(a).all():
                raise ValueError(f"action of {agent} must be 2 finite numbers [a, delta], got {actions[agent]!r}")
        raise ValueError("actions must be 2 finite numbers [a, delta] per live agent")

    # The per-step helpers below work on Python floats: for a handful of cars that is several
    # times faster than numpy's per-call overhead on tiny arrays.
    def _rewards(self, progress: list[float], live) -> dict:
        if self.n_cars == 1:
            return {self.possible_agents[0]: progress[0]}
        return {self.possible_agents[i]: progress[i] - max(progress[j] for j in self._others_list[i]) for i in live}

    # ------------------------------------------------------------------ geometry, observations, infos
    def _psi(self, x: np.ndarray) -> list[float]:
        """Global headings (rad) of the cars of states ``x (n, 6)``."""
        theta_at = self.track.kappa_theta_scalar
        return [theta_at(s)[1] + e_psi for s, e_psi in zip(x[:, 2].tolist(), x[:, 1].tolist())]

    def _detect(self, cars, x=None):
        """Car-car contacts of the given cars and their off-track flags (box on a boundary or centre outside)."""
        x = self._x if x is None else x
        self._contact.set_poses(x[:, 4].tolist(), x[:, 5].tolist(), self._psi(x))
        contacts, touches = self._contact.detect(cars)
        e_y, H = x[:, 3].tolist(), self.track.half_width
        off = [False] * self.n_cars
        for i in cars:
            off[i] = bool(touches[i]) or abs(e_y[i]) >= H
        return contacts, off

    def _contact_lists(self, contacts) -> list[tuple[str, ...]]:
        if not contacts:
            return self._no_contacts
        with_whom: list[list[str]] = [[] for _ in range(self.n_cars)]
        for c in contacts:
            with_whom[c.i].append(self.possible_agents[c.j])
            with_whom[c.j].append(self.possible_agents[c.i])
        return [tuple(sorted(w)) for w in with_whom]

    def _observations(self, live=None) -> dict:
        xs = self._x.tolist()
        return {self.possible_agents[i]: observe(self.track, xs, i, self._others_list[i], self._lookahead_list)
                for i in (range(self.n_cars) if live is None else live)}

    def _info(self, i: int, contact_with: tuple, off_track: bool) -> dict:
        s = self._x[:, 2].tolist()
        progress = s[i] - float(self._s0[i])
        return {
            "state": self._x[i].copy(),
            "progress": progress,
            "rank": 1 + sum(other > s[i] for other in s),
            "contact": bool(contact_with),
            "contact_with": contact_with,
            "off_track": off_track,
            "finished": not self.track.closed and s[i] >= self.track.length,
            "lap": int(progress // self.track.length) if self.track.closed else 0,
        }

    @property
    def states(self) -> dict[str, np.ndarray]:
        """Full states ``[v, e_psi, s, e_y, X, Y]`` of every car (copies), ``s`` unwrapped."""
        return {a: self._x[i].copy() for i, a in enumerate(self.possible_agents)}

    @property
    def steps(self) -> int:
        """Steps taken since the last reset."""
        return self._steps

    # ------------------------------------------------------------------ rendering
    def set_plan(self, agent: str, xy) -> None:
        """Hand the renderer an agent's predicted trajectory ``(N, 2)`` (X, Y in m) for the next frame; ``None`` clears."""
        if agent not in self._index:
            raise KeyError(f"unknown agent {agent!r}; agents are {self.possible_agents}")
        if xy is None:
            self._plans.pop(self._index[agent], None)
            return
        xy = np.asarray(xy, dtype=float)
        if xy.ndim != 2 or xy.shape[1] != 2 or not np.all(np.isfinite(xy)):
            raise ValueError(f"plan must be a finite (N, 2) array of X, Y, got shape {xy.shape}")
        self._plans[self._index[agent]] = xy

    def set_label(self, agent: str, text: str | None, ego: bool | None = None) -> None:
        """Label ``agent``'s car in the frames (kept until changed; ``None`` clears); ``ego=True``
        rings that car in white (one ego: it replaces the previous one), ``False`` unmarks it."""
        if agent not in self._index:
            raise KeyError(f"unknown agent {agent!r}; agents are {self.possible_agents}")
        i = self._index[agent]
        if text is None:
            self._labels.pop(i, None)
        else:
            self._labels[i] = str(text)
        if ego:
            self._ego = i
        elif ego is False and self._ego == i:
            self._ego = None

    def set_caption(self, *lines: str) -> None:
        """Text lines drawn under the race time in the top-left corner (until changed or reset)."""
        self._caption = tuple(str(line) for line in lines)

    def render(self):
        """``rgb_array``: the frame ``(h, w, 3)`` uint8; ``human``: draw it in a window. Plans are
        used once; labels (:meth:`set_label`) and the caption (:meth:`set_caption`, under the
        race time ``t``) stay."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        if self._renderer is None:
            self._renderer = Renderer(self.track, self._render_width)
        psi = self._psi(self._x)
        poses = [(x[4], x[5], p) for x, p in zip(self._x, psi)]
        visible = [i for i in range(self.n_cars) if not self._finished[i]]
        frame = self._renderer.frame([poses[i] for i in visible],
                                     [(self.params[i].length, self.params[i].width) for i in visible],
                                     plans={visible.index(i): xy for i, xy in self._plans.items() if i in visible},
                                     colors=[car_color(i) for i in visible],
                                     labels=[self._labels.get(i) for i in visible],
                                     highlight=[visible.index(i) for i in (self._ego,) if i in visible],
                                     caption=(f"t = {self._steps * self.dt:.1f} s", *self._caption))
        self._plans = {}
        if self.render_mode == "human":
            self._renderer.show(frame)
            return None
        return frame

    def close(self) -> None:
        """Close the render window, if any."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def parallel_env(track="L", n_cars: int = 2, render_mode: str | None = None, **kwargs) -> RacingEnv:
    """The racing ParallelEnv; keyword arguments as for :class:`RacingEnv`."""
    return RacingEnv(track=track, n_cars=n_cars, render_mode=render_mode, **kwargs)


def env(track="L", n_cars: int = 2, render_mode: str | None = None, **kwargs):
    """The racing env as a PettingZoo AEC env (``parallel_to_aec`` of :func:`parallel_env`)."""
    return parallel_to_aec(parallel_env(track, n_cars, render_mode, **kwargs))
