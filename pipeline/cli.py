"""``radiosity``: a thin click layer over :mod:`pipeline.job` (``pipeline.run`` / ``resume`` / ``status``).

    radiosity run [CONFIG] [--out JOBDIR] [--scheduler ADDRESS] [--workers N]
    radiosity submit CONFIG --out JOBDIR [--scheduler ADDRESS] [--workers N]
    radiosity resume JOBDIR [--scheduler ADDRESS] [--workers N] [--detach]
    radiosity status JOBDIR
    radiosity plan CONFIG [--workers N] [--json]
    radiosity verify JOBDIR

A user's error (a bad config, mesh, path or scheduler, a full disk) prints
one line, ``radiosity: <message>``, and exits with status 2; ``--debug`` (or
``RADIOSITY_DEBUG=1``) prints the traceback as well.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import subprocess
import sys
import time
import traceback
import warnings
from pathlib import Path

import click

from pipeline.errors import UserError, user_message

USER_ERROR_STATUS = 2

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "cornell_box" / "cornell_box.toml"


def _config_path(config):
    if config is not None:
        return Path(config)
    if not DEFAULT_CONFIG.is_file():
        raise UserError(
            f"the embedded default scene is missing ({DEFAULT_CONFIG}); install the project with `pip install -e .` "
            "from its checkout, or pass a CONFIG"
        )
    return DEFAULT_CONFIG


def _debug() -> bool:
    ctx = click.get_current_context(silent=True)
    if ctx is not None and ctx.find_root().params.get("debug"):
        return True
    return os.environ.get("RADIOSITY_DEBUG", "").strip().lower() in ("1", "true", "yes", "on")


def _fail_cleanly(fn):
    """Print a user's error as one line ``radiosity: <message>`` and exit with status 2 (``--debug``: the traceback too).

    Other errors are bugs and keep their traceback, except a ``RuntimeError``
    (a job already running, a store replaced under a shard), which is one
    line with status 1.
    """

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except Exception as err:
            message, status = user_message(err), USER_ERROR_STATUS
            if message is None and isinstance(err, FileNotFoundError) and err.errno is None:
                message = str(err)  # "JOBDIR: not a job directory (no config.toml)"
            if message is None and isinstance(err, RuntimeError):
                message, status = " ".join(str(err).split()), 1
            if message is None:
                raise
            if _debug():
                traceback.print_exc()
            click.echo(f"radiosity: {message}", err=True)
            sys.exit(status)

    return wrapper


def _check_workers(workers):
    if workers is not None and workers < 1:
        raise UserError(f"--workers: must be >= 1, got {workers}")


def _show_warning(message, category, filename, lineno, file=None, line=None):
    # the pipeline's warnings name their file and key already: one line each
    text = " ".join(str(message).split())
    click.echo(f"radiosity: warning: {text}", err=True)


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("discrete-radiosity")
    except PackageNotFoundError:
        return "unknown (not installed)"


@click.group()
@click.option("--debug", is_flag=True, envvar="RADIOSITY_DEBUG",
              help="on an error, print the traceback as well as the one-line message (or RADIOSITY_DEBUG=1)")
@click.version_option(_version(), "--version", prog_name="radiosity", message="%(prog)s %(version)s")
@click.pass_context
def main(ctx, debug):
    """Discrete radiosity (Malgouyres): voxel-space global illumination, out of core on dask."""
    if debug and "RADIOSITY_DEBUG" not in os.environ:
        os.environ["RADIOSITY_DEBUG"] = "1"  # for the LocalCluster's workers (pipeline.worker_setup)
        ctx.call_on_close(lambda: os.environ.pop("RADIOSITY_DEBUG", None))
    if not _debug():
        shown = warnings.showwarning
        warnings.showwarning = _show_warning
        ctx.call_on_close(lambda: setattr(warnings, "showwarning", shown))


@main.command()
@click.argument("config", required=False, type=click.Path(dir_okay=False))
@click.option("--out", "out", type=click.Path(file_okay=False), help="job directory (default ./radiosity-<config name>)")
@click.option("--scheduler", help="address of an existing dask scheduler (default: an embedded LocalCluster)")
@click.option("--workers", type=int, help="LocalCluster worker processes (default one per core)")
@click.option("--quiet", is_flag=True, help="no progress output")
@click.option("--force", is_flag=True, help="run even if the estimate says the job cannot fit the disk or RAM")
@_fail_cleanly
def run(config, out, scheduler, workers, quiet, force):
    """Run a job; without CONFIG, the embedded Cornell box."""
    from pipeline.job import default_job_dir, run as run_job

    _check_workers(workers)
    path = _config_path(config)
    out = Path(out) if out else default_job_dir(path)
    click.echo(f"job          {out.resolve()}  (config {path})")
    with _interruptible(out):
        run_job(path, out, scheduler=scheduler, workers=workers, verbose=not quiet, force=force)


@main.command()
@click.argument("config", type=click.Path(dir_okay=False, exists=True))
@click.option("--out", "out", required=True, type=click.Path(file_okay=False), help="job directory")
@click.option("--scheduler", help="address of an existing dask scheduler")
@click.option("--workers", type=int, help="LocalCluster worker processes")
@click.option("--force", is_flag=True, help="run even if the estimate says the job cannot fit the disk or RAM")
@_fail_cleanly
def submit(config, out, scheduler, workers, force):
    """Start a job detached; returns at once and prints the job directory."""
    from pipeline.config import load_config
    from pipeline.job import JobDir, _check_size

    _check_workers(workers)
    cfg = load_config(config)  # fail now, not in the background
    if not force:
        _check_size(cfg, JobDir(out), scheduler, workers)
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    _detach(_command("run", str(Path(config).resolve()), "--out", str(out), scheduler=scheduler, workers=workers,
                     force=force), out)


@main.command()
@click.argument("job_dir", type=click.Path(file_okay=False, exists=True))
@click.option("--scheduler", help="address of an existing dask scheduler")
@click.option("--workers", type=int, help="LocalCluster worker processes")
@click.option("--detach", is_flag=True, help="resume in the background, like submit")
@click.option("--force", is_flag=True, help="resume even if the estimate says the job cannot fit the disk or RAM")
@_fail_cleanly
def resume(job_dir, scheduler, workers, detach, force):
    """Finish an interrupted job without recomputing finished shards."""
    from pipeline.job import resume as resume_job

    _check_workers(workers)
    if detach:
        _detach(_command("resume", str(Path(job_dir).resolve()), scheduler=scheduler, workers=workers, force=force),
                Path(job_dir).resolve())
        return
    with _interruptible(Path(job_dir)):
        resume_job(job_dir, scheduler=scheduler, workers=workers, force=force)


@main.command()
@click.argument("job_dir", type=click.Path(file_okay=False, exists=True))
@click.option("--json", "as_json", is_flag=True, help="print the status as JSON")
@_fail_cleanly
def status(job_dir, as_json):
    """Show a job's stage, shards done, last residual and whether it is running."""
    from pipeline.job import status as job_status

    info = job_status(job_dir)
    if as_json:
        click.echo(json.dumps(info, indent=1, sort_keys=True))
        return
    stage = info.get("stage", "not started")
    click.echo(f"job        {Path(job_dir).resolve()}")
    failed = not info["running"] and not info.get("finished") and info.get("failed")
    if info["running"]:
        state = f"running (pid {info['pid']} on {info['host']})"
    elif info.get("finished"):
        state = "finished"
    elif failed:
        state = f"failed; after fixing it: radiosity resume {Path(job_dir).resolve()}"
    else:
        state = "not running (interrupted or not started)"
    click.echo(f"state      {state}")
    if failed:
        click.echo(f"error      {info.get('error')}")
    click.echo(f"stage      {stage}")
    if "shards_total" in info:
        click.echo(f"shards     {info.get('shards_done', 0)}/{info['shards_total']} visibility shards done")
    if "iteration" in info:
        click.echo(f"residual   {info['residual']:.3e} after sweep {info['iteration']} (error bound {info['error_bound']:.3e})")
    for name, s in info.get("scenarios", {}).items():
        click.echo(f"scenario   {name}: {'finished' if s.get('finished') else s.get('stage', 'not started')}")
    if "updated" in info:
        click.echo(f"updated    {time.ctime(info['updated'])}")


@main.command()
@click.argument("config", required=False, type=click.Path(dir_okay=False))
@click.option("--workers", type=int, help="LocalCluster worker processes the job would run (default the config's)")
@click.option("--json", "as_json", is_flag=True, help="print the estimate as JSON")
@_fail_cleanly
def plan(config, workers, as_json):
    """Estimate a job's voxels, directions, store bytes, peak memory and time, without running it."""
    from pipeline.config import load_config
    from pipeline.plan import estimate

    est = estimate(load_config(_config_path(config)), workers=workers)
    if as_json:
        click.echo(json.dumps(est.as_dict(), indent=1, sort_keys=True))
    else:
        click.echo(est.table())


@main.command()
@click.argument("config", type=click.Path(dir_okay=False, exists=True))
@_fail_cleanly
def validate(config):
    """Check a config and every mesh and points file it names, without running anything; exit 2 on a problem."""
    from pipeline.config import load_config
    from pipeline.scene import load_scene
    import numpy as np

    from pipeline.scenarios import check_scenarios
    from pipeline.stages.sensors import read_points

    cfg = load_config(config)
    scene = load_scene(cfg)
    check_scenarios(cfg, [m.name for m in scene.materials], np.array([m.exitance for m in scene.materials]))
    for spec in cfg.sensors:
        if spec.points is not None:
            read_points(spec.points)
    lo, hi = scene.bounds()
    click.echo(f"config     {Path(config).resolve()}: valid")
    click.echo(f"scene      {len(cfg.objects)} objects, {len(scene.triangles)} triangles, {len(scene.materials)} "
               f"materials; bounds {lo.tolist()} .. {hi.tolist()}")
    click.echo(f"outputs    {len(cfg.cameras)} cameras, {len(cfg.sensors)} sensor sets, sky {cfg.scene.sky}, "
               f"{len(cfg.scenarios)} scenarios")


@main.command()
@click.argument("job_dir", type=click.Path(file_okay=False, exists=True))
def verify(job_dir):
    """Check every chunk (crc32c), shard manifest and checkpoint of a job; exit 1 if anything is damaged.

    Prints what a run or resume would trace again; changes nothing.
    """
    from pipeline.errors import UserError
    from pipeline.integrity import verify_job

    try:
        report = verify_job(job_dir)
    except UserError as err:
        click.echo(f"radiosity: {err}", err=True)
        sys.exit(2)
    click.echo(f"job        {Path(job_dir).resolve()}")
    click.echo(f"checked    {report.shards} visibility shards, every array's chunks, the checkpoint")
    for line in report.problems:
        click.echo(f"damaged    {line}")
    for shard, reason in sorted(report.retrace.items()):
        click.echo(f"retrace    shard {shard}: {reason}")
    click.echo("clean      nothing damaged" if report.clean else
               f"result     {len(report.problems) + len(report.retrace)} problems; `radiosity resume` sets them "
               "aside and computes them again")
    sys.exit(0 if report.clean else 1)


@main.command()
@click.argument("job_dir", type=click.Path(file_okay=False, exists=True))
@click.argument("points", type=click.Path(dir_okay=False, exists=True))
@click.option("--name", help="stem of the output files sensors/NAME.csv and .npz (default: the points file's stem)")
@click.option("--rays", type=click.IntRange(16, 1 << 20), default=4096, show_default=True,
              help="rays each point gathers along")
@_fail_cleanly
def probe(job_dir, points, name, rays):
    """Irradiance and illuminance at the points of POINTS (x y z dx dy dz per line), from a finished job's store."""
    from pipeline.config import SensorSpec
    from pipeline.results import open_results
    from pipeline.stages.sensors import SENSORS_DIR

    results = open_results(job_dir)
    spec = SensorSpec(name=name or Path(points).stem, points=Path(points).resolve(), rays=rays)
    f = results.measure_set(spec)
    click.echo(f"sensors    {f['points']} points -> {Path(job_dir).resolve() / SENSORS_DIR / spec.name}.csv")
    click.echo(f"lux        mean {f['lux_mean']:.4g}  min {f['lux_min']:.4g}  max {f['lux_max']:.4g}  "
               f"uniformity {f['uniformity']:.3f}")


@main.command()
@click.argument("job_dir", type=click.Path(file_okay=False, exists=True))
@click.option("--format", "formats", type=click.Choice(["ply", "glb"]), multiple=True,
              help="file formats (default both)")
@click.option("--max-edge", type=click.FloatRange(0.0), default=2.0, show_default=True,
              help="split triangles with an edge longer than this many voxels (0: as they are)")
@_fail_cleanly
def export(job_dir, formats, max_edge):
    """Each object's mesh with per-vertex B, irradiance and lux, and colours: JOBDIR/mesh/NAME.ply and .glb."""
    from pipeline.export import FORMATS, export as export_meshes

    export_meshes(job_dir, formats or FORMATS, max_edge)


@main.command("view-factors")
@click.argument("job_dir", type=click.Path(file_okay=False, exists=True))
@click.option("--scheduler", help="address of an existing dask scheduler")
@click.option("--workers", type=int, help="LocalCluster worker processes")
@_fail_cleanly
def view_factors(job_dir, scheduler, workers):
    """Surface-to-surface view factors (and to the sky) from a job's stored visibility: view_factors.csv / .npz.

    Resumes the job (nothing is traced or solved again when it has finished)
    and streams the store once per three surfaces.
    """
    from pipeline.job import resume as resume_job

    _check_workers(workers)
    with _interruptible(Path(job_dir)):
        resume_job(job_dir, scheduler=scheduler, workers=workers, view_factors=True)


@contextlib.contextmanager
def _interruptible(job_dir: Path):
    # Ctrl-C is a normal way to stop a long job: say how to go on, no traceback.
    try:
        yield
    except KeyboardInterrupt:
        click.echo(f"\ninterrupted; finished shards and sweeps are kept: radiosity resume {job_dir.resolve()}", err=True)
        sys.exit(130)


def _command(*args, scheduler=None, workers=None, force=False):
    # the command line of a detached run or resume: the same options either way
    cmd = [sys.executable, "-m", "pipeline.cli", *args]
    if scheduler:
        cmd += ["--scheduler", scheduler]
    if workers is not None:
        cmd += ["--workers", str(workers)]
    if force:
        cmd += ["--force"]
    return cmd


def _detach(cmd, out: Path):
    log = open(out / "log.txt", "ab")
    proc = subprocess.Popen(
        cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True, cwd=os.getcwd()
    )
    click.echo(f"submitted    pid {proc.pid}; follow with: radiosity status {out}  (log: {out / 'log.txt'})")
    click.echo(str(out))


if __name__ == "__main__":
    main()
