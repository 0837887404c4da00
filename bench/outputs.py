"""The users' outputs against exact answers: sensor points, view factors, the energy balance.

    python -m bench.outputs            # measure, print, write docs/outputs.md
    python -m bench.outputs --no-docs  # measure and print only

* **Sensor points** (:func:`reference.lighting.light_over_floor`): a 2 x 2
  light of 100 W/m^2 facing down 4 units above an 8 x 8 floor, six sensors
  facing up whose irradiance from the light is exact; the error of each,
  for the walk and the parallel lines, one element a voxel and surface
  elements, at resolutions 16 and 32 (R = 16), 16384 rays a point.
* **Unit cube view factors** (:func:`reference.lighting.unit_cube`): the
  largest error of opposite (0.199825) and adjacent (0.200044) faces, the
  largest row-sum error and reciprocity error A_i F_ij vs A_j F_ji.
* **Energy balance** of each job: emitted + from the sky against absorbed +
  escaped (``workers.results.energy_balance``), and the light's emitted
  power against its mesh's.

The tables go into ``docs/outputs.md`` with the date, machine, commit and command.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import click
import numpy as np

import pipeline
from bench.report import ROOT, Transcript, command_line, provenance, write_docs
from reference import lighting

PAGE = ROOT / "docs" / "outputs.md"
PAGE_HEAD = ("# Sensors, view factors and the energy balance against exact answers\n\nWritten by "
             "`python -m bench.outputs`, not by hand.\n")
VARIANTS = (("walk", False), ("parallel", False), ("walk", True))


def _model(method, elements):
    return f"{method}, {'surface elements' if elements else 'one element a voxel'}"


def sensor_row(tmp, res, method, elements):
    config, exact = lighting.light_over_floor(Path(tmp) / f"l{res}{method}{int(elements)}", resolution=res,
                                              method=method, elements=elements)
    t0 = time.perf_counter()
    r = pipeline.run(config, config.source.parent / "job", verbose=False)
    seconds = time.perf_counter() - t0
    e = np.load(r.job_dir / "sensors" / "up.npz")["irradiance"][:, 0]
    err = 100 * (e / exact - 1)
    emitted = r.energy["emitted"][0] / (lighting.LIGHT_EXITANCE * (2 * lighting.LIGHT_HALF) ** 2)
    return (f"| {res} | {_model(method, elements)} | " + " | ".join(f"{x:+.1f}" for x in err)
            + f" | {np.abs(err).max():.1f} | {emitted:.4f} | {np.abs(r.energy['imbalance']).max():.2e} "
              f"| {seconds:.1f} |")


def cube_row(tmp, res, radius, method, elements):
    config = lighting.unit_cube(Path(tmp) / f"c{res}{method}{int(elements)}", resolution=res, radius=radius,
                                method=method, elements=elements)
    t0 = time.perf_counter()
    r = pipeline.run(config, config.source.parent / "job", verbose=False, view_factors=True)
    seconds = time.perf_counter() - t0
    z = np.load(r.job_dir / "view_factors.npz")
    labels = list(z["labels"])
    inner = [labels.index(f"face{i}/grey") for i in range(6)]
    f = z["F"][np.ix_(inner, inner)]
    opp = np.array([f[i, i ^ 1] for i in range(6)]) / lighting.CUBE_OPPOSITE - 1
    adj = np.array([f[i, j] for i in range(6) for j in range(6) if i // 2 != j // 2]) / lighting.CUBE_ADJACENT - 1
    af = z["area"][inner, None] * f
    rec = np.abs(af - af.T).max() / af.max()
    turned = 100 * z["turned_back"][inner].max()
    return (f"| {res} | {radius:g} | {_model(method, elements)} | {100 * opp.min():+.2f} .. {100 * opp.max():+.2f} | "
            f"{100 * adj.min():+.2f} .. {100 * adj.max():+.2f} | {100 * z['F'][inner][:, -1].max():.2f} | "
            f"{turned:.2g} | {100 * rec:.2f} | {np.abs(r.energy['imbalance']).max():.2e} | {seconds:.1f} |")


@click.command()
@click.option("--docs/--no-docs", "write", default=True, show_default=True,
              help="write the tables into docs/outputs.md")
def main(write):
    prov = provenance(command_line())
    say = Transcript()
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        say("### Sensor points under a square light")
        say()
        say("Error of the irradiance of six upward sensors against the exact value from the light "
            "(`reference.lighting.rectangle_irradiance`), %: on the floor's centre, 1 and 2 above it, "
            "on the floor 2 off axis, at (2, 1, 1), and 1 below the light. 16384 rays a point, R = 16. "
            "Emitted / mesh power: the light's. Imbalance: |emitted + from sky - absorbed - escaped| / source, "
            "the largest channel.")
        say()
        say("| resolution | model | (0,0,0) | (0,1,0) | (0,2,0) | (2,0,0) | (2,1,1) | (0.3,3,0.2) | max |err| % | "
            "emitted / mesh power | imbalance | job s |")
        say("|---|---|---|---|---|---|---|---|---|---|---|---|")
        for res in (16, 32):
            for method, elements in VARIANTS:
                say(sensor_row(tmp, res, method, elements))
        say()
        say("### Unit cube view factors")
        say()
        say("Opposite and adjacent faces against 0.199825 and 0.200044, % (range over the pairs); the inner "
            "faces' largest sky view factor, %; the largest share of a face's lines that met neither a face nor "
            "the sky (turned back, or lost), %; the largest |A_i F_ij - A_j F_ji| over the largest A F, %.")
        say()
        say("| resolution | R | model | opposite % | adjacent % | sky % | turned back % | reciprocity % | "
            "imbalance | job s |")
        say("|---|---|---|---|---|---|---|---|---|---|")
        for res, radius in ((24, 12), (32, 20)):
            for method, elements in VARIANTS:
                say(cube_row(tmp, res, radius, method, elements))
    say()
    say(f"{time.perf_counter() - start:.0f} s in all.")
    if write:
        if not PAGE.is_file():
            PAGE.write_text(PAGE_HEAD)
        write_docs("outputs", say.text(), prov.command, page=PAGE, title="Against exact answers", prov=prov)


if __name__ == "__main__":
    main()
