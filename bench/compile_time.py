"""The cold compile of the parallel-lines kernel ``trace_pairs``, in CPU seconds.

Most of a fresh clone's fast test tier is numba compiling kernels, and
``trace_pairs`` (``workers/parallel_lines.py``) is the longest of them.  Each
round runs a fresh Python process with an empty ``NUMBA_CACHE_DIR`` that builds
a 4 x 4 x 4 box shell (``reference.scenes.box_shell``), compiles the kernels it needs first (not counted), then
calls ``trace_pairs`` with the visibility stage's int16 inputs once and
prints the CPU seconds of that call (the compile; the trace itself takes
milliseconds).  To compare two versions, run each checkout's copy in turns::

    python -m bench.compile_time [--rounds 2]
"""

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import click

ROOT = Path(__file__).resolve().parents[1]

PROBE = """
import resource
import numpy as np
from workers.bundles import DirectionPairs, Octree, VoxelSet
from reference.scenes import box_shell
from workers.octree import build_octree
from workers.parallel_lines import axis_layouts, direction_pairs, neighbour_lists, trace_pairs
from workers.sphere import discrete_sphere

def cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime

ijk, nq, crease = box_shell(4)
dims = np.array([6, 6, 6], np.int64)
offsets, _ = discrete_sphere(2)
pairs = direction_pairs(offsets)
nb = neighbour_lists(Octree(build_octree(ijk, 3), 3, dims), VoxelSet(ijk, nq, crease))
layout = axis_layouts(ijk, dims)
c0 = cpu()
trace_pairs(nb, dims, VoxelSet(ijk.astype(np.int16), nq.astype(np.int16), crease), DirectionPairs(offsets, pairs),
            0, len(pairs), layout, 1)
print(f"{cpu() - c0:.1f}")
"""


@click.command()
@click.option("--rounds", default=2, show_default=True, help="fresh processes, each with an empty numba cache")
def main(rounds):
    for r in range(rounds):
        with tempfile.TemporaryDirectory() as cache:
            env = {**os.environ, "NUMBA_CACHE_DIR": cache, "PYTHONPATH": str(ROOT)}
            out = subprocess.run([sys.executable, "-c", PROBE], env=env, cwd=ROOT, capture_output=True, text=True,
                                 check=True)
        print(f"round {r + 1}: trace_pairs cold compile {out.stdout.strip()} s CPU ({ROOT})", flush=True)


if __name__ == "__main__":
    main()
