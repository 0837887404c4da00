"""Every persistent array of the job store, declared once.

Code names an array by its constant here (``schema.VOXELS_IJK.name`` is the
zarr path ``"voxels/ijk"``), never by a string of its own, and creates it
from its spec (``pipeline.stores``): dtype, dimensions, codec and the
attributes every array carries.  Other tools read these names: keep them
stable.  ``ARRAYS`` maps each name to its spec in declaration order, the
order of the store-format table in the documentation.
"""

from dataclasses import dataclass

import numpy as np
from zarr.codecs import BloscCodec, BloscShuffle, Crc32cCodec, ZstdCodec


@dataclass(frozen=True)
class ArraySpec:
    """One stored array.

    name : zarr path in the job store, dtype : numpy dtype, dims : dimension
    names (N surface elements, M materials, D directions, W the walk's row width, P
    direction pairs, S shards, E entries of a shard, K chunks of a shard
    row), units, doc : what it holds, chunks : the chunking rule, codec :
    the compression (one of ``CODECS``).
    """

    name: str
    dtype: np.dtype
    dims: tuple[str, ...]
    units: str
    doc: str
    chunks: str
    codec: str

    def compressors(self):
        """The zarr codecs for ``create_array(compressors=...)``: the compressor, then the crc32c.

        Every chunk file ends in the crc32c of the compressed bytes before
        it (``pipeline.integrity``): a damaged chunk is found when it is read.
        """
        return [CODECS[self.codec](), Crc32cCodec()]

    def attributes(self, **extra):
        """Attributes stored with the array: dims, units and doc, and ``extra``."""
        return {"dims": list(self.dims), "units": self.units, "doc": self.doc, **extra}


# ----------------------------------------------------------------------------
# codecs, each chosen by ``python -m bench.codecs``


def small_codec():
    """Blosc zstd level 3 with byte shuffle: the arrays written once and read whole."""
    return BloscCodec(cname="zstd", clevel=3, shuffle=BloscShuffle.shuffle)


def visibility_codec():
    """Codec of ``visibility/hits``: Blosc zstd level 5 with byte shuffle.

    The walk's store is written once and read every sweep: zstd 5 with byte
    shuffle compresses the int32 rows best of the codecs ``python -m bench.codecs``
    compares, and decodes faster than the propagation gathers a chunk, so
    the sweep does not wait for the disk.
    """
    return BloscCodec(cname="zstd", clevel=5, shuffle=BloscShuffle.shuffle, typesize=4)


def lines_codec():
    """Codec of ``visibility/lines`` (the parallel store): Blosc lz4 with byte shuffle.

    The propagation decodes the whole store every sweep, and at the paper's
    scale decoding is a large part of a sweep; lz4 decodes several times
    faster than zstd.
    """
    return BloscCodec(cname="lz4", clevel=5, shuffle=BloscShuffle.shuffle, typesize=4)


def back_weight_codec():
    """Codec of ``visibility/back_weight``: Blosc zstd level 1 with byte shuffle.

    The parallel store writes one row of N float32 a shard, on the
    visibility stage's critical path; the array is read once, by the buried
    test.  Level 1 encodes a row several times faster than level 3 for a
    slightly larger file.
    """
    return BloscCodec(cname="zstd", clevel=1, shuffle=BloscShuffle.shuffle)


def default_codec():
    """zarr's own default (Zstd level 0): the small index arrays of the parallel store."""
    return ZstdCodec(level=0, checksum=False)


CODECS = {
    "Blosc zstd 3, byte shuffle": small_codec,
    "Blosc zstd 5, byte shuffle": visibility_codec,
    "Blosc lz4 5, byte shuffle": lines_codec,
    "Blosc zstd 1, byte shuffle": back_weight_codec,
    "zarr default (Zstd 0)": default_codec,
}

# chunks of the arrays written whole (``pipeline.stores.write_array``)
WHOLE_ROWS = "(min(rows, 262144), whole rows)"


def _spec(name, dtype, dims, units, doc, chunks=WHOLE_ROWS, codec="Blosc zstd 3, byte shuffle"):
    return ArraySpec(name, np.dtype(dtype), dims, units, doc, chunks, codec)


VOXELS_IJK = _spec("voxels/ijk", "int32", ("N", "3"), "voxel",
                   "grid coordinates of each surface element's voxel (rows are elements: a voxel's elements are "
                   "consecutive, and voxels are in Morton order)")
VOXELS_POSITION = _spec("voxels/position", "float32", ("N", "3"), "world", "world coordinates of each element's voxel centre")
VOXELS_NORMAL = _spec("voxels/normal", "float32", ("N", "3"), "1",
                      "unit normal of each element's side (walk: the area-weighted mean of its piece's "
                      "interpolated normals; parallel lines: of the voxel's samples, on a crease voxel the "
                      "area-weighted mean of the faces in its cube)")
VOXELS_NORMAL_INT = _spec("voxels/normal_int", "int32", ("N", "3"), "1/4096",
                          "the normal rounded to integers (scale 4096), used by the visibility and the gather")
VOXELS_CREASE = _spec("voxels/crease", "int8", ("N",), "1", "1 for a voxel on a crease (box edge or corner), 0 elsewhere")
VOXELS_MATERIAL = _spec("voxels/material", "int32", ("N",), "index", "material of each element, row of materials/*")
VOXELS_OBJECT = _spec("voxels/object", "int32", ("N",), "index",
                      "the [[objects]] entry (mesh file) of each element; the store's attribute object_names names them")
VOXELS_EMISSION_WEIGHT = _spec("voxels/emission_weight", "float32", ("N",), "1",
                               "fraction of its material's exitance the element emits")
MATERIALS_REFLECTANCE = _spec("materials/reflectance", "float32", ("M", "3"), "1", "RGB reflectance rho in [0, 1)")
MATERIALS_EXITANCE = _spec("materials/exitance", "float32", ("M", "3"), "W/m^2", "RGB exitance E")
OCTREE_CHILDREN = _spec("octree/children", "int32", ("nodes", "8"), "index", "octree node table (see workers/octree.py)")
DIRECTIONS_OFFSET = _spec("directions/offset", "int32", ("D", "3"), "voxel", "the voxels v of the discrete sphere Sigma_R")
DIRECTIONS_SOLID_ANGLE = _spec("directions/solid_angle", "float64", ("D",), "sr/pi",
                               "A(v): solid angle of the faces F(v), over pi")
VISIBILITY_HITS = _spec("visibility/hits", "int32", ("N", "W"), "index",
                        "the walk's store: I(x, v) over x's front directions in sphere order; -1 background, "
                        "-2 padding", chunks="(chunk_voxels, W)", codec="Blosc zstd 5, byte shuffle")
VISIBILITY_PAIRS = _spec("visibility/pairs", "int32", ("P", "2"), "index",
                         "direction pairs (v, -v) of the parallel store, sphere indices")
VISIBILITY_LINES = _spec("visibility/lines", "int32", ("S", "E"), "index",
                         "parallel store: per shard of pairs, each voxel's row in id order: for each pair with "
                         "v . n != 0, I(x, v) if v . n > 0 else I(x, -v); -1 background",
                         chunks="(1, chunk_entries)", codec="Blosc lz4 5, byte shuffle")
VISIBILITY_LINE_COUNTS = _spec("visibility/line_counts", "int64", ("P", "2"), "1",
                               "voxels of each pair with v . n > 0 and with v . n < 0",
                               chunks="(pairs_per_shard, 2)", codec="zarr default (Zstd 0)")
VISIBILITY_LINE_HEADS = _spec("visibility/line_heads", "int64", ("S", "K", "2"), "index",
                              "per chunk of a shard row: the voxel of its first entry, and that voxel's entries in "
                              "earlier chunks", chunks="(1, K, 2)", codec="zarr default (Zstd 0)")
VISIBILITY_BACK_WEIGHT = _spec("visibility/back_weight", "float32", ("S", "N"), "sr/pi",
                               "per shard (one row for the walk), each voxel's sum of cos * A(v) over the lines that "
                               "meet a surface from behind (0 with surface elements: their lines meet only elements "
                               "that face them)",
                               chunks="(1, chunk_voxels) for the walk, (1, N) for the parallel store",
                               codec="Blosc zstd 1, byte shuffle")
VISIBILITY_BURIED = _spec("visibility/buried", "int8", ("N",), "1",
                          "0 open; 1 sealed, 2 partial for a voxel inside a solid (its back hits carry more than half "
                          "its weight): every line of a sealed voxel (back hits 99% of the weight or more), and every "
                          "line of a partial one that does not escape (a back hit, a miss, a hit in its "
                          "26-neighbourhood), sees the voxel itself")
ELEMENTS_ANCHOR = _spec("elements/anchor", "int32", ("N", "3"), "1/1024 voxel",
                        "where each surface element's lines start: the centroid of its piece of surface in its "
                        "voxel, as an offset from the voxel's centre (0 with the parallel lines)")
ELEMENTS_COUNT = _spec("elements/count", "int32", ("N",), "1",
                       "at the first element of each voxel, the voxel's number of elements (0 at the others); "
                       "the octree's leaves hold each voxel's first element")
ELEMENTS_PROXY = _spec("elements/proxy", "int32", ("N",), "index",
                       "the element a line that meets it sees: itself, or where its piece only touches its "
                       "voxel's cube, a neighbouring element of the same surface (it traces no lines)")
ELEMENTS_TRACED = _spec("elements/traced", "int8", ("N",), "1",
                        "1 for an element whose lines are traced; 0 where its piece only touches its voxel's cube "
                        "or it is pressed against another surface (it gets no light)")
ELEMENTS_FRONT = _spec("elements/front", "int8", ("N",), "1",
                       "1 for the side the mesh's faces point to (an emitter emits from it), 0 for the other side "
                       "of an open surface")
ELEMENTS_SURFACE = _spec("elements/surface", "int32", ("N",), "index",
                         "the connected surface of each element (a mesh file's triangles joined by shared edges)")
ELEMENTS_AREA = _spec("elements/area", "float64", ("N",), "voxel^2",
                      "area of each element's piece of surface in its voxel (0 with the parallel lines)")
RADIOSITY_B = _spec("radiosity/B", "float32", ("N", "3"), "W/m^2", "RGB radiosity of each element")
RADIOSITY_H = _spec("radiosity/H", "float32", ("N", "3"), "W/m^2",
                    "RGB irradiance of each element: the light that reaches its front, B = E + rho H")
RADIOSITY_SKY = _spec("radiosity/sky", "float32", ("N",), "1",
                      "sky view factor of each element: the share of its lines that leave the grid")

ARRAYS = {
    s.name: s
    for s in (
        VOXELS_IJK, VOXELS_POSITION, VOXELS_NORMAL, VOXELS_NORMAL_INT, VOXELS_CREASE, VOXELS_MATERIAL,
        VOXELS_EMISSION_WEIGHT, MATERIALS_REFLECTANCE, MATERIALS_EXITANCE, OCTREE_CHILDREN, DIRECTIONS_OFFSET,
        DIRECTIONS_SOLID_ANGLE, VISIBILITY_HITS, VISIBILITY_PAIRS, VISIBILITY_LINES, VISIBILITY_LINE_COUNTS,
        VISIBILITY_LINE_HEADS, VISIBILITY_BACK_WEIGHT, VISIBILITY_BURIED, ELEMENTS_ANCHOR, ELEMENTS_COUNT,
        ELEMENTS_PROXY, ELEMENTS_TRACED, ELEMENTS_FRONT, ELEMENTS_SURFACE, ELEMENTS_AREA, VOXELS_OBJECT,
        RADIOSITY_B, RADIOSITY_H, RADIOSITY_SKY,
    )
}

# the arrays of either visibility store: a new store replaces them all
VISIBILITY_ARRAYS = (VISIBILITY_HITS, VISIBILITY_LINES, VISIBILITY_LINE_COUNTS, VISIBILITY_LINE_HEADS,
                     VISIBILITY_PAIRS, VISIBILITY_BACK_WEIGHT, VISIBILITY_BURIED)
