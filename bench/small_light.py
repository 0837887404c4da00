"""Lights seen edge-on: the power a small light and a floating panel give a floor below and a wall beside.

For each resolution, visibility method and receiver it runs the scene of
``reference.scenes.small_light_job`` (a 0.3 x 0.2 light of exitance 100
facing down 4 units above an 8 x 8 floor, or beside an 8 x 4 wall 3 units
away; ``--panel`` adds a 2 x 1.5 panel) and prints the power the receiver
gets against E A cos(theta) cos(theta') / (pi r^2) summed over the voxel
centres of both (``received_and_exact``), and for the floor against the real
light at its real place (E A F, F = 0.5541 for the small light).

    python -m bench.small_light [--resolutions "12 16 20 24 32"] [--panel] [--write-docs]
"""

import platform
import tempfile
import time
from pathlib import Path

import click

from bench.report import Transcript, command_line, write_docs
from reference.scenes import received_and_exact, small_light_job


def measure(name, size, res, method, receiver) -> str:
    """One row: run the job in a temporary directory, the power received against the exact one."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        g, light, rec = small_light_job(Path(tmp), receiver, method, size, resolution=res)
        seconds = time.perf_counter() - t0
        got, exact = received_and_exact(g, light, rec)
    eaf = f"{got / (100.0 * 0.06 * 0.5541):.3f}" if receiver == "floor" and size == (0.3, 0.2) else ""
    return (f"| {name} | {res} | {method} | {receiver} | {int(light.sum())} | {len(light)} | {seconds:.1f} | "
            f"{got:.4f} | {exact:.4f} | {got / exact:.3f} | {eaf} |")


@click.command()
@click.option("--resolutions", default="12 16 20 24 32", show_default=True)
@click.option("--panel", is_flag=True, help="also the 2 x 1.5 panel")
@click.option("--write-docs", "write_docs_too", is_flag=True, help="also write the table into docs/benchmarks.md (bench.report)")
def main(resolutions, panel, write_docs_too):
    print(f"# {platform.node()}, {platform.processor() or platform.machine()}, python {platform.python_version()}")
    say = Transcript()
    say("| light | resolution | method | receiver | light voxels | N | job s | received W | exact at voxel centres W | ratio | against E A F |")
    say("|---|---|---|---|---|---|---|---|---|---|---|")
    sizes = [("0.3 x 0.2", (0.3, 0.2))] + ([("2 x 1.5", (2.0, 1.5))] if panel else [])
    for name, size in sizes:
        for res in [int(r) for r in resolutions.split()]:
            for method in ("walk", "parallel"):
                for receiver in ("floor", "wall"):
                    say(measure(name, size, res, method, receiver))
    if write_docs_too:
        write_docs("small_light", say.text(), command_line(), title="Lights seen edge-on")


if __name__ == "__main__":
    main()
