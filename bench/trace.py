"""Where a parallel-lines visibility task spends its time, part by part, on one thread.

Takes a finished parallel-lines job (its inputs: voxels, octree, directions)
and runs the kernels of a parallel-lines visibility task on shards of the
store's pairs per shard (or ``--pairs``), three for each dominant axis (at
10%, 50% and 90% of that axis's pairs), without writing anything:
``trace_pairs`` (linking and resolving) and ``voxel_major`` (rows and
back-hit weights).  The first shard only warms the kernels up.  To compare
two versions of the code, run each version's own copy of this bench with
``PYTHONPATH`` set to its ``git worktree``, in turns::

    python -m bench.trace JOBDIR [--threads 1] [--rounds 1] [--pairs 0] [--write-docs]

Prints seconds and nanoseconds per entry (times threads: CPU) of each part.
"""

import os
import platform
import time

import click
import numpy as np
import zarr

from bench.report import Transcript, command_line, fenced, write_docs
from pipeline import schema
from pipeline.stages.parallel import PARALLEL
from pipeline.stages.visibility import task_inputs
from workers import jit, parallel_lines as pl
from workers.bundles import DirectionPairs, VoxelSet


@click.command()
@click.argument("job_dir", type=click.Path(exists=True, file_okay=False))
@click.option("--threads", default=1, show_default=True, help="numba threads of the kernels")
@click.option("--rounds", default=1, show_default=True, help="times over the 9 shards")
@click.option("--pairs", "shard_pairs", default=0, show_default=True,
              help="direction pairs a shard; 0: the store's pairs_per_shard")
@click.option("--write-docs", "write_docs_too", is_flag=True, help="also write the table into docs/benchmarks.md (bench.report)")
def main(job_dir, threads, rounds, shard_pairs, write_docs_too):
    threads = jit.set_threads(threads)
    store = os.path.join(job_dir, "store.zarr")
    group = zarr.open_group(store, mode="r")
    if schema.VISIBILITY_LINES.name not in group:
        raise click.UsageError(f"{job_dir}: not a parallel-lines job")
    key = group[schema.VISIBILITY_LINES.name].attrs["key"]
    width = shard_pairs or int(group[schema.VISIBILITY_LINES.name].attrs["pairs_per_shard"])
    nb, dims, ijk, nq, crease, offsets, pairs, layout, solid = task_inputs(PARALLEL, store, key)
    axis = np.array([pl.line_frame(*offsets[pairs[j, 0]].astype(np.int64))[0] for j in range(len(pairs))])
    shards = []
    for a in range(3):
        js = np.flatnonzero(axis == a)
        if len(js) > width + 3:
            shards += [int(js[int(q * (len(js) - width - 3))]) for q in (0.1, 0.5, 0.9)]
    print(f"machine: {platform.processor() or platform.machine()}, {len(os.sched_getaffinity(0))} cores, "
          f"python {platform.python_version()}; {threads} thread(s)")
    about = (f"Job `{job_dir}`: N = {len(ijk):,}, {len(pairs)} pairs; {len(shards)} shards of {width} pairs, "
             f"3 per dominant axis, {rounds} round(s), {threads} thread(s).")
    print(about)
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
    say = Transcript()
    say(f"{'part':<18} {'s':>8} {'ns / entry (CPU)':>17}")
    for name, v in t.items():
        say(f"{name:<18} {v:8.3f} {v / entries * 1e9 * threads:17.1f}")
    whole = sum(t.values())
    say(f"{'all':<18} {whole:8.3f} {whole / entries * 1e9 * threads:17.1f}   ({entries:,} entries)")
    if write_docs_too:
        write_docs("trace", f"{about}\n\n" + fenced(say.text()), command_line(),
                   title="Where a parallel-lines visibility task spends its time")


if __name__ == "__main__":
    main()
