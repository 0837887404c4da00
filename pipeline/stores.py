"""The job directory: the zarr store, completion markers, checkpoints, status.

Layout of ``JOBDIR``::

    config.toml            the resolved config (absolute mesh paths)
    store.zarr/            zarr v3 group, arrays declared in pipeline/schema.py
    state/visibility/KEY/  one marker file per finished visibility shard
    state/checkpoint-*.npz B (and the last change) after the last finished sweep, float64
    state/checkpoint.json  its iteration, file, residuals and propagation key
    state/job.lock         the job lock: host, pid and start time of its owner, a renewed lease
    state/status.json      stage, shards done, last residual (for ``radiosity status``)
    images/NAME.exr, .png  one pair per camera
    timings.json           wall time of each stage of the last run

Nothing a later run trusts is ever half-written: small files are written to a
temporary name, fsynced and renamed; a visibility shard counts as done only
when its marker exists, and the marker is written after all of its chunks;
a checkpoint is trusted only when its key matches the current job.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import zarr

from pipeline import schema
from pipeline.schema import ARRAYS


def atomic_write_bytes(path, data):
    """Write ``data`` to ``path`` so that readers see either the old file or the whole new one.

    ``data`` is bytes, or a function that writes into the open binary file
    (for large contents that should not be built in memory first).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            if callable(data):
                data(f)
            else:
                f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_json(path, obj):
    atomic_write_bytes(path, (json.dumps(obj, indent=1, sort_keys=True) + "\n").encode())


def read_json(path, default=None):
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return default


class JobDir:
    """Paths and small state files of one job directory."""

    def __init__(self, root):
        self.root = Path(root).resolve()
        self._lock = None  # the pipeline.lock.JobLock of a claim

    # paths --------------------------------------------------------------
    @property
    def store_path(self):
        return self.root / "store.zarr"

    @property
    def config_path(self):
        return self.root / "config.toml"

    @property
    def state(self):
        return self.root / "state"

    @property
    def images(self):
        return self.root / "images"

    def shard_marker_dir(self, key):
        return self.state / "visibility" / key

    # store --------------------------------------------------------------
    def open_store(self, mode="a"):
        return zarr.open_group(str(self.store_path), mode=mode, zarr_format=3)

    # status and ownership ------------------------------------------------
    def claim(self, command):
        """Make this process the job's owner (``pipeline.lock``); raise UserError if a live one holds it."""
        from pipeline.lock import JobLock

        if self._lock is None:
            self._lock = JobLock(self.state)
        return self._lock.claim(command, self.root)

    def release(self):
        """Give the job up: stop renewing the lease and remove the lock, if this process holds it."""
        if self._lock is not None:
            self._lock.release()

    def owner(self):
        """The owner recorded in the lock (host, pid, start, command, renewed), with ``alive``; None if none."""
        from pipeline.lock import JobLock

        return JobLock(self.state).owner()

    def set_status(self, **fields):
        status = read_json(self.state / "status.json", {})
        status.update(fields, updated=time.time())
        atomic_write_json(self.state / "status.json", status)

    def status(self):
        return read_json(self.state / "status.json", {})


# ----------------------------------------------------------------------------
# arrays


def write_array(group, spec, data, chunks=None):
    """Create (or replace) the declared array ``spec`` (an ``ArraySpec`` of ``pipeline.schema``) and fill it.

    Chunks default to ``schema.WHOLE_ROWS``: up to 2**18 rows, whole rows.
    """
    spec = ARRAYS[spec] if isinstance(spec, str) else spec
    data = np.ascontiguousarray(data, dtype=spec.dtype)
    if data.ndim != len(spec.dims):
        raise ValueError(f"{spec.name}: expected {len(spec.dims)} dimensions {spec.dims}, got shape {data.shape}")
    arr = group.create_array(
        spec.name,
        shape=data.shape,
        dtype=spec.dtype,
        chunks=chunks or _default_chunks(data.shape),
        compressors=spec.compressors(),
        overwrite=True,
        attributes=spec.attributes(),
    )
    if data.size:
        arr[...] = data
    return arr


def _default_chunks(shape):
    rows = max(1, min(shape[0] if shape else 1, 1 << 18))
    return (rows,) + tuple(shape[1:])


def _create(group, spec, shape, chunks, fill_value, attributes):
    # an empty array of the declared spec, filled by the visibility shards
    return group.create_array(
        spec.name, shape=shape, dtype=spec.dtype, chunks=chunks, compressors=spec.compressors(),
        fill_value=fill_value, overwrite=True, attributes=spec.attributes(**attributes),
    )


def create_visibility(group, rows, width, chunk_voxels, key, attrs):
    """Create an empty ``visibility/hits`` (N, W) int32 with row chunks of ``chunk_voxels``."""
    return _create(group, schema.VISIBILITY_HITS, (rows, width), (min(chunk_voxels, max(rows, 1)), max(width, 1)), -2,
                   {"key": key, **attrs})


def create_back_weight(group, rows, n, chunk_voxels, key):
    """Create ``visibility/back_weight`` (rows, N) float32: per shard of the parallel store
    (``rows`` shards, one chunk each), or one row for the walk in chunks of ``chunk_voxels``
    (the walk's shards are voxel ranges, aligned with the chunks of ``visibility/hits``).
    See ``workers.buried``.
    """
    return _create(group, schema.VISIBILITY_BACK_WEIGHT, (rows, max(n, 1)), (1, min(chunk_voxels, max(n, 1))), 0.0,
                   {"key": key})


def create_lines(group, shards, width, pairs_per_shard, n_pairs, chunk_entries, key, attrs):
    """Create the parallel store: ``visibility/lines`` (S, E) int32, ``visibility/line_counts`` (P, 2)
    and ``visibility/line_heads`` (S, K, 2).

    Row ``s`` of ``lines`` holds shard s's entries (a prefix: its length is
    the sum of its pairs' counts); chunks past it are never written and take
    no disk.  Each shard writes its own chunks of all three arrays.
    """
    common = {"key": key, "pairs_per_shard": pairs_per_shard, **attrs}
    counts = _create(group, schema.VISIBILITY_LINE_COUNTS, (n_pairs, 2), (pairs_per_shard, 2), -1, common)
    chunk = min(chunk_entries, max(width, 1))
    # per chunk of each shard row: the voxel of its first entry and how many
    # of that voxel's entries lie in the chunks before (workers.parallel_lines.voxel_major)
    k = -(-max(width, 1) // chunk)
    _create(group, schema.VISIBILITY_LINE_HEADS, (shards, k, 2), (1, k, 2), -1, common)
    lines = _create(group, schema.VISIBILITY_LINES, (shards, width), (1, chunk), 0, common)
    return lines, counts


def remove_path(path):
    path = Path(path)
    if path.is_dir():
        shutil.rmtree(path)
    elif path.exists():
        path.unlink()


# ----------------------------------------------------------------------------
# visibility shard markers

# a shard's marker: ``shard-000012.done`` in the store key's marker folder
_MARKER = "shard-{:06d}.done"


def shard_marker_name(shard: int) -> str:
    """File name of shard ``shard``'s completion marker."""
    return _MARKER.format(shard)


def _marker_shard(name: str):
    # the shard a marker's file name stands for, or None for any other file
    prefix, suffix = _MARKER.split("{")[0], _MARKER.split("}")[1]
    digits = name[len(prefix) : len(name) - len(suffix)]
    if name.startswith(prefix) and name.endswith(suffix) and digits.isdigit():
        return int(digits)
    return None


def write_shard_marker(marker_dir, shard: int, info: dict):
    """Vouch for a finished shard: written after all of its chunks (a shard without one is traced again)."""
    atomic_write_json(Path(marker_dir) / shard_marker_name(shard), info)


def shards_done(job: JobDir, key: str) -> set[int]:
    folder = job.shard_marker_dir(key)
    if not folder.is_dir():
        return set()
    return {s for s in (_marker_shard(p.name) for p in folder.iterdir()) if s is not None}


def drop_other_visibility_markers(job: JobDir, key: str):
    """Markers of another geometry must never vouch for chunks of this one."""
    root = job.state / "visibility"
    if root.is_dir():
        for folder in root.iterdir():
            if folder.name != key:
                remove_path(folder)


# ----------------------------------------------------------------------------
# propagation checkpoints


def save_checkpoint(job: JobDir, key: str, iteration: int, state: dict, history: list):
    """Store the propagation state (float64 arrays, exact) after ``iteration`` sweeps.

    The arrays go to a file named for its iteration and only then does the
    small JSON that points at it change, so a kill between the two leaves the
    previous checkpoint intact and consistent.
    """
    arrays = {k: np.ascontiguousarray(v, np.float64) for k, v in state.items()}
    name = f"checkpoint-{iteration:06d}.npz"
    # straight into the file: at N = 10^6 with Anderson mixing the state is
    # 9 arrays of 24 MB, and an in-memory copy first would double that
    atomic_write_bytes(job.state / name, lambda f: np.savez(f, **arrays))
    atomic_write_json(job.state / "checkpoint.json", {"key": key, "iteration": iteration, "file": name, "history": history})
    for old in job.state.glob("checkpoint-*.npz"):
        if old.name != name:
            old.unlink(missing_ok=True)


class CheckpointWriter:
    """:func:`save_checkpoint` in a thread of its own, so that the next sweep runs while the last state goes to disk.

    At the paper's scale with Anderson mixing of depth 6 a checkpoint is 15
    arrays of 24 MB (x and S(x) of 7 sweeps, and the next iterate), written
    and fsynced every sweep.  One write at a time: :meth:`save` first waits
    for the previous write and raises its error, and leaving the ``with``
    block waits for the last, so a job that stops (or is stopped) leaves a
    whole checkpoint, the newest or the one before.  The arrays must not
    change after :meth:`save`: the sweeps return new arrays.
    """

    def __init__(self):
        import concurrent.futures

        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="checkpoint")
        self._pending = None

    def save(self, job: JobDir, key: str, iteration: int, state: dict, history: list):
        self.wait()
        self._pending = self._pool.submit(save_checkpoint, job, key, iteration, dict(state), list(history))

    def wait(self):
        pending, self._pending = self._pending, None
        if pending is not None:
            pending.result()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        try:
            self.wait()
        finally:
            self._pool.shutdown()
        return False


def load_checkpoint(job: JobDir, key: str, n: int):
    """(iteration, state dict of arrays, history) of a checkpoint of this propagation key, or None."""
    meta = read_json(job.state / "checkpoint.json")
    if not meta or meta.get("key") != key:
        return None
    try:
        with np.load(job.state / meta["file"]) as f:
            state = {k: f[k] for k in f.files}
    except (OSError, ValueError, KeyError):
        return None
    if any(v.shape != (n, 3) for v in state.values()) or "b" not in state:
        return None
    return int(meta["iteration"]), state, list(meta.get("history", []))


def visibility_rows(group):
    """I(x, v) as dense rows ``(N, W) int32`` from either visibility store (for small stores).

    The walk's ``visibility/hits`` as it is; the parallel store decoded and
    laid out the same way (row x: x's front directions in sphere order, -1
    background, -2 padding), so tests and tools read both methods alike.
    Memory is N x D: meant for test scenes, not for the paper's.
    """
    if schema.VISIBILITY_HITS.name in group:
        return np.asarray(group[schema.VISIBILITY_HITS.name][...])
    nq = np.asarray(group[schema.VOXELS_NORMAL_INT.name][...], np.int64)
    offsets = np.asarray(group[schema.DIRECTIONS_OFFSET.name][...], np.int64)
    pairs = np.asarray(group[schema.VISIBILITY_PAIRS.name][...])
    counts = np.asarray(group[schema.VISIBILITY_LINE_COUNTS.name][...], np.int64)
    lines = group[schema.VISIBILITY_LINES.name]
    pps = int(lines.attrs["pairs_per_shard"])
    dots = nq @ offsets.T  # (N, D)
    front = dots > 0
    col = np.cumsum(front, axis=1) - 1
    rows = np.full((len(nq), max(int(front.sum(axis=1).max(initial=0)), 1)), -2, np.int32)
    for s in range(lines.shape[0]):
        p0, p1 = s * pps, min(len(pairs), (s + 1) * pps)
        entries = np.asarray(lines[s, : int(counts[p0:p1].sum())], np.int64)
        # voxel-major: each voxel's entries for the pairs with v . n != 0, in pair order
        d = dots[:, pairs[p0:p1, 0]]  # (N, pairs)
        xs, js = np.nonzero(d)  # row-major: voxel by voxel, pairs in order
        side = (d[xs, js] < 0).astype(np.int64)
        dirs = pairs[p0 + js, side]
        rows[xs, col[xs, dirs]] = entries
    return rows
