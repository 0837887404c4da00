"""Speed against error on the Cornell box, error measured against Mitsuba 3.

For each setting (resolution, R, visibility method) it runs the whole job,
then path-traces Mitsuba's radiosity at a random subset of the job's own
voxels (``pipeline.reference``) and prints, side by side: N, |Sigma_R|, the
wall time of each stage and of the job, the store's bytes, the worst error of
a surface's mean B, the per-voxel relative RMSE (all, on flat faces, on
edge and corner voxels) and the reference's own noise.
Then Mitsuba itself at a few sample counts on one setting's voxels: its
error against the reference at its own time.  Writes ``speed_error.md``,
``speed_error.json`` and a log-log plot of error against time,
``speed_error.png`` (drawn with Pillow, no plotting library).

    python bench/speed_error.py [--out bench/out/speed_error] [--voxels 6000] [--samples 4096]

Needs Mitsuba 3 (pip install -e '.[reference]').  Every job is a fresh run
(store deleted first), so the times include the visibility pass.
"""

from __future__ import annotations

import json
import math
import os
import platform
import shutil
import sys
import time
from pathlib import Path

import click
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import pipeline  # noqa: E402
from defaults import config_for  # noqa: E402
import reference as R  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SETTINGS = ("32,8,walk 48,12,walk 64,20,walk 96,20,walk 64,20,parallel 128,30,parallel 160,20,parallel "
                    "160,30,parallel")


def parse_settings(text):
    out = []
    for item in text.split():
        res, radius, method = item.split(",")
        if method not in ("walk", "parallel"):
            raise click.BadParameter(f"{item}: method must be walk or parallel")
        out.append((int(res), float(radius), method))
    return out


def plot(rows, mitsuba, path, width=720, height=480):
    """Error (worst surface, flat-face RMSE) against seconds, both axes logarithmic; Mitsuba in green."""
    from PIL import Image, ImageDraw

    img = Image.new("RGB", (width, height), "white")
    d = ImageDraw.Draw(img)
    left, right, top, bottom = 70, width - 20, 20, height - 50
    xs = [r["job_seconds"] for r in rows] + [m.get("seconds_all_voxels_fit", m["seconds_all_voxels"]) for m in mitsuba]
    ys = [v for r in rows + mitsuba for v in (r["worst_surface_error"], r["voxel_rmse_flat"]) if v > 0]
    x0, x1 = math.log10(min(xs) / 1.3), math.log10(max(xs) * 1.3)
    y0, y1 = math.log10(min(ys) / 1.5), math.log10(max(ys) * 4.0)  # headroom for the legend

    def px(x, y):
        return (left + (math.log10(x) - x0) / (x1 - x0) * (right - left),
                bottom - (math.log10(y) - y0) / (y1 - y0) * (bottom - top))

    d.rectangle([left, top, right, bottom], outline="black")
    for e in range(math.floor(y0), math.ceil(y1) + 1):
        for m in (1, 2, 5):
            y = m * 10.0**e
            if y0 <= math.log10(y) <= y1:
                _, py = px(10**x0, y)
                d.line([left, py, right, py], fill=(225, 225, 225))
                d.text((5, py - 6), f"{100 * y:g}%", fill="black")
    for e in range(math.floor(x0), math.ceil(x1) + 1):
        for m in (1, 2, 5):
            x = m * 10.0**e
            if x0 <= math.log10(x) <= x1:
                qx, _ = px(x, 10**y0)
                d.line([qx, top, qx, bottom], fill=(225, 225, 225))
                d.text((qx - 8, bottom + 5), f"{x:g}", fill="black")
    for target, name in ((R.SURFACE_TARGET, "surface target"), (R.VOXEL_RMSE_TARGET, "voxel RMSE target")):
        if y0 <= math.log10(target) <= y1:
            _, py = px(10**x0, target)
            for qx in range(left, right, 12):
                d.line([qx, py, min(qx + 6, right), py], fill=(90, 160, 90))
            d.text((right - 110, py - 13), f"{name} {100 * target:g}%", fill=(60, 130, 60))
    d.text(((left + right) // 2 - 170, height - 25), "seconds on this machine (ours: whole job; Mitsuba: rendering)", fill="black")
    colours = {"walk": (200, 40, 40), "parallel": (40, 80, 200)}
    for r in rows:
        c = colours[r["method"]]
        for value, shape in ((r["worst_surface_error"], "disc"), (r["voxel_rmse_flat"], "square")):
            qx, qy = px(r["job_seconds"], value)
            box = [qx - 4, qy - 4, qx + 4, qy + 4]
            (d.ellipse if shape == "disc" else d.rectangle)(box, fill=c)
        qx, qy = px(r["job_seconds"], r["worst_surface_error"])
        d.text((qx + 6, qy - 6), f"{r['resolution']}/{r['radius']:g}", fill=c)
    for m in mitsuba:
        for value, shape in ((m["worst_surface_error"], "disc"), (m["voxel_rmse_flat"], "square")):
            qx, qy = px(m.get("seconds_all_voxels_fit", m["seconds_all_voxels"]), value)
            box = [qx - 4, qy - 4, qx + 4, qy + 4]
            (d.ellipse if shape == "disc" else d.rectangle)(box, fill=(30, 150, 60))
        qx, qy = px(m.get("seconds_all_voxels_fit", m["seconds_all_voxels"]), m["voxel_rmse_flat"])
        d.text((qx + 6, qy - 6), f"{m['samples']} spp", fill=(30, 150, 60))
    d.text((left + 10, top + 8), "disc: worst surface-mean error   square: per-voxel RMSE on flat faces", fill="black")
    d.text((left + 10, top + 22), "red: walk (Gauss-Seidel)   blue: parallel lines (Jacobi)   green: Mitsuba   label: resolution/R",
           fill="black")
    img.save(path)


@click.command()
@click.option("--out", default=str(ROOT / "bench" / "out" / "speed_error"), type=click.Path(file_okay=False))
@click.option("--settings", default=DEFAULT_SETTINGS, show_default=True, help="resolution,R,method triples")
@click.option("--voxels", default=6000, show_default=True, help="voxels per job measured with Mitsuba (random subset)")
@click.option("--samples", default=4096, show_default=True, help="Mitsuba paths per measured voxel")
@click.option("--tolerance", default=1e-4, show_default=True, help="[propagation] tolerance of every job")
@click.option("--mitsuba-job", default="160,30,parallel", show_default=True, help="setting whose voxels Mitsuba is timed on")
@click.option("--mitsuba-samples", default="16,64,256,1024", show_default=True, help="Mitsuba's own sample counts")
def main(out, settings, voxels, samples, tolerance, mitsuba_job, mitsuba_samples):
    spp_list = [int(x) for x in mitsuba_samples.split(",") if x]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = parse_settings(settings)
    machine = f"{platform.machine()} {platform.processor() or platform.uname().machine}, {len(os.sched_getaffinity(0))} cores"
    print(f"machine: {machine}; Mitsuba reference at {voxels} voxels x {samples} paths per job", flush=True)
    rows = []
    refs = {}  # setting -> its Mitsuba reference, for the timing of Mitsuba itself below
    for res, radius, method in runs:
        job = out / f"res{res}-R{radius:g}-{method}"
        shutil.rmtree(job, ignore_errors=True)
        t0 = time.perf_counter()
        result = pipeline.run(config_for(res, radius, out, method, tolerance), job, verbose=False)
        wall = time.perf_counter() - t0
        store_bytes = sum(p.stat().st_size for p in (job / "store.zarr").rglob("*") if p.is_file())
        t1 = time.perf_counter()
        ref = R.reference_radiosity(job, samples=samples, subset=voxels, seed=1, passes=4)
        report = R.compare(job, ref)
        refs[f"{res},{radius:g},{method}"] = ref
        row = {
            "resolution": res, "radius": radius, "method": method, "voxels": result.voxels,
            "directions": result.directions, "iterations": result.iterations, "timings": result.timings,
            "job_seconds": wall, "store_bytes": store_bytes, "reference_seconds": time.perf_counter() - t1,
            "worst_surface_error": report["worst_surface_error"], "voxel_rmse": report["voxel_rel_rmse"],
            "voxel_rmse_flat": report["voxel_rel_rmse_flat"], "voxel_rmse_edge": report["voxel_rel_rmse_edge"],
            "reference_noise": report["ref_voxel_rel_noise"], "surfaces": report["surfaces"],
        }
        rows.append(row)
        print(f"  {res}/{radius:g} {method}: job {wall:.1f}s, worst surface {100 * row['worst_surface_error']:.2f}%, "
              f"voxel RMSE {100 * row['voxel_rmse']:.1f}%", flush=True)
    # Mitsuba itself at a few sample counts, on the voxels of the --mitsuba-job
    # setting: its error against the reference and its time, scaled from the
    # measured voxels to all N (path tracing costs the same per sensor)
    mitsuba_rows = []
    target = next((r for r in rows if f"{r['resolution']},{r['radius']:g},{r['method']}" == mitsuba_job), None)
    if target is not None and spp_list:
        job = out / f"res{target['resolution']}-R{target['radius']:g}-{target['method']}"
        ref = refs[mitsuba_job]
        n = target["voxels"]
        for spp in spp_list:
            low = R.reference_radiosity(job, samples=spp, subset=ref["ids"], seed=7, passes=1)
            b = np.zeros((n, 3))
            b[ref["ids"]] = low["b_ref"]
            report = R.compare(job, ref, b=b)
            seconds = low["seconds"] * n / len(ref["ids"])
            mitsuba_rows.append({"samples": spp, "seconds_all_voxels": seconds, "measured_seconds": low["seconds"],
                                 "worst_surface_error": report["worst_surface_error"],
                                 "voxel_rmse": report["voxel_rel_rmse"], "voxel_rmse_flat": report["voxel_rel_rmse_flat"]})
            print(f"  Mitsuba {spp} paths per voxel: {seconds:.1f}s for all {n} voxels, worst surface "
                  f"{100 * report['worst_surface_error']:.2f}%, voxel RMSE {100 * report['voxel_rel_rmse']:.1f}%", flush=True)
        # Each measured time holds a fixed part per call (the scene build) that
        # the scaling above multiplies by N / measured voxels too.  A
        # least-squares line of time against paths separates it: only the
        # slope scales with the voxels (``seconds_all_voxels_fit``; the plot uses it).
        if len(mitsuba_rows) >= 2:
            slope, fixed = np.polyfit([m["samples"] for m in mitsuba_rows],
                                      [m["measured_seconds"] for m in mitsuba_rows], 1)
            for m in mitsuba_rows:
                m["fixed_seconds"] = float(fixed)
                m["seconds_all_voxels_fit"] = float(fixed + slope * m["samples"] * n / len(ref["ids"]))
    head = ("| resolution | R | method | N | \\|Σ_R\\| | visibility s | propagate s | sweeps | job s | store MB "
            "| worst surface mean | per-voxel RMSE | on flat faces | edge voxels | reference noise |")
    lines = [f"Machine: {machine}. Mitsuba at {voxels} random voxels of each job, {samples} paths each; "
             f"tolerance {tolerance:g}.", "", head, "|" + "---|" * 15]
    for r in rows:
        t = r["timings"]
        lines.append(
            f"| {r['resolution']} | {r['radius']:g} | {r['method']} | {r['voxels']:,} | {r['directions']:,} "
            f"| {t['visibility']:.1f} | {t['propagate']:.1f} | {r['iterations']} | {r['job_seconds']:.1f} "
            f"| {r['store_bytes'] / 1e6:.1f} | {100 * r['worst_surface_error']:.2f}% | {100 * r['voxel_rmse']:.1f}% "
            f"| {100 * r['voxel_rmse_flat']:.1f}% | {100 * r['voxel_rmse_edge']:.1f}% "
            f"| {100 * r['reference_noise']:.1f}% |"
        )
    if mitsuba_rows:
        lines += ["", f"Mitsuba itself on the voxels of {mitsuba_job} (N = {target['voxels']:,}), against the "
                  f"{samples}-path reference: seconds measured on the {len(ref['ids'])} voxels, scaled to all N "
                  "as they are, and with only the per-path part scaled (the fixed part per call, the intercept of "
                  f"a least-squares line against paths: {mitsuba_rows[0].get('fixed_seconds', float('nan')):.1f} s, "
                  "counted once).", "",
                  "| paths per voxel | measured s | seconds, all voxels, scaled | per-path part scaled | "
                  "worst surface mean | per-voxel RMSE | on flat faces |",
                  "|---|---|---|---|---|---|---|"]
        for m in mitsuba_rows:
            lines.append(f"| {m['samples']} | {m['measured_seconds']:.1f} | {m['seconds_all_voxels']:.1f} "
                         f"| {m.get('seconds_all_voxels_fit', float('nan')):.1f} | {100 * m['worst_surface_error']:.2f}% "
                         f"| {100 * m['voxel_rmse']:.1f}% | {100 * m['voxel_rmse_flat']:.1f}% |")
    text = "\n".join(lines) + "\n"
    print()
    print(text)
    (out / "speed_error.md").write_text(text)
    (out / "speed_error.json").write_text(json.dumps({"jobs": rows, "mitsuba": mitsuba_rows}, indent=1))
    plot(rows, mitsuba_rows, out / "speed_error.png")
    print(f"wrote {out / 'speed_error.md'}, {out / 'speed_error.json'}, {out / 'speed_error.png'}")


if __name__ == "__main__":
    main()
