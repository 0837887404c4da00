"""One LocalCluster for the whole suite.

Most tests run small jobs through :func:`pipeline.run`, and each run would
start and stop its own LocalCluster (about 2 s, plus loading the compiled
kernels into two fresh worker processes).  Here every in-process run without
an explicit scheduler is sent to one cluster started on first use, built by
the same :func:`pipeline.cluster.local_cluster` as a job's own (one worker per
core the process has: the suite's machine has two cores, and a job's answer
does not depend on the worker count).  The CLI tests run ``radiosity`` in subprocesses, which start
their own cluster as a user's job does; tests that pass a scheduler keep it.

The suite runs in pytest-xdist processes (``addopts`` in pyproject.toml).  On a
fresh clone most of its time is numba compiling kernels, so the files that
compile the same kernels form one ``xdist_group`` (one process compiles them;
the other loads nothing it did not need), and the group that compiles the
parallel-lines kernel, the longest, is dealt first (the order: ``_deal_rank``).  Each process's numba
kernels get its share of the cores, so that one process's parallel kernels
do not slow the other's compile.
"""

import contextlib
import os
from pathlib import Path

import pytest

# The suite deals the kernels' compiles to its own processes (COMPILE_GROUPS); a
# first run's warm-up (pipeline.warmup) in every one of them would compile the line
# kernels again beside them, on the same two cores.
os.environ.setdefault("RADIOSITY_WARMUP", "0")

import pipeline.job
from pipeline import cluster as cluster_module

def _share_the_cores():
    # under pytest-xdist: numba threads of this process = cores / processes
    processes = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if processes > 1:
        from workers import jit

        jit.set_threads(max(1, cluster_module.default_workers() // processes))


_share_the_cores()

_shared = {}
_stack = contextlib.ExitStack()


@contextlib.contextmanager
def _shared_client(workers=0, scheduler=None, **options):
    if scheduler:
        with cluster_module.open_client(workers, scheduler, **options) as client:
            yield client
        return
    cluster_module.check_workers(workers, "workers")
    if "address" not in _shared:
        # two workers, or one a process under pytest-xdist: one per core in all
        workers = max(1, 2 // int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
        _shared["address"] = _stack.enter_context(cluster_module.local_cluster(workers)).scheduler_address
    with cluster_module.open_client(0, _shared["address"], **options) as client:
        yield client


@pytest.fixture(autouse=True, scope="session")
def shared_cluster():
    original = pipeline.job.open_client
    pipeline.job.open_client = _shared_client
    try:
        yield
    finally:
        pipeline.job.open_client = original
        _stack.close()


# test files that compile the same kernels, by group; the first group is dealt first
COMPILE_GROUPS = {
    "test_parallel_lines.py": "parallel_lines",
    "test_reference.py": "reference",  # its module fixture runs the default Cornell job once
    "test_voxelize.py": "voxelize",
    "test_stages.py": "voxelize",
    "test_plan.py": "voxelize",
    "test_render.py": "render",
    "test_scenarios.py": "render",  # its jobs render and probe: the render module compiles once
    "test_direct.py": "render",  # the direct light walks rays with the sensors' kernels
    "test_propagate.py": "propagate",
    "test_lines.py": "walk",
    "test_seams.py": "elements",  # the surface elements' kernels compile once
    "test_outputs.py": "elements",  # its jobs trace surface elements; the sensors' kernels compile once
    "test_sky.py": "elements",
}
_FIRST = "parallel_lines"
# the first test of that group: a quick one that compiles trace_pairs, so the
# compile is under way from the start and soon in the cache for the others
_FIRST_TEST = "test_closed_box_has_no_leaks"


def _deal_rank(item):
    """Where a test's unit goes in the deal (stable sort: file order otherwise).

    One process takes the parallel-lines group first and compiles
    ``trace_pairs`` (the longest compile) in-process; the other starts on
    the analytic cases of the walk, which need no trace_pairs, then the
    reference group (the longest unit, whose default job is parallel
    lines).  A job with parallel lines that started before the compile was
    in the cache would compile it again in its dask worker, beside the first.
    """
    name = Path(str(item.fspath)).name
    group = COMPILE_GROUPS.get(name)
    if group == _FIRST:
        return 0, item.originalname != _FIRST_TEST
    if name == "test_analytic.py" and "parallel" not in item.name:
        return 1, False
    if group == "reference":
        return 2, False
    return 3, False


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    # ``tryfirst``: before pytest-xdist's own hook reads the groups
    for item in items:
        group = COMPILE_GROUPS.get(Path(str(item.fspath)).name)
        if group and not item.get_closest_marker("xdist_group"):
            item.add_marker(pytest.mark.xdist_group(group))
    items.sort(key=_deal_rank)
