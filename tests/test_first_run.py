"""A first run: the tasks that keep every worker busy, the notice of a cold compile, the progress lines."""

from __future__ import annotations

import importlib
import io
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest

from pipeline import compiling
from pipeline.config import VisibilitySpec
from pipeline.progress import Phases, Progress
from pipeline.shards import SHARD_ENTRIES, SHARDS_PER_WORKER, WALK_SHARD_VOXELS, pairs_per_shard, shard_voxels


def shards(n_pairs, pps):
    return -(-n_pairs // pps)


@pytest.mark.parametrize("workers", [1, 2, 3, 8])
@pytest.mark.parametrize("n, n_pairs", [(3000, 4597), (20_000, 4597), (500, 40), (10, 7), (155_992, 4597)])
def test_automatic_pairs_give_every_worker_tasks(n, n_pairs, workers):
    pps = pairs_per_shard(VisibilitySpec(), n, n_pairs, workers)
    assert 1 <= pps <= n_pairs
    assert pps * n <= max(SHARD_ENTRIES, n)  # never above the cap of a big job
    # as many tasks a worker as the pairs allow
    assert shards(n_pairs, pps) >= min(n_pairs, SHARDS_PER_WORKER * workers)


def test_a_big_job_keeps_its_shards_of_2_25_entries():
    # the default Cornell box (155,992 voxels, R = 30): 215 pairs a shard, 22 shards, enough for 1 to 5 workers
    for workers in (1, 2, 5):
        assert pairs_per_shard(VisibilitySpec(), 155_992, 4597, workers) == SHARD_ENTRIES // 155_992 == 215
    assert shards(4597, pairs_per_shard(VisibilitySpec(), 155_992, 4597, 8)) >= 32


def test_a_small_job_is_cut_for_its_workers():
    # the small office: one shard made one of two workers idle
    assert pairs_per_shard(VisibilitySpec(), 5000, 4597, 1) == 4597 // SHARDS_PER_WORKER
    assert shards(4597, pairs_per_shard(VisibilitySpec(), 5000, 4597, 2)) >= 2 * SHARDS_PER_WORKER


def test_the_configs_pairs_and_a_stores_own_win():
    spec = VisibilitySpec(pairs_per_shard=7)
    assert pairs_per_shard(spec, 5000, 4597, 2, stored=100) == 7
    assert pairs_per_shard(spec, 5000, 5, 2) == 5  # bounded by the pairs
    auto = VisibilitySpec()
    assert pairs_per_shard(auto, 5000, 4597, 2, stored=4597) == 4597  # a store made with one shard, kept
    assert pairs_per_shard(auto, 5000, 4597, 2, stored=9999) == pairs_per_shard(auto, 5000, 4597, 2)  # not of it


@pytest.mark.parametrize("workers", [1, 2, 8])
@pytest.mark.parametrize("n, chunk", [(14_062, 1024), (3000, 1024), (900, 1024), (1_000_000, 1024), (50_000, 512)])
def test_automatic_walk_shards_are_whole_chunks_for_every_worker(n, chunk, workers):
    spec = VisibilitySpec(chunk_voxels=chunk)
    size = shard_voxels(spec, n, workers)
    rows = min(chunk, n)
    assert size % rows == 0 and rows <= size <= max(WALK_SHARD_VOXELS, rows)
    chunks = -(-n // rows)
    assert -(-n // size) >= min(chunks, SHARDS_PER_WORKER * workers)


def test_walk_shards_of_the_config_and_of_a_store():
    assert shard_voxels(VisibilitySpec(shard_voxels=16384), 3000, 2) == 16384  # one shard, as asked
    assert shard_voxels(VisibilitySpec(), 3000, 2, stored=2048) == 2048  # a store keeps its shards
    assert shard_voxels(VisibilitySpec(shard_voxels=1024), 3000, 2, stored=2048) == 2048
    assert shard_voxels(VisibilitySpec(), 1_000_000, 2) == WALK_SHARD_VOXELS


def test_walk_plan_reuses_the_shards_a_store_was_made_with():
    from pipeline.stages.walk import WALK

    # a store whose row width and chunks match: its recorded shards, or those of the config that made it
    n = 5000
    vox = SimpleNamespace(n=n, nq=np.tile(np.array([[0, 0, 4096]], np.int32), (n, 1)))
    offsets = np.array([[0, 0, 1], [0, 0, -1], [1, 0, 1]], np.int32)
    fresh = WALK.plan(VisibilitySpec(), vox, "k", offsets, None, workers=2)
    width = fresh.extra["width"]
    stored = SimpleNamespace(attrs={"key": "k", "shard_voxels": 3072}, shape=(n, width), chunks=(1024, width))
    old = SimpleNamespace(attrs={"key": "k"}, shape=(n, width), chunks=(1024, width))
    other = SimpleNamespace(attrs={"key": "other", "shard_voxels": 3072}, shape=(n, width), chunks=(1024, width))
    assert fresh.extra["shard_voxels"] == 1024 and fresh.total == 5 and not fresh.matches
    assert WALK.plan(VisibilitySpec(), vox, "k", offsets, stored, workers=2).extra["shard_voxels"] == 3072
    assert WALK.plan(VisibilitySpec(), vox, "k", offsets, old, workers=2).extra["shard_voxels"] == WALK_SHARD_VOXELS
    assert WALK.plan(VisibilitySpec(), vox, "k", offsets, other, workers=8).extra["shard_voxels"] == 1024


def test_the_estimate_takes_the_stages_shards(tmp_path):
    # pipeline.plan sizes a task with the stage's rule: a small job's task is a share of its pairs
    from pipeline import plan as sizing
    from pipeline.config import load_config
    from pathlib import Path

    config = load_config(Path(__file__).resolve().parents[1] / "configs" / "cornell_box" / "cornell_box.toml")
    config = config.replace(voxelization=config.voxelization.__class__(resolution=24),
                            visibility=config.visibility.__class__(radius=12, method="parallel"))
    one, eight = sizing.estimate(config, workers=1), sizing.estimate(config, workers=8)
    c = sizing.CALIBRATION
    task = lambda plan: (plan.peak_by_stage["visibility"] - c["process_bytes"] * (1 + plan.workers)  # noqa: E731
                         - plan.workers * plan.voxels * c["worker_bytes_per_voxel"]) / plan.workers
    pairs = sizing.sphere_size(12)[0] // 2
    for plan in (one, eight):
        want = pairs_per_shard(config.visibility, plan.voxels, pairs, plan.workers) * plan.voxels
        assert task(plan) == pytest.approx(want * c["worker_bytes_per_task_entry"], rel=1e-9)


# ----------------------------------------------------------------------------
# the compile notice


KERNEL_SOURCE = """
from numba import njit


@njit(cache=True)
def twice(x):
    return 2 * x
"""


@pytest.fixture
def kernel_module(tmp_path, monkeypatch):
    # a module of its own, with its cache in its own __pycache__
    path = tmp_path / "firstrun_probe_kernel.py"
    path.write_text(KERNEL_SOURCE)
    monkeypatch.syspath_prepend(str(tmp_path))
    sys.modules.pop("firstrun_probe_kernel", None)
    yield path
    sys.modules.pop("firstrun_probe_kernel", None)


def fresh_dispatcher(module):
    # what another process sees: a dispatcher of the same function that has compiled nothing
    import numba

    return numba.njit(cache=True)(module.twice.py_func)


def test_a_kernel_is_cached_once_compiled_until_its_source_changes(kernel_module):
    module = importlib.import_module("firstrun_probe_kernel")
    assert compiling.cached(module.twice) is False
    assert compiling.cached(fresh_dispatcher(module)) is False
    assert module.twice(21) == 42
    assert compiling.cached(module.twice) is True
    assert compiling.cached(fresh_dispatcher(module)) is True  # from the cache index on disk
    # numba keys its cache on the source file's stamp: an edited file compiles again
    kernel_module.write_text(KERNEL_SOURCE + "# edited\n")
    sys.modules.pop("firstrun_probe_kernel")
    assert compiling.cached(importlib.import_module("firstrun_probe_kernel").twice) is False


def test_the_notice_says_what_compiles_and_about_how_long(kernel_module, monkeypatch, capsys):
    importlib.import_module("firstrun_probe_kernel")
    monkeypatch.setitem(compiling.KERNELS, "probe", ("the probe kernels", (("firstrun_probe_kernel", "twice", 83.0),)))
    assert compiling.notice("visibility", "probe")
    assert capsys.readouterr().out == "visibility   compiling the probe kernels (first run only, about 80 s)\n"
    importlib.import_module("firstrun_probe_kernel").twice(1)
    assert not compiling.notice("visibility", "probe")
    assert capsys.readouterr().out == ""


def test_the_stages_entry_kernels_exist():
    # a renamed kernel would silence the notice: every listed one is a caching numba dispatcher
    for stage, (_, kernels) in compiling.KERNELS.items():
        assert kernels, stage
        for module, name, seconds in kernels:
            dispatcher = getattr(importlib.import_module(module), name)
            assert dispatcher._cache is not None and seconds > 0, (module, name)
            assert compiling.cached(dispatcher) in (True, False), (module, name)


@pytest.mark.slow  # on a cold cache it compiles the line kernels (a minute of CPU); warm, a second
@pytest.mark.parametrize("method", ["parallel", "walk"])
def test_the_warm_up_traces_a_shard_of_a_box_as_a_worker_does(method, tmp_path):
    from pipeline import warmup

    vox = warmup.box_voxels()
    assert vox.n == 56 and (vox.nq != 0).any(axis=1).all() and vox.crease.sum() == 32
    warmup.compile_kernels(method)  # the real task's code: raises if a stage's interface moved under it
    assert compiling.to_compile(method)[1] == 0  # and its kernels are in the cache


def test_a_warm_cache_starts_no_warm_up_and_remote_workers_stop_one(tmp_path, monkeypatch):
    import subprocess

    from pipeline import warmup
    from pipeline.stores import JobDir

    job = JobDir(tmp_path)
    monkeypatch.setattr(compiling, "to_compile", lambda *groups: ("the line kernels", 0.0))
    assert warmup.start(job, "parallel") is None
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    monkeypatch.setitem(warmup._RUNNING, str(job.root), sleeper)
    warmup.wait(job, verbose=False, local=False)  # of no use to another machine's workers
    assert sleeper.wait(timeout=30) != 0 and str(job.root) not in warmup._RUNNING


# ----------------------------------------------------------------------------
# progress lines


class Log(io.StringIO):
    def isatty(self):
        return False


def test_a_short_stage_prints_no_progress_line():
    log = Log()
    bar = Progress("render", 4, " bands", stream=log, delay=60.0)
    for _ in range(4):
        bar.update(1)
    with Phases("voxelize", 3, stream=log, delay=60.0) as phases:
        phases.phase("voxelizing")
    assert log.getvalue() == ""


def test_a_long_phase_shows_its_name_and_time_in_a_log():
    log = Log()
    with Phases("voxelize", 2, stream=log, delay=0.0) as phases:
        phases.phase("voxelizing the triangles")
        assert phases.text(12.3) == "voxelize     1/2 voxelizing the triangles  12s"
        deadline = time.monotonic() + 30
        while not log.getvalue() and time.monotonic() < deadline:
            time.sleep(0.01)
    # a line from the phases' thread, and no other for LOG_EVERY seconds (a log gets no flood)
    assert len(log.getvalue().splitlines()) == 1
    assert log.getvalue().startswith("voxelize     ")


def test_a_sweeps_line_counts_its_chunks():
    with Phases("propagate", stream=Log(), enabled=False, detail=lambda: "sweep    3  7/40 chunks") as phases:
        assert phases.text(4.0) == "propagate    sweep    3  7/40 chunks  4s"
