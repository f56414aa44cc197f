"""Reliability and speed of the racing-game solve on random two-car L-track starts (``docs/racing.md``).

The DG-SQP-style study: seeded random starts from ``sample_reliability_start`` (car_0
``s ~ U[0, L]``, ``e_y ~ U[-(H-0.1), H-0.1]``, ``v ~ U[1.5, 2.5]``; car_1 within 0.55 m,
speed x U[0.75, 1.25]; resampled while the bodies touch). Starts whose centres are closer
than ``d_safe`` (bodies apart, collision discs overlapping) violate the game's collision
rows already and admit no solution (IPOPT proves every one of them infeasible); they are
resampled too and counted (a GNE-MPC agent reports them as ``"contact"``). For every start:

- ``cold``: :meth:`RacingGame.solve` with no guess: the weighted-potential NLP start
  (IPOPT) polished by our MCP solver; the time includes the NLP;
- ``warm``: after a cold solve, both cars apply their first input in the 10-sub-step
  simulator, and the game is re-solved at the new state from the shifted solution
  (primal and dual) -- the receding-horizon situation of a GNE-MPC agent;
- ``warm, cold retry``: what the ``mcp`` planner of the agent does -- the warm solve, and a
  cold one if it fails;
- ``warm, real-time``: :meth:`RacingGame.warm_solve` from the same shifted solution, what
  the agent's default ``realtime`` planner does -- semismooth Newton for at most
  ``WARM_NEWTON_ITER`` iterations, then the weighted-potential NLP (IPOPT) from the shifted
  primal, polished by the MCP portfolio (the time includes the NLP);
- ``warm, CasADi VM``: the same warm solve on a copy of the game whose MCP runs in CasADi's
  virtual machine (``jit=False``) -- the speed-up of compiling the game to C, measured on
  the same instances (the benchmark waits for the compile first, ~1 min once per machine);
- ``MCP alone (lane-keeping start)``: the baseline, our MCP solver (``method="auto"``)
  from the constant-speed lane-keeping rollouts, no NLP;
- ``cold, linearized rows`` and ``warm, linearized rows``: the same two solves of the game with
  linearized collision rows (``GameConfig(collision="linearized")``, the half-plane rows of the
  closed-loop agents' fast option), whose warm solve caps its first Newton stage and runs the warm
  interior point next; the warm solve starts from that game's own cold solution.

Solved = MCP natural residual <= ``--tol``; certified = ``RacingGame.verify`` (best
responses by IPOPT, local) finds no gap. Prints a markdown table (times in ms): the solve
time (``solve_time``: the cold start's NLP and the MCP solves), the wall and CPU time of the
whole call (``time.perf_counter`` / ``time.process_time``; for warm starts including the shift;
CPU time is the fairer number on a shared machine), and MCP iterations. Targets: >= 99 % solved, warm median
< 5 ms, cold median < 30 ms.

    python benchmarks/racing_solver_bench.py [--instances 300] [--quick] [--seed 0] [--alpha 1]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from tqdm import tqdm

from gne_racing_env.racing.game import GameConfig, RacingGame
from gne_racing_env.racing.scenarios import sample_reliability_start
from gne_racing_env.racing.track import make_track


def _timed(solve, *args, **kwargs):
    """``(result, wall seconds, CPU seconds)`` of one call."""
    wall, cpu = time.perf_counter(), time.process_time()
    result = solve(*args, **kwargs)
    return result, time.perf_counter() - wall, time.process_time() - cpu


def _record(sol, wall, cpu, certified=None):
    """One table entry: solved, solve s, call wall s, call CPU s, certified (or None), MCP iterations."""
    return (sol.converged, sol.solve_time, wall, cpu, certified, sol.iterations)


def _certified(game, sol, certify: bool):
    """The table's certificate entry: ``None`` without certificates, ``False`` for an unsolved
    ``sol``, else whether ``game.verify`` finds no best-response gap."""
    if not certify:
        return None
    return bool(sol.converged and game.verify(sol).is_equilibrium)


def _row(name, records, baseline_median=None):
    solved = np.array([r[0] for r in records], dtype=bool)
    t, wall, cpu = (np.array([r[i] for r in records]) * 1e3 for i in (1, 2, 3))
    cert = [r[4] for r in records if r[4] is not None]
    iters = np.array([r[5] for r in records])
    ratio = f"{np.median(t) / baseline_median:.2f}" if baseline_median else "1.00"
    return (f"| {name} | {len(records)} | {100 * solved.mean():.1f} % | {np.median(t):.1f} | "
            f"{np.percentile(t, 95):.1f} | {t.max():.1f} | {np.median(wall):.1f} | {np.median(cpu):.1f} | {np.percentile(cpu, 95):.1f} | "
            f"{np.median(iters):.0f} | "
            f"{f'{100 * np.mean(cert):.1f} %' if cert else '–'} | {ratio} |")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--instances", type=int, default=300, help="random starts (default 300)")
    p.add_argument("--quick", action="store_true", help="30 instances, no certificates")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--alpha", type=float, default=1.0, help="car_1's alpha: its factor over car_0's (default 1)")
    p.add_argument("--tol", type=float, default=1e-6, help="MCP natural-residual tolerance")
    p.add_argument("--time-limit", type=float, default=1.0, help="seconds per solve")
    args = p.parse_args(argv)
    n = 30 if args.quick else args.instances
    if n < 1:
        raise SystemExit("--instances must be positive")
    certify = not args.quick

    track = make_track("L")
    built = time.perf_counter()
    game = RacingGame(track)
    built = time.perf_counter() - built
    compile_wait = time.perf_counter()
    compiled = game.wait_compiled()
    compile_wait = time.perf_counter() - compile_wait
    linearized = RacingGame(track, config=GameConfig(collision="linearized"))
    linearized.wait_compiled()
    vm_game = RacingGame(track, jit=False)
    rng = np.random.default_rng(args.seed)
    factors = game.alpha_factors("car_1", args.alpha)
    opts = dict(factors=factors, tol=args.tol, time_limit=args.time_limit)
    rows = {"cold": [], "warm": [], "warm, cold retry": [], "warm, real-time": [], "warm, CasADi VM": [],
            "MCP alone (lane-keeping start)": [], "cold, linearized rows": [], "warm, linearized rows": []}
    failures = []
    overlapping = other_equilibrium = 0
    for i in tqdm(range(n), desc="racing solver bench"):
        start = sample_reliability_start(track, rng)
        while np.hypot(*(start["car_0"][4:6] - start["car_1"][4:6])) < game.d_safe:
            overlapping += 1
            start = sample_reliability_start(track, rng)
        cold, wall, cpu = _timed(game.solve, start, **opts)
        rows["cold"].append(_record(cold, wall, cpu, _certified(game, cold, certify)))
        lane, wall, cpu = _timed(lambda: game.solve(start, initial_guess=game.lane_keeping_start(start), **opts))
        rows["MCP alone (lane-keeping start)"].append(_record(lane, wall, cpu))
        if not lane.converged:
            failures.append((i, "lane-keeping", lane.status, lane.residual))
        if not cold.converged:
            failures.append((i, "cold", cold.status, cold.residual))
            continue
        nxt = {c: game.cars[c].vehicle.step(start[c], cold.inputs[c][0]) for c in game.players}
        warm, wall, cpu = _timed(lambda: game.solve(nxt, initial_guess=game.shift(cold, nxt), **opts))
        rows["warm"].append(_record(warm, wall, cpu, _certified(game, warm, certify)))
        retry, spent = warm, np.array([warm.solve_time, wall, cpu])
        if not warm.converged:
            failures.append((i, "warm", warm.status, warm.residual))
            retry, wall, cpu = _timed(game.solve, nxt, **opts)
            spent += [retry.solve_time, wall, cpu]
        rows["warm, cold retry"].append((retry.converged, *spent, None, retry.iterations))
        fast, wall, cpu = _timed(lambda: game.warm_solve(nxt, game.shift(cold, nxt), factors=factors,
                                                         tol=args.tol, time_limit=args.time_limit))
        rows["warm, real-time"].append(_record(fast, wall, cpu, _certified(game, fast, certify)))
        if fast.converged and warm.converged and not np.allclose(game.gnep.pack_x(fast.solution.x),
                                                                 game.gnep.pack_x(warm.solution.x), atol=1e-4):
            other_equilibrium += 1
        vm, wall, cpu = _timed(lambda: vm_game.solve(nxt, initial_guess=vm_game.shift(cold, nxt), **opts))
        rows["warm, CasADi VM"].append(_record(vm, wall, cpu))
        lin_cold, wall, cpu = _timed(linearized.solve, start, **opts)
        rows["cold, linearized rows"].append(_record(lin_cold, wall, cpu, _certified(linearized, lin_cold, certify)))
        if not lin_cold.converged:
            failures.append((i, "cold, lin.", lin_cold.status, lin_cold.residual))
            continue
        lin_next = {c: game.cars[c].vehicle.step(start[c], lin_cold.inputs[c][0]) for c in game.players}
        lin, wall, cpu = _timed(lambda: linearized.solve(lin_next, initial_guess=linearized.shift(lin_cold, lin_next),
                                                         **opts))
        rows["warm, linearized rows"].append(_record(lin, wall, cpu, _certified(linearized, lin, certify)))
        if not lin.converged:
            failures.append((i, "warm, lin.", lin.status, lin.residual))

    base = np.median([r[1] for r in rows["MCP alone (lane-keeping start)"]]) * 1e3
    print(f"\nRacing game on track L: two cars, N = {game.horizon}, {game.mcp.n} MCP variables, "
          f"alpha = {args.alpha}, tol = {args.tol:g}, seed {args.seed}; game built in {built:.1f} s, "
          f"{'compiled to C' if compiled else 'NOT compiled (CasADi VM)'} after {compile_wait:.0f} s more; "
          f"{overlapping} starts with centres closer than d_safe = {game.d_safe} m resampled\n")
    print("| start | instances | solved | median ms | p95 ms | max ms | call median ms | call median CPU ms "
          "| call p95 CPU ms | median iterations | certified | median / MCP alone |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, rec in rows.items():
        if rec:
            print(_row(name, rec, base))
    print(f"\nwarm, real-time vs warm: {other_equilibrium} instances solved by both ended on another "
          "equilibrium (primal max difference > 1e-4)")
    if failures:
        print("\nfailures (instance, start, status, residual):")
        for f in failures[:20]:
            print(f"  {f[0]:4d} {f[1]:13s} {f[2]:15s} {f[3]:.2e}")
        if len(failures) > 20:
            print(f"  ... {len(failures) - 20} more")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
