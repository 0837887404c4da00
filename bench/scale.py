"""How each stage of a whole job scales with N and R, against this machine's disk.

    python -m bench.scale --living-room --scales 1/8,1/4,1/2,1 --radius 30 \\
        --radii 10,15,20,30 --radii-scale 1/8 --compare-scale 1/8 --out bench/out/scale
    python -m bench.scale --config configs/cornell_box/cornell_box.toml --resolution 48 --radius 12

Every job runs as its own ``python -m pipeline.cli run CFG --out JOBDIR`` subprocess
(fresh job directory) and prints one table per run, one row per stage.  What is
measured, and how (nothing printed is assumed or copied from elsewhere):

* **Disk** (``--no-disk`` skips it): in the ``--out`` file system, a file of
  ``--disk-bytes`` is written in blocks of ``--disk-block-mib`` random bytes and
  fsynced; open to fsync is timed (write MB/s).  The file's pages are then
  dropped with ``posix_fadvise(POSIX_FADV_DONTNEED)`` and it is read back in the
  same blocks, timed (read MB/s), and deleted.  ``/proc/self/io`` read_bytes
  over the read tells how much of it really came from storage (printed).
* **Process tree**: every ``--interval`` s (0.1) psutil reads the driver and all
  of its descendants (the dask workers): RSS (summed over the tree: pages shared
  between processes count once per process), user+system CPU time and
  ``/proc/PID/io`` read_bytes / write_bytes (bytes that went to or came from the
  storage layer; page-cache hits are not reads).  A process that has exited
  keeps its last sample.  The kernel adds a reaped child's I/O to its parent's
  counters, so a child that vanished while its parent in the tree was alive
  drops out of the I/O sum (its parent now carries it).  At the end the driver
  is reaped with ``wait4``: its rusage (user+sys of the driver and every
  descendant reaped inside the tree) and the change in this script's own
  ``/proc/self/io`` across the reap (the driver's counters, which by then hold
  its reaped descendants') give exact totals; what the samples missed (the last
  < 0.1 s of each process) is printed as the "unsampled tail" and falls in the
  last row.  A descendant still alive after the driver exited is reported.
* **Stage boundaries**: the job writes ``state/status.json`` (polled every
  0.02 s; absent or half-written files are skipped) and, at the end,
  ``timings.json`` with each stage's exact wall time.  Voxelize starts at the
  ``updated`` time of the first "voxelize" status; voxelize, cluster start and
  visibility follow from their timings.  Render starts at the ``updated`` time
  of the "render" status if a poll saw it, else at the mtime of
  ``radiosity/B/zarr.json`` (the last write of the propagate stage); propagate
  ends there and its timing gives its start.  The rows marked ``*`` are the time
  between the job's own timers: start-up (interpreter, imports, config), the
  LocalCluster's close between visibility and propagate, and exit (store scan,
  timings.json, shutdown); they add up to the whole command's wall time.  CPU
  and bytes of a stage are the tree totals interpolated at its boundaries; its
  peak RSS is the largest sample inside it (``~``: no sample fell inside, the
  two around it are used).  A failed job has no timings.json: its samples are
  attributed to the stage status.json showed at the time.
* **I/O floor** of a stage: bytes written / write bandwidth + bytes read / read
  bandwidth, both measured above; wall/floor says how far the stage is from
  being bound by storage.  Reads served by the page cache cost no floor: the
  script does not drop caches (that needs root and disturbs other work).
* **Store**: ``du`` (allocated blocks) and apparent size of ``store.zarr``, and of
  ``visibility/`` in it; N from ``voxels/ijk``, |Sigma_R| from
  ``directions/offset`` (their ``zarr.json`` shapes); sweeps from the
  ``radiosity/B`` attribute "iterations", seconds per sweep from
  ``state/checkpoint.json`` (the job times each sweep); lines traced from the
  job's own log line; shard seconds from the shard markers.
* **Scaling**: visibility wall time against N at fixed R (``--scales`` or
  ``--resolutions``) and against |Sigma_R| at fixed scale (``--radii``), with the
  least-squares slope of log t on log x.
* **Comparison** (``--compare``, ``--compare-scale``): the same scene with
  ``[visibility] method = "walk"`` and ``"parallel"``, side by side, the ratio
  of their times and the largest difference of their B.  ``"parallel"`` does
  not run Gauss-Seidel, so both runs set ``[propagation] method = "jacobi"``
  unless ``--compare-propagation config``.  A config loader that does not know
  the key makes the walk run use the default (the walk) and the parallel run
  fail with the loader's message.

Linux only (``/proc``, ``wait4``, ``posix_fadvise``).  Scene configs are never edited: each run gets a copy in ``OUT/configs/`` with
its overrides (resolution, R, methods) and absolute mesh paths.  The living
room comes from ``configs/living_room/make_living_room.py --scale S --out DIR``.
Results go to ``OUT/results.json`` (after every run) and ``OUT/results.md``;
per-run sample timelines to ``OUT/timelines/``, job logs to ``OUT/logs/``;
with ``--write-docs`` the markdown tables also go to ``docs/benchmarks.md``
(``bench.report``).

The pieces: ``bench.scale_plan`` (options, scene points, jobs),
``bench.scale_config`` (config copies), ``bench.scale_job`` and
``bench.scale_sampler`` (measuring one job), ``bench.scale_machine`` (machine
and disk), ``bench.scale_report`` (tables and notes).
"""

from __future__ import annotations

import sys
from pathlib import Path

import click

from bench.report import command_line, demote_headings, write_docs
from bench.scale_job import job_command, warm_up
from bench.scale_machine import header_lines, machine_info, measure_disk, parse_size
from bench.scale_plan import Plan, ScaleOptions, make_plan, run_spec
from bench.scale_report import compare_section, run_header, run_notes, scaling_section, stage_table, write_outputs

ROOT = Path(__file__).resolve().parents[1]


def measure_machine(opts: ScaleOptions, out: Path):
    """(machine info, disk bandwidth or None, header lines)."""
    machine = machine_info(out, job_command())
    disk, disk_error = None, "--no-disk"
    if not opts.no_disk:
        try:
            disk = measure_disk(out, parse_size(opts.disk_bytes), opts.disk_block_mib << 20)
        except OSError as err:
            disk_error = f"failed: {err}"
    return machine, disk, header_lines(machine, disk, disk_error)


def run_all(plan: Plan, opts: ScaleOptions, out: Path, disk, doc: dict, md: list) -> int:
    """Run and report every job of the plan; the number that failed or were not run."""
    failed = 0
    for i, spec in enumerate(plan.specs.values()):
        click.echo(f"\n[{i + 1}/{len(plan.specs)}] {spec.name} ...", nl=False)
        result = run_spec(spec, out, opts.interval, opts.workers, disk, opts.keep_stores)
        doc["runs"][spec.name] = result
        write_outputs(out, doc, None)
        if result.get("error"):
            failed += 1
        if result.get("rc") is None:
            click.echo(f" not run: {result['error']}")
            md += [f"## {spec.name}", f"not run: {result['error']}"]
            continue
        click.echo(f" {result['wall']:.1f} s, exit status {result['rc']}\n")
        click.echo(run_header(result))
        click.echo(stage_table(result))
        notes = run_notes(result)
        click.echo("\n".join("  " + n for n in notes))
        md += [f"## {run_header(result)}", stage_table(result, md=True), "\n".join(f"- {n}" for n in notes)]
        if result.get("error"):
            click.echo(f"  FAILED: {result['error']}")
            md.append(f"FAILED: {result['error']}")
    return failed


def series_sections(plan: Plan, doc: dict, md: list) -> None:
    """The scaling fits of the N and R series and the walk/parallel comparison, printed and added to ``md``."""
    for key, title, xkey in (("scale", "visibility against N", "N"), ("radii", "visibility against |Sigma_R|", "directions")):
        names = plan.series[key]
        if len(names) < 2:
            continue
        runs = [doc["runs"][n] for n in names]
        what = [r["point"] if key == "scale" else f"R {r['info'].get('radius', '?'):g}" for r in runs]
        text, fits = scaling_section(f"{title} ({', '.join(what)})", runs, xkey)
        text_md, _ = scaling_section(f"## {title}", runs, xkey, md=True)
        doc["fits"][key] = fits
        if text:
            click.echo("\n" + text)
            md.append(text_md)
    if plan.series["compare"]:
        walk, par = (doc["runs"][plan.series["compare"][m]] for m in ("walk", "parallel"))
        text, cmp = compare_section(walk, par)
        text_md, _ = compare_section(walk, par, md=True)
        doc["compare"] = cmp
        click.echo("\n" + text)
        md += ["## walk against parallel", text_md]


def run_scale(opts: ScaleOptions) -> dict:
    """Measure every job ``opts`` asks for; print, write ``OUT/results.*`` (and the docs); the results document."""
    out = opts.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    plan = make_plan(opts, out)
    machine, disk, head = measure_machine(opts, out)
    click.echo("\n".join(head))
    doc = {"argv": sys.argv, "machine": machine, "disk": disk, "runs": {}, "series": plan.series, "fits": {}}
    md = ["# bench.scale", "```\n" + "\n".join(head) + "\n```"]
    write_outputs(out, doc, None)
    if opts.warmup:
        warm_up([(spec.source, spec.overrides_dict()) for spec in plan.specs.values()], out, opts.workers)
    doc["failed"] = run_all(plan, opts, out, disk, doc, md)
    series_sections(plan, doc, md)
    write_outputs(out, doc, md)
    click.echo(f"\nresults: {out / 'results.json'}, {out / 'results.md'}")
    if opts.write_docs:
        write_docs("scale", demote_headings("\n\n".join(md[1:])), command_line())
    return doc


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--config", "config", type=click.Path(exists=True, dir_okay=False, path_type=Path), help="a job config (TOML) to measure")
@click.option("--living-room", is_flag=True, help="the living room from configs/living_room/make_living_room.py")
@click.option("--scales", help="living room: voxel-count factors of the scale series [1/8,1/4,1/2,1]")
@click.option("--resolutions", help="--config: [voxelization] resolutions of the scale series, e.g. 32,48,64")
@click.option("--resolution", type=int, help="--config: resolution of the base point (default: the config's own)")
@click.option("--radius", type=float, help="R of the scale series and the comparison (default: the config's own)")
@click.option("--radii", help="radii of the R series at fixed scale, e.g. 10,15,20,30")
@click.option("--radii-scale", help="living room: scale of the R series [the smallest of --scales]")
@click.option("--compare", is_flag=True, help="also run the comparison walk / parallel at the base point")
@click.option("--compare-scale", help="living room: scale of the comparison (implies --compare)")
@click.option("--compare-propagation", type=click.Choice(["jacobi", "config"]), default="jacobi", show_default=True,
              help="[propagation] method of both comparison runs; 'config' keeps the config's")
@click.option("--method", type=click.Choice(["walk", "parallel"]), help="[visibility] method of the series (default: the config's)")
@click.option("--workers", type=int, help="LocalCluster workers (pipeline.cli run --workers; default one per core)")
@click.option("--out", "out", type=click.Path(file_okay=False, path_type=Path), default=ROOT / "bench" / "out" / "scale",
              show_default=True, help="results, config copies, job directories")
@click.option("--disk-bytes", default="2GiB", show_default=True, help="size of the disk bandwidth test file")
@click.option("--disk-block-mib", type=click.IntRange(16, 64), default=32, show_default=True, help="its block size")
@click.option("--no-disk", is_flag=True, help="skip the disk measurement (no I/O floor)")
@click.option("--skip-scaling", is_flag=True, help="skip the scale and R series (e.g. only --compare)")
@click.option("--warmup/--no-warmup", default=True, show_default=True,
              help="first run an unreported tiny job per method (resolution 16, R 3) so numba's cache is warm")
@click.option("--interval", type=click.FloatRange(0.02, 10), default=0.1, show_default=True, help="seconds between samples")
@click.option("--keep-stores/--delete-stores", default=True, show_default=True, help="keep each job's store.zarr")
@click.option("--write-docs", is_flag=True, help="also write the tables into docs/benchmarks.md (bench.report)")
def main(**options):
    """Per-stage wall, CPU, peak RSS and storage bytes of whole radiosity jobs, against the measured disk bandwidth;
    scaling of visibility with N and R; the walk against the parallel visibility."""
    doc = run_scale(ScaleOptions(**options))
    if doc["failed"]:
        click.echo(f"{doc['failed']} run(s) failed or were not run", err=True)
        sys.exit(1)


if __name__ == "__main__":
    main()
