"""An emitter's voxels seen edge-on: the open sides of their cubes.

A line meets a voxel wherever it crosses the voxel's cube, so from direction
``v`` a voxel on its own shows the cube's whole silhouette, ``sum_k |v_k|``
(in units of ``h^2 / |v|``), where the piece of surface it stands for shows
``|n . v|`` times its area.  Inside a surface the neighbours cover a voxel's
side faces and the lines meet only its faces across the surface, which is
right: a flat layer of voxels shows exactly its projected area.  On the open
outline of a surface (a floating panel's edge), and all over a surface
smaller than a voxel, the side faces show too.  An emitter there gives its
receivers light through cube faces it does not have: a 0.3 x 0.2 light in one
0.5 voxel gave the floor below 1.93 times its power, though the voxel emits
exactly the light's power (``pipeline.stages.emission_weights``).

A side is *open* where the surface does not go on across it: for each axis
``k`` other than the normal's dominant axis ``a``, the face at ``+e_k`` (or
``-e_k``) is open when none of the nine voxels across it (``y + e_k`` and its
eight neighbours in the plane of that face) is a surface voxel.  A digital
plane steps by at most one voxel along ``a`` from one column to the next, and
a curved surface voxelized triangle by triangle along different axes is
26-connected, so inside any surface one of the nine is there.  Faces along
``a`` are the surface's own.  Crease voxels (a box's
edges) hold two faces of their surface and are left out: their side faces are
the other face's.

Along a line that meets voxel ``y`` in direction ``v``, the open sides facing
the line's start show ``S(v) = sum |v_k|`` over them, the surface itself
``P(v) = |n . v| / |n_a|`` (a voxel of a digital plane stands for ``1/|n_a|``
voxel^2 of it), so of what the line sees only the fraction ``P / (P + S)`` is
surface.  The propagation takes the emitted part of ``B(y)`` times that
fraction on such lines (:func:`open_side_fraction`); the reflected part is
taken as it is.  The fraction is 1 wherever no side is open: a closed furnace,
a sphere's inside, a light set into its ceiling (the Cornell box) see no
change at all.
"""

import numpy as np
from numba import prange

from workers.buried import PARTIAL, SEALED
from workers.jit import index, kernel
from workers.octree import EMPTY, occupancy_ids
from workers.propagate import _escapes, _row_weights


def open_sides(ijk, nq, children, depth, candidates):
    """Open sides of the ``candidates`` voxels, ``(N,) uint8``: bit ``2k`` for ``+e_k``, ``2k + 1`` for ``-e_k``.

    Parameters
    ----------
    ijk : (N, 3) int32 voxel coordinates, nq : (N, 3) int32 integer normals
    children, depth : the occupancy octree (``workers.octree``)
    candidates : (N,) bool, the voxels to test (the emitters, creases left out)

    Another surface within a voxel of a side closes it too: the correction
    is only made where nothing is there.
    """
    ijk = np.asarray(ijk, np.int64)
    sides = np.zeros(len(ijk), np.uint8)
    ids = np.flatnonzero(candidates)
    if len(ids) == 0:
        return sides
    size = 1 << depth
    a = np.abs(np.asarray(nq)[ids]).argmax(axis=1)  # dominant axis of each normal
    eye = np.eye(3, dtype=np.int64)
    for k in range(3):
        i, j = [m for m in range(3) if m != k]
        for bit, sign in ((2 * k, 1), (2 * k + 1, -1)):
            found = np.zeros(len(ids), bool)
            for si in (-1, 0, 1):
                for sj in (-1, 0, 1):
                    p = ijk[ids] + sign * eye[k] + si * eye[i] + sj * eye[j]
                    inside = ((p >= 0) & (p < size)).all(axis=1)
                    got = np.full(len(ids), EMPTY, np.int64)
                    if inside.any():
                        got[inside] = occupancy_ids(children, depth, np.ascontiguousarray(p[inside], np.int64))
                    found |= got != EMPTY
            open_ = ~found & (a != k)
            sides[ids[open_]] |= np.uint8(1 << bit)
    return sides


@kernel(inline="always")
def _face_open(m, k, vk):
    # is the face of the voxel at +e_k (v_k < 0) or -e_k (v_k > 0), the one
    # facing the line's start, an open side (bits of :func:`open_sides`)
    return vk != 0 and (m >> (2 * k + (0 if vk < 0 else 1))) & 1 == 1


@kernel(inline="always")
def open_side_fraction(v0, v1, v2, nq, sides, y, family):
    """Share of a line's view of voxel ``y`` (direction ``v`` from the line's start) that falls on open sides.

    0 when ``y`` has no open side; else ``S / (P + S)`` (module docstring),
    and 0 for a line that sees neither (``P = S = 0``).  ``family``: the
    lines are the parallel families of ``workers.parallel_lines``, whose
    lines are thicker than the walk's: in axes where ``a >= b, c`` are v's
    components, a cell on its own is met by ``(a + b)(a + c) / a`` of them
    (``a + b + c`` for the walk's), the corner term ``b c / a`` coming from
    the cell's two faces across B and C together, so it counts as open side
    where both of those faces show (open, or the surface's own) and one is open.
    """
    iy = index(y)
    m = sides[iy]
    if m == 0:
        return 0.0
    n0 = np.int64(nq[iy, 0])
    n1 = np.int64(nq[iy, 1])
    n2 = np.int64(nq[iy, 2])
    na = max(abs(n0), abs(n1), abs(n2))
    o0 = _face_open(m, 0, v0)
    o1 = _face_open(m, 1, v1)
    o2 = _face_open(m, 2, v2)
    s = np.float64((abs(v0) if o0 else 0) + (abs(v1) if o1 else 0) + (abs(v2) if o2 else 0))
    if family:
        # A: v's dominant axis (ties: the lowest), B and C the others
        a0, a1, a2 = abs(v0), abs(v1), abs(v2)
        ax = 0 if (a0 >= a1 and a0 >= a2) else (1 if a1 >= a2 else 2)
        nax = 0 if (abs(n0) >= abs(n1) and abs(n0) >= abs(n2)) else (1 if abs(n1) >= abs(n2) else 2)
        a = a0 if ax == 0 else (a1 if ax == 1 else a2)
        bc = 1
        show = True
        opened = False
        for k in range(3):
            if k == ax:
                continue
            ak = a0 if k == 0 else (a1 if k == 1 else a2)
            ok = o0 if k == 0 else (o1 if k == 1 else o2)
            bc *= ak
            show = show and (ok or k == nax)
            opened = opened or ok
        if show and opened and a > 0:
            s += bc / np.float64(a)
    if s == 0.0:
        return 0.0
    p = abs(v0 * n0 + v1 * n1 + v2 * n2) / np.float64(na)
    return s / (p + s)


@kernel(parallel=True)
def open_side_rows(hits, row0, nq, ijk, offsets, wdir, emit, sides, buried, out):
    """Add the emitted light the walk's rows take through open sides, negated, to ``out`` ``(N, 3)``.

    ``out[x] -= sum_v w(x, v) f(y, v) E(y)`` over the rows ``row0 ..
    row0 + len(hits)``, ``y = I(x, v)``, ``f`` from :func:`open_side_fraction`:
    what the sweep's gather over these rows counts of an emitter's light
    beyond its surface's projected area.  The same lines as the gather: none
    of a SEALED voxel, only the escaping ones of a PARTIAL voxel.  Parameters
    as ``workers.propagate.jacobi_rows``; ``emit (N, 3)`` W/m^2, ``sides (N,)
    uint8`` from :func:`open_sides`.
    """
    for r in prange(hits.shape[0]):
        x = row0 + r
        if buried[x] == SEALED:
            continue
        partial = buried[x] == PARTIAL
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        col = 0
        for d in range(offsets.shape[0]):
            v0, v1, v2 = offsets[d, 0], offsets[d, 1], offsets[d, 2]
            dot = v0 * nq[x, 0] + v1 * nq[x, 1] + v2 * nq[x, 2]
            if dot <= 0:
                continue
            y = hits[r, col]
            col += 1
            if y < 0:
                continue
            f = open_side_fraction(v0, v1, v2, nq, sides, y, False)
            if f == 0.0 or (partial and not _escapes(x, y, v0, v1, v2, nq, ijk)):
                continue
            w = dot * wdir[d] * f
            a0 += w * emit[y, 0]
            a1 += w * emit[y, 1]
            a2 += w * emit[y, 2]
        out[x, 0] -= a0
        out[x, 1] -= a1
        out[x, 2] -= a2


@kernel
def open_side_chunk(rows, count, x0, skip, vv, ww, nq, ijk, emit, sides, buried, out, wbuf, ibuf):
    """:func:`open_side_rows` for one decoded chunk of a parallel-lines shard.

    The chunk's layout and parameters are those of
    ``workers.propagate.gather_chunk``; ``out (N, 3)`` is added to in place.
    """
    k = 0
    x = x0
    have = False
    p0 = np.int64(0)
    p1 = np.int64(0)
    p2 = np.int64(0)
    width = 0
    while k < count:
        ix = index(x)
        n0 = np.int64(nq[ix, 0])
        n1 = np.int64(nq[ix, 1])
        n2 = np.int64(nq[ix, 2])
        if not have or n0 != p0 or n1 != p1 or n2 != p2:
            width = _row_weights(vv, ww, n0, n1, n2, wbuf, ibuf)
            p0, p1, p2, have = n0, n1, n2, True
        j0 = skip
        skip = 0
        j1 = min(width, j0 + count - k)
        if buried[ix] != SEALED:
            partial = buried[ix] == PARTIAL
            for j in range(j0, j1):
                y = rows[k + j - j0]
                if y < 0:
                    continue
                i = ibuf[j]
                sign = 1 if i >= 0 else -1
                i = i if i >= 0 else -1 - i
                v0, v1, v2 = sign * vv[i, 0], sign * vv[i, 1], sign * vv[i, 2]
                f = open_side_fraction(v0, v1, v2, nq, sides, y, True)
                if f == 0.0 or (partial and not _escapes(x, y, v0, v1, v2, nq, ijk)):
                    continue
                w = wbuf[j] * f
                out[ix, 0] -= w * emit[y, 0]
                out[ix, 1] -= w * emit[y, 1]
                out[ix, 2] -= w * emit[y, 2]
        k += j1 - j0
        x += 1
