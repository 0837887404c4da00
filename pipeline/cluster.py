"""The dask client: an embedded LocalCluster by default, or an existing scheduler.

With a LocalCluster every worker is a process with one dask thread and one
numba thread, one worker per core: dask workers get ``OMP_NUM_THREADS=1`` but
numba would still start a thread per core in every worker and two workers
would run four threads on two cores.  With an existing scheduler the workers
are whatever that cluster runs; each visibility task then limits numba to the
dask threads of its worker (see ``pipeline.stages.visibility.shard_task``).
"""

from __future__ import annotations

import contextlib
import logging
import os

import dask
from distributed import Client, LocalCluster


def default_workers():
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


@contextlib.contextmanager
def open_client(workers: int = 0, scheduler: str | None = None):
    """Yield a ``distributed.Client``; the LocalCluster (if any) is closed on exit.

    Parameters
    ----------
    workers : number of LocalCluster worker processes, 0 for one per core.
    scheduler : address (``tcp://host:8786``) of a running scheduler; its
        workers must see the job directory at the same path.
    """
    if scheduler:
        client = Client(scheduler, timeout="30s")
        try:
            yield client
        finally:
            client.close()
        return
    with local_cluster(workers) as cluster:
        client = Client(cluster)
        try:
            yield client
        finally:
            client.close()


@contextlib.contextmanager
def local_cluster(workers: int = 0):
    """Yield the project's LocalCluster (closed on exit): ``workers`` processes (0: one per core),
    one dask thread and one numba thread each."""
    n = workers or default_workers()
    env = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    with dask.config.set(
        {
            # "environ", not "pre-spawn-environ": the latter is written into
            # this process's own environment first (dask's defaults put
            # OMP_NUM_THREADS=1 there), and numba here would then refuse to
            # run the propagation on all cores
            "distributed.nanny.pre-spawn-environ": {},
            "distributed.nanny.environ": env,
            "distributed.worker.daemon": True,
            "distributed.admin.system-monitor.gil.enabled": False,
            # a task's memory is a few shards of int32 rows: no spilling games
            "distributed.worker.memory.target": False,
            "distributed.worker.memory.spill": False,
        }
    ):
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.ERROR,
            preload=["pipeline.worker_setup"],
        )
        try:
            yield cluster
        finally:
            cluster.close()
