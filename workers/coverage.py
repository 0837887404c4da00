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

# Clipping a triangle by the six faces of a cube leaves at most 9 vertices.
_MAX_POLY = 12
# An emitter claims a rim voxel of another surface only when the voxel's
# normal is within acos(COPLANAR) = 25.8 degrees of the emitter's: the light
# in its ceiling, not a panel meeting a wall at an angle (the wall would lose
# its row of voxels along the seam).
COPLANAR = 0.9


@kernel
def clipped_area(tri, l0, l1, l2):
    """Area of triangle ``tri (3, 3)`` inside the cube ``[l, l + 1]^3`` (Sutherland-Hodgman), voxel^2."""
    poly = np.empty((_MAX_POLY, 3))
    tmp = np.empty((_MAX_POLY, 3))
    for i in range(3):
        for k in range(3):
            poly[i, k] = tri[i, k]
    n = 3
    lo = (np.float64(l0), np.float64(l1), np.float64(l2))
    for axis in range(3):
        for side in range(2):
            bound = lo[axis] + side
            m = 0
            for i in range(n):
                j = (i + 1) % n
                # signed distance inside the half-space: x >= lo on side 0, x <= lo + 1 on side 1
                da = poly[i, axis] - bound if side == 0 else bound - poly[i, axis]
                db = poly[j, axis] - bound if side == 0 else bound - poly[j, axis]
                if da >= 0.0:
                    for k in range(3):
                        tmp[m, k] = poly[i, k]
                    m += 1
                if (da >= 0.0) != (db >= 0.0):
                    t = da / (da - db)
                    for k in range(3):
                        tmp[m, k] = poly[i, k] + t * (poly[j, k] - poly[i, k])
                    m += 1
            for i in range(m):
                for k in range(3):
                    poly[i, k] = tmp[i, k]
            n = m
            if n < 3:
                return 0.0
    area = 0.0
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
        area += 0.5 * np.sqrt(cx * cx + cy * cy + cz * cz)
    return area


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
