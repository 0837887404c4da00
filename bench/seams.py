"""Leaks at seams, thin walls and flipped sheets: the targets of surface elements, measured.

    python -m bench.seams            # resolutions 24, 48, 96 (thin walls 48, 96)
    python -m bench.seams --quick    # resolutions 24, 48 (thin walls 48): a few minutes on 2 cores
    python -m bench.seams --no-docs  # measure and print only

Scenes are those of :mod:`reference.sealed`, every one with both visibility
methods (the walk with Gauss-Seidel sweeps, parallel lines with Jacobi),
R = 8 at resolution 24 and 12 above:

* **Sealed office** (:func:`reference.sealed.sealed_office`): six separate
  quads, one closed mesh, the quads with a box standing on the floor, and
  the quads and the box tilted by 17 degrees.  Each job runs with a black
  background and again (same job directory, same visibility store) under a
  sky of 10^4 W/m^2.  Over the interior elements
  (:func:`reference.sealed.interior`): how many differ, the largest
  |B_sky - B_0| over the sky's exitance and over the room's median B_0, and
  whether B is bit-identical (the target).
* **Thin walls** (:func:`reference.sealed.thin_wall_room`): a wall 1/2,
  1/4 and 2 voxels thick, lit on one side: the largest B on the dark side
  (target: exactly 0) and the smallest on the lit side.  The room's own
  surfaces run on inside the wall, so the 2-voxel wall measures the contact.
* **Flipped sheets**: an open floor under a light
  (:func:`reference.sealed.flipped_sheet`) and the sealed office with its
  floor quad flipped, each against the same scene unflipped: the largest
  relative difference of B over the floor's elements and over the rest,
  elements paired by position and normal up to sign
  (:func:`reference.sealed.match_elements`; target 1e-6).

Elements are the rows of the stored arrays, voxels their distinct voxels.
The tables go into ``docs/seams.md`` with the date, machine, commit and
command (``bench.report``).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import click
import numpy as np

import pipeline
from bench.report import ROOT, Transcript, command_line, provenance, write_docs
from pipeline.cluster import local_cluster
from reference import sealed

PAGE = ROOT / "docs" / "seams.md"
PAGE_HEAD = ("# Seams, thin walls and flipped sheets\n\nWritten by `python -m bench.seams`, not by hand: the "
             "leak targets of issue 21 (surface elements), both visibility methods.\n")
RADIUS = {24: 8, 48: 12, 96: 12}
METHODS = ("walk", "parallel")
OFFICES = {
    "6 quads": dict(box_on_floor=False),
    "one mesh": dict(one_mesh=True, box_on_floor=False),
    "6 quads + box": dict(box_on_floor=True),
    "6 quads + box, tilted 17°": dict(box_on_floor=True, tilt_deg=17.0),
}
THIN = (0.5, 0.25, 2.0)  # wall thickness in voxels; at 2 the sides are apart but the room runs on inside the wall


def radius_at(resolution):
    return RADIUS.get(resolution, 12)


def office_row(name, kw, resolution, method, scheduler):
    """One sealed-office row: the black and the sky run of one store, compared on the interior."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        objects, materials = sealed.sealed_office(tmp, **kw)
        black, bright, _ = sealed.sealed_job(tmp, objects, materials, resolution=resolution,
                                             radius=radius_at(resolution), visibility=method, scheduler=scheduler,
                                             cameras=[sealed.office_camera(kw.get("tilt_deg", 0.0))])
        seconds = time.perf_counter() - t0
    mask = sealed.interior(black, kw.get("tilt_deg", 0.0), box=sealed.BOX if kw.get("box_on_floor", True) else None)
    f = sealed.sky_leak(black, bright, mask)
    return (f"| {name} | {resolution} | {radius_at(resolution)} | {method} | {f['elements']} | {f['voxels']} | "
            f"{f['interior']} | {f['differ']} | {f['of_sky']:.3g} | {f['of_median']:.3g} | {f['median']:.3g} | "
            f"{'yes' if f['identical'] else 'no'} | {seconds:.1f} |")


def thin_row(thickness, resolution, method, scheduler):
    """One thin-wall row: the dark side's largest B, the lit side's smallest."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        objects, materials = sealed.thin_wall_room(tmp, thickness, resolution)
        config = sealed.job_config(tmp, objects, materials, resolution=resolution, radius=radius_at(resolution),
                                   visibility=method)
        result = pipeline.run(config, Path(tmp) / "job", scheduler=scheduler, verbose=False)
        s = sealed.read_store(result.job_dir)
        seconds = time.perf_counter() - t0
    dark, lit = sealed.dark_side(s, thickness, resolution)
    b = s["b"].max(axis=1)
    worst = float(b[dark].max())
    return (f"| {thickness:g} | {resolution} | {radius_at(resolution)} | {method} | {len(b)} | "
            f"{len(np.unique(s['ijk'], axis=0))} | {int(dark.sum())} | {int((b[dark] > 0).sum())} | {worst:.4g} | "
            f"{float(b[lit].min()):.4g} | {'yes' if worst == 0.0 else 'no'} | {seconds:.1f} |")


def flipped_row(name, build, resolution, method, scheduler):
    """One flipped row: the scene flipped against unflipped, over the floor's elements and the rest."""
    stores = []
    t0 = time.perf_counter()
    for flip in (False, True):
        with tempfile.TemporaryDirectory() as tmp:
            objects, materials = build(tmp, flip)
            config = sealed.job_config(tmp, objects, materials, resolution=resolution, radius=radius_at(resolution),
                                       visibility=method)
            result = pipeline.run(config, Path(tmp) / "job", scheduler=scheduler, verbose=False)
            stores.append(sealed.read_store(result.job_dir))
    seconds = time.perf_counter() - t0
    a, b = stores
    ia, ib = sealed.match_elements(a, b)
    rel = sealed.relative_difference(a["b"][ia], b["b"][ib])
    floor = a["material"][ia] == a["names"].index("floor")
    worst_floor, worst_rest = float(rel[floor].max()), float(rel[~floor].max())
    return (f"| {name} | {resolution} | {radius_at(resolution)} | {method} | {len(a['b'])} / {len(b['b'])} | "
            f"{len(ia)} | {int(floor.sum())} | {worst_floor:.3g} | {worst_rest:.3g} | "
            f"{'yes' if max(worst_floor, worst_rest) <= 1e-6 else 'no'} | {seconds:.1f} |")


def office_flipped(directory, flip):
    return sealed.sealed_office(directory, flip_floor=flip)


@click.command()
@click.option("--quick", is_flag=True, help="resolutions 24 and 48 only (thin walls 48)")
@click.option("--docs/--no-docs", "write", default=True, show_default=True, help="write the tables into docs/seams.md")
def main(quick, write):
    resolutions = (24, 48) if quick else (24, 48, 96)
    thin_resolutions = (48,) if quick else (48, 96)
    prov = provenance(command_line())
    say = Transcript()
    start = time.perf_counter()
    with local_cluster(0) as cluster:
        address = cluster.scheduler_address
        say("### Sealed office under a sky of 10^4 W/m^2 against a black one")
        say()
        say("Target: bit-identical B on every interior element (0 differ).")
        say()
        say("| office | resolution | R | method | elements | voxels | interior | differ | max ΔB / sky | "
            "max ΔB / median B | median B W/m² | identical | job s |")
        say("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for name, kw in OFFICES.items():
            for res in resolutions:
                for method in METHODS:
                    say(office_row(name, kw, res, method, address))
        say()
        say("### A wall lit on one side")
        say()
        say("½ and ¼ voxel thick: both sides in one voxel layer; 2 voxels: the sides apart, but the room's floor, "
            "ceiling and side walls run on inside the wall (a contact). Target: dark side exactly 0.")
        say()
        say("| thickness (voxels) | resolution | R | method | elements | voxels | dark elements | dark > 0 | "
            "dark max B W/m² | lit min B W/m² | exactly 0 | job s |")
        say("|---|---|---|---|---|---|---|---|---|---|---|---|")
        for thickness in THIN:
            for res in thin_resolutions:
                for method in METHODS:
                    say(thin_row(thickness, res, method, address))
        say()
        say("### Floor flipped against unflipped")
        say()
        say("Target: the same B to 1e-6 (relative, per element, largest channel).")
        say()
        say("| scene | resolution | R | method | elements (unflipped / flipped) | paired | floor paired | "
            "floor max rel. ΔB | rest max rel. ΔB | within 1e-6 | jobs s |")
        say("|---|---|---|---|---|---|---|---|---|---|---|")
        for name, build in (("open sheet", sealed.flipped_sheet), ("sealed office + box", office_flipped)):
            for res in resolutions:
                for method in METHODS:
                    say(flipped_row(name, build, res, method, address))
    say()
    say(f"{time.perf_counter() - start:.0f} s in all.")
    if write:
        if not PAGE.is_file():
            PAGE.write_text(PAGE_HEAD)
        write_docs("seams", say.text(), prov.command, page=PAGE, title="Leak targets", prov=prov)


if __name__ == "__main__":
    main()
