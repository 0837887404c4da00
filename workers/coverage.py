"""Exact surface area of an open emitter inside the voxels along its outline.

The voxelizer decides coverage by pixel centres: a voxel on the outline of
an open surface emits fully when its pixel centre lies inside the surface
and not at all otherwise (half on the edge).  Over the whole outline that
rounds the emitter's area to whole pixels, an error of about half a voxel
times its perimeter: for the Cornell light (130 x 105 mm) between -2.4% and
+2.0% of its power at resolutions 128 to 176, and every surface it lights
moves with it.  So for the voxels an outline edge passes through, the
emitted fraction is the area of the emitter's triangles clipped to the
voxel's cube, over the area the voxel stands for (1 / max|n_i| voxel^2).
A rim voxel that a coplanar surface's pixel centres decided (the light's
rim in its ceiling) is claimed by the emitter: it holds part of the light.
Interior voxels keep their pixel-centre weights: there the naive plane
covers each column exactly once.

All coordinates are grid coordinates (voxel ``(i, j, k)`` is the unit cube
``[i, i+1) x [j, j+1) x [k, k+1)``), areas in voxel^2.
"""

import numpy as np

from workers.jit import kernel

# Clipping a triangle by the six faces of a cube and three planes leaves at most 12 vertices.
_MAX_POLY = 16
# An emitter claims a rim voxel of another surface only when the voxel's
# normal is within acos(COPLANAR) = 25.8 degrees of the emitter's: the light
# in its ceiling, not a panel meeting a wall at an angle (the wall would lose
# its row of voxels along the seam).
COPLANAR = 0.9


@kernel
def _clip_moments(tri, l0, l1, l2, planes, k):
    """Area and centroid of triangle ``tri (3, 3)`` inside the cube ``[l, l + 1]^3`` and the half-spaces
    ``planes[:k]`` (rows ``(nx, ny, nz, d)``: keep ``n . x >= d``): ``(a, cx, cy, cz)``.

    Sutherland-Hodgman against the cube's six faces and the planes, then a
    fan; ``a`` in voxel^2, the centroid in grid coordinates (the cube's
    centre where ``a`` is 0).
    """
    poly = np.empty((_MAX_POLY, 3))
    tmp = np.empty((_MAX_POLY, 3))
    for i in range(3):
        for j in range(3):
            poly[i, j] = tri[i, j]
    n = 3
    lo = (np.float64(l0), np.float64(l1), np.float64(l2))
    for cut in range(6 + k):
        m = 0
        for i in range(n):
            j = (i + 1) % n
            # signed distances inside the half-space
            if cut < 6:
                axis = cut // 2
                bound = lo[axis] + (cut % 2)
                da = poly[i, axis] - bound if cut % 2 == 0 else bound - poly[i, axis]
                db = poly[j, axis] - bound if cut % 2 == 0 else bound - poly[j, axis]
            else:
                c = cut - 6
                da = poly[i, 0] * planes[c, 0] + poly[i, 1] * planes[c, 1] + poly[i, 2] * planes[c, 2] - planes[c, 3]
                db = poly[j, 0] * planes[c, 0] + poly[j, 1] * planes[c, 1] + poly[j, 2] * planes[c, 2] - planes[c, 3]
            if da >= 0.0:
                for q in range(3):
                    tmp[m, q] = poly[i, q]
                m += 1
            if (da >= 0.0) != (db >= 0.0) and m < _MAX_POLY:
                t = da / (da - db)
                for q in range(3):
                    tmp[m, q] = poly[i, q] + t * (poly[j, q] - poly[i, q])
                m += 1
        for i in range(m):
            for q in range(3):
                poly[i, q] = tmp[i, q]
        n = m
        if n < 3:
            return 0.0, lo[0] + 0.5, lo[1] + 0.5, lo[2] + 0.5
    area = 0.0
    sx = 0.0
    sy = 0.0
    sz = 0.0
    for i in range(1, n - 1):
        ax = poly[i, 0] - poly[0, 0]
        ay = poly[i, 1] - poly[0, 1]
        az = poly[i, 2] - poly[0, 2]
        bx = poly[i + 1, 0] - poly[0, 0]
        by = poly[i + 1, 1] - poly[0, 1]
        bz = poly[i + 1, 2] - poly[0, 2]
        cx = ay * bz - az * by
        cy = az * bx - ax * bz
        cz = ax * by - ay * bx
        a = 0.5 * np.sqrt(cx * cx + cy * cy + cz * cz)
        area += a
        sx += a * (poly[0, 0] + poly[i, 0] + poly[i + 1, 0]) / 3.0
        sy += a * (poly[0, 1] + poly[i, 1] + poly[i + 1, 1]) / 3.0
        sz += a * (poly[0, 2] + poly[i, 2] + poly[i + 1, 2]) / 3.0
    if area <= 0.0:
        return 0.0, lo[0] + 0.5, lo[1] + 0.5, lo[2] + 0.5
    return area, sx / area, sy / area, sz / area


@kernel
def clipped_moments(tri, l0, l1, l2):
    """Area and centroid of triangle ``tri (3, 3)`` inside the cube ``[l, l + 1]^3``: ``(a, cx, cy, cz)`` (voxel^2, grid)."""
    return _clip_moments(tri, l0, l1, l2, np.zeros((1, 4)), 0)


@kernel
def clipped_area(tri, l0, l1, l2):
    """Area of triangle ``tri (3, 3)`` inside the cube ``[l, l + 1]^3`` (Sutherland-Hodgman), voxel^2."""
    return _clip_moments(tri, l0, l1, l2, np.zeros((1, 4)), 0)[0]


@kernel
def _segment_meets_cube(a, b, l0, l1, l2):
    """Whether segment ``a b`` touches the closed cube ``[l, l + 1]^3`` (Liang-Barsky)."""
    t0 = 0.0
    t1 = 1.0
    lo = (np.float64(l0), np.float64(l1), np.float64(l2))
    for k in range(3):
        d = b[k] - a[k]
        if d == 0.0:
            if a[k] < lo[k] or a[k] > lo[k] + 1.0:
                return False
            continue
        s0 = (lo[k] - a[k]) / d
        s1 = (lo[k] + 1.0 - a[k]) / d
        if s0 > s1:
            s0, s1 = s1, s0
        t0 = max(t0, s0)
        t1 = min(t1, s1)
        if t0 > t1:
            return False
    return True


@kernel
def _find(sorted_keys, order, key):
    i = np.searchsorted(sorted_keys, key)
    if i < sorted_keys.shape[0] and sorted_keys[i] == key:
        return order[i]
    return -1


@kernel
def outline_coverage(tri, outline, ijk, normal, own, free, dims):
    """Rim voxels of one emitting surface, the voxels it claims, and its exact area in each.

    Parameters
    ----------
    tri : (T, 3, 3) float64, the emitter's triangles in grid coordinates
    outline : (T, 3) bool, edge ``e`` (vertex e to e + 1) of triangle t is on
        the outline (no other triangle of any material has it)
    ijk : (N, 3) int32, all voxels; normal : (N, 3) float32 their normals
    own : (N,) bool, the emitter's voxels
    free : (N,) bool, voxels it may claim (those of non-emitting materials)
    dims : (3,) int64 grid shape

    Returns
    -------
    rim : (N,) bool, an outline edge touches the voxel's cube, and the voxel
        is the emitter's or claimed by it
    claimed : (N,) bool, rim voxels of another (non-emitting) material whose
        normal is within acos(COPLANAR) of the edge's triangle: the light's rim
        in a ceiling, where the ceiling's pixel centres decided the voxel
    area : (N,) float64, voxel^2 of the emitter's triangles inside the cube
        (rim voxels only, else 0)

    Cost: the voxels of each triangle's bounding box are looked up (binary
    search), so a large triangle tilted against all three axes costs the
    volume of its box.
    """
    n = ijk.shape[0]
    s1 = dims[1] * dims[2]
    s2 = dims[2]
    key = np.empty(n, np.int64)
    for v in range(n):
        key[v] = ijk[v, 0] * s1 + ijk[v, 1] * s2 + ijk[v, 2]
    order = np.argsort(key)
    sorted_keys = key[order]
    rim = np.zeros(n, np.bool_)
    claimed = np.zeros(n, np.bool_)
    for t in range(tri.shape[0]):
        fx = (tri[t, 1, 1] - tri[t, 0, 1]) * (tri[t, 2, 2] - tri[t, 0, 2]) - (tri[t, 1, 2] - tri[t, 0, 2]) * (tri[t, 2, 1] - tri[t, 0, 1])
        fy = (tri[t, 1, 2] - tri[t, 0, 2]) * (tri[t, 2, 0] - tri[t, 0, 0]) - (tri[t, 1, 0] - tri[t, 0, 0]) * (tri[t, 2, 2] - tri[t, 0, 2])
        fz = (tri[t, 1, 0] - tri[t, 0, 0]) * (tri[t, 2, 1] - tri[t, 0, 1]) - (tri[t, 1, 1] - tri[t, 0, 1]) * (tri[t, 2, 0] - tri[t, 0, 0])
        fl = np.sqrt(fx * fx + fy * fy + fz * fz)
        for e in range(3):
            if not outline[t, e]:
                continue
            a = tri[t, e]
            b = tri[t, (e + 1) % 3]
            lo = np.floor(np.minimum(a, b)).astype(np.int64)
            hi = np.floor(np.maximum(a, b)).astype(np.int64)
            for i0 in range(max(lo[0] - 1, 0), min(hi[0] + 1, dims[0] - 1) + 1):
                for i1 in range(max(lo[1] - 1, 0), min(hi[1] + 1, dims[1] - 1) + 1):
                    for i2 in range(max(lo[2] - 1, 0), min(hi[2] + 1, dims[2] - 1) + 1):
                        v = _find(sorted_keys, order, i0 * s1 + i1 * s2 + i2)
                        if v < 0 or rim[v] or not (own[v] or free[v]):
                            continue
                        if not _segment_meets_cube(a, b, i0, i1, i2):
                            continue
                        if own[v]:
                            rim[v] = True
                        elif fl > 0.0 and (normal[v, 0] * fx + normal[v, 1] * fy + normal[v, 2] * fz) > COPLANAR * fl:
                            rim[v] = True
                            claimed[v] = True
    area = np.zeros(n)
    for t in range(tri.shape[0]):
        lo = np.floor(np.minimum(np.minimum(tri[t, 0], tri[t, 1]), tri[t, 2])).astype(np.int64)
        hi = np.floor(np.maximum(np.maximum(tri[t, 0], tri[t, 1]), tri[t, 2])).astype(np.int64)
        for i0 in range(max(lo[0], 0), min(hi[0], dims[0] - 1) + 1):
            for i1 in range(max(lo[1], 0), min(hi[1], dims[1] - 1) + 1):
                for i2 in range(max(lo[2], 0), min(hi[2], dims[2] - 1) + 1):
                    v = _find(sorted_keys, order, i0 * s1 + i1 * s2 + i2)
                    if v >= 0 and rim[v]:
                        area[v] += clipped_area(tri[t], i0, i1, i2)
    return rim, claimed, area


@kernel
def crease_normals(tri, ijk, select, dims):
    """Area-weighted mean face normal of the surfaces inside each selected voxel's cube.

    Every triangle counts, whatever its material: the normal decides the
    voxel's hemisphere and its tangent-plane tests, so it must see every
    surface the cube holds (``workers.emission.crease_voxel_normals``).

    The voxelizer blends the faces that meet in a voxel in the proportion of
    their pixel-centre samples (or of their edge samples, when no pixel
    centre falls in the voxel).  At a block's edge that is not the proportion
    of surface the cube holds: a voxel on the top edge whose cube holds 0.006
    voxel^2 of the top and 0.193 of the side got a normal halfway up and the
    top's light (B 2.19 against Mitsuba's 0.43 for that patch).  Here each
    selected voxel's normal is the sum of ``area(t inside cube) * n_t`` over the
    triangles t, normalised.

    One normal is still one hemisphere for two faces.  Where one face is lit
    and the other faces away from the light, the mean normal sees less of it
    than the mean of the two faces does (``max(0, mean n . l) <= mean max(0,
    n . l)``): on the default Cornell job (160/30) the edge and corner voxels'
    B is 10% low in sum against Mitsuba's patch means (``python -m
    bench.mitsuba_reference JOBDIR`` prints the ratio, 0.904; their RMSE 40%).
    Several rows per crease voxel, one per face, would remove that.

    Parameters
    ----------
    tri : (T, 3, 3) float64 triangles, grid coordinates
    ijk : (N, 3) int32
    select : (N,) bool, the voxels to compute (crease voxels)
    dims : (3,) int64 grid shape

    Returns
    -------
    normal_sum : (N, 3) float64, voxel^2 (zero where not selected)
    area : (N,) float64, voxel^2 of surface inside its cube

    Cost: for each triangle, the columns of its dominant projection and the
    one to three voxels the plane crosses in each, one binary search each:
    about three lookups per voxel of surface.
    """
    n = ijk.shape[0]
    s1 = dims[1] * dims[2]
    s2 = dims[2]
    count = 0
    for v in range(n):
        if select[v]:
            count += 1
    key = np.empty(count, np.int64)
    ids = np.empty(count, np.int64)
    c = 0
    for v in range(n):
        if select[v]:
            key[c] = ijk[v, 0] * s1 + ijk[v, 1] * s2 + ijk[v, 2]
            ids[c] = v
            c += 1
    order = np.argsort(key)
    sorted_keys = key[order]
    sorted_ids = ids[order]
    normal_sum = np.zeros((n, 3))
    area = np.zeros(n)
    if count == 0:
        return normal_sum, area
    stride = np.array([s1, s2, np.int64(1)])
    cell = np.empty(3, np.int64)
    for t in range(tri.shape[0]):
        p = tri[t]
        f = np.array([
            (p[1, 1] - p[0, 1]) * (p[2, 2] - p[0, 2]) - (p[1, 2] - p[0, 2]) * (p[2, 1] - p[0, 1]),
            (p[1, 2] - p[0, 2]) * (p[2, 0] - p[0, 0]) - (p[1, 0] - p[0, 0]) * (p[2, 2] - p[0, 2]),
            (p[1, 0] - p[0, 0]) * (p[2, 1] - p[0, 1]) - (p[1, 1] - p[0, 1]) * (p[2, 0] - p[0, 0]),
        ])
        fl = np.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
        if fl < 1e-12:
            continue  # degenerate: no area
        d = 0
        for a in range(1, 3):
            if abs(f[a]) > abs(f[d]):
                d = a
        ua = (d + 1) % 3
        wa = (d + 2) % 3
        lo = np.empty(3, np.int64)
        hi = np.empty(3, np.int64)
        for a in range(3):
            lo[a] = max(np.int64(np.floor(min(p[0, a], p[1, a], p[2, a]))), 0)
            hi[a] = min(np.int64(np.floor(max(p[0, a], p[1, a], p[2, a]))), dims[a] - 1)
        dmin = min(p[0, d], p[1, d], p[2, d])
        dmax = max(p[0, d], p[1, d], p[2, d])
        for u in range(lo[ua], hi[ua] + 1):
            for w in range(lo[wa], hi[wa] + 1):
                # the plane's height over the column's four corners, within the triangle's extent
                h_lo = np.inf
                h_hi = -np.inf
                for cu in range(2):
                    for cw in range(2):
                        h = p[0, d] - (f[ua] * (u + cu - p[0, ua]) + f[wa] * (w + cw - p[0, wa])) / f[d]
                        h_lo = min(h_lo, h)
                        h_hi = max(h_hi, h)
                k_lo = max(np.int64(np.floor(max(h_lo, dmin))), lo[d])
                k_hi = min(np.int64(np.floor(min(h_hi, dmax))), hi[d])
                for k in range(k_lo, k_hi + 1):
                    v = _find(sorted_keys, sorted_ids, k * stride[d] + u * stride[ua] + w * stride[wa])
                    if v < 0:
                        continue
                    cell[d] = k
                    cell[ua] = u
                    cell[wa] = w
                    a_in = clipped_area(p, cell[0], cell[1], cell[2])
                    if a_in > 0.0:
                        area[v] += a_in
                        for a in range(3):
                            normal_sum[v, a] += a_in * f[a] / fl
    return normal_sum, area
