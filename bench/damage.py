"""Chunk damage: random damage to every visibility array and the checkpoint, then ``verify`` and ``resume``.

Runs a small Cornell box by each visibility method, keeps its B, then for
each target (a visibility array of either method, the walk's and the
parallel store's checkpoint, ``checkpoint.json``) and each kind of damage
(delete, truncate, overwrite 64 bytes, flip one bit) runs ``--trials``
trials: copy the job directory, damage one random chunk file of the
target, run ``radiosity verify``'s check (:func:`pipeline.integrity.
verify_job`), resume the job, and compare its B with the undamaged one.
The visibility trials start from the job as it stands before the
propagation (the checkpoints removed), so that the sweeps read every chunk;
the checkpoint trials from the finished job.

    python -m bench.damage [--trials 20] [--seed 0] [--write-docs]

Prints, per target and kind: trials, found by verify, found by the resume
(it set the damage aside and computed it again), B bit-identical to the
undamaged run, and verify clean after the resume.
"""

from __future__ import annotations

import contextlib
import platform
import random
import shutil
import tempfile
import time
from pathlib import Path

import click
import numpy as np
import zarr

from bench.report import Transcript, command_line, fenced, write_docs
from reference.scenes import cornell_parts_config

ROOT = Path(__file__).resolve().parents[1]
KINDS = ("delete", "truncate", "overwrite 64 bytes", "flip one bit")


def small_config(folder: Path, method: str) -> Path:
    """A small Cornell box (about 1,600 voxels, R = 4) of several shards and chunks, no camera."""
    return cornell_parts_config(Path(folder), f"{method}.toml", resolution=16, radius=4, shard=256, chunk=128,
                                method=method, pairs=8, chunk_entries=4096, tolerance=1e-3, camera=False, workers=0)


def radiosity(job_dir) -> np.ndarray:
    return np.asarray(zarr.open_group(str(Path(job_dir) / "store.zarr"), mode="r")["radiosity/B"][...])


def chunk_files(job_dir, array: str) -> list[Path]:
    """The chunk files of ``array`` (its zarr path) in a job's store, sorted."""
    folder = Path(job_dir, "store.zarr", *array.split("/"), "c")
    return sorted(p for p in folder.rglob("*") if p.is_file())


def target_files(job_dir, target: str) -> list[Path]:
    """The files a target names: an array's chunk files, or ``checkpoint`` (the newest .npz), ``checkpoint.json``."""
    state = Path(job_dir) / "state"
    if target == "checkpoint":
        return sorted(state.glob("checkpoint-*.npz"))[-1:]
    if target == "checkpoint.json":
        return [state / "checkpoint.json"]
    return chunk_files(job_dir, target)


def damage(path: Path, kind: str, rng: random.Random) -> str:
    """Damage file ``path`` in one of ``KINDS``; returns what was done."""
    data = path.read_bytes()
    if kind == "delete":
        path.unlink()
        return f"deleted {path.name}"
    if kind == "truncate":
        n = rng.randrange(len(data))
        path.write_bytes(data[:n])
        return f"truncated {path.name} to {n} of {len(data)} bytes"
    if kind == "overwrite 64 bytes":
        at = rng.randrange(max(1, len(data) - 64))
        new = bytes(rng.randrange(256) for _ in range(64))
        if new[: len(data) - at] == data[at : at + 64]:
            new = bytes(b ^ 0xFF for b in new)
        path.write_bytes(data[:at] + new + data[at + 64 :])
        return f"overwrote 64 bytes of {path.name} at {at}"
    if kind == "flip one bit":
        bit = rng.randrange(8 * len(data))
        flipped = bytearray(data)
        flipped[bit // 8] ^= 1 << (bit % 8)
        path.write_bytes(bytes(flipped))
        return f"flipped bit {bit} of {path.name}"
    raise ValueError(kind)


def before_propagation(job_dir, out) -> Path:
    """A copy of a finished job as it stood when the visibility stage ended: no checkpoint."""
    shutil.copytree(job_dir, out)
    for p in (Path(out) / "state").glob("checkpoint*"):
        p.unlink()
    return Path(out)


def trial(snapshot, out, target, kind, rng, reference):
    """One trial: copy, damage, verify, resume, compare; returns (found by verify, by resume, identical, clean after)."""
    import pipeline
    from pipeline.integrity import verify_job

    shutil.copytree(snapshot, out)
    files = target_files(out, target)
    damage(rng.choice(files), kind, rng)
    found_verify = not verify_job(out).clean
    result = pipeline.resume(out, verbose=False)
    identical = bool(np.array_equal(radiosity(out), reference))
    clean = verify_job(out).clean
    shutil.rmtree(out)
    return found_verify, bool(result.damage), identical, clean


@contextlib.contextmanager
def shared_cluster():
    """Every job of the bench on one LocalCluster of two workers (a job's B does not depend on it)."""
    import pipeline.job
    from pipeline import cluster

    original = pipeline.job.open_client
    with cluster.local_cluster(2) as c:

        @contextlib.contextmanager
        def client(workers=0, scheduler=None):
            with cluster.open_client(0, c.scheduler_address) as cl:
                yield cl

        pipeline.job.open_client = client
        try:
            yield
        finally:
            pipeline.job.open_client = original


TARGETS = {
    "walk": ("visibility/hits", "visibility/back_weight", "checkpoint"),
    "parallel": ("visibility/lines", "visibility/line_counts", "visibility/line_heads", "visibility/back_weight",
                 "visibility/pairs", "checkpoint", "checkpoint.json"),
}


@click.command()
@click.option("--trials", default=20, show_default=True, help="trials per target and kind of damage")
@click.option("--seed", default=0, show_default=True)
@click.option("--write-docs", "write_docs_too", is_flag=True, help="also write the table into docs/benchmarks.md")
def main(trials, seed, write_docs_too):
    import pipeline

    print(f"# {platform.node()}, {platform.processor() or platform.machine()}, python {platform.python_version()}")
    say = Transcript()
    rng = random.Random(seed)
    t_start = time.perf_counter()
    rows = []
    n_trials = 0
    with tempfile.TemporaryDirectory() as tmp, shared_cluster():
        tmp = Path(tmp)
        for method, targets in TARGETS.items():
            job = tmp / f"{method}-job"
            res = pipeline.run(small_config(tmp, method), job, verbose=False)
            reference = radiosity(job)
            fresh = before_propagation(job, tmp / f"{method}-fresh")
            say(f"{method}: N = {res.voxels} voxels, {len(list((job / 'state' / 'visibility').rglob('*.done')))} "
                f"shards, {res.iterations} sweeps")
            for target in targets:
                snapshot = job if target.startswith("checkpoint") else fresh
                for kind in KINDS:
                    counts = np.zeros(4, int)
                    for i in range(trials):
                        # a fresh path each time: the workers cache a store's inputs by its path
                        n_trials += 1
                        counts += trial(snapshot, tmp / f"trial-{n_trials}", target, kind, rng, reference)
                    rows.append((method, target, kind, trials, *counts))
                    print(f"  {target:24s} {kind:20s} {counts.tolist()}", flush=True)
    say()
    say(f"{'method':9s} {'target':24s} {'damage':20s} {'trials':>6s} {'verify':>7s} {'resume':>7s} "
        f"{'B equal':>8s} {'clean':>6s}")
    for method, target, kind, n, v, r, same, clean in rows:
        say(f"{method:9s} {target:24s} {kind:20s} {n:6d} {v:7d} {r:7d} {same:8d} {clean:6d}")
    total = sum(r[3] for r in rows)
    found = sum(r[4] for r in rows)
    used = sum(r[5] for r in rows)
    same = sum(r[6] for r in rows)
    say()
    say(f"{total} trials: found by verify {found} ({100.0 * found / total:.1f}%), set aside by the resume {used} "
        f"({100.0 * used / total:.1f}%), B bit-identical {same} ({100.0 * same / total:.1f}%); "
        f"{time.perf_counter() - t_start:.0f} s")
    if write_docs_too:
        body = ("verify: `radiosity verify` found damage; resume: the resume found it, set it aside and computed it "
                "again; B equal: the resumed B is bit-identical to the undamaged run's; clean: `verify` finds "
                "nothing after the resume.\n\n" + fenced(say.text()))
        write_docs("damage", body, command_line(), title="Chunk damage: found, set aside, computed again")


if __name__ == "__main__":
    main()
