"""Chunk files of the job store: their paths, fsync, and fast reads for the sweeps.

zarr v3 keeps chunk ``(i, j, ...)`` of array ``NAME`` of a local store in
the file ``store.zarr/NAME/c/i/j/...`` (the default chunk key encoding).
The visibility shards fsync their chunk files before their markers vouch
for them; the propagation reads the parallel store's chunk files itself,
Blosc-decoding them into buffers it keeps from sweep to sweep.
"""

from __future__ import annotations

import concurrent.futures
import os
import sys
import types
from pathlib import Path

import numpy as np


def chunk_path(store_path, spec, index) -> Path:
    """The file of chunk ``index`` (a tuple of chunk coordinates) of array ``spec`` in a local store."""
    return Path(store_path, *spec.name.split("/"), "c", *(str(i) for i in index))


def fsync_files(paths):
    """Flush files and their folders to disk; paths that do not exist are skipped.

    zarr's local store renames each chunk into place but does not fsync it:
    a shard flushes its chunk files before its marker vouches for them, so a
    power cut cannot leave a marker for chunks that never reached the disk.
    A chunk that holds only the fill value is not written, and a store that
    is not local has no files here: durability is then the store's business.
    """
    dirs = set()
    for path in paths:
        if path.exists():
            _fsync(path)
            dirs.add(path.parent)
    for d in dirs:
        _fsync(d)


def _fsync(path):
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_chunks(store_path, spec, indices):
    """:func:`fsync_files` of the chunks ``indices`` of array ``spec``."""
    fsync_files([chunk_path(store_path, spec, index) for index in indices])


def chunk_range(start, stop, size):
    """Chunk numbers ``c0 .. c1-1`` along one axis that rows ``start:stop`` touch, chunks of ``size``."""
    return range(start // size, -(-stop // size))


def read_into_reused(path, local):
    """A chunk file's bytes, read into ``local.buf`` (grown when needed) and returned as a memoryview.

    Reading into a fresh bytes object would fault in new pages every sweep.
    """
    size = os.path.getsize(path)
    buf = getattr(local, "buf", None)
    if buf is None or len(buf) < size:
        buf = local.buf = bytearray(max(size, 1 << 20))
    view = memoryview(buf)[:size]
    with open(path, "rb") as f:
        f.readinto(view)
    return view


def blosc_for(arr):
    """numcodecs' Blosc matching a zarr array's only codec, or None if the array is stored any other way.

    With None, reads go through zarr.
    """
    from numcodecs import Blosc
    from zarr.codecs import BloscCodec

    codecs = [c for c in arr.metadata.codecs if not type(c).__name__.startswith("Bytes")]
    if sys.byteorder != "little" or len(codecs) != 1 or not isinstance(codecs[0], BloscCodec):
        return None
    return Blosc()  # Blosc frames carry their own codec, level and shuffle


def prefetched(read, count):
    """Yield ``(c, read(c))`` for c < count, decompressing item c+1 in a thread while the caller uses item c.

    The kernels release the GIL, so the read overlaps the gather.
    """
    if not count:
        return
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:
        pending = pool.submit(read, 0)
        for c in range(count):
            item = pending.result()
            if c + 1 < count:
                pending = pool.submit(read, c + 1)
            yield c, item


class RowChunks:
    """Chunks of one row each of a 2-d array, in a fixed order, each decoded by one of ``threads`` threads.

    ``work`` lists the chunks ``[(row, k, entries)]``: chunk k of row
    ``row``, of which the first ``entries`` values are read.  ``run(visit)``
    calls ``visit(t, i, row, values)`` for every chunk ``i`` of ``work``:
    thread t decodes every T-th chunk into its own buffer and the visit uses
    it at once, while it is still in cache, so the decoded array is not
    written out to memory and read back.  Blosc and the kernels both release
    the GIL, so the threads run on all cores.  Chunks are dealt, not
    claimed: which thread handles which chunk (and so the rounding of what
    each thread accumulates) does not depend on timing, and resumed jobs end
    bit for bit as uninterrupted ones.
    """

    def __init__(self, arr, store_path, spec, work):
        self.arr = arr
        self.store_path = store_path
        self.spec = spec
        self.chunk = arr.chunks[1]
        self.work = work
        self.threads = max(1, min(os.cpu_count() or 1, len(work)))
        self.codec = blosc_for(arr)
        # each thread's buffers, kept from sweep to sweep (decoding into fresh
        # memory is slower, page faults included): the decoded chunk, and the
        # compressed bytes (read_into_reused grows ``.buf`` when needed)
        self.outs = [np.empty(self.chunk, arr.dtype) for _ in range(self.threads)]
        self.inputs = [types.SimpleNamespace(buf=None) for _ in range(self.threads)]

    def read(self, t, row, k, entries):
        """Chunk k of ``row`` as an array (thread t's buffer when decoded here; its first ``entries`` count)."""
        path = chunk_path(self.store_path, self.spec, (row, k))
        if self.codec is not None and path.is_file():
            self.codec.decode(read_into_reused(path, self.inputs[t]), out=self.outs[t])
            return self.outs[t]
        # stored some other way (or a chunk zarr left unwritten): through zarr
        return np.asarray(self.arr[row, k * self.chunk : k * self.chunk + entries])

    def _worker(self, t, visit):
        for i in range(t, len(self.work), self.threads):
            row, k, entries = self.work[i]
            visit(t, i, row, self.read(t, row, k, entries))

    def run(self, visit):
        with concurrent.futures.ThreadPoolExecutor(max_workers=self.threads) as pool:
            for f in [pool.submit(self._worker, t, visit) for t in range(self.threads)]:
                f.result()
