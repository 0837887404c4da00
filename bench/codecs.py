"""Pick the codec of the visibility store by measurement.

Reads sample chunks of a finished job's visibility store (the walk's
``visibility/hits`` rows, or the parallel lines' ``visibility/lines``
streams) and, for each candidate codec, prints the compression ratio and the
single-thread encode and decode throughput (MB/s of raw int32).  Decoding is
timed twice: into a buffer allocated for each chunk (``decode fresh``) and
into one reused buffer, already faulted in (``decode reused``), as the
propagation of the parallel store does.  For the parallel store it also
tries the differences between consecutive entries (``--deltas``; a sampled
chunk holds a few dozen stream boundaries, each one large difference)::

    python -m bench.codecs JOBDIR [--chunks 8] [--deltas] [--write-docs]
"""

import platform
import sys
import time

import click
import numcodecs
import numpy as np
import zarr

from bench.report import Transcript, command_line, fenced, write_docs
from pipeline import schema


def candidates():
    from numcodecs import Blosc, Zstd, LZ4

    B = Blosc
    return {
        "blosc zstd-1 bitshuffle": B("zstd", 1, B.BITSHUFFLE),
        "blosc zstd-3 bitshuffle": B("zstd", 3, B.BITSHUFFLE),
        "blosc zstd-5 bitshuffle": B("zstd", 5, B.BITSHUFFLE),
        "blosc zstd-3 shuffle": B("zstd", 3, B.SHUFFLE),
        "blosc zstd-5 shuffle": B("zstd", 5, B.SHUFFLE),
        "blosc zstd-7 shuffle": B("zstd", 7, B.SHUFFLE),
        "blosc zstd-0 (zarr default level)": B("zstd", 0, B.SHUFFLE),
        "blosc lz4-5 shuffle": B("lz4", 5, B.SHUFFLE),
        "blosc lz4-5 bitshuffle": B("lz4", 5, B.BITSHUFFLE),
        "zstd-3 (no shuffle)": Zstd(3),
        "lz4 (no shuffle)": LZ4(),
    }


def sample_blocks(group, chunks):
    """Raw int32 chunks spread over the visibility store; (blocks, what they are)."""
    if schema.VISIBILITY_LINES.name in group:
        lines = group[schema.VISIBILITY_LINES.name]
        counts = np.asarray(group[schema.VISIBILITY_LINE_COUNTS.name][...], np.int64)
        pps = int(lines.attrs["pairs_per_shard"])
        width = lines.chunks[1]
        # full chunks only: (shard, chunk) pairs inside each shard's used prefix
        full = [(s, k) for s in range(lines.shape[0])
                for k in range(int(counts[s * pps : (s + 1) * pps].sum()) // width)]
        pick = [full[i] for i in np.linspace(0, len(full) - 1, min(chunks, len(full))).astype(int)]
        blocks = [np.ascontiguousarray(lines[s, k * width : (k + 1) * width]) for s, k in pick]
        return blocks, f"{len(blocks)} chunks of {lines.chunks} of visibility/lines, store shape {lines.shape}"
    hits = group[schema.VISIBILITY_HITS.name]
    rows = hits.chunks[0]
    n_chunks = -(-hits.shape[0] // rows)
    pick = np.linspace(0, n_chunks - 1, min(chunks, n_chunks)).astype(int)
    blocks = [np.ascontiguousarray(hits[c * rows : (c + 1) * rows]) for c in pick]
    return blocks, f"{len(blocks)} chunks of {hits.chunks} of visibility/hits, store shape {hits.shape}"


def time_codec(codec, data):
    """(compressed bytes, encode s, decode into fresh buffers s, decode into one reused buffer s)."""
    t0 = time.perf_counter()
    enc = [codec.encode(b) for b in data]
    t1 = time.perf_counter()
    for e, b in zip(enc, data):
        out = np.frombuffer(codec.decode(e), np.int32)
        assert np.array_equal(out, b.ravel())
    t2 = time.perf_counter()
    out = np.zeros(max(b.nbytes for b in data), np.uint8)  # faulted in once
    for e, b in zip(enc, data):
        codec.decode(e, out=out[: b.nbytes])
    t3 = time.perf_counter()
    return sum(len(e) for e in enc), t1 - t0, t2 - t1, t3 - t2


@click.command()
@click.argument("job_dir", type=click.Path(exists=True, file_okay=False))
@click.option("--chunks", default=8, help="number of visibility chunks to sample")
@click.option("--deltas", is_flag=True, help="also the differences between consecutive entries")
@click.option("--write-docs", "write_docs_too", is_flag=True, help="also write the table into docs/benchmarks.md (bench.report)")
def main(job_dir, chunks, deltas, write_docs_too):
    numcodecs.blosc.set_nthreads(1)
    blocks, what = sample_blocks(zarr.open_group(f"{job_dir}/store.zarr", mode="r"), chunks)
    raw = sum(b.nbytes for b in blocks)
    say = Transcript()
    say(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}, numcodecs {numcodecs.__version__}")
    say(f"sample: {what}, {raw / 1e6:.1f} MB raw int32")
    say(f"{'codec':44s} {'ratio':>6s} {'encode MB/s':>12s} {'decode fresh':>13s} {'decode reused':>14s}")
    variants = [("", blocks)]
    if deltas:
        variants.append(("deltas, ", [np.diff(b.ravel(), prepend=0).astype(np.int32) for b in blocks]))
    for prefix, data in variants:
        for name, codec in candidates().items():
            size, t_enc, t_fresh, t_reused = time_codec(codec, data)
            say(f"{prefix + name:44s} {raw / size:6.2f} {raw / 1e6 / t_enc:12.0f} "
                f"{raw / 1e6 / t_fresh:13.0f} {raw / 1e6 / t_reused:14.0f}")
    if write_docs_too:
        write_docs("codecs", f"Job `{job_dir}`, one thread.\n\n" + fenced(say.text()), command_line(),
                   title="Codec of the visibility store")


if __name__ == "__main__":
    sys.exit(main())
