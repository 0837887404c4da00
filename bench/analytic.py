"""Discretization error against closed forms: resolution and R.

Each case of ``reference/scenes.py`` (form factors between squares and discs, the
interior of a sphere with non-uniform emission) runs through the real
pipeline at every (resolution, R) of the sweep, and its measured value is
compared with the exact one.  Prints, per case, one row per setting:

    resolution, voxels across the case's feature, R, N, |Sigma_R|, seconds,
    measured value, exact value, relative error

and a final line "within 2% from resolution X, R Y": the cheapest setting
(N * |Sigma_R|) from which on every setting of the sweep with at least that
resolution and at least that R is within 2%.

    python -m bench.analytic [--out bench/out/analytic] [--resolutions "16 24 32 48 64"] [--radii "6 10 16 24"]
                             [--cases squares1,squares1f,squares05,squares2,perpendicular,discs,discsfan,sphere]
                             [--write-docs]

Form factors: a black emitter (E = 1, rho = 0) and a grey receiver (rho = 0.5)
under a black open sky, F = area mean of B over the receiver / (rho E).
Sphere: B = E(x) + rho Ebar / (1 - rho) on every band; the error is the worst
band's area-mean B.  Its notes give the error of the same store solved again
with every voxel emitting its band's full E (``scenes.repropagate``): the
transport's own error, without the pipeline's per-voxel emission weights.
Form-factor notes give the h -> 0 limit at that R (``scenes.direction_quadrature``):
the part of the error only a larger R removes.  ``resolution`` counts voxels along the longest side of
the scene bounds, so the voxels across a unit square are resolution / 2 for
squares at distance 2 (bounds 1 x 1 x 2) and resolution for the others.
"""

import json
import os
import platform
import time
from pathlib import Path

import click

from bench.report import Transcript, command_line, fenced, write_docs
from reference import scenes

ROOT = Path(__file__).resolve().parents[1]

CASES = scenes.CASES
LIMIT = 0.02


def code_digest():
    """sha256 (12 hex) of the pipeline/ and workers/ sources actually imported: ties a table to a code state."""
    import hashlib

    import pipeline
    import workers

    h = hashlib.sha256()
    for pkg in (pipeline, workers):
        folder = Path(pkg.__file__).parent
        for f in sorted(folder.rglob("*.py")):
            h.update(f.relative_to(folder).as_posix().encode() + f.read_bytes())
    return h.hexdigest()[:12], str(Path(pipeline.__file__).parent.parent)


def within(rows, limit=LIMIT):
    """Cheapest (resolution, R) from which every row with res >= it and R >= it has error < limit, or None."""
    best = None
    for r in rows:
        region = [q for q in rows if q.resolution >= r.resolution and q.radius >= r.radius]
        if all(q.error < limit for q in region):
            cost = r.voxels * r.directions
            if best is None or cost < best[0]:
                best = (cost, r)
    return None if best is None else best[1]


def fmt_values(d):
    return " ".join(f"{k} {v:.5f}" for k, v in d.items()) if len(d) > 1 else f"{next(iter(d.values())):.5f}"


def row_notes(case, r, radius) -> list[str]:
    """What a row adds to its error: the h -> 0 limit, voxel means, background lines, emission factors."""
    notes = []
    if case.limit_at is not None:
        notes.append(f"h->0 limit at this R {100 * (case.limit_at(radius) / r.exact['F'] - 1):+.2f}%")
    if "F voxel mean" in r.extra:
        notes.append(f"voxel mean {r.extra['F voxel mean']:.5f}")
    if "pointwise rms" in r.extra:
        notes.append(f"pointwise rms {100 * r.extra['pointwise rms']:.2f}% max {100 * r.extra['pointwise max']:.1f}%")
        notes.append(f"background lines {r.extra['background hits']}")
    if "transport only error" in r.extra:
        notes.append(f"transport only (emission weights 1) {100 * r.extra['transport only error']:.2f}%")
    factors = {k: v for k, v in r.extra["emission factor"].items() if case.materials[k]["exitance"][0] > 0}
    notes.append("emission factor " + " ".join(f"{v:.3f}" for v in factors.values()))
    return notes


def sweep_case(key, resolutions, radii, out, workers, method, say):
    """Run one case over the sweep, printing a row per setting; its summary."""
    case = CASES[key](out / key / "meshes")
    say(f"\n== {case.name}   exact {fmt_values(case.exact)}" + "".join(f"; {k} {v:.6g}" for k, v in case.notes.items()))
    say(f"{'res':>4} {'across':>6} {'R':>4} {'N':>7} {'|S_R|':>6} {'s':>6}  {'measured':>10} {'exact':>10} {'rel err':>8}  notes")
    rows = []
    for res in resolutions:
        for radius in radii:
            r = scenes.run_case(case, res, radius, out / key / f"res{res}-R{radius:g}-{method}", workers=workers,
                                method=method)
            rows.append(r)
            worst = max(r.errors, key=r.errors.get)
            label = "" if len(r.exact) == 1 else f" ({worst})"
            say(f"{res:4d} {case.feature / r.extra['h']:6.1f} {radius:4g} {r.voxels:7d} {r.directions:6d} {r.seconds:6.1f}  "
                f"{r.measured[worst]:10.5f} {r.exact[worst]:10.5f} {100 * r.error:7.2f}%{label}  "
                f"{'; '.join(row_notes(case, r, radius))}")
    hit = within(rows)
    if hit is None:
        best = min(rows, key=lambda q: q.error)
        line = f"not within 2% at any setting of the sweep (best {100 * best.error:.2f}% at resolution {best.resolution}, R {best.radius:g})"
    else:
        line = f"within 2% from resolution {hit.resolution}, R {hit.radius:g}"
    say(f"{case.name}: {line}")
    return {
        "name": case.name,
        "exact": case.exact,
        "within_2pct": line,
        "rows": [
            {"resolution": r.resolution, "radius": r.radius, "voxels": r.voxels, "directions": r.directions,
             "seconds": r.seconds, "measured": r.measured, "error": r.error, "extra": r.extra}
            for r in rows
        ],
    }


@click.command()
@click.option("--out", default=str(ROOT / "bench" / "out" / "analytic"), type=click.Path(file_okay=False))
@click.option("--resolutions", default="16 24 32 48 64", help="[voxelization] resolution values")
@click.option("--radii", default="6 10 16 24", help="[visibility] radius values")
@click.option("--cases", default=",".join(CASES), help="comma-separated: " + ", ".join(CASES))
@click.option("--workers", default=2, help="LocalCluster workers")
@click.option("--method", default="walk", type=click.Choice(["walk", "parallel"]), help="[visibility] method")
@click.option("--write-docs", "write_docs_too", is_flag=True, help="also write the tables into docs/benchmarks.md (bench.report)")
def main(out, resolutions, radii, cases, workers, method, write_docs_too):
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    resolutions = [int(x) for x in resolutions.split()]
    radii = [float(x) for x in radii.split()]
    digest, where = code_digest()
    say = Transcript()
    say(f"machine: {platform.machine()}, {len(os.sched_getaffinity(0))} cores; {workers} workers; code {digest} ({where})")
    summary = {}
    t_all = time.perf_counter()
    for key in cases.split(","):
        summary[key] = sweep_case(key, resolutions, radii, out, workers, method, say)
        (out / "analytic.json").write_text(json.dumps(summary, indent=1, default=float))
    say(f"\nsummary ({time.perf_counter() - t_all:.0f} s in all)")
    for s in summary.values():
        say(f"  {s['name']}: {s['within_2pct']}")
    if write_docs_too:
        write_docs("analytic", f"{method} visibility, {workers} workers.\n\n" + fenced(say.text()), command_line(),
                   title="Discretization error against closed forms")


if __name__ == "__main__":
    main()
