"""``kill -9`` at random moments of a job, then ``resume``: is B bit-identical to an uninterrupted run?

For each case (the Cornell box, one OBJ, at a low resolution: the octree walk
with Gauss-Seidel, parallel lines with Jacobi, parallel lines with Anderson
mixing) it first runs the job to completion as ``python -m pipeline.cli run
CONFIG --out JOBDIR`` for the reference B (``radiosity/B``), watching
``state/status.json`` to time its stages (voxelize with the cluster's start,
visibility, propagate, render; each lasts until the next begins, render
until ``done``).  Then, ``--trials`` times (case and target
stage taken in turn, so every pair comes up), it starts the same command in
a fresh job directory, waits for the target stage to begin, waits a random
fraction of that stage's reference duration (seeded RNG; for visibility,
until a random number of its shards, 1 to all but one, have their markers:
most of that stage's time is the workers' start), sends SIGKILL to
the command's whole process group (the driver and its dask workers), waits
until no process of the group is left, runs ``python -m pipeline.cli resume
JOBDIR`` and compares its ``radiosity/B`` with the reference by
``np.array_equal``.  The stage killed is what ``state/status.json`` says
after the kill (with the shard markers on disk or the sweep reached), not
the target: a stage can end before its moment comes.  A job that finished
before its kill (the machine ran faster than for the reference) is started
again with half the delay, at most four times, and counted apart.

    python -m bench.kill_resume [--trials 20] [--seed 0] [--resolution 24] [--radius 8] [--no-write]
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np
import psutil
import zarr

from bench.report import Transcript, command_line, provenance, write_docs

ROOT = Path(__file__).resolve().parents[1]
CORNELL_OBJ = ROOT / "configs" / "cornell_box" / "cornell_box.obj"
STAGES = ("voxelize", "visibility", "propagate", "render")
POLL_S = 0.005
JOB_TIMEOUT_S = 600
ATTEMPTS = 4  # starts of one trial whose job may finish before its kill


@dataclass(frozen=True)
class Case:
    label: str
    method: str  # [visibility] method
    propagation: str  # [propagation] method
    anderson: int


CASES = (
    Case("walk, Gauss-Seidel", "walk", "gauss-seidel", 0),
    Case("parallel, Jacobi", "parallel", "jacobi", 0),
    Case("parallel, Anderson 4", "parallel", "jacobi", 4),
)


def write_config(path: Path, case: Case, resolution: int, radius: int) -> Path:
    """A Cornell config for ``case``: several visibility shards and tens of sweeps, so every stage lasts."""
    path.write_text(f"""
[[objects]]
mesh = "{CORNELL_OBJ}"

[voxelization]
resolution = {resolution}

[visibility]
radius = {radius}
method = "{case.method}"
shard_voxels = 256
chunk_voxels = 128
pairs_per_shard = 16
chunk_entries = 16384

[propagation]
method = "{case.propagation}"
max_iterations = 400
tolerance = 1e-7
anderson = {case.anderson}

[[cameras]]
name = "front"
position = [278.0, 273.0, -800.0]
look_at = [278.0, 273.0, 0.0]
fov = 39.3
width = 192
height = 192
""")
    return path


def cli(*args) -> list[str]:
    return [sys.executable, "-m", "pipeline.cli", *args, "--workers", "1"]


def start(cmd, log: Path) -> subprocess.Popen:
    # a session of its own: SIGKILL to its process group reaches the dask workers too
    return subprocess.Popen(cmd, cwd=ROOT, start_new_session=True, stdin=subprocess.DEVNULL,
                            stdout=open(log, "ab"), stderr=subprocess.STDOUT)


def status(job: Path) -> dict:
    try:
        return json.loads((job / "state" / "status.json").read_text())
    except (OSError, ValueError):
        return {}


def group_alive(pgid: int) -> bool:
    """Whether any process of group ``pgid`` is left that is not a zombie."""
    for proc in psutil.process_iter(["status"]):
        try:
            if os.getpgid(proc.pid) == pgid and proc.info["status"] != psutil.STATUS_ZOMBIE:
                return True
        except (ProcessLookupError, psutil.Error, PermissionError):
            continue
    return False


def radiosity(job: Path) -> np.ndarray:
    return np.asarray(zarr.open_group(str(job / "store.zarr"), mode="r")["radiosity/B"][...])


def run_reference(config: Path, job: Path, log: Path) -> dict:
    """Run to completion; the seconds from the start of each stage (as status.json shows it) to the next."""
    t0 = time.perf_counter()
    proc = start(cli("run", str(config), "--out", str(job)), log)
    seen = {}
    while proc.poll() is None:
        stage = status(job).get("stage")
        if stage and stage not in seen:
            seen[stage] = time.perf_counter() - t0
        time.sleep(POLL_S)
        if time.perf_counter() - t0 > JOB_TIMEOUT_S:
            proc.kill()
            raise RuntimeError(f"reference run of {config} took over {JOB_TIMEOUT_S} s (log {log})")
    end = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"reference run of {config} failed with status {proc.returncode} (log {log})")
    # render ends at "done", not at the exit, so that its moments fall in the render
    starts = [seen.get(s) for s in STAGES] + [seen.get("done"), end]
    durations = {}
    for i, s in enumerate(STAGES):
        nxt = next(t for t in starts[i + 1:] if t is not None)
        durations[s] = max(nxt - starts[i], POLL_S) if starts[i] is not None else POLL_S
    return {"durations": durations, "total": end, "shards": int(status(job).get("shards_total", 0))}


def markers(job: Path) -> int:
    return len(list(job.glob("state/visibility/*/*.done")))


def kill_once(config: Path, job: Path, log: Path, stage: str, delay: float, after_markers: int = 0) -> dict | None:
    """Start the job, SIGKILL its group ``delay`` s after ``stage`` begins; what status.json says then (None: it finished first).

    ``after_markers`` > 0 (visibility): kill once that many shard markers are on disk instead.
    """
    proc = start(cli("run", str(config), "--out", str(job)), log)
    t0 = time.perf_counter()
    began = None
    target = STAGES.index(stage)
    while proc.poll() is None and time.perf_counter() - t0 < JOB_TIMEOUT_S:
        now = time.perf_counter()
        if began is None:
            s = status(job).get("stage")
            if s in STAGES and STAGES.index(s) >= target:
                began = now
        if after_markers and markers(job) >= after_markers:
            break
        if not after_markers and began is not None and now - began >= delay:
            break
        time.sleep(POLL_S)
    if proc.poll() is not None:
        return None
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.time() + 30
    while group_alive(proc.pid) and time.time() < deadline:
        time.sleep(0.05)
    if group_alive(proc.pid):
        raise RuntimeError(f"processes of group {proc.pid} outlived SIGKILL by 30 s")
    info = status(job)
    return {"stage": info.get("stage", "(no status)"), "markers": markers(job),
            "shards_total": info.get("shards_total"), "iteration": info.get("iteration"),
            "config_written": (job / "config.toml").is_file()}


@click.command()
@click.option("--trials", default=20, show_default=True, help="kills, each followed by a resume")
@click.option("--seed", default=0, show_default=True, help="seed of the kill moments")
@click.option("--resolution", default=24, show_default=True)
@click.option("--radius", default=8, show_default=True)
@click.option("--no-write", is_flag=True, help="print only; do not write docs/benchmarks.md")
def main(trials, seed, resolution, radius, no_write):
    prov = provenance(command_line())
    rng = random.Random(seed)
    say = Transcript()
    with tempfile.TemporaryDirectory(prefix="kill_resume-") as tmp:
        tmp = Path(tmp)
        log = tmp / "log.txt"
        refs = []
        say("| case | voxelize s | visibility s | propagate s | render s | whole run s |")
        say("|---|---|---|---|---|---|")
        for n, case in enumerate(CASES):
            config = write_config(tmp / f"case{n}.toml", case, resolution, radius)
            ref_job = tmp / f"reference{n}"
            timing = run_reference(config, ref_job, log)
            refs.append((config, radiosity(ref_job), timing))
            d = timing["durations"]
            say(f"| {case.label} | " + " | ".join(f"{d[s]:.2f}" for s in STAGES) + f" | {timing['total']:.1f} |")
        say()
        say("| trial | case | target | moment after its start | killed in | progress at the kill | resume s | B bit-identical |")
        say("|---|---|---|---|---|---|---|---|")
        killed, identical, finished_first = Counter(), Counter(), 0
        failures = []
        for trial in range(trials):
            n = trial % len(CASES)
            stage = STAGES[trial % len(STAGES)]
            config, reference, timing = refs[n]
            delay = rng.uniform(0.0, timing["durations"][stage])
            # most of the visibility stage's time is its workers' start: its moments are spread over its shards
            after = rng.randint(1, max(timing["shards"] - 1, 1)) if stage == "visibility" else 0
            moment = f"{after} markers" if after else f"{delay:.2f} s"
            for attempt in range(ATTEMPTS):
                job = tmp / f"trial{trial}-{attempt}"
                info = kill_once(config, job, log, stage, delay, after)
                if info is not None:
                    break
                # the machine ran faster than during the reference: the same stage, sooner
                finished_first += 1
                delay /= 2
            if info is None:
                say(f"| {trial + 1} | {CASES[n].label} | {stage} | {moment} | (finished before the kill, "
                    f"{ATTEMPTS} times) | | | |")
                continue
            progress = ""
            if info["stage"] == "visibility":
                progress = f"{info['markers']}/{info['shards_total']} shards marked done"
            elif info["stage"] == "propagate" and info["iteration"] is not None:
                progress = f"after sweep {info['iteration']}"
            t0 = time.perf_counter()
            proc = subprocess.run(cli("resume", str(job)), cwd=ROOT, stdin=subprocess.DEVNULL,
                                  stdout=open(log, "ab"), stderr=subprocess.STDOUT, timeout=JOB_TIMEOUT_S)
            resume_s = time.perf_counter() - t0
            same = proc.returncode == 0 and np.array_equal(radiosity(job), reference)
            if proc.returncode != 0:
                failures.append(f"trial {trial + 1}: resume exited with status {proc.returncode}")
            elif not same:
                b = radiosity(job)
                failures.append(f"trial {trial + 1}: B differs in {int((b != reference).any(axis=1).sum())} of "
                                f"{len(b)} voxels, max |diff| {float(np.abs(b - reference).max()):.3e}")
            killed[info["stage"]] += 1
            identical[info["stage"]] += same
            say(f"| {trial + 1} | {CASES[n].label} | {stage} | {moment} | {info['stage']} | {progress} | "
                f"{resume_s:.1f} | {'yes' if same else 'NO'} |")
        say()
        say("| stage killed | kills | resumed bit-identical |")
        say("|---|---|---|")
        for s in sorted(killed, key=lambda s: STAGES.index(s) if s in STAGES else len(STAGES)):
            say(f"| {s} | {killed[s]} | {identical[s]} |")
        say(f"| all | {sum(killed.values())} | {sum(identical.values())} |")
        say()
        say(f"Runs that finished before their kill moment and were drawn again: {finished_first}.")
        for line in failures:
            say(f"- {line}")
        if failures:
            say()
            say("The log of every run: " + str(log))
            print(log.read_text()[-20000:])
    if not no_write:
        write_docs("kill_resume", say.text(), prov.command, title="kill -9 and resume", prov=prov)


if __name__ == "__main__":
    main()
