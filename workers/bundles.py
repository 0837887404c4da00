"""The named bundles the kernels take instead of long positional lists.

Each bundle is a ``typing.NamedTuple``: numba compiles it as a tuple of its
fields (a field read is free, and a bundle passes on to other kernels, inline
or not, and into ``prange`` loops as it is).  A bundle holds arrays of several
dtypes (the parallel lines read int16 copies of ``ijk`` and ``nq``); numba
compiles one specialisation per combination it meets.

Vectors of three integers (a direction ``v``, a cell, an integer normal) are
passed as plain 3-tuples ``(v0, v1, v2)`` of int64.

numba's on-disk cache pickles the bundle classes into the index of each
kernel that takes them, and unpickles it before checking it: renaming or
removing a class here makes those indexes fail to load (``AttributeError:
Can't get attribute``) until the ``*.nbi`` files in ``workers/__pycache__``
are deleted.
"""

from typing import NamedTuple

import numpy as np


class Octree(NamedTuple):
    """The occupancy octree of the grid (``workers.octree``).

    Fields
    ------
    children : (M, 8) int32 node table (``workers.octree.build_octree``)
    depth : int, the root cube's side is ``2**depth`` voxels
    dims : (3,) int64 grid shape, voxels; a line leaving ``[0, dims)`` is a miss
    """

    children: np.ndarray
    depth: int
    dims: np.ndarray


class VoxelSet(NamedTuple):
    """The surface voxels; a voxel's id is its row in each array.

    Fields
    ------
    ijk : (N, 3) int32 (int16 copies where the grid side is below 2**15) cells, voxels
    nq : (N, 3) int32 (or int16) integer normals, unit normals times
        ``workers.lines.NORMAL_SCALE``
    crease : (N,) int8, 1 for a voxel on a crease (its faces point different ways)
    """

    ijk: np.ndarray
    nq: np.ndarray
    crease: np.ndarray


class Neighbours(NamedTuple):
    """Occupied 26-neighbours that may block a voxel's lines, CSR (``workers.parallel_lines.neighbour_lists``).

    Fields
    ------
    start : (N + 1,) int64, voxel x's neighbours are ``ids[start[x]:start[x + 1]]``
    ids : (M,) int32 voxel ids, in scan order
    """

    start: np.ndarray
    ids: np.ndarray


class AxisLayouts(NamedTuple):
    """VoxelSet sorted for the line passes, once per dominant axis (``workers.parallel_lines.axis_layouts``).

    For dominant axis A (others B < C) voxels are sorted by (p_A, p_B, p_C); a
    *row* is a run of equal (p_A, p_B), a *slab* a run of equal p_A.

    Fields
    ------
    order : (3, N) int32, voxel ids in that order
    row_start : (3, R + 1) int32, first position of each row (padded with N)
    row_b : (3, R) int32, p_B of each row
    slab_row : (3, max(dims) + 1) int32, first row of each slab p_A (all slabs, empty ones too)
    order_c : (3, N) int16 (int32 for a grid side of 2**15 or more), p_C of
        each voxel in that order
    """

    order: np.ndarray
    row_start: np.ndarray
    row_b: np.ndarray
    slab_row: np.ndarray
    order_c: np.ndarray


class LineFrame(NamedTuple):
    """The frame of a direction v's family of parallel lines (``workers.parallel_lines.line_frame``).

    Fields (all int64)
    ------
    A, B, C : the dominant axis (lowest on ties) and the two others, ``B < C``
    a, b, c : ``|v_A| >= |v_B|, |v_C|``
    sB, sC : the signs (+1 or -1) of ``v_B`` and ``v_C``
    """

    A: int
    B: int
    C: int
    a: int
    b: int
    c: int
    sB: int
    sC: int


class DirectionPairs(NamedTuple):
    """The discrete sphere's directions, paired with their opposites, for the parallel lines.

    Fields
    ------
    offsets : (D, 3) int32 directions (voxels of the discrete sphere)
    pairs : (P, 2) int32, direction and opposite (``workers.parallel_lines.direction_pairs``)
    """

    offsets: np.ndarray
    pairs: np.ndarray


class DirectionWeights(NamedTuple):
    """The directions and the per-direction part of the sweeps' weights.

    Fields
    ------
    offsets : (D, 3) int32 directions
    wdir : (D,) float64, ``A(v) / |v|`` in sr per voxel length
        (``workers.propagate.direction_weights``)
    """

    offsets: np.ndarray
    wdir: np.ndarray


class SweepTerms(NamedTuple):
    """The fixed terms of the radiosity equation a sweep evaluates (``workers.propagate``).

    Fields
    ------
    scale : (N,) float64, ``s(x) / |nq_x|`` (``workers.propagate.weight_scales``)
    emit : (N, 3) float64 exitance, W/m^2
    rho : (N, 3) float64 reflectance
    background : (D, 3) float64 exitance seen by the line of each direction that leaves the grid, W/m^2
        (``workers.propagate.sky_table``)
    buried : (N,) int8, OPEN, SEALED or PARTIAL (``workers.buried``)
    """

    scale: np.ndarray
    emit: np.ndarray
    rho: np.ndarray
    background: np.ndarray
    buried: np.ndarray


class PairWeights(NamedTuple):
    """The direction pairs of one parallel-lines shard and their weights (``workers.propagate.pair_weights``).

    Fields
    ------
    v : (P, 3) int64, the first direction of each pair
    w : (P, 2) float64, ``(A(v) / |v|, -A(-v) / |v|)``
    """

    v: np.ndarray
    w: np.ndarray


class Chunk(NamedTuple):
    """One decoded chunk of a parallel-lines shard's voxel-major rows.

    Fields
    ------
    rows : (>= count,) int32 hit ids
    count : int, the entries of the chunk
    x0 : int, the voxel of its first entry
    skip : int, how many of ``x0``'s entries lie in earlier chunks
    """

    rows: np.ndarray
    count: int
    x0: int
    skip: int


class Gathered(NamedTuple):
    """What a gather over parallel-lines chunks accumulates, in place.

    Fields
    ------
    acc : (N, 3) float64, ``sum_v w(x, v) B(I(x, v))`` without the per-voxel factor
    own : (N,) float64, the weight of the lines of buried voxels that see the voxel itself
    """

    acc: np.ndarray
    own: np.ndarray


class RowScratch(NamedTuple):
    """Scratch of a gather: one row's weights and the pair of each entry.

    Fields
    ------
    weights : (>= P,) float64
    pair : (>= P,) int64, i for v, ``-1 - i`` for -v
    """

    weights: np.ndarray
    pair: np.ndarray


class Shot(NamedTuple):
    """The shot lines of some emitter voxels (``workers.shoot.shoot_lines``).

    Fields
    ------
    ids : (M,) int64 voxel ids of the shooters
    hits : (M, D) int32, column d for direction d: the voxel met, MISS or NO_DIRECTION
    """

    ids: np.ndarray
    hits: np.ndarray


class Shading(NamedTuple):
    """What the render's shading of a hit reads (``workers.render``).

    Fields
    ------
    radiance : (N, 3) float32 per-voxel outgoing radiance, W/(m^2 sr)
    normals : (N, 3) float32 unit voxel normals
    background : (4, 3) float64 ``workers.sky.sky_rows``, what a ray that leaves the grid sees (radiance
        for the render, exitance for the sensors)
    radius : float, the tent filter's radius, voxels
    power : int, exponent of the normal-agreement weight
    count : (N,) int32, at a voxel's first element its number of elements
    anchor : (N, 3) int32 element anchors, 1/ANCHOR_SCALE voxel from the voxel's centre
    """

    radiance: np.ndarray
    normals: np.ndarray
    background: np.ndarray
    radius: float
    power: int
    count: np.ndarray
    anchor: np.ndarray


class Triangle(NamedTuple):
    """One triangle as the voxelizer samples it (``workers.voxelize``), grid coordinates.

    Fields
    ------
    vertices : (3, 3) float64, voxels
    normals : (3, 3) float64 unit corner normals
    fallback : (3,) float64 unit normal for samples whose Phong normal cancels
    skip : (3,) bool, edges left unsampled (edge e runs from vertex e to e + 1)
    shared : (3,) bool, edges another triangle has too
    axis : int, the dominant axis of the triangle's normal
    """

    vertices: np.ndarray
    normals: np.ndarray
    fallback: np.ndarray
    skip: np.ndarray
    shared: np.ndarray
    axis: int


class Samples(NamedTuple):
    """The surface samples of the voxelizer, one row each.

    Fields
    ------
    key : (S,) int64 voxel key ``(i dims_1 + j) dims_2 + k``
    normal : (S, 3) float32 unit Phong normal
    weight : (S,) float32 area weight, voxel^2 (EDGE_WEIGHT for edge and vertex samples)
    share : (S,) float32 a centre sample's pixel share (0 for edge and vertex samples)
    centre : (S,) bool, a pixel-centre sample
    """

    key: np.ndarray
    normal: np.ndarray
    weight: np.ndarray
    share: np.ndarray
    centre: np.ndarray


class SampleRuns(NamedTuple):
    """The samples sorted by (voxel, material): a voxel's samples are one run.

    Fields
    ------
    order : (S,) int64, sample ids in that order
    starts : (V + 1,) int64, first position of each voxel's run (and S)
    material : (S,) int32, the material of each sample, in that order
    """

    order: np.ndarray
    starts: np.ndarray
    material: np.ndarray


class ElementSet(NamedTuple):
    """The surface elements as the element visibility reads them (``workers.element_lines``); ids are rows.

    Fields
    ------
    ijk : (N, 3) int32 the cell of each element's voxel
    nq : (N, 3) int32 integer normals of the element's side (unit normal times
        ``workers.lines.NORMAL_SCALE``)
    anchor : (N, 3) int32 offset of its anchor from the voxel's centre, in
        1 / ``workers.elements.ANCHOR_SCALE`` voxel
    count : (N,) int32, at a voxel's first element: how many elements the voxel holds
    proxy : (N,) int32, the element a line that meets it sees (itself, or
        a neighbour's where its piece only touches its cube; ``workers.elements``)
    traced : (N,) int8, 1 for an element whose lines are traced (0: its piece
        only touches its cube, or it is pressed against another surface)
    surface : (N,) int32, the connected surface of each element
    """

    ijk: np.ndarray
    nq: np.ndarray
    anchor: np.ndarray
    count: np.ndarray
    proxy: np.ndarray
    traced: np.ndarray
    surface: np.ndarray
