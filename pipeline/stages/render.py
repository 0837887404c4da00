"""Stage 5, render: ray-cast every camera into the voxel octree; linear EXR, a tone-mapped PNG, and a
false-colour map of the illuminance on the surfaces seen (``images/NAME_lux.png``, its scale in
``images/false_colour.json``)."""

from __future__ import annotations

import os
import time

import numpy as np

from pipeline.config import JobConfig
from pipeline.compiling import notice
from pipeline.progress import Progress, say
from pipeline.stages.voxelize import Voxels
from pipeline.stores import JobDir
from workers import jit
from workers.bundles import Octree


FALSE_COLOUR_JSON = "false_colour.json"
# pixels of one call of the renderer: a larger image is cast in bands of rows, each a step of its progress line
BAND_PIXELS = 1 << 18


def in_bands(cast, dirs, bar=None):
    """``cast(dirs)`` of the ``(H, W, 3)`` camera rays, band of rows by band (each pixel's value is its own).

    ``bar(bands)``, if given, returns a :class:`pipeline.progress.Progress` told each band.
    """
    rows = max(1, BAND_PIXELS // max(dirs.shape[1], 1))
    starts = range(0, max(dirs.shape[0], 1), rows)
    progress = bar(len(starts)) if bar is not None and len(starts) > 1 else None
    bands = []
    for r0 in starts:
        bands.append(cast(dirs[r0 : r0 + rows]))
        if progress is not None:
            progress.update(1)
    return bands[0] if len(bands) == 1 else np.concatenate(bands)


def render_stage(config: JobConfig, job: JobDir, vox: Voxels, b: np.ndarray, verbose=True, h=None):
    """Render every camera of the config from ``b (N, 3)`` W/m^2 (and, given the irradiance ``h (N, 3)``,
    its illuminance in false colour); returns ``[(exr path, png path)]``."""
    from pipeline.images import false_colour, nice_top, path_inside, tonemap, write_exr, write_png
    from pipeline.stores import atomic_write_json
    from pipeline.scene import scene_sky
    from workers.results import illuminance
    from workers.sky import scaled
    from workers.render import camera_rays, render

    jit.set_threads(os.cpu_count())
    if config.cameras:
        notice("render", "render", verbose=verbose)
    radiance = (b / np.pi).astype(np.float32)
    background = scaled(scene_sky(config.scene), 1.0 / np.pi)  # the sky's radiance
    # every output path checked before the first camera renders
    outputs = [(path_inside(job.root, job.images.name, f"{cam.name}.exr"),
                path_inside(job.root, job.images.name, f"{cam.name}.png")) for cam in config.cameras]
    paths = []
    scales = {}
    lux = None if h is None else np.repeat(illuminance(h)[:, None], 3, axis=1).astype(np.float32)
    for cam, (exr, png) in zip(config.cameras, outputs):
        t0 = time.perf_counter()
        origin, dirs = camera_rays(cam.position, cam.look_at, cam.up, cam.fov, cam.width, cam.height)
        octree = Octree(vox.children, vox.depth, np.array(vox.grid.dims, np.int64))
        bar = lambda total: Progress("render", total, " bands", enabled=verbose, delay=3.0)  # noqa: E731
        img = in_bands(lambda band: render(octree, np.array(vox.grid.origin), vox.grid.h, radiance, vox.normal, origin,
                                           band, background, vox.count, vox.anchor), dirs, bar)
        write_exr(exr, img)
        write_png(png, tonemap(img, cam.exposure))
        paths.append((exr, png))
        if lux is not None:
            # the illuminance of the surface each pixel sees, filtered as the image is; the sky shows black
            seen = in_bands(lambda band: render(octree, np.array(vox.grid.origin), vox.grid.h, lux, vox.normal, origin,
                                                band, np.full(3, np.nan), vox.count, vox.anchor), dirs, bar)[..., 0]
            top = nice_top(seen)
            lux_png = path_inside(job.root, job.images.name, f"{cam.name}_lux.png")
            write_png(lux_png, false_colour(seen, top))
            scales[cam.name] = {"png": lux_png.name, "top": top, "unit": "lux"}
        say(f"render       {cam.name}: {cam.width}x{cam.height} in {time.perf_counter() - t0:.2f}s -> {png}", verbose)
    if lux is not None and config.cameras:
        atomic_write_json(job.images / FALSE_COLOUR_JSON, scales)
    return paths
