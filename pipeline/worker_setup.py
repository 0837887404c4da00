"""Preloaded into every LocalCluster worker process (``dask_setup`` is dask's preload hook).

Ctrl-C reaches the whole process group.  The driver shuts the cluster down
in order; workers that also react to SIGINT only print tracebacks while the
driver's shutdown stops them anyway.

A script that imports numba at its top level (``import workers.lines``, or
anything that does) has it imported in every worker too, since a spawned
process imports the main module again, and that happens before the nanny's
environment (``NUMBA_NUM_THREADS=1``) is in place.  numba's config then holds
the core count while the environment says 1, and the first kernel the
worker compiles (a cold cache) re-reads the environment and stops the task:
"Cannot set NUMBA_NUM_THREADS to a different value once the threads have
been launched".  So the config is read again here, before any task runs.

Two of distributed's worker log records only repeat, as a traceback on the
console, what the driver reports in one line: "Compute Failed" (the task's
error reaches the driver, which prints it; ``--debug`` prints its traceback
there) and a heartbeat that failed because the scheduler is closing.  They
are dropped unless ``RADIOSITY_DEBUG`` is set.
"""

import logging
import os
import signal
import sys

QUIET_MESSAGES = ("Compute Failed", "Failed to communicate with scheduler during heartbeat")


class _DropRepeats(logging.Filter):
    def filter(self, record):
        return not str(record.msg).startswith(QUIET_MESSAGES)


def quiet_worker_logs():
    """Install the filter on distributed's worker logger (idempotent)."""
    if os.environ.get("RADIOSITY_DEBUG", "").strip().lower() in ("1", "true", "yes", "on"):
        return
    logger = logging.getLogger("distributed.worker")
    if not any(isinstance(f, _DropRepeats) for f in logger.filters):
        logger.addFilter(_DropRepeats())


def dask_setup(worker):
    quiet_worker_logs()
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread of the process: nothing to do
        pass
    if "numba" in sys.modules:
        from numba.core import config
        from numba.np.ufunc import parallel

        if not parallel._is_initialized:
            config.reload_config()
