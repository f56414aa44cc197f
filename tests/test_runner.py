"""The study runner: records in job order on a process pool, and a worker that cannot be
built reaches the caller as its own error (not a broken pool)."""
import pytest

from gne_racing_env.study.runner import run_jobs


class Square:
    """A worker whose race squares the job (and says which config it was built from)."""

    def __init__(self, config):
        self.offset = config

    def race(self, job):
        return {"job": job, "value": job * job + self.offset}


class Unbuildable:
    def __init__(self, config):
        raise ValueError(f"bad config {config!r}")

    def race(self, job):  # pragma: no cover - never built
        return {}


@pytest.mark.parametrize("workers", [1, 2])
def test_records_come_in_job_order(workers):
    records = list(run_jobs(Square, 10, range(7), workers=workers, progress=False))
    assert [r["job"] for r in records] == list(range(7))
    assert [r["value"] for r in records] == [j * j + 10 for j in range(7)]


@pytest.mark.parametrize("workers", [1, 2])
def test_a_worker_that_cannot_be_built_raises_its_own_error(workers):
    with pytest.raises(ValueError, match="bad config 'x'"):
        list(run_jobs(Unbuildable, "x", range(3), workers=workers, progress=False))


def test_unknown_backend_and_bad_worker_count():
    with pytest.raises(ValueError, match="unknown backend"):
        list(run_jobs(Square, 0, [1], backend="slurm"))
    with pytest.raises(ValueError, match="workers"):
        list(run_jobs(Square, 0, [1], workers=0))
