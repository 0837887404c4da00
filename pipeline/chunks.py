"""Chunk files of the job store: their paths, fsync, and fast reads for the sweeps.

zarr v3 keeps chunk ``(i, j, ...)`` of array ``NAME`` of a local store in
the file ``store.zarr/NAME/c/i/j/...`` (the default chunk key encoding).
The visibility shards fsync their chunk files before their markers vouch
for them; the propagation reads the visibility store's chunk files itself,
checking each one's crc32c and manifest entry (``pipeline.integrity``) and
Blosc-decoding it, for the parallel store into buffers it keeps from sweep
to sweep.  A chunk that is missing or damaged raises
``pipeline.integrity.ChunkDamage``, naming the array, the chunk and the
shard.
"""

from __future__ import annotations

import concurrent.futures
import os
import sys
import types
from pathlib import Path

import numpy as np

from pipeline.integrity import ChunkDamage, Damaged, checksummed, chunk_key, manifest, payload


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


def seal_chunks(store_path, spec, indices) -> dict:
    """:func:`fsync_chunks` of chunks ``indices`` of array ``spec``, then their manifest ``{chunk key: entry}``
    (``pipeline.integrity.manifest``), for the marker that vouches for them."""
    indices = list(indices)
    fsync_chunks(store_path, spec, indices)
    return manifest(store_path, spec.name, indices)


def clear_chunks(store_path, spec, indices):
    """Delete chunks ``indices`` of array ``spec`` before a shard writes them again.

    A shard owns its chunks; writing part of a chunk makes zarr read the
    old one first, and a damaged old chunk must neither fail that nor leak
    into the new one.
    """
    for index in indices:
        chunk_path(store_path, spec, index).unlink(missing_ok=True)


def read_rows_chunk(arr, source, codec, index, rows, local):
    """Chunk ``index`` of a 2-d array of row chunks as ``(rows, columns)``, checked by ``source`` (``ChunkSource``).

    A fresh array each call: the caller may hold it while the next is read.
    """
    data, shard = source.encoded(index, local)
    out = np.empty(arr.chunks, arr.dtype)
    if data is None:
        out[...] = arr.fill_value
    else:
        try:
            codec.decode(data, out=out)
        except Exception as err:  # noqa: BLE001 - its crc32c matched: written damaged
            raise source.damage(index, f"does not decode: {err}", shard) from None
    return out[:rows, : arr.shape[1]]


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
    """numcodecs' Blosc matching a zarr array's compressor, or None if the array is stored any other way.

    The compressor must be Blosc, alone or followed by the crc32c codec
    (whose 4 bytes :func:`pipeline.integrity.payload` checks and strips).
    With None, reads go through zarr.
    """
    from numcodecs import Blosc
    from zarr.codecs import BloscCodec

    codecs = [c for c in arr.metadata.codecs if not type(c).__name__.startswith("Bytes")]
    if codecs and type(codecs[-1]).__name__ == "Crc32cCodec":
        codecs = codecs[:-1]
    if sys.byteorder != "little" or len(codecs) != 1 or not isinstance(codecs[0], BloscCodec):
        return None
    return Blosc()  # Blosc frames carry their own codec, level and shuffle


class ChunkSource:
    """The chunk files of one visibility array, each checked against the manifest of the shard that wrote it.

    ``chunks`` maps a chunk key to ``(entry, shard)``: its manifest entry
    (``[size, crc32c]``, None for a chunk of fill value only) and the shard
    whose marker lists it.  :meth:`encoded` returns a chunk's Blosc bytes
    (None for a fill-value chunk) or raises ``ChunkDamage``.
    """

    def __init__(self, store_path, spec, chunks):
        self.store_path, self.spec, self.chunks = store_path, spec, chunks

    def damage(self, index, reason, shard=None):
        path = chunk_path(self.store_path, self.spec, index)
        return ChunkDamage(self.spec.name, chunk_key(index), path, reason, shard)

    def encoded(self, index, local):
        key = chunk_key(index)
        if key not in self.chunks:
            raise self.damage(index, "in no finished shard's manifest")
        entry, shard = self.chunks[key]
        if entry is None:
            return None, shard
        path = chunk_path(self.store_path, self.spec, index)
        try:
            data = read_into_reused(path, local)
        except FileNotFoundError:
            raise self.damage(index, "missing", shard) from None
        try:
            return payload(data, entry), shard
        except Damaged as err:
            raise self.damage(index, str(err), shard) from None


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

    def __init__(self, arr, store_path, spec, work, chunks=None):
        self.arr = arr
        self.store_path = store_path
        self.spec = spec
        self.chunk = arr.chunks[1]
        self.work = work
        self.threads = max(1, min(os.cpu_count() or 1, len(work)))
        self.codec = blosc_for(arr)
        # with the shards' manifests (``ChunkSource``) every chunk is checked
        self.source = ChunkSource(store_path, spec, chunks) if chunks is not None else None
        # each thread's buffers, kept from sweep to sweep (decoding into fresh
        # memory is slower, page faults included): the decoded chunk, and the
        # compressed bytes (read_into_reused grows ``.buf`` when needed)
        self.outs = [np.empty(self.chunk, arr.dtype) for _ in range(self.threads)]
        self.inputs = [types.SimpleNamespace(buf=None) for _ in range(self.threads)]

    def read(self, t, row, k, entries):
        """Chunk k of ``row`` as an array (thread t's buffer when decoded here; its first ``entries`` count)."""
        if self.source is not None and self.codec is not None:
            data, shard = self.source.encoded((row, k), self.inputs[t])
            if data is None:
                self.outs[t][...] = self.arr.fill_value
            else:
                try:
                    self.codec.decode(data, out=self.outs[t])
                except Exception as err:  # noqa: BLE001 - its crc32c matched: written damaged
                    raise self.source.damage((row, k), f"does not decode: {err}", shard) from None
            return self.outs[t]
        path = chunk_path(self.store_path, self.spec, (row, k))
        if self.codec is not None and path.is_file():
            data = read_into_reused(path, self.inputs[t])
            self.codec.decode(payload(data) if checksummed(self.arr) else data, out=self.outs[t])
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
