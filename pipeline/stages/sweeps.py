"""One sweep of the propagation over a visibility store: ``sweep(b) -> b_new``.

Two stores, two sweeps: :func:`rows_sweep` over the walk's rows and
:func:`lines_sweep` over the parallel store's shards, both plugged into the
one propagation loop (``pipeline.stages.propagation``).  Each streams its
store chunk by chunk in write order and calls the gather kernels of
``workers.propagate``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pipeline.chunks import prefetched
from workers.bundles import Chunk, DirectionWeights, Gathered, RowScratch, SweepTerms, VoxelSet
from workers.propagate import (
    finish_jacobi,
    gather_chunk,
    gauss_seidel_rows,
    jacobi_rows,
    pair_sky,
    pair_weights,
    sky_table,
)


class ChunkCount:
    """The chunks a sweep has gathered so far, for its progress line: ``done`` of ``total``.

    Each thread counts in its own slot (no lock, no lost count); the sweep
    resets them when it starts.
    """

    def __init__(self, total, threads=1):
        self.total = total
        self.counts = [0] * threads

    def reset(self):
        self.counts = [0] * len(self.counts)

    @property
    def done(self):
        return sum(self.counts)


class SweepInputs(NamedTuple):
    """What a sweep gathers with, besides the store: equation (3)'s terms, per voxel and per direction."""

    nq: np.ndarray  # (N, 3) int32 integer normals
    ijk: np.ndarray  # (N, 3) int32 voxel coordinates
    offsets: np.ndarray  # (D, 3) int32 the sphere's directions
    wdir: np.ndarray  # (D,) float64 A(v) / |v| (workers.propagate.direction_weights)
    scale: np.ndarray  # (N,) float64 per-voxel weight factor (workers.propagate.weight_scales)
    emit: np.ndarray  # (N, 3) float64 W/m^2, the E the sweeps carry
    rho: np.ndarray  # (N, 3) float64 reflectance
    background: np.ndarray  # (D, 3) float64 W/m^2 the sky along each direction (or one (3,) for all)
    buried: np.ndarray  # (N,) int8 workers.buried states
    crease: np.ndarray  # (N,) int8 crease flags (part of the kernels' VoxelSet; the sweeps do not read them)


def rows_sweep(read, n_chunks, chunk, method, inputs: SweepInputs):
    """``sweep(b) -> b_new`` over the walk's rows: ``read(c)`` gives chunk c, rows ``c * chunk ..``, ``(rows, W) int32``.

    ``sweep.chunks`` (:class:`ChunkCount`) counts the chunks of the sweep under way.
    ``method``: "jacobi" or "gauss-seidel" (in place, in row order).  The
    next chunk is read in a thread while the kernel gathers over this one.
    """
    t = inputs
    vox = VoxelSet(t.ijk, t.nq, t.crease)
    dirs = DirectionWeights(t.offsets, t.wdir)
    terms = SweepTerms(t.scale, t.emit, t.rho, sky_table(t.background, len(t.offsets)), t.buried)

    count = ChunkCount(n_chunks)

    def sweep(b):
        # Gauss-Seidel updates in place, but into a copy: callers keep the
        # input (Anderson mixing holds it as x next to S(x))
        b_new = b.copy() if method == "gauss-seidel" else np.empty_like(b)
        count.reset()
        for c, rows in prefetched(read, n_chunks):
            if method == "gauss-seidel":
                gauss_seidel_rows(rows, c * chunk, vox, dirs, terms, b_new)
            else:
                jacobi_rows(rows, c * chunk, vox, dirs, terms, b, b_new)
            count.counts[0] += 1
        return b_new

    sweep.chunks = count
    return sweep


def lines_sweep(reader, shards, pairs, heads, inputs: SweepInputs):
    """``sweep(b) -> b_new``, one Jacobi sweep over the parallel store; ``sweep.chunks`` as :func:`rows_sweep`.

    Parameters
    ----------
    reader : ``pipeline.chunks.RowChunks`` over ``visibility/lines``, its
        work ``[(shard, k, entries)]`` every chunk in write order
    shards : ``[(p0, p1)]`` the pair range of each shard
    pairs : (P, 2) int32 direction pairs, heads : (S, K, 2) int64 ``visibility/line_heads``
    """
    t = inputs
    n, threads = len(t.nq), reader.threads
    weights = [pair_weights(pairs, p0, p1, t.offsets, t.wdir) for p0, p1 in shards]
    table = sky_table(t.background, len(t.offsets))
    skies = [pair_sky(pairs, p0, p1, table) for p0, p1 in shards]
    pps = max((p1 - p0 for p0, p1 in shards), default=0)
    acc = np.zeros((threads, n, 3))
    own = np.zeros((threads, n))  # weight of the lines of buried voxels that see the voxel itself
    nq = t.nq.astype(np.int16)  # read once per chunk: half the bytes
    ijk = np.ascontiguousarray(t.ijk)  # read only on the rows of voxels at a solid's foot
    wbufs = [np.empty(max(1, pps), np.float64) for _ in range(threads)]  # a row's weights
    ibufs = [np.empty(max(1, pps), np.int64) for _ in range(threads)]  # and the pair of each entry
    vox = VoxelSet(ijk, nq, t.crease)
    count = ChunkCount(len(reader.work), threads)

    def sweep(b):
        acc[...] = 0.0
        own[...] = 0.0
        count.reset()

        def visit(th, i, s, rows):
            _, k, n_k = reader.work[i]
            head = heads[s, k]
            gather_chunk(Chunk(rows, n_k, int(head[0]), int(head[1])), weights[s], vox, b, skies[s], t.buried,
                         Gathered(acc[th], own[th]), RowScratch(wbufs[th], ibufs[th]))
            count.counts[th] += 1

        reader.run(visit)
        b_new = np.empty_like(b)
        finish_jacobi(acc, own, t.emit, t.rho, t.scale, b_new)
        return b_new

    sweep.chunks = count
    return sweep
