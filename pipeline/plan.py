"""Sizing a job before it runs: voxels, directions, store bytes, peak memory and time per stage.

``estimate(config)`` does a cheap pass: it loads the meshes (seconds, whatever
the resolution) and sizes the grid, but does not voxelize, trace or build
the discrete sphere of a large R.

* **Voxels.** A surface of area A crossed by a grid of step h holds about
  ``A max(|n_x|, |n_y|, |n_z|) / h^2`` voxels (one per grid column along the
  plane's dominant axis); summed over the triangles, times
  ``VOXEL_FRACTION`` for what the voxelization merges (the two sides of a
  thin board, objects smaller than a voxel, touching faces).
* **Directions.** ``|Sigma_R|`` from ``workers.sphere.discrete_sphere`` up to
  ``EXACT_SPHERE_R``; beyond, ``R^2 (10.45 - 8 / R)`` (within 0.5% of the
  exact count from R = 8 to 64), and the pairs with ``v . n != 0``, a
  voxel's entries of the parallel store, ``|Sigma_R| / 2 - 2.8 R``.
* **Entries** of the visibility store: N times the front directions (walk:
  the row width W = |Sigma_R| / 2 for every voxel, padding included; parallel
  lines: N (|Sigma_R| / 2 - 2.8 R)).
* **Bytes, memory and time** are those figures times the constants of
  :data:`CALIBRATION`, fitted on measured jobs (``python -m bench.plan_check``;
  docs/sizing.md has the table of estimate against measured).

Times are per core: a constant is the seconds one core spends on one entry
(or pair, or voxel) on the machine the constants were measured on; the
estimate divides by the cores the stage runs on (the LocalCluster's workers
for the visibility, every core for the sweeps).  Another machine is faster
or slower by roughly its single-core speed and memory bandwidth against
that one (docs/sizing.md).
"""

from __future__ import annotations

import math
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from pipeline.config import JobConfig
from pipeline.errors import UserError

GiB = 2**30

# R up to which the plan builds the discrete sphere itself (107 (2R + 3)^3 bytes: 40 MB at R = 30)
EXACT_SPHERE_R = 40

# Every constant of the estimate, in one place.  Counts, bytes and memory were
# fitted on the jobs of ``python -m bench.plan_check --run``; the times (per
# core) on the runs of a machine doing nothing else, the headline run of the
# living room at scale 1 above all: a 2-core AMD EPYC VM, 23.5 GiB RAM,
# Python 3.11, numba 0.68, zarr 3.1.  docs/sizing.md has the table.
CALIBRATION = {
    # N / (sum over triangles of area * max |n_i| / h^2)
    "voxel_fraction": 0.9,
    # bytes on disk per visibility entry: a + b log2(N) (the entries are voxel ids)
    "parallel_bytes_per_entry": (0.0, 0.072),
    "walk_bytes_per_entry": (0.0, 0.06),
    # bytes on disk per voxel outside the visibility store (voxels/*, B, buried, octree)
    "store_bytes_per_voxel": 60.0,
    # core-seconds of the visibility: per entry, and per direction pair (parallel: its lines)
    "parallel_core_s_per_entry": 100e-9,
    "parallel_core_s_per_pair": 1.2e-3,
    "walk_core_s_per_entry": 600e-9,
    # seconds of a job whatever its size outside its stages: imports, cluster start and close, render
    "startup_s": 6.0,
    # seconds of the visibility stage whatever its size: workers load the kernels, the store is created
    "visibility_fixed_s": 4.0,
    # core-seconds of a sweep per entry read (parallel: decode and gather; walk: a row entry)
    "parallel_sweep_core_s_per_entry": 8.7e-9,
    "walk_sweep_core_s_per_entry": 8.7e-9,
    # seconds of the propagation whatever its size (weights, shooting set-up, the first checkpoint)
    "propagate_fixed_s": 0.5,
    # core-seconds of the propagation's set-up per voxel and per direction (weights, Voronoi cells, shooting)
    "propagate_core_s_per_voxel": 2e-6,
    "propagate_core_s_per_direction": 2e-5,
    # core-seconds of the voxelization per voxel
    "voxelize_core_s_per_voxel": 3e-6,
    # resident bytes of one Python process with the pipeline imported (driver or dask worker)
    "process_bytes": 220e6,
    # driver bytes per voxel while voxelizing, and during the propagation (state, gather buffers)
    "voxelize_bytes_per_voxel": 100.0,
    "propagate_bytes_per_voxel": 300.0,
    # per Anderson depth: x and S(x) of each remembered sweep, (N, 3) float64 each
    "anderson_bytes_per_voxel": 48.0,
    # a worker's bytes per voxel of the scene (octree, neighbour lists, inputs) and per entry of its task
    "worker_bytes_per_voxel": 120.0,
    "worker_bytes_per_task_entry": 12.0,
    # the driver's transient while building Sigma_R (before the tasks run): bytes per point of its
    # (2R + 3)^3 box (tracemalloc of workers.sphere.discrete_sphere)
    "sphere_bytes_per_point": 107.0,
    # sweeps: ln(tolerance) / ln(rho) times this per method and accelerator
    "sweeps_factor": {"jacobi": 1.0, "gauss-seidel": 0.6, "extrapolate": 0.6, "anderson": 0.5},
}


@dataclass
class Plan:
    """What a job will take, estimated (see the module docstring).

    Figures: voxels N, directions |Sigma_R|, front directions per voxel,
    visibility entries, bytes (store on disk, peak resident memory summed over
    the driver and the workers), seconds per stage, sweeps.
    """

    source: str
    method: str
    resolution: int
    radius: float
    grid: tuple
    voxel_size: float
    triangles: int
    voxels: int
    directions: int
    front: int
    entries: int
    store_bytes: int
    peak_bytes: int
    sweeps: int
    workers: int
    peak_by_stage: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)

    def as_dict(self):
        return asdict(self)

    def table(self) -> str:
        """The estimate as a small text table."""
        rows = [
            ("config", self.source),
            ("grid", f"{self.grid[0]} x {self.grid[1]} x {self.grid[2]}, voxel {self.voxel_size:.4g}, "
                     f"{self.triangles:,} triangles"),
            ("voxels", f"{self.voxels:,} (from the surface area)"),
            ("directions", f"|Sigma_R| = {self.directions:,} (R = {self.radius:g}), {self.front:,} per voxel"),
            ("entries", f"{self.entries:,} visibility entries ({self.method})"),
            ("store", _size(self.store_bytes)),
            ("peak memory", _size(self.peak_bytes, GiB) + "  (" + ", ".join(
                f"{k} {_size(v, GiB)}" for k, v in self.peak_by_stage.items()) + ")"),
            ("time", _seconds(self.seconds["total"]) + f" on {self.workers} workers  (" + ", ".join(
                f"{k} {_seconds(v)}" for k, v in self.seconds.items() if k != "total") + f"; {self.sweeps} sweeps)"),
        ]
        return "\n".join(f"{k:<12} {v}" for k, v in rows)


def _size(n, unit=None):
    if unit == GiB or n >= 10 * 1e9:
        return f"{n / GiB:,.2f} GiB"
    return f"{n / 1e6:,.1f} MB"


def _seconds(s):
    return f"{s:.0f} s" if s < 120 else (f"{s / 60:.1f} min" if s < 7200 else f"{s / 3600:.1f} h")


def sphere_size(radius: float) -> tuple[int, int]:
    """(|Sigma_R|, front pairs per voxel): exact up to EXACT_SPHERE_R, else the fitted counts (module docstring)."""
    r = float(radius)
    if r <= EXACT_SPHERE_R:
        from workers.sphere import discrete_sphere

        offsets, _ = discrete_sphere(r)
        front = int(np.mean([(offsets @ e != 0).sum() for e in np.eye(3, dtype=np.int32)]) // 2)
        return len(offsets), front
    return _sphere_formula(r)


def _sphere_formula(r: float) -> tuple[int, int]:
    # fitted to the exact counts of R = 8 to 64
    d = int(round(r * r * (10.45 - 8.0 / r)))
    return d, int(d // 2 - 2.8 * r)


def surface_voxels(triangles: np.ndarray, h: float) -> int:
    """Estimated surface voxels of ``triangles (T, 3, 3)`` in a grid of step ``h`` (module docstring)."""
    cross = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    # |cross| / 2 is the area; max |n_i| times it is max |cross_i| / 2
    columns = 0.5 * np.abs(cross).max(axis=1).sum() / (h * h)
    return int(round(CALIBRATION["voxel_fraction"] * columns))


def _cores():
    from pipeline.cluster import default_workers

    return default_workers()


def expected_sweeps(config: JobConfig, reflectance: float) -> int:
    """Sweeps to the tolerance: ln(tolerance) / ln(rho) for the scene's area-mean reflectance rho, times the
    method's and the accelerator's factor, at least 2 and at most ``max_iterations``."""
    p = config.propagation
    f = CALIBRATION["sweeps_factor"]
    rho = min(max(reflectance, 0.05), 0.999)
    n = math.log(p.tolerance) / math.log(rho) * f.get(p.method, 1.0)
    n *= f["anderson"] if p.anderson else (f["extrapolate"] if p.extrapolate else 1.0)
    return int(max(2, min(p.max_iterations, math.ceil(n))))


def estimate(config: JobConfig, workers: int | None = None, scene=None, remote_workers=False) -> Plan:
    """Estimate a job's voxels, directions, store bytes, peak memory and time from its meshes (seconds).

    Parameters
    ----------
    config : the job's config.
    workers : LocalCluster workers (default the config's, 0: one per core).
    scene : the loaded ``pipeline.scene.Scene``, if the caller has it.
    remote_workers : the visibility runs on an existing scheduler's workers: their memory is not this
        machine's (the peak counts the driver only; the time assumes as many cores as this machine's).
    """
    from pipeline.scene import load_scene
    from pipeline.shards import pairs_per_shard, shard_voxels
    from workers.grid import grid_for_bounds

    c = CALIBRATION
    scene = load_scene(config) if scene is None else scene
    bmin, bmax = scene.bounds()
    grid = grid_for_bounds(bmin, bmax, config.voxelization.resolution)
    n = max(1, surface_voxels(scene.triangles, grid.h))
    spec = config.visibility
    d, front_pairs = sphere_size(spec.radius)
    pairs = d // 2
    workers = workers if workers is not None else config.cluster.workers
    workers = workers or _cores()
    cores = _cores()
    log_n = math.log2(max(n, 2))

    if spec.method == "parallel":
        front = front_pairs
        entries = n * front
        a, b = c["parallel_bytes_per_entry"]
        vis_core_s = entries * c["parallel_core_s_per_entry"] + pairs * c["parallel_core_s_per_pair"]
        sweep_core_s = entries * c["parallel_sweep_core_s_per_entry"]
        task_entries = pairs_per_shard(spec, n, pairs, workers) * n
    else:
        front = d // 2
        entries = n * front
        a, b = c["walk_bytes_per_entry"]
        vis_core_s = entries * c["walk_core_s_per_entry"]
        sweep_core_s = entries * c["walk_sweep_core_s_per_entry"]
        task_entries = min(shard_voxels(spec, n, workers), n) * front
    store = entries * (a + b * log_n) + n * c["store_bytes_per_voxel"]

    area = _areas(scene)
    rho = [m.reflectance for m in scene.materials]
    mean_rho = float(sum(area[i] * max(rho[i]) for i in range(len(rho))) / max(sum(area), 1e-300))
    sweeps = expected_sweeps(config, mean_rho)

    proc = c["process_bytes"]
    sphere = c["sphere_bytes_per_point"] * (2 * math.floor(spec.radius) + 3) ** 3
    p = config.propagation
    peak = {
        "voxelize": proc + n * c["voxelize_bytes_per_voxel"],
        # the driver builds Sigma_R before the tasks start: the larger of the two phases
        "visibility": proc + (0 if remote_workers else workers * proc) + max(sphere, 0 if remote_workers else workers * (
            n * c["worker_bytes_per_voxel"] + task_entries * c["worker_bytes_per_task_entry"])),
        "propagate": proc + n * (c["propagate_bytes_per_voxel"] + p.anderson * c["anderson_bytes_per_voxel"]),
    }
    seconds = {
        "start": c["startup_s"],
        "voxelize": n * c["voxelize_core_s_per_voxel"],
        "visibility": c["visibility_fixed_s"] + vis_core_s / max(1, min(workers, cores)),
        "propagate": c["propagate_fixed_s"] + (sweeps * sweep_core_s + n * c["propagate_core_s_per_voxel"]
                      + d * c["propagate_core_s_per_direction"]) / cores,
    }
    seconds["total"] = sum(seconds.values())
    return Plan(
        source=str(config.source), method=spec.method, resolution=config.voxelization.resolution,
        radius=float(spec.radius), grid=tuple(int(x) for x in grid.dims), voxel_size=float(grid.h),
        triangles=int(len(scene.triangles)), voxels=int(n), directions=int(d), front=int(front),
        entries=int(entries), store_bytes=int(store), peak_bytes=int(max(peak.values())), sweeps=sweeps,
        workers=int(workers), peak_by_stage={k: int(v) for k, v in peak.items()}, seconds=seconds,
    )


def _areas(scene):
    cross = np.cross(scene.triangles[:, 1] - scene.triangles[:, 0], scene.triangles[:, 2] - scene.triangles[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    return np.bincount(scene.triangle_material, weights=area, minlength=len(scene.materials))


def _existing(path: Path) -> Path:
    path = Path(path).resolve()
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def check_fits(plan: Plan, job_root, existing_store_bytes: int = 0):
    """Raise UserError, with the figures on one line, if the job's store cannot fit the free disk of
    ``job_root``'s file system or its peak memory cannot fit this machine's RAM.

    ``existing_store_bytes``: what the job directory's store already holds
    (a resumed or relit job needs only the rest).  Memory is compared with
    the available memory (``psutil.virtual_memory().available``), the RAM
    that is free now or can be freed from caches.
    """
    import psutil

    root = Path(job_root)
    free = shutil.disk_usage(_existing(root)).free
    need = max(0, plan.store_bytes - existing_store_bytes)
    problems = []
    if need > free:
        problems.append(f"its store needs about {_size(need)} and {_existing(root)} has {_size(free)} free")
    mem = psutil.virtual_memory()
    if plan.peak_bytes > mem.available:
        problems.append(f"its peak memory is about {_size(plan.peak_bytes, GiB)} and this machine has "
                        f"{_size(mem.available, GiB)} available of {_size(mem.total, GiB)}")
    if problems:
        raise UserError(
            f"{plan.source}: job does not fit: " + "; ".join(problems)
            + f" ({plan.voxels:,} voxels, |Sigma_R| = {plan.directions:,}; see `radiosity plan`); "
            "lower [voxelization] resolution or [visibility] radius, or pass --force"
        )


def store_bytes_on_disk(store: Path) -> int:
    """Bytes of the files under ``store`` (0 if there is none)."""
    store = Path(store)
    if not store.is_dir():
        return 0
    return sum(f.stat().st_size for f in store.rglob("*") if f.is_file())
