"""The paper's qualitative racing examples: the game's solutions over a grid of ``alpha``.

From the paper's kind of start (``car_0`` ahead but slower, ``car_1`` behind and faster) the
two-car game is solved for every ``alpha`` of a log-spaced grid, in increasing order, each
solve warm-started (primal and dual) from the previous converged one: continuation along
one branch of equilibria, so a jump between solution types shows up where a branch ends.
Where the branch ends the next point is solved from a cold start; a point that no start
solves is retried by continuation backwards from its right neighbour.
The swept ``alpha`` is :data:`SWEPT_CAR`'s (``car_1``'s), in the project's one convention:
its own factor over the other car's (``A_car_0 = I``, ``A_car_1 = alpha I``, the paper's
racing ``alpha``); small ``alpha`` makes ``car_1`` aggressive, large ``alpha`` makes ``car_0``
aggressive (``car_0``'s own alpha is ``1 / alpha``).
Every solution is certified by best responses (:meth:`RacingGame.verify`).

Figures (:func:`plot_sweep`): trajectories on the track per ``alpha`` (the normalized
``alpha = 1`` in black), speed and steering profiles, both costs against ``alpha``.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..games import jumps
from ..racing.game import RacingGame, RacingSolution
from ..racing.track import Track, make_track
from .plots import plot_sweep

#: The car whose alpha the sweep varies (the other car keeps factor 1).
SWEPT_CAR = "car_1"

#: The paper's kind of start per built-in track: ``(v, s, e_y)`` of ``car_0`` (ahead, slower), ``car_1``.
#: On ``curve`` the cars reach the left turn (``s = 3 m``) together in the same lane, so
#: either can take the inside.
PAPER_STARTS = {
    "straight": ((1.0, 1.0, 0.15), (2.0, 0.3, -0.10)),
    "curve": ((1.0, 2.0, 0.15), (2.0, 1.3, 0.15)),
}
#: A jump: some primal variable of the solution (m, rad, m/s) moves by more than this between grid neighbours.
JUMP_THRESHOLD = 0.2


def frenet_state(track: Track, v: float, s: float, e_y: float, e_psi: float = 0.0) -> np.ndarray:
    """The 6-state ``[v, e_psi, s, e_y, X, Y]`` of a car at Frenet ``(s, e_y)`` with heading error ``e_psi``."""
    X, Y, _ = track.frenet_to_global(s, e_y, e_psi)
    return np.array([v, e_psi, s, e_y, float(X), float(Y)])


def paper_start(track: Track) -> dict[str, np.ndarray]:
    """The start of :data:`PAPER_STARTS` for a built-in track (``KeyError`` for others)."""
    if track.name not in PAPER_STARTS:
        raise KeyError(f"no paper start for track {track.name!r}; available: {sorted(PAPER_STARTS)}")
    return {f"car_{i}": frenet_state(track, *cfg) for i, cfg in enumerate(PAPER_STARTS[track.name])}


@dataclass(frozen=True)
class SweepResult:
    """Solutions over ``alphas`` (increasing) from ``start``; ``certified[k]`` from best responses.

    ``gaps[k][car]`` best-response gaps (cost units); ``jumps``: indices ``k`` where the
    solution jumped from ``k-1`` (see :data:`JUMP_THRESHOLD`); ``normalized``: index of ``alpha = 1``.
    """

    track: Track
    start: dict[str, np.ndarray]
    alphas: np.ndarray
    solutions: list[RacingSolution]
    certified: list[bool]
    gaps: list[dict[str, float]]
    jumps: list[int]
    normalized: int
    dt: float

    def costs(self, car: str) -> np.ndarray:
        """``J_car`` per ``alpha`` (NaN where the solve failed)."""
        return np.array([s.costs[car] if s.converged else np.nan for s in self.solutions])

    def to_json(self) -> dict:
        """Every number of the sweep as plain JSON types."""
        return {
            "track": self.track.name,
            "alpha_of": SWEPT_CAR,
            "alpha_convention": "alpha of car_1: its factor over car_0's (< 1 aggressive, 1 normalized); "
                                "car_0's alpha is 1 / alpha",
            "start": {car: x.tolist() for car, x in self.start.items()},
            "state_names": ["v", "e_psi", "s", "e_y", "X", "Y"],
            "dt": self.dt,
            "alphas": self.alphas.tolist(),
            "normalized_index": self.normalized,
            "jumps": self.jumps,
            "points": [{
                "alpha": float(a), "converged": s.converged, "status": s.status, "residual": s.residual,
                "certified": c, "gaps": g, "costs": s.costs, "solve_time": s.solve_time,
                "states": {car: x.tolist() for car, x in s.states.items()},
                "inputs": {car: u.tolist() for car, u in s.inputs.items()},
            } for a, s, c, g in zip(self.alphas, self.solutions, self.certified, self.gaps)],
        }


def alpha_grid(n_alpha: int = 33, alpha_min: float = 1e-2, alpha_max: float = 1e2) -> np.ndarray:
    """``n_alpha`` log-spaced values from ``alpha_min`` to ``alpha_max``, with ``1`` added if missing."""
    if isinstance(n_alpha, bool) or not isinstance(n_alpha, (int, np.integer)) or n_alpha < 2:
        raise ValueError(f"n_alpha must be an integer >= 2, got {n_alpha!r}")
    if not (np.isfinite(alpha_min) and np.isfinite(alpha_max) and 0 < alpha_min < 1 < alpha_max):
        raise ValueError(f"need 0 < alpha_min < 1 < alpha_max, got {alpha_min}, {alpha_max}")
    grid = np.logspace(np.log10(alpha_min), np.log10(alpha_max), n_alpha)
    return np.unique(np.append(grid, 1.0)) if not np.any(np.isclose(grid, 1.0)) else grid


def alpha_sweep(track: Track | str, alphas: np.ndarray | None = None, start: dict | None = None,
                game: RacingGame | None = None, progress: bool = False) -> SweepResult:
    """Solve the two-car game over ``alphas`` by continuation and certify every solution.

    ``track``: a :class:`Track` or built-in name; ``alphas``: increasing positive values
    (default :func:`alpha_grid`, which contains 1); ``start``: the cars' 6-states (default
    :func:`paper_start`); ``game``: a built two-car :class:`RacingGame` on ``track`` to reuse;
    ``progress``: show a tqdm bar.
    """
    track = make_track(track)
    alphas = alpha_grid() if alphas is None else np.asarray(alphas, dtype=float)
    if alphas.ndim != 1 or alphas.size == 0 or np.any(alphas <= 0) or np.any(np.diff(alphas) <= 0):
        raise ValueError("alphas must be a non-empty increasing sequence of positive numbers")
    if not np.any(np.isclose(alphas, 1.0)):
        raise ValueError("alphas must contain 1 (the normalized solution)")
    game = RacingGame(track) if game is None else game
    if game.n_cars != 2:
        raise ValueError("the alpha sweep is a two-car experiment")
    start = paper_start(track) if start is None else start

    solutions, guess = [], None
    for alpha in tqdm(alphas, desc=f"alpha sweep on {track.name}", disable=not progress):
        sol = game.solve(start, factors=game.alpha_factors(SWEPT_CAR, alpha), initial_guess=guess)
        for fresh in (None, game.lane_keeping_start(start)):  # the branch ended: start afresh
            if sol.converged:
                break
            sol = game.solve(start, factors=game.alpha_factors(SWEPT_CAR, alpha), initial_guess=fresh)
        solutions.append(sol)
        if sol.converged:
            guess = sol.solution
    for k in reversed(range(len(alphas) - 1)):  # a point no start solved: continue back from its right
        if not solutions[k].converged and solutions[k + 1].converged:
            solutions[k] = game.solve(start, factors=game.alpha_factors(SWEPT_CAR, alphas[k]),
                                      initial_guess=solutions[k + 1].solution)
    certified, gaps = [], []
    for sol in solutions:
        report = game.verify(sol) if sol.converged else None
        certified.append(bool(report is not None and report.is_equilibrium))
        gaps.append({} if report is None else {car: float(g) for car, g in report.gaps.items()})
    found = jumps([s.solution for s in solutions], JUMP_THRESHOLD)
    return SweepResult(track, game.unwrap(start), alphas, solutions, certified, gaps, found,
                       int(np.argmin(np.abs(np.log(alphas)))), game.dt)
def write_sweep(result: SweepResult, out_dir: str | Path) -> list[Path]:
    """Figures (:func:`plot_sweep`) and ``sweep.json`` (:meth:`SweepResult.to_json`) into ``out_dir``."""
    paths = plot_sweep(result, out_dir)
    path = Path(out_dir) / "sweep.json"
    path.write_text(json.dumps(result.to_json(), indent=1))
    return paths + [path]
