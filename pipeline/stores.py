"""The job directory: the zarr store, completion markers, checkpoints, status.

Layout of ``JOBDIR``::

    config.toml            the resolved config (absolute mesh paths)
    store.zarr/            zarr v3 group, arrays declared in pipeline/schema.py
    state/visibility/KEY/  one marker file per finished visibility shard
    state/checkpoint-*.npz the propagation state after the last finished sweep (and the one before), float64
    state/checkpoint.json  their iterations, files, crc32c, residuals and propagation key
    state/job.lock         the job lock: host, pid and start time of its owner, a renewed lease
    state/status.json      stage, shards done, last residual (for ``radiosity status``)
    images/NAME.exr, .png  one pair per camera
    timings.json           wall time of each stage of the last run
    scenarios/NAME/        one lighting scenario's results (:class:`ScenarioDir`)

Nothing a later run trusts is ever half-written: small files are written to a
temporary name, fsynced and renamed; a visibility shard counts as done only
when its marker exists, and the marker is written after all of its chunks;
a checkpoint is trusted only when its key matches the current job.  Every
chunk carries a crc32c and every set of chunks a manifest (a shard's in its
marker, a whole array's in its ``manifest`` attribute), and checkpoints
carry the crc32c of their arrays (``pipeline.integrity``): what is damaged
is found, set aside and computed again.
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

from pipeline import integrity, schema
from pipeline.progress import say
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
        # what this process found damaged and set aside (one line each)
        self.damage = []

    def found_damage(self, message, verbose=True):
        """Record (and say) that something stored was damaged and will not be used."""
        self.damage.append(message)
        say(f"integrity    {message}", verbose)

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

    def scenarios(self) -> list:
        """The :class:`ScenarioDir` of every scenario solved in this job directory, those of earlier configs
        included, by name."""
        found = sorted(p.parent.name for p in (self.root / SCENARIOS_DIR).glob(f"*/{SCENARIO_TOML}"))
        return [ScenarioDir(self, name) for name in found]

    @property
    def results_path(self):
        """The zarr group the propagation's results (``radiosity/*``) go to: the job's store."""
        return self.store_path

    # store --------------------------------------------------------------
    def open_store(self, mode="a"):
        return zarr.open_group(str(self.store_path), mode=mode, zarr_format=3)

    def open_results(self, mode="a"):
        """The group of :attr:`results_path`."""
        return zarr.open_group(str(self.results_path), mode=mode, zarr_format=3)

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


SCENARIOS_DIR = "scenarios"
SCENARIO_TOML = "scenario.toml"


class ScenarioDir(JobDir):
    """``JOBDIR/scenarios/NAME/``: one lighting scenario's results (``pipeline.scenarios``).

    It reads the job's voxels and visibility (its store, its shard markers)
    and keeps everything that depends on the lights and materials apart: its
    own ``radiosity.zarr`` (``radiosity/*`` and ``materials/*``), checkpoints
    and status (``state/``), images, sensors and tables, and ``scenario.toml``,
    the job's resolved config with this scenario alone in ``[[scenarios]]``.
    """

    def __init__(self, job: JobDir, name: str):
        super().__init__(job.root / SCENARIOS_DIR / name)
        self.job = job
        self.name = name

    @property
    def store_path(self):
        return self.job.store_path

    @property
    def results_path(self):
        return self.root / "radiosity.zarr"

    @property
    def config_path(self):
        return self.root / SCENARIO_TOML

    def shard_marker_dir(self, key):
        return self.job.shard_marker_dir(key)


def job_dir_at(path) -> JobDir:
    """The :class:`JobDir` of a job directory, or the :class:`ScenarioDir` of one of its scenarios' folders."""
    root = Path(path).resolve()
    if (root / SCENARIO_TOML).is_file() and root.parent.name == SCENARIOS_DIR:
        return ScenarioDir(JobDir(root.parent.parent), root.name)
    return JobDir(root)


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
    # the manifest comes after the chunks it lists: a chunk missing later is found
    arr.attrs["manifest"] = integrity.manifest(arr.store.root, arr.path, integrity.all_chunks(arr.shape, arr.chunks))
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


def read_marker(job: JobDir, key: str, shard: int):
    """Shard ``shard``'s marker (its info and chunk manifest), or None if it is missing or unreadable."""
    info = read_json(job.shard_marker_dir(key) / shard_marker_name(shard))
    return info if isinstance(info, dict) else None


def drop_shard_marker(job: JobDir, key: str, shard: int):
    """Withdraw the marker of a damaged shard: a run traces the shard again."""
    (job.shard_marker_dir(key) / shard_marker_name(shard)).unlink(missing_ok=True)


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


def _meta_checksum(meta: dict) -> int:
    # crc32c of checkpoint.json's own content, so that a damaged one is not trusted
    body = {k: v for k, v in meta.items() if k != "checksum"}
    return integrity.crc32c(json.dumps(body, sort_keys=True).encode())


def save_checkpoint(job: JobDir, key: str, iteration: int, state: dict, history: list):
    """Store the propagation state (float64 arrays, exact) after ``iteration`` sweeps.

    The arrays go to a file named for its iteration and only then does the
    small JSON that points at it change, so a kill between the two leaves the
    previous checkpoint intact and consistent.  The JSON holds the crc32c
    of each array and of itself, and keeps the previous checkpoint as
    ``previous``: a damaged checkpoint costs one sweep, not the propagation.
    """
    arrays = {k: np.ascontiguousarray(v, np.float64) for k, v in state.items()}
    name = f"checkpoint-{iteration:06d}.npz"
    # straight into the file: at N = 10^6 with Anderson mixing the state is
    # 9 arrays of 24 MB, and an in-memory copy first would double that
    atomic_write_bytes(job.state / name, lambda f: np.savez(f, **arrays))
    meta = {"key": key, "iteration": iteration, "file": name, "history": history,
            "crc32c": {k: integrity.crc32c(v) for k, v in arrays.items()},
            "size": (job.state / name).stat().st_size}
    old = _read_meta(job)
    if old and old.get("key") == key and old.get("file") != name and (job.state / old.get("file", "")).is_file():
        meta["previous"] = {k: v for k, v in old.items() if k not in ("previous", "checksum")}
    meta["checksum"] = _meta_checksum(meta)
    atomic_write_json(job.state / "checkpoint.json", meta)
    keep = {name, meta.get("previous", {}).get("file")}
    for old_file in job.state.glob("checkpoint-*.npz"):
        if old_file.name not in keep:
            old_file.unlink(missing_ok=True)


def _read_meta(job: JobDir):
    # checkpoint.json if it is whole (its own crc32c matches), else None
    meta = read_json(job.state / "checkpoint.json")
    if isinstance(meta, dict) and meta.get("checksum") == _meta_checksum(meta):
        return meta
    return None


def _load_state(job: JobDir, meta: dict, n: int):
    """The arrays of checkpoint ``meta`` if the file is whole and theirs, else the reason it is not."""
    path = job.state / str(meta.get("file"))
    if not path.is_file():
        return "missing"
    if path.stat().st_size != meta.get("size"):
        return f"{path.stat().st_size} bytes, checkpoint.json says {meta.get('size')}"
    try:
        with np.load(path) as f:
            state = {k: f[k] for k in f.files}
    except Exception as err:  # noqa: BLE001 - a damaged zip raises many kinds (BadZipFile, zlib.error, EOFError)
        return f"unreadable ({type(err).__name__}: {err})"
    crcs = meta.get("crc32c") or {}
    if set(state) != set(crcs) or any(integrity.crc32c(np.ascontiguousarray(v)) != crcs[k] for k, v in state.items()):
        return "crc32c mismatch"
    if any(v.shape != (n, 3) or v.dtype != np.float64 for v in state.values()) or "b" not in state:
        return "not this job's shape"
    return state


def set_aside(path: Path) -> Path:
    """Rename a damaged file to ``NAME.damaged`` (kept for inspection, never read again)."""
    target = path.with_name(path.name + ".damaged")
    os.replace(path, target)
    return target


def load_checkpoint(job: JobDir, key: str, n: int, verbose=False):
    """(iteration, state dict of arrays, history) of a checkpoint of this propagation key, or None.

    A damaged checkpoint is set aside (renamed ``*.damaged``) and the one
    before it is used; a damaged ``checkpoint.json`` is set aside and the
    propagation starts from sweep 0 (the file that would vouch for the
    earlier checkpoint is the damaged one).
    """
    path = job.state / "checkpoint.json"
    if not path.is_file():
        if any(job.state.glob("checkpoint-*.npz")):
            job.found_damage(f"{path} is missing (deleted, or the job was stopped before it was first written): "
                             "the propagation starts from sweep 0", verbose)
        return None
    meta = _read_meta(job)
    if meta is None:
        job.found_damage(f"{path} is damaged (not whole JSON or its crc32c differs): set aside as "
                         f"{set_aside(path).name}; the propagation starts from sweep 0", verbose)
        return None
    if meta.get("key") != key:
        return None
    for cand in (meta, meta.get("previous")):
        if not cand:
            continue
        state = _load_state(job, cand, n)
        if isinstance(state, dict):
            if cand is not meta:
                # the good one becomes the current checkpoint
                cand = {**cand, "key": key}
                cand["checksum"] = _meta_checksum(cand)
                atomic_write_json(path, cand)
            return int(cand["iteration"]), state, list(cand.get("history", []))
        f = job.state / str(cand.get("file"))
        aside = f" set aside as {set_aside(f).name};" if f.is_file() else ""
        before = meta.get("previous") if cand is meta else None
        then = f"resuming from the one of sweep {before['iteration']}" if before else "the propagation starts from sweep 0"
        job.found_damage(f"checkpoint of sweep {cand.get('iteration')} ({f.name}) is damaged ({state}):{aside} {then}",
                         verbose)
    path.unlink(missing_ok=True)
    return None


def check_checkpoint(job: JobDir) -> list[str]:
    """Problems of a job's checkpoint files, one line each (``radiosity verify``; sets nothing aside)."""
    path = job.state / "checkpoint.json"
    if not path.is_file():
        if any(job.state.glob("checkpoint-*.npz")):
            return [f"{path}: missing next to checkpoint files; the propagation would start from sweep 0"]
        return []
    meta = _read_meta(job)
    if meta is None:
        return [f"{path}: damaged; the propagation would start from sweep 0"]
    n = None
    try:
        import zarr

        n = zarr.open_array(str(job.store_path), path=schema.VOXELS_IJK.name, mode="r").shape[0]
    except Exception:  # noqa: BLE001 - a store without voxels: the shape is not checked
        pass
    out = []
    for cand, then in ((meta, "previous"), (meta.get("previous"), "sweep 0")):
        if not cand:
            continue
        state = _load_state(job, cand, n if n is not None else _rows(job, cand))
        if isinstance(state, dict):
            break
        out.append(f"checkpoint of sweep {cand.get('iteration')} ({cand.get('file')}): {state}; "
                   f"the propagation would resume from {'the one before' if then == 'previous' else 'sweep 0'}")
    return out


def _rows(job, meta):
    try:
        with np.load(job.state / str(meta.get("file"))) as f:
            return f["b"].shape[0]
    except Exception:  # noqa: BLE001
        return -1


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
