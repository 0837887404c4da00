"""The weight of a direction: the paper's face solid angles against Voronoi cells.

Prints, for several R, the bias of each weight rule on a small light (the
mean error of ``sum cos A(v)`` over the directions inside a cone, over cone
axes scattered around an axis, a diagonal, or anywhere; see
``tests/scenes.cone_weight_bias``), then the h -> 0 limit of the analytic
form factors at each R (``tests/scenes.direction_quadrature``: the part of
the pipeline's error that only R removes), and the time to compute the cells.

    python bench/direction_weights.py [--radii "10 16 20 30 38"]
"""

import platform
import sys
import time
from pathlib import Path

import click

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from reference import scenes  # noqa: E402
from workers.sphere import discrete_sphere, voronoi_solid_angles  # noqa: E402

AROUND = {"axis": (0, 0, 1), "diagonal": (1, 1, 1), "anywhere": None}
CONES = (7, 10, 20, 45)
FORM_FACTORS = {
    "parallel squares, distance 1": (scenes.direction_quadrature_parallel_squares, scenes.ff_parallel_squares(1, 1, 1)),
    "perpendicular squares": (scenes.direction_quadrature_perpendicular_squares, scenes.ff_perpendicular_rectangles(1, 1, 1)),
    "coaxial discs, r = a": (scenes.direction_quadrature_coaxial_discs, scenes.ff_coaxial_discs(0.5, 0.5, 0.5)),
}


@click.command()
@click.option("--radii", default="10 16 20 30 38", show_default=True)
def main(radii):
    radii = [float(r) for r in radii.split()]
    print(f"# {platform.node()}, {platform.processor() or platform.machine()}, python {platform.python_version()}")
    print("\n## Small lights: mean relative error of sum cos A(v) over a cone (1000 cone axes)\n")
    print("| R | axes | " + " | ".join(f"{c} deg faces / Voronoi" for c in CONES) + " |")
    print("|---|---|" + "---|" * len(CONES))
    timing = []
    for r in radii:
        offsets, faces = discrete_sphere(r)
        voronoi_solid_angles(discrete_sphere(1)[0])  # compile outside the timing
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
            print(f"| {r:g} | {name} | " + " | ".join(cols) + " |")
    print("\n## Form factors as h -> 0 at fixed R (directions only), relative error faces / Voronoi\n")
    print("| R | " + " | ".join(FORM_FACTORS) + " |")
    print("|---|" + "---|" * len(FORM_FACTORS))
    for r in radii:
        cols = []
        for fn, exact in FORM_FACTORS.values():
            cols.append(f"{fn(r, weights='faces') / exact - 1:+.2%} / {fn(r) / exact - 1:+.2%}")
        print(f"| {r:g} | " + " | ".join(cols) + " |")
    print("\n## Voronoi cells: time\n")
    for r, d, s in timing:
        print(f"R {r:g}: {d} directions, {s * 1e3:.0f} ms")


if __name__ == "__main__":
    main()
