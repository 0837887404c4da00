"""Surface elements: one per side of each distinct surface that passes through a voxel.

A voxel of the surface set (``workers.voxelize``) may hold several surfaces:
the two faces at a box's edge, three at a corner, both faces of a wall thinner
than a voxel, a box standing on a floor, a light just under its ceiling.  Each
is a *piece*: the voxelizer's samples in the voxel that share an object, a
material and (within ``PIECE_COS``) a normal.  A piece of an open surface
has two sides, each an *element*; a piece of a closed mesh has one, the side
its faces point to (out of a solid, into a room modelled as one closed
shell).  Each element has its own normal, material, area and *anchor*: the
centroid of its piece inside the voxel's cube, the point its lines start from
and the point the visibility's front test measures against
(``workers.element_lines``).

Element ids are ranks in the voxels' Morton order, the elements of one voxel
consecutive, in an order that does not depend on which way a surface's
faces were wound, so a flipped sheet gives the same elements.

Coordinates are grid coordinates (voxel ``(i, j, k)`` is the cube
``[i, i+1) x [j, j+1) x [k, k+1)``); areas in voxel^2.  Anchors are stored
as integer offsets from the voxel's centre in units of ``1 / ANCHOR_SCALE``
voxel, so the visibility stays integer-only.
"""

from typing import NamedTuple

import numpy as np

from workers.coverage import _clip_moments, clipped_moments
from workers.jit import kernel

# Samples of one object and material whose normals are within acos(PIECE_COS)
# of their piece's mean normal belong to it: the faces at a box's edge (90
# degrees) are separate pieces, a curved surface's facets within a voxel
# (a few degrees) are one.
PIECE_COS = 0.7
# Anchor offsets are integers in units of 1 / ANCHOR_SCALE voxel: with integer
# normals of 4096 and grid sides below 2**15 every product of the visibility
# fits in 63 bits.
ANCHOR_SCALE = 1024
# At most this many pieces in one voxel; more (a dense tangle of tiny
# triangles) merge into the nearest by normal.
_MAX_PIECES = 16
# At most this many planes of other surfaces split one piece.
_MAX_SPLITS = 3


class Elements(NamedTuple):
    """The surface elements of a scene (ids are rows), and their voxels.

    Fields
    ------
    voxel : (N,) int32, the voxel of each element (row of ``voxel_ijk``)
    normal : (N, 3) float32 unit normal of the element's side
    material : (N,) int32
    object : (N,) int32 index of the scene object (mesh file) of its piece
    area : (N,) float64 surface area of its piece in the voxel, voxel^2 (the
        voxelizer's area weights: over all elements of one side they sum to
        the mesh area exactly)
    clipped : (N,) float64, its part's area inside the voxel's cube, voxel^2
        (the triangles clipped to the cube)
    covered : (N,) bool, its piece holds a pixel-centre sample (it covers
        its voxel's column; see ``workers.emission``)
    share : (N,) float64, its part of its piece's pixel shares (1 per pixel
        centre inside a surface, 1/2 on an open outline, ``workers.voxelize``)
    front : (N,) bool, the side the mesh's faces point to (an emitter emits
        from it)
    anchor : (N, 3) int32 anchor offset from the voxel's centre, 1/ANCHOR_SCALE voxel
    voxel_ijk : (V, 3) int32 distinct voxels in Morton order
    first : (V + 1,) int64, voxel v's elements are ``first[v] .. first[v + 1] - 1``
    proxy : (N,) int32, the element itself, or for an element whose piece
        only touches its cube, the element that stands for it (``_proxies``):
        it traces no lines and the lines that meet it see the proxy
    hidden : (N,) bool, pressed against another surface (``_contacts``): it
        traces no lines and gets no light
    parts : (N,) int32, the parts of surface in its voxel (2 or more at an
        edge, a corner, a contact)
    """

    voxel: np.ndarray
    normal: np.ndarray
    material: np.ndarray
    object: np.ndarray
    area: np.ndarray
    clipped: np.ndarray
    covered: np.ndarray
    share: np.ndarray
    front: np.ndarray
    anchor: np.ndarray
    voxel_ijk: np.ndarray
    first: np.ndarray
    proxy: np.ndarray
    hidden: np.ndarray
    parts: np.ndarray


@kernel
def _group(starts, order, sample_obj, sample_mat, nrm, area_w, centre, share, cos_min):
    """Piece of each sample ``(S,) int64`` (in ``order``'s positions), and per piece its voxel, object, material,
    normal sum, area and whether it holds a centre sample."""
    n_vox = starts.shape[0] - 1
    total = order.shape[0]
    piece_of = np.empty(total, np.int64)
    p_vox = np.empty(total, np.int64)
    p_obj = np.empty(total, np.int32)
    p_mat = np.empty(total, np.int32)
    p_n = np.zeros((total, 3), np.float64)
    p_area = np.zeros(total, np.float64)
    p_share = np.zeros(total, np.float64)
    p_centre = np.zeros(total, np.bool_)
    count = 0
    for v in range(n_vox):
        first = count
        for p in range(starts[v], starts[v + 1]):
            q = order[p]
            o = sample_obj[q]
            m = sample_mat[q]
            # zero-area samples (edge samples of a triangle with centre samples) still orient their piece
            w = max(np.float64(area_w[q]), 1e-9)
            n0 = np.float64(nrm[q, 0])
            n1 = np.float64(nrm[q, 1])
            n2 = np.float64(nrm[q, 2])
            best = -1
            best_cos = -2.0
            for c in range(first, count):
                if p_obj[c] != o or p_mat[c] != m:
                    continue
                length = np.sqrt(p_n[c, 0] ** 2 + p_n[c, 1] ** 2 + p_n[c, 2] ** 2)
                cos = (p_n[c, 0] * n0 + p_n[c, 1] * n1 + p_n[c, 2] * n2) / max(length, 1e-300)
                if cos > best_cos:
                    best_cos = cos
                    best = c
            if best < 0 or (best_cos < cos_min and count - first < _MAX_PIECES):
                best = count
                count += 1
                p_vox[best] = v
                p_obj[best] = o
                p_mat[best] = m
            piece_of[p] = best
            p_n[best, 0] += w * n0
            p_n[best, 1] += w * n1
            p_n[best, 2] += w * n2
            p_area[best] += area_w[q]
            p_share[best] += share[q]
            if centre[q]:
                p_centre[best] = True
    return (piece_of, p_vox[:count].copy(), p_obj[:count].copy(), p_mat[:count].copy(), p_n[:count].copy(),
            p_area[:count].copy(), p_centre[:count].copy(), p_share[:count].copy())


@kernel
def _anchors(tri, piece_start, piece_tri, p_vox, vox_ijk, p_n):
    """Centroid ``(P, 3) float64`` and area ``(P,) float64`` of each piece inside its cube: its triangles clipped to the cube.

    ``piece_tri[piece_start[p]:piece_start[p + 1]]`` are the distinct
    triangles of piece p.  A piece that only grazes its cube (no clipped
    area: a triangle that touches the cube's boundary) gets the point of its
    plane nearest the cube's centre, clamped into the cube.
    """
    n_p = p_vox.shape[0]
    out = np.empty((n_p, 3), np.float64)
    clipped = np.zeros(n_p, np.float64)
    for p in range(n_p):
        v = p_vox[p]
        l0 = np.float64(vox_ijk[v, 0])
        l1 = np.float64(vox_ijk[v, 1])
        l2 = np.float64(vox_ijk[v, 2])
        a_sum = 0.0
        sx = 0.0
        sy = 0.0
        sz = 0.0
        for k in range(piece_start[p], piece_start[p + 1]):
            a, cx, cy, cz = clipped_moments(tri[piece_tri[k]], l0, l1, l2)
            a_sum += a
            sx += a * cx
            sy += a * cy
            sz += a * cz
        clipped[p] = a_sum
        if a_sum > 1e-12:
            out[p, 0] = sx / a_sum
            out[p, 1] = sy / a_sum
            out[p, 2] = sz / a_sum
            continue
        # the plane of the piece's first triangle, nearest the cube's centre
        t = tri[piece_tri[piece_start[p]]]
        nx = p_n[p, 0]
        ny = p_n[p, 1]
        nz = p_n[p, 2]
        ln = np.sqrt(nx * nx + ny * ny + nz * nz)
        c0 = l0 + 0.5
        c1 = l1 + 0.5
        c2 = l2 + 0.5
        if ln > 0.0:
            nx /= ln
            ny /= ln
            nz /= ln
            d = (c0 - t[0, 0]) * nx + (c1 - t[0, 1]) * ny + (c2 - t[0, 2]) * nz
            c0 -= d * nx
            c1 -= d * ny
            c2 -= d * nz
        out[p, 0] = min(max(c0, l0), l0 + 1.0)
        out[p, 1] = min(max(c1, l1), l1 + 1.0)
        out[p, 2] = min(max(c2, l2), l2 + 1.0)
    return out, clipped


@kernel
def _split(tri, piece_start, piece_tri, p_vox, vox_ijk, unit, centroid, clipped):
    """The parts of each piece on either side of the other surfaces that cross it in its voxel.

    A wall standing on a floor crosses the floor's piece in the voxels along
    its foot: the floor on the wall's lit side and on its dark side (and,
    under a thick enough wall, the strip beneath it) are different surfaces
    for the light, each its own part with its own anchor.  A piece is split
    by the plane of another piece of its voxel that is not parallel to it
    (``|cos| < PIECE_COS``) when that plane leaves at least TOUCH_AREA of it
    on each side; at most _MAX_SPLITS planes, the first found.

    Returns ``(part_piece (Q,) int64, part_centroid (Q, 3), part_area (Q,))``,
    the parts of a piece consecutive (one, the piece itself, where nothing
    crosses it); areas are the clipped areas, voxel^2.
    """
    n_p = p_vox.shape[0]
    cap = n_p * 2 + 16
    part_piece = np.empty(cap, np.int64)
    part_c = np.empty((cap, 3))
    part_a = np.empty(cap)
    planes = np.zeros((_MAX_SPLITS, 4))
    test = np.zeros((1, 4))
    count = 0
    p0 = 0
    while p0 < n_p:
        p1 = p0
        while p1 < n_p and p_vox[p1] == p_vox[p0]:
            p1 += 1
        v = p_vox[p0]
        l0 = np.float64(vox_ijk[v, 0])
        l1 = np.float64(vox_ijk[v, 1])
        l2 = np.float64(vox_ijk[v, 2])
        for p in range(p0, p1):
            k = 0
            for q in range(p0, p1):
                if q == p or k == _MAX_SPLITS or clipped[q] < TOUCH_AREA:
                    continue
                cos = unit[p, 0] * unit[q, 0] + unit[p, 1] * unit[q, 1] + unit[p, 2] * unit[q, 2]
                if abs(cos) >= PIECE_COS:
                    continue
                d = unit[q, 0] * centroid[q, 0] + unit[q, 1] * centroid[q, 1] + unit[q, 2] * centroid[q, 2]
                ok = True
                for side in range(2):
                    sg = 1.0 if side == 0 else -1.0
                    for j in range(3):
                        test[0, j] = sg * unit[q, j]
                    test[0, 3] = sg * d
                    a = 0.0
                    for t in range(piece_start[p], piece_start[p + 1]):
                        a += _clip_moments(tri[piece_tri[t]], l0, l1, l2, test, 1)[0]
                    if a < TOUCH_AREA:
                        ok = False
                if ok:
                    for j in range(3):
                        planes[k, j] = unit[q, j]
                    planes[k, 3] = d
                    k += 1
            if count + (1 << k) > cap:
                cap2 = 2 * cap + (1 << k)
                a2 = np.empty(cap2, np.int64)
                a2[:count] = part_piece[:count]
                part_piece = a2
                c2 = np.empty((cap2, 3))
                c2[:count] = part_c[:count]
                part_c = c2
                s2 = np.empty(cap2)
                s2[:count] = part_a[:count]
                part_a = s2
                cap = cap2
            if k == 0:
                part_piece[count] = p
                for j in range(3):
                    part_c[count, j] = centroid[p, j]
                part_a[count] = clipped[p]
                count += 1
                continue
            signed = np.zeros((k, 4))
            for pattern in range(1 << k):
                for c in range(k):
                    sg = 1.0 if (pattern >> c) & 1 == 0 else -1.0
                    for j in range(4):
                        signed[c, j] = sg * planes[c, j]
                a_sum = 0.0
                sx = 0.0
                sy = 0.0
                sz = 0.0
                for t in range(piece_start[p], piece_start[p + 1]):
                    a, cx, cy, cz = _clip_moments(tri[piece_tri[t]], l0, l1, l2, signed, k)
                    a_sum += a
                    sx += a * cx
                    sy += a * cy
                    sz += a * cz
                if a_sum <= 1e-12:
                    continue
                part_piece[count] = p
                part_c[count, 0] = sx / a_sum
                part_c[count, 1] = sy / a_sum
                part_c[count, 2] = sz / a_sum
                part_a[count] = a_sum
                count += 1
        p0 = p1
    return part_piece[:count].copy(), part_c[:count].copy(), part_a[:count].copy()


# A piece with less area than this (voxel^2) inside its cube only touches it:
# a corner or a strip along an edge of the cube, whose centroid lies on the
# cube's boundary (and may be outside the room the piece bounds).  It blocks
# lines like any element but traces none (see ``_proxies``).
TOUCH_AREA = 1e-3


# An anchor closer than this (voxel) to the plane of another piece of its
# voxel is moved out to it, on the side where its piece lies: rounding
# (about 1e-3 voxel) then cannot put it on the wrong side.
CLEARANCE = 1.0 / 128


@kernel
def _clear_planes(centroid, unit, p_vox):
    """Move each piece's centroid ``(P, 3)`` to at least CLEARANCE from the planes of its voxel's other pieces.

    Only planes at an angle to the piece count (``|cos| < PIECE_COS``: the
    walls at a corner, not a box on the floor).  The side is the one the
    float centroid lies on (a sliver that touches a wall's plane lies on one
    side of it); a centroid on the plane (within 1e-9 voxel) is left there.  The moves are computed from the
    centroids as given, then applied.
    """
    n_p = p_vox.shape[0]
    out = centroid.copy()
    p = 0
    while p < n_p:
        q = p
        while q < n_p and p_vox[q] == p_vox[p]:
            q += 1
        for a in range(p, q):
            for b in range(p, q):
                if a == b:
                    continue
                # only across surfaces that meet at an angle: coplanar ones
                # (a box on a floor) keep their planes
                cos = unit[a, 0] * unit[b, 0] + unit[a, 1] * unit[b, 1] + unit[a, 2] * unit[b, 2]
                if abs(cos) >= PIECE_COS:
                    continue
                d = 0.0
                for k in range(3):
                    d += (centroid[a, k] - centroid[b, k]) * unit[b, k]
                if abs(d) < 1e-9 or abs(d) >= CLEARANCE:
                    continue
                move = (CLEARANCE if d > 0.0 else -CLEARANCE) - d
                for k in range(3):
                    out[a, k] += move * unit[b, k]
        p = q
    return out


# Grid keys of voxels: (i * 2**20 + j) * 2**20 + k (grid sides are below 2**15).
_KEY_BASE = 1 << 20


@kernel
def voxel_table(voxel_ijk):
    """The lookup table of :func:`find_voxel`: the voxels' grid keys sorted ``(V,) int64``, and their order."""
    big = np.int64(_KEY_BASE)
    keys = (voxel_ijk[:, 0].astype(np.int64) * big + voxel_ijk[:, 1]) * big + voxel_ijk[:, 2]
    order = np.argsort(keys)
    return keys[order], order


@kernel(inline="always")
def find_voxel(table, i, j, k):
    """The index of voxel ``(i, j, k)`` in the table's voxels (:func:`voxel_table`), or -1."""
    keys, order = table
    big = np.int64(_KEY_BASE)
    key = (np.int64(i) * big + j) * big + k
    p = np.searchsorted(keys, key)
    if p >= keys.shape[0] or keys[p] != key:
        return -1
    return order[p]


@kernel
def _neighbour_pairs(pair_keys, t_count, table, voxel_ijk, tri):
    """``(K, 2) int64`` (voxel, triangle): triangles that cross a voxel of the set next to theirs without a sample in it.

    ``pair_keys`` (sorted) are ``voxel * t_count + triangle`` of the
    samples; ``table`` the voxels' lookup table (:func:`voxel_table`).  A
    naive plane puts one voxel per column, but its plane passes through the
    neighbouring cube too, and where that cube is in the set (another
    surface's voxel: a box's side at the floor) it holds a piece of the
    plane, at least TOUCH_AREA of it.
    """
    n_pairs = pair_keys.shape[0]
    out = np.empty((n_pairs * 4 + 16, 2), np.int64)
    count = 0
    for p in range(n_pairs):
        v = pair_keys[p] // t_count
        t = pair_keys[p] % t_count
        for d0 in range(-1, 2):
            for d1 in range(-1, 2):
                for d2 in range(-1, 2):
                    if d0 == 0 and d1 == 0 and d2 == 0:
                        continue
                    w = find_voxel(table, voxel_ijk[v, 0] + d0, voxel_ijk[v, 1] + d1, voxel_ijk[v, 2] + d2)
                    if w < 0:
                        continue
                    j = np.searchsorted(pair_keys, w * t_count + t)
                    if j < n_pairs and pair_keys[j] == w * t_count + t:
                        continue  # the triangle has samples there
                    a = clipped_moments(tri[t], np.float64(voxel_ijk[w, 0]), np.float64(voxel_ijk[w, 1]),
                                        np.float64(voxel_ijk[w, 2]))[0]
                    if a < TOUCH_AREA:
                        continue
                    if count == out.shape[0]:
                        o2 = np.empty((2 * count, 2), np.int64)
                        o2[:count] = out[:count]
                        out = o2
                    out[count, 0] = w
                    out[count, 1] = t
                    count += 1
    return out[:count].copy()


def with_neighbour_samples(samples, triangles, corner_normals, voxel_ijk):
    """``samples`` (VoxelSamples) with a zero-area sample for each triangle that crosses a voxel of the set without
    one there (:func:`_neighbour_pairs`): every voxel holds a piece of every surface through its cube.

    The added samples carry the triangle's mean corner normal, no area and
    no pixel centre; the voxels' sample runs are rebuilt.
    """
    tri = np.ascontiguousarray(triangles, np.float64)
    t_count = len(tri)
    lengths = np.diff(samples.starts)
    vox_of = np.repeat(np.arange(len(lengths)), lengths)
    pair_keys = np.unique(vox_of * np.int64(t_count) + samples.triangle[samples.order])
    ijk = np.ascontiguousarray(voxel_ijk, np.int64)
    extra = _neighbour_pairs(pair_keys, np.int64(t_count), voxel_table(ijk), ijk, tri)
    extra = np.unique(extra, axis=0) if len(extra) else extra
    if len(extra) == 0:
        return samples
    cn = np.asarray(corner_normals, np.float64)[extra[:, 1]].sum(axis=1)
    cn /= np.maximum(np.linalg.norm(cn, axis=1, keepdims=True), 1e-300)
    s0 = len(samples.triangle)
    ids = np.arange(s0, s0 + len(extra))
    all_vox = np.concatenate([vox_of, extra[:, 0]])
    all_ids = np.concatenate([samples.order, ids])
    perm = np.argsort(all_vox, kind="stable")
    starts = np.searchsorted(all_vox[perm], np.arange(len(lengths) + 1)).astype(np.int64)
    return type(samples)(starts, all_ids[perm].astype(np.int64), np.concatenate([samples.triangle, extra[:, 1]]),
                         np.concatenate([samples.normal, cn.astype(np.float32)]),
                         np.concatenate([samples.area, np.zeros(len(extra))]),
                         np.concatenate([samples.centre, np.zeros(len(extra), bool)]),
                         np.concatenate([samples.share, np.zeros(len(extra))]))


def build_elements(triangles, samples, triangle_object, triangle_material, object_closed, voxel_ijk, emitting=None):
    """The surface elements of a voxelized scene.

    Parameters
    ----------
    triangles : (T, 3, 3) float64, grid coordinates
    samples : the voxelizer's ``VoxelSamples`` (``workers.voxelize.voxelize(..., with_samples=True)``)
    triangle_object, triangle_material : (T,) int32
    object_closed : (O,) bool, the object's mesh is closed (watertight): its
        pieces have one side, the one its faces point to
    voxel_ijk : (V, 3) int32, the voxels, in the order of ``samples.starts``
    emitting : (M,) bool, the materials that emit (their front sides are never
        hidden by a contact), or None

    Returns
    -------
    Elements, with voxels in the order given (sort the voxels into Morton
    order first).
    """
    tri = np.ascontiguousarray(triangles, np.float64)
    tobj = np.ascontiguousarray(triangle_object, np.int32)
    tmat = np.ascontiguousarray(triangle_material, np.int32)
    closed = np.asarray(object_closed, bool)
    order = samples.order
    tri_of = samples.triangle
    piece_of, p_vox, p_obj, p_mat, p_n, p_area, p_centre, p_share = _group(
        samples.starts, order, tobj[tri_of], tmat[tri_of], samples.normal, samples.area, samples.centre,
        samples.share, np.float64(PIECE_COS))
    # distinct triangles of each piece, for its anchor
    pt = np.unique(piece_of * np.int64(len(tri)) + tri_of[order])
    piece_tri = pt % len(tri)
    piece_start = np.searchsorted(pt // len(tri), np.arange(len(p_vox) + 1)).astype(np.int64)
    vijk = np.ascontiguousarray(voxel_ijk, np.int32)
    centroid, clipped = _anchors(tri, piece_start, piece_tri, p_vox, vijk, p_n)
    length = np.linalg.norm(p_n, axis=1, keepdims=True)
    unit = p_n / np.where(length > 0, length, 1.0)
    # pieces crossed by another surface of their voxel become one part on each side of it
    part, centroid, part_clip = _split(tri, piece_start, piece_tri, p_vox, vijk, unit, centroid, clipped)
    whole = np.bincount(part, weights=part_clip, minlength=len(p_vox))
    share = np.where(whole[part] > 0, part_clip / np.where(whole[part] > 0, whole[part], 1.0), 1.0)
    p_vox, p_obj, p_mat, unit, p_centre = p_vox[part], p_obj[part], p_mat[part], unit[part], p_centre[part]
    p_area = p_area[part] * share
    p_share = p_share[part] * share
    clipped = part_clip
    centroid = _clear_planes(centroid, unit, p_vox)
    anchor = np.rint((centroid - (voxel_ijk[p_vox] + 0.5)) * ANCHOR_SCALE)
    anchor = np.clip(anchor, -(ANCHOR_SCALE // 2 - 1), ANCHOR_SCALE // 2 - 1).astype(np.int32)

    # sides: both of an open surface's piece, the faces' own side of a closed mesh's
    two = ~closed[p_obj]
    piece = np.concatenate([np.arange(len(p_vox)), np.flatnonzero(two)])
    sign = np.concatenate([np.ones(len(p_vox)), -np.ones(int(two.sum()))])
    normal = (unit[piece] * sign[:, None]).astype(np.float32)
    # canonical order within a voxel, whatever the winding: by object, material, then the side's normal
    nkey = np.rint(normal.astype(np.float64) * 4096).astype(np.int64)
    perm = np.lexsort((nkey[:, 2], nkey[:, 1], nkey[:, 0], p_mat[piece], p_obj[piece], p_vox[piece]))
    piece, sign, normal = piece[perm], sign[perm], normal[perm]
    vox = p_vox[piece].astype(np.int32)
    first = np.searchsorted(vox, np.arange(len(voxel_ijk) + 1)).astype(np.int64)
    obj = p_obj[piece].astype(np.int32)
    proxy = _proxies(np.ascontiguousarray(voxel_ijk, np.int64), first, vox, normal, obj,
                     clipped[piece] >= TOUCH_AREA)
    mat = p_mat[piece].astype(np.int32)
    keep = (sign > 0) & (np.zeros(int(mat.max()) + 1 if len(mat) else 0, bool) if emitting is None
                         else np.asarray(emitting, bool))[mat]
    hidden = _contacts(np.ascontiguousarray(voxel_ijk, np.int64), first, vox, normal, centroid[piece], obj,
                       clipped[piece], keep, sign > 0)
    parts = np.diff(np.searchsorted(p_vox, np.arange(len(voxel_ijk) + 1)))[vox]
    return Elements(vox, np.ascontiguousarray(normal), mat, obj,
                    p_area[piece], clipped[piece], p_centre[piece], p_share[piece], sign > 0, np.ascontiguousarray(anchor[piece]),
                    np.ascontiguousarray(voxel_ijk, np.int32), first, proxy, hidden, parts.astype(np.int32))


# Two sides face each other in contact when their planes are within this (voxel) ...
CONTACT_GAP = 0.05
# ... and their normals within acos(0.9) = 25.8 degrees of opposite ...
CONTACT_COS = -0.9
# ... and their anchors within this (voxel) of each other along the plane.
CONTACT_SPREAD = 0.3


@kernel(inline="always")
def _apart(e, f, w, first, normal, centroid):
    # e and f on opposite sides of a surface of voxel w that crosses e's plane
    for g in range(first[w], first[w + 1]):
        cg = normal[g, 0] * normal[e, 0] + normal[g, 1] * normal[e, 1] + normal[g, 2] * normal[e, 2]
        if abs(cg) >= PIECE_COS:
            continue
        de = 0.0
        df = 0.0
        for k in range(3):
            de += (centroid[e, k] - centroid[g, k]) * normal[g, k]
            df += (centroid[f, k] - centroid[g, k]) * normal[g, k]
        if (de > 1e-3 and df < -1e-3) or (de < -1e-3 and df > 1e-3):
            return True
    return False


@kernel
def _contacts(voxel_ijk, first, vox, normal, centroid, surface, clipped, keep, front):
    """``(N,) bool``: the elements pressed against another surface.

    Element e is pressed against f, a side of another surface in its voxel
    or a neighbouring one (26-neighbours: a box's bottom and the floor's
    naive plane may fall in different voxel layers), when their planes
    coincide (within CONTACT_GAP), they face each other (normals within
    25.8 degrees of opposite), no surface crossing either voxel separates
    them (the parts of a floor beside and under a box are split by the box's
    side, ``_split``) and f's piece is at least half as large as e's: a box's
    bottom on the floor and the floor under it, a partition's edge against
    the room's wall, a light's back against its ceiling.  The other lies on
    e's front side or on its plane (a light 0.1 mm under its ceiling faces
    away from the ceiling's outer side), and their anchors lie within
    CONTACT_SPREAD of each other along the plane (two bands of a sphere meet
    side by side, they do not cover each other).  Such a side sees the other
    surface at distance 0: it traces no lines and gets no light.  ``keep``
    (N,) bool marks an emitter's front, which the back of a coincident open
    sheet (``front`` false) does not put out.  Grid coordinates, voxel^2.
    """
    n = normal.shape[0]
    out = np.zeros(n, np.bool_)
    table = voxel_table(voxel_ijk)
    for e in range(n):
        v = vox[e]
        for d0 in range(-1, 2):
            for d1 in range(-1, 2):
                for d2 in range(-1, 2):
                    if out[e]:
                        continue
                    w = find_voxel(table, voxel_ijk[v, 0] + d0, voxel_ijk[v, 1] + d1, voxel_ijk[v, 2] + d2)
                    if w < 0:
                        continue
                    for f in range(first[w], first[w + 1]):
                        if f == e or surface[f] == surface[e] or clipped[f] < 0.5 * clipped[e]:
                            continue
                        if keep[e] and not front[f]:
                            continue
                        cos = normal[e, 0] * normal[f, 0] + normal[e, 1] * normal[f, 1] + normal[e, 2] * normal[f, 2]
                        if cos > CONTACT_COS:
                            continue
                        gap = 0.0
                        ahead = 0.0
                        for k in range(3):
                            gap += (centroid[e, k] - centroid[f, k]) * normal[f, k]
                            ahead += (centroid[f, k] - centroid[e, k]) * normal[e, k]
                        if abs(gap) >= CONTACT_GAP or ahead < -1e-6:
                            continue
                        spread = 0.0
                        for k in range(3):
                            lat = (centroid[f, k] - centroid[e, k]) + gap * normal[f, k]
                            spread += lat * lat
                        if spread >= CONTACT_SPREAD * CONTACT_SPREAD:
                            continue
                        if _apart(e, f, v, first, normal, centroid) or _apart(e, f, w, first, normal, centroid):
                            continue
                        out[e] = True
                        break
    return out


@kernel
def _proxies(voxel_ijk, first, vox, normal, obj, real):
    """``(N,) int32``: each element itself, or for one whose piece only touches its cube, its stand-in.

    Such a piece is a triangle's corner or a strip along an edge of the
    cube (``real`` false: less than TOUCH_AREA inside), and its anchor lies
    on the cube's boundary, possibly outside the room it bounds.  It still
    blocks lines, so a room's corner voxel keeps both walls; but it traces
    none, and a line that meets it sees instead the element of its voxel or
    a neighbouring one (26-neighbours) of the same object whose normal is
    nearest (cosine above PIECE_COS), with a real piece.  Without one the
    element stands for itself.
    """
    n = vox.shape[0]
    out = np.arange(n).astype(np.int32)
    # Morton-sorted voxels are not sorted by key: look neighbours up in a sorted copy
    table = voxel_table(voxel_ijk)
    for e in range(n):
        if real[e]:
            continue
        v = vox[e]
        best = -1
        best_cos = PIECE_COS
        for d0 in range(-1, 2):
            for d1 in range(-1, 2):
                for d2 in range(-1, 2):
                    w = find_voxel(table, voxel_ijk[v, 0] + d0, voxel_ijk[v, 1] + d1, voxel_ijk[v, 2] + d2)
                    if w < 0:
                        continue
                    for f in range(first[w], first[w + 1]):
                        if f == e or not real[f] or obj[f] != obj[e]:
                            continue
                        cos = (normal[f, 0] * normal[e, 0] + normal[f, 1] * normal[e, 1]
                               + normal[f, 2] * normal[e, 2])
                        if cos > best_cos:
                            best_cos = cos
                            best = f
        if best >= 0:
            out[e] = best
    return out


@kernel
def _union_find(n, a, b):
    # connected components of n nodes joined by the pairs (a[i], b[i]); labels 0.. in first-seen order
    parent = np.arange(n)
    for i in range(a.shape[0]):
        x = a[i]
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        y = b[i]
        while parent[y] != y:
            parent[y] = parent[parent[y]]
            y = parent[y]
        if x != y:
            if x < y:
                parent[y] = x
            else:
                parent[x] = y
    label = np.full(n, -1, np.int64)
    count = 0
    for i in range(n):
        r = i
        while parent[r] != r:
            r = parent[r]
        if label[r] < 0:
            label[r] = count
            count += 1
        label[i] = label[r]
    return label, count


def surface_components(triangles):
    """The connected surfaces of a mesh, and which are closed.

    Parameters
    ----------
    triangles : (T, 3, 3) float64, corners (any units); corners with equal
        coordinates are one vertex

    Returns
    -------
    label : (T,) int64, the component of each triangle (triangles sharing an
        edge are connected), numbered in order of first triangle
    closed : (C,) bool, the component is a closed, consistently wound
        surface: each of its edges is used exactly twice, once in each
        direction.  Its faces' side is its only side (out of a solid, or into
        a room modelled as one closed shell); an open surface has two.
    """
    tri = np.asarray(triangles, np.float64)
    t_count = len(tri)
    if t_count == 0:
        return np.zeros(0, np.int64), np.zeros(0, bool)
    corners = tri.reshape(-1, 3) + 0.0  # -0.0 == 0.0
    _, vid = np.unique(corners, axis=0, return_inverse=True)
    vid = vid.reshape(t_count, 3)
    a = np.concatenate([vid[:, 0], vid[:, 1], vid[:, 2]])
    b = np.concatenate([vid[:, 1], vid[:, 2], vid[:, 0]])
    face = np.tile(np.arange(t_count), 3)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    key = lo * (int(vid.max()) + 1) + hi
    order = np.argsort(key, kind="stable")
    sk = key[order]
    same = sk[1:] == sk[:-1]
    label, count = _union_find(t_count, face[order][:-1][same], face[order][1:][same])
    # closed: every undirected edge twice, its two uses in opposite directions
    starts = np.flatnonzero(np.concatenate(([True], ~same)))
    uses = np.diff(np.append(starts, len(sk)))
    forward = (a < b)[order]
    fwd = np.add.reduceat(forward.astype(np.int64), starts)
    good_edge = (uses == 2) & (fwd == 1)
    edge_comp = label[face[order][starts]]
    closed = np.ones(count, bool)
    closed[edge_comp[~good_edge]] = False
    return label, closed
