"""Parallel lines: families of parallel lines per direction pair (``[visibility] method = "parallel"``).

Shards are ranges of direction pairs.  Each task links the voxels of every
line of its pairs' directions (all N voxels: a line crosses the whole
scene) and writes row ``shard`` of ``visibility/lines``, its pairs' rows of
``visibility/line_counts``, its row of ``visibility/line_heads`` and of
``visibility/back_weight``.  The propagation sweeps the shards' chunks in
write order (``pipeline.stages.sweeps.lines_sweep``).  See
``pipeline.stages.visibility`` for the interface.
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple

import numpy as np

from pipeline import schema
from pipeline.chunks import RowChunks, clear_chunks, seal_chunks
from pipeline.shards import pairs_per_shard
from pipeline.stages.sweeps import lines_sweep
from pipeline.stages.visibility import ShardPlan, TaskInputs, open_for_shard
from pipeline.stores import create_back_weight, create_lines, write_array
from workers.bundles import DirectionPairs, Octree, VoxelSet
from workers.parallel_lines import (
    BACK_HIT,
    axis_layouts,
    direction_pairs,
    neighbour_lists,
    trace_pairs,
    voxel_major,
)



class LinesLayout(NamedTuple):
    """The parallel store's part of ``Visibility``.

    pairs : (P, 2) int32 sphere indices, counts : (P, 2) int64 voxels on each
    side of each pair, pairs_per_shard : int, heads : (S, K, 2) int64 where
    each chunk starts, shards : S.
    """

    pairs: np.ndarray
    counts: np.ndarray
    pairs_per_shard: int
    heads: np.ndarray
    shards: int


class LinesInputs(NamedTuple):
    """The parallel pass's worker-side inputs (``prepare``)."""

    neighbours: tuple  # workers.parallel_lines.neighbour_lists
    dims: np.ndarray  # (3,) int64
    ijk: np.ndarray  # (N, 3) int16
    nq: np.ndarray  # (N, 3) int16
    crease: np.ndarray  # (N,) int8
    offsets: np.ndarray  # (D, 3) int32
    pairs: np.ndarray  # (P, 2) int32
    layout: tuple  # workers.parallel_lines.axis_layouts
    solid: np.ndarray  # (D,) float64


def line_chunks(layout: LinesLayout, chunk: int):
    """The parallel store's shards ``[(p0, p1)]`` (pair ranges) and every chunk in write order ``[(shard, k, entries)]``."""
    pps, n_pairs = layout.pairs_per_shard, len(layout.pairs)
    shards = [(s * pps, min(n_pairs, (s + 1) * pps)) for s in range(layout.shards)]
    totals = [int(layout.counts[p0:p1].sum()) for p0, p1 in shards]
    work = [(s, k, min(chunk, totals[s] - k * chunk)) for s in range(len(shards)) for k in range(-(-totals[s] // chunk))]
    return shards, work


class ParallelMethod:
    """The visibility method of ``visibility/lines`` (interface in ``pipeline.stages.visibility``)."""

    name = "parallel"
    # Bump when the parallel pass, its store layout or its own-surface rule
    # changes: stores traced by another version are not reused.
    version = 6
    main = schema.VISIBILITY_LINES
    # the arrays of its store: the shards write their own chunks of all but the pairs
    arrays = (schema.VISIBILITY_LINES, schema.VISIBILITY_LINE_COUNTS, schema.VISIBILITY_LINE_HEADS,
              schema.VISIBILITY_BACK_WEIGHT, schema.VISIBILITY_PAIRS)
    task_name = "lines"

    def check(self, vox):
        if vox.n >= BACK_HIT:
            # the trace flags back hits in a bit of the voxel id
            raise ValueError(f"{vox.n:,} voxels: [visibility] method = \"parallel\" takes fewer than {BACK_HIT:,}; "
                             "lower [voxelization] resolution or use method = \"walk\"")

    def plan(self, spec, vox, key, offsets, existing, workers=1):
        pairs = direction_pairs(offsets)
        same = existing is not None and existing.attrs.get("key") == key
        pps = pairs_per_shard(spec, vox.n, len(pairs), workers, existing.attrs.get("pairs_per_shard") if same else None)
        n_shards = math.ceil(len(pairs) / pps) if len(pairs) else 0
        width = pps * max(vox.n, 1)  # a pair has at most one entry per voxel
        matches = (
            same
            and existing.shape == (n_shards, width)
            and existing.attrs.get("pairs_per_shard") == pps
            and existing.chunks[1] == min(spec.chunk_entries, width)
        )
        tasks = [(s, (s * pps, min(len(pairs), (s + 1) * pps))) for s in range(n_shards)]
        return ShardPlan(tasks, matches, {"pairs": pairs, "pairs_per_shard": pps, "width": width})

    def create(self, group, plan, spec, key, vox, offsets):
        pairs, pps = plan.extra["pairs"], plan.extra["pairs_per_shard"]
        write_array(group, schema.VISIBILITY_PAIRS, pairs)
        create_lines(group, plan.total, plan.extra["width"], pps, len(pairs), spec.chunk_entries, key,
                     {"radius": spec.radius, "directions": int(len(offsets)), "version": f"{self.name}-{self.version}"})
        create_back_weight(group, plan.total, vox.n, max(vox.n, 1), key)

    def summary(self, plan, spec, vox, offsets):
        return (f"visibility   parallel lines: N={vox.n} voxels, |Sigma_R|={len(offsets)} (R={spec.radius}), "
                f"{len(plan.extra['pairs'])} direction pairs, {plan.total} shards of {plan.extra['pairs_per_shard']} pairs")

    def prepare(self, inputs: TaskInputs, group):
        t = inputs
        pairs = np.asarray(group[schema.VISIBILITY_PAIRS.name][...])
        # The pass streams ijk and nq once per direction pair: int16 copies (grid
        # and normal scale both fit) halve that memory traffic, and the pass is
        # memory-bound at the paper's scale.
        # The config bounds the resolution (4096), so every grid fits; the
        # kernel is compiled for int16 only.
        if int(t.dims.max()) >= 2**15:
            raise ValueError(f"grid {t.dims.tolist()} is too large for the parallel lines' int16 coordinates")
        return LinesInputs(neighbour_lists(Octree(t.children, t.depth, t.dims), VoxelSet(t.ijk, t.nq, t.crease)), t.dims,
                           t.ijk.astype(np.int16), t.nq.astype(np.int16), t.crease, t.offsets, pairs,
                           axis_layouts(t.ijk, t.dims), t.solid)

    def trace(self, store_path, key, shard, args, inputs: LinesInputs, threads):
        p0, p1 = args
        t = inputs
        t0 = time.perf_counter()
        directions = DirectionPairs(t.offsets, t.pairs)
        entries, counts = trace_pairs(t.neighbours, t.dims, VoxelSet(t.ijk, t.nq, t.crease), directions, p0, p1,
                                      t.layout, threads)
        lines = open_for_shard(store_path, schema.VISIBILITY_LINES, key, shard)
        chunk = lines.chunks[1]
        rows, heads, back = voxel_major(entries, t.nq, directions, p0, p1, chunk, threads, t.solid)
        del entries
        total = len(rows)
        t1 = time.perf_counter()
        count_arr = open_for_shard(store_path, schema.VISIBILITY_LINE_COUNTS, key, shard)
        written = (
            (schema.VISIBILITY_LINES, [(shard, k) for k in range(-(-total // chunk))]),
            (schema.VISIBILITY_LINE_COUNTS, [(p0 // count_arr.chunks[0], 0)]),
            (schema.VISIBILITY_LINE_HEADS, [(shard, 0, 0)]),
            (schema.VISIBILITY_BACK_WEIGHT, [(shard, 0)]),
        )
        for spec, indices in written:
            clear_chunks(store_path, spec, indices)
        lines[shard, :total] = rows
        count_arr[p0:p1] = counts
        open_for_shard(store_path, schema.VISIBILITY_LINE_HEADS, key, shard)[shard, : len(heads)] = heads
        open_for_shard(store_path, schema.VISIBILITY_BACK_WEIGHT, key, shard)[shard, : len(back)] = back
        chunks = {spec.name: seal_chunks(store_path, spec, indices) for spec, indices in written}
        return {"pairs": p1 - p0, "entries": total, "trace_seconds": t1 - t0, "chunks": chunks}

    def open(self, job, vox, plan):
        group = job.open_store()
        counts = np.asarray(group[schema.VISIBILITY_LINE_COUNTS.name][...], np.int64)
        heads = np.asarray(group[schema.VISIBILITY_LINE_HEADS.name][...], np.int64)
        back_arr = group[schema.VISIBILITY_BACK_WEIGHT.name]
        back = np.zeros(vox.n)
        # S x N floats would not fit at scale: 16 shards' rows at a time (zarr
        # decodes a block's chunks side by side), added one by one in shard
        # order, so the sum is the same float for float
        for s0 in range(0, plan.total, 16):
            for row in back_arr[s0 : s0 + 16, : vox.n]:
                back += row
        layout = LinesLayout(plan.extra["pairs"], counts, plan.extra["pairs_per_shard"], heads, plan.total)
        return layout, back

    def sweep(self, job, vox, vis, inputs, method):
        layout = vis.layout
        lines = job.open_store()[schema.VISIBILITY_LINES.name]
        shards, work = line_chunks(layout, lines.chunks[1])
        reader = RowChunks(lines, job.store_path, schema.VISIBILITY_LINES, work, vis.chunks[schema.VISIBILITY_LINES.name])
        what = f"{len(shards)} shards of {layout.pairs_per_shard} direction pairs ({len(work)} chunks)"
        return lines_sweep(reader, shards, layout.pairs, layout.heads, inputs), what


PARALLEL = ParallelMethod()
