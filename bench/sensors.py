"""Sensor points of the default Cornell job against Mitsuba 3's irradiance meters.

    python -m bench.sensors                 # runs the default job in a temporary directory
    python -m bench.sensors --job JOBDIR    # a finished default job
    python -m bench.sensors --no-docs       # measure and print only

Three grids of the Cornell box (``configs/cornell_box/cornell_box.toml``,
default settings), 50 mm cells 50 mm inside the walls: on the floor facing
up (y = 1 mm), and at y = 400 mm (above both blocks) facing up and facing
down.  Each point's irradiance from the job's stored B (``pipeline.open(...)
.probe``, 4096 rays) against Mitsuba's at the same point and direction
(``reference.mitsuba.irradiance_at_points``, 4096 paths in 8 passes).
Points Mitsuba finds dark (under 2% of the grid's mean: inside a block) are
counted and left out.  Reported per grid: points, the RMSE of the relative
error, the largest |error|, and the largest beyond ``EDGE`` voxels of every
surface but the grid's own plane (away from the blocks' feet and the walls'
corners, where a voxel's staircase is on the scale of the distance), the
grids' means and the mean's error, and Mitsuba's standard error.  Needs the ``reference`` extra (Mitsuba 3).
The table goes into ``docs/outputs.md`` with the date, machine, commit and command.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import click
import numpy as np

import pipeline
from bench.outputs import PAGE, PAGE_HEAD
from bench.report import ROOT, Transcript, command_line, provenance, write_docs
from pipeline.config import SensorSpec
from pipeline.scene import load_scene
from pipeline.stages.sensors import grid_points

CONFIG = ROOT / "configs" / "cornell_box" / "cornell_box.toml"
GRIDS = (("floor, facing up", "y", 1.0), ("y = 400 mm, facing up", "y", 400.0),
         ("y = 400 mm, facing down", "-y", 400.0))
SPACING, MARGIN = 50.0, 50.0
EDGE = 3.0  # voxels
RAYS = SAMPLES = 4096


def measure(job_dir, say):
    from reference.mitsuba import irradiance_at_points

    results = pipeline.open(job_dir)
    scene = load_scene(results.config)
    materials = [(m.reflectance, m.exitance) for m in scene.materials]
    say(f"| grid | points | dark (left out) | RMSE % | max abs err % | points beyond {EDGE:g} voxels | their max abs "
        "err % | mean W/m² (ours / Mitsuba) | mean err % | Mitsuba stderr % | probe s | Mitsuba s |")
    say("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, axis, height in GRIDS:
        points, normals = grid_points(SensorSpec(name="g", axis=axis, height=height, spacing=SPACING, margin=MARGIN),
                                      results.bounds)
        t0 = time.perf_counter()
        ours = results.probe(points, normals, rays=RAYS)
        t_probe = time.perf_counter() - t0
        ref = irradiance_at_points(scene.triangles, scene.triangle_material, materials, points, normals,
                                   results.grid.h, samples=SAMPLES, passes=8)
        # the luminance-weighted channels: one figure per point
        w = np.array([0.265, 0.670, 0.065])
        a, b, se = ours @ w, ref["e"] @ w, ref["stderr"] @ w
        lit = b > 0.02 * b.mean()
        rel = a[lit] / b[lit] - 1
        far = _clearance(scene.triangles, points, normals) > EDGE * results.grid.h
        rel_far = a[lit & far] / b[lit & far] - 1
        say(f"| {name} | {int(lit.sum())} | {int((~lit).sum())} | {100 * np.sqrt(np.mean(rel ** 2)):.2f} | "
            f"{100 * np.abs(rel).max():.2f} | {len(rel_far)} | {100 * np.abs(rel_far).max():.2f} | "
            f"{a[lit].mean():.4g} / {b[lit].mean():.4g} | "
            f"{100 * (a[lit].mean() / b[lit].mean() - 1):+.2f} | {100 * np.median(se[lit] / b[lit]):.2f} | "
            f"{t_probe:.1f} | {ref['seconds']:.1f} |")


def _clearance(triangles, points, normals):
    """``(P,)`` distance from each point to the nearest triangle not lying in the point's own plane
    (parallel to it within a degree and within 5 mm of the point's height: the floor under a floor grid)."""
    import trimesh
    from scipy.spatial import cKDTree

    tri = np.asarray(triangles, np.float64)
    face = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    face /= np.linalg.norm(face, axis=1, keepdims=True)
    n = np.asarray(normals[0], np.float64)
    offset = np.abs((tri[:, 0] - points[0]) @ n)
    own = (np.abs(face @ n) > np.cos(np.radians(1.0))) & (offset < 5.0)
    mesh = trimesh.Trimesh(tri[~own].reshape(-1, 3), np.arange(3 * int((~own).sum())).reshape(-1, 3), process=False)
    # the surface sampled every ~1 mm (no spatial index needed): near enough for a clearance of voxels
    samples, _ = trimesh.sample.sample_surface(mesh, int(mesh.area) + 1, seed=0)
    return cKDTree(samples).query(points)[0]


@click.command()
@click.option("--job", "job_dir", type=click.Path(file_okay=False, exists=True), default=None,
              help="a finished job of configs/cornell_box/cornell_box.toml (default: run it)")
@click.option("--docs/--no-docs", "write", default=True, show_default=True, help="write the table into docs/outputs.md")
def main(job_dir, write):
    prov = provenance(command_line())
    say = Transcript()
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        if job_dir is None:
            t0 = time.perf_counter()
            job_dir = pipeline.run(CONFIG, Path(tmp) / "job", verbose=False).job_dir
            print(f"default job {time.perf_counter() - t0:.0f} s", flush=True)
        say(f"Relative error of the irradiance (luminance-weighted channels) against Mitsuba 3 at the same points; "
            f"{RAYS} rays a point ({SAMPLES} Mitsuba paths), {SPACING:g} mm cells {MARGIN:g} mm inside the walls.")
        say()
        measure(job_dir, say)
    say()
    say(f"{time.perf_counter() - start:.0f} s in all.")
    if write:
        if not PAGE.is_file():
            PAGE.write_text(PAGE_HEAD)
        write_docs("sensors", say.text(), prov.command, page=PAGE, title="Cornell box sensors against Mitsuba 3",
                   prov=prov)


if __name__ == "__main__":
    main()
