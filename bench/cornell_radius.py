"""Error against time over R at the default Cornell resolution, against the stored Mitsuba reference.

    python -m bench.cornell_radius [--radii 20,24,28,30] [--out bench/out/cornell_radius] [--write-docs]

For each R, the default config (``configs/cornell_box/cornell_box.toml``)
with only ``[visibility] radius`` changed runs as its own ``python -m pipeline.cli run``
(fresh job directory), and its B is compared with
``tests/data/cornell_reference.npz`` (20,000 voxels of the same voxelization:
R does not move the voxels, so one reference serves every R; no Mitsuba
needed).  Prints one row per R: N, |Sigma_R|, the stage times from the job's
``timings.json``, sweeps, the whole command's wall time, the peak RSS of the
largest process of the job (``wait4``'s rusage: the driver or a dask
worker it reaped, not their sum), the store's bytes on disk, the worst
surface mean and the per-voxel relative RMSE (all, flat faces, edge and
corner voxels, with their sum ratio).  Writes the same as ``results.md``
(and, with ``--write-docs``, into ``docs/benchmarks.md``).
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

import click

from bench.report import command_line, write_docs
from bench.scale_config import config_copy
from pipeline import schema

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "cornell_box" / "cornell_box.toml"
REFERENCE = ROOT / "tests" / "data" / "cornell_reference.npz"


def run_one(radius: float, out: Path) -> dict:
    from reference import compare, load_reference

    job = out / f"R{radius:g}"
    shutil.rmtree(job, ignore_errors=True)
    cfg = config_copy(CONFIG, out / f"R{radius:g}.toml", {("visibility", "radius"): float(radius)})
    log = out / f"R{radius:g}.log"
    t0 = time.perf_counter()
    with open(log, "w") as f:
        proc = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "run", str(cfg), "--out", str(job), "--quiet"],
                                cwd=ROOT, stdout=f, stderr=subprocess.STDOUT)
        # wait4: this job's own rusage; ru_maxrss is the largest of the driver and
        # the descendants it reaped (the dask workers), KiB on Linux
        _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    code = os.waitstatus_to_exitcode(status)
    if code != 0:
        raise click.ClickException(f"R = {radius:g}: the job failed (exit {code}), see {log}")
    peak_kib = usage.ru_maxrss
    timings = json.loads((job / "timings.json").read_text())
    history = json.loads((job / "state" / "checkpoint.json").read_text())["history"]
    report = compare(job, load_reference(REFERENCE))
    import zarr

    g = zarr.open_group(str(job / "store.zarr"), mode="r")
    return {
        "radius": radius, "voxels": int(g[schema.VOXELS_IJK.name].shape[0]), "directions": int(g[schema.DIRECTIONS_OFFSET.name].shape[0]),
        "seconds": timings["seconds"], "sweeps": len(history), "wall": wall, "peak_rss_mib": peak_kib / 1024,
        "store_bytes": int(timings["store_bytes"]), "worst_surface": report["worst_surface_error"],
        "worst_name": max(report["surfaces"], key=lambda s: max(abs(e) for e in s["rel_error"]))["surface"],
        "rmse": report["voxel_rel_rmse"], "rmse_flat": report["voxel_rel_rmse_flat"],
        "rmse_edge": report["voxel_rel_rmse_edge"], "edge_sum_ratio": report["edge_sum_ratio"],
    }


@click.command()
@click.option("--radii", default="20,24,28,30", show_default=True, help="values of [visibility] radius")
@click.option("--out", default=str(ROOT / "bench" / "out" / "cornell_radius"), type=click.Path(file_okay=False))
@click.option("--write-docs", "write_docs_too", is_flag=True, help="also write the table into docs/benchmarks.md (bench.report)")
def main(radii, out, write_docs_too):
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    values = [float(r) for r in radii.split(",") if r]
    machine = f"{platform.machine()}, {len(os.sched_getaffinity(0))} cores, Python {platform.python_version()}"
    head = ("| R | N | \\|Σ_R\\| | visibility s | propagate s (sweeps) | job s | peak RSS MiB | store MB "
            "| worst surface mean | per-voxel RMSE | flat faces | edge voxels | edge sum ratio |")
    lines = [f"Machine: {machine}. Default Cornell config with R changed; reference {REFERENCE.name}.", "",
             head, "|" + "---:|" * 13]
    rows = []
    for r in values:
        row = run_one(r, out)
        rows.append(row)
        s = row["seconds"]
        lines.append(
            f"| {r:g} | {row['voxels']:,} | {row['directions']:,} | {s['visibility']:.1f} "
            f"| {s['propagate']:.1f} ({row['sweeps']}) | {row['wall']:.1f} | {row['peak_rss_mib']:.0f} "
            f"| {row['store_bytes'] / 1e6:.0f} | {100 * row['worst_surface']:.2f}% ({row['worst_name']}) "
            f"| {100 * row['rmse']:.2f}% | {100 * row['rmse_flat']:.2f}% | {100 * row['rmse_edge']:.1f}% "
            f"| {row['edge_sum_ratio']:.3f} |"
        )
        click.echo(lines[-1], err=True)
    text = "\n".join(lines) + "\n"
    click.echo(text)
    (out / "results.md").write_text(text)
    (out / "results.json").write_text(json.dumps({"machine": machine, "rows": rows}, indent=1))
    if write_docs_too:
        body = f"Default Cornell config with only R changed; reference {REFERENCE.name}.\n\n" + "\n".join(lines[2:])
        write_docs("cornell_radius", body, command_line(), title="Error against time over R (Cornell box)")


if __name__ == "__main__":
    main()
