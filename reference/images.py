"""Mitsuba's image of a job's camera, and ours next to it with their difference."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .mitsuba import MeshScene, integrator, load_mitsuba, shapes

# Rec. 709 luminance weights of linear RGB.
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


def _perspective(mi, cam) -> dict:
    """Mitsuba's ``perspective`` sensor of a :class:`pipeline.config.Camera` (vertical fov, box filter, 1 spp)."""
    return {
        "type": "perspective",
        "fov": float(cam.fov),
        "fov_axis": "y",
        "to_world": mi.ScalarTransform4f().look_at(
            origin=[float(x) for x in cam.position], target=[float(x) for x in cam.look_at], up=[float(x) for x in cam.up]
        ),
        "film": {"type": "hdrfilm", "width": int(cam.width), "height": int(cam.height), "rfilter": {"type": "box"},
                 "pixel_format": "rgb"},
        "sampler": {"type": "independent", "sample_count": 1},
    }


def render_reference_image(job_dir, camera_name, spp=256, seed=0):
    """Mitsuba's image (linear radiance, ``(H, W, 3) float32``) of one of the job's cameras."""
    mi = load_mitsuba()
    from pipeline.config import load_config
    from pipeline.scene import load_scene
    from pipeline.stores import JobDir

    job = JobDir(job_dir)
    config = load_config(job.config_path)
    cams = {c.name: c for c in config.cameras}
    if camera_name not in cams:
        raise KeyError(f"{job_dir}: no camera {camera_name!r}; cameras: {', '.join(cams) or 'none'}")
    scene = load_scene(config)
    mesh = MeshScene(scene.triangles, scene.triangle_material, [(m.reflectance, m.exitance) for m in scene.materials],
                     config.scene.background)
    msc = mi.load_dict(
        {"type": "scene", "integrator": integrator(), "sensor": _perspective(mi, cams[camera_name]), **shapes(mi, mesh)}
    )
    return np.array(mi.render(msc, spp=int(spp), seed=int(seed)), np.float32)[..., :3]


def _box3(a):
    """3x3 box blur of an (H, W) image (edge pixels average their existing neighbours)."""
    pad = np.pad(a, 1, mode="edge")
    h, w = a.shape
    return sum(pad[i : i + h, j : j + w] for i in range(3) for j in range(3)) / 9.0


def _diff_image(ours, ref, scale=0.5):
    """Signed relative difference of luminance, both images 3x3 box-blurred first (it tames Mitsuba's pixel
    noise): red where ours is brighter, blue where darker, saturated at +-scale.  Returns (uint8 image, rel)."""
    lo = _box3(ours.astype(np.float64) @ LUMINANCE)
    lr = _box3(ref.astype(np.float64) @ LUMINANCE)
    floor = 1e-3 * max(float(np.percentile(lr, 99)), 1e-12)
    rel = (lo - lr) / np.maximum(lr, floor)
    d = np.clip(rel / scale, -1.0, 1.0)
    img = np.zeros(ours.shape, np.float64)
    img[..., 0] = np.maximum(d, 0.0)
    img[..., 2] = np.maximum(-d, 0.0)
    return np.round(255.0 * img).astype(np.uint8), rel


def render_side_by_side(job_dir, camera_name, spp=256, seed=0) -> dict:
    """Render the camera with Mitsuba and put it next to ours.

    Writes ``JOBDIR/reference/<camera>_mitsuba.exr`` (linear radiance) and
    ``JOBDIR/reference/<camera>_side_by_side.png``: our image
    (``JOBDIR/images/<camera>.exr``), Mitsuba's (both tone-mapped with the
    exposure Mitsuba's image picks) and the relative luminance difference
    (ours - Mitsuba) / Mitsuba of the 3x3-blurred images, red where ours is
    brighter, blue where darker, saturated at +-50%.  Returns the paths and
    the median and 90th percentile of the absolute relative difference over
    pixels that see the scene.
    """
    from pipeline.images import read_exr, tonemap, write_exr, write_png

    job_dir = Path(job_dir)
    ours = read_exr(job_dir / "images" / f"{camera_name}.exr")
    ref = render_reference_image(job_dir, camera_name, spp=spp, seed=seed)
    out = job_dir / "reference"
    exr = out / f"{camera_name}_mitsuba.exr"
    write_exr(exr, ref, half=False)
    p99 = float(np.percentile(ref.astype(np.float64) @ LUMINANCE, 99))
    exposure = 0.9 / p99 if p99 > 0 else 1.0
    diff8, rel = _diff_image(ours, ref)
    gap = np.full((ref.shape[0], 4, 3), 255, np.uint8)
    png = out / f"{camera_name}_side_by_side.png"
    write_png(png, np.concatenate([tonemap(ours, exposure), gap, tonemap(ref, exposure), gap, diff8], axis=1))
    seen = (ref.astype(np.float64) @ LUMINANCE) > 0
    a = np.abs(rel[seen]) if seen.any() else np.array([np.nan])
    return {"exr": exr, "png": png, "median_abs_rel_diff": float(np.median(a)), "p90_abs_rel_diff": float(np.percentile(a, 90))}
