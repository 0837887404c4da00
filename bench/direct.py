"""Direct light sampled on the emitters against direct light along the lines (``[propagation] direct``).

    python -m bench.direct            # measure, print, write docs/accuracy.md
    python -m bench.direct --no-docs  # measure and print only

* **A panel over a black floor** (:func:`reference.lighting.panel_over_black_floor`,
  resolution 64, R 16, the walk): the floor's irradiance is the light's direct
  light alone, exact at every element; the 5th, 50th and 95th percentile of
  each floor element's H over the exact value, for the lines and for 64, 256
  and 1024 strata of samples: the spread is the aliasing (lines) or the noise
  (samples), and must fall as the samples grow.
* **The Cornell box** against the stored Mitsuba 3 reference
  (``tests/data/cornell_reference.npz``, ``cornell_walk_reference.npz``): the
  default config and the paper's walk, each with the lines' direct light and
  then with sampled direct light on the same job directory (the visibility is
  reused, so the second run is the propagation alone): per-voxel RMSE over all
  voxels, on flat faces and on edge and corner voxels, the worst surface mean,
  and the propagation's seconds.

The tables go into ``docs/accuracy.md`` with the date, machine, commit and command.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path

import click
import numpy as np

import pipeline
from bench.report import ROOT, Transcript, command_line, provenance, write_docs
from pipeline.config import load_config
from reference import lighting
from reference.compare import compare

PAGE = ROOT / "docs" / "accuracy.md"
CORNELL = (("default", ROOT / "configs/cornell_box/cornell_box.toml", ROOT / "tests/data/cornell_reference.npz"),
           ("the paper's walk", ROOT / "configs/cornell_box/cornell_box_walk.toml",
            ROOT / "tests/data/cornell_walk_reference.npz"))


def panel_row(tmp, direct, samples):
    config = lighting.panel_over_black_floor(Path(tmp) / f"panel-{direct}-{samples}", direct=direct, samples=samples)
    t0 = time.perf_counter()
    r = pipeline.run(config, config.source.parent / "job", verbose=False)
    seconds = time.perf_counter() - t0
    ratio = lighting.floor_direct_error(pipeline.open(r.job_dir))
    p5, p50, p95 = np.percentile(ratio, [5, 50, 95])
    label = "lines" if direct == "lines" else f"sampled, {samples} strata"
    return (f"| {label} | {len(ratio)} | {p5:.4f} | {p50:.4f} | {p95:.4f} | {ratio.mean():.4f} "
            f"| {r.timings['propagate']:.1f} | {seconds:.1f} |")


def cornell_rows(tmp, name, path, reference, samples):
    ref = dict(np.load(reference))
    base = load_config(path)
    rows = []
    job = Path(tmp) / f"cornell-{path.stem}"
    for direct in ("lines", "sampled"):
        config = base.replace(propagation=dataclasses.replace(base.propagation, direct=direct,
                                                              direct_samples=samples), cameras=())
        r = pipeline.run(config, job, verbose=False)
        e = compare(job, ref)
        worst = max(e["surfaces"], key=lambda s: max(abs(x) for x in s["rel_error"]))
        label = "lines" if direct == "lines" else f"sampled, {samples} strata"
        rows.append(f"| {name} | {label} | {100 * e['voxel_rel_rmse']:.2f} | {100 * e['voxel_rel_rmse_flat']:.2f} "
                    f"| {100 * e['voxel_rel_rmse_edge']:.2f} | {100 * max(map(abs, worst['rel_error'])):.2f} "
                    f"({worst['surface']}) | {r.timings['propagate']:.1f} |")
    return rows


@click.command()
@click.option("--docs/--no-docs", "write", default=True, show_default=True,
              help="write the tables into docs/accuracy.md")
@click.option("--samples", default=256, show_default=True, help="strata of the Cornell runs' sampled direct light")
def main(write, samples):
    prov = provenance(command_line())
    say = Transcript()
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        say("### A panel over a black floor")
        say()
        say("The floor's H over the exact irradiance from the light (`reference.lighting.floor_direct_error`), "
            "per floor element away from the floor's rim: percentiles and mean. Resolution 64, R 16, the walk, "
            "one element a voxel.")
        say()
        say("| direct light | elements | 5th | 50th | 95th | mean | propagate s | job s |")
        say("|---|---|---|---|---|---|---|---|")
        say(panel_row(tmp, "lines", 256))
        for n in (64, 256, 1024):
            say(panel_row(tmp, "sampled", n))
        say()
        say("### The Cornell box against Mitsuba 3")
        say()
        say("Per-voxel relative RMSE against the stored reference, %, over every voxel, on flat faces and on edge "
            "and corner voxels (`reference.compare`); the worst surface mean's error, %; the propagation's "
            "seconds (the second run of each config reuses the first's visibility).")
        say()
        say("| config | direct light | per-voxel RMSE % | flat faces % | edges and corners % | worst surface % "
            "| propagate s |")
        say("|---|---|---|---|---|---|---|")
        for name, path, reference in CORNELL:
            for row in cornell_rows(tmp, name, path, reference, samples):
                say(row)
    say()
    say(f"{time.perf_counter() - start:.0f} s in all.")
    if write:
        write_docs("direct", say.text(), prov.command, page=PAGE, title="Direct light: sampled against the lines",
                   prov=prov)


if __name__ == "__main__":
    main()
