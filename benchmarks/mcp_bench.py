"""MCP solver benchmark: share solved, median / p95 CPU time per solve, median iterations.

Run: ``python benchmarks/mcp_bench.py [--instances 200] [--tol 1e-8]``

Problems (random instances, unequal factors, see ``gne_racing_env.games.solvers.problems``):

- ``lcp50``: random monotone LCPs with 50 variables, cold;
- ``head_on N=10`` / ``lane_change N=10``: the two-player collision-avoidance game (310
  variables), cold = coasting rollout with zero multipliers;
- ``... warm``: the same instance re-solved after its initial states moved by ~1 cm, from
  the previous solution (the receding-horizon use);
- ``head_on N=15``: the racing-game size (465 variables).

Methods: our ``auto`` (interior point first from cold starts), ``auto`` with
``first="newton"``, ``interior_point`` and ``semismooth_newton`` (linear solver ``"auto"``:
dense LU up to 100 variables, else sparse QR), ``auto`` with SuperLU, and a baseline
measured in the same run: scipy's ``least_squares`` (trust-region reflective) on the
Fischer–Burmeister system with its generalized Jacobian (the approach of nashopt). An instance counts as solved when the
natural residual (inf-norm) is ``<= tol``. Times are CPU seconds of this process
(``time.process_time``), so that other jobs on a shared machine do not distort them; the
last column is the median's ratio to ``auto``'s on the same instances.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.optimize as so

from gne_racing_env.games.mcp import ParametricMCP
from gne_racing_env.games.solvers import natural_residual
from gne_racing_env.games.solvers.linalg import NewtonSystem
from gne_racing_env.games.solvers.problems import interacting_game, random_monotone_lcp
from gne_racing_env.games.solvers.semismooth_newton import FischerBurmeister

METHODS = {
    "auto": dict(method="auto"),
    "auto (Newton first)": dict(method="auto", first="newton"),
    "interior_point": dict(method="interior_point"),
    "semismooth_newton": dict(method="semismooth_newton"),
    "auto (SuperLU)": dict(method="auto", ip_linear_solver="superlu", newton_linear_solver="superlu"),
}


def least_squares_fb(mcp: ParametricMCP, theta, z0, tol: float):
    """Baseline: ``scipy.optimize.least_squares`` on the Fischer–Burmeister residual."""
    fun, jac = mcp._bind(theta)
    fb = FischerBurmeister(mcp.lb, mcp.ub)
    system = NewtonSystem(mcp.n)

    def fb_jacobian(z):
        _, da, db = fb(z, fun(z))
        return system.matrix(system.assemble(jac, z, row_scale=db, diag=da))

    start = time.process_time()
    sol = so.least_squares(lambda z: fb(z, fun(z))[0], z0, jac=fb_jacobian, method="trf",
                           xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=500)
    elapsed = time.process_time() - start
    return natural_residual(sol.x, fun(sol.x), mcp.lb, mcp.ub) <= tol, elapsed, sol.nfev


def instances(name: str, count: int, rng: np.random.Generator):
    """``(mcp, theta, z0, warm)`` tuples of one benchmark problem."""
    if name == "lcp50":
        for _ in range(count):
            M, q = random_monotone_lcp(rng, 50)
            yield ParametricMCP.linear(M, q, lb=0), None, np.zeros(50), False
        return
    scenario, horizon = name.split()[0], int(name.split("N=")[1].split()[0])
    game = GAMES.setdefault(horizon, interacting_game(horizon=horizon))
    for _ in range(count):
        theta = game.sample_theta(rng, scenario)
        z0 = game.rollout_guess(theta)
        if name.endswith("warm"):
            z0 = game.mcp.solve(theta, z0).z
            theta = theta.copy()
            theta[:8] += 0.01 * rng.standard_normal(8)
            yield game.mcp, theta, z0, True
        else:
            yield game.mcp, theta, z0, False


GAMES: dict = {}
PROBLEMS = ["lcp50", "head_on N=10", "lane_change N=10", "lane_change N=10 warm", "head_on N=15", "head_on N=15 warm"]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instances", type=int, default=100, help="random instances per problem")
    parser.add_argument("--tol", type=float, default=1e-8, help="natural-residual tolerance")
    parser.add_argument("--baseline-instances", type=int, default=20, help="instances for the slow baseline")
    args = parser.parse_args(argv)
    print(f"{'problem':24s} {'method':22s} {'solved':>9s} {'median ms':>10s} {'p95 ms':>8s} {'iters':>6s} {'vs auto':>8s}")
    for problem in PROBLEMS:
        cases = list(instances(problem, args.instances, np.random.default_rng(2024)))
        medians = {}
        for label, opts in METHODS.items():
            times, iters, ok = [], [], 0
            for mcp, theta, z0, warm in cases:
                start = time.process_time()
                res = mcp.solve(theta, z0, tol=args.tol, warm_start=warm, **opts)
                times.append(time.process_time() - start)
                ok += res.converged
                iters.append(res.iterations)
            medians[label] = np.median(times)
            _row(problem, label, ok, len(cases), times, iters, medians["auto"])
        times, iters, ok = [], [], 0
        for mcp, theta, z0, _ in cases[: args.baseline_instances]:
            solved, elapsed, nfev = least_squares_fb(mcp, theta, z0, args.tol)
            ok += solved
            times.append(elapsed)
            iters.append(nfev)
        _row(problem, "least_squares (FB)", ok, len(times), times, iters, medians["auto"])


def _row(problem, label, ok, total, times, iters, reference):
    med = np.median(times)
    print(f"{problem:24s} {label:22s} {ok:4d}/{total:<4d} {1e3 * med:10.2f} {1e3 * np.percentile(times, 95):8.2f}"
          f" {int(np.median(iters)):6d} {med / reference:7.1f}x", flush=True)


if __name__ == "__main__":
    main()
