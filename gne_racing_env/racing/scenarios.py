"""Start-state samplers for races (``docs/racing.md``): the paper's Monte Carlo start, the solver study, a
corner start (two cars side by side before a turn), a grid.

Every sampler returns ``{agent: state}`` with full states ``[v, e_psi, s, e_y, X, Y]``
(``s`` unwrapped: a car behind the start line of a loop has ``s < 0``), agents named
``car_0``, ``car_1``, ... Random samplers resample until the start is clear: no car-car
contact and every car body inside the track (checked with the env's pymunk contact model).
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from .contact import ContactModel
from .track import Track
from .vehicle import VehicleParams

__all__ = ["PAPER_MC_V_MAX", "EXTRA_V_MAX", "sample_paper_mc", "sample_paper_mc_cars", "open_track_start_range",
           "sample_reliability_start", "sample_corner", "corner_turns", "grid_start", "SCENARIOS",
           "start_is_clear"]

#: Top speeds (m/s) of the paper's Monte Carlo: ``car_0`` the trailing faster ego, ``car_1`` the opponent.
PAPER_MC_V_MAX = (3.0, 2.85)
_MAX_RESAMPLES = 1000
#: Smallest centre distance (m) of a corner start: the closed-loop agents' collision distance
#: (0.45 m, ``agents.base.CLOSED_LOOP_D_SAFE``) plus 1 cm, so that their games are feasible at once.
CORNER_MIN_DISTANCE = 0.46


def _state(track: Track, v: float, s: float, e_y: float, e_psi: float = 0.0) -> np.ndarray:
    X, Y, _ = track.frenet_to_global(s, e_y)
    return np.array([v, e_psi, s, e_y, float(X), float(Y)])


@lru_cache(maxsize=8)
def _contact_model(track: Track, sizes: tuple) -> ContactModel:
    return ContactModel(track, sizes)


def _rows(states, params) -> tuple[np.ndarray, list]:
    """The cars' 6-states as rows and one :class:`VehicleParams` per car (arguments as :func:`start_is_clear`)."""
    rows = np.array(list(states.values()) if isinstance(states, dict) else states, dtype=float)
    return rows, params if isinstance(params, (list, tuple)) else [params] * len(rows)


def _detect(track: Track, states, params):
    """``(6-state rows, car-car contacts, boundary touches)`` of the car bodies (pymunk boxes)."""
    rows, per_car = _rows(states, params)
    model = _contact_model(track, tuple((p.length, p.width) for p in per_car))
    psi = track.heading(rows[:, 2]) + rows[:, 1]
    model.set_poses(rows[:, 4], rows[:, 5], psi)
    contacts, touches = model.detect(range(len(rows)))
    return rows, contacts, touches


def cars_in_contact(track: Track, states, params=VehicleParams()) -> bool:
    """True when two car bodies (oriented ``length x width`` boxes) touch; arguments as
    :func:`start_is_clear`. Cars whose centres are farther apart than their half-diagonals
    together cannot touch (the boxes' circumscribed circles): checked first, without pymunk."""
    rows, per_car = _rows(states, params)
    i, j, reach = _pair_reach(tuple((p.length, p.width) for p in per_car))
    if np.all(np.hypot(*(rows[i, 4:6] - rows[j, 4:6]).T) > reach):
        return False
    return bool(_detect(track, rows, per_car)[1])


@lru_cache(maxsize=8)
def _pair_reach(sizes: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every pair ``(i, j)`` of cars with these ``(length, width)`` s and the sum of their half-diagonals."""
    half_diagonal = np.array([0.5 * np.hypot(length, width) for length, width in sizes])
    i, j = np.triu_indices(len(sizes), 1)
    return i, j, half_diagonal[i] + half_diagonal[j]


def start_is_clear(track: Track, states, params=VehicleParams()) -> bool:
    """True when no two cars touch and every car body is inside the track.

    ``states``: ``{agent: 6-state}`` or a sequence of 6-states; ``params``: one
    :class:`VehicleParams` for all cars or one per car (their body sizes are used).
    """
    rows, contacts, touches = _detect(track, states, params)
    return not contacts and not touches.any() and bool(np.all(np.abs(rows[:, 3]) < track.half_width))


def _sample_until_clear(track, draw):
    for _ in range(_MAX_RESAMPLES):
        states = draw()
        if states is not None and start_is_clear(track, states):
            return states
    raise ValueError(f"no clear start found in {_MAX_RESAMPLES} draws on track {track.name!r}")


def sample_paper_mc(track: Track, rng: np.random.Generator, opponent_s: tuple[float, float] | None = None
                    ) -> dict[str, np.ndarray]:
    """The paper's randomized Monte Carlo start (the table in ``docs/racing.md``), ``H`` the half width.

    Opponent ``car_1``: ``s ~ U[0, L]`` (or ``U[opponent_s]``, m), ``v ~ U[1, 2]`` m/s. Ego ``car_0``: ``s`` behind by
    ``U[1.5, 1.75]`` m, ``v`` faster by ``U[0.25, 0.75]`` m/s, ``e_y ~ U[-H/3, H/3]``; the
    opponent's ``e_y`` is the ego's plus ``U[-H/8, H/8]``. Both start aligned (``e_psi = 0``).
    Use with top speeds :data:`PAPER_MC_V_MAX`.
    """
    H = track.half_width

    low, high = (0.0, track.length) if opponent_s is None else map(float, opponent_s)

    def draw():
        s_opp = rng.uniform(low, high)
        v_opp = rng.uniform(1.0, 2.0)
        e_y_ego = rng.uniform(-H / 3, H / 3)
        ego = _state(track, v_opp + rng.uniform(0.25, 0.75), s_opp + rng.uniform(-1.75, -1.5), e_y_ego)
        opp = _state(track, v_opp, s_opp, e_y_ego + rng.uniform(-H / 8, H / 8))
        return {"car_0": ego, "car_1": opp}

    return _sample_until_clear(track, draw)


def open_track_start_range(track: Track, behind: float = 1.75) -> tuple[float, float] | None:
    """Where a paper start's opponent goes on an open track so that the race runs through its
    first turn: ``s`` from ``behind`` (the ego starts on the track) to the turn's entry (or
    to half the track if it has none); ``None`` on a loop (anywhere)."""
    if track.closed:
        return None
    s = track.sample_s(0.01)
    curved = np.abs([track.kappa_theta_scalar(x)[0] for x in s]) > 1e-9
    entry = float(s[np.argmax(curved)]) if curved.any() else track.length / 2
    return behind, max(behind, entry)


#: Top speed (m/s) of every car after the first two in :func:`sample_paper_mc_cars`.
EXTRA_V_MAX = 2.85


def sample_paper_mc_cars(track: Track, rng: np.random.Generator, n_cars: int) -> dict[str, np.ndarray]:
    """:func:`sample_paper_mc` for ``car_0, car_1``, extended to ``n_cars`` by cars behind.

    Car ``i >= 2`` starts ``U[0.5, 0.8]`` m behind car ``i-1`` at ``v ~ U[1, 2]`` m/s, aligned,
    ``e_y = +-H/3`` (alternating, ``+`` for even ``i``) plus ``U[-H/8, H/8]``; resampled
    (all cars) while any bodies touch. Top speeds: :data:`PAPER_MC_V_MAX`, then
    :data:`EXTRA_V_MAX` for each further car. For ``n_cars = 2`` the draws are
    :func:`sample_paper_mc`'s.
    """
    if n_cars == 2:
        return sample_paper_mc(track, rng)
    H = track.half_width

    def draw():
        states = dict(sample_paper_mc(track, rng))
        for i in range(2, n_cars):
            prev = states[f"car_{i - 1}"]
            side = H / 3 if i % 2 == 0 else -H / 3
            states[f"car_{i}"] = _state(track, rng.uniform(1.0, 2.0), prev[2] - rng.uniform(0.5, 0.8),
                                        side + rng.uniform(-H / 8, H / 8))
        return states

    return _sample_until_clear(track, draw)


def sample_reliability_start(track: Track, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """A random two-car start of the DG-SQP-style solver reliability study (``docs/racing.md``).

    ``car_0``: ``s ~ U[0, L]``, ``e_y ~ U[-(H-0.1), H-0.1]``, ``v ~ U[1.5, 2.5]`` m/s;
    ``car_1``: ``s`` within ``U[-0.55, 0.55]`` m of car_0, its own ``e_y`` from the same
    range, ``v`` = car_0's times ``U[0.75, 1.25]``; resampled while the cars touch.
    """
    H = track.half_width

    def draw():
        s0, v0 = rng.uniform(0.0, track.length), rng.uniform(1.5, 2.5)
        car_0 = _state(track, v0, s0, rng.uniform(-(H - 0.1), H - 0.1))
        car_1 = _state(track, v0 * rng.uniform(0.75, 1.25), s0 + rng.uniform(-0.55, 0.55),
                       rng.uniform(-(H - 0.1), H - 0.1))
        return {"car_0": car_0, "car_1": car_1}

    return _sample_until_clear(track, draw)


def corner_turns(track: Track, approach: float = 2.2) -> list[float]:
    """Arc lengths (m) where a turn begins after at least ``approach`` m of straight.

    A turn is a curved segment whose predecessor is a straight; the straight run before it
    (contiguous straight segments, across the start line on a loop) must be ``approach``
    long, so that a corner start (:func:`sample_corner`) lies on the straight. The L track
    has two: its first left turn (2.251 m, 3.16 m of straight before it) and its last
    (14.638 m, 2.25 m of straight); ``curve`` one (3 m); ``straight`` none.
    """
    turns, k = [], len(track.segments)
    for i in range(k):
        if track.segments[i, 1] == 0 or (i == 0 and not track.closed):
            continue
        run, j = 0.0, i - 1
        while (j >= 0 or track.closed) and track.segments[j % k, 1] == 0 and run < approach:
            run += track.segments[j % k, 0]
            j -= 1
        if run >= approach:
            turns.append(float(track.s_start[i]))
    return turns


def sample_corner(track: Track, rng: np.random.Generator,
                  min_distance: float = CORNER_MIN_DISTANCE) -> dict[str, np.ndarray]:
    """Two cars nearly side by side, at equal speeds, 1-2 m before a turn (the contested corner).

    A turn of :func:`corner_turns` is drawn uniformly; the pair's mean ``s`` is
    ``U[1, 2]`` m before it, ``car_0``'s ``s`` ahead of ``car_1``'s by ``U[-l/2, l/2]`` (``l``
    the car length, 0.37 m: within half a car length), both speeds ``v ~ U[1.5, 2]`` m/s,
    ``e_psi = 0``; one car (a fair coin) on the left, the other on the right, each
    ``|e_y| ~ U[0.15, 0.40]`` m. Resampled until the centres are ``min_distance`` apart and
    the start is clear. Use with equal top speeds (the env's default). ``ValueError`` on a
    track without such a turn (``straight``).
    """
    turns = corner_turns(track)
    if not turns:
        raise ValueError(f"track {track.name!r} has no turn after a 2.2 m straight for the corner scenario")
    half_length = VehicleParams().length / 2

    def draw():
        turn = turns[int(rng.integers(len(turns)))]
        mid, offset, v = turn - rng.uniform(1.0, 2.0), rng.uniform(-half_length, half_length), rng.uniform(1.5, 2.0)
        side = 1.0 if rng.uniform() < 0.5 else -1.0
        car_0 = _state(track, v, mid + offset / 2, side * rng.uniform(0.15, 0.40))
        car_1 = _state(track, v, mid - offset / 2, -side * rng.uniform(0.15, 0.40))
        if np.hypot(*(car_0[4:6] - car_1[4:6])) < min_distance:
            return None
        return {"car_0": car_0, "car_1": car_1}

    return _sample_until_clear(track, draw)


def grid_start(track: Track, n_cars: int, spacing: float = 0.6, v: float = 1.0) -> dict[str, np.ndarray]:
    """A deterministic staggered grid: ``car_0`` in front at ``s = 0.5 + (n-1) spacing`` m,
    each next car ``spacing`` m behind, alternating ``e_y = +H/3`` and ``-H/3``, speed ``v``."""
    H = track.half_width
    front = 0.5 + (n_cars - 1) * spacing
    return {f"car_{i}": _state(track, v, front - i * spacing, H / 3 if i % 2 == 0 else -H / 3)
            for i in range(n_cars)}


#: Named scenarios for ``env.reset(options={"scenario": name})``: ``(track, rng, n_cars) -> states``.
SCENARIOS = {
    "grid": lambda track, rng, n_cars: grid_start(track, n_cars),
    "paper_mc": lambda track, rng, n_cars: sample_paper_mc(track, rng),
    "reliability": lambda track, rng, n_cars: sample_reliability_start(track, rng),
    "corner": lambda track, rng, n_cars: sample_corner(track, rng),
}
#: Scenarios defined for two cars only.
TWO_CAR_SCENARIOS = ("paper_mc", "reliability", "corner")
