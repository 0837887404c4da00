"""The README's headline figures: accuracy, speed and scale of whole jobs, measured now.

    python -m bench.headline            # the two Cornell cases (a few minutes)
    python -m bench.headline --scale    # and the living room at scale 1 (the paper's scale)
    python -m bench.headline --case walk --no-write   # measure and print only

Each case runs as a fresh ``python -m pipeline.cli run CONFIG --out JOBDIR``
in a temporary directory, measured by ``bench.scale_job`` (after an unreported
tiny warm-up job per visibility method, so that numba's compile is not
counted):

* **whole job s**: wall time of the command, start to exit;
* **peak memory**: the largest sum of RSS over the job's process tree (the
  driver and its dask workers), sampled every 0.1 s (pages shared between
  processes count once per process); the largest single process (``wait4``)
  is printed too;
* **store**: the bytes of ``store.zarr`` (the job's own ``timings.json``);
* **accuracy** (Cornell cases): the job's B against the stored Mitsuba 3
  reference (``tests/data/cornell_reference.npz``,
  ``tests/data/cornell_walk_reference.npz``) by ``reference.compare``, as
  ``tests/test_reference.py`` does: the per-voxel relative RMSE and the worst
  error of a surface's mean B (any channel).

``--scale`` adds ``configs/living_room/living_room.toml`` (N about 10^6,
R = 30) through ``bench.scale``, which prints its per-stage table; it has no
Mitsuba reference.  The table goes between ``<!-- headline:begin -->`` and
``<!-- headline:end -->`` of ``README.md`` with the date, machine, commit and
command, and the same block into ``docs/benchmarks.md`` (``bench.report``).
The block holds what this run measured, nothing kept from earlier runs: the
README's table is regenerated with ``python -m bench.headline --scale``.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

import click

from bench.report import DOCS_PAGE, Provenance, command_line, provenance, write_block, write_docs
from bench.scale_job import read_json, run_job, warm_up

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
README_MARKERS = ("<!-- headline:begin -->", "<!-- headline:end -->")
LIVING_ROOM = ROOT / "configs" / "living_room" / "living_room.toml"
SAMPLE_INTERVAL_S = 0.1
METHODS = {"parallel": "parallel lines", "walk": "octree walk"}


@dataclass(frozen=True)
class Case:
    """A headline job: its config and, where one is stored, its Mitsuba reference."""

    label: str
    config: Path
    reference: Path | None


CASES = {
    "cornell": Case("Cornell box, default", ROOT / "configs" / "cornell_box" / "cornell_box.toml",
                    ROOT / "tests" / "data" / "cornell_reference.npz"),
    "walk": Case("Cornell box, the paper's walk", ROOT / "configs" / "cornell_box" / "cornell_box_walk.toml",
                 ROOT / "tests" / "data" / "cornell_walk_reference.npz"),
}


@dataclass(frozen=True)
class HeadlineOptions:
    """The command line of ``bench.headline`` (see its ``--help``), frozen."""

    cases: tuple[str, ...] = tuple(CASES)
    scale: bool = False
    scale_out: Path = ROOT / "bench" / "out" / "headline_scale"
    workers: int | None = None
    warmup: bool = True
    write: bool = True
    readme: Path = README
    docs: Path = DOCS_PAGE
    jobs: Path | None = None


@dataclass(frozen=True)
class Row:
    """What one case measured (bytes, seconds; errors as fractions, None without a reference)."""

    case: str
    config: Path
    voxels: int
    radius: float
    method: str
    seconds: float
    peak_rss: float | None
    largest_process_rss: float | None
    store_bytes: int
    load_before: float  # 1-minute load average when the job started
    voxel_rmse: float | None = None
    worst_surface: float | None = None
    worst_surface_name: str | None = None


def method_label(config) -> str:
    """``parallel lines, Jacobi`` from a loaded config."""
    vis = METHODS.get(config.visibility.method, config.visibility.method)
    return f"{vis}, {config.propagation.method.replace('gauss-seidel', 'Gauss-Seidel').replace('jacobi', 'Jacobi')}"


def accuracy(job: Path, stored: Path, config) -> dict:
    """The job against its stored Mitsuba reference (``reference.compare``), after the checks of tests/test_reference.py."""
    from pipeline.scene import load_scene
    from reference import REGENERATE_HINT, compare, format_report, load_reference, scene_hash

    ref = load_reference(stored)
    digest = scene_hash(load_scene(config), config.scene.background, config.voxelization.resolution)
    if digest != ref["config_hash"]:
        raise click.ClickException(f"the scene of {job} differs from the one {stored.name} was made for: {REGENERATE_HINT}")
    try:
        report = compare(job, ref)
    except ValueError as err:  # the voxels differ from the reference's
        raise click.ClickException(str(err)) from None
    click.echo(format_report(report))
    return report


def worst_surface(report: dict) -> tuple[float, str]:
    """(largest |relative error| of a surface mean over channels, that surface's name)."""
    best = max(report["surfaces"], key=lambda s: max(abs(e) for e in s["rel_error"]))
    return report["worst_surface_error"], best["surface"]


def measure_case(key: str, case: Case, tmp: Path, workers) -> Row:
    """Run one case fresh in ``tmp``; its row."""
    from pipeline.config import load_config

    job, log = tmp / key / "job", tmp / key / "job.log"
    click.echo(f"\n{case.label}: python -m pipeline.cli run {shown(case.config)} ...")
    raw = run_job(case.config, job, log, SAMPLE_INTERVAL_S, workers)
    if raw["rc"] != 0:
        raise click.ClickException(f"{case.label}: the job failed (exit {raw['rc']}):\n{log.read_text()[-3000:]}")
    timings = read_json(job / "timings.json")
    config = load_config(job / "config.toml")
    rss = [s["rss"] for s in raw["samples"]]
    report = accuracy(job, case.reference, config) if case.reference is not None else None
    worst, name = worst_surface(report) if report else (None, None)
    return Row(case=case.label, config=case.config, voxels=int(timings["voxels"]),
               radius=float(config.visibility.radius), method=method_label(config), seconds=raw["wall"],
               peak_rss=float(max(rss)) if rss else None,
               largest_process_rss=float(raw["totals"]["max_rss_one_process"]),
               store_bytes=int(timings["store_bytes"]), load_before=raw["load_before"][0],
               voxel_rmse=report["voxel_rel_rmse"] if report else None, worst_surface=worst, worst_surface_name=name)


def measure_scale(opts: HeadlineOptions) -> Row:
    """The living room at scale 1 through ``bench.scale`` (its per-stage table is printed); its row."""
    from bench.scale import run_scale
    from bench.scale_plan import ScaleOptions
    from pipeline.config import load_config

    doc = run_scale(ScaleOptions(config=LIVING_ROOM, workers=opts.workers, out=opts.scale_out, no_disk=True,
                                 warmup=opts.warmup, keep_stores=False))
    (result,) = doc["runs"].values()
    if result.get("error"):
        raise click.ClickException(f"the scale job failed: {result['error']}")
    info = result["info"]
    config = load_config(Path(result["job_dir"]) / "config.toml")
    total = next(r for r in result["stages"] if r["stage"] == "total")
    return Row(case="Living room, scale 1", config=LIVING_ROOM, voxels=int(info["N"]),
               radius=float(config.visibility.radius), method=method_label(config), seconds=result["wall"],
               peak_rss=total["peak_rss"], largest_process_rss=float(result["totals"]["max_rss_one_process"]),
               store_bytes=int(info["timings"]["store_bytes"]), load_before=result["load_before"][0])


def shown(path: Path) -> str:
    """``path`` relative to the repository root where it lies inside it."""
    try:
        return str(path.resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


def percent(x) -> str:
    return "-" if x is None else f"{100 * x:.2f}%"


def table(rows: list[Row]) -> str:
    """The headline table (markdown)."""
    head = ("| case | voxels | R | method | whole job s | peak memory | store bytes | per-voxel RMSE vs Mitsuba "
            "| worst surface mean error |")
    lines = [head, "|---|---:|---:|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        peak = "-" if r.peak_rss is None else f"{r.peak_rss / 2**30:.2f} GiB"
        worst = percent(r.worst_surface) + (f" ({r.worst_surface_name})" if r.worst_surface_name else "")
        lines.append(f"| {r.case} (`{shown(r.config)}`) | {r.voxels:,} | {r.radius:g} | {r.method} "
                     f"| {r.seconds:.1f} | {peak} | {r.store_bytes / 1e6:,.1f} MB | {percent(r.voxel_rmse)} | {worst} |")
    return "\n".join(lines)


def notes(rows: list[Row]) -> str:
    """How the columns were measured, with the largest single process of each case."""
    largest = "; ".join(f"{r.case}: {r.largest_process_rss / 2**30:.2f} GiB" for r in rows if r.largest_process_rss)
    load = "; ".join(f"{r.case}: {r.load_before:.2f}" for r in rows)
    return ("Whole job: wall time of `python -m pipeline.cli run CONFIG --out JOBDIR`, fresh job directory, numba's "
            f"cache warm; load average when each job started ({load}). Peak memory: the largest RSS summed over the job's process tree (driver and dask workers, "
            f"sampled every {SAMPLE_INTERVAL_S:g} s); largest single process ({largest}). Store: bytes of `store.zarr`. "
            "Accuracy: `reference.compare` against the stored Mitsuba 3 reference in `tests/data/`.")


def readme_provenance(prov: Provenance) -> str:
    """The README's line under the table: the command; the date, machine and commit stay in docs/benchmarks.md.

    The README carries no dates or commit hashes (tests/test_docs.py), so it
    points at the page that has the run's provenance.
    """
    return (f"Command: `{prov.command}`. The date, machine and commit of the run: "
            "[docs/benchmarks.md](docs/benchmarks.md#headline-figures).")


def write_tables(rows: list[Row], prov: Provenance, readme: Path, docs: Path) -> None:
    """The table into the README's headline block and into docs/benchmarks.md."""
    body = f"{table(rows)}\n\n{notes(rows)}"
    begin, end = README_MARKERS
    text = readme.read_text() if readme.is_file() else ""
    if begin in text and end in text:
        write_block(readme, begin, end, f"{table(rows)}\n\n{readme_provenance(prov)}")
        click.echo(f"wrote the headline table of {readme}")
    else:
        click.echo(f"{readme} has no {begin} ... {end} block: not written there", err=True)
    write_docs("headline", body, prov.command, page=docs, title="Headline figures", prov=prov)


def headline(opts: HeadlineOptions) -> list[Row]:
    """Measure every case ``opts`` asks for, print the table and write it (unless ``opts.write`` is false)."""
    unknown = set(opts.cases) - set(CASES)
    if unknown:
        raise click.UsageError(f"unknown case(s) {', '.join(sorted(unknown))}: choose from {', '.join(CASES)}")
    prov = provenance(command_line())
    rows = []
    with tempfile.TemporaryDirectory(prefix="headline-") as tmp:
        where = Path(tmp) if opts.jobs is None else opts.jobs.resolve()
        if opts.warmup and opts.cases:
            warm_up([(CASES[k].config, {}) for k in opts.cases], where, opts.workers)
        for key in opts.cases:
            rows.append(measure_case(key, CASES[key], where, opts.workers))
    if opts.scale:
        rows.append(measure_scale(opts))
    click.echo(f"\n{table(rows)}\n\n{notes(rows)}\n\n{prov.markdown()}")
    if opts.write:
        write_tables(rows, prov, opts.readme, opts.docs)
    return rows


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--case", "cases", multiple=True, type=click.Choice(list(CASES)), default=tuple(CASES), show_default=True,
              help="the Cornell cases to measure (repeat the option for several)")
@click.option("--scale", is_flag=True, help="also the living room at scale 1 through bench.scale (many minutes)")
@click.option("--scale-out", type=click.Path(file_okay=False, path_type=Path), default=HeadlineOptions.scale_out,
              show_default=True, help="bench.scale's results folder of the --scale run (its store is deleted)")
@click.option("--workers", type=int, help="LocalCluster workers of each job (default one per core)")
@click.option("--warmup/--no-warmup", default=True, show_default=True,
              help="first an unreported tiny job per visibility method, so that numba's compile is not timed")
@click.option("--write/--no-write", default=True, show_default=True,
              help="write the table into README.md and docs/benchmarks.md")
@click.option("--readme", type=click.Path(dir_okay=False, path_type=Path), default=README, show_default=True,
              help="the README whose headline block is replaced")
@click.option("--docs", type=click.Path(dir_okay=False, path_type=Path), default=DOCS_PAGE, show_default=True,
              help="the docs page that gets the same block (bench.report)")
@click.option("--jobs", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="keep the Cornell job directories here (default: a temporary directory, deleted)")
def main(**options):
    """Headline figures of whole jobs: time, peak memory, store bytes, accuracy against Mitsuba 3."""
    headline(HeadlineOptions(**options))


if __name__ == "__main__":
    main()
