"""The walk: one integer line through the octree per surface element and front direction (``[visibility] method = "walk"``).

With ``[voxelization] elements`` the lines start at each element's anchor
and meet the element that faces them (``workers.element_lines``); without,
one element a voxel and the paper's lines from its centre
(``workers.lines``).  Shards are ranges of elements; each writes its rows of ``visibility/hits``
(N, W) and its elements' back-hit weights, row 0 of
``visibility/back_weight`` (all 0 with ``[voxelization] elements``: a line
meets only an element that faces it).
The propagation sweeps the rows chunk by chunk (``pipeline.stages.sweeps.
rows_sweep``).  See ``pipeline.stages.visibility`` for the interface.
"""

from __future__ import annotations

import math
import types
from typing import NamedTuple

import numpy as np

from pipeline import schema
from pipeline.chunks import ChunkSource, blosc_for, chunk_range, clear_chunks, read_rows_chunk, seal_chunks
from pipeline.shards import WALK_SHARD_VOXELS, shard_voxels
from pipeline.stages.sweeps import rows_sweep
from pipeline.stages.visibility import ShardPlan, open_for_shard, shard_ranges
from pipeline.stores import create_back_weight, create_visibility
from workers.buried import back_weight_rows
from workers.bundles import ElementSet, Octree, VoxelSet
from workers.element_lines import trace_element_rows
from workers.visibility import front_counts, trace_rows


class WalkLayout(NamedTuple):
    """The walk's part of ``Visibility``: ``width``, the row width W of ``visibility/hits``."""

    width: int


class WalkMethod:
    """The visibility method of ``visibility/hits`` (interface in ``pipeline.stages.visibility``)."""

    name = "walk"
    # Bump when the line walk or its element rules change: stores traced by
    # another version are not reused.
    version = 7
    main = schema.VISIBILITY_HITS
    # the arrays of its store that the shards write (each shard its own chunks)
    arrays = (schema.VISIBILITY_HITS, schema.VISIBILITY_BACK_WEIGHT)
    task_name = "visibility"

    def check(self, vox):
        pass

    def plan(self, spec, vox, key, offsets, existing, workers=1):
        counts = front_counts(vox.nq, offsets)
        width = int(counts.max()) if vox.n else 0
        matches = (
            existing is not None
            and existing.attrs.get("key") == key
            and existing.shape == (vox.n, width)
            and existing.chunks[0] == min(spec.chunk_voxels, max(vox.n, 1))
        )
        # a store keeps its shards (its markers name them); one that does not
        # record them was made with the config's, or the former default's
        stored = existing.attrs.get("shard_voxels", spec.shard_voxels or WALK_SHARD_VOXELS) if matches else None
        size = shard_voxels(spec, vox.n, workers, stored)
        tasks = [(s, (a, b, width)) for s, a, b in shard_ranges(vox.n, size)]
        return ShardPlan(tasks, matches, {"width": width, "lines": int(counts.sum()), "shard_voxels": size})

    def create(self, group, plan, spec, key, vox, offsets):
        create_visibility(group, vox.n, plan.extra["width"], spec.chunk_voxels, key,
                          {"radius": spec.radius, "directions": int(len(offsets)), "version": f"{self.name}-{self.version}",
                           "shard_voxels": plan.extra["shard_voxels"]})
        create_back_weight(group, 1, vox.n, spec.chunk_voxels, key)

    def summary(self, plan, spec, vox, offsets):
        return (f"visibility   N={vox.n} elements, |Sigma_R|={len(offsets)} (R={spec.radius}), {plan.extra['lines']} lines, "
                f"{plan.total} shards of {plan.extra['shard_voxels']}")

    def prepare(self, inputs, group):
        return inputs

    def trace(self, store_path, key, shard, args, inputs, threads):
        start, stop, width = args
        t = inputs
        octree = Octree(t.children, t.depth, t.dims)
        if t.elements:
            hits = trace_element_rows(octree, ElementSet(t.ijk, t.nq, t.anchor, t.count, t.proxy, t.traced, t.surface),
                                      t.offsets, start, stop, width)
        else:
            hits = trace_rows(octree, VoxelSet(t.ijk, t.nq, t.crease), t.offsets, start, stop, width)
        # (an element's lines meet only elements that face them: no back hits)
        back = back_weight_rows(hits, start, t.nq, t.offsets, t.solid)
        arr = open_for_shard(store_path, schema.VISIBILITY_HITS, key, shard)
        back_arr = open_for_shard(store_path, schema.VISIBILITY_BACK_WEIGHT, key, shard)
        written = (
            (schema.VISIBILITY_HITS, [(c, 0) for c in chunk_range(start, stop, arr.chunks[0])]),
            (schema.VISIBILITY_BACK_WEIGHT, [(0, c) for c in chunk_range(start, stop, back_arr.chunks[1])]),
        )
        for spec, indices in written:
            clear_chunks(store_path, spec, indices)
        arr[start:stop] = hits
        back_arr[0, start:stop] = back
        chunks = {spec.name: seal_chunks(store_path, spec, indices) for spec, indices in written}
        return {"rows": stop - start, "chunks": chunks}

    def open(self, job, vox, plan):
        back = np.asarray(job.open_store()[schema.VISIBILITY_BACK_WEIGHT.name][0, : vox.n], np.float64)
        return WalkLayout(plan.extra["width"]), back

    def _reader(self, job, vox, chunks):
        # chunk c of visibility/hits, checked against the shards' manifests
        n = vox.n
        hits = job.open_store()[schema.VISIBILITY_HITS.name]
        chunk = hits.chunks[0]
        n_chunks = math.ceil(n / chunk) if n else 0
        codec = blosc_for(hits)
        source = ChunkSource(job.store_path, schema.VISIBILITY_HITS, chunks[schema.VISIBILITY_HITS.name])
        local = types.SimpleNamespace(buf=None)  # the compressed bytes; prefetched reads from one thread

        def read(c):
            rows = min(n, (c + 1) * chunk) - c * chunk
            if codec is None:
                return np.asarray(hits[c * chunk : c * chunk + rows])
            return read_rows_chunk(hits, source, codec, (c, 0), rows, local)

        return read, n_chunks, chunk

    def rows(self, job, vox, chunks):
        """The rows of ``visibility/hits``, one checked chunk ``(rows, W) int32`` at a time."""
        read, n_chunks, _ = self._reader(job, vox, chunks)
        for c in range(n_chunks):
            yield read(c)

    def sweep(self, job, vox, vis, inputs, method):
        read, n_chunks, chunk = self._reader(job, vox, vis.chunks)
        return rows_sweep(read, n_chunks, chunk, method, inputs), f"{n_chunks} chunks of {chunk} rows"


WALK = WalkMethod()
