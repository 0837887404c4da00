"""Reading a finished job: its store opened read-only, and the arrays a reference needs."""

from __future__ import annotations

import numpy as np

from pipeline import schema


def open_store(job_dir):
    """The job's zarr group, read-only, and its :class:`pipeline.stores.JobDir`."""
    import zarr

    from pipeline.stores import JobDir

    job = JobDir(job_dir)
    return zarr.open_group(str(job.store_path), mode="r"), job


def load_job(job_dir) -> dict:
    """The arrays of a finished job that the comparison needs (numpy), and its scene.

    Returns a dict: ``config`` (:class:`pipeline.config.JobConfig`), ``scene``
    (:class:`pipeline.scene.Scene`), ``ijk (N, 3)``, ``position (N, 3)`` and
    ``normal (N, 3)`` float64, ``material (N,)``, ``b (N, 3)`` float64 W/m^2,
    ``voxel_size`` (world) and ``material_names``.  Raises FileNotFoundError
    for a directory that is no job or a job without radiosity yet.
    """
    from pipeline.config import load_config
    from pipeline.scene import load_scene
    from pipeline.stores import JobDir

    job = JobDir(job_dir)
    if not job.config_path.is_file():
        raise FileNotFoundError(f"{job.root}: not a job directory (no config.toml)")
    group, _ = open_store(job_dir)
    if schema.RADIOSITY_B.name not in group:
        raise FileNotFoundError(f"{job.root}: job has no {schema.RADIOSITY_B.name} yet: run or resume it first")
    config = load_config(job.config_path)
    return {
        "config": config,
        "scene": load_scene(config),
        "ijk": np.asarray(group[schema.VOXELS_IJK.name][...]),
        "position": np.asarray(group[schema.VOXELS_POSITION.name][...], np.float64),
        "normal": np.asarray(group[schema.VOXELS_NORMAL.name][...], np.float64),
        "material": np.asarray(group[schema.VOXELS_MATERIAL.name][...]),
        "b": np.asarray(group[schema.RADIOSITY_B.name][...], np.float64),
        "voxel_size": float(group.attrs["voxel_size"]),
        "material_names": tuple(group.attrs["material_names"]),
    }
