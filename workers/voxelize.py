"""Surface voxelization of a triangle mesh (section 2.2), made robust.

The paper fills the projection of every face on a coordinate plane and samples
the face's height over each pixel.  Here:

* **Centre samples.**  Each triangle is projected along its dominant axis ``d``
  (largest ``|normal component|``).  For every pixel ``(u, w)`` of the two
  other axes whose *centre* ``(u + 0.5, w + 0.5)`` lies in the projection, the
  voxel containing the plane point above that centre is marked.  Over one
  triangle this is a naive digital plane (one voxel per column, the columns of
  6-adjacent pixels differ by at most one voxel along ``d``), hence
  6-separating.  The inside test is inclusive by ``_EPS`` voxel, so a pixel
  centre on an edge shared by two triangles of one plane goes to both and the
  plane has no gaps.
* **Edge samples.**  Where triangles with different dominant axes meet, their
  naive planes need not close up, and a triangle thinner than a voxel may hold
  no pixel centre at all.  So every edge is traversed exactly (one sample at
  the middle of each piece of the edge inside a voxel: every voxel the edge
  crosses, a superset of sampling at any spacing) and every vertex is sampled.
  These samples get a tiny weight: they only decide a voxel that holds no
  centre sample.  An edge between two triangles of one dominant axis that
  lie on either side of it is skipped (see :func:`_seamless_edges`): there
  the naive planes already join, and its samples would only thicken the
  surface.

Every sample is a point of the surface, so each voxel centre lies within
``sqrt(3)/2`` of the surface.  A sample carries the Phong normal (barycentric
interpolation of the corner normals), an area weight (a centre sample stands
for ``1 / |n_d|`` voxel² of surface) and its triangle's material.
"""

from typing import NamedTuple

import numpy as np
from numba import prange

from workers.bundles import SampleRuns, Samples, Triangle
from workers.jit import kernel

# Inside-test tolerance, in voxels (signed distance to an edge line).  Large
# against rounding of grid coordinates (~1e-12), small against a pixel.
_EPS = 1e-7
# Weight of an edge or vertex sample, against >= 1 for a centre sample.
EDGE_WEIGHT = 1e-3
# A vertex may leave [0, dims] by this much (rounding) before it is an error.
_OUTSIDE_TOL = 1e-6
# Pieces of an edge shorter than this (voxels) only graze a voxel corner.
_MIN_PIECE = 1e-6
# Below this fraction of the total weight, a voxel's normal sum is "zero".
_CANCEL = 1e-2


@kernel(inline="always")
def _put(write, out, s, key, normal, w, sh, is_centre):
    # sample s into the Samples out (if write): its key, its normal (a 3-tuple), weight, share, kind
    if write:
        nx, ny, nz = normal
        out.key[s] = key
        out.normal[s, 0] = nx
        out.normal[s, 1] = ny
        out.normal[s, 2] = nz
        out.weight[s] = w
        out.share[s] = sh
        out.centre[s] = is_centre


@kernel(inline="always")
def _boundary_share(l0, l1, l2, x, y, area2, shared):
    # Barycentric coordinates within this tolerance (about _EPS voxel) are
    # zero.  Coordinate k is zero on the edge opposite vertex k, which is edge
    # (k + 1) % 3 (edge e runs from vertex e to e + 1).  Only an edge not
    # marked ``shared`` halves the pixel.  With no edge marked this is the
    # triangle's part of the pixel's area (the sample's area weight); with
    # the edges other triangles share marked, the pixel share of an emitter:
    # along a shared edge the neighbour's own sample of the same centre may
    # fall in another voxel of a curved, two-voxel-thick layer, and each must
    # count fully there.
    #
    # At a vertex of the outline the pixel is the polygon's angle there: each
    # triangle meeting at it gives its own angle's share, whether or not its
    # other edge there is shared, so that they add up to the polygon's angle
    # (a quad's corner is a quarter of a pixel, whichever way it is split).
    tol = 4.0 * _EPS * np.sqrt((x[1] - x[0]) ** 2 + (y[1] - y[0]) ** 2 + (x[2] - x[0]) ** 2 + (y[2] - y[0]) ** 2) / abs(area2)
    g0 = abs(l0) <= tol
    g1 = abs(l1) <= tol
    g2 = abs(l2) <= tol
    z0 = g0 and not shared[1]
    z1 = g1 and not shared[2]
    z2 = g2 and not shared[0]
    zeros = int(z0) + int(z1) + int(z2)
    if zeros == 0:
        return 1.0
    if zeros == 1 and int(g0) + int(g1) + int(g2) < 2:
        return 0.5
    # at a vertex with an outline edge: the one whose coordinate is not zero
    v = 0 if not g0 else (1 if not g1 else 2)
    a = (v + 1) % 3
    b = (v + 2) % 3
    ax = x[a] - x[v]
    ay = y[a] - y[v]
    bx = x[b] - x[v]
    by = y[b] - y[v]
    angle = np.arctan2(abs(ax * by - ay * bx), ax * bx + ay * by)
    return angle / (2.0 * np.pi)


@kernel(inline="always")
def _unit(x, y, z, fx, fy, fz):
    # normalise (x, y, z), or fall back to the triangle's fallback normal
    n = np.sqrt(x * x + y * y + z * z)
    if n > 1e-12:
        return x / n, y / n, z / n
    return fx, fy, fz


@kernel
def _triangle_samples(triangle, dims, write, start, out):
    """Samples of one triangle; written from ``start`` into ``out`` if ``write``.  Returns their count.

    ``triangle``: a Triangle (``workers.bundles``): its ``skip (3,)`` marks
    edges left unsampled, ``shared (3,)`` edges another triangle has too,
    ``axis`` is the dominant axis.  ``out``: the Samples; ``weight`` gets
    each sample's area weight, ``share`` a centre sample's pixel share (0 for
    edge and vertex samples).

    Counting and filling run this same code, so the two passes always agree.
    """
    tri, cn, fb, skip, shared, d = triangle
    d1 = np.int64(dims[1])
    d2 = np.int64(dims[2])
    s = start
    # --- vertex samples ---------------------------------------------------
    for v in range(3):
        i0 = min(max(np.int64(np.floor(tri[v, 0])), 0), dims[0] - 1)
        i1 = min(max(np.int64(np.floor(tri[v, 1])), 0), dims[1] - 1)
        i2 = min(max(np.int64(np.floor(tri[v, 2])), 0), dims[2] - 1)
        nx, ny, nz = _unit(cn[v, 0], cn[v, 1], cn[v, 2], fb[0], fb[1], fb[2])
        _put(write, out, s, (i0 * d1 + i1) * d2 + i2, (nx, ny, nz), EDGE_WEIGHT, 0.0, False)
        s += 1
    # --- edge samples: exact voxel traversal (Amanatides-Woo) --------------
    for e in range(3):
        if skip[e]:
            continue  # interior to a graph over one projection: the naive planes close up
        a = e
        b = (e + 1) % 3
        p = tri[a]
        dvec = tri[b] - p
        length = np.sqrt(dvec[0] ** 2 + dvec[1] ** 2 + dvec[2] ** 2)
        if length < _MIN_PIECE:
            continue  # the vertex samples cover it
        t_max = np.empty(3)
        t_delta = np.empty(3)
        for ax in range(3):
            if dvec[ax] > 0.0:
                t_max[ax] = (np.floor(p[ax]) + 1.0 - p[ax]) / dvec[ax]
                t_delta[ax] = 1.0 / dvec[ax]
            elif dvec[ax] < 0.0:
                t_max[ax] = (np.ceil(p[ax]) - 1.0 - p[ax]) / dvec[ax]
                t_delta[ax] = -1.0 / dvec[ax]
            else:
                t_max[ax] = np.inf
                t_delta[ax] = np.inf
        t_prev = 0.0
        while t_prev < 1.0:
            t_next = min(t_max[0], t_max[1], t_max[2], 1.0)
            if (t_next - t_prev) * length > _MIN_PIECE:
                tm = 0.5 * (t_prev + t_next)
                i0 = min(max(np.int64(np.floor(p[0] + tm * dvec[0])), 0), dims[0] - 1)
                i1 = min(max(np.int64(np.floor(p[1] + tm * dvec[1])), 0), dims[1] - 1)
                i2 = min(max(np.int64(np.floor(p[2] + tm * dvec[2])), 0), dims[2] - 1)
                nx, ny, nz = _unit((1.0 - tm) * cn[a, 0] + tm * cn[b, 0],
                                   (1.0 - tm) * cn[a, 1] + tm * cn[b, 1],
                                   (1.0 - tm) * cn[a, 2] + tm * cn[b, 2],
                                   fb[0], fb[1], fb[2])
                _put(write, out, s, (i0 * d1 + i1) * d2 + i2, (nx, ny, nz), EDGE_WEIGHT, 0.0, False)
                s += 1
            for ax in range(3):
                if t_max[ax] <= t_next:
                    t_max[ax] += t_delta[ax]
            t_prev = t_next
    # --- centre samples: scan the pixels of the dominant projection --------
    e1 = tri[1] - tri[0]
    e2 = tri[2] - tri[0]
    gn = np.array([e1[1] * e2[2] - e1[2] * e2[1],
                   e1[2] * e2[0] - e1[0] * e2[2],
                   e1[0] * e2[1] - e1[1] * e2[0]])
    gl = np.sqrt(gn[0] ** 2 + gn[1] ** 2 + gn[2] ** 2)
    if gl < 1e-12 or abs(gn[d]) < 1e-12:
        return s - start  # degenerate: edge and vertex samples only
    ua = (d + 1) % 3
    wa = (d + 2) % 3
    area2 = gn[d]  # twice the signed area of the projection on (ua, wa)
    sgn = 1.0 if area2 > 0.0 else -1.0
    weight = gl / abs(gn[d])  # surface area above one pixel, voxel²
    stride = np.array([d1 * d2, d2, np.int64(1)])
    x = np.empty(3)
    y = np.empty(3)
    unshared = np.zeros(3, np.bool_)
    for v in range(3):
        x[v] = tri[v, ua]
        y[v] = tri[v, wa]
    u_lo = max(np.int64(np.ceil(min(x[0], x[1], x[2]) - 0.5 - _EPS)), 0)
    u_hi = min(np.int64(np.floor(max(x[0], x[1], x[2]) - 0.5 + _EPS)), dims[ua] - 1)
    w_max = np.int64(dims[wa] - 1)
    for u in range(u_lo, u_hi + 1):
        cu = u + 0.5
        # inside <=> signed distance to each edge line >= -EPS; linear in cw
        lo = -np.inf
        hi = np.inf
        for e in range(3):
            f = (e + 1) % 3
            ex = x[f] - x[e]
            ey = y[f] - y[e]
            le = np.sqrt(ex * ex + ey * ey)
            if le == 0.0:
                continue
            bcoef = sgn * ex / le
            acoef = sgn * (-ex * y[e] - ey * (cu - x[e])) / le
            if bcoef > 0.0:
                lo = max(lo, (-_EPS - acoef) / bcoef)
            elif bcoef < 0.0:
                hi = min(hi, (-_EPS - acoef) / bcoef)
            elif acoef < -_EPS:
                hi = -np.inf
        if not lo <= hi:
            continue
        w_lo = max(np.int64(np.ceil(lo - 0.5)), 0)
        w_hi = min(np.int64(np.floor(hi - 0.5)), w_max)
        if w_hi < w_lo:
            continue
        if not write:
            s += w_hi - w_lo + 1
            continue
        for w in range(w_lo, w_hi + 1):
            cw = w + 0.5
            # height of the plane over the pixel centre
            t = tri[0, d] - (gn[ua] * (cu - x[0]) + gn[wa] * (cw - y[0])) / gn[d]
            k = min(max(np.int64(np.floor(t)), 0), dims[d] - 1)
            # barycentric coordinates in the projection, clamped (EPS slack)
            l1 = ((cu - x[0]) * (y[2] - y[0]) - (cw - y[0]) * (x[2] - x[0])) / area2
            l2 = ((x[1] - x[0]) * (cw - y[0]) - (y[1] - y[0]) * (cu - x[0])) / area2
            # A pixel centre on an edge is shared with the neighbouring
            # triangle (or lies on the polygon's outline): it stands for half
            # a pixel of this triangle, at a vertex for the angle's share.
            # That is its area, and the weight of its normal and material,
            # whether or not the neighbour's sample of it lands in this voxel
            # too: at a box's edge on a floor, full weights would let the
            # box's two faces outvote the floor.  The emitter's pixel share
            # counts a shared edge's centre fully (see _boundary_share).
            part = _boundary_share(1.0 - l1 - l2, l1, l2, x, y, area2, unshared)
            share = _boundary_share(1.0 - l1 - l2, l1, l2, x, y, area2, shared)
            l1 = min(max(l1, 0.0), 1.0)
            l2 = min(max(l2, 0.0), 1.0)
            l0 = 1.0 - l1 - l2
            if l0 < 0.0:
                l1 /= l1 + l2
                l2 = 1.0 - l1
                l0 = 0.0
            nx, ny, nz = _unit(l0 * cn[0, 0] + l1 * cn[1, 0] + l2 * cn[2, 0],
                               l0 * cn[0, 1] + l1 * cn[1, 1] + l2 * cn[2, 1],
                               l0 * cn[0, 2] + l1 * cn[1, 2] + l2 * cn[2, 2],
                               fb[0], fb[1], fb[2])
            _put(write, out, s, k * stride[d] + u * stride[ua] + w * stride[wa], (nx, ny, nz), weight * part, share,
                 True)
            s += 1
    return s - start


@kernel(parallel=True)
def _sample_all(triangles, corner_normals, fallback, skip, shared, axis, dims):
    t_count = triangles.shape[0]
    dummy = Samples(np.empty(0, np.int64), np.empty((0, 3), np.float32), np.empty(0, np.float32),
                    np.empty(0, np.float32), np.empty(0, np.bool_))
    counts = np.empty(t_count, np.int64)
    for t in prange(t_count):
        triangle = Triangle(triangles[t], corner_normals[t], fallback[t], skip[t], shared[t], axis[t])
        # np.bool_ and np.int64, not literals: numba would compile the callee once
        # for each literal value, and the count pass gains nothing from it
        counts[t] = _triangle_samples(triangle, dims, np.bool_(False), np.int64(0), dummy)
    offsets = np.empty(t_count + 1, np.int64)
    offsets[0] = 0
    for t in range(t_count):
        offsets[t + 1] = offsets[t] + counts[t]
    total = offsets[t_count]
    keys = np.empty(total, np.int64)
    nrm = np.empty((total, 3), np.float32)
    wts = np.empty(total, np.float32)
    shs = np.empty(total, np.float32)
    centre = np.empty(total, np.bool_)
    out = Samples(keys, nrm, wts, shs, centre)
    for t in prange(t_count):
        triangle = Triangle(triangles[t], corner_normals[t], fallback[t], skip[t], shared[t], axis[t])
        _triangle_samples(triangle, dims, np.bool_(True), offsets[t], out)
    return keys, nrm, wts, shs, centre, offsets


@kernel(parallel=True)
def _reduce(runs, nrm, wts, centre, area_w, share_w, material_priority):
    """Per voxel (a run ``order[starts[v]:starts[v+1]]`` of the SampleRuns ``runs``, sorted by material within)."""
    order, starts, smat = runs
    n_vox = starts.shape[0] - 1
    normal = np.empty((n_vox, 3), np.float32)
    material = np.empty(n_vox, np.int32)
    centred = np.empty(n_vox, np.bool_)
    spread = np.empty(n_vox, np.float32)
    covered = np.zeros(n_vox, np.float64)
    share = np.zeros(n_vox, np.float64)
    for v in prange(n_vox):
        s0 = starts[v]
        s1 = starts[v + 1]
        # decide with centre samples if there are any, else with edge samples
        use_centre = False
        for p in range(s0, s1):
            if centre[order[p]]:
                use_centre = True
                break
        centred[v] = use_centre
        sx = 0.0
        sy = 0.0
        sz = 0.0
        total = 0.0
        heavy = -1
        heavy_w = -1.0
        best_mat = -1
        best_pri = 0
        best_w = 0.0
        cur_mat = -1
        cur_w = 0.0
        for p in range(s0, s1 + 1):
            q = order[p] if p < s1 else -1
            m = smat[p] if p < s1 else -1
            if m != cur_mat:  # close the material sub-run
                if cur_w > 0.0:
                    pri = material_priority[cur_mat]
                    if best_mat < 0 or pri > best_pri or (pri == best_pri and cur_w > best_w):
                        best_mat = cur_mat
                        best_pri = pri
                        best_w = cur_w
                cur_mat = m
                cur_w = 0.0
            if q < 0 or centre[q] != use_centre:
                continue
            w = np.float64(wts[q])
            cur_w += w
            total += w
            sx += w * nrm[q, 0]
            sy += w * nrm[q, 1]
            sz += w * nrm[q, 2]
            if w > heavy_w:
                heavy_w = w
                heavy = q
        length = np.sqrt(sx * sx + sy * sy + sz * sz)
        if length <= _CANCEL * total:
            # opposite faces of a thin wall cancel: keep the heaviest sample's normal
            sx = nrm[heavy, 0]
            sy = nrm[heavy, 1]
            sz = nrm[heavy, 2]
            length = np.sqrt(sx * sx + sy * sy + sz * sz)
        normal[v, 0] = sx / length
        normal[v, 1] = sy / length
        normal[v, 2] = sz / length
        material[v] = best_mat
        # how far the samples' normals stray from the voxel's: a crease voxel
        # (box edge or corner) averages faces that point different ways
        worst = 1.0
        for p in range(s0, s1):
            q = order[p]
            if centre[q] == use_centre:
                worst = min(worst, (nrm[q, 0] * sx + nrm[q, 1] * sy + nrm[q, 2] * sz) / length)
        spread[v] = worst
        # surface area of the winning material inside this voxel, voxel^2
        a = 0.0
        c = 0.0
        for p in range(s0, s1):
            if smat[p] == best_mat:
                a += area_w[order[p]]
                c += share_w[order[p]]
        covered[v] = a
        share[v] = c
    return normal, material, centred, spread, covered, share


def _outline_vertices(tri, shared):
    """``(T, 3) bool``: corner k of triangle t lies on an outline edge (one no other triangle shares)."""
    ends = np.concatenate([tri[:, e][~shared[:, e]] for e in range(3)]
                          + [tri[:, (e + 1) % 3][~shared[:, e]] for e in range(3)]) + 0.0
    if len(ends) == 0:
        return np.zeros((tri.shape[0], 3), bool)
    keys = np.sort(_row_keys(ends))
    out = np.zeros((tri.shape[0], 3), bool)
    for k in range(3):
        corner = _row_keys(tri[:, k] + 0.0)
        idx = np.minimum(np.searchsorted(keys, corner), len(keys) - 1)
        out[:, k] = keys[idx] == corner
    return out


def _row_keys(a):
    # rows of a float array as opaque scalars: equal rows give equal keys (+0.0 made -0.0 equal)
    a = np.ascontiguousarray(a)
    return a.view(np.dtype((np.void, a.dtype.itemsize * a.shape[1]))).ravel()


def _seamless_edges(tri, axis):
    """Two ``(T, 3) bool``: edge ``e`` (vertex ``e`` to ``e + 1``) needs no edge samples; is shared.

    The second is every edge that another triangle has too (same vertex
    coordinates), whatever its axis: not part of the surface's outline.

    That is an edge shared by exactly two triangles (same vertex coordinates)
    with the same dominant axis whose third vertices project on opposite sides
    of it.  Near such an edge the two triangles are the graph of one
    continuous function over their common projection plane, with slopes <= 1,
    so the columns of 6-adjacent pixels across the edge differ by at most one
    voxel and the two naive planes join without a 6-tunnel (pixel centres on
    the edge go to both).  Sampling the edge anyway would add a voxel at every
    layer change along it: a tilted quad would get a second layer along its
    diagonal.
    """
    t_count = tri.shape[0]
    p = np.concatenate([tri[:, 0], tri[:, 1], tri[:, 2]]) + 0.0  # edge e of triangle t: row e*T+t
    q = np.concatenate([tri[:, 1], tri[:, 2], tri[:, 0]]) + 0.0  # (+ 0.0 turns -0.0 into 0.0)
    r = np.concatenate([tri[:, 2], tri[:, 0], tri[:, 1]])
    # orient every edge the same way (lexicographically smaller endpoint first)
    swap = (p[:, 0] > q[:, 0]) | ((p[:, 0] == q[:, 0]) & (
        (p[:, 1] > q[:, 1]) | ((p[:, 1] == q[:, 1]) & (p[:, 2] > q[:, 2]))))
    p[swap], q[swap] = q[swap], p[swap].copy()
    order = np.lexsort((q[:, 2], q[:, 1], q[:, 0], p[:, 2], p[:, 1], p[:, 0]))
    key = np.concatenate([p, q], axis=1)[order]
    same = (key[1:] == key[:-1]).all(axis=1)
    # pairs (order[i], order[i+1]) of equal edges that are not part of a longer run
    pair = same.copy()
    pair[1:] &= ~same[:-1]
    pair[:-1] &= ~same[1:]
    i = np.flatnonzero(pair)
    e1, e2 = order[i], order[i + 1]
    t1, t2 = e1 % t_count, e2 % t_count
    d = axis[t1]
    ok = d == axis[t2]
    ua, wa = (d + 1) % 3, (d + 2) % 3
    ex = q[e1, ua] - p[e1, ua]
    ey = q[e1, wa] - p[e1, wa]

    def side(e):
        return ex * (r[e, wa] - p[e1, wa]) - ey * (r[e, ua] - p[e1, ua])

    ok &= side(e1) * side(e2) < 0.0
    skip = np.zeros(3 * t_count, bool)
    skip[e1[ok]] = True
    skip[e2[ok]] = True
    shared = np.zeros(3 * t_count, bool)
    run = np.zeros(len(order), bool)  # rows of the sorted edges that equal a neighbour
    run[1:] |= same
    run[:-1] |= same
    shared[order[run]] = True
    return np.ascontiguousarray(skip.reshape(3, t_count).T), np.ascontiguousarray(shared.reshape(3, t_count).T)


def outline_edges(triangles):
    """``(T, 3) bool``: edge ``e`` (vertex e to e + 1) of triangle t lies on the outline of the surface.

    An outline edge is one no other of the given triangles has (same vertex
    coordinates): the rim of an open surface.  A closed mesh has none.
    """
    tri = np.asarray(triangles, np.float64)
    if len(tri) == 0:
        return np.zeros((0, 3), bool)
    geo = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    axis = np.argmax(np.abs(geo), axis=1).astype(np.int64)
    _, shared = _seamless_edges(tri, axis)
    return ~shared


class VoxelSamples(NamedTuple):
    """The voxelizer's samples, for the surface elements (``workers.elements``).

    Fields
    ------
    starts : (V + 1,) int64, voxel v's samples are ``order[starts[v]:starts[v + 1]]``
    order : (S,) int64 sample ids, by voxel (then material, then triangle)
    triangle : (S,) int64 the triangle of each sample id
    normal : (S, 3) float32 unit Phong normal
    area : (S,) float64 the surface area it stands for, voxel^2 (each triangle's area spread over its samples)
    centre : (S,) bool, a pixel-centre sample
    share : (S,) float64 its pixel share (1 inside a surface, 1/2 on an open outline; see ``voxelize``)
    """

    starts: np.ndarray
    order: np.ndarray
    triangle: np.ndarray
    normal: np.ndarray
    area: np.ndarray
    centre: np.ndarray
    share: np.ndarray


def voxelize(triangles, corner_normals, triangle_material, material_priority, dims, with_centred=False,
             with_samples=False):
    """Voxelize a triangle mesh into a surface voxel set with normals and materials.

    Parameters
    ----------
    triangles : (T, 3, 3) float64
        Vertices in grid coordinates (voxel ``(i, j, k)`` is ``[i, i+1) x ...``).
    corner_normals : (T, 3, 3) float64
        Unit normal at each corner; interpolated barycentrically (Phong).
    triangle_material : (T,) int32
        Material index of each triangle, in ``[0, M)``.
    material_priority : (M,) int32
        When samples of several materials fall in one voxel, the highest
        priority wins (the pipeline gives emitters 1, others 0); ties go to the
        material with the largest total sample weight (surface area).
    dims : (3,) int
        Grid shape; every vertex must lie in ``[0, dims]`` (up to rounding).

    Returns
    -------
    ijk : (N, 3) int32
        Distinct voxels, sorted lexicographically.
    normal : (N, 3) float32
        Unit normal of each voxel: area-weighted mean of its centre samples'
        normals (of its edge samples if it has no centre sample); the
        heaviest sample's normal where the mean cancels out.
    material : (N,) int32
        Material of each voxel, decided among the same samples.
    centred : (N,) bool, only if ``with_centred``
        Whether the voxel holds a pixel-centre sample.  Voxels without one
        (the ring around a free-standing polygon, a triangle smaller than a
        voxel) are only partly covered by the surface.
    spread : (N,) float32, only if ``with_centred``
        Smallest cosine between a sample's normal and the voxel's normal: well
        below 1 on a crease (the edge or corner of a box).
    covered : (N,) float64, only if ``with_centred``
        Area of the voxel's material's surface inside it, in voxel^2: every
        triangle's area is spread over its samples, so the sum over voxels is
        the mesh area exactly.
    share : (N,) float64, only if ``with_centred``
        Pixel share of the voxel's material's samples: 1 per pixel centre
        inside a triangle, 1/2 on an outline edge, the angle's share at an
        outline vertex, 1 per edge sample of a triangle with no outline edge.
        Below 1 only on the outline of an open surface; 0 in the ring of edge
        voxels around it.
    samples : VoxelSamples, only if ``with_samples`` (returned after the others)

    Raises
    ------
    ValueError
        On malformed input, or a vertex clearly outside the grid.
    """
    # writable copies where the caller's are read-only (trimesh's cached
    # arrays): numba compiles a kernel again for read-only array types
    tri = np.require(triangles, np.float64, ("C", "W"))
    cn = np.require(corner_normals, np.float64, ("C", "W"))
    tmat = np.ascontiguousarray(triangle_material, dtype=np.int32)
    prio = np.ascontiguousarray(material_priority, dtype=np.int32)
    dims = np.asarray(dims, dtype=np.int64).reshape(-1)
    if tri.ndim != 3 or tri.shape[1:] != (3, 3) or cn.shape != tri.shape:
        raise ValueError("triangles and corner_normals must both have shape (T, 3, 3)")
    if tmat.shape != (tri.shape[0],):
        raise ValueError("triangle_material must have shape (T,)")
    if dims.shape != (3,) or np.any(dims < 1):
        raise ValueError(f"dims must be 3 positive integers, got {dims}")
    if tmat.size and (tmat.min() < 0 or tmat.max() >= prio.shape[0]):
        raise ValueError("triangle_material indexes outside material_priority")
    if not (np.all(np.isfinite(tri)) and np.all(np.isfinite(cn))):
        raise ValueError("triangles and corner_normals must be finite")
    if tri.size and ((tri.min(axis=(0, 1)) < -_OUTSIDE_TOL).any()
                     or (tri.max(axis=(0, 1)) > dims + _OUTSIDE_TOL).any()):
        raise ValueError(f"triangles reach outside the grid [0, {dims.tolist()}]")
    if tri.shape[0] == 0:
        empty = (np.empty((0, 3), np.int32), np.empty((0, 3), np.float32), np.empty(0, np.int32))
        return empty + (np.empty(0, bool), np.empty(0, np.float32), np.empty(0), np.empty(0)) if with_centred else empty

    # Per-triangle fallback normal for samples whose Phong normal cancels:
    # the mean corner normal, else the geometric normal, else +z.
    fb = cn.sum(axis=1)
    geo = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    # dominant axis of each triangle, shared by the kernel and _seamless_edges
    axis = np.argmax(np.abs(geo), axis=1).astype(np.int64)
    small = np.linalg.norm(fb, axis=1) < 1e-9
    fb[small] = geo[small]
    fb[np.linalg.norm(fb, axis=1) < 1e-300] = (0.0, 0.0, 1.0)
    fb /= np.linalg.norm(fb, axis=1, keepdims=True)

    skip, shared = _seamless_edges(tri, axis)
    keys, nrm, wts, shs, centre, offsets = _sample_all(tri, cn, fb, skip, shared, axis, dims)
    smat = np.repeat(tmat, np.diff(offsets))

    # Sort samples by (voxel, material): a voxel is one run, its materials sub-runs.
    m_count = max(int(prio.shape[0]), 1)
    if int(np.prod(dims)) < (1 << 62) // m_count:
        order = np.argsort(keys * m_count + smat, kind="stable")
    else:
        order = np.lexsort((smat, keys))
    skeys = keys[order]
    starts = np.flatnonzero(np.concatenate(([True], skeys[1:] != skeys[:-1])))
    vkeys = skeys[starts]
    starts = np.append(starts, skeys.shape[0]).astype(np.int64)
    # Each triangle's true area, spread over its samples: over its centre
    # samples if it has any (this also undoes the double count of pixel
    # centres on shared edges), else over its edge samples (a triangle
    # smaller or thinner than a pixel).  Summed per voxel: the covered area.
    tri_of = np.repeat(np.arange(tri.shape[0]), np.diff(offsets))
    area = 0.5 * np.linalg.norm(geo, axis=1)
    w64 = wts.astype(np.float64)
    c_sum = np.bincount(tri_of, weights=np.where(centre, w64, 0.0), minlength=tri.shape[0])
    e_sum = np.bincount(tri_of, weights=np.where(centre, 0.0, w64), minlength=tri.shape[0])
    has_c = c_sum > 0
    per_c = np.where(has_c, area / np.where(has_c, c_sum, 1.0), 0.0)
    per_e = np.where(has_c | (e_sum <= 0), 0.0, area / np.where(e_sum > 0, e_sum, 1.0))
    area_w = w64 * np.where(centre, per_c[tri_of], per_e[tri_of])
    # the pixel share of each centre sample (from the kernel): 1 inside and
    # on a shared edge, 1/2 on an outline edge, the angle's share at an
    # outline vertex
    # an edge sample of a triangle with no outline edge (all three shared:
    # inside a closed or larger surface) stands for a whole pixel of it too,
    # as in the second voxel layer of a curved surface
    # (its vertex samples, the first three, only for vertices off the
    # outline: an outline vertex's voxel may lie in the ring outside)
    closed = shared.all(axis=1)
    rim = _outline_vertices(tri, shared)
    counts = np.diff(offsets)
    full = np.where(centre, 0.0, closed[tri_of].astype(np.float64))
    for k in range(3):
        has = counts > k
        full[offsets[:-1][has] + k] = (closed & ~rim[:, k])[has]
    share_w = np.where(centre, shs.astype(np.float64), full)
    normal, material, centred, spread, covered, share = _reduce(
        SampleRuns(order, starts, smat[order]), nrm, wts, centre, area_w, share_w, prio
    )

    d12 = dims[1] * dims[2]
    ijk = np.empty((vkeys.shape[0], 3), np.int32)
    ijk[:, 0] = vkeys // d12
    ijk[:, 1] = (vkeys // dims[2]) % dims[1]
    ijk[:, 2] = vkeys % dims[2]
    out = (ijk, normal, material)
    if with_centred:
        out += (centred, spread, covered, share)
    if with_samples:
        out += (VoxelSamples(starts, order.astype(np.int64), tri_of.astype(np.int64), nrm, area_w, centre, share_w),)
    return out


def reorder_voxels(samples, order):
    """``samples`` (VoxelSamples) with its voxels taken in ``order`` ``(V,)`` (a permutation of their indices)."""
    starts = samples.starts
    lengths = np.diff(starts)[order]
    new_starts = np.zeros(len(order) + 1, np.int64)
    np.cumsum(lengths, out=new_starts[1:])
    # position p of the new order reads old position starts[order[v]] + (p - new_starts[v])
    v_of = np.repeat(np.arange(len(order)), lengths)
    old = starts[order][v_of] + (np.arange(int(new_starts[-1])) - new_starts[v_of])
    return VoxelSamples(new_starts, samples.order[old], samples.triangle, samples.normal, samples.area, samples.centre,
                        samples.share)
