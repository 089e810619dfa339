"""Run independent jobs (missions of an evaluation grid) serially or on a ``dask.distributed`` cluster.

Results come back in the jobs' order whichever way they ran, so a grid gives the same tables on one worker
or many.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from protocol.errors import ConfigError

T = TypeVar("T")


def fan_out(fn: Callable[..., T], jobs: Sequence[tuple[Any, ...]], workers: int, scheduler: str | None) -> list[T]:
    """``[fn(*job) for job in jobs]``: serially for one worker and no scheduler, else on the dask cluster at
    ``scheduler`` or a ``LocalCluster`` of ``workers`` single-threaded worker processes. The local workers are not
    daemonic, so a job may start processes of its own (a replay runs its AUV halves and LiDAR front end in
    children); the workers of a cluster at ``scheduler`` need the same (``distributed.worker.daemon: false`` in
    their dask config)."""
    if workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    if workers == 1 and scheduler is None:
        return [fn(*job) for job in jobs]
    import dask
    from dask.distributed import Client, LocalCluster

    cluster = None
    if scheduler is None:
        with dask.config.set({"distributed.worker.daemon": False}):
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
    try:
        with Client(scheduler if scheduler is not None else cluster) as client:
            futures = [client.submit(fn, *job, pure=False) for job in jobs]
            return list(client.gather(futures))
    finally:
        if cluster is not None:
            cluster.close()
