"""The one numba decorator of the project, and thread control.

Every kernel is compiled through :func:`kernel` so the project-wide defaults
(``nopython``, ``cache``, ``nogil``) live in one place.  ``nogil`` matters: the
propagation stage decompresses the next visibility chunk in a thread while the
kernel gathers over the current one.
"""

import numba
import numpy as np


def kernel(*args, parallel=False, inline="never"):
    """Compile a function with the project defaults.

    Usable bare (``@kernel``) or with options (``@kernel(parallel=True)``).
    """
    options = dict(cache=True, nogil=True, parallel=parallel, inline=inline)
    if args and callable(args[0]):
        return numba.njit(**options)(args[0])
    return numba.njit(**options)


@kernel(inline="always")
def index(i):
    """``i`` (known >= 0) as an unsigned array index.

    Numba adds a negative-index fix-up (``i + len`` when ``i < 0``) to every
    access with a signed index.  In the loops that run once per visibility
    entry that fix-up is a measurable share of the work, so their hot
    accesses go through this, for the very same entries and B (``python -m
    bench.trace JOBDIR`` and ``python -m bench.gather JOBDIR`` time those
    loops).  Only as an index: uint64 mixed with int64 in arithmetic gives
    float64 in numba.
    """
    return np.uint64(i)


def set_threads(n):
    """Limit numba's thread pool of this process to ``n`` threads.

    Dask workers set ``OMP_NUM_THREADS=1`` but numba ignores it and starts one
    thread per core in every worker; two workers on two cores would then run
    four threads.  Returns the count actually set.
    """
    n = max(1, min(int(n), numba.config.NUMBA_NUM_THREADS))
    numba.set_num_threads(n)
    return n
