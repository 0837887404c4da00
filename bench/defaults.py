"""Self-convergence on the Cornell box: error against time over resolution and R.

Runs the Cornell box (one material per part, so every part's voxels can be
told apart) at several (resolution, R) and compares the mean radiosity of
each part with the finest run of the sweep, which serves as the reference.
Prints one row per setting: N, |Sigma_R|, time of each stage, store bytes,
and the largest relative error of a part's mean B (and which part).

    python -m bench.defaults [--out bench/out/defaults] [--reference 128,30] [--write-docs]

This is self-convergence, not ground truth (``bench.speed_error`` and
``bench.cornell_radius`` measure against Mitsuba 3); it tells how far a
setting is from what more voxels and more directions would give.
``config_for`` is the config the other Cornell benches share.
"""

import json
import os
import platform
import resource
import time
from pathlib import Path

import click
import numpy as np
import zarr

import pipeline
from bench.report import Transcript, command_line, fenced, write_docs
from pipeline import schema
from pipeline.config import parse_config

ROOT = Path(__file__).resolve().parents[1]
PARTS = ROOT / "configs" / "cornell_box" / "parts"
MATERIALS = {
    "floor": ((0.725, 0.71, 0.68), (0, 0, 0)),
    "ceiling": ((0.725, 0.71, 0.68), (0, 0, 0)),
    "back": ((0.725, 0.71, 0.68), (0, 0, 0)),
    "left_red": ((0.63, 0.065, 0.05), (0, 0, 0)),
    "right_green": ((0.14, 0.45, 0.091), (0, 0, 0)),
    "short_block": ((0.725, 0.71, 0.68), (0, 0, 0)),
    "tall_block": ((0.725, 0.71, 0.68), (0, 0, 0)),
    "light": ((0.78, 0.78, 0.78), (53.40707511102649, 37.69911184307752, 12.566370614359172)),
}


def config_for(resolution, radius, out, method="walk", tolerance=1e-5):
    """The Cornell box, one material per part, at this resolution, R and visibility method."""
    raw = {
        "objects": [{"mesh": str(PARTS / f"{p}.obj"), "material": p} for p in MATERIALS],
        "materials": {p: {"reflectance": list(r), "exitance": list(e)} for p, (r, e) in MATERIALS.items()},
        "voxelization": {"resolution": resolution},
        "visibility": {"radius": radius, "method": method, "shard_voxels": 4096, "chunk_voxels": 1024},
        "propagation": {"method": "gauss-seidel" if method == "walk" else "jacobi", "max_iterations": 200,
                        "tolerance": tolerance},
    }
    return parse_config(raw, out / "bench.toml")


def part_means(job):
    g = zarr.open_group(str(job / "store.zarr"), mode="r")
    names = g.attrs["material_names"]
    b = g[schema.RADIOSITY_B.name][...].astype(np.float64)
    mat = g[schema.VOXELS_MATERIAL.name][...]
    return {names[m]: b[mat == m].mean(axis=0) for m in np.unique(mat)}


def parse_setting(text):
    """'64,20' -> (64, 20.0)."""
    res, radius = text.split(",")
    return int(res), float(radius)


def run_setting(res, radius, out):
    """Run one setting fresh; (resolution, R, pipeline result, wall s, store bytes, part means)."""
    job = out / f"res{res}-R{radius:g}"
    t0 = time.perf_counter()
    result = pipeline.run(config_for(res, radius, out), job, verbose=False)
    wall = time.perf_counter() - t0
    store_bytes = sum(p.stat().st_size for p in (job / "store.zarr").rglob("*") if p.is_file())
    print(f"  ran res {res} R {radius:g}: {wall:.1f}s", flush=True)
    return res, radius, result, wall, store_bytes, part_means(job)


@click.command()
@click.option("--out", default=str(ROOT / "bench" / "out" / "defaults"), type=click.Path(file_okay=False))
@click.option("--settings", default="32,8 32,12 48,12 48,20 64,12 64,20 64,30 96,20", help="resolution,R pairs")
@click.option("--reference", default="128,30", help="resolution,R of the reference run")
@click.option("--write-docs", "write_docs_too", is_flag=True, help="also write the table into docs/benchmarks.md (bench.report)")
def main(out, settings, reference, write_docs_too):
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = [parse_setting(s) for s in settings.split()]
    ref = parse_setting(reference)
    print(f"machine: {platform.machine()} {platform.processor()}, {len(os.sched_getaffinity(0))} cores")
    rows = [run_setting(res, radius, out) for res, radius in runs + [ref]]
    reference_means = rows[-1][5]
    say = Transcript()
    print()
    say(f"reference: resolution {ref[0]}, R {ref[1]:g}, N = {rows[-1][2].voxels}")
    say(f"{'res':>4} {'R':>4} {'N':>7} {'|S_R|':>6} {'vox s':>6} {'vis s':>6} {'prop s':>6} {'total s':>7} {'store MB':>8}"
        "  max part error (part)")
    table = []
    for res, radius, result, wall, store_bytes, means in rows[:-1]:
        errs = {p: float(np.max(np.abs(means[p] / reference_means[p] - 1))) for p in reference_means if p != "light"}
        worst = max(errs, key=errs.get)
        t = result.timings
        say(
            f"{res:4d} {radius:4g} {result.voxels:7d} {result.directions:6d} {t['voxelize']:6.1f} {t['visibility']:6.1f} "
            f"{t['propagate']:6.1f} {wall:7.1f} {store_bytes / 1e6:8.1f}  {100 * errs[worst]:5.1f}% ({worst})"
        )
        table.append({"resolution": res, "radius": radius, "voxels": result.voxels, "directions": result.directions,
                      "timings": t, "wall": wall, "store_bytes": store_bytes, "errors": errs})
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    peak_children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    say(f"peak RSS: driver {peak:.0f} MB, largest worker {peak_children:.0f} MB")
    (out / "defaults.json").write_text(json.dumps(table, indent=1))
    if write_docs_too:
        write_docs("defaults", "Each part's mean B against the reference run of the sweep (self-convergence).\n\n"
                   + fenced(say.text()), command_line(), title="Self-convergence on the Cornell box")


if __name__ == "__main__":
    main()
