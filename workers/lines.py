"""6-connected integer discrete lines through the octree (section 4.1).

A line starts at the centre of voxel ``x`` (an integer point: in this module a
voxel ``c`` is the cube ``[c - 1/2, c + 1/2]^3``) and follows the direction
``v``, an integer vector of the discrete sphere.  The continuous half line
``P(t) = x + t v`` crosses the plane ``c_a + 1/2`` of axis ``a`` at a rational
``t = num / den`` with ``num = 2 (c_a - x_a) + 1`` and ``den = 2 |v_a|``, so
all comparisons are between integer cross products: no floating point anywhere
in the visibility pass.

The walk visits exactly the voxels whose interior the half line passes
through, plus, where it passes through an edge or a corner (several planes
crossed at the same t), the voxels that make the sequence 6-connected: ties
are broken by axis order x < y < z.  Inside a complement leaf the walk jumps
straight to the exit face of the leaf's cube (steps 1-4 of section 4.1), and
the voxel it enters is exactly the one a voxel-by-voxel walk would enter.

The tricky start: ``x`` lies on a surface, and so do its neighbours; a line
at a grazing angle runs inside its own surface's voxel layer for up to about
2R voxels (a naive plane is one voxel thick, and a tilted one is a staircase
the line can dip back into).  A line therefore passes through a voxel ``y``
of its own surface, defined as all three of

* the line is *leaving* y's surface, ``v . n_y > 0``: it moves from y's back
  side to its front side, so it cannot be arriving from the open space in
  front of y (this is what stops leaks: a line that meets a surface from the
  front, a wall ahead or a concave curve rising into its path, always hits);
* y's normal is within 60 degrees of ``n_x`` (a wall meeting the floor, the
  far side of a thin object do not qualify);
* y's centre lies less than 1.5 voxels above the tangent plane of x.

so a flat surface never occludes itself, even at grazing angles, and a convex
edge does not shadow the face it bounds.  All three tests are integer dot
products with the integer normals (unit normals times NORMAL_SCALE).
"""

import numpy as np

from workers.jit import index, kernel
from workers.octree import EMPTY, locate

# I(x, v) of a line that leaves the grid: it sees the background.
MISS = -1
# Padding of a visibility row past the voxel's last front direction.
NO_DIRECTION = -2

# Integer normals are unit normals scaled by NORMAL_SCALE and rounded.
NORMAL_SCALE = 4096
# Own-surface test: normals within 60 degrees (cos >= 1/2) ...
_SAME_SURFACE_DOT = NORMAL_SCALE * NORMAL_SCALE // 2
# ... and a centre less than 1.5 voxels above the tangent plane (times 2).
_SLAB_TWICE = 3 * NORMAL_SCALE


def quantize_normals(normal):
    """Integer normals ``(N, 3) int32`` (length about NORMAL_SCALE) from unit normals ``(N, 3)``."""
    return np.rint(np.asarray(normal, np.float64) * NORMAL_SCALE).astype(np.int32)


@kernel(inline="always")
def _exit_axis(v0, v1, v2, h0, h1, h2):
    # Axis whose bounding plane the line crosses first.  h_a is the signed
    # distance (in voxels, >= 0) from the start voxel to the last voxel of the
    # current cube along a, in the direction of v_a.  t_a = (2 h_a + 1) / 2|v_a|.
    best = -1
    bn = np.int64(0)
    bd = np.int64(1)
    for a in range(3):
        va = v0 if a == 0 else (v1 if a == 1 else v2)
        if va == 0:
            continue
        ha = h0 if a == 0 else (h1 if a == 1 else h2)
        num = 2 * ha + 1
        den = 2 * abs(va)
        # strict <: on ties the lowest axis wins
        if best < 0 or num * bd < bn * den:
            best = a
            bn = num
            bd = den
    return best, bn, bd


@kernel(inline="always")
def _coord_at(xb, vb, num, den, b, a):
    # Voxel coordinate along axis b of P(t) at t = num/den, the moment the line
    # crosses a plane of axis a.  Exactly on a plane of b (a tie): the voxel
    # before that crossing if b comes after a in the tie order, else after.
    if vb == 0:
        return xb
    s = 2 * num * vb + den  # P_b - x_b + 1/2 = s / (2 den)
    q = s // (2 * den)  # floor division: numba follows Python semantics
    if s % (2 * den) == 0:
        if b > a and vb > 0:
            q -= 1
        elif b < a and vb < 0:
            q -= 1
    return xb + q


@kernel(inline="always")
def _blocking_neighbour(octree, nq, x, cell, v):
    # The face that blocks a line leaving x backwards is one of x's
    # neighbours: the occupied 26-neighbour that faces the line most squarely
    # (smallest v . n_y < 0, first in scan order on ties), among those x does
    # not lie behind ((y - x) . n_y <= 0); x itself if none.  cell: x's
    # cell, v: the direction, 3-tuples of int64.
    children, depth, dims = octree
    x0, x1, x2 = cell
    v0, v1, v2 = v
    best = x
    best_dot = np.int64(0)
    for d0 in range(-1, 2):
        for d1 in range(-1, 2):
            for d2 in range(-1, 2):
                y0 = x0 + d0
                y1 = x1 + d1
                y2 = x2 + d2
                if y0 < 0 or y1 < 0 or y2 < 0 or y0 >= dims[0] or y1 >= dims[1] or y2 >= dims[2]:
                    continue
                leaf, _, _, _, _ = locate(children, depth, y0, y1, y2)
                if leaf == EMPTY or leaf == x:
                    continue
                dot = v0 * nq[leaf, 0] + v1 * nq[leaf, 1] + v2 * nq[leaf, 2]
                # not a face x lies behind (the far face of a wall one voxel thick)
                behind = d0 * nq[leaf, 0] + d1 * nq[leaf, 1] + d2 * nq[leaf, 2] > 0
                if dot < best_dot and not behind:
                    best = leaf
                    best_dot = dot
    return best


@kernel(inline="always")
def voxel_at(x, ijk, nq):
    """``(x0, x1, x2, n0, n1, n2)`` int64: voxel x's cell and integer normal, where its lines start."""
    ix = index(x)  # x >= 0: unsigned, no negative-index fix-up (workers.jit.index)
    return (np.int64(ijk[ix, 0]), np.int64(ijk[ix, 1]), np.int64(ijk[ix, 2]),
            np.int64(nq[ix, 0]), np.int64(nq[ix, 1]), np.int64(nq[ix, 2]))


@kernel(inline="always")
def own_surface(y, v0, v1, v2, n0, n1, n2, x0, x1, x2, ijk, nq):
    """True when a line from x (centre x0..x2, integer normal n0..n2) along v passes through voxel y.

    The own-surface rule of the module docstring: the line is leaving y's
    surface, y's normal is within 60 degrees of x's, and y's centre is less
    than 1.5 voxels above x's tangent plane.  Shared with the parallel lines,
    whose per-entry path takes arrays one by one (``workers.parallel_lines._resolve``).
    """
    iy = index(y)  # y >= 0: unsigned, no negative-index fix-up (workers.jit.index)
    leaving = v0 * nq[iy, 0] + v1 * nq[iy, 1] + v2 * nq[iy, 2] > 0
    same = n0 * nq[iy, 0] + n1 * nq[iy, 1] + n2 * nq[iy, 2] >= _SAME_SURFACE_DOT
    height2 = 2 * ((ijk[iy, 0] - x0) * n0 + (ijk[iy, 1] - x1) * n1 + (ijk[iy, 2] - x2) * n2)
    return leaving and same and height2 < _SLAB_TWICE


@kernel(inline="always")
def into_solid(x, y, v0, v1, v2, a0, a1, a2, ijk, nq):
    """The hit of a line from x that meets voxel y: x where it went straight into a solid, else y.

    A line that meets y from behind (``v . n_y > 0``) next to its *anchor*
    (cell a0..a2: x, or the last voxel of x's own surface it passed; within
    one cell, 26-neighbours) has gone straight into a solid that x's surface
    touches: a wall one voxel thick, seen from the floor voxel at its foot,
    meets its far face's voxel through the edge between them, or through the
    row of floor voxels along its foot.  What the line sees is x's own side of
    that solid, so x.  Shared with the parallel lines.
    """
    iy = index(y)
    if (abs(np.int64(ijk[iy, 0]) - a0) <= 1 and abs(np.int64(ijk[iy, 1]) - a1) <= 1
            and abs(np.int64(ijk[iy, 2]) - a2) <= 1
            and v0 * np.int64(nq[iy, 0]) + v1 * np.int64(nq[iy, 1]) + v2 * np.int64(nq[iy, 2]) > 0):
        return x
    return y


# Not inlined into its callers: inlined into the walk's parallel loop it
# compiles several times slower and runs no faster.
@kernel
def first_hit(octree, vox, x, v):
    """I(x, v): id of the first voxel met by the discrete line from voxel ``x`` along ``v``.

    A line whose first step out of x lands in empty space behind x's tangent
    plane (more than half a voxel behind, unless x is a crease voxel) returns
    the occupied 26-neighbour of x that faces the line most squarely, or x
    itself if there is none (see the comment there).

    Parameters
    ----------
    octree : Octree (``workers.bundles``); leaving ``[0, dims)`` is a miss
    vox : VoxelSet, ijk and nq (N, 3) int32, crease (N,) int8
    x : int, id of the start voxel
    v : (v0, v1, v2) int64, direction (a voxel of the discrete sphere)

    Returns
    -------
    int : voxel id, or MISS.
    """
    children, depth, dims = octree
    ijk, nq, crease = vox
    v0, v1, v2 = v
    x0, x1, x2, n0, n1, n2 = voxel_at(x, ijk, nq)
    m0 = x0
    m1 = x1
    m2 = x2
    first_step = False
    a0, a1, a2 = x0, x1, x2  # the last voxel of x's own surface the line passed (x to begin with)
    while True:
        leaf, l0, l1, l2, size = locate(children, depth, m0, m1, m2)
        if first_step:
            first_step = False
            # Left x straight into empty space behind its tangent plane: x is
            # a crease voxel whose averaged normal admits directions that the
            # faces meeting there block at distance zero.  It sees the
            # neighbour of the blocking face (in a furnace: the same B; in
            # the Cornell box: the white floor next to the red wall's edge).
            # Any depth behind counts on a crease; elsewhere more than half a
            # voxel (a line grazing a tilted plane may clip the empty voxel
            # just under the staircase, slightly behind the tangent plane).
            behind = 2 * ((m0 - x0) * n0 + (m1 - x1) * n1 + (m2 - x2) * n2)
            if leaf == EMPTY and behind < (0 if crease[x] else -NORMAL_SCALE):
                return _blocking_neighbour(octree, nq, x, (x0, x1, x2), v)
        if leaf != EMPTY and leaf != x:
            if not own_surface(leaf, v0, v1, v2, n0, n1, n2, x0, x1, x2, ijk, nq):
                return into_solid(x, leaf, v0, v1, v2, a0, a1, a2, ijk, nq)
            a0, a1, a2 = np.int64(ijk[leaf, 0]), np.int64(ijk[leaf, 1]), np.int64(ijk[leaf, 2])
        # distance, along v, from the start to the far side of the current cube
        h0 = (l0 + size - 1 - x0) if v0 > 0 else (x0 - l0)
        h1 = (l1 + size - 1 - x1) if v1 > 0 else (x1 - l1)
        h2 = (l2 + size - 1 - x2) if v2 > 0 else (x2 - l2)
        a, num, den = _exit_axis(v0, v1, v2, h0, h1, h2)
        if a == 0:
            m0 = (l0 + size) if v0 > 0 else (l0 - 1)
            m1 = min(max(_coord_at(x1, v1, num, den, 1, 0), l1), l1 + size - 1)
            m2 = min(max(_coord_at(x2, v2, num, den, 2, 0), l2), l2 + size - 1)
        elif a == 1:
            m1 = (l1 + size) if v1 > 0 else (l1 - 1)
            m0 = min(max(_coord_at(x0, v0, num, den, 0, 1), l0), l0 + size - 1)
            m2 = min(max(_coord_at(x2, v2, num, den, 2, 1), l2), l2 + size - 1)
        else:
            m2 = (l2 + size) if v2 > 0 else (l2 - 1)
            m0 = min(max(_coord_at(x0, v0, num, den, 0, 2), l0), l0 + size - 1)
            m1 = min(max(_coord_at(x1, v1, num, den, 1, 2), l1), l1 + size - 1)
        if m0 < 0 or m1 < 0 or m2 < 0 or m0 >= dims[0] or m1 >= dims[1] or m2 >= dims[2]:
            return MISS
        first_step = leaf == x


@kernel
def line_voxels(start, v, count):
    """The first ``count`` voxels ``(count, 3) int64`` of the discrete line from ``start`` along ``v``.

    Voxel by voxel (every cube of size 1), with the same tie rules as
    :func:`first_hit`; used to check 6-connectivity and that the line passes
    through ``start + v``.
    """
    out = np.empty((count, 3), np.int64)
    x0 = np.int64(start[0])
    x1 = np.int64(start[1])
    x2 = np.int64(start[2])
    v0 = np.int64(v[0])
    v1 = np.int64(v[1])
    v2 = np.int64(v[2])
    m0 = x0
    m1 = x1
    m2 = x2
    for step in range(count):
        out[step, 0] = m0
        out[step, 1] = m1
        out[step, 2] = m2
        h0 = (m0 - x0) if v0 > 0 else (x0 - m0)
        h1 = (m1 - x1) if v1 > 0 else (x1 - m1)
        h2 = (m2 - x2) if v2 > 0 else (x2 - m2)
        a, num, den = _exit_axis(v0, v1, v2, h0, h1, h2)
        # a cube of one voxel: only the exit axis moves
        if a == 0:
            m0 += 1 if v0 > 0 else -1
        elif a == 1:
            m1 += 1 if v1 > 0 else -1
        else:
            m2 += 1 if v2 > 0 else -1
    return out
