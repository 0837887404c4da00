"""Speed against error on the Cornell box, error measured against Mitsuba 3.

For each setting (resolution, R, visibility method) it runs the whole job,
then path-traces Mitsuba's radiosity at a random subset of the job's own
voxels (``reference``) and prints, side by side: N, |Sigma_R|, the
wall time of each stage and of the job, the store's bytes, the worst error of
a surface's mean B, the per-voxel relative RMSE (all, on flat faces, on
edge and corner voxels) and the reference's own noise.
Then Mitsuba itself at a few sample counts on one setting's voxels: its
error against the reference at its own time.  Writes ``speed_error.md``,
``speed_error.json`` and a log-log plot of error against time,
``speed_error.png`` (drawn with Pillow, no plotting library); with
``--write-docs`` the tables also go to ``docs/benchmarks.md``.

    python -m bench.speed_error [--out bench/out/speed_error] [--voxels 6000] [--samples 4096] [--write-docs]

Needs Mitsuba 3 (pip install -e '.[reference]').  Every job is a fresh run
(store deleted first), so the times include the visibility pass.
"""

from __future__ import annotations

import json
import math
import os
import platform
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np

import pipeline
from bench.defaults import config_for
from bench.report import command_line, write_docs
from reference import SURFACE_TARGET, VOXEL_RMSE_TARGET, compare, reference_radiosity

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
    for target, name in ((SURFACE_TARGET, "surface target"), (VOXEL_RMSE_TARGET, "voxel RMSE target")):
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


@dataclass(frozen=True)
class SpeedErrorOptions:
    """The command line of ``bench.speed_error`` (see its ``--help``), frozen."""

    out: Path
    settings: str = DEFAULT_SETTINGS
    voxels: int = 6000
    samples: int = 4096
    tolerance: float = 1e-4
    mitsuba_job: str = "160,30,parallel"
    mitsuba_samples: str = "16,64,256,1024"
    write_docs: bool = False


def setting_key(res, radius, method) -> str:
    return f"{res},{radius:g},{method}"


def job_dir(out: Path, res, radius, method) -> Path:
    return out / f"res{res}-R{radius:g}-{method}"


def run_setting(opts: SpeedErrorOptions, res: int, radius: float, method: str):
    """Run one setting's job fresh and measure it against its Mitsuba reference; (row, reference)."""
    job = job_dir(opts.out, res, radius, method)
    shutil.rmtree(job, ignore_errors=True)
    t0 = time.perf_counter()
    result = pipeline.run(config_for(res, radius, opts.out, method, opts.tolerance), job, verbose=False)
    wall = time.perf_counter() - t0
    store_bytes = sum(p.stat().st_size for p in (job / "store.zarr").rglob("*") if p.is_file())
    t1 = time.perf_counter()
    ref = reference_radiosity(job, samples=opts.samples, subset=opts.voxels, seed=1, passes=4)
    report = compare(job, ref)
    row = {
        "resolution": res, "radius": radius, "method": method, "voxels": result.voxels,
        "directions": result.directions, "iterations": result.iterations, "timings": result.timings,
        "job_seconds": wall, "store_bytes": store_bytes, "reference_seconds": time.perf_counter() - t1,
        "worst_surface_error": report["worst_surface_error"], "voxel_rmse": report["voxel_rel_rmse"],
        "voxel_rmse_flat": report["voxel_rel_rmse_flat"], "voxel_rmse_edge": report["voxel_rel_rmse_edge"],
        "reference_noise": report["ref_voxel_rel_noise"], "surfaces": report["surfaces"],
    }
    print(f"  {res}/{radius:g} {method}: job {wall:.1f}s, worst surface {100 * row['worst_surface_error']:.2f}%, "
          f"voxel RMSE {100 * row['voxel_rmse']:.1f}%", flush=True)
    return row, ref


def time_mitsuba(target: dict, ref: dict, out: Path, spp_list: list[int]) -> list[dict]:
    """Mitsuba itself at a few sample counts on the voxels of ``target``: its error against ``ref`` and its time.

    The time is scaled from the measured voxels to all N (path tracing costs
    the same per sensor).
    """
    job = job_dir(out, target["resolution"], target["radius"], target["method"])
    n, ids = target["voxels"], ref["ids"]
    rows = []
    for spp in spp_list:
        low = reference_radiosity(job, samples=spp, subset=ids, seed=7, passes=1)
        b = np.zeros((n, 3))
        b[ids] = low["b_ref"]
        report = compare(job, ref, b=b)
        seconds = low["seconds"] * n / len(ids)
        rows.append({"samples": spp, "seconds_all_voxels": seconds, "measured_seconds": low["seconds"],
                     "worst_surface_error": report["worst_surface_error"],
                     "voxel_rmse": report["voxel_rel_rmse"], "voxel_rmse_flat": report["voxel_rel_rmse_flat"]})
        print(f"  Mitsuba {spp} paths per voxel: {seconds:.1f}s for all {n} voxels, worst surface "
              f"{100 * report['worst_surface_error']:.2f}%, voxel RMSE {100 * report['voxel_rel_rmse']:.1f}%", flush=True)
    # Each measured time holds a fixed part per call (the scene build) that
    # the scaling above multiplies by N / measured voxels too.  A
    # least-squares line of time against paths separates it: only the
    # slope scales with the voxels (``seconds_all_voxels_fit``; the plot uses it).
    if len(rows) >= 2:
        slope, fixed = np.polyfit([m["samples"] for m in rows], [m["measured_seconds"] for m in rows], 1)
        for m in rows:
            m["fixed_seconds"] = float(fixed)
            m["seconds_all_voxels_fit"] = float(fixed + slope * m["samples"] * n / len(ids))
    return rows


def jobs_table(rows: list[dict]) -> list[str]:
    head = ("| resolution | R | method | N | \\|Σ_R\\| | visibility s | propagate s | sweeps | job s | store MB "
            "| worst surface mean | per-voxel RMSE | on flat faces | edge voxels | reference noise |")
    lines = [head, "|" + "---|" * 15]
    for r in rows:
        t = r["timings"]
        lines.append(
            f"| {r['resolution']} | {r['radius']:g} | {r['method']} | {r['voxels']:,} | {r['directions']:,} "
            f"| {t['visibility']:.1f} | {t['propagate']:.1f} | {r['iterations']} | {r['job_seconds']:.1f} "
            f"| {r['store_bytes'] / 1e6:.1f} | {100 * r['worst_surface_error']:.2f}% | {100 * r['voxel_rmse']:.1f}% "
            f"| {100 * r['voxel_rmse_flat']:.1f}% | {100 * r['voxel_rmse_edge']:.1f}% "
            f"| {100 * r['reference_noise']:.1f}% |"
        )
    return lines


def mitsuba_table(opts: SpeedErrorOptions, target: dict, measured: int, rows: list[dict]) -> list[str]:
    lines = ["", f"Mitsuba itself on the voxels of {opts.mitsuba_job} (N = {target['voxels']:,}), against the "
             f"{opts.samples}-path reference: seconds measured on the {measured} voxels, scaled to all N "
             "as they are, and with only the per-path part scaled (the fixed part per call, the intercept of "
             f"a least-squares line against paths: {rows[0].get('fixed_seconds', float('nan')):.1f} s, "
             "counted once).", "",
             "| paths per voxel | measured s | seconds, all voxels, scaled | per-path part scaled | "
             "worst surface mean | per-voxel RMSE | on flat faces |",
             "|---|---|---|---|---|---|---|"]
    for m in rows:
        lines.append(f"| {m['samples']} | {m['measured_seconds']:.1f} | {m['seconds_all_voxels']:.1f} "
                     f"| {m.get('seconds_all_voxels_fit', float('nan')):.1f} | {100 * m['worst_surface_error']:.2f}% "
                     f"| {100 * m['voxel_rmse']:.1f}% | {100 * m['voxel_rmse_flat']:.1f}% |")
    return lines


def speed_error(opts: SpeedErrorOptions) -> None:
    """Run every setting, then Mitsuba itself; print and write the tables and the plot."""
    opts.out.mkdir(parents=True, exist_ok=True)
    spp_list = [int(x) for x in opts.mitsuba_samples.split(",") if x]
    machine = f"{platform.machine()} {platform.processor() or platform.uname().machine}, {len(os.sched_getaffinity(0))} cores"
    print(f"machine: {machine}; Mitsuba reference at {opts.voxels} voxels x {opts.samples} paths per job", flush=True)
    rows, refs = [], {}  # refs: setting -> its Mitsuba reference, for the timing of Mitsuba itself
    for res, radius, method in parse_settings(opts.settings):
        row, ref = run_setting(opts, res, radius, method)
        rows.append(row)
        refs[setting_key(res, radius, method)] = ref
    target = next((r for r in rows if setting_key(r["resolution"], r["radius"], r["method"]) == opts.mitsuba_job), None)
    mitsuba_rows = []
    if target is not None and spp_list:
        mitsuba_rows = time_mitsuba(target, refs[opts.mitsuba_job], opts.out, spp_list)
    intro = (f"Mitsuba at {opts.voxels} random voxels of each job, {opts.samples} paths each; "
             f"tolerance {opts.tolerance:g}.")
    lines = [f"Machine: {machine}. {intro}", ""] + jobs_table(rows)
    if mitsuba_rows:
        lines += mitsuba_table(opts, target, len(refs[opts.mitsuba_job]["ids"]), mitsuba_rows)
    text = "\n".join(lines) + "\n"
    print()
    print(text)
    (opts.out / "speed_error.md").write_text(text)
    (opts.out / "speed_error.json").write_text(json.dumps({"jobs": rows, "mitsuba": mitsuba_rows}, indent=1))
    plot(rows, mitsuba_rows, opts.out / "speed_error.png")
    print(f"wrote {opts.out / 'speed_error.md'}, {opts.out / 'speed_error.json'}, {opts.out / 'speed_error.png'}")
    if opts.write_docs:
        write_docs("speed_error", intro + "\n\n" + "\n".join(lines[2:]), command_line(),
                   title="Speed against error on the Cornell box (Mitsuba 3 reference)")


@click.command()
@click.option("--out", default=ROOT / "bench" / "out" / "speed_error", type=click.Path(file_okay=False, path_type=Path))
@click.option("--settings", default=DEFAULT_SETTINGS, show_default=True, help="resolution,R,method triples")
@click.option("--voxels", default=6000, show_default=True, help="voxels per job measured with Mitsuba (random subset)")
@click.option("--samples", default=4096, show_default=True, help="Mitsuba paths per measured voxel")
@click.option("--tolerance", default=1e-4, show_default=True, help="[propagation] tolerance of every job")
@click.option("--mitsuba-job", default="160,30,parallel", show_default=True, help="setting whose voxels Mitsuba is timed on")
@click.option("--mitsuba-samples", default="16,64,256,1024", show_default=True, help="Mitsuba's own sample counts")
@click.option("--write-docs", is_flag=True, help="also write the tables into docs/benchmarks.md (bench.report)")
def main(**options):
    speed_error(SpeedErrorOptions(**options))


if __name__ == "__main__":
    main()
