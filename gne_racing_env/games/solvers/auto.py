"""``solve_mcp``: one entry point for the box-MCP solvers, with input checks and ``method="auto"``.

``auto`` is a small portfolio, chosen by measurement (``benchmarks/mcp_bench.py``), run
stage by stage until one solves. First two stages:

- cold start (default ``first="interior_point"``): the interior point (robust from poor
  starts) to ``polish_tol``, semismooth Newton polishing to ``tol`` (if the polish fails the
  interior point continues to ``tol``); then semismooth Newton from the start. Which of
  several equilibria a cold solve returns is the interior point's (its central path), so
  continuation and the paper's examples behave predictably;
- cold start with ``first="newton"``: semismooth Newton first with a short ``patience``
  (10 iterations without progress), then the interior point. Measured ~1.5-2x faster on
  the interacting game and the lane change (lane change N = 10: median 8 iterations
  instead of 16, every start solved), but it lands on a different equilibrium of games with
  several: Harker's corner (10, 5) from a cold start at ``alpha = 10`` becomes (5, 9), and
  19 of 300 lane-change starts end on another equilibrium than the interior point's;
- warm start: semismooth Newton first (a few steps from a nearby solution), then the
  interior point. With ``warm_newton_iter`` (the racing game passes it on every warm solve)
  the first Newton stage stops after that many iterations and the interior point follows from
  the start, warm first (:data:`WARM_INTERIOR`: a small barrier from the start itself), then
  cold. Measured on replayed warm solves of the racing game (docs/realtime.md): with linearized
  collision rows it keeps 1,176 of 1,182 solutions and cuts p95 from 10.3 to 7.9 ms; with the
  exact rows it keeps 1,152 of 1,197 and cuts the mean from 7.0 to 4.4 ms and p99 from 88 to
  28 ms. With the cold interior point alone after the capped Newton, the exact rows' moved
  solutions had halved the normalized pair's Monte Carlo wins; with the warm one first the
  rates move by less (the normalized ego +3.7 points on 1,000 races).
  No uncapped Newton stage follows: where both the capped Newton and the interior point
  failed, Newton from the same start solved 1 of 1,184 replayed solves and crawled for up
  to 800 ms (three cars) before the fallback stages.

Then :data:`FALLBACK_STAGES`: the interior point started with small multipliers, with a
stronger regularization, semismooth Newton with a monotone line search, the interior point
from the best point so far, and last Josephy-Newton with Lemke pivoting (:mod:`.josephy_newton`)
from the start and from the best point: it rescues about a third of the racing game's warm
solves that every other stage fails (5 of 16 in 1,196 recorded ones) and, being last, changes
no solution the earlier stages find (a race changes where a rescued solve used to fall back). The failure reported is a divergence if any stage diverged
(the signature of infeasibility), else the stage with the smallest residual; its
``message`` lists every stage. All stages share one iteration and wall-time budget.

No stage is skipped on a suspicion of infeasibility: measured, feasible hard instances
look like infeasible ones in the first two stages (two-player head-on game, N = 15: the
cold interior point diverged to |z| ~ 1e7 and Newton stalled with constraints violated
by ~4 before the first fallback solved them), so an early exit would lose solvable games.

"""
from __future__ import annotations

from typing import Callable

import numpy as np
import scipy.sparse as sp

from ...checks import positive_int
from .base import Limits, MCPResult, Stage, check_bounds, check_point
from .interior_point import interior_point
from .josephy_newton import josephy_newton
from .semismooth_newton import semismooth_newton

METHODS = ("auto", "interior_point", "semismooth_newton", "josephy_newton")
_ALIASES = {"ip": "interior_point", "newton": "semismooth_newton", "fb": "semismooth_newton",
            "josephy": "josephy_newton", "pivoting": "josephy_newton"}
_SOLVERS = {"interior_point": interior_point, "semismooth_newton": semismooth_newton,
            "josephy_newton": josephy_newton}


def solve_mcp(
    fun: Callable[[np.ndarray], np.ndarray],
    jac: Callable[[np.ndarray], sp.spmatrix],
    lb,
    ub,
    z0,
    *,
    method: str = "auto",
    tol: float = 1e-8,
    max_iter: int = 500,
    time_limit: float = 10.0,
    warm_start: bool = False,
    polish_tol: float = 1e-2,
    first: str = "interior_point",
    warm_newton_iter: int | None = None,
    fallbacks: bool = True,
    **options,
) -> MCPResult:
    """Solve ``lb <= z <= ub ⟂ F(z)`` from ``z0``.

    ``fun(z) -> F(z)`` (shape ``(n,)``), ``jac(z) -> dF/dz`` (sparse or dense ``(n, n)``).
    ``method``: ``"auto"``, ``"interior_point"`` (``"ip"``), ``"semismooth_newton"``
    (``"newton"``, ``"fb"``) or ``"josephy_newton"`` (``"josephy"``, ``"pivoting"``). ``tol``: natural-residual tolerance (inf-norm);
    ``max_iter``: total Newton iterations; ``time_limit``: wall time in seconds;
    ``warm_start``: ``z0`` is close to a solution (e.g. a shifted previous solution);
    ``polish_tol``: where ``auto`` hands over from the interior point to Newton;
    ``first``: ``auto``'s first method from a cold start, ``"interior_point"`` or ``"newton"``;
    ``warm_newton_iter``: on a warm start, ``auto``'s first Newton stage gives up after this many
    iterations (``None``: its patience decides), then the interior point (module docstring);
    ``fallbacks``: ``auto`` runs :data:`FALLBACK_STAGES` after its first stages fail (``False``:
    the caller has a better second attempt, e.g. a cold start of the racing game).
    Extra ``options`` go to the chosen method (for ``auto``: keys prefixed ``ip_``/``newton_``).
    Raises ``ValueError`` on bad bounds, a bad ``z0`` or an unknown method.
    """
    method = _ALIASES.get(method, method)
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {METHODS + tuple(_ALIASES)}")
    if not tol > 0:
        raise ValueError(f"tol must be > 0, got {tol}")
    z0 = check_point(z0, np.size(z0))
    lb, ub = check_bounds(lb, ub, z0.size)
    limits = Limits(max_iter, time_limit)
    common = dict(tol=tol, limits=limits)
    if method != "auto":
        solver = _SOLVERS[method]
        extra = {"warm_start": warm_start} if method == "interior_point" else {}
        res = solver(fun, jac, lb, ub, z0, **extra, **common, **options)
        res.stages = (Stage(res.method, res.status, res.iterations, res.residual, res.solve_time),)
        return res
    ip_opts = {k[3:]: v for k, v in options.items() if k.startswith("ip_")}
    nt_opts = {k[7:]: v for k, v in options.items() if k.startswith("newton_")}
    unknown = set(options) - {"ip_" + k for k in ip_opts} - {"newton_" + k for k in nt_opts}
    if unknown:
        raise ValueError(f"unknown options for method='auto': {sorted(unknown)} (prefix with ip_ or newton_)")
    tried: list[MCPResult] = []
    record: list[Stage] = []

    def ran(res: MCPResult, begin: float) -> MCPResult:
        record.append(Stage(res.method, res.status, res.iterations, res.residual, limits.elapsed() - begin))
        return res

    def finish(res: MCPResult) -> MCPResult:
        res.method = "auto/" + res.method
        res.iterations = limits.used
        res.solve_time = limits.elapsed()
        res.stages = tuple(record)
        return res

    def out_of_budget(res: MCPResult) -> bool:
        return res.status in ("time_limit", "max_iterations")

    def newton(start: np.ndarray, variant: dict) -> MCPResult:
        begin = limits.elapsed()
        return ran(semismooth_newton(fun, jac, lb, ub, start, **common, **{**variant, **nt_opts}), begin)

    def interior_then_polish(start: np.ndarray, variant: dict) -> MCPResult:
        """Interior point to ``polish_tol``, Newton polish to ``tol``, else the interior point on."""
        opts = {**variant, **ip_opts}
        begin = limits.elapsed()
        ip = ran(interior_point(fun, jac, lb, ub, start, tol=max(tol, polish_tol), limits=limits, **opts), begin)
        if not ip.converged or ip.residual <= tol:
            return ip
        polish = newton(ip.z, {})
        if polish.converged or out_of_budget(polish):
            return polish
        begin = limits.elapsed()
        return ran(interior_point(fun, jac, lb, ub, ip.z, **common,
                                  **{**opts, "warm_start": True, "eps0": max(tol, 1e-3 * polish_tol)}), begin)

    if first not in ("interior_point", "newton"):
        raise ValueError(f"first must be 'interior_point' or 'newton', got {first!r}")
    newton_first = ("newton", "start", {} if warm_start else {"patience": 10})
    interior_first = ("interior_point", "start", {})
    if warm_start and warm_newton_iter is not None:
        stages = [("newton", "start", {"stage_iter": positive_int("warm_newton_iter", warm_newton_iter)}),
                  ("interior_point", "start", WARM_INTERIOR), interior_first]
    elif warm_start or first == "newton":
        stages = [newton_first, interior_first]
    else:
        stages = [interior_first, ("newton", "start", {})]
    stages += FALLBACK_STAGES if fallbacks else []
    def josephy(start: np.ndarray, variant: dict) -> MCPResult:
        begin = limits.elapsed()
        return ran(josephy_newton(fun, jac, lb, ub, start, **common, **variant), begin)

    for kind, start, variant in stages:
        solver = {"newton": newton, "josephy": josephy}.get(kind, interior_then_polish)
        begin = z0 if start == "start" else min(tried, key=lambda r: r.residual).z
        res = solver(begin, variant)
        if res.converged or out_of_budget(res):
            return finish(res)
        tried.append(res)
    # every stage failed: a divergence verdict (the signature of infeasibility) wins, else
    # the smallest residual
    diverged = [r for r in tried if r.status == "diverged"]
    best = diverged[0] if diverged else min(tried, key=lambda r: r.residual)
    best.message = "; ".join(f"{r.method}: {r.status} ({r.message})" for r in tried)
    return finish(best)


#: With ``warm_newton_iter``, the interior point's first try after the capped Newton stage: warm
#: (barrier ``eps0``, the start moved only ``sqrt(eps0)`` inside its bounds, multipliers from ``F``)
#: with a short patience; the cold interior point follows if it fails.
WARM_INTERIOR = {"warm_start": True, "eps0": 1e-3, "patience": 10}

#: What ``auto`` tries, in turn, after its first two stages failed: (method, start,
#: options), ``start`` being the given start or the best point reached so far. Each rescues
#: different hard instances of the nonconvex interacting game.
FALLBACK_STAGES = [
    ("interior_point", "start", {"margin": 0.1}),
    ("interior_point", "start", {"regularization": 1e-4}),
    ("newton", "start", {"memory": 1}),
    ("interior_point", "best", {}),
    ("josephy", "start", {}),
    ("josephy", "best", {}),
]
