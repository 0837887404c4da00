"""Where a parallel-lines visibility task spends its time, part by part, on one thread.

Takes a finished parallel-lines job (its inputs: voxels, octree, directions)
and runs the kernels of ``pipeline.stages.lines_task`` on shards of the
store's pairs per shard (or ``--pairs``: 17 for the figures before 12-18's
second change, whose shards had 17 at the paper's scale), three for each
dominant axis (at 10%, 50% and 90% of that axis's pairs), without writing
anything: ``trace_pairs`` (linking and resolving) and ``voxel_major`` (rows
and back-hit weights).  The first shard only warms the kernels up.  To
compare two versions of the code, run each version's own copy of this
script with ``PYTHONPATH`` set to its ``git worktree``, in turns (before
12-18 it timed a fourth kernel, ``back_weight_lines``, and until 6b69bcb a
``pair_counts`` pass ahead of the trace)::

    python bench/trace.py JOBDIR [--threads 1] [--rounds 1] [--pairs 0]

Prints seconds and nanoseconds per entry (times threads: CPU) of each part.
"""

import os
import platform
import time

import click
import numpy as np
import zarr

from pipeline import stages
from workers import jit, parallel_lines as pl
from workers.bundles import DirectionPairs, VoxelSet


@click.command()
@click.argument("job_dir", type=click.Path(exists=True, file_okay=False))
@click.option("--threads", default=1, show_default=True, help="numba threads of the kernels")
@click.option("--rounds", default=1, show_default=True, help="times over the 9 shards")
@click.option("--pairs", "shard_pairs", default=0, show_default=True,
              help="direction pairs a shard; 0: the store's pairs_per_shard")
def main(job_dir, threads, rounds, shard_pairs):
    threads = jit.set_threads(threads)
    store = os.path.join(job_dir, "store.zarr")
    group = zarr.open_group(store, mode="r")
    if "visibility/lines" not in group:
        raise click.UsageError(f"{job_dir}: not a parallel-lines job")
    key = group["visibility/lines"].attrs["key"]
    width = shard_pairs or int(group["visibility/lines"].attrs["pairs_per_shard"])
    nb, dims, ijk, nq, crease, offsets, pairs, layout, solid = stages._lines_inputs(store, key)
    axis = np.array([pl.line_frame(*offsets[pairs[j, 0]].astype(np.int64))[0] for j in range(len(pairs))])
    shards = []
    for a in range(3):
        js = np.flatnonzero(axis == a)
        if len(js) > width + 3:
            shards += [int(js[int(q * (len(js) - width - 3))]) for q in (0.1, 0.5, 0.9)]
    print(f"machine: {platform.processor() or platform.machine()}, {len(os.sched_getaffinity(0))} cores, "
          f"python {platform.python_version()}; {threads} thread(s)")
    print(f"job {job_dir}: N = {len(ijk):,}, {len(pairs)} pairs; {len(shards)} shards of {width} pairs, "
          f"3 per dominant axis, {rounds} round(s)")
    t = dict.fromkeys(["trace_pairs", "voxel_major"], 0.0)
    entries = 0
    for r in range(rounds + 1):  # round 0 warms up on the first shard only
        for p0 in shards[:1] if r == 0 else shards:
            p1 = p0 + width
            t0 = time.perf_counter()
            streams, counts = pl.trace_pairs(nb, dims, VoxelSet(ijk, nq, crease), DirectionPairs(offsets, pairs), p0, p1,
                                             layout, threads)
            t1 = time.perf_counter()
            pl.voxel_major(streams, nq, DirectionPairs(offsets, pairs), p0, p1, 1 << 22, threads, solid)
            t2 = time.perf_counter()
            if r:
                for name, dt in zip(t, (t1 - t0, t2 - t1)):
                    t[name] += dt
                entries += int(counts.sum())
    print(f"{'part':<18} {'s':>8} {'ns / entry (CPU)':>17}")
    for name, v in t.items():
        print(f"{name:<18} {v:8.3f} {v / entries * 1e9 * threads:17.1f}")
    whole = sum(t.values())
    print(f"{'all':<18} {whole:8.3f} {whole / entries * 1e9 * threads:17.1f}   ({entries:,} entries)")


if __name__ == "__main__":
    main()
