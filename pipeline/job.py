"""The whole job, top to bottom: the one place to read the data flow.

    config -> voxelize -> visibility (dask, sharded, zarr) -> propagate (streamed) -> render

``run(config, out)`` is the Python API behind ``radiosity run``; notebooks and
scripts call it the same way.  Calling it again on the same job directory
resumes: finished visibility shards and propagation sweeps are kept, and a
config that changes only materials or lights reuses the visibility store.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from pipeline.cluster import open_client
from pipeline.config import JobConfig, dump_config, load_config
from pipeline.progress import say
from pipeline.stages import propagation_stage, render_stage, visibility_stage, voxelize_stage
from pipeline.integrity import ChunkDamage
from pipeline.stores import JobDir, atomic_write_bytes, atomic_write_json, drop_shard_marker

# how many times a run retraces shards found damaged while the propagation reads them
RETRACE_ATTEMPTS = 3


@dataclass
class JobResult:
    """What a run produced: the job directory, image paths, stage timings (s), and what it found damaged
    (one line each: those shards and checkpoints were set aside and computed again)."""

    job_dir: Path
    images: list
    timings: dict = field(default_factory=dict)
    voxels: int = 0
    directions: int = 0
    visibility_reused: bool = False
    shards_computed: int = 0
    iterations: int = 0
    converged: bool = False
    damage: list = field(default_factory=list)  # what was found damaged, set aside and computed again


def default_job_dir(config_path) -> Path:
    """``./radiosity-<config stem>`` in the current directory."""
    return Path.cwd() / f"radiosity-{Path(config_path).stem}"


def run(config: JobConfig | str | Path, out, *, scheduler: str | None = None, workers: int | None = None, verbose=True,
        force=False) -> JobResult:
    """Run (or resume) a job.

    Parameters
    ----------
    config : a JobConfig, or the path of a TOML job config.
    out : job directory; created if missing.
    scheduler : address of an existing dask scheduler (overrides ``[cluster] scheduler``).
    workers : LocalCluster worker count (overrides ``[cluster] workers``).
    force : run even if the estimate (``pipeline.plan``) says the store cannot fit the free disk or the
        peak memory this machine's RAM; without it such a job is refused with a UserError.
    """
    if not isinstance(config, JobConfig):
        config = load_config(config)
    job = JobDir(out)
    scene = _check_size(config, job, scheduler, workers) if not force else None
    job.root.mkdir(parents=True, exist_ok=True)
    job.claim(f"run {config.source}")
    try:
        atomic_write_bytes(job.config_path, dump_config(config).encode())
        result = JobResult(job_dir=job.root, images=[])
        t = {}

        t0 = time.perf_counter()
        job.set_status(stage="voxelize", finished=False)
        vox = voxelize_stage(config, job, verbose, scene=scene)
        t["voxelize"] = time.perf_counter() - t0
        result.voxels = vox.n

        for attempt in range(RETRACE_ATTEMPTS + 1):
            t0 = time.perf_counter()
            with open_client(
                workers if workers is not None else config.cluster.workers, scheduler or config.cluster.scheduler
            ) as client:
                t["cluster_start"] = t.get("cluster_start", 0.0) + time.perf_counter() - t0
                t0 = time.perf_counter()
                vis = visibility_stage(config, job, vox, client, verbose)
                t["visibility"] = t.get("visibility", 0.0) + time.perf_counter() - t0
            result.directions = int(len(vis.offsets))
            result.visibility_reused = result.visibility_reused if attempt else vis.reused
            result.shards_computed += vis.shards_computed

            t0 = time.perf_counter()
            try:
                rad = propagation_stage(config, job, vox, vis, verbose)
            except ChunkDamage as err:
                # a chunk that checked out before the propagation and not while it read it: the sweeps
                # check every chunk, so the checkpoints so far come from good data and are kept
                if err.shard is None or attempt == RETRACE_ATTEMPTS:
                    raise
                job.found_damage(f"{err}; shard {err.shard} is traced again and the propagation resumes from "
                                 "its last checkpoint", verbose)
                drop_shard_marker(job, vis.key, err.shard)
                continue
            finally:
                t["propagate"] = t.get("propagate", 0.0) + time.perf_counter() - t0
            break
        result.damage = list(job.damage)
        result.iterations = rad.iterations
        result.converged = bool(rad.history and rad.history[-1]["bound"] < config.propagation.tolerance)

        t0 = time.perf_counter()
        job.set_status(stage="render")
        result.images = render_stage(config, job, vox, rad.b, verbose)
        t["render"] = time.perf_counter() - t0

        result.timings = t
        store_bytes = sum(p.stat().st_size for p in job.store_path.rglob("*") if p.is_file())
        atomic_write_json(job.root / "timings.json", {"seconds": t, "store_bytes": store_bytes, "voxels": vox.n})
        job.set_status(stage="done", finished=True, store_bytes=store_bytes)
        say(
            "done         " + ", ".join(f"{k} {v:.1f}s" for k, v in t.items()) + f"; store {store_bytes / 1e6:.1f} MB",
            verbose,
        )
        for exr, png in result.images:
            say(f"images       {png}\n             {exr}", verbose)
        return result
    finally:
        job.release()


def _check_size(config, job, scheduler, workers):
    """Refuse (UserError) a job that cannot fit this machine's disk or RAM, before any heavy work; returns the
    loaded scene for the voxelization."""
    from pipeline.plan import check_fits, estimate, store_bytes_on_disk
    from pipeline.scene import load_scene

    scene = load_scene(config)
    remote = bool(scheduler or config.cluster.scheduler)
    plan = estimate(config, workers=workers, scene=scene, remote_workers=remote)
    check_fits(plan, job.root, store_bytes_on_disk(job.store_path))
    return scene


def resume(job_dir, *, scheduler: str | None = None, workers: int | None = None, verbose=True,
           force=False) -> JobResult:
    """Finish an interrupted job from its own resolved config."""
    job = JobDir(job_dir)
    if not job.config_path.is_file():
        raise FileNotFoundError(f"{job.root}: not a job directory (no config.toml)")
    return run(load_config(job.config_path), job.root, scheduler=scheduler, workers=workers, verbose=verbose,
               force=force)


def status(job_dir) -> dict:
    """Stage, shards done, last residual and liveness of a job directory."""
    job = JobDir(job_dir)
    if not job.config_path.is_file():
        raise FileNotFoundError(f"{job.root}: not a job directory (no config.toml)")
    info = dict(job.status())
    owner = job.owner()
    info["running"] = bool(owner and owner.get("alive"))
    if owner:
        for k in ("pid", "host", "start", "command", "lease_age"):
            info[k] = owner.get(k)
    timings = job.root / "timings.json"
    if timings.is_file():
        info["timings"] = json.loads(timings.read_text())
    return info
