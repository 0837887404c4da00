"""Compare a finished job with an external reference: the same scene path-traced by Mitsuba 3.

    python -m bench.mitsuba_reference JOBDIR [--samples 4096] [--patch 4] [--subset K] [--camera front --spp 256]
                                             [--store tests/data/cornell_reference.npz]
    python -m bench.mitsuba_reference JOBDIR --reference tests/data/cornell_reference.npz   # no Mitsuba needed
    python -m bench.mitsuba_reference JOBDIR --reference FILE --seen   # only the voxels the job's cameras see

Computes Mitsuba's radiosity at every voxel of JOBDIR (``reference``: one
radiancemeter per voxel, looking at the voxel's surface point, all of a batch
rendered in one ``mi.render`` with the ``path`` integrator), prints the
comparison (each surface: our mean B, Mitsuba's, the relative error per
channel; the per-voxel relative RMSE; the reference's own noise; seconds),
renders each camera with Mitsuba next to ours (``JOBDIR/reference/``), and with
``--store`` writes the reference to an .npz for ``tests/test_reference.py``.
With ``--write-docs`` the comparison also goes to ``docs/benchmarks.md``.

Needs Mitsuba 3 (except with ``--reference``): pip install -e '.[reference]'  (or: pip install mitsuba).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np

from bench.report import command_line, fenced, write_docs
from reference import (
    DEFAULT_FLOOR,
    INSTALL_HINT,
    VARIANT,
    compare,
    format_report,
    load_reference,
    reference_radiosity,
    render_side_by_side,
    save_reference,
    seen_voxels,
    subset_reference,
)


@dataclass(frozen=True)
class ReferenceOptions:
    """The command line of ``bench.mitsuba_reference`` (see its ``--help``), frozen."""

    job_dir: Path
    samples: int = 4096
    passes: int = 8
    patch: int = 4
    subset: int | None = None
    seed: int = 0
    cameras: tuple[str, ...] = ()
    spp: int = 256
    store: Path | None = None
    stored: Path | None = None
    seen: bool = False
    json_out: Path | None = None
    write_docs: bool = False


def seen_only(job_dir, ref):
    """``ref`` restricted to the voxels the job's cameras see."""
    keep = seen_voxels(job_dir)[np.asarray(ref["ids"], np.int64)]
    click.echo(f"seen         {int(keep.sum())} of the reference's {len(keep)} voxels are seen by the job's cameras")
    return subset_reference(ref, keep)


def against_stored(opts: ReferenceOptions) -> str:
    """Compare the job with a stored reference; the report's text."""
    ref = load_reference(opts.stored)
    report = compare(opts.job_dir, seen_only(opts.job_dir, ref) if opts.seen else ref)
    text = format_report(report)
    click.echo(text)
    if opts.json_out is not None:
        opts.json_out.write_text(json.dumps(report, indent=1))
    return text


def describe_reference(ref) -> None:
    """Print how the reference was computed and its own noise."""
    n = len(ref["ids"])
    click.echo(
        f"reference    Mitsuba {ref['mitsuba_version']} ({VARIANT}, path integrator): {n} voxels x {ref['samples']} paths "
        f"in {ref['seconds']:.1f}s ({ref['render_seconds']:.1f}s rendering, {ref['paths_per_second'] / 1e6:.2f} M paths/s); "
        f"{ref['bad_hits']} sensor rays missed their surface; {ref['patch']} points per voxel, "
        f"{ref['patch_hidden']} of them inside a closed object and left out; voxel centre to nearest surface point: median "
        f"{np.median(ref['distance']):.3g}, max {ref['distance'].max():.3g} world units"
    )
    rel = ref["stderr"] / np.maximum(ref["b_ref"], 1e-30)
    lit = ref["b_ref"].sum(axis=1) > DEFAULT_FLOOR * np.median(ref["b_ref"].sum(axis=1))
    q = np.percentile(rel[lit], [50, 90, 99])
    click.echo(f"reference    relative standard error per voxel and channel: median {100 * q[0]:.2f}%, "
               f"90% {100 * q[1]:.2f}%, 99% {100 * q[2]:.2f}%")


def side_by_side_images(opts: ReferenceOptions) -> list[dict]:
    """Mitsuba's image of each camera next to ours; their paths and differences."""
    from pipeline.config import load_config

    images = []
    names = opts.cameras or [c.name for c in load_config(Path(opts.job_dir) / "config.toml").cameras]
    for name in names:
        t1 = time.perf_counter()
        out = render_side_by_side(opts.job_dir, name, spp=opts.spp, seed=opts.seed)
        images.append({k: str(v) for k, v in out.items()})
        click.echo(
            f"image        {name}: {opts.spp} spp in {time.perf_counter() - t1:.1f}s; |ours - Mitsuba| / Mitsuba "
            f"(luminance): median {100 * out['median_abs_rel_diff']:.1f}%, 90% {100 * out['p90_abs_rel_diff']:.1f}%\n"
            f"             {out['png']}\n             {out['exr']}"
        )
    return images


def against_mitsuba(opts: ReferenceOptions) -> str:
    """Path-trace the reference, compare, render the cameras, store; the report's text."""
    try:
        import mitsuba  # noqa: F401
    except ImportError:
        raise click.ClickException(INSTALL_HINT)
    t0 = time.perf_counter()
    ref = reference_radiosity(opts.job_dir, samples=opts.samples, subset=opts.subset, seed=opts.seed,
                              passes=opts.passes, patch=opts.patch, verbose=True)
    describe_reference(ref)
    report = compare(opts.job_dir, seen_only(opts.job_dir, ref) if opts.seen else ref)
    text = format_report(report, seconds=ref["seconds"], samples=ref["samples"])
    click.echo(text)
    images = side_by_side_images(opts) if opts.spp > 0 else []
    if opts.store is not None:
        save_reference(opts.store, ref)
        click.echo(f"stored       {opts.store} ({opts.store.stat().st_size / 1e6:.2f} MB)")
    if opts.json_out is not None:
        report = dict(report, images=images, samples=ref["samples"], seconds=ref["seconds"],
                      paths_per_second=ref["paths_per_second"], mitsuba_version=ref["mitsuba_version"])
        opts.json_out.write_text(json.dumps(report, indent=1))
    click.echo(f"total        {time.perf_counter() - t0:.1f}s")
    return text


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
@click.option("--write-docs", is_flag=True, help="also write the comparison into docs/benchmarks.md (bench.report)")
def main(**options):
    opts = ReferenceOptions(**options)
    text = against_stored(opts) if opts.stored is not None else against_mitsuba(opts)
    if opts.write_docs:
        what = f"stored reference `{opts.stored}`" if opts.stored is not None else "Mitsuba 3, path-traced now"
        body = f"Job `{opts.job_dir}` against {what}" + (", seen voxels only" if opts.seen else "") + ".\n\n" + fenced(text)
        write_docs("mitsuba_reference", body, command_line(), title="A job against Mitsuba 3")


if __name__ == "__main__":
    main()
