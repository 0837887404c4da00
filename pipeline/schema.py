"""Every persistent array of the job store, declared once.

Other tools read these names: keep them stable.  README.md ("Store layout")
documents the same table for users.
"""

from dataclasses import dataclass

import numpy as np
from zarr.codecs import BloscCodec, BloscShuffle


@dataclass(frozen=True)
class ArraySpec:
    name: str
    dtype: np.dtype
    dims: tuple[str, ...]
    units: str
    doc: str


def _spec(name, dtype, dims, units, doc):
    return ArraySpec(name, np.dtype(dtype), dims, units, doc)


ARRAYS = {
    s.name: s
    for s in (
        _spec("voxels/ijk", "int32", ("N", "3"), "voxel", "grid coordinates of each surface voxel (ids are Morton ranks)"),
        _spec("voxels/position", "float32", ("N", "3"), "world", "world coordinates of voxel centres"),
        _spec("voxels/normal", "float32", ("N", "3"), "1", "unit normal interpolated from the mesh"),
        _spec("voxels/normal_int", "int32", ("N", "3"), "1/4096", "integer normal used by the visibility pass"),
        _spec("voxels/crease", "int8", ("N",), "1", "1 for a voxel on a crease (box edge or corner), 0 elsewhere"),
        _spec("voxels/material", "int32", ("N",), "index", "material of each voxel, row of materials/*"),
        _spec("voxels/emission_weight", "float32", ("N",), "1", "fraction of its material's exitance the voxel emits"),
        _spec("materials/reflectance", "float32", ("M", "3"), "1", "RGB reflectance rho in [0, 1)"),
        _spec("materials/exitance", "float32", ("M", "3"), "W/m^2", "RGB exitance E"),
        _spec("octree/children", "int32", ("nodes", "8"), "index", "octree node table (see workers/octree.py)"),
        _spec("directions/offset", "int32", ("D", "3"), "voxel", "the voxels v of the discrete sphere Sigma_R"),
        _spec("directions/solid_angle", "float64", ("D",), "sr/pi", "A(v): solid angle of the faces F(v), over pi"),
        _spec("visibility/hits", "int32", ("N", "W"), "index", "I(x, v) over x's front directions; -1 background, -2 padding"),
        _spec("visibility/pairs", "int32", ("P", "2"), "index", "direction pairs (v, -v) of the parallel store, sphere indices"),
        _spec("visibility/lines", "int32", ("S", "E"), "index",
              "parallel store: per shard of pairs, each voxel's row in id order: for each pair with v . n != 0, I(x, v) if v . n > 0 else I(x, -v); -1 background"),
        _spec("visibility/line_counts", "int64", ("P", "2"), "1", "voxels of each pair with v . n > 0 and with v . n < 0"),
        _spec("visibility/line_heads", "int64", ("S", "K", "2"), "index",
              "per chunk of a shard row: the voxel of its first entry, and that voxel's entries in earlier chunks"),
        _spec("visibility/back_weight", "float32", ("S", "N"), "sr/pi",
              "per shard (one row for the walk), each voxel's sum of cos * A(v) over the lines that meet a surface from behind"),
        _spec("visibility/buried", "int8", ("N",), "1", "0 open; 1 sealed, 2 partial for a voxel inside a solid (its back hits carry more than half its weight): every line of a sealed voxel (back hits 99% of the weight or more), and every line of a partial one that does not escape (a back hit, a miss, a hit in its 26-neighbourhood), sees the voxel itself"),
        _spec("radiosity/B", "float32", ("N", "3"), "W/m^2", "RGB radiosity of each voxel"),
    )
}


def visibility_codec():
    """Codec of ``visibility/hits``, chosen by ``bench/codecs.py`` on the Cornell box.

    Blosc zstd level 5 with byte shuffle.  Measured on the default Cornell
    job (N = 25k, R = 20, 8 chunks of 1024 x 2013 int32, one thread): ratio
    5.1x against 3.5x for zstd + bitshuffle and 3.4x for lz4 + shuffle, and
    it decodes at about 1.3 GB/s, several times faster than the propagation
    gathers a chunk, so the sweep never waits for the disk.  Encoding at
    about 100 MB/s costs a few percent of the visibility stage, which writes
    each chunk once; the propagation reads it every sweep.
    """
    return BloscCodec(cname="zstd", clevel=5, shuffle=BloscShuffle.shuffle, typesize=4)


def lines_codec():
    """Codec of ``visibility/lines`` (the parallel store), chosen by ``bench/codecs.py``.

    Blosc lz4 with byte shuffle: the propagation decodes the whole store
    every sweep, and at the paper's scale (18 GB of int32) decoding is a
    large part of a sweep; lz4 decodes several times faster than zstd.
    """
    return BloscCodec(cname="lz4", clevel=5, shuffle=BloscShuffle.shuffle, typesize=4)


def small_codec():
    return BloscCodec(cname="zstd", clevel=3, shuffle=BloscShuffle.shuffle)


def back_weight_codec():
    """Codec of ``visibility/back_weight``: Blosc zstd level 1 with byte shuffle.

    The parallel store writes one row of N float32 a shard, and its shard
    task is on the visibility stage's critical path.  A row of the living
    room at scale 1 (N = 984,721, one thread, 12-18, a scratch timing of the
    codec alone): zstd 1 encodes it in 15 ms at 2.61x, zstd 3
    (``small_codec``) in 38 ms at 2.81x, lz4 in 6 ms at 1.97x.  Level 1
    saves 3 s of task time in the stage's 136 shards for 12 MB more on disk
    (204 against 192 MB, ``du`` of two scale-1 stores); the array is read
    once, by the buried test.
    """
    return BloscCodec(cname="zstd", clevel=1, shuffle=BloscShuffle.shuffle)

VOXELS_IJK = ARRAYS["voxels/ijk"]
VOXELS_POSITION = ARRAYS["voxels/position"]
VOXELS_NORMAL = ARRAYS["voxels/normal"]
VOXELS_NORMAL_INT = ARRAYS["voxels/normal_int"]
VOXELS_CREASE = ARRAYS["voxels/crease"]
VOXELS_MATERIAL = ARRAYS["voxels/material"]
VOXELS_EMISSION_WEIGHT = ARRAYS["voxels/emission_weight"]
MATERIALS_REFLECTANCE = ARRAYS["materials/reflectance"]
MATERIALS_EXITANCE = ARRAYS["materials/exitance"]
OCTREE_CHILDREN = ARRAYS["octree/children"]
DIRECTIONS_OFFSET = ARRAYS["directions/offset"]
DIRECTIONS_SOLID_ANGLE = ARRAYS["directions/solid_angle"]
VISIBILITY_HITS = ARRAYS["visibility/hits"]
VISIBILITY_PAIRS = ARRAYS["visibility/pairs"]
VISIBILITY_LINES = ARRAYS["visibility/lines"]
VISIBILITY_LINE_COUNTS = ARRAYS["visibility/line_counts"]
VISIBILITY_LINE_HEADS = ARRAYS["visibility/line_heads"]
VISIBILITY_BACK_WEIGHT = ARRAYS["visibility/back_weight"]
VISIBILITY_BURIED = ARRAYS["visibility/buried"]
RADIOSITY_B = ARRAYS["radiosity/B"]
