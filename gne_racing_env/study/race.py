"""One closed-loop race: agents act on the env's states, the env steps, the outcome is scored.

An *agent* here is any object with ``act(states: dict[agent, 6-state]) -> [a, delta]``; it may
also have ``reset()`` (forget warm starts between races), ``stats`` (with attributes ``solves``,
``failures`` and ``solve_times`` in s, as :class:`agents.base.SolveStats`) and ``last_plan``
(``{car: (N+1, 2) predicted X, Y}``, drawn by the renderer). The GNE-MPC agents and the
baselines in :mod:`agents` all are.

Scoring (car_0 is the *ego*, car_1 the *opponent*, as in the paper's Monte Carlo study):
``gap = s_ego - s_opp`` (m), measured along the track as the shortest signed distance at the
start and then accumulated from both cars' progress, so laps and wrap-around are handled.
The ego **wins** when it ends ahead (``gap > 0``) without having touched the opponent or
left the track; a **crash** is car-car contact, **off-track** is the ego leaving the track.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from agents import EGO, OPPONENT, AdaptiveGNEAgent, BlindMPCAgent, GNEMPCAgent, IBRAgent, MetaAlphaAgent, RLDriverAgent
from agents.base import closed_loop_config
from agents.meta_alpha import DEFAULT_MODEL

from ..checks import positive_int
from ..envs import parallel_env
from ..racing.scenarios import PAPER_MC_V_MAX, sample_corner, sample_paper_mc
from ..racing.track import Track


@dataclass
class RaceResult:
    """The outcome of one race, from the ego's (``car_0``) point of view. Distances in m."""

    win: bool
    crash: bool
    offtrack: bool
    opponent_offtrack: bool
    initial_gap: float
    final_gap: float
    steps: int
    solves: dict[str, int]
    failures: dict[str, int]
    solve_times: dict[str, list[float]] = field(repr=False)
    frames: list[np.ndarray] = field(default_factory=list, repr=False)

    def summary(self) -> dict:
        """JSON-ready outcome without frames or per-solve timings."""
        return {"win": self.win, "crash": self.crash, "offtrack": self.offtrack,
                "opponent_offtrack": self.opponent_offtrack, "initial_gap": self.initial_gap,
                "final_gap": self.final_gap, "steps": self.steps, "solves": self.solves,
                "failures": self.failures}


def run_race(env, agents: dict, initial_states: dict, steps: int = 20, record: bool = False,
             allow_contact: bool = False) -> RaceResult:
    """Race ``agents`` (one per env agent) for at most ``steps`` steps from ``initial_states``.

    The env is reset with the given states; every step each live agent acts on
    ``env.states``. With ``record=True`` the env must render ``rgb_array``: a frame is taken
    at the start and after every step, with each agent's ``last_plan`` overlaid, each car
    labelled by :func:`describe` (its current alpha), the ego ringed, the gap in the caption
    and the outcome on the last frame.
    """
    if set(agents) != set(env.possible_agents):
        raise ValueError(f"need one agent for each of {env.possible_agents}, got {sorted(agents)}")
    steps = positive_int("steps", steps)
    for agent in agents.values():
        if hasattr(agent, "reset"):
            agent.reset()
    before = {name: _counters(a) for name, a in agents.items()}  # agents may count across races
    _, infos = env.reset(options={"initial_states": initial_states, "allow_contact": allow_contact})
    initial_gap = env.track.signed_gap(infos[EGO]["state"][2], infos[OPPONENT]["state"][2])
    crash, offtrack, opp_offtrack = bool(infos[EGO]["contact"]), False, False
    last = infos
    taken = 0

    def frame(*outcome):
        for name, agent in agents.items():
            env.set_label(name, describe(name, agent), ego=name == EGO)
        gap = initial_gap + float(last[EGO]["progress"] - last[OPPONENT]["progress"])
        env.set_caption(f"gap s_ego - s_opp = {gap:+.2f} m", *outcome)
        return env.render()

    frames = [frame()] if record else []
    while env.agents and taken < steps:
        states = env.states
        actions = {}
        for name in env.agents:
            actions[name] = agents[name].act(states)
            plan = getattr(agents[name], "last_plan", None) if record else None
            if plan is not None and name in plan:
                env.set_plan(name, plan[name])
        _, _, _, _, infos = env.step(actions)
        taken += 1
        last = {**last, **infos}
        crash |= bool(last[EGO]["contact"])
        offtrack |= bool(last[EGO]["off_track"])
        opp_offtrack |= bool(last[OPPONENT]["off_track"])
        if record:
            frames.append(frame())
    final_gap = initial_gap + float(last[EGO]["progress"] - last[OPPONENT]["progress"])
    win = bool(final_gap > 0 and not crash and not offtrack)
    if record:  # the last frame again (with the plans it showed), and the outcome
        for name, agent in agents.items():
            plan = getattr(agent, "last_plan", None)
            if plan and name in plan and (taken == 0 or name in actions):
                env.set_plan(name, plan[name])
        frames[-1] = frame(outcome_text(win, crash, offtrack, opp_offtrack))
    after = {name: _counters(a) for name, a in agents.items()}
    return RaceResult(
        win=win, crash=crash, offtrack=offtrack,
        opponent_offtrack=opp_offtrack, initial_gap=initial_gap, final_gap=final_gap, steps=taken,
        solves={n: after[n][0] - before[n][0] for n in agents},
        failures={n: after[n][1] - before[n][1] for n in agents},
        solve_times={n: after[n][2][len(before[n][2]):] for n in agents},
        frames=frames)


def outcome_text(win: bool, crash: bool, offtrack: bool, opponent_offtrack: bool = False) -> str:
    """The race's outcome in words, from the ego's side (``"ego WINS"``, ``"ego loses (crash)"``, ...)."""
    why = " (crash)" if crash else " (off track)" if offtrack else ""
    if win:
        return "ego WINS" + (" (opponent off track)" if opponent_offtrack else "")
    return "ego loses" + why


#: What each agent class is called in race labels.
AGENT_NAMES = {"GNEMPCAgent": "GNE-MPC", "NormalizedAgent": "GNE-MPC", "MetaAlphaAgent": "meta-policy GNE-MPC",
               "BlindMPCAgent": "blind MPC", "IBRAgent": "IBR", "RLDriverAgent": "RL driver"}


def describe(name: str, agent) -> str:
    """A car's label: ``"car_0 EGO: GNE-MPC, alpha 0.05"`` -- its name, ``EGO`` for ``car_0``, the
    agent's type and, for agents with an ``alpha``, the one it plays now (a policy's or a
    switching opponent's current alpha; ``–`` before a policy's first pick). Wrappers that drive through ``.agent`` (the study's
    opponent) are described by the agent driving."""
    inner = getattr(agent, "agent", None)
    agent = inner if inner is not None else agent
    kind = AGENT_NAMES.get(type(agent).__name__, type(agent).__name__)
    alpha = getattr(agent, "alpha", None)
    who = f"{name} EGO" if name == EGO else name
    if alpha is None:
        return f"{who}: {kind}"
    if getattr(agent, "alphas", None) == []:  # a policy that has not picked yet (before its first step)
        return f"{who}: {kind}, alpha –"
    return f"{who}: {kind}, alpha {alpha:.3g}"


def _counters(agent) -> tuple[int, int, list[float]]:
    """``(solves, failures, solve_times)`` of an agent's ``stats`` so far (zeros if it has none)."""
    stats = getattr(agent, "stats", None)
    return (int(getattr(stats, "solves", 0)), int(getattr(stats, "failures", 0)),
            list(getattr(stats, "solve_times", [])))


AGENT_KINDS = ("gne", "blind", "ibr", "meta", "rl", "adaptive")


def make_agent(kind: str, agent_id: str, track: Track, alpha: float, vehicle_params, steps: int = 20,
               best_response=None, collision: str = "exact", model=DEFAULT_MODEL):
    """An agent by kind: ``gne`` (GNE-MPC with ``alpha``), ``blind`` (opponent-blind MPC),
    ``ibr`` (iterated best response), ``meta`` (GNE-MPC whose alpha comes from the policy
    ``model``, default the shipped :data:`agents.meta_alpha.DEFAULT_MODEL`; ``steps`` is the race
    length it is told; it plans on the collision rows it was trained with),
    ``rl`` (the shipped learned driver, :data:`agents.rl_driver.DEFAULT_DRIVER`) or ``adaptive``
    (:class:`agents.AdaptiveGNEAgent`: its alpha answers its estimate of the other car's, by its
    default rule or by ``best_response``, ``(opponent alpha, own alpha)`` pairs). The baselines,
    ``meta``, ``rl`` and ``adaptive`` ignore ``alpha``. ``collision``: the collision rows of the
    ``gne`` and ``adaptive`` agents' game (:class:`~gne_racing_env.racing.game.GameConfig`)."""
    config = closed_loop_config(collision)
    if kind == "meta":
        other = OPPONENT if agent_id == EGO else EGO
        return MetaAlphaAgent(model, agent_id=agent_id, track=track, steps=steps, opponent=other,
                              vehicle_params=vehicle_params)

    if kind == "rl":
        return RLDriverAgent(agent_id=agent_id, track=track, vehicle_params=vehicle_params)
    if kind == "adaptive":
        return AdaptiveGNEAgent(agent_id, OPPONENT if agent_id == EGO else EGO, track=track,
                                vehicle_params=vehicle_params, best_response=best_response, config=config)
    if kind == "gne":
        return GNEMPCAgent(agent_id, track=track, alpha=alpha, vehicle_params=vehicle_params, config=config)
    if kind == "blind":
        return BlindMPCAgent(agent_id, track=track, vehicle_params=vehicle_params)
    if kind == "ibr":
        return IBRAgent(agent_id, track=track, vehicle_params=vehicle_params)
    raise ValueError(f"unknown agent kind {kind!r}; available: {', '.join(AGENT_KINDS)}")


#: The studies' start scenarios: name -> (start sampler ``(track, rng) -> {car: 6-state}``, top
#: speeds (m/s) of ego and opponent; ``None``: the env's equal default). ``paper_mc``: the paper's
#: start, the ego trailing and faster; ``corner``: side by side 1-2 m before a turn, equal speeds.
SCENARIOS = {"paper_mc": (sample_paper_mc, PAPER_MC_V_MAX), "corner": (sample_corner, None)}


def make_race_env(track, v_max=PAPER_MC_V_MAX, render_mode=None, steps: int = 20):
    """The two-car env of the paper's races: ego ``car_0`` and opponent ``car_1`` top speeds ``v_max``."""
    return parallel_env(track=track, n_cars=2, v_max=v_max, render_mode=render_mode, max_steps=steps)
