"""The weight of a direction: the paper's face solid angles against Voronoi cells.

Prints, for several R, the bias of each weight rule on a small light (the
mean error of ``sum cos A(v)`` over the directions inside a cone, over cone
axes scattered around an axis, a diagonal, or anywhere; see
``reference.scenes.cone_weight_bias``), then the h -> 0 limit of the analytic
form factors at each R (``reference.scenes.direction_quadrature``: the part of
the pipeline's error that only R removes), and the time to compute the cells.

    python -m bench.direction_weights [--radii "10 16 20 30 38"] [--write-docs]
"""

import platform
import time

import click

from bench.report import Transcript, command_line, demote_headings, write_docs
from reference import scenes
from workers.sphere import discrete_sphere, voronoi_solid_angles

AROUND = {"axis": (0, 0, 1), "diagonal": (1, 1, 1), "anywhere": None}
CONES = (7, 10, 20, 45)
FORM_FACTORS = {
    "parallel squares, distance 1": (scenes.direction_quadrature_parallel_squares, scenes.ff_parallel_squares(1, 1, 1)),
    "perpendicular squares": (scenes.direction_quadrature_perpendicular_squares, scenes.ff_perpendicular_rectangles(1, 1, 1)),
    "coaxial discs, r = a": (scenes.direction_quadrature_coaxial_discs, scenes.ff_coaxial_discs(0.5, 0.5, 0.5)),
}


def cone_rows(radii, say) -> list:
    """The small-light table, one row per R and cone axes; [(R, directions, seconds of the cells)]."""
    say("\n## Small lights: mean relative error of sum cos A(v) over a cone (1000 cone axes)\n")
    say("| R | axes | " + " | ".join(f"{c} deg faces / Voronoi" for c in CONES) + " |")
    say("|---|---|" + "---|" * len(CONES))
    timing = []
    voronoi_solid_angles(discrete_sphere(1)[0])  # compile outside the timing
    for r in radii:
        offsets, faces = discrete_sphere(r)
        t0 = time.perf_counter()
        cells = voronoi_solid_angles(offsets)
        timing.append((r, len(offsets), time.perf_counter() - t0))
        for name, around in AROUND.items():
            spread = 180.0 if around is None else 6.0
            cols = []
            for deg in CONES:
                a = scenes.cone_weight_bias(offsets, faces, around or (0, 0, 1), deg, spread_deg=spread)
                b = scenes.cone_weight_bias(offsets, cells, around or (0, 0, 1), deg, spread_deg=spread)
                cols.append(f"{a:+.2%} / {b:+.2%}")
            say(f"| {r:g} | {name} | " + " | ".join(cols) + " |")
    return timing


@click.command()
@click.option("--radii", default="10 16 20 30 38", show_default=True)
@click.option("--write-docs", "write_docs_too", is_flag=True, help="also write the tables into docs/benchmarks.md (bench.report)")
def main(radii, write_docs_too):
    radii = [float(r) for r in radii.split()]
    print(f"# {platform.node()}, {platform.processor() or platform.machine()}, python {platform.python_version()}")
    say = Transcript()
    timing = cone_rows(radii, say)
    say("\n## Form factors as h -> 0 at fixed R (directions only), relative error faces / Voronoi\n")
    say("| R | " + " | ".join(FORM_FACTORS) + " |")
    say("|---|" + "---|" * len(FORM_FACTORS))
    for r in radii:
        cols = []
        for fn, exact in FORM_FACTORS.values():
            cols.append(f"{fn(r, weights='faces') / exact - 1:+.2%} / {fn(r) / exact - 1:+.2%}")
        say(f"| {r:g} | " + " | ".join(cols) + " |")
    say("\n## Voronoi cells: time\n")
    for r, d, s in timing:
        say(f"- R {r:g}: {d} directions, {s * 1e3:.0f} ms")
    if write_docs_too:
        write_docs("direction_weights", demote_headings(say.text()), command_line(),
                   title="The weight of a direction: face solid angles against Voronoi cells")


if __name__ == "__main__":
    main()
