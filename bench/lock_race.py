"""Two ``radiosity run`` started at once on one job directory: exactly one may run.

Each trial writes a small config (the Cornell box at resolution 16, R 4, the
walk, one worker), starts two ``python -m pipeline.cli run CONFIG --out
JOBDIR`` processes at the same moment on a fresh job directory, and counts the
trials where exactly one finished (exit 0, ``timings.json`` written) and the
other was refused with "already running" (``pipeline.lock``).

    python -m bench.lock_race [--trials 20] [--write-docs]
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import click

from bench.report import Transcript, command_line, fenced, write_docs

ROOT = Path(__file__).resolve().parents[1]

CONFIG = """\
[[objects]]
mesh = "{mesh}"
[voxelization]
resolution = 16
[visibility]
radius = 4
method = "walk"
[propagation]
max_iterations = 20
[[cameras]]
name = "front"
position = [278.0, 273.0, -800.0]
look_at = [278.0, 273.0, 0.0]
width = 16
height = 16
[cluster]
workers = 1
"""


def race(folder: Path, trial: int) -> tuple[list[int], list[str], bool]:
    """Start two runs on ``folder/jobN`` at once: (exit codes, outputs, timings.json written)."""
    cfg = folder / "job.toml"
    cfg.write_text(CONFIG.format(mesh=(ROOT / "configs" / "cornell_box" / "cornell_box.obj").as_posix()))
    out = folder / f"job{trial}"
    cmd = [sys.executable, "-m", "pipeline.cli", "run", str(cfg), "--out", str(out), "--quiet"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    procs = [subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for _ in range(2)]
    outs = [p.communicate(timeout=600)[0] for p in procs]
    return [p.returncode for p in procs], outs, (out / "timings.json").is_file()


@click.command()
@click.option("--trials", default=20, show_default=True)
@click.option("--write-docs", "write_docs_too", is_flag=True, help="also write the result into docs/benchmarks.md")
def main(trials, write_docs_too):
    say = Transcript()
    one, refused_right = 0, 0
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for trial in range(trials):
            codes, outs, finished = race(Path(tmp), trial)
            ok = sorted(c == 0 for c in codes) == [False, True] and finished
            loser = outs[codes.index(max(codes))] if ok else ""
            named = ok and "already running" in loser
            one += ok
            refused_right += named
            say(f"trial {trial:2d}: exit codes {codes}; exactly one ran: {ok}; the other said 'already running': {named}")
    say(f"{trials} trials: exactly one ran in {one}, the other refused with 'already running' in {refused_right}; "
        f"{time.perf_counter() - t0:.0f} s")
    if write_docs_too:
        write_docs("lock_race", fenced(say.text()), command_line(), title="Two runs at once on one job directory")


if __name__ == "__main__":
    main()
