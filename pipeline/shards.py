"""How many direction pairs (parallel lines) or voxels (the walk) one visibility task takes.

One rule per method, used by the visibility stage and by the estimate of
``pipeline.plan``.  A task writes only its own chunks, and the entries do
not depend on the shards, so a store keeps the shards it was made with:
resumed or reused by a run with another worker count, it is read as it is.
"""

from __future__ import annotations

# pairs_per_shard = 0: at most about this many entries per task (128 MB of
# int32 before compression), so a task's output fits in memory next to the
# scene while a shard still takes seconds, not minutes.  A stored row holds a
# voxel's entries of all the shard's pairs, so larger shards share the
# gather's work per row (normal, weights, buried test) among more entries.
SHARD_ENTRIES = 1 << 25

# shard_voxels = 0: at most this many voxels per walk task.
WALK_SHARD_VOXELS = 4096

# A small job is cut into at least this many tasks per worker, so that no
# worker idles while another traces the only shard, and the last tasks out
# leave the others little to wait for.
SHARDS_PER_WORKER = 4


def pairs_per_shard(spec, n, n_pairs, workers=1, stored=None):
    """Direction pairs per task of the parallel lines.

    Parameters
    ----------
    spec : VisibilitySpec; its ``pairs_per_shard`` if not 0
    n : int, voxels N (a pair has at most N entries)
    n_pairs : int, direction pairs P
    workers : int, the cluster's workers
    stored : the pairs per shard of a store of this geometry, if there is one

    Returns
    -------
    int in ``1 .. P``: the config's; else ``stored``; else about
    :data:`SHARD_ENTRIES` entries, and fewer where that would make fewer
    than :data:`SHARDS_PER_WORKER` shards a worker (as many as the pairs
    allow).
    """
    if spec.pairs_per_shard:
        return max(1, min(spec.pairs_per_shard, n_pairs))
    if isinstance(stored, int) and 0 < stored <= n_pairs:
        return stored
    spread = n_pairs // (SHARDS_PER_WORKER * max(int(workers), 1))
    return max(1, min(n_pairs, SHARD_ENTRIES // max(n, 1), spread))


def shard_voxels(spec, n, workers=1, stored=None):
    """Voxels (rows) per task of the walk: a multiple of the store's chunk rows, so that no two tasks write one chunk.

    Parameters
    ----------
    spec : VisibilitySpec; its ``shard_voxels`` if not 0, and ``chunk_voxels``
    n : int, voxels N
    workers : int, the cluster's workers
    stored : the voxels per shard of a store of this geometry, if there is one

    Returns
    -------
    int >= 1: ``stored``; else the config's; else at most
    :data:`WALK_SHARD_VOXELS`, and fewer where that would make fewer than
    :data:`SHARDS_PER_WORKER` shards a worker (as many as the chunks allow).
    """
    chunk = min(spec.chunk_voxels, max(n, 1))
    if isinstance(stored, int) and stored > 0 and stored % chunk == 0:
        return stored
    if spec.shard_voxels:
        return spec.shard_voxels
    spread = n // (SHARDS_PER_WORKER * max(int(workers), 1)) // chunk * chunk
    cap = WALK_SHARD_VOXELS // chunk * chunk
    return max(chunk, min(cap, spread))
