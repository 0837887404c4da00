"""What surface elements cost: the walk with one element a voxel and with ``[voxelization] elements``, side by side.

    python -m bench.elements               # the Cornell walk job and the sealed office, two turns each
    python -m bench.elements --no-write    # measure and print only

Each scene runs as ``python -m pipeline.cli run CONFIG --out JOBDIR`` (a
fresh job directory, numba's cache warm from a first untimed run of each
variant), the two variants alternating turn by turn so that the machine's
drift between hours falls on both.  Per run: the voxels and the rows
(elements) of the store, the visibility and propagation seconds and the
sweeps (``timings.json``, ``radiosity/B`` attributes), the store's bytes,
and the emitters' radiated power (emission weight times column area,
``workers.emission``) over their triangles' area.
The table (medians of the turns) goes between ``<!-- bench:elements -->``
markers of ``docs/elements.md`` with the date, machine, commit and command.
"""

from __future__ import annotations

import json
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import click
import numpy as np
import zarr

from bench.report import command_line, provenance, write_block
from pipeline import schema
from pipeline.config import dump_config, load_config

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "elements.md"
MARKERS = ("<!-- bench:elements -->", "<!-- /bench:elements -->")
CORNELL_WALK = ROOT / "configs" / "cornell_box" / "cornell_box_walk.toml"
NEW_PAGE = """# What surface elements cost

The walk with one element a voxel and with `[voxelization] elements = true`
(docs/method.md, *Surface elements*), on the same scenes, written by
`python -m bench.elements`: the voxels, the rows of the store (elements), the
visibility and propagation seconds, the sweeps, the store's bytes and the
emitters' radiated power over their meshes'.

<!-- bench:elements -->
<!-- /bench:elements -->
"""


def _variant(config_path: Path, folder: Path, elements: bool) -> Path:
    """The config with ``[voxelization] elements`` set, written to ``folder`` (absolute mesh paths)."""
    from dataclasses import replace

    config = load_config(config_path)
    config = replace(config, voxelization=replace(config.voxelization, elements=elements))
    path = folder / f"{config_path.stem}-{'elements' if elements else 'voxels'}.toml"
    path.write_text(dump_config(config))
    return path


def _office(folder: Path) -> Path:
    """The sealed office of ``reference.sealed`` (box on the floor) at resolution 48, R 12, with its camera."""
    from reference import sealed

    objects, materials = sealed.sealed_office(folder)
    config = sealed.job_config(folder, objects, materials, resolution=48, radius=12, visibility="walk",
                               cameras=[sealed.office_camera()], name="office")
    path = folder / "office.toml"
    path.write_text(dump_config(config))
    return path


def _run(config: Path, job: Path) -> dict:
    shutil.rmtree(job, ignore_errors=True)
    cmd = [sys.executable, "-m", "pipeline.cli", "run", str(config), "--out", str(job), "--force"]
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    timings = json.loads((job / "timings.json").read_text())
    g = zarr.open_group(str(job / "store.zarr"), mode="r")
    count = g[schema.ELEMENTS_COUNT.name][...]
    sweeps = int(g[schema.RADIOSITY_B.name].attrs["iterations"])
    return {"rows": int(len(count)), "voxels": int(np.count_nonzero(count)),
            "visibility": timings["seconds"]["visibility"], "propagate": timings["seconds"]["propagate"],
            "sweeps": sweeps, "bytes": int(timings["store_bytes"]), "power": _emitted_share(config, g)}


def _emitted_share(config: Path, g) -> float:
    """The emitters' radiated power over their meshes' (sum of w * column area, against the triangles' area)."""
    from pipeline.scene import load_scene
    from workers.emission import triangle_areas, voxel_area

    scene = load_scene(load_config(config))
    exitance = np.asarray(g[schema.MATERIALS_EXITANCE.name][...])
    emitting = exitance.max(axis=1) > 0
    mesh = float(triangle_areas(scene.triangles)[emitting[scene.triangle_material]].sum())
    material = g[schema.VOXELS_MATERIAL.name][...]
    w = g[schema.VOXELS_EMISSION_WEIGHT.name][...].astype(np.float64)
    h = float(g.attrs["voxel_size"])
    sel = emitting[material]
    return float((w[sel] * voxel_area(g[schema.VOXELS_NORMAL.name][...][sel])).sum() * h * h / mesh)


def measure(turns: int = 2) -> list[str]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        scenes = {"Cornell box, walk 48 / R 16": CORNELL_WALK, "sealed office + box, walk 48 / R 12": _office(tmp)}
        for label, config in scenes.items():
            variants = {e: _variant(config, tmp, e) for e in (False, True)}
            for e, path in variants.items():  # warm numba's cache for both
                _run(path, tmp / "warm")
            got = {False: [], True: []}
            for _ in range(turns):
                for e, path in variants.items():
                    got[e].append(_run(path, tmp / f"job-{int(e)}"))
            for e in (False, True):
                runs = got[e]
                med = {k: statistics.median(r[k] for r in runs) for k in ("visibility", "propagate")}
                r0 = runs[0]
                row = (f"| {label} | {'elements' if e else 'one a voxel'} | {r0['voxels']} | {r0['rows']} | "
                       f"{med['visibility']:.1f} | {med['propagate']:.1f} | {r0['sweeps']} | "
                       f"{med['propagate'] / max(r0['sweeps'], 1):.3f} | {r0['bytes'] / 1e6:.1f} | "
                       f"{r0['power']:.4f} |")
                print(row, flush=True)
                rows.append(row)
    return rows


@click.command()
@click.option("--turns", default=2, show_default=True, help="runs of each variant, alternating")
@click.option("--no-write", is_flag=True, help="print only, leave docs/elements.md alone")
def main(turns, no_write):
    """Time the walk without and with surface elements and write docs/elements.md."""
    rows = measure(turns)
    header = ["| scene | model | voxels | rows of the store | visibility s | propagate s | sweeps | s per sweep "
              "| store MB | emitted / mesh power |", "|---|---|---|---|---|---|---|---|---|---|"]
    if no_write:
        return
    prov = provenance(command_line())
    block = "\n".join([prov.markdown(), "", f"Medians of {turns} alternating turns.", "", *header, *rows])
    write_block(PAGE, *MARKERS, block, new_file=NEW_PAGE)


if __name__ == "__main__":
    main()
