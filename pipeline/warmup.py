"""A first run's line kernels, compiled in a process of their own while the driver voxelizes.

On a cold numba cache the LocalCluster's workers spend a minute or more
compiling the visibility kernels before the first shard, while the
voxelization before them compiles its own on one core and leaves the
other idle.  :func:`start` puts that core to work: a subprocess
(``python -m pipeline.warmup METHOD``) traces one shard of a box of 56
voxels through the very code of a worker's task (``shard_task``, so the
kernels get the signatures of the real job's) and writes them to numba's
cache.  :func:`wait`, before the shards go out, waits for it, so that the
workers load the kernels instead of compiling them twice side by side.
Nothing of the job is read or written: the box's store is a temporary
directory.  Only for a job without a scheduler in its config and without
surface elements, whose kernels are not cached (a warm cache starts
nothing); workers on another machine do not wait for it, it is stopped.
``RADIOSITY_WARMUP=0`` in the environment turns it off.
"""

from __future__ import annotations

import atexit
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pipeline.progress import say

# the warm-ups under way in this process, by job directory
_RUNNING: dict = {}


def start(job, method: str, verbose=True):
    """Start compiling ``method``'s worker kernels in a subprocess if they are not cached; returns it or None."""
    from pipeline.compiling import to_compile

    # RADIOSITY_WARMUP=0 turns it off: the test suite deals its compiles to its own processes
    if os.environ.get("RADIOSITY_WARMUP", "1") == "0" or to_compile(method)[1] == 0:
        return None
    root = str(Path(__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([root] + [p for p in [os.environ.get("PYTHONPATH")] if p])}
    proc = subprocess.Popen([sys.executable, "-m", "pipeline.warmup", method], env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _RUNNING[str(job.root)] = proc
    atexit.register(_stop, proc)
    return proc


def wait(job, verbose=True, label="visibility", local=True):
    """Wait for the warm-up of ``job`` (if one runs) to finish compiling; says so if it makes the job wait.

    ``local``: the workers run on this machine and share its cache; otherwise
    the warm-up is of no use to them and is stopped.
    """
    proc = _RUNNING.pop(str(job.root), None)
    if proc is None:
        return
    if not local:
        _stop(proc)
        return
    if proc.poll() is None:
        t0 = time.perf_counter()
        say(f"{label:<12} waiting for the line kernels to finish compiling", verbose)
        proc.wait()
        say(f"{label:<12} compiled, {time.perf_counter() - t0:.0f}s more", verbose)


def _stop(proc):
    # a job that ends before its shards go out leaves no compiler behind (numba's
    # cache files are written whole, under a temporary name, then renamed)
    if proc.poll() is None:
        proc.terminate()


def box_voxels():
    """A ``pipeline.stages.voxelize.Voxels`` of the inside faces of a 4 x 4 x 4 box in a 6^3 grid: 56 voxels."""
    from pipeline.stages.voxelize import Voxels
    from workers.grid import Grid, box_shell
    from workers.lines import quantize_normals
    from workers.octree import build_octree

    size = 4
    ijk, normal, crease = box_shell(size)
    normal = normal.astype(np.float32)
    n, depth = len(ijk), 3
    one = np.ones((1, 3))
    return Voxels(ijk, normal, quantize_normals(normal), crease, np.zeros(n, np.int32), build_octree(ijk, depth), depth,
                  Grid((0.0, 0.0, 0.0), 1.0, (size + 2,) * 3), ("wall",), 0.5 * one, one, np.ones(n),
                  np.zeros((n, 3), np.int32), np.ones(n, np.int32), np.arange(n, dtype=np.int32), np.ones(n, np.int8),
                  np.ones(n, np.int8), np.zeros(n, np.int32), np.zeros(n), object=np.zeros(n, np.int32),
                  object_names=("box",), mesh_area=np.ones((1, 1)), bounds=(np.zeros(3), np.full(3, size + 2.0)))


def compile_kernels(method_name: str):
    """Trace one shard of :func:`box_voxels` with ``method_name``, as a worker's task does, in a temporary store."""
    from pipeline import schema
    from pipeline.config import VisibilitySpec
    from pipeline.stages.visibility import method_for, shard_task, visibility_key
    from pipeline.stages.voxelize import _write
    from pipeline.stores import JobDir, write_array
    from workers.propagate import weight_scales
    from workers.sphere import discrete_sphere

    method = method_for(method_name)
    with tempfile.TemporaryDirectory(prefix="radiosity-warmup-") as folder:
        job = JobDir(folder)
        vox = box_voxels()
        _write(job, vox)
        spec = VisibilitySpec(radius=2.0, method=method_name)
        offsets, solid = discrete_sphere(spec.radius)
        key = visibility_key(vox, spec.radius, method.name)
        plan = method.plan(spec, vox, key, offsets, None, 1)
        group = job.open_store()
        write_array(group, schema.DIRECTIONS_OFFSET, offsets)
        write_array(group, schema.DIRECTIONS_SOLID_ANGLE, solid)
        method.create(group, plan, spec, key, vox, offsets)
        shard, args = plan.tasks[0]
        markers = job.shard_marker_dir(key)
        markers.mkdir(parents=True)
        shard_task(method.name, str(job.store_path), str(markers), key, shard, args, threads=1)
        # and the driver's, for the buried test after the shards
        weight_scales(vox.nq, offsets, solid, False)


if __name__ == "__main__":
    compile_kernels(sys.argv[1])
