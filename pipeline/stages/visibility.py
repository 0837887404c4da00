"""Stage 2, visibility: I(x, v) for every voxel x and direction v, one dask task per shard, into the store.

Two methods trace it, behind one interface: the walk (``pipeline.stages.
walk``: one integer line per voxel and direction, ``visibility/hits``) and
the parallel lines (``pipeline.stages.parallel``: families of parallel
lines per direction pair, ``visibility/lines``).  This module is what they
share: the stage (reuse, resume, the shards' dask tasks), the task body
around each method's trace, the workers' input loader, and the buried test
over the shards' back-hit weights.  A method object provides:

``name``, ``version``
    the ``[visibility] method`` it implements, and the version of its rules
    (part of the store's key).
``main``, ``arrays``
    its main array (the one the sweeps stream) and all the arrays of its store.
``check(vox)``
    raise if the method cannot take the scene.
``plan(spec, vox, key, offsets, existing, workers)``
    a :class:`ShardPlan` for the config ``spec``, given the method's
    existing main array ``main`` (or None) and the cluster's worker count
    (``pipeline.shards``).
``create(group, plan, spec, key, vox, offsets)``
    create the method's empty arrays.
``summary(plan, spec, vox, offsets)``
    the stage's log line.
``prepare(inputs, group)``
    the worker-side inputs, from the common :class:`TaskInputs`.
``trace(store_path, key, shard, args, inputs, threads)``
    the task body: trace one shard, write and fsync its chunks; returns the
    marker's info, with ``chunks``: the manifest of every chunk it wrote
    (``pipeline.chunks.seal_chunks``).
``open(job, vox, plan)``
    the method's part of :class:`Visibility` and the back-hit weights
    ``(N,) float64`` summed over the shards.
``sweep(job, vox, vis, inputs, method)``
    the propagation's sweep over the store (``pipeline.stages.sweeps``).
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from pipeline import schema, warmup
from pipeline.config import JobConfig
from pipeline.compiling import notice
from pipeline.integrity import check_shard, check_whole_array, checksummed
from pipeline.progress import Progress, say
from pipeline.stages.keys import digest
from pipeline.stages.voxelize import Voxels
from pipeline.stores import (
    JobDir,
    drop_other_visibility_markers,
    drop_shard_marker,
    read_marker,
    remove_path,
    shards_done,
    write_array,
    write_shard_marker,
)
from workers import jit
from workers.buried import buried_voxels
from workers.propagate import weight_scales
from workers.sphere import discrete_sphere


@dataclass(frozen=True)
class Visibility:
    """What the propagation needs to read the visibility store.

    key : the store's content key (:func:`visibility_key`), method : its
    ``[visibility] method``, offsets (D, 3) int32 and solid_angle (D,)
    float64 : the sphere Sigma_R, reused : nothing traced this run,
    shards_total / shards_computed : shards of the store and traced this run,
    buried (N,) int8 : OPEN, or SEALED / PARTIAL for the voxels whose lines
    that meet a surface from behind carry more than half their weight
    (``workers.buried``; also stored as ``visibility/buried``), layout : the
    method's own part (``pipeline.stages.walk.WalkLayout`` or
    ``pipeline.stages.parallel.LinesLayout``), chunks : the shards'
    manifests, ``{array name: {chunk key: (entry, shard)}}``, against which
    the sweeps check every chunk they read (``pipeline.chunks.ChunkSource``),
    unseen (N,) bool : in a job with cameras, the elements that no element
    or camera sees (the outer sides of a closed room): they reflect nothing
    (:func:`unseen_elements`); or None.
    """

    key: str
    method: str
    offsets: np.ndarray
    solid_angle: np.ndarray
    reused: bool
    shards_total: int
    shards_computed: int
    buried: np.ndarray
    layout: Any
    chunks: dict = field(default_factory=dict)
    unseen: Any = None


@dataclass(frozen=True)
class ShardPlan:
    """A method's shards: ``tasks`` ``[(shard, args)]`` for all of them, whether the stored arrays match
    (``matches``: then finished shards are kept), and the method's own figures (``extra``)."""

    tasks: list
    matches: bool
    extra: Any = None

    @property
    def total(self):
        return len(self.tasks)


class TaskInputs(NamedTuple):
    """What every shard task reads from the store, once per worker process."""

    children: np.ndarray  # (nodes, 8) int32 octree
    depth: int
    dims: np.ndarray  # (3,) int64
    ijk: np.ndarray  # (N, 3) int32
    nq: np.ndarray  # (N, 3) int32
    crease: np.ndarray  # (N,) int8
    offsets: np.ndarray  # (D, 3) int32
    solid: np.ndarray  # (D,) float64
    anchor: np.ndarray  # (N, 3) int32
    count: np.ndarray  # (N,) int32
    proxy: np.ndarray  # (N,) int32
    traced: np.ndarray  # (N,) int8
    surface: np.ndarray  # (N,) int32
    elements: bool  # the rows are surface elements (``[voxelization] elements``)


def method_for(name):
    """The visibility method object of ``[visibility] method = name``."""
    from pipeline.stages.parallel import PARALLEL
    from pipeline.stages.walk import WALK

    return {WALK.name: WALK, PARALLEL.name: PARALLEL}[name]


def visibility_key(vox: Voxels, radius: float, method: str = "walk") -> str:
    """Content hash of everything the visibility store depends on: geometry, voxelization, R, method and its version."""
    m = method_for(method)
    return digest(f"{m.name}-{m.version}", vox.ijk, vox.nq, vox.crease, vox.anchor, vox.count, vox.proxy, vox.traced, vox.surface,
                  tuple(vox.grid.dims), float(radius))


def shard_ranges(n, shard_voxels):
    """``[(shard, start, stop)]``: voxels ``0 .. n-1`` in shards of ``shard_voxels``."""
    return [(s, s * shard_voxels, min(n, (s + 1) * shard_voxels)) for s in range(math.ceil(n / shard_voxels))]


def visibility_stage(config: JobConfig, job: JobDir, vox: Voxels, client, verbose=True) -> Visibility:
    """Trace I(x, v) for all voxels with the config's method, one dask task per shard; reuse or resume a store."""
    spec = config.visibility
    method = method_for(spec.method)
    method.check(vox)
    offsets, solid = discrete_sphere(spec.radius)
    key = visibility_key(vox, spec.radius, method.name)
    group = job.open_store()
    workers = len(client.scheduler_info()["workers"])
    plan = method.plan(spec, vox, key, offsets, _existing(group, method), max(workers, 1))
    if not plan.matches:
        drop_other_visibility_markers(job, key)
        remove_path(job.shard_marker_dir(key))
        for array in schema.VISIBILITY_ARRAYS:  # a new store of either method replaces the other's
            if array.name in group:
                del group[array.name]
        write_array(group, schema.DIRECTIONS_OFFSET, offsets)
        write_array(group, schema.DIRECTIONS_SOLID_ANGLE, solid)
        method.create(group, plan, spec, key, vox, offsets)
    else:
        _check_whole_arrays(job, group, method, plan, offsets, solid, verbose)
    chunks, bad = _shard_manifests(job, key, method, shards_done(job, key) if plan.matches else set())
    for shard, reason in sorted(bad.items()):
        job.found_damage(f"visibility shard {shard} of store {key}: {reason}; its marker is dropped and the "
                         "shard traced again", verbose)
        drop_shard_marker(job, key, shard)
    done = shards_done(job, key) if plan.matches else set()
    todo = [(s, args) for s, args in plan.tasks if s not in done]
    if not todo:
        say(f"visibility   reusing store {key}: geometry, voxelization and R unchanged ({plan.total} shards)", verbose)
    else:
        if done:
            say(f"visibility   resuming: {len(done)}/{plan.total} shards already done, {len(todo)} to trace", verbose)
        say(f"{method.summary(plan, spec, vox, offsets)} on {workers} workers", verbose)
        # workers on this machine load the kernels from its cache (a remote cluster's from theirs)
        local = getattr(client, "cluster", None) is not None or _workers_here(client)
        warmup.wait(job, verbose, local=local)
        if local:
            notice("visibility", "walk-elements" if vox.elements else method.name, verbose=verbose)
        run_shards(client, job, method, key, todo, len(done), plan.total, verbose,
                   worker_wait=config.cluster.worker_wait)
        new, bad = _shard_manifests(job, key, method, {s for s, _ in todo})
        if bad:
            shard, reason = min(bad.items())
            raise RuntimeError(f"{job.root}: visibility shard {shard} is damaged just after it was traced ({reason})")
        for array, entries in new.items():
            chunks.setdefault(array, {}).update(entries)
    layout, back = method.open(job, vox, plan)
    unseen = (unseen_elements(job, vox, config.cameras, lambda: method.rows(job, vox, chunks))
              if vox.elements else None)
    return Visibility(key, method.name, offsets, solid, not todo, plan.total, len(todo),
                      _buried(job, vox, offsets, solid, back), layout, chunks, unseen)


def _workers_here(client):
    """Whether every worker of the cluster runs on this machine (a loopback address, or this host's)."""
    import socket

    try:
        hosts = {w.get("host") for w in client.scheduler_info()["workers"].values()}
        here = {"127.0.0.1", "localhost", "::1", socket.gethostname()}
        with contextlib.suppress(OSError):
            here.add(socket.gethostbyname(socket.gethostname()))
        return bool(hosts) and hosts <= here
    except Exception:  # noqa: BLE001 - a cluster that cannot say: not this machine's
        return False


def unseen_elements(job, vox, cameras, rows):
    """``(N,) bool``: the elements that no camera and no element sees, in a job with cameras; else None.

    No element's line meets such an element and no camera ray meets its
    voxel: the outer sides of a closed room, the back of a panel on the
    scene's boundary.  What they reflect reaches no output, so the sweeps
    give them none (their B is their own emission), their light does not
    enter the stopping rule or the extrapolation, and a bright sky on them
    moves nothing inside.  A job without cameras outputs every element's B:
    nothing is left out.  ``rows()`` yields the walk's visibility rows,
    chunk by chunk, checked (``pipeline.stages.walk``).
    """
    if not cameras:
        return None
    from workers.render import camera_rays, element_ids

    seen = np.zeros(vox.n, bool)
    for chunk in rows():
        seen[np.unique(chunk[chunk >= 0])] = True
    for cam in cameras:
        origin, dirs = camera_rays(cam.position, cam.look_at, cam.up, cam.fov, cam.width, cam.height)
        ids = element_ids(vox.children, vox.depth, np.array(vox.grid.dims, np.int64), np.array(vox.grid.origin),
                          vox.grid.h, origin, dirs, vox.count, vox.normal, vox.anchor)
        seen[ids[ids >= 0]] = True
    return ~seen


def _existing(group, method):
    """The method's main array if it is there, readable and checksummed (else the store is traced again)."""
    try:
        arr = group.get(method.main.name)
        if arr is None or not all(checksummed(group[a.name]) for a in method.arrays):
            return None
        return arr
    except Exception:  # noqa: BLE001 - metadata zarr cannot read: nothing of that store is trusted
        return None


def _check_whole_arrays(job, group, method, plan, offsets, solid, verbose):
    """Rewrite the sphere's arrays (and the parallel store's pairs) if damaged: the shards read them."""
    arrays = {schema.DIRECTIONS_OFFSET: offsets, schema.DIRECTIONS_SOLID_ANGLE: solid}
    if schema.VISIBILITY_PAIRS in method.arrays:
        arrays[schema.VISIBILITY_PAIRS] = plan.extra["pairs"]
    for spec, data in arrays.items():
        try:
            problems = check_whole_array(job.store_path, group[spec.name], spec.name)
        except Exception as err:  # noqa: BLE001 - unreadable metadata
            problems = [("-", f"unreadable ({err})")]
        if problems:
            chunk, reason = problems[0]
            job.found_damage(f"{spec.name} chunk {chunk} is damaged ({reason}): written again", verbose)
            write_array(group, spec, data)


def _shard_manifests(job, key, method, shards):
    """The manifests of ``shards`` whose chunks check out, ``{array: {chunk key: (entry, shard)}}``, and
    ``{shard: reason}`` for the others.

    Every chunk is checked for existence and size; those of the small
    arrays that the stage reads at once (everything but the main array,
    which the sweeps check as they read it) for their crc32c too.
    """
    full = {a.name for a in method.arrays if a is not method.main}
    chunks, bad = {}, {}
    for shard in sorted(shards):
        marker = read_marker(job, key, shard)
        reason = check_shard(job.store_path, marker, full, shard)
        if reason:
            bad[shard] = reason
            continue
        for array, entries in marker["chunks"].items():
            mine = chunks.setdefault(array, {})
            for chunk, entry in entries.items():
                mine[chunk] = (entry, shard)
    return chunks, bad


def _buried(job, vox, offsets, solid, back):
    # voxels inside a solid, from the back-hit weights and the raw weight sums
    buried = buried_voxels(back, weight_scales(vox.nq, offsets, solid, False)[1]) if vox.n else np.zeros(0, np.int8)
    write_array(job.open_store(), schema.VISIBILITY_BURIED, buried)
    return buried


def run_shards(client, job, method, key, todo, n_done, total, verbose=True, worker_wait=60.0):
    """Submit ``todo`` ``[(shard, args)]`` as dask tasks of :func:`shard_task`; wait for all, with progress.

    A cluster left without workers for ``worker_wait`` seconds fails the job
    with the resume command (``pipeline.cluster.completed``).
    """
    from pipeline.cluster import completed

    store = str(job.store_path)
    markers = str(job.shard_marker_dir(key))
    bar = Progress("visibility", total, " shards", enabled=verbose)
    bar.done = n_done
    job.set_status(stage="visibility", shards_done=n_done, shards_total=total)
    futures = [
        client.submit(shard_task, method.name, store, markers, key, s, args, pure=False,
                      key=f"{method.task_name}-{key[:8]}-{s}")
        for s, args in todo
    ]
    for fut in completed(client, futures, worker_wait=worker_wait, resume_hint=f"radiosity resume {job.root}"):
        fut.result()  # re-raises a worker's error here
        n_done += 1
        bar.update(1)
        job.set_status(shards_done=n_done)


def shard_task(method_name, store_path, marker_dir, key, shard, args, threads=None):
    """Dask task: trace shard ``shard`` (``args`` from the method's plan), write its chunks, then its marker.

    Returns the marker's small dict (shard, seconds, the method's counts) for progress and timings.
    """
    method = method_for(method_name)
    threads = jit.set_threads(_worker_threads() if threads is None else threads)
    t0 = time.perf_counter()
    info = method.trace(store_path, key, shard, args, task_inputs(method, store_path, key), threads)
    info = {"shard": shard, **info, "seconds": time.perf_counter() - t0}
    # the marker comes last: a shard without one is traced again by a resume
    write_shard_marker(marker_dir, shard, info)
    return info


def open_for_shard(store_path, spec, key, shard):
    """Array ``spec`` of the store, for a shard to write; raises if the store was replaced while it ran."""
    import zarr

    arr = zarr.open_array(store_path, path=spec.name, mode="r+")
    if arr.attrs.get("key") != key:
        raise RuntimeError(f"{store_path}: visibility store was replaced while shard {shard} ran")
    return arr


_TASK_INPUTS: dict = {}


def task_inputs(method, store_path, key):
    """The method's worker-side inputs of store ``key``: read once per process, not once per task."""
    cached = _TASK_INPUTS.get("entry")
    if cached and cached[0] == (method.name, store_path, key):
        return cached[1]
    import zarr

    _TASK_INPUTS.clear()  # one store's inputs at a time
    group = zarr.open_group(store_path, mode="r")
    common = TaskInputs(
        np.asarray(group[schema.OCTREE_CHILDREN.name][...]),
        int(group.attrs["octree_depth"]),
        np.asarray(group.attrs["grid_dims"], np.int64),
        np.asarray(group[schema.VOXELS_IJK.name][...]),
        np.asarray(group[schema.VOXELS_NORMAL_INT.name][...]),
        np.asarray(group[schema.VOXELS_CREASE.name][...]),
        np.asarray(group[schema.DIRECTIONS_OFFSET.name][...]),
        np.asarray(group[schema.DIRECTIONS_SOLID_ANGLE.name][...], np.float64),
        np.asarray(group[schema.ELEMENTS_ANCHOR.name][...]),
        np.asarray(group[schema.ELEMENTS_COUNT.name][...]),
        np.asarray(group[schema.ELEMENTS_PROXY.name][...]),
        np.asarray(group[schema.ELEMENTS_TRACED.name][...]),
        np.asarray(group[schema.ELEMENTS_SURFACE.name][...]),
        bool(group.attrs.get("elements", False)),
    )
    inputs = method.prepare(common, group)
    _TASK_INPUTS["entry"] = ((method.name, store_path, key), inputs)
    return inputs


def _worker_threads():
    try:
        from distributed import get_worker

        return get_worker().state.nthreads
    except (ImportError, ValueError):
        return os.cpu_count()
