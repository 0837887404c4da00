"""Whether a stage's numba kernels will be compiled on this run: the notice a first run prints.

numba compiles a kernel at its first call and keeps the machine code in its
on-disk cache (``__pycache__`` beside the sources, or ``NUMBA_CACHE_DIR``);
later processes load it in milliseconds.  A fresh clone, a new numba or
Python, or an edited source has no usable entry, and its first job spends
minutes compiling.  :func:`notice` looks at the cache index of a stage's
entry kernels, as numba itself will (the source file's stamp, the
bytecode's hash, the CPU), and says so in one line before the stage starts.

The dask workers of a LocalCluster share this cache directory, so the
driver can tell for them too, once, before the shards go out.
"""

from __future__ import annotations

import importlib

from pipeline.progress import say

# Groups of entry kernels ``(module, name, seconds)``, with what they are in a
# user's words: ``seconds`` is the CPU time their cold compile took on the
# 2-core reference machine (callees included), for the notice's estimate.
# An entry kernel compiles whatever it calls that is not cached; a group is
# named by its stage, or by the stage and the method that calls it.
KERNELS = {
    "voxelize": ("the voxelization kernels", (
        ("workers.voxelize", "_sample_all", 12.5), ("workers.voxelize", "_reduce", 4.0),
        ("workers.coverage", "crease_normals", 8.5), ("workers.coverage", "outline_coverage", 3.0),
        ("workers.octree", "morton_codes", 0.5), ("workers.octree", "_build", 7.5))),
    "voxelize-elements": ("the voxelization kernels", (
        ("workers.elements", "voxel_table", 2.5), ("workers.coverage", "clipped_moments", 3.0),
        ("workers.elements", "_neighbour_pairs", 6.0), ("workers.elements", "_group", 2.0),
        ("workers.elements", "_anchors", 1.0), ("workers.elements", "_split", 5.5),
        ("workers.elements", "_clear_planes", 0.5), ("workers.elements", "_proxies", 1.5),
        ("workers.elements", "_contacts", 2.0))),
    # the workers' kernels, and the buried test's weights in the driver after the shards
    "parallel": ("the line kernels", (
        ("workers.parallel_lines", "neighbour_lists", 15.0), ("workers.parallel_lines", "trace_pairs", 40.0),
        ("workers.parallel_lines", "voxel_major", 14.0), ("workers.propagate", "_weight_scales", 5.0))),
    "walk": ("the line walk kernels", (
        ("workers.visibility", "trace_rows", 11.5), ("workers.buried", "back_weight_rows", 3.0),
        ("workers.propagate", "_weight_scales", 5.0))),
    "walk-elements": ("the line walk kernels", (
        ("workers.element_lines", "trace_element_rows", 10.0), ("workers.buried", "back_weight_rows", 3.0),
        ("workers.propagate", "_weight_scales", 5.0))),
    "propagate": ("the sweep kernels", (("workers.sphere", "_voronoi_cells", 5.5),)),
    "propagate-parallel": ("the sweep kernels", (
        ("workers.propagate", "gather_chunk", 2.0), ("workers.propagate", "finish_jacobi", 3.5))),
    "propagate-walk": ("the sweep kernels", (
        ("workers.propagate", "gauss_seidel_rows", 3.0), ("workers.propagate", "jacobi_rows", 9.5))),
    "render": ("the render kernels", (("workers.render", "_render_kernel", 9.0),)),
    "sensors": ("the sensor kernels", (("workers.render", "_probe_kernel", 15.0),)),
}


def cached(dispatcher) -> bool | None:
    """Whether numba's on-disk cache holds a compile of ``dispatcher`` for its current source (any signature).

    True also when this process has compiled it already; None when it cannot
    tell (not a caching numba dispatcher, or a numba whose cache works
    otherwise).
    """
    try:
        if dispatcher.overloads:
            return True
        cache = dispatcher._cache
        index = cache._cache_file._load_index()
        if not index:
            return False
        _, magic, hashes = cache._index_key(None, dispatcher.targetctx.codegen())
        return any(key[1] == magic and key[2] == hashes for key in index)
    except Exception:  # noqa: BLE001 - numba internals: without them, no notice
        return None


def to_compile(*groups):
    """``(what, seconds)``: what the groups' kernels are and the estimated compile seconds of those not cached
    (0 when every entry kernel is cached, or it cannot tell)."""
    what, seconds = KERNELS[groups[0]][0], 0.0
    for group in groups:
        for module, name, s in KERNELS[group][1]:
            if cached(getattr(importlib.import_module(module), name)) is False:
                seconds += s
    return what, seconds


def notice(label: str, *groups, verbose=True) -> bool:
    """Print ``LABEL  compiling WHAT (first run only, about N s)`` if kernels of the groups are not cached.

    The estimate is CPU seconds of one process (LocalCluster workers each
    compile their own copy, side by side).  Returns whether it printed.
    """
    what, seconds = to_compile(*groups)
    if not seconds:
        return False
    say(f"{label:<12} compiling {what} (first run only, about {_rounded(seconds)} s)", verbose)
    return True


def _rounded(seconds):
    # an estimate: to 5 s below a minute, to 10 s above
    step = 5 if seconds < 60 else 10
    return max(step, int(round(seconds / step)) * step)
