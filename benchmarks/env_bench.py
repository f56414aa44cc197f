"""Env speed: steps per second of the racing ParallelEnv, two cars, random actions, no rendering.

Baselines measured in the same run on the same model (track, dt = 0.1 s, 10 RK4 sub-steps):
  * ``numpy RK4``: the bare RK4 of ``vehicle_derivative`` on numpy arrays, both cars in one
    (2, 6) array -- the plain-numpy way to simulate the model;
  * ``compiled step``: ``Vehicle.step_batch``, the CasADi SX RK4 the env runs on.
Each row is the median over ``--repeats`` runs of ``--steps`` steps. The env loop resets
on termination (the reset time is included) and feeds actions sampled beforehand from the
action spaces. Target: >= 5,000 env steps/s on one core.

    .venv/bin/python benchmarks/env_bench.py [--track L] [--steps 3000] [--repeats 7]
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from gne_racing_env import parallel_env
from gne_racing_env.racing.vehicle import rk4

TARGET_STEPS_PER_S = 5000.0


def median_seconds_per_step(run, steps: int, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run(steps)
        times.append((time.perf_counter() - t0) / steps)
    return statistics.median(times)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--track", default="L")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args(argv)

    env = parallel_env(track=args.track, n_cars=2, max_steps=10**9)
    env.reset(seed=0)
    vehicle, _ = env._groups[0]
    x0 = np.array([s for s in env.states.values()])
    rng = np.random.default_rng(0)
    for k, agent in enumerate(env.possible_agents):
        env.action_space(agent).seed(k)
    pool = 4096
    sampled = {a: np.array([env.action_space(a).sample() for _ in range(pool)]) for a in env.possible_agents}
    u = rng.uniform([-2.1, -0.436], [2.1, 0.436], (2, 2))
    limits = env._limits

    def numpy_rk4(n):
        x = x0
        for _ in range(n):
            x = rk4(vehicle.derivative, x, u, vehicle.dt, vehicle.substeps)

    def compiled(n):
        x = x0
        for _ in range(n):
            x = vehicle.step_batch(x, u, limits)

    resets = [0]

    def env_steps(n):
        for k in range(n):
            j = k % pool
            env.step({a: sampled[a][j] for a in env.agents})
            if not env.agents:
                env.reset()
                resets[0] += 1

    def env_render(n):
        for k in range(n):
            j = k % pool
            render_env.step({a: sampled[a][j] for a in render_env.agents})
            render_env.render()
            if not render_env.agents:
                render_env.reset()

    render_env = parallel_env(track=args.track, n_cars=2, max_steps=10**9, render_mode="rgb_array")
    render_env.reset(seed=0)
    rows = [
        ("numpy RK4 (2 cars)", median_seconds_per_step(numpy_rk4, max(args.steps // 20, 20), args.repeats)),
        ("compiled step (2 cars)", median_seconds_per_step(compiled, args.steps, args.repeats)),
        ("env.step, random actions", median_seconds_per_step(env_steps, args.steps, args.repeats)),
        ("env.step + rgb_array frame", median_seconds_per_step(env_render, max(args.steps // 10, 50), args.repeats)),
    ]
    base_numpy, base_compiled = rows[0][1], rows[1][1]
    print(f"track {args.track!r}, 2 cars, dt 0.1 s, 10 RK4 sub-steps; median of {args.repeats} repeats")
    print(f"{'what':28s} {'us/step':>10s} {'steps/s':>10s} {'vs numpy RK4':>13s} {'vs compiled':>12s}")
    for name, sec in rows:
        print(f"{name:28s} {sec * 1e6:10.1f} {1 / sec:10.0f} {base_numpy / sec:12.2f}x {base_compiled / sec:11.2f}x")
    env_rate = 1 / rows[2][1]
    steps_per_episode = args.steps * args.repeats / max(resets[0], 1)
    print(f"env resets on termination: {resets[0]} (about {steps_per_episode:.0f} steps per episode)")
    verdict = "meets" if env_rate >= TARGET_STEPS_PER_S else "BELOW"
    print(f"env: {env_rate:.0f} steps/s -> {verdict} the target of {TARGET_STEPS_PER_S:.0f} steps/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
