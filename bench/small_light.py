"""Lights seen edge-on: the power a small light and a floating panel give a floor below and a wall beside.

For each resolution, visibility method and receiver it runs the scene of
``tests/test_stability.small_light_job`` (a 0.3 x 0.2 light of exitance 100
facing down 4 units above an 8 x 8 floor, or beside an 8 x 4 wall 3 units
away; ``--panel`` adds a 2 x 1.5 panel) and prints the power the receiver
gets against E A cos(theta) cos(theta') / (pi r^2) summed over the voxel
centres of both (``received_and_exact``), and for the floor against the real
light at its real place (E A F, F = 0.5541 for the small light).

    python bench/small_light.py [--resolutions "12 16 20 24 32"] [--panel]
"""

import platform
import sys
import tempfile
import time
from pathlib import Path

import click

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from reference.scenes import received_and_exact, small_light_job  # noqa: E402


@click.command()
@click.option("--resolutions", default="12 16 20 24 32", show_default=True)
@click.option("--panel", is_flag=True, help="also the 2 x 1.5 panel")
def main(resolutions, panel):
    print(f"# {platform.node()}, {platform.processor() or platform.machine()}, python {platform.python_version()}")
    print("| light | resolution | method | receiver | light voxels | N | job s | received W | exact at voxel centres W | ratio | against E A F |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    sizes = [("0.3 x 0.2", (0.3, 0.2))] + ([("2 x 1.5", (2.0, 1.5))] if panel else [])
    for name, size in sizes:
        for res in [int(r) for r in resolutions.split()]:
            for method in ("walk", "parallel"):
                for receiver in ("floor", "wall"):
                    with tempfile.TemporaryDirectory() as tmp:
                        t0 = time.perf_counter()
                        g, light, rec = small_light_job(Path(tmp), receiver, method, size, resolution=res)
                        seconds = time.perf_counter() - t0
                        got, exact = received_and_exact(g, light, rec)
                        eaf = f"{got / (100.0 * 0.06 * 0.5541):.3f}" if receiver == "floor" and size == (0.3, 0.2) else ""
                        print(f"| {name} | {res} | {method} | {receiver} | {int(light.sum())} | {len(light)} | {seconds:.1f} | "
                              f"{got:.4f} | {exact:.4f} | {got / exact:.3f} | {eaf} |", flush=True)


if __name__ == "__main__":
    main()
