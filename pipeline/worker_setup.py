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
"""

import signal
import sys


def dask_setup(worker):
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread of the process: nothing to do
        pass
    if "numba" in sys.modules:
        from numba.core import config
        from numba.np.ufunc import parallel

        if not parallel._is_initialized:
            config.reload_config()
