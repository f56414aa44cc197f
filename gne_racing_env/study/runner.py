"""One study runner: race a study's jobs on local processes or a Ray cluster.

A study is a *worker class* ``Worker(config)`` -- built once per process from a picklable
config, it holds its env and compiled agents between races -- whose ``race(job)`` returns one
JSON-ready record. :func:`run_jobs` yields the records in job order whatever the backend or
the number of workers (jobs are drawn before any race runs and races are deterministic), with
a progress bar. On Ctrl-C it stops at once: queued races are cancelled, a Ray cluster started
here is shut down, and the caller keeps the records yielded so far (the studies save them).

``backend="ray"`` (``pip install 'gne-racing[ray]'``) runs one actor per worker; ``ray.init``
connects to a running cluster when ``RAY_ADDRESS`` is set, else starts a local one with
``workers`` CPUs.
"""
from __future__ import annotations

import logging
import os
from collections.abc import Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor

from tqdm import tqdm

from ..checks import positive_int

BACKENDS = ("local", "ray")

_WORKER = None
_WORKER_ERROR: Exception | None = None


def _init_worker(worker_class, config) -> None:
    """Build this process's worker; an error is kept and raised by its first race, so that it
    reaches the caller as itself (a pool whose initializer raises only says it broke)."""
    global _WORKER, _WORKER_ERROR
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        _WORKER = worker_class(config)
    except Exception as exc:  # noqa: BLE001 -- re-raised in the parent by _race_in_worker
        _WORKER_ERROR = exc


def _race_in_worker(job):
    if _WORKER_ERROR is not None:
        raise _WORKER_ERROR
    return _WORKER.race(job)


def check_backend(backend: str, workers: int) -> int:
    """``workers`` as a positive int, after checking ``backend`` is one of :data:`BACKENDS`."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; use one of {', '.join(BACKENDS)}")
    return positive_int("workers", workers)


def run_jobs(worker_class, config, jobs: Iterable, workers: int = 1, backend: str = "local",
             progress: bool = True, desc: str = "races", unit: str = "race") -> Iterator[dict]:
    """Yield ``worker_class(config).race(job)`` for every job, in order (module docstring);
    the progress bar counts jobs as ``unit``."""
    workers = check_backend(backend, workers)
    jobs = list(jobs)
    if backend == "ray":
        records = _on_ray(worker_class, config, jobs, workers)
    elif workers == 1:
        worker = worker_class(config)
        records = (worker.race(job) for job in jobs)
    else:
        records = _on_pool(worker_class, config, jobs, workers)
    with tqdm(total=len(jobs), desc=desc, unit=unit, disable=not progress) as bar:
        for record in records:
            bar.update()
            yield record


def _on_pool(worker_class, config, jobs: list, workers: int) -> Iterator[dict]:
    pool = ProcessPoolExecutor(workers, initializer=_init_worker, initargs=(worker_class, config))
    try:
        yield from pool.map(_race_in_worker, jobs)
    finally:  # on Ctrl-C do not wait for the queued races
        pool.shutdown(wait=False, cancel_futures=True)


def _on_ray(worker_class, config, jobs: list, workers: int) -> Iterator[dict]:
    try:
        import ray
    except ImportError as exc:
        raise ValueError("the ray backend needs Ray: pip install 'gne-racing[ray]'") from exc
    started_here = not ray.is_initialized()
    if started_here:
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no telemetry from a local cluster
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
    try:
        actor_class = ray.remote(num_cpus=1)(worker_class)
        actors = [actor_class.remote(config) for _ in range(workers)]
        pending = [actors[k % workers].race.remote(job) for k, job in enumerate(jobs)]
        for ref in pending:
            yield ray.get(ref)
    finally:
        if started_here:
            ray.shutdown()
