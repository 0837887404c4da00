"""Step 1 of section 4.2: I(x, v) for every voxel of a shard and every front direction.

Layout of one visibility row (voxel x): column ``j`` holds I(x, v) for the
j-th direction of the discrete sphere (in sphere order) that lies in the
front hemisphere of x, ``v . nq_x > 0`` with the integer normal ``nq_x``;
rows are padded with NO_DIRECTION up to the store's row width.  Back
directions are never traced nor stored.  The propagation re-derives the
column -> direction map from the same integer test, so no direction index is
stored.
"""

import numpy as np
from numba import prange

from workers.jit import kernel
from workers.lines import NO_DIRECTION, first_hit


@kernel(parallel=True)
def front_counts(nq, offsets):
    """Number of front directions ``(N,) int32`` of each voxel (its row length)."""
    n = nq.shape[0]
    out = np.empty(n, np.int32)
    for x in prange(n):
        c = 0
        for d in range(offsets.shape[0]):
            if offsets[d, 0] * nq[x, 0] + offsets[d, 1] * nq[x, 1] + offsets[d, 2] * nq[x, 2] > 0:
                c += 1
        out[x] = c
    return out


@kernel(parallel=True)
def trace_rows(octree, vox, offsets, start, stop, width):
    """Visibility rows of voxels ``start .. stop-1``.

    Parameters
    ----------
    octree : Octree (``workers.bundles``)
    vox : VoxelSet, all of them (ids are row numbers): ijk, nq (N, 3) int32,
        crease (N,) int8 (see ``workers.lines.first_hit``)
    offsets : (D, 3) int32 discrete-sphere directions
    start, stop : int, the rows to trace
    width : int, row width of the store (>= every row's front count)

    Returns
    -------
    hits : (stop - start, width) int32
        voxel id, MISS for a line leaving the grid, NO_DIRECTION as padding.
    """
    nq = vox.nq
    rows = stop - start
    hits = np.full((rows, width), NO_DIRECTION, np.int32)
    for r in prange(rows):
        x = start + r
        col = 0
        for d in range(offsets.shape[0]):
            v0 = np.int64(offsets[d, 0])
            v1 = np.int64(offsets[d, 1])
            v2 = np.int64(offsets[d, 2])
            if v0 * nq[x, 0] + v1 * nq[x, 1] + v2 * nq[x, 2] <= 0:
                continue
            hits[r, col] = first_hit(octree, vox, x, (v0, v1, v2))
            col += 1
    return hits
