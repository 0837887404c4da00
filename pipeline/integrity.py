"""Checksums of the job store: chunk crc32c, chunk manifests, and the check of a whole job (``radiosity verify``).

Every chunk file of the store ends in the crc32c (Castagnoli, 4 bytes,
little-endian) of the encoded bytes before it: zarr v3's ``crc32c`` codec,
last in every array's codec chain (``pipeline.schema``).  That catches a
damaged chunk, not a missing one: zarr reads a missing chunk as the fill
value.  So each set of chunks also has a *manifest*, ``{chunk key: [size,
crc32c]}`` (``None`` for a chunk that holds only the fill value and so has
no file), written after the chunks it lists:

* a visibility shard's chunks: in the shard's marker (``state/visibility/
  KEY/shard-*.done``), which is written after all of them;
* an array written whole (``pipeline.stores.write_array``): in its
  ``manifest`` attribute.

:func:`check_entry` compares one chunk file with its manifest entry: a
cheap existence and size check, or with ``full`` the crc32c too.  The
propagation's readers (``pipeline.chunks``) check each chunk's crc32c as
they decode it.  :func:`verify_job` checks a whole job directory.
"""

from __future__ import annotations

import itertools
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import google_crc32c

CRC_BYTES = 4


class Damaged(ValueError):
    """A chunk's bytes do not match their checksum or manifest entry (the reason is the message)."""


class ChunkDamage(RuntimeError):
    """A missing or damaged chunk of the store, found while reading it.

    array : zarr path, key : chunk key (``c/3/0``), path : the chunk file,
    reason : what is wrong, shard : the visibility shard whose marker vouched
    for it (None for an array written whole).
    """

    def __init__(self, array, key, path, reason, shard=None):
        self.array, self.key, self.path, self.reason, self.shard = array, key, Path(path), reason, shard
        where = f" of visibility shard {shard}" if shard is not None else ""
        super().__init__(f"{array} chunk {key}{where} is damaged ({reason}): {path}")


def crc32c(data) -> int:
    """crc32c of a bytes-like object (a numpy array: of its C-order bytes)."""
    if hasattr(data, "dtype"):
        data = memoryview(data.reshape(-1).view("u1"))
    return google_crc32c.value(data)


def chunk_key(index) -> str:
    """zarr v3's key of chunk ``index`` (a tuple of chunk coordinates), relative to its array: ``c/i/j``."""
    return "/".join(("c", *(str(int(i)) for i in index)))


def chunk_file(store_path, array: str, key: str) -> Path:
    """The file of chunk ``key`` of array ``array`` (its zarr path) in a local store."""
    return Path(store_path, *array.split("/"), *key.split("/"))


def payload(data, entry=None):
    """The encoded bytes of a chunk file's contents ``data`` (bytes-like), without their trailing crc32c.

    Raises :class:`Damaged` unless the crc32c matches, and, given a manifest
    ``entry`` ``[size, crc32c]``, the size and the crc32c are the entry's.
    """
    data = memoryview(data)
    n = len(data)
    if entry is not None and n != entry[0]:
        raise Damaged(f"{n} bytes, the manifest says {entry[0]}")
    if n < CRC_BYTES:
        raise Damaged(f"{n} bytes, too short to hold a crc32c")
    stored = int.from_bytes(data[n - CRC_BYTES :], "little")
    if entry is not None and stored != entry[1]:
        raise Damaged("its crc32c is not the one in the manifest")
    if google_crc32c.value(data[: n - CRC_BYTES]) != stored:
        raise Damaged("crc32c mismatch")
    return data[: n - CRC_BYTES]


def chunk_entry(path):
    """Manifest entry ``[size, crc32c]`` of a chunk file just written (its trailing crc32c), None if there is no file."""
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size < CRC_BYTES:
                return [size, -1]
            f.seek(size - CRC_BYTES)
            return [size, int.from_bytes(f.read(CRC_BYTES), "little")]
    except FileNotFoundError:
        return None


def manifest(store_path, array: str, indices) -> dict:
    """``{chunk key: entry}`` (:func:`chunk_entry`) of chunks ``indices`` of array ``array``."""
    out = {}
    for index in indices:
        key = chunk_key(index)
        out[key] = chunk_entry(chunk_file(store_path, array, key))
    return out


def all_chunks(shape, chunks):
    """Every chunk index of an array of ``shape`` in ``chunks`` (none for an empty array)."""
    if any(s == 0 for s in shape):
        return []
    return list(itertools.product(*(range(math.ceil(s / c)) for s, c in zip(shape, chunks))))


def check_entry(path, entry, full=False):
    """What is wrong with chunk file ``path`` against its manifest ``entry``, or None if nothing.

    Without ``full``: that it exists with the recorded size (a chunk recorded
    as fill value must have no file).  With ``full``: its crc32c too.
    """
    path = Path(path)
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        return None if entry is None else "missing"
    if entry is None:
        return "a file where the manifest records only the fill value"
    if size != entry[0]:
        return f"{size} bytes, the manifest says {entry[0]}"
    if full:
        try:
            payload(path.read_bytes(), entry)
        except Damaged as err:
            return str(err)
    return None


def checksummed(arr) -> bool:
    """Whether zarr array ``arr`` ends its codec chain with the crc32c codec."""
    codecs = list(arr.metadata.codecs)
    return bool(codecs) and type(codecs[-1]).__name__ == "Crc32cCodec"


# ----------------------------------------------------------------------------
# a whole job


@dataclass
class Report:
    """What :func:`verify_job` found: one line per problem, and the visibility shards a run would retrace."""

    problems: list = field(default_factory=list)
    retrace: dict = field(default_factory=dict)  # shard -> reason
    shards: int = 0
    chunks: int = 0

    @property
    def clean(self):
        return not self.problems and not self.retrace


def check_whole_array(store_path, arr, name, full=True):
    """Problems ``[(key, reason)]`` of an array written whole, against its ``manifest`` attribute."""
    if not checksummed(arr):
        return [("-", "stored without a crc32c")]
    listed = arr.attrs.get("manifest")
    if not isinstance(listed, dict):
        return [("-", "no chunk manifest")]
    expected = {chunk_key(i) for i in all_chunks(arr.shape, arr.chunks)}
    if set(listed) != expected:
        return [("-", "its manifest does not list its chunks")]
    return [(k, r) for k, e in sorted(listed.items()) if (r := check_entry(chunk_file(store_path, name, k), e, full))]


def check_shard(store_path, marker: dict | None, full_arrays=(), shard=None):
    """What is wrong with a visibility shard, from its marker, or None: every chunk its manifest lists.

    ``full_arrays``: names of arrays whose chunks get the full crc32c check
    (the others: existence and size).  A marker that cannot be read, or has
    no manifest, vouches for nothing.
    """
    if not isinstance(marker, dict) or not isinstance(marker.get("chunks"), dict):
        return "its marker is unreadable or has no chunk manifest"
    if shard is not None and marker.get("shard") != shard:
        return "its marker names another shard"
    for array, chunks in marker["chunks"].items():
        for key, entry in chunks.items():
            reason = check_entry(chunk_file(store_path, array, key), entry, array in full_arrays)
            if reason:
                return f"{array} chunk {key}: {reason}"
    return None


def verify_job(job_dir) -> Report:
    """Check every chunk of a job's store (crc32c included), its shard markers and its checkpoint.

    Raises ``pipeline.errors.UserError`` if ``job_dir`` is not a job directory.
    """
    from pipeline import schema
    from pipeline.errors import UserError
    from pipeline.stores import JobDir, check_checkpoint, read_marker, shards_done

    job = JobDir(job_dir)
    if not job.config_path.is_file() or not job.store_path.is_dir():
        raise UserError(f"{job.root}: not a job directory (no config.toml and store.zarr)")
    report = Report()
    try:
        group = job.open_store(mode="r")
    except Exception as err:  # noqa: BLE001 - whatever zarr raises on a broken group, it is damage
        report.problems.append(f"store.zarr: cannot be opened ({err}); a run starts over")
        return report
    vis_names = {s.name for s in schema.VISIBILITY_ARRAYS} - {schema.VISIBILITY_PAIRS.name,
                                                                schema.VISIBILITY_BURIED.name}
    key = None
    for spec in schema.ARRAYS.values():
        try:
            arr = group.get(spec.name)
        except Exception as err:  # noqa: BLE001
            report.problems.append(f"{spec.name}: its metadata cannot be read ({err})")
            continue
        if arr is None:
            continue
        if spec.name in vis_names:
            key = key or arr.attrs.get("key")
            if not checksummed(arr):
                report.problems.append(f"{spec.name}: stored without a crc32c; a run traces the store again")
            continue
        for chunk, reason in check_whole_array(job.store_path, arr, spec.name):
            report.chunks += 1
            report.problems.append(f"{spec.name} chunk {chunk}: {reason}; {_healer(spec)}")
    if key:
        for shard in sorted(shards_done(job, key)):
            report.shards += 1
            marker = read_marker(job, key, shard)
            reason = check_shard(job.store_path, marker, full_arrays=vis_names, shard=shard)
            if reason:
                report.retrace[shard] = reason
    for line in check_checkpoint(job):
        report.problems.append(line)
    _verify_scenarios(job, report)
    return report


def _verify_scenarios(job, report):
    # each scenario's results (pipeline.scenarios), which its next run rewrites, and its checkpoint
    import zarr

    from pipeline.stores import SCENARIOS_DIR, check_checkpoint

    for scenario in job.scenarios():
        where = f"{SCENARIOS_DIR}/{scenario.name}"
        if not scenario.results_path.is_dir():
            continue
        try:
            group = zarr.open_group(str(scenario.results_path), mode="r", zarr_format=3)
            names = [f"{g}/{a}" for g, sub in group.groups() for a, _ in sub.arrays()]
        except Exception as err:  # noqa: BLE001 - whatever zarr raises on a broken group, it is damage
            report.problems.append(f"{where}/radiosity.zarr: cannot be opened ({err}); the next run rewrites it")
            continue
        for name in names:
            for chunk, reason in check_whole_array(scenario.results_path, group[name], name):
                report.chunks += 1
                report.problems.append(f"{where} {name} chunk {chunk}: {reason}; the next run rewrites it")
        for line in check_checkpoint(scenario):
            report.problems.append(f"{where}: {line}")


def _healer(spec):
    # who rewrites an array written whole: a run rewrites all of them but these two
    from pipeline import schema

    if spec in (schema.DIRECTIONS_OFFSET, schema.DIRECTIONS_SOLID_ANGLE, schema.VISIBILITY_PAIRS):
        return "the next run rewrites it before tracing"
    return "the next run rewrites it"
