"""The whole job, top to bottom: the one place to read the data flow.

    config -> voxelize -> visibility (dask, sharded, zarr) -> propagate (streamed) -> render

``run(config, out)`` is the Python API behind ``radiosity run``; notebooks and
scripts call it the same way.  Calling it again on the same job directory
resumes: finished visibility shards and propagation sweeps are kept, and a
config that changes only materials or lights reuses the visibility store.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from pipeline.cluster import check_workers, open_client, refuse_unguarded_script, security_for
from pipeline.config import JobConfig, dump_config, load_config
from pipeline.errors import directory_error, disk_full, is_disk_full, user_message
from pipeline.progress import say
from pipeline.stages import outputs_stage, propagation_stage, render_stage, visibility_stage, voxelize_stage
from pipeline.report import write_report
from pipeline.scenarios import JOB_ROW, check_scenarios, open_scenario, scenario_config, scenario_voxels
from pipeline.scenarios import write_materials
from pipeline.scenarios import write_summary as write_scenarios_summary
from pipeline.stages.sensors import sensors_stage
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
    energy: dict = field(default_factory=dict)  # the power balance (pipeline.stages.outputs, energy.json)
    sensors: dict = field(default_factory=dict)  # per sensor set its figures (pipeline.stages.sensors)
    scenarios: dict = field(default_factory=dict)  # per [[scenarios]] name its ScenarioResult


@dataclass
class ScenarioResult:
    """What one lighting scenario produced (``pipeline.scenarios``): its folder ``JOBDIR/scenarios/NAME``,
    images, sweeps, whether they converged, its energy balance and sensor figures, its seconds."""

    folder: Path
    images: list
    iterations: int
    converged: bool
    energy: dict
    sensors: dict
    seconds: float


def default_job_dir(config_path) -> Path:
    """``./radiosity-<config stem>`` in the current directory."""
    return Path.cwd() / f"radiosity-{Path(config_path).stem}"


def run(config: JobConfig | str | Path, out, *, scheduler: str | None = None, workers: int | None = None, verbose=True,
        force=False, view_factors=False) -> JobResult:
    """Run (or resume) a job.

    Parameters
    ----------
    config : a JobConfig, or the path of a TOML job config.
    out : job directory; created if missing.
    scheduler : address of an existing dask scheduler (overrides ``[cluster] scheduler``).
    workers : LocalCluster worker count (overrides ``[cluster] workers``).
    force : run even if the estimate (``pipeline.plan``) says the store cannot fit the free disk or the
        peak memory this machine's RAM; without it such a job is refused with a UserError.
    view_factors : also write the surfaces' view factors (``pipeline.stages.outputs``).
    """
    if not isinstance(config, JobConfig):
        config = load_config(config)
    check_workers(workers)
    if not (scheduler or config.cluster.scheduler):
        refuse_unguarded_script()  # before any work: the LocalCluster's workers would never start
    job = JobDir(out)
    scene = _check_size(config, job, scheduler, workers) if not force else None
    _prepare_job_dir(job.root)
    job.claim(f"run {config.source}")
    sizes = {}
    try:
        atomic_write_bytes(job.config_path, dump_config(config).encode())
        result = JobResult(job_dir=job.root, images=[])
        t = {}
        job.set_status(stage="voxelize", finished=False, failed=False, error=None)
        address = scheduler or config.cluster.scheduler

        def start_cluster(stack):
            t0 = time.perf_counter()
            client = stack.enter_context(open_client(
                workers if workers is not None else config.cluster.workers, address,
                connect_timeout=config.cluster.connect_timeout,
                security=security_for(config.cluster.tls_ca_file, config.cluster.tls_cert, config.cluster.tls_key),
            ))
            t["cluster_start"] = t.get("cluster_start", 0.0) + time.perf_counter() - t0
            return client

        with contextlib.ExitStack() as cluster:
            # an existing scheduler is reached first: a bad or unreachable
            # address fails the job in seconds, before the voxelization's
            # minutes; a LocalCluster starts after it, so that a bad mesh
            # fails without waiting for worker processes
            client = start_cluster(cluster) if address else None
            t0 = time.perf_counter()
            vox = voxelize_stage(config, job, verbose, scene=scene)
            t["voxelize"] = time.perf_counter() - t0
            result.voxels = vox.n
            _warn_if_dark(config, vox)
            check_scenarios(config, vox.material_names, vox.exitance)  # before the visibility's minutes
            sizes["visibility"] = _visibility_bytes(vox.n, config.visibility.radius)
            client = client or start_cluster(cluster)
            t0 = time.perf_counter()
            vis = visibility_stage(config, job, vox, client, verbose)
            t["visibility"] = time.perf_counter() - t0
        result.directions = int(len(vis.offsets))
        result.visibility_reused = vis.reused
        result.shards_computed += vis.shards_computed

        def solve(cfg, folder, v, clock="propagate"):
            # A damaged chunk found by the sweeps sends the job back to the
            # visibility stage for that shard (up to RETRACE_ATTEMPTS times);
            # the cluster is closed during the propagation, which uses every core.
            nonlocal vis
            for attempt in range(RETRACE_ATTEMPTS + 1):
                t0 = time.perf_counter()
                try:
                    return propagation_stage(cfg, folder, v, vis, verbose)
                except ChunkDamage as err:
                    # a chunk that checked out before the propagation and not while it read it: the sweeps
                    # check every chunk, so the checkpoints so far come from good data and are kept
                    if err.shard is None or attempt == RETRACE_ATTEMPTS:
                        raise
                    job.found_damage(f"{err}; shard {err.shard} is traced again and the propagation resumes "
                                     "from its last checkpoint", verbose)
                    drop_shard_marker(job, vis.key, err.shard)
                finally:
                    if clock:
                        t[clock] = t.get(clock, 0.0) + time.perf_counter() - t0
                with contextlib.ExitStack() as cluster:
                    client = start_cluster(cluster)
                    t0 = time.perf_counter()
                    vis = visibility_stage(config, job, vox, client, verbose)
                    t["visibility"] += time.perf_counter() - t0
                result.shards_computed += vis.shards_computed

        rad = solve(config, job, vox)
        result.iterations = rad.iterations
        result.converged = _converged(rad, config)

        t0 = time.perf_counter()
        job.set_status(stage="outputs")
        result.energy = outputs_stage(config, job, vox, vis, rad, verbose, with_view_factors=view_factors)
        result.sensors = sensors_stage(config, job, vox, rad.b, verbose)
        t["outputs"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        job.set_status(stage="render")
        result.images = render_stage(config, job, vox, rad.b, verbose, h=rad.h)
        t["render"] = time.perf_counter() - t0

        if config.scenarios:
            t0 = time.perf_counter()
            rows = [(JOB_ROW, result.sensors, result.energy)]
            for spec in config.scenarios:
                job.set_status(stage=f"scenario {spec.name}")
                solved = _scenario(config, job, vox, vis, spec, solve, verbose)
                result.scenarios[spec.name] = solved
                rows.append((spec.name, solved.sensors, solved.energy))
            write_scenarios_summary(job, rows)
            t["scenarios"] = time.perf_counter() - t0
        result.damage = list(job.damage)

        result.timings = t
        store_bytes = sum(p.stat().st_size for p in job.store_path.rglob("*") if p.is_file())
        atomic_write_json(job.root / "timings.json", {"seconds": t, "store_bytes": store_bytes, "voxels": vox.n})
        write_report(job, config, t, {
            "elements": vox.n, "voxels": vox.voxels, "directions |Σ_R|": result.directions,
            "visibility reused": result.visibility_reused, "sweeps": result.iterations,
            "converged": result.converged, "store MB": f"{store_bytes / 1e6:.1f}"})
        job.set_status(stage="done", finished=True, store_bytes=store_bytes)
        say(
            "done         " + ", ".join(f"{k} {v:.1f}s" for k, v in t.items()) + f"; store {store_bytes / 1e6:.1f} MB",
            verbose,
        )
        for exr, png in result.images:
            say(f"images       {png}\n             {exr}", verbose)
        for name, solved in result.scenarios.items():
            say(f"scenario     {name}: {solved.folder}", verbose)
        return result
    except KeyboardInterrupt:
        raise
    except BaseException as err:
        if is_disk_full(err):
            full = disk_full(err, job.root, sizes.get("visibility"))
            _record_failure(job, full)
            raise full from err
        _record_failure(job, err)
        raise
    finally:
        job.release()


def _scenario(config, job, vox, vis, spec, solve, verbose) -> ScenarioResult:
    """Solve one lighting scenario on the job's visibility into its folder, with all of its outputs."""
    t0 = time.perf_counter()
    cfg = scenario_config(config, spec)
    folder = open_scenario(job, config, spec)
    v = scenario_voxels(vox, spec)
    changed = ", ".join(c.name for c in spec.materials) or "no material"
    say(f"scenario     {spec.name}: {changed} changed{', its own sky' if spec.scene else ''} -> {folder.root}", verbose)
    folder.set_status(stage="propagate", finished=False, failed=False, error=None)
    rad = solve(cfg, folder, v, clock=None)  # timed with the scenario as a whole
    write_materials(folder, v)
    folder.set_status(stage="outputs")
    energy = outputs_stage(cfg, folder, v, vis, rad, verbose)
    sensors = sensors_stage(cfg, folder, v, rad.b, verbose)
    folder.set_status(stage="render")
    images = render_stage(cfg, folder, v, rad.b, verbose, h=rad.h)
    seconds = time.perf_counter() - t0
    converged = _converged(rad, config)
    atomic_write_json(folder.root / "timings.json", {"seconds": {"scenario": seconds}, "voxels": vox.n})
    write_report(folder, cfg, {"scenario": seconds}, {"scenario": spec.name, "elements": vox.n, "sweeps":
                                                      rad.iterations, "converged": converged})
    folder.set_status(stage="done", finished=True)
    return ScenarioResult(folder.root, images, rad.iterations, converged, energy, sensors, seconds)


def _converged(rad, config) -> bool:
    # whether the last sweep's error bound fell below the tolerance
    return bool(rad.history and rad.history[-1]["bound"] < config.propagation.tolerance)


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


def _prepare_job_dir(root: Path):
    # a job directory that cannot be created or written fails here, in one
    # line, not in the middle of a stage
    try:
        root.mkdir(parents=True, exist_ok=True)
        (root / "state").mkdir(exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=root / "state", prefix=".probe.")
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        if is_disk_full(err):
            raise disk_full(err, root) from None
        raise directory_error(root, err) from None


def _record_failure(job: JobDir, err: BaseException):
    # `radiosity status` shows a failed job as failed, with its error line
    line = user_message(err) or f"{type(err).__name__}: {' '.join(str(err).split())}"
    try:
        job.set_status(failed=True, error=line)
    except OSError:  # a full or read-only disk: the error itself still reaches the user
        pass


def _visibility_bytes(n: int, radius: float) -> int:
    # at most N |Sigma_R| / 2 int32 entries before compression (docs/cluster.md, Sizing a job)
    from workers.sphere import discrete_sphere

    return int(n) * len(discrete_sphere(radius)[0]) // 2 * 4


def _warn_if_dark(config: JobConfig, vox):
    # with no emitting voxel and a black sky the answer is B = 0
    if any(config.scene.background) or config.scene.sky != "uniform":
        return
    emits = vox.exitance.max(axis=1) > 0  # (M,) per material
    if (emits[vox.material] & (vox.emission_weight > 0)).any():
        return
    warnings.warn(f"{config.source}: nothing emits light (no material with an exitance or MTL Ke > 0 covers a voxel) "
                  "and [scene] background is black: B is 0 everywhere and the images are black", stacklevel=3)


def resume(job_dir, *, scheduler: str | None = None, workers: int | None = None, verbose=True,
           force=False, view_factors=False) -> JobResult:
    """Finish an interrupted job from its own resolved config (``view_factors``: as :func:`run`)."""
    job = JobDir(job_dir)
    if not job.config_path.is_file():
        raise FileNotFoundError(f"{job.root}: not a job directory (no config.toml)")
    return run(load_config(job.config_path), job.root, scheduler=scheduler, workers=workers, verbose=verbose,
               force=force, view_factors=view_factors)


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
    scenarios = job.scenarios()
    if scenarios:
        info["scenarios"] = {f.name: f.status() for f in scenarios}
    return info
