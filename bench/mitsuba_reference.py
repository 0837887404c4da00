"""Compare a finished job with an external reference: the same scene path-traced by Mitsuba 3.

    python bench/mitsuba_reference.py JOBDIR [--samples 4096] [--patch 4] [--subset K] [--camera front --spp 256]
                                             [--store tests/data/cornell_reference.npz]
    python bench/mitsuba_reference.py JOBDIR --reference tests/data/cornell_reference.npz   # no Mitsuba needed
    python bench/mitsuba_reference.py JOBDIR --reference FILE --seen   # only the voxels the job's cameras see

Computes Mitsuba's radiosity at every voxel of JOBDIR (``pipeline.reference``:
one radiancemeter per voxel, looking at the voxel's surface point, all of a
batch rendered in one ``mi.render`` with the ``path`` integrator), prints the
comparison (each surface: our mean B, Mitsuba's, the relative error per
channel; the per-voxel relative RMSE; the reference's own noise; seconds),
renders each camera with Mitsuba next to ours (``JOBDIR/reference/``), and with
``--store`` writes the reference to an .npz for ``tests/test_reference.py``.

Needs Mitsuba 3: pip install -e '.[reference]'  (or: pip install mitsuba).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import click
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import reference as R  # noqa: E402


@click.command()
@click.argument("job_dir", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--samples", default=4096, show_default=True, help="Paths per voxel (split over --passes renders).")
@click.option("--passes", default=8, show_default=True, help="Independent renders; their spread gives the standard error.")
@click.option("--patch", default=4, show_default=True,
              help="Points per voxel, spread over the surface inside its cube (1: the one nearest point).")
@click.option("--subset", type=int, default=None, help="Only this many voxels, drawn at random (default: all).")
@click.option("--seed", default=0, show_default=True)
@click.option("--camera", "cameras", multiple=True, help="Camera(s) to render side by side (default: all of the job's).")
@click.option("--spp", default=256, show_default=True, help="Samples per pixel of the Mitsuba images (0: no images).")
@click.option("--store", type=click.Path(dir_okay=False, path_type=Path), default=None, help="Write the reference .npz here.")
@click.option("--reference", "stored", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              help="Compare with this stored reference (.npz) instead of rendering one; needs no Mitsuba.")
@click.option("--seen", is_flag=True,
              help="Compare only the voxels the job's cameras see (the reference is computed and stored whole).")
@click.option("--json", "json_out", type=click.Path(dir_okay=False, path_type=Path), default=None, help="Write the report as JSON.")
def main(job_dir, samples, passes, patch, subset, seed, cameras, spp, store, stored, seen, json_out):
    if stored is not None:
        ref = R.load_reference(stored)
        report = R.compare(job_dir, _seen_only(job_dir, ref) if seen else ref)
        click.echo(R.format_report(report))
        if json_out is not None:
            json_out.write_text(json.dumps(report, indent=1))
        return
    try:
        import mitsuba  # noqa: F401
    except ImportError:
        raise click.ClickException(R.INSTALL_HINT)
    t0 = time.perf_counter()
    ref = R.reference_radiosity(job_dir, samples=samples, subset=subset, seed=seed, passes=passes, patch=patch,
                                 verbose=True)
    n = len(ref["ids"])
    click.echo(
        f"reference    Mitsuba {ref['mitsuba_version']} ({R.VARIANT}, path integrator): {n} voxels x {ref['samples']} paths "
        f"in {ref['seconds']:.1f}s ({ref['render_seconds']:.1f}s rendering, {ref['paths_per_second'] / 1e6:.2f} M paths/s); "
        f"{ref['bad_hits']} sensor rays missed their surface; {ref['patch']} points per voxel, "
        f"{ref['patch_hidden']} of them inside a closed object and left out; voxel centre to nearest surface point: median "
        f"{np.median(ref['distance']):.3g}, max {ref['distance'].max():.3g} world units"
    )
    rel = ref["stderr"] / np.maximum(ref["b_ref"], 1e-30)
    lit = ref["b_ref"].sum(axis=1) > R.DEFAULT_FLOOR * np.median(ref["b_ref"].sum(axis=1))
    q = np.percentile(rel[lit], [50, 90, 99])
    click.echo(f"reference    relative standard error per voxel and channel: median {100 * q[0]:.2f}%, "
               f"90% {100 * q[1]:.2f}%, 99% {100 * q[2]:.2f}%")
    report = R.compare(job_dir, _seen_only(job_dir, ref) if seen else ref)
    click.echo(R.format_report(report, seconds=ref["seconds"], samples=ref["samples"]))

    images = []
    if spp > 0:
        from pipeline.config import load_config

        names = cameras or [c.name for c in load_config(Path(job_dir) / "config.toml").cameras]
        for name in names:
            t1 = time.perf_counter()
            out = R.render_side_by_side(job_dir, name, spp=spp, seed=seed)
            images.append({k: str(v) for k, v in out.items()})
            click.echo(
                f"image        {name}: {spp} spp in {time.perf_counter() - t1:.1f}s; |ours - Mitsuba| / Mitsuba "
                f"(luminance): median {100 * out['median_abs_rel_diff']:.1f}%, 90% {100 * out['p90_abs_rel_diff']:.1f}%\n"
                f"             {out['png']}\n             {out['exr']}"
            )
    if store is not None:
        R.save_reference(store, ref)
        click.echo(f"stored       {store} ({store.stat().st_size / 1e6:.2f} MB)")
    if json_out is not None:
        report = dict(report, images=images, samples=ref["samples"], seconds=ref["seconds"],
                      paths_per_second=ref["paths_per_second"], mitsuba_version=ref["mitsuba_version"])
        json_out.write_text(json.dumps(report, indent=1))
    click.echo(f"total        {time.perf_counter() - t0:.1f}s")


def _seen_only(job_dir, ref):
    keep = R.seen_voxels(job_dir)[np.asarray(ref["ids"], np.int64)]
    click.echo(f"seen         {int(keep.sum())} of the reference's {len(keep)} voxels are seen by the job's cameras")
    return R.subset_reference(ref, keep)


if __name__ == "__main__":
    main()
