"""Our GNEP/MCP solver side by side with nashopt on the same games, in one run.

Problems:
- the paper's examples (Example 1 at factors (1, 3), the three cars at (1, 1, 3), Harker
  normalized);
- a two-player receding-horizon lane change: double integrators in the plane, horizon
  ``N = 10``, ``dt = 0.2`` s, car 1 merges from lane ``y = 1`` into car 2's lane ``y = 0``;
  decisions are the inputs (``|a| <= 2`` m/s^2 per axis, box bounds), positions are affine
  in them; cost ``sum (y_k - lane)^2 + (v_x,k - v_ref)^2 + 0.1 ||u_k||^2``; shared collision
  rows ``d_min^2 - ||p1_k - p2_k||^2 <= 0`` (``d_min = 0.5`` m), ``k = 1..N``. Random seeded
  starts (car 1 within 1 m ahead/behind of car 2, speeds 0.8-1.2 m/s), cold starts; and
  in closed loop (receding horizon): each step applies the first inputs and warm-starts
  from the previous solution shifted by one step (nashopt: cold starts only, since it
  re-compiles its JAX functions for every new initial state).

Non-normalized factors are fed to nashopt through the identity
``grad J_i + a_i sigma grad s = 0  <=>  grad (J_i / a_i) + sigma grad s = 0``: the GNE with
factors ``a`` is the variational GNE of the game with costs ``J_i / a_i``.

Timing: the solve only, one thread (BLAS/XLA threads pinned to 1 below), as CPU time of
the process (``time.process_time``: robust to other load on the machine) and wall time;
nashopt's JAX compilation (``stats.jax_jit_time``, wall, ~1 s per solve) is excluded: from
its wall time exactly, from its CPU time in proportion (an estimate). Our solver runs all its
timings before JAX is imported. "solved":
our natural residual ``<= 1e-6``; nashopt's KKT residual (Fischer–Burmeister) inf-norm
``<= 1e-6``. The time ratios (CPU, wall) are against our default (``auto``) solver on the same problem
(for nashopt's lane-change subset: on the same starts). Below the table: the max-abs
difference of ``x`` between the two solvers (lane change: the median over starts both
solved) and the starts each of our methods left unsolved.
Usage: ``python benchmarks/solver_bench.py [--instances N] [--nashopt-instances M] [--quick]``.
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import argparse  # noqa: E402
import contextlib  # noqa: E402
import io  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402

import numpy as np  # noqa: E402

from gne_racing_env.games import GNEP  # noqa: E402
from gne_racing_env.games.examples import facchinei, harker, three_cars  # noqa: E402
from gne_racing_env.games.solvers import METHODS  # noqa: E402

TOL = 1e-6
N, DT, D_MIN, U_MAX = 10, 0.2, 0.5, 2.0
V_REF = (1.2, 1.0)
LANE = (0.0, 0.0)
W_U = 0.1

# ----------------------------------------------------------------------------- lane change
# Double integrator, exact discretization: v_k = v_0 + dt sum_{j<k} u_j,
# p_k = p_0 + k dt v_0 + dt^2 sum_{j<k} (k - j - 1/2) u_j, for k = 1..N.
_K = np.arange(1, N + 1, dtype=float)
_VEL = DT * np.tril(np.ones((N, N)))
_POS = DT ** 2 * np.array([[max(k - j - 0.5, 0.0) if j < k else 0.0 for j in range(N)] for k in range(1, N + 1)])
_SEL = [np.eye(2 * N)[0::2], np.eye(2 * N)[1::2]]  # u = [ax_0, ay_0, ax_1, ...] -> ax, ay


def lane_change_terms(u1, u2, s):
    """Costs and shared rows of the lane change for inputs ``u1, u2`` (2N each) and the stacked
    initial states ``s = [px, py, vx, vy]_1 + [..]_2``. Pure arithmetic and ``@`` only, so the
    same code builds the CasADi game and the JAX functions nashopt needs."""
    pos, vel = [], []
    for i, u in enumerate((u1, u2)):
        px0, py0, vx0, vy0 = (s[4 * i + j] for j in range(4))
        ax, ay = _SEL[0] @ u, _SEL[1] @ u
        pos.append((px0 + _K * DT * vx0 + _POS @ ax, py0 + _K * DT * vy0 + _POS @ ay))
        vel.append(vx0 + _VEL @ ax)
    costs = []
    for i, u in enumerate((u1, u2)):
        ey = pos[i][1] - LANE[i]
        ev = vel[i] - V_REF[i]
        costs.append(ey.T @ ey + ev.T @ ev + W_U * (u.T @ u))
    dx, dy = pos[0][0] - pos[1][0], pos[0][1] - pos[1][1]
    return costs, D_MIN ** 2 - (dx * dx + dy * dy)


def lane_change_game() -> GNEP:
    """The lane change as one GNEP, the initial states a parameter ``s`` (8 entries)."""
    game = GNEP()
    u1, u2 = game.add_player("car1", 2 * N), game.add_player("car2", 2 * N)
    s = game.add_parameter("s", 8)
    costs, shared = lane_change_terms(u1, u2, s)
    for name, cost in zip(("car1", "car2"), costs):
        game.set_cost(name, cost)
        game.add_bounds(name, -U_MAX, U_MAX)
    game.add_shared_constraint(shared)
    return game


def lane_change_instances(n: int, seed: int = 0) -> list[np.ndarray]:
    """Random starts: car 2 at the origin in lane 0, car 1 in lane 1 within 1 m along x."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        out.append(np.array([rng.uniform(-1, 1), 1.0 + rng.uniform(-0.1, 0.1), rng.uniform(0.8, 1.2), 0.0,
                             0.0, rng.uniform(-0.1, 0.1), rng.uniform(0.8, 1.2), 0.0]))
    return out


def receding_horizon(game: GNEP, start: np.ndarray, steps: int) -> list[tuple]:
    """Closed loop from ``start``: solve, apply both cars' first inputs to the exact double
    integrator, warm-start the next solve from the previous solution shifted by one step
    (inputs and ``sigma``; the last step repeated). Returns one :func:`solve_ours`-style row
    per solve after the first (cold) one."""
    state, sol, rows = start.copy(), game.solve(params={"s": start}), []
    for _ in range(steps):
        if not sol.converged:
            break
        for i, name in enumerate(("car1", "car2")):
            u0 = sol.x[name][:2]
            pos, vel = state[4 * i:4 * i + 2], state[4 * i + 2:4 * i + 4]
            state[4 * i:4 * i + 2] = pos + DT * vel + DT ** 2 / 2 * u0
            state[4 * i + 2:4 * i + 4] = vel + DT * u0
        shifted = replace(sol, x={n: np.concatenate([u[2:], u[-2:]]) for n, u in sol.x.items()},
                          sigma=np.concatenate([sol.sigma[1:], sol.sigma[-1:]]))
        t, c = time.perf_counter(), time.process_time()
        sol = game.solve(params={"s": state}, initial_guess=shifted, tol=1e-8)
        rows.append((time.perf_counter() - t, time.process_time() - c, bool(sol.converged and sol.residual <= TOL),
                     sol.residual, sol))
    return rows


# ----------------------------------------------------------------------------- problems
def example_problems():
    """(name, our game, our factors, nashopt builder, x to compare) for the paper's examples.
    JAX is imported by the builders only (our timings run before it is loaded)."""

    def fac_nash():  # Example 1 at factors (1, 3): costs divided by the factors
        import jax.numpy as jnp

        return dict(sizes=[1, 1], f=[lambda x: (x[0] - 1) ** 2 / 1.0, lambda x: (x[1] - 0.5) ** 2 / 3.0],
                    g=lambda x: jnp.array([x[0] + x[1] - 1.0]), ng=1)

    def cars_nash():  # decisions v_i (x_i = x_i(0) + v_i), factors (1, 1, 3)
        import jax.numpy as jnp

        x0 = (0.0, 0.5, 0.75)
        pos = lambda v, i: x0[i] + v[i]
        return dict(sizes=[1, 1, 1],
                    f=[lambda v: (-pos(v, 0) + pos(v, 1) + v[0] ** 2 / 2) / 1.0,
                       lambda v: (-pos(v, 1) + pos(v, 0) + v[1] ** 2 / 2) / 1.0,
                       lambda v: (-pos(v, 0) + pos(v, 1) + v[2] ** 2 / 2) / 3.0],
                    g=lambda v: jnp.array([pos(v, 1) - pos(v, 2)]), ng=1)

    def harker_nash():
        import jax.numpy as jnp

        return dict(sizes=[1, 1], f=[lambda x: x[0] ** 2 + 8 / 3 * x[0] * x[1] - 34 * x[0],
                                     lambda x: x[1] ** 2 + 5 / 4 * x[0] * x[1] - 24.25 * x[1]],
                    g=lambda x: jnp.array([x[0] + x[1] - 15.0]), ng=1, lb=np.zeros(2), ub=np.full(2, 10.0))

    def cars_x(sol):  # compare velocities (nashopt's decisions)
        return np.array([sol.x[p][1] for p in ("P1", "P2", "P3")])

    def joint(sol):
        return np.concatenate(list(sol.x.values()))

    return [("example 1, factors (1, 3)", facchinei(), {"P1": 1.0, "P2": 3.0}, fac_nash, joint),
            ("three cars, factors (1, 1, 3)", three_cars(), {"P1": 1.0, "P2": 1.0, "P3": 3.0}, cars_nash, cars_x),
            ("Harker, normalized", harker(), None, harker_nash, joint)]


def solve_ours(game, factors, params, method: str = "auto"):
    """One cold solve: wall and CPU time (s), solved flag, residual, the Solution."""
    t, c = time.perf_counter(), time.process_time()
    sol = game.solve(factors=factors, params=params, tol=1e-8, method=method)
    return (time.perf_counter() - t, time.process_time() - c, bool(sol.converged and sol.residual <= TOL),
            sol.residual, sol)


def solve_nashopt(spec: dict):
    """One nashopt variational solve (cold start at zero); time excludes JAX compilation."""
    from nashopt import GNEP as NashGNEP

    spec = dict(spec)
    with contextlib.redirect_stdout(io.StringIO()):
        gnep = NashGNEP(spec.pop("sizes"), spec.pop("f"), variational=True, **spec)
        t, c = time.perf_counter(), time.process_time()
        sol = gnep.solve(verbose=0)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
    # JAX compiles inside every solve (~1 s, most of it): its wall time is known, its CPU time
    # is not, so the CPU time is scaled by the share of wall time that is not compilation
    solve_share = max(wall - sol.stats.jax_jit_time, 0.0) / wall
    residual = float(np.max(np.abs(sol.res))) if np.size(sol.res) else 0.0
    return wall * solve_share, cpu * solve_share, residual <= TOL, residual, np.asarray(sol.x)


# ----------------------------------------------------------------------------- table
def summarize(solver, problem, rows, baseline=None):
    """A table row; ``baseline``: the ``(cpu, wall)`` medians (ms) the ratios are taken against."""
    wall = 1e3 * np.array([r[0] for r in rows])
    cpu = 1e3 * np.array([r[1] for r in rows])
    solved = np.array([r[2] for r in rows])
    res = np.array([r[3] for r in rows])
    rec = {"solver": solver, "problem": problem, "solved": f"{solved.sum()}/{solved.size}",
           "cpu_ms": float(np.median(cpu)), "cpu_p95_ms": float(np.percentile(cpu, 95)),
           "wall_ms": float(np.median(wall)), "wall_p95_ms": float(np.percentile(wall, 95)),
           "median_residual": float(np.median(res))}
    rec["medians"] = (rec["cpu_ms"], rec["wall_ms"])
    base = baseline or rec["medians"]
    rec["cpu_ratio"], rec["wall_ratio"] = rec["cpu_ms"] / base[0], rec["wall_ms"] / base[1]
    return rec


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instances", type=int, default=300, help="lane-change instances for our solver")
    parser.add_argument("--nashopt-instances", type=int, default=30,
                        help="lane-change instances for nashopt (a subset of ours: it is slow)")
    parser.add_argument("--loops", type=int, default=50, help="closed-loop runs (receding horizon, warm starts)")
    parser.add_argument("--steps", type=int, default=20, help="steps per closed-loop run")
    parser.add_argument("--quick", action="store_true", help="20 instances, 5 for nashopt, 5 loops")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.quick:
        args.instances, args.nashopt_instances, args.loops = 20, 5, 5
    if args.instances < 1 or args.nashopt_instances < 0 or args.loops < 1 or args.steps < 1:
        raise SystemExit("--instances, --loops and --steps must be >= 1 and --nashopt-instances >= 0")
    n_nash = min(args.nashopt_instances, args.instances)

    # our solver first, before JAX is imported: its thread pools must not share the timings
    table, agreements = [], {}
    examples = example_problems()
    ours_examples = []
    for name, game, factors, _, _ in examples:
        game.solve(factors=factors)  # build once, outside the timing
        ours_examples.append([solve_ours(game, factors, None) for _ in range(20)])

    game = lane_change_game()
    instances = lane_change_instances(args.instances, args.seed)
    game.solve(params={"s": instances[0]})  # build (and compile) once, outside the timing
    problem = f"lane change N={N} ({args.instances} starts)"
    lane_rows, failures = [], {}
    for method in METHODS:
        rows = [solve_ours(game, None, {"s": s}, method=method) for s in instances]
        label = "ours" if method == "auto" else f"ours ({method})"
        lane_rows.append((label, rows))
        failures[label] = [(k, r[4].status) for k, r in enumerate(rows) if not r[2]]
    ours = lane_rows[0][1]
    n_loop = min(args.instances, args.loops)
    warm = [row for s in instances[:n_loop] for row in receding_horizon(game, s, args.steps)]

    for (name, _, _, nash_spec, ours_x), mine in zip(examples, ours_examples):
        base = summarize("ours", name, mine)
        nash = [solve_nashopt(nash_spec()) for _ in range(6)][1:]  # the first call warms JAX up
        table += [base, summarize("nashopt", name, nash, base["medians"])]
        agreements[name] = float(np.max(np.abs(ours_x(mine[0][4]) - nash[0][4])))
    base = summarize("ours", problem, ours)
    table += [base] + [summarize(label, problem, rows, base["medians"]) for label, rows in lane_rows[1:]]
    table.append(summarize("ours (warm start)", f"lane change N={N}, receding horizon "
                           f"({n_loop} starts x {args.steps} steps)", warm, base["medians"]))
    if n_nash:
        import jax.numpy as jnp

        nash = []
        for s in instances[:n_nash]:
            s_j = jnp.asarray(s)
            nash.append(solve_nashopt(dict(
                sizes=[2 * N, 2 * N],
                f=[lambda x, s_j=s_j: lane_change_terms(x[:2 * N], x[2 * N:], s_j)[0][0],
                   lambda x, s_j=s_j: lane_change_terms(x[:2 * N], x[2 * N:], s_j)[0][1]],
                g=lambda x, s_j=s_j: lane_change_terms(x[:2 * N], x[2 * N:], s_j)[1], ng=N,
                lb=np.full(4 * N, -U_MAX), ub=np.full(4 * N, U_MAX))))
        same = summarize("ours", "", ours[:n_nash])["medians"]  # ours on the same starts
        table.append(summarize("nashopt", f"lane change N={N} (first {n_nash} starts)", nash, same))
        both = [np.max(np.abs(np.concatenate(list(o[4].x.values())) - n[4]))
                for o, n in zip(ours, nash) if o[2] and n[2]]
        agreements[problem] = float(np.median(both)) if both else float("nan")

    print("| solver | problem | solved | CPU median ms | CPU p95 ms | wall median ms | wall p95 ms "
          "| median residual | CPU ratio vs ours | wall ratio vs ours |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in table:
        print(f"| {r['solver']} | {r['problem']} | {r['solved']} | {r['cpu_ms']:.3f} | {r['cpu_p95_ms']:.3f} | "
              f"{r['wall_ms']:.3f} | {r['wall_p95_ms']:.3f} | {r['median_residual']:.1e} | "
              f"{r['cpu_ratio']:.1f} | {r['wall_ratio']:.1f} |")
    print()
    for name, d in agreements.items():
        print(f"- {name}: max |x_ours - x_nashopt| = {d:.1e}")
    for label, failed in failures.items():
        if failed:
            print(f"- {label}, lane change: unsolved starts (index, status) {failed}")
    iters = [o[4].iterations for o in ours]
    print(f"- lane change, ours: median {np.median(iters):.0f} iterations, "
          f"{sum(o[4].method.endswith('semismooth_newton') for o in ours)}/{len(ours)} finished by the Newton polish; "
          f"warm-started closed loop: median {np.median([w[4].iterations for w in warm]):.0f} iterations")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
