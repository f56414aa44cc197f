"""Run the Monte Carlo races on a Ray cluster (``pip install 'gne-racing[ray]'``).

Each Ray actor holds one :class:`PairRacer` (its env and compiled agents), like a local worker
process does; starts are dealt to the actors round-robin and results come back in start order,
so the same seed gives the same results as the local backend. ``ray.init`` connects to a running
cluster when ``RAY_ADDRESS`` is set, else starts a local one with ``workers`` CPUs.
"""
from __future__ import annotations

import logging
import os


def race_pairs_on_ray(config, jobs, workers: int):
    """Yield the race records of ``jobs`` (``(index, start)`` pairs) in order."""
    try:
        import ray
    except ImportError as exc:
        raise ValueError("the ray backend needs Ray: pip install 'gne-racing[ray]'") from exc
    from .montecarlo import PairRacer

    started_here = not ray.is_initialized()
    if started_here:
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no telemetry from a local cluster
        ray.init(num_cpus=max(1, workers), include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
    try:
        actor_class = ray.remote(num_cpus=1)(PairRacer)
        actors = [actor_class.remote(config) for _ in range(max(1, workers))]
        pending = [actors[k % len(actors)].race.remote(*job) for k, job in enumerate(jobs)]
        for ref in pending:
            yield ray.get(ref)
    finally:
        if started_here:
            ray.shutdown()
