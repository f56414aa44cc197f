"""The paper's analytic examples as ready-made games, their closed forms, and the table.

- :func:`facchinei` (paper Example 1): ``min (x-1)^2``, ``min (y-1/2)^2``, shared ``x+y <= 1``;
  ``x = 1 - a/2``, ``y = a/2`` with ``a = alpha_1/(alpha_1+alpha_2)``; normalized (3/4, 1/4).
- :func:`three_cars` (paper section II-A): 1-D cars, one step of ``dt``; car ``i`` picks
  final position and speed ``[x_i, v_i]`` with ``x_i = x_i(0) + v_i dt``; shared ``x_2 <= x_3``;
  ``x_1 = x_1(0) + dt^2``, ``x_2 = x_3 = (a_3 x_2(0) + a_2 x_3(0) + a_3 dt^2)/(a_2 + a_3)``.
- :func:`harker` (paper Example 2): ``0 <= x_i <= 10`` (box bounds), shared ``x_1+x_2 <= 15``.
  With ``alpha = alpha_2/alpha_1``: the free equilibrium (5, 9) for every ``alpha``; the
  shared-active branch ``sigma = 8/(8 alpha - 9)``, ``x_1 = (72 alpha - 69)/(8 alpha - 9)``,
  ``x_2 = (48 alpha - 66)/(8 alpha - 9)`` for ``alpha >= 21/8``; and one the paper does not
  list, the corner (10, 5) with ``sigma = 7/(4 alpha)``, also for ``alpha >= 21/8``: there
  player 1's bound ``x_1 <= 10`` and the shared row are active with the same gradient, so
  LICQ fails and Corollary 1's uniqueness does not apply; it is a true GNE (Harker's set is
  ``{(5, 9)} U {(t, 15 - t): 9 <= t <= 10}``).

Selection (paper section VI, ``J0`` = the sum of the costs) — the paper's algebra is
checked, not copied: for Example 1, ``J0(a) = a^2/4 + (a-1)^2/4`` is minimal at ``a = 1/2``,
the normalized point (3/4, 1/4) with ``J0 = 1/8``; the paper's ``J0 = (2a^2 - a + 1)/4`` and
``a* = 1`` are an arithmetic slip. For three cars ``J0(a)`` decreases on (0, 1), so the
optimum is the supremum ``a -> 1``, (1, 0.75, 0.75) as the paper says; ``a = 1`` itself needs
``alpha_3 = 0`` (not allowed), so the search runs on ``[1e-3, 1 - 1e-3]`` and lands on the bound.

Records are dicts ``{example, factors, computed, expected, max_abs_error}`` (+ ``note``).
"""
from __future__ import annotations

import casadi as ca

from .branches import trace
from .gnep import GNEP, Solution
from .selection import select

#: Three-car data of the paper: initial positions (m) and the step (s).
THREE_CARS_X0 = (0.0, 0.5, 0.75)
THREE_CARS_DT = 1.0
#: Harker's equilibrium with the shared constraint inactive.
HARKER_FREE = (5.0, 9.0)
#: Smallest ``alpha_2/alpha_1`` of Harker's shared-active branch and of the corner (10, 5).
HARKER_ALPHA_MIN = 21.0 / 8.0
#: Where the selection searches the scalar ``a`` (the paper's open interval (0, 1), closed in).
SELECTION_BOUNDS = (1e-3, 1.0 - 1e-3)

FACCHINEI_GRID = [(1.0, 1.0), (1.0, 3.0), (3.0, 1.0), (0.2, 5.0), (5.0, 0.2), (2.0, 7.0)]
THREE_CARS_GRID = [(1.0, 1.0, 1.0), (1.0, 1.0, 3.0), (1.0, 3.0, 1.0), (2.0, 0.1, 1.0),
                   (1.0, 1.0, 0.05), (0.5, 4.0, 4.0)]
HARKER_GRID = [3.0, 4.0, 6.0, 10.0, 30.0, 100.0]


# ---------------------------------------------------------------- games and closed forms
def facchinei() -> GNEP:
    """Paper Example 1 (Facchinei et al.): players ``P1`` (x) and ``P2`` (y)."""
    game = GNEP()
    x = game.add_player("P1", 1)
    y = game.add_player("P2", 1)
    game.set_cost("P1", (x - 1) ** 2)
    game.set_cost("P2", (y - 0.5) ** 2)
    game.add_shared_constraint(x + y - 1)
    return game


def facchinei_closed_form(a1: float, a2: float) -> dict[str, float]:
    """``x, y, sigma`` of Example 1 for factors ``a1, a2`` (``sigma = 1/(a1 + a2)``)."""
    a = a1 / (a1 + a2)
    return {"x": 1 - a / 2, "y": a / 2, "sigma": 1 / (a1 + a2)}


def three_cars(x0=THREE_CARS_X0, dt: float = THREE_CARS_DT) -> GNEP:
    """Paper section II-A: players ``P1..P3``, each with variables ``[x_i, v_i]`` (m, m/s).

    Costs ``J_1 = -x_1 + x_2 + v_1^2/2``, ``J_2 = -x_2 + x_1 + v_2^2/2``,
    ``J_3 = -x_1 + x_2 + v_3^2/2``; private ``x_i = x_i(0) + v_i dt``; shared ``x_2 - x_3 <= 0``.
    """
    game = GNEP()
    z = [game.add_player(f"P{i + 1}", 2) for i in range(3)]
    pos = [zi[0] for zi in z]
    vel = [zi[1] for zi in z]
    costs = [-pos[0] + pos[1], -pos[1] + pos[0], -pos[0] + pos[1]]
    for i in range(3):
        game.set_cost(f"P{i + 1}", costs[i] + vel[i] ** 2 / 2)
        game.add_equality(f"P{i + 1}", pos[i] - x0[i] - vel[i] * dt)
    game.add_shared_constraint(pos[1] - pos[2])
    return game


def three_cars_closed_form(a1: float, a2: float, a3: float, x0=THREE_CARS_X0,
                           dt: float = THREE_CARS_DT) -> dict[str, float]:
    """``x_i, v_i`` of the three-car game for factors ``a1..a3`` (independent of ``a1``)."""
    del a1  # car 1's factor prices a row it cannot move
    x23 = (a3 * x0[1] + a2 * x0[2] + a3 * dt ** 2) / (a2 + a3)
    x1 = x0[0] + dt ** 2
    return {"x1": x1, "v1": (x1 - x0[0]) / dt, "x2": x23, "v2": (x23 - x0[1]) / dt,
            "x3": x23, "v3": (x23 - x0[2]) / dt}


def three_cars_objective(game: GNEP) -> ca.SX:
    """The paper's selection objective ``-x_1 + x_2 + (v_1^2 + v_2^2 + v_3^2)/2``."""
    v = [game.variables(f"P{i}") for i in (1, 2, 3)]
    return -v[0][0] + v[1][0] + (v[0][1] ** 2 + v[1][1] ** 2 + v[2][1] ** 2) / 2


def harker() -> GNEP:
    """Paper Example 2 (Harker): ``min x1^2 + 8/3 x1 x2 - 34 x1``, ``min x2^2 + 5/4 x1 x2 - 24.25 x2``."""
    game = GNEP()
    x1 = game.add_player("P1", 1)
    x2 = game.add_player("P2", 1)
    game.set_cost("P1", x1 ** 2 + 8.0 / 3.0 * x1 * x2 - 34 * x1)
    game.set_cost("P2", x2 ** 2 + 5.0 / 4.0 * x1 * x2 - 24.25 * x2)
    game.add_bounds("P1", 0.0, 10.0)
    game.add_bounds("P2", 0.0, 10.0)
    game.add_shared_constraint(x1 + x2 - 15)
    return game


def harker_shared_closed_form(alpha: float) -> dict[str, float]:
    """The shared-active branch at ``alpha = alpha_2/alpha_1 >= 21/8`` (``sigma`` for ``alpha_1 = 1``)."""
    if alpha < HARKER_ALPHA_MIN:
        raise ValueError(f"the shared-active branch needs alpha >= 21/8, got {alpha}")
    d = 8 * alpha - 9
    return {"x1": (72 * alpha - 69) / d, "x2": (48 * alpha - 66) / d, "sigma": 8 / d}


def harker_corner_closed_form(alpha: float) -> dict[str, float]:
    """The corner equilibrium (10, 5) at ``alpha >= 21/8`` (``sigma`` for ``alpha_1 = 1``)."""
    if alpha < HARKER_ALPHA_MIN:
        raise ValueError(f"the corner equilibrium needs alpha >= 21/8, got {alpha}")
    return {"x1": 10.0, "x2": 5.0, "sigma": 7.0 / (4.0 * alpha)}


# ---------------------------------------------------------------- the solution paths
def harker_shared_branch(game: GNEP, alphas=HARKER_GRID) -> list[Solution]:
    """The shared-active branch: a cold start at (9.5, 5.5) with ``alpha = 3``, then continuation.

    (The cold interior point started at larger ``alpha`` lands on the corner (10, 5) instead.)
    """
    return trace(game, [{"P2": a} for a in [3.0, *alphas]], initial_guess={"P1": 9.5, "P2": 5.5})[1:]


def harker_free_branch(game: GNEP, alphas=HARKER_GRID) -> list[Solution]:
    """The free equilibrium (5, 9): the normalized solution (``alpha = 1``), then continuation."""
    return trace(game, [{"P2": a} for a in [1.0, *alphas]])[1:]


def harker_corner(game: GNEP, alphas=HARKER_GRID, seed_alpha: float = 10.0) -> list[Solution]:
    """The corner (10, 5): a cold start at ``seed_alpha``, then continuation down and up from it.

    Returns the solutions in the order of ``alphas``.
    """
    seed = game.solve(factors={"P2": seed_alpha})
    down = sorted((a for a in alphas if a <= seed_alpha), reverse=True)
    up = sorted(a for a in alphas if a > seed_alpha)
    found = dict(zip(down, trace(game, [{"P2": a} for a in down], initial_guess=seed)))
    found.update(zip(up, trace(game, [{"P2": a} for a in up], initial_guess=seed)))
    return [found[a] for a in alphas]


# ---------------------------------------------------------------- the table
def _record(example: str, factors: dict, computed: dict, expected: dict, note: str | None = None) -> dict:
    err = max(abs(computed[k] - expected[k]) for k in expected)
    rec = {"example": example, "factors": factors, "computed": computed, "expected": expected,
           "max_abs_error": float(err)}
    if note:
        rec["note"] = note
    return rec


def _status_note(sol: Solution) -> str | None:
    return None if sol.converged else f"solver status {sol.status}"


def example_records() -> list[dict]:
    """Computed vs closed form for the three examples over their factor grids."""
    records = []
    game = facchinei()
    for a1, a2 in FACCHINEI_GRID:
        sol = game.solve(factors={"P1": a1, "P2": a2})
        computed = {"x": float(sol.x["P1"][0]), "y": float(sol.x["P2"][0]), "sigma": float(sol.sigma[0])}
        records.append(_record("facchinei", {"P1": a1, "P2": a2}, computed,
                               facchinei_closed_form(a1, a2), _status_note(sol)))
    game = three_cars()
    for a in THREE_CARS_GRID:
        factors = {f"P{i + 1}": a[i] for i in range(3)}
        sol = game.solve(factors=factors)
        computed = {}
        for i in range(3):
            computed[f"x{i + 1}"], computed[f"v{i + 1}"] = (float(v) for v in sol.x[f"P{i + 1}"])
        records.append(_record("three_cars", factors, computed, three_cars_closed_form(*a), _status_note(sol)))
    game = harker()
    branches = [("harker_shared", harker_shared_branch(game), harker_shared_closed_form, None),
                ("harker_free", harker_free_branch(game), lambda a: {"x1": 5.0, "x2": 9.0, "sigma": 0.0}, None),
                ("harker_corner", harker_corner(game), harker_corner_closed_form,
                 "not in the paper: LICQ fails at (10, 5); a true GNE")]
    for name, sols, closed, note in branches:
        for a, sol in zip(HARKER_GRID, sols):
            computed = {"x1": float(sol.x["P1"][0]), "x2": float(sol.x["P2"][0]), "sigma": float(sol.sigma[0])}
            records.append(_record(name, {"P1": 1.0, "P2": a}, computed, closed(a),
                                   _status_note(sol) or note))
    return records


def selection_records() -> list[dict]:
    """The two selection results of the paper's section VI, true optimum beside the paper's claim."""
    records = []
    game = facchinei()
    x, y = game.variables("P1"), game.variables("P2")
    objective = (x - 1) ** 2 + (y - 0.5) ** 2
    res = select(game, objective, method="scalar", factor_bounds=SELECTION_BOUNDS,
                 factors_of=lambda a: {"P1": a, "P2": 1.0 - a})
    computed = {"a": res.scalar, "x": float(res.solution.x["P1"][0]), "y": float(res.solution.x["P2"][0]),
                "J0": res.objective}
    expected = {"a": 0.5, "x": 0.75, "y": 0.25, "J0": 0.125}
    rec = _record("facchinei_selection", {"P1": res.scalar, "P2": 1.0 - res.scalar}, computed, expected,
                  "paper claims a* = 1, x = y = 1/2 from J0 = (2a^2 - a + 1)/4, an arithmetic slip: "
                  "J0(a) = a^2/4 + (a-1)^2/4 is minimal at a = 1/2 (J0 = 1/8 < J0(1) = 1/4)")
    rec["paper_claim"] = {"a": 1.0, "x": 0.5, "y": 0.5}
    records.append(rec)

    game = three_cars()
    res = select(game, three_cars_objective(game), method="scalar", factor_bounds=SELECTION_BOUNDS,
                 factors_of=lambda a: {"P1": 1.0, "P2": a, "P3": 1.0 - a})
    a_hi = SELECTION_BOUNDS[1]
    closed = three_cars_closed_form(1.0, a_hi, 1.0 - a_hi)
    computed = {"a": res.scalar, **{k: float(v) for k, v in zip(("x1", "x2", "x3"),
                                                                (res.solution.x[f"P{i}"][0] for i in (1, 2, 3)))}}
    expected = {"a": a_hi, "x1": closed["x1"], "x2": closed["x2"], "x3": closed["x3"]}
    rec = _record("three_cars_selection", {"P1": 1.0, "P2": res.scalar, "P3": 1.0 - res.scalar},
                  computed, expected,
                  f"J0 decreases on (0, 1): optimum at the search bound a = {a_hi}; the supremum a -> 1 "
                  "gives (1, 0.75, 0.75) as in the paper (a = 1 needs alpha_3 = 0, not allowed)")
    rec["paper_claim"] = {"a": 1.0, "x1": 1.0, "x2": 0.75, "x3": 0.75}
    records.append(rec)
    return records
