"""I(e, v) for surface elements: integer lines from an element's anchor, meeting the element that faces them.

A line of element ``e`` starts at e's *anchor* ``o`` (the centroid of its
piece in its voxel, ``workers.elements``) and follows the integer direction
``v`` of the discrete sphere, ``v . n_e > 0``.  It visits the voxels the
continuous half line ``o + t v`` crosses (ties x before y before z, as in
``workers.lines``), jumping complement leaves of the octree.  In each voxel
it meets the element ``f`` (e itself excepted) that

* faces it: ``v . n_f < 0``;
* has e's anchor in front of its plane: ``n_f . (o - o_f) > 0``, so the
  line, coming from o, arrives at f's front side (the two sides of a sheet
  share their anchor and plane, so a side never meets its twin; a thin
  wall's far face, whose plane is behind e, is never met from e).  Anchors
  are kept clear of the other planes of their voxel (``workers.elements``):
  a sliver of a wall in a room's corner has its anchor on the room's side
  of the other wall, and its lines meet that wall rather than slip out;
* is not the far side of e's own surface: a side whose normal is nearly
  opposite e's (``cos < -0.9``) and whose anchor lies on or behind e's
  tangent plane has its front in the half-space a line leaving e never
  enters (a side's twin, a convex sheet's inner side, a coplanar
  neighbour's underside, a box's bottom on the floor it stands on);
* in e's voxel and its 26 neighbours, does not lie behind e's tangent plane
  (anchor more than 0.05 voxel behind): a line leaving e moves into e's
  front half-space (the floor on a thin wall's lit side is out of reach of
  the wall's dark face along its foot, a box's side of the box's top at its
  edge);

the one whose plane the line crosses first (of nearly parallel planes, the
one whose anchor lies between o and the other's plane), and of coplanar
parts of one surface the one nearest the line (or the element that stands for it, where
f's piece only touches its cube: ``workers.elements``).  Where none
qualifies the line goes on.  Lines
that cross a surface therefore meet it: a 6-connected voxel path from one
side of a closed surface to the other visits one of its voxels, and there
the side facing the line, with the line's origin in front of it, is met.
That is what keeps a closed room's seams tight under a bright sky.

Everything is integer: anchors in 1/ANCHOR_SCALE voxel, normals in
1/NORMAL_SCALE, crossing times compared as cross products.  In this module,
as in ``workers.lines``, voxel ``c`` is the cube ``[c - 1/2, c + 1/2]^3``.
"""

import numpy as np
from numba import prange

from workers.elements import ANCHOR_SCALE
from workers.jit import index, kernel
from workers.lines import MISS, NO_DIRECTION, NORMAL_SCALE
from workers.octree import EMPTY, locate

# The far side of the own surface: normals more than acos(0.9) = 25.8 degrees
# from opposite do not qualify ...
_OPPOSITE_DOT = -(9 * NORMAL_SCALE * NORMAL_SCALE) // 10
# ... and an anchor within 0.05 voxel of e's tangent plane is on it (integer
# normals and anchors round to about 1e-3 voxel).
_ON_PLANE = (NORMAL_SCALE * ANCHOR_SCALE) // 20
# Parts of one plane: normals within acos(0.99) = 8.1 degrees.
_PARALLEL_DOT = (99 * NORMAL_SCALE * NORMAL_SCALE) // 100


@kernel(inline="always")
def _exit_axis(v, h, delta):
    # Axis whose bounding plane the line from o = x + delta / Q crosses first.
    # h_a (>= 0): voxels from the start to the last voxel of the current cube
    # along a, in the direction of v_a; t_a = (Q (2 h_a + 1) - 2 s_a delta_a) / (2 Q |v_a|).
    q = np.int64(ANCHOR_SCALE)
    best = -1
    bn = np.int64(0)
    bd = np.int64(1)
    for a in range(3):
        va = v[a]
        if va == 0:
            continue
        da = delta[a] if va > 0 else -delta[a]
        num = q * (2 * h[a] + 1) - 2 * da
        den = 2 * q * abs(va)
        # strict <: on ties the lowest axis wins
        if best < 0 or num * bd < bn * den:
            best = a
            bn = num
            bd = den
    return best, bn, bd


@kernel(inline="always")
def _coord_at(xb, db, vb, num, den, b, a):
    # Voxel coordinate along b of the line at t = num / den, when it crosses
    # a plane of axis a.  P_b - x_b + 1/2 = (2 db den + Q den + 2 Q num vb) / (2 Q den).
    # Exactly on a plane of b (a tie): the voxel before that crossing if b
    # comes after a in the tie order, else after (as ``workers.lines``).
    if vb == 0:
        return xb
    q = np.int64(ANCHOR_SCALE)
    s = 2 * db * den + q * den + 2 * q * num * vb
    d = 2 * q * den
    r = s // d
    if s % d == 0:
        if b > a and vb > 0:
            r -= 1
        elif b < a and vb < 0:
            r -= 1
    return xb + r


@kernel(inline="always")
def meet(el, e, f0, v, o, near):
    """The element of the voxel whose first element is ``f0`` that a line of e along v meets, or -1.

    ``el``: the ElementSet; ``o``: e's anchor in absolute units
    ``(ijk * ANCHOR_SCALE + anchor)``, ``v``: the direction, 3-tuples of
    int64; ``near``: the voxel is e's own or one of its 26 neighbours, where
    an element whose anchor lies behind e's tangent plane is out of reach
    (the floor on a thin wall's lit side, seen from its dark face in the
    voxels along its foot).
    """
    ijk, nq, anchor, count, proxy, _, surface = el
    v0, v1, v2 = v
    o0, o1, o2 = o
    ie = index(e)
    e0 = np.int64(nq[ie, 0])
    e1 = np.int64(nq[ie, 1])
    e2 = np.int64(nq[ie, 2])
    q = np.int64(ANCHOR_SCALE)
    best = -1
    best_num = np.int64(0)
    best_den = np.int64(1)
    for f in range(f0, f0 + np.int64(count[index(f0)])):
        if f == e:
            continue
        i = index(f)
        m0 = np.int64(nq[i, 0])
        m1 = np.int64(nq[i, 1])
        m2 = np.int64(nq[i, 2])
        if v0 * m0 + v1 * m1 + v2 * m2 >= 0:
            continue  # not facing the line
        p0 = np.int64(ijk[i, 0]) * q + np.int64(anchor[i, 0])
        p1 = np.int64(ijk[i, 1]) * q + np.int64(anchor[i, 1])
        p2 = np.int64(ijk[i, 2]) * q + np.int64(anchor[i, 2])
        if m0 * (o0 - p0) + m1 * (o1 - p1) + m2 * (o2 - p2) <= 0:
            continue  # the line's origin is on or behind f's plane
        height = e0 * (p0 - o0) + e1 * (p1 - o1) + e2 * (p2 - o2)
        if m0 * e0 + m1 * e1 + m2 * e2 < _OPPOSITE_DOT and height < _ON_PLANE:
            continue  # the far side of e's own surface
        if near and height < -_ON_PLANE:
            continue  # behind e, next to it
        # the first plane the line crosses: t = n_f . (p_f - o) / (n_f . v), both
        # terms negative; coplanar parts of one surface (a floor split by a
        # wall standing on it) by which is nearer the line (a light 0.1 mm
        # under its ceiling is another surface: crossed first, it is met)
        num = m0 * (p0 - o0) + m1 * (p1 - o1) + m2 * (p2 - o2)
        den = m0 * v0 + m1 * v1 + m2 * v2
        if best >= 0:
            j = index(best)
            b0 = np.int64(nq[j, 0])
            b1 = np.int64(nq[j, 1])
            b2 = np.int64(nq[j, 2])
            c0 = np.int64(ijk[j, 0]) * q + np.int64(anchor[j, 0])
            c1 = np.int64(ijk[j, 1]) * q + np.int64(anchor[j, 1])
            c2 = np.int64(ijk[j, 2]) * q + np.int64(anchor[j, 2])
            parallel = m0 * b0 + m1 * b1 + m2 * b2 > _PARALLEL_DOT
            apart = b0 * (p0 - c0) + b1 * (p1 - c1) + b2 * (p2 - c2)  # f's anchor over b's plane
            if parallel and surface[i] == surface[j] and abs(apart) < _ON_PLANE:
                # coplanar parts of one surface: |(p_f - o) x v|^2 < |(p_b - o) x v|^2, as (a - b) . (a + b) < 0
                a0 = (p1 - o1) * v2 - (p2 - o2) * v1
                a1 = (p2 - o2) * v0 - (p0 - o0) * v2
                a2 = (p0 - o0) * v1 - (p1 - o1) * v0
                r0 = (c1 - o1) * v2 - (c2 - o2) * v1
                r1 = (c2 - o2) * v0 - (c0 - o0) * v2
                r2 = (c0 - o0) * v1 - (c1 - o1) * v0
                if (a0 - r0) * (a0 + r0) + (a1 - r1) * (a1 + r1) + (a2 - r2) * (a2 + r2) >= 0:
                    continue
            elif parallel:
                # nearly parallel planes (a light 0.1 mm under its ceiling): the one between
                # o and the other, judged where they are, not from their normals far away
                if apart <= 0:
                    continue
            elif num * best_den >= best_num * den:
                continue
        best = f
        best_num = num
        best_den = den
    return best if best < 0 else np.int64(proxy[index(best)])


@kernel
def element_hit(octree, el, e, v):
    """I(e, v): the element met by the line of element ``e`` along ``v``, or MISS.

    Parameters
    ----------
    octree : Octree (``workers.bundles``) whose leaves hold each voxel's first element id
    el : ElementSet (``workers.bundles``)
    e : int, the element
    v : (v0, v1, v2) int64, a direction of the discrete sphere

    Returns
    -------
    int : element id, or MISS (the line leaves the grid).
    """
    children, depth, dims = octree
    ijk, nq, anchor, count, proxy, _, _ = el
    ie = index(e)
    q = np.int64(ANCHOR_SCALE)
    x0 = np.int64(ijk[ie, 0])
    x1 = np.int64(ijk[ie, 1])
    x2 = np.int64(ijk[ie, 2])
    d0 = np.int64(anchor[ie, 0])
    d1 = np.int64(anchor[ie, 1])
    d2 = np.int64(anchor[ie, 2])
    o = (x0 * q + d0, x1 * q + d1, x2 * q + d2)
    v0, v1, v2 = v
    m0 = x0
    m1 = x1
    m2 = x2
    while True:
        leaf, l0, l1, l2, size = locate(children, depth, m0, m1, m2)
        if leaf != EMPTY:
            near = abs(m0 - x0) <= 1 and abs(m1 - x1) <= 1 and abs(m2 - x2) <= 1
            f = meet(el, e, leaf, v, o, near)
            if f >= 0:
                return f
        # distance, along v, from the start to the far side of the current cube
        h0 = (l0 + size - 1 - x0) if v0 > 0 else (x0 - l0)
        h1 = (l1 + size - 1 - x1) if v1 > 0 else (x1 - l1)
        h2 = (l2 + size - 1 - x2) if v2 > 0 else (x2 - l2)
        a, num, den = _exit_axis((v0, v1, v2), (h0, h1, h2), (d0, d1, d2))
        if a == 0:
            m0 = (l0 + size) if v0 > 0 else (l0 - 1)
            m1 = min(max(_coord_at(x1, d1, v1, num, den, 1, 0), l1), l1 + size - 1)
            m2 = min(max(_coord_at(x2, d2, v2, num, den, 2, 0), l2), l2 + size - 1)
        elif a == 1:
            m1 = (l1 + size) if v1 > 0 else (l1 - 1)
            m0 = min(max(_coord_at(x0, d0, v0, num, den, 0, 1), l0), l0 + size - 1)
            m2 = min(max(_coord_at(x2, d2, v2, num, den, 2, 1), l2), l2 + size - 1)
        else:
            m2 = (l2 + size) if v2 > 0 else (l2 - 1)
            m0 = min(max(_coord_at(x0, d0, v0, num, den, 0, 2), l0), l0 + size - 1)
            m1 = min(max(_coord_at(x1, d1, v1, num, den, 1, 2), l1), l1 + size - 1)
        if m0 < 0 or m1 < 0 or m2 < 0 or m0 >= dims[0] or m1 >= dims[1] or m2 >= dims[2]:
            return MISS


@kernel(parallel=True)
def trace_element_rows(octree, el, offsets, start, stop, width):
    """Visibility rows of elements ``start .. stop-1``: I(e, v) over e's front directions in sphere order.

    Parameters
    ----------
    octree : Octree, leaves holding each voxel's first element
    el : ElementSet
    offsets : (D, 3) int32 discrete-sphere directions
    start, stop : int, the rows to trace
    width : int, row width of the store (>= every row's front count)

    Returns
    -------
    hits : (stop - start, width) int32: element id, MISS, NO_DIRECTION as padding.
    """
    nq = el.nq
    rows = stop - start
    hits = np.full((rows, width), NO_DIRECTION, np.int32)
    for r in prange(rows):
        e = start + r
        if el.traced[e] == 0:
            continue  # a piece that only touches its cube, or one pressed against another: it sees nothing
        col = 0
        for d in range(offsets.shape[0]):
            v0 = np.int64(offsets[d, 0])
            v1 = np.int64(offsets[d, 1])
            v2 = np.int64(offsets[d, 2])
            if v0 * nq[e, 0] + v1 * nq[e, 1] + v2 * nq[e, 2] <= 0:
                continue
            hits[r, col] = element_hit(octree, el, e, (v0, v1, v2))
            col += 1
    return hits


def leaf_elements(children, first):
    """The octree ``children (M, 8) int32`` with each voxel leaf holding its voxel's first element id.

    ``first (V + 1,)``: voxel v's elements start at ``first[v]``
    (``workers.elements.Elements.first``); leaves built over the voxels hold
    voxel ids (``workers.octree.build_octree``).
    """
    out = children.copy()
    leaf = out <= -2
    out[leaf] = -np.asarray(first, np.int64)[-out[leaf].astype(np.int64) - 2].astype(np.int32) - 2
    return out
