"""Stage 4, render: ray-cast every camera into the voxel octree; linear EXR and a tone-mapped PNG."""

from __future__ import annotations

import os
import time

import numpy as np

from pipeline.config import JobConfig
from pipeline.progress import say
from pipeline.stages.voxelize import Voxels
from pipeline.stores import JobDir
from workers import jit
from workers.bundles import Octree


def render_stage(config: JobConfig, job: JobDir, vox: Voxels, b: np.ndarray, verbose=True):
    """Render every camera of the config from ``b (N, 3)`` W/m^2; returns ``[(exr path, png path)]``."""
    from pipeline.images import path_inside, tonemap, write_exr, write_png
    from workers.render import camera_rays, render

    jit.set_threads(os.cpu_count())
    radiance = (b / np.pi).astype(np.float32)
    background = np.asarray(config.scene.background, np.float64) / np.pi
    # every output path checked before the first camera renders
    outputs = [(path_inside(job.root, job.images.name, f"{cam.name}.exr"),
                path_inside(job.root, job.images.name, f"{cam.name}.png")) for cam in config.cameras]
    paths = []
    for cam, (exr, png) in zip(config.cameras, outputs):
        t0 = time.perf_counter()
        origin, dirs = camera_rays(cam.position, cam.look_at, cam.up, cam.fov, cam.width, cam.height)
        img = render(
            Octree(vox.children, vox.depth, np.array(vox.grid.dims, np.int64)), np.array(vox.grid.origin), vox.grid.h,
            radiance, vox.normal, origin, dirs, background, vox.count, vox.anchor,
        )
        write_exr(exr, img)
        write_png(png, tonemap(img))
        paths.append((exr, png))
        say(f"render       {cam.name}: {cam.width}x{cam.height} in {time.perf_counter() - t0:.2f}s -> {png}", verbose)
    return paths
