"""An office under the CIE overcast sky: sensor grids and daylight factors against Mitsuba 3.

    python -m bench.daylight            # measure, print, write docs/outputs.md
    python -m bench.daylight --no-docs  # measure and print only

The office of :mod:`reference.office` (5 x 4 x 3 m, a window onto the
overcast sky and the ground, a desk, a cabinet, a ceiling panel), with the
default visibility (parallel lines, one element a voxel) at resolutions 48
and 64 and the walk's surface elements at 48, R = 20.  Two
grids, 0.5 m cells 0.25 m inside the walls: the work plane at 0.8 m (its
points over the desk lie 5 cm above the desk's top, inside the top's
voxels) and the floor at 1 cm, both facing up.  Each point's irradiance and
daylight factor from the job's sensors against Mitsuba's irradiance meter at
the same point (``reference.mitsuba.irradiance_at_points``, 4096 paths, the
same sky as an environment map).  Points Mitsuba finds dark (inside the desk
or the cabinet) are counted and left out.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import click
import numpy as np

import pipeline
from bench.outputs import PAGE, PAGE_HEAD
from bench.report import Transcript, command_line, provenance, write_docs
from pipeline.scene import load_scene, scene_sky
from reference import office
from workers.results import illuminance
from workers.sky import horizontal_irradiance

GRIDS = (("work plane 0.8 m", 0.8), ("floor 0.01 m", 0.01))
SAMPLES = 4096


def rows(tmp, resolution, say, method="parallel", elements=False):
    from reference.mitsuba import irradiance_at_points

    sensors = [{"name": f"g{k}", "axis": "z", "height": h, "spacing": 0.5, "margin": 0.25, "rays": 4096}
               for k, (_, h) in enumerate(GRIDS)]
    config = office.office_config(Path(tmp) / f"office{resolution}{method}", resolution=resolution, sensors=sensors,
                                  method=method, elements=elements)
    t0 = time.perf_counter()
    result = pipeline.run(config, config.source.parent / "job", verbose=False)
    seconds = time.perf_counter() - t0
    scene = load_scene(config)
    sky = scene_sky(config.scene)
    materials = [(m.reflectance, m.exitance) for m in scene.materials]
    eh = illuminance(horizontal_irradiance(sky))
    for k, (name, _) in enumerate(GRIDS):
        z = np.load(result.job_dir / "sensors" / f"g{k}.npz")
        ref = irradiance_at_points(scene.triangles, scene.triangle_material, materials, z["points"], z["normals"],
                                   result_h(result), samples=SAMPLES, passes=8, background=sky)
        a, b = illuminance(z["irradiance"]), illuminance(ref["e"])
        lit = b > 0.02 * b.mean()
        rel = a[lit] / b[lit] - 1
        (x0, x1), (y0, y1), _ = office.DESK
        p = z["points"]
        desk = lit & (p[:, 0] > x0) & (p[:, 0] < x1) & (p[:, 1] > y0) & (p[:, 1] < y1)
        over = (f"{100 * np.abs(a[desk] / b[desk] - 1).max():.2f} ({int(desk.sum())})" if name.startswith("work")
                else "-")
        model = f"{method}, {'surface elements' if elements else 'one element a voxel'}"
        say(f"| {resolution} | {model} | {name} | {int(lit.sum())} | {int((~lit).sum())} | {100 * np.sqrt(np.mean(rel ** 2)):.2f} "
            f"| {100 * np.abs(rel).max():.2f} | {100 * (a[lit].mean() / b[lit].mean() - 1):+.2f} | "
            f"{100 * a[lit].mean() / eh:.2f} / {100 * b[lit].mean() / eh:.2f} | "
            f"{100 * np.median(illuminance(ref['stderr'])[lit] / b[lit]):.2f} | {over} | {seconds:.0f} |")


def result_h(result):
    return pipeline.open(result.job_dir).grid.h


@click.command()
@click.option("--docs/--no-docs", "write", default=True, show_default=True, help="write the table into docs/outputs.md")
def main(write):
    prov = command_line()
    prov = provenance(prov)
    say = Transcript()
    start = time.perf_counter()
    say("Illuminance of each grid point against Mitsuba 3 under the same CIE overcast sky (E_h = 100 W/m² on "
        f"an unobstructed plane, ground 0.2) and panel; {SAMPLES} Mitsuba paths, 4096 rays a point. Daylight "
        "factor: the grid's mean illuminance over the unobstructed horizontal one (with the panel's light).")
    say()
    say("| resolution | model | grid | points | dark (left out) | RMSE % | max abs err % | mean err % | mean "
        "daylight factor % (ours / Mitsuba) | Mitsuba stderr % | max abs err % over the desk (points) | job s |")
    say("|---|---|---|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for resolution in (48, 64):
            rows(tmp, resolution, say)
        rows(tmp, 48, say, "walk", True)
    say()
    say(f"{time.perf_counter() - start:.0f} s in all.")
    if write:
        if not PAGE.is_file():
            PAGE.write_text(PAGE_HEAD)
        write_docs("daylight", say.text(), prov.command, page=PAGE, title="An office under the overcast sky "
                   "against Mitsuba 3", prov=prov)


if __name__ == "__main__":
    main()
