"""The dask client: an embedded LocalCluster by default, or an existing scheduler.

With a LocalCluster every worker is a process with one dask thread and one
numba thread, one worker per core: dask workers get ``OMP_NUM_THREADS=1`` but
numba would still start a thread per core in every worker and two workers
would run four threads on two cores.  With an existing scheduler the workers
are whatever that cluster runs; each visibility task then limits numba to the
dask threads of its worker (see ``pipeline.stages.visibility.shard_task``).

Liveness: the scheduler's address is checked and connected to first, within
``[cluster] connect_timeout`` seconds, so a bad address fails before any
work; while shards are out (:func:`completed`) a cluster without a worker
is reported at once and fails the job after ``[cluster] worker_wait``
seconds, with the resume command, instead of waiting forever.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import sys
import time
import warnings
from pathlib import Path

import dask
from distributed import Client, LocalCluster

from pipeline.errors import UserError

# seconds between looks at the cluster's workers while shards are out
POLL_SECONDS = 1.0


def default_workers():
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def check_workers(workers, where="--workers"):
    """Refuse a worker count below 1 (None and 0, from the config, mean one per core)."""
    if workers is None:
        return
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise UserError(f"{where}: must be an integer >= 1, got {workers!r}")


def security_for(tls_ca_file=None, tls_cert=None, tls_key=None):
    """A ``distributed.security.Security`` for the ``[cluster] tls_*`` files, or None when none is set."""
    if not (tls_ca_file or tls_cert or tls_key):
        return None
    from distributed.security import Security

    kwargs = {"tls_ca_file": tls_ca_file, "tls_client_cert": tls_cert, "tls_client_key": tls_key}
    given = {k: str(v) for k, v in kwargs.items() if v}
    try:
        security = Security(require_encryption=True, **given)
        security.get_connection_args("client")  # loads the files now, not at the first connect
    except (OSError, ValueError) as err:  # ssl.SSLError is an OSError
        files = ", ".join(given.values())
        raise UserError(f"[cluster] tls_ca_file / tls_cert / tls_key ({files}): cannot load: {err}") from None
    return security


def parse_scheduler(address: str) -> tuple[str, str, int | None]:
    """``(scheme, host, port)`` of a scheduler address; raises :class:`UserError` naming it if malformed.

    A bare ``host:port`` is ``tcp://host:port``; the port is None for schemes
    without one (``inproc``).
    """
    from distributed.comm import parse_address, parse_host_port

    try:
        scheme, loc = parse_address(address)
        if scheme not in ("tcp", "tls", "ws", "wss"):
            if scheme not in ("inproc", "ucx"):
                raise ValueError(f"unknown scheme {scheme!r} (tcp, tls, ws, wss, ucx, inproc)")
            return scheme, loc, None
        host, port = parse_host_port(loc)
    except (ValueError, TypeError) as err:
        raise UserError(f"scheduler address {address!r}: {err}; expected tcp://HOST:PORT or tls://HOST:PORT") from None
    if not host or not 0 < int(port) < 65536:
        raise UserError(f"scheduler address {address!r}: needs a host and a port in 1..65535, "
                        "like tcp://HOST:8786")
    return scheme, host, int(port)


def _probe(address, host, port, timeout, plain=True):
    # the host resolved and, for tcp, a plain connect first: an unknown host
    # or a closed port is told in the user's words, and no half-started
    # Client is left to complain on exit.  Not for tls: a connection without
    # a handshake makes the scheduler log a failed one.
    deadline = time.monotonic() + timeout
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as err:
        raise UserError(f"scheduler {address}: cannot resolve host {host!r}: {err.strerror}") from None
    if not plain:
        return
    last = None
    while True:
        for family, kind, proto, _, sockaddr in infos:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            try:
                with socket.socket(family, kind, proto) as sock:
                    sock.settimeout(left)
                    sock.connect(sockaddr)
                return
            except OSError as err:
                last = err
        if time.monotonic() >= deadline:
            break
        time.sleep(min(0.2, max(0.0, deadline - time.monotonic())))  # a scheduler still starting
    reason = "timed out" if isinstance(last, (TimeoutError, socket.timeout)) or last is None else (
        last.strerror or str(last))
    raise UserError(f"cannot connect to the dask scheduler at {address} within {timeout:g} s ({reason}); "
                    "check --scheduler / [cluster] scheduler, or leave it unset for a LocalCluster")


def connect(address: str, *, timeout: float = 5.0, security=None) -> Client:
    """A ``Client`` of the scheduler at ``address``, reached within ``timeout`` seconds, or a one-line :class:`UserError`."""
    scheme, host, port = parse_scheduler(address)
    if scheme == "tls" and security is None:
        raise UserError(f"scheduler {address}: a tls:// scheduler needs [cluster] tls_ca_file, tls_cert and tls_key")
    if port is not None:
        _probe(address, host, port, timeout, plain=scheme == "tcp")
    try:
        return Client(address, timeout=f"{timeout}s", security=security)
    except (OSError, TimeoutError, ValueError, TypeError) as err:
        raise UserError(f"cannot connect to the dask scheduler at {address} within {timeout:g} s: "
                        f"{' '.join(str(err).split())}") from None


def worker_count(client) -> int:
    """Workers the scheduler knows now (a round trip, not the client's cached view)."""
    return len(client.nthreads())


@contextlib.contextmanager
def open_client(workers: int = 0, scheduler: str | None = None, *, connect_timeout: float = 5.0, security=None):
    """Yield a ``distributed.Client``; the LocalCluster (if any) is closed on exit.

    Parameters
    ----------
    workers : number of LocalCluster worker processes, 0 for one per core.
    scheduler : address (``tcp://host:8786``) of a running scheduler; its
        workers must see the job directory at the same path.
    connect_timeout : seconds to reach the scheduler before a :class:`UserError`.
    security : a ``distributed.security.Security`` for a ``tls://`` scheduler
        (:func:`security_for`).
    """
    check_workers(workers, "workers")
    if scheduler:
        client = connect(scheduler, timeout=connect_timeout, security=security)
        try:
            if not worker_count(client):
                warnings.warn(f"no workers connected to {scheduler} yet; the job waits for them while shards are "
                              "to be traced ([cluster] worker_wait)", stacklevel=3)
            yield client
        finally:
            _quiet_close(client)
        return
    with local_cluster(workers) as cluster:
        client = Client(cluster)
        try:
            yield client
        finally:
            _quiet_close(client)


def _quiet_close(client):
    # closing logs "connection closed" noise from distributed's client and
    # comm layers at ERROR while the workers and the scheduler go down
    with _silenced("distributed"):
        client.close()


@contextlib.contextmanager
def _silenced(name, level=logging.CRITICAL):
    logger = logging.getLogger(name)
    old = logger.level
    logger.setLevel(level)
    try:
        yield
    finally:
        logger.setLevel(old)


def completed(client, futures, *, worker_wait: float = 60.0, resume_hint: str = "", poll: float = POLL_SECONDS):
    """Yield ``futures`` as they finish, like ``distributed.as_completed``, but never wait forever for workers.

    While no worker is connected (none came, or all left) it warns at once,
    naming the scheduler, and after ``worker_wait`` seconds without one
    raises a :class:`UserError` with ``resume_hint``.  A future's error is
    raised by the caller's ``fut.result()``.
    """
    from distributed import wait

    pending = set(futures)
    address = client.scheduler.address
    alone_since = None
    while pending:
        try:
            done, pending = wait(pending, timeout=poll, return_when="FIRST_COMPLETED")
        except TimeoutError:
            done = set()
        yield from done
        if not pending:
            return
        if worker_count(client):
            if alone_since is not None:
                warnings.warn(f"workers connected to {address} again", stacklevel=2)
            alone_since = None
            continue
        now = time.monotonic()
        if alone_since is None:
            alone_since = now
            warnings.warn(f"no workers connected to {address}; {len(pending)} shards wait for one, failing after "
                          f"{worker_wait:g} s ([cluster] worker_wait)", stacklevel=2)
        if now - alone_since >= worker_wait:
            client.cancel(list(pending))
            hint = f"; start workers, then {resume_hint}" if resume_hint else ""
            raise UserError(f"no workers connected to {address} for {worker_wait:g} s "
                            f"([cluster] worker_wait); {len(pending)} shards not traced{hint}")


def refuse_unguarded_script():
    """Raise UserError before starting a LocalCluster from a script whose job is not under a ``__main__`` guard.

    dask starts each worker process by importing the script that started the
    cluster, as ``__mp_main__``: a script that calls ``pipeline.run`` at its
    top level would run the job again in every worker, and the workers would
    never come up.  In such a worker the call is refused at once; in the
    script itself, when its source has no ``if __name__ == "__main__":``.
    """
    import multiprocessing

    from pipeline.errors import UserError

    main = sys.modules.get("__main__")
    path = getattr(main, "__file__", None)
    hint = ("dask starts its worker processes by importing the script that started the cluster: put the job "
            'under `if __name__ == "__main__":`')
    if multiprocessing.parent_process() is not None and getattr(main, "__name__", "") == "__mp_main__":
        raise UserError(f"{path}: a dask worker process importing this script reached pipeline.run: {hint}")
    if not path or not str(path).endswith(".py") or getattr(main, "__spec__", None) is not None:
        return  # python -c, an interactive session or a notebook, python -m: nothing is imported again
    try:
        source = Path(path).read_text(errors="replace")
    except OSError:
        return
    if "__main__" not in source:
        raise UserError(f"{path}: starts a LocalCluster with no __main__ guard; {hint}")


@contextlib.contextmanager
def local_cluster(workers: int = 0):
    """Yield the project's LocalCluster (closed on exit): ``workers`` processes (0: one per core),
    one dask thread and one numba thread each."""
    check_workers(workers, "workers")
    refuse_unguarded_script()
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
            # without a dashboard the scheduler still serves HTTP (health
            # checks) on 8787 by default, and a second cluster on the host
            # warns "Port 8787 is already in use": any free port will do
            scheduler_kwargs={"dashboard_address": ":0"},
            silence_logs=logging.ERROR,
            preload=["pipeline.worker_setup"],
        )
        try:
            yield cluster
        finally:
            with _silenced("distributed"):
                cluster.close()
