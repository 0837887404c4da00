"""Where a parallel-lines sweep spends its time, chunk by chunk, on one thread.

Reads sample chunks of a finished job's parallel store (``visibility/lines``)
and times, for each: reading the compressed bytes (page cache or disk),
decoding them, and the gather kernel (``workers.propagate.gather_chunk``)
reading B as float64 (what the sweep does) and from a float32 copy (half the
bytes of the one array it reads at random: would it pay?); then the gather
again with every hit id
folded into the first 4096 voxels, so that all its reads of B hit the L1
cache: what is left is the loop itself.  Rounds alternate the two precisions
so that the machine's drift falls on both::

    python -m bench.gather JOBDIR [--chunks 60] [--rounds 2] [--write-docs]

Prints nanoseconds per entry of each part and their sum, and the sweep time
it predicts on this machine's cores (entries x sum / cores).
"""

import os
import platform
import time
import types

import click
import numpy as np

from bench.report import Transcript, command_line, fenced, write_docs
from pipeline import schema
from pipeline.chunks import blosc_for, chunk_path, read_into_reused
from pipeline.config import load_config
from pipeline.stages.parallel import line_chunks
from pipeline.stages.visibility import visibility_stage
from pipeline.stages.voxelize import voxelize_stage
from pipeline.stores import JobDir
from workers import jit
from workers.bundles import Chunk, Gathered, RowScratch, VoxelSet
from workers.propagate import direction_weights, gather_chunk, pair_sky, pair_weights
from workers.sphere import direction_solid_angles


def time_parts(pick, rounds, *, store, local, codec, out, gather, b64, b32):
    """Seconds of each part over ``rounds`` rounds of the sampled chunks, and the entries of one round."""
    t = dict.fromkeys(["read", "decode", "gather float64", "gather float32", "gather, hits in L1"], 0.0)
    entries = sum(n_k for _, _, n_k in pick)
    for r in range(rounds):
        for s, k, n_k in pick:
            t0 = time.perf_counter()
            raw = read_into_reused(chunk_path(store, schema.VISIBILITY_LINES, (s, k)), local)
            t1 = time.perf_counter()
            codec.decode(raw, out=out)
            t2 = time.perf_counter()
            t["read"] += t1 - t0
            t["decode"] += t2 - t1
            order = ("gather float64", "gather float32") if r % 2 == 0 else ("gather float32", "gather float64")
            for name in order:
                t0 = time.perf_counter()
                gather(out, s, k, n_k, b64 if name.endswith("64") else b32)
                t[name] += time.perf_counter() - t0
            folded = np.where(out[:n_k] >= 0, out[:n_k] & 4095, out[:n_k]).astype(np.int32)
            t0 = time.perf_counter()
            gather(folded, s, k, n_k, b64)
            t["gather, hits in L1"] += time.perf_counter() - t0
    return t, entries


@click.command()
@click.argument("job_dir", type=click.Path(exists=True, file_okay=False))
@click.option("--chunks", default=60, show_default=True, help="chunks sampled, spread over the store")
@click.option("--rounds", default=2, show_default=True, help="rounds of the float64 / float32 gathers")
@click.option("--write-docs", "write_docs_too", is_flag=True, help="also write the table into docs/benchmarks.md (bench.report)")
def main(job_dir, chunks, rounds, write_docs_too):
    jit.set_threads(1)
    job = JobDir(job_dir)
    config = load_config(job.config_path)
    vox = voxelize_stage(config, job, False)
    vis = visibility_stage(config, job, vox, None, False)
    if vis.method != "parallel":
        raise click.UsageError(f"{job_dir}: not a parallel-lines job")
    solid = direction_solid_angles(vis.offsets, vis.solid_angle, config.propagation.direction_weights)
    wdir = direction_weights(vis.offsets, solid)
    lines = job.open_store()[schema.VISIBILITY_LINES.name]
    codec = blosc_for(lines)
    if codec is None:
        raise click.UsageError(f"{job_dir}: visibility/lines is not stored with Blosc alone")
    pps, chunk = vis.layout.pairs_per_shard, lines.chunks[1]
    shards, work = line_chunks(vis.layout, chunk)
    total_entries = sum(n_k for _, _, n_k in work)
    pick = [work[i] for i in np.linspace(0, len(work) - 1, min(chunks, len(work))).astype(int)]
    store = job.store_path
    print(f"machine: {platform.processor() or platform.machine()}, {len(os.sched_getaffinity(0))} cores, "
          f"python {platform.python_version()}")
    about = (f"Job `{job_dir}`: N = {vox.n:,}, {total_entries:,} entries in {len(work)} chunks of {chunk:,}; "
             f"sampled {len(pick)} chunks, one thread, {rounds} round(s).")
    print(about)

    nq = vox.nq.astype(np.int16)
    ijk = np.ascontiguousarray(vox.ijk)
    b64 = np.random.default_rng(0).random((vox.n, 3))
    b32 = b64.astype(np.float32)
    acc, own = np.zeros((vox.n, 3)), np.zeros(vox.n)
    out = np.empty(chunk, np.int32)
    local = types.SimpleNamespace(buf=None)
    wbuf, ibuf = np.empty(max(1, pps)), np.empty(max(1, pps), np.int64)
    weights = {s: pair_weights(vis.layout.pairs, *shards[s], vis.offsets, wdir) for s in {s for s, _, _ in pick}}
    # a black sky, the default job's
    skies = {s: pair_sky(vis.layout.pairs, *shards[s], np.zeros((len(vis.offsets), 3))) for s in weights}

    def gather(rows, s, k, n_k, b):
        head = vis.layout.heads[s, k]
        gather_chunk(Chunk(rows, n_k, int(head[0]), int(head[1])), weights[s], VoxelSet(ijk, nq, vox.crease), b,
                     skies[s], vis.buried, Gathered(acc, own), RowScratch(wbuf, ibuf))

    # compile both precisions outside the timings, on a real chunk
    s, k, n_k = pick[0]
    codec.decode(read_into_reused(chunk_path(store, schema.VISIBILITY_LINES, (s, k)), local), out=out)
    for b in (b64, b32):
        gather(out, s, k, min(n_k, 1000), b)

    t, entries = time_parts(pick, rounds, store=store, local=local, codec=codec, out=out, gather=gather,
                            b64=b64, b32=b32)
    ns = {name: v / (rounds * entries) * 1e9 for name, v in t.items()}
    cores = len(os.sched_getaffinity(0))
    say = Transcript()
    say(f"{'part':<22} {'ns / entry':>10}")
    for name, v in ns.items():
        say(f"{name:<22} {v:10.2f}")
    for prec in ("float64", "float32"):
        per = ns["read"] + ns["decode"] + ns[f"gather {prec}"]
        say(f"sum with B {prec}: {per:.2f} ns / entry; a sweep over {cores} cores: about "
            f"{per * total_entries / cores / 1e9:.1f} s")
    if write_docs_too:
        write_docs("gather", f"{about}\n\n" + fenced(say.text()), command_line(),
                   title="Where a parallel-lines sweep spends its time")


if __name__ == "__main__":
    main()
