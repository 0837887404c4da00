"""Where a voxel's reference is measured: points on the mesh near a voxel centre.

A voxel's B stands for the surface inside its cube, and for an edge or corner
voxel that is parts of two or three faces lit very differently (a block's lit
top and its dark side).  :func:`patch_points` spreads points over that surface;
:func:`project_to_surface` finds the one nearest surface point.  Both keep
each point's triangle face normal, along which the sensor looks.

Plain numpy; lengths are in world units (the scene's), ``h`` is the voxel size.
"""

from __future__ import annotations

import math

import numpy as np

# Nudge of a surface point towards its triangle's centroid (or off a
# sub-triangle's edges), in voxels: a sensor never sits exactly on an edge.
EDGE_NUDGE = 1e-3


def face_normals(triangles) -> np.ndarray:
    """Unit face normals ``(T, 3)`` of triangles ``(T, 3, 3)``, by the right-hand rule."""
    tri = np.asarray(triangles, np.float64)
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    return fn


def closest_on_triangles(p, a, b, c):
    """Closest points of ``p (n, 3)`` on the triangles with corners ``a, b, c (t, 3)``.

    Returns ``q (n, t, 3)``, the closest point of each triangle to each point,
    and ``d2 (n, t)``, its squared distance.
    """
    p = p[:, None, :]
    ab, ac = b - a, c - a
    nrm = np.cross(ab, ac)
    nrm = nrm / np.linalg.norm(nrm, axis=-1, keepdims=True)
    # projection onto the plane, inside test by barycentrics
    q = p - np.sum((p - a) * nrm, axis=-1, keepdims=True) * nrm
    v0, v1, v2 = ab, ac, q - a
    d00 = np.sum(v0 * v0, -1)
    d01 = np.sum(v0 * v1, -1)
    d11 = np.sum(v1 * v1, -1)
    d20 = np.sum(v2 * v0, -1)
    d21 = np.sum(v2 * v1, -1)
    den = d00 * d11 - d01 * d01
    bv = (d11 * d20 - d01 * d21) / den
    bw = (d00 * d21 - d01 * d20) / den
    inside = (bv >= 0) & (bw >= 0) & (bv + bw <= 1)
    best = q
    best_d = np.where(inside, np.sum((p - q) ** 2, -1), np.inf)
    # outside the triangle the closest point lies on one of its edges
    for u, v in ((a, b), (b, c), (c, a)):
        e = v - u
        t = np.clip(np.sum((p - u) * e, -1) / np.sum(e * e, -1), 0.0, 1.0)
        s = u + t[..., None] * e
        d = np.sum((p - s) ** 2, -1)
        take = d < best_d
        best = np.where(take[..., None], s, best)
        best_d = np.where(take, d, best_d)
    return best, best_d


def project_to_surface(points, normals, point_material, triangles, triangle_material, h, chunk=4096):
    """Move each point onto the mesh of its own material.

    Parameters
    ----------
    points, normals : (n, 3) float
        Voxel centres (world) and their unit normals.
    point_material : (n,) int
        Each point's material index.
    triangles : (T, 3, 3) float
        The mesh (world).
    triangle_material : (T,) int
        Each triangle's material index.
    h : float
        The voxel size (world); sets the nudge ``EDGE_NUDGE * h``.
    chunk : int
        Points per block of the all-pairs search (memory ``chunk * T``).

    Returns
    -------
    q : (n, 3) float64
        Surface points, nudged ``EDGE_NUDGE * h`` towards their triangle's centroid.
    face_normal : (n, 3) float64
        The face normal of each point's triangle.
    triangle : (n,) int64
        Index of that triangle.
    distance : (n,) float64
        From each point to its (un-nudged) surface point.

    Triangles whose face normal points away from the point's normal are used
    only when no other triangle of the material exists.
    """
    points = np.asarray(points, np.float64)
    normals = np.asarray(normals, np.float64)
    tri = np.asarray(triangles, np.float64)
    fn = face_normals(tri)
    n = len(points)
    q = np.empty((n, 3))
    which = np.full(n, -1, np.int64)
    dist = np.empty(n)
    for m in np.unique(point_material):
        tids = np.flatnonzero(triangle_material == m)
        if len(tids) == 0:
            raise ValueError(f"material {m} has voxels but no triangles")
        a, b, c = tri[tids, 0], tri[tids, 1], tri[tids, 2]
        rows = np.flatnonzero(point_material == m)
        for s in range(0, len(rows), chunk):
            r = rows[s : s + chunk]
            cand, d2 = closest_on_triangles(points[r], a, b, c)
            facing = normals[r] @ fn[tids].T > 0.0
            cost = np.where(facing, d2, d2 + 1e30)
            k = np.argmin(cost, axis=1)
            which[r] = tids[k]
            q[r] = cand[np.arange(len(r)), k]
            dist[r] = np.sqrt(d2[np.arange(len(r)), k])
    face = fn[which]
    centroid = tri[which].mean(axis=1)
    to_c = centroid - q
    q += EDGE_NUDGE * h * to_c / np.maximum(np.linalg.norm(to_c, axis=1, keepdims=True), 1e-300)
    return q, face, which, dist


def clip_to_box(poly, lo, hi):
    """The part of convex polygon ``poly`` (list of 3-tuples) inside the box ``[lo, hi]`` (Sutherland-Hodgman).

    Returns the clipped polygon as a list of 3-tuples, empty when less than a
    triangle is left.
    """
    for axis in range(3):
        for bound, keep_below in ((lo[axis], False), (hi[axis], True)):
            out = []
            n = len(poly)
            for i in range(n):
                a, b = poly[i], poly[(i + 1) % n]
                da = (bound - a[axis]) if keep_below else (a[axis] - bound)
                db = (bound - b[axis]) if keep_below else (b[axis] - bound)
                if da >= 0.0:
                    out.append(a)
                if (da >= 0.0) != (db >= 0.0):
                    t = da / (da - db)
                    out.append(tuple(a[k] + t * (b[k] - a[k]) for k in range(3)))
            poly = out
            if len(poly) < 3:
                return []
    return poly


def _pieces_in_cubes(points, point_material, tri, triangle_material, h, own_material):
    """Per point, the mesh inside its cube ``points[i] +- h/2``, fanned into sub-triangles.

    Returns a list of ``n`` lists of ``(area, a, b, c, triangle)``: a
    sub-triangle's area, its corners ``(3,)`` and the index of the triangle
    it is cut from.  With ``own_material`` only the triangles of the point's
    material count.
    """
    key = np.floor(points / h).astype(np.int64)
    index = {tuple(map(int, kk)): i for i, kk in enumerate(key)}
    pieces = [[] for _ in range(len(points))]
    for t in range(len(tri)):
        lo = np.floor((tri[t].min(axis=0) - 0.5 * h) / h).astype(np.int64)
        hi = np.floor((tri[t].max(axis=0) + 0.5 * h) / h).astype(np.int64)
        poly0 = [tuple(v) for v in tri[t].tolist()]
        for i0 in range(lo[0], hi[0] + 1):
            for i1 in range(lo[1], hi[1] + 1):
                for i2 in range(lo[2], hi[2] + 1):
                    v = index.get((i0, i1, i2))
                    if v is None or (own_material and point_material[v] != triangle_material[t]):
                        continue
                    c = points[v]
                    poly = clip_to_box(poly0, (c - 0.5 * h).tolist(), (c + 0.5 * h).tolist())
                    for j in range(1, len(poly) - 1):
                        a, b, cc = np.array(poly[0]), np.array(poly[j]), np.array(poly[j + 1])
                        area = 0.5 * float(np.linalg.norm(np.cross(b - a, cc - a)))
                        if area > 1e-12 * h * h:
                            pieces[v].append((area, a, b, cc, t))
    return pieces


def patch_points(points, point_material, triangles, triangle_material, h, k=4, seed=0, own_material=True):
    """``k`` points spread over the surface a voxel stands for: the mesh inside its cube.

    A voxel's B is the radiosity of its material's surface inside its cube:
    for an edge voxel parts of two faces.  So its reference is the mean of B
    over that patch, not B at one point.  Each triangle of the voxel's
    material (with ``own_material=False``, of every material: what a line
    that meets the voxel sees in reality, which mixes the colours of two
    walls at their seam) is clipped to the cube ``points[i] +- h/2``; the
    pieces are fanned into sub-triangles and ``k`` points are drawn
    stratified by area (stratum j of the cumulative area holds one uniform
    point), so the plain mean of the k values estimates the patch mean.

    Parameters
    ----------
    points : (n, 3) float
        Voxel centres (world).
    point_material : (n,) int
        Each voxel's material index.
    triangles : (T, 3, 3) float, triangle_material : (T,) int
        The mesh and its materials.
    h : float
        The voxel size (world).
    k : int
        Points per voxel.
    seed : int
        Seed of the draws.
    own_material : bool
        Only the voxel's own material's surface (True) or every material's.

    Returns
    -------
    q : (n, k, 3) float64
        The points.
    face : (n, k, 3) float64
        The face normal at each point.
    material : (n, k) int
        The material of each point's triangle.
    found : (n,) bool
        False where the cube holds no surface (those rows are left for the
        caller to fill).
    spread : (n,) float64
        The smallest cosine between a piece's normal and the largest piece's
        normal (1 on a flat face).
    """
    points = np.asarray(points, np.float64)
    tri = np.asarray(triangles, np.float64)
    fn = face_normals(tri)
    n = len(points)
    pieces = _pieces_in_cubes(points, point_material, tri, triangle_material, h, own_material)
    rng = np.random.default_rng(seed)
    q = np.zeros((n, k, 3))
    face = np.zeros((n, k, 3))
    mat = np.repeat(np.asarray(point_material)[:, None], k, axis=1)
    found = np.zeros(n, bool)
    spread = np.ones(n)
    for v in range(n):
        if not pieces[v]:
            continue
        found[v] = True
        areas = np.array([p[0] for p in pieces[v]])
        cdf = np.cumsum(areas) / areas.sum()
        big = fn[pieces[v][int(np.argmax(areas))][4]]
        spread[v] = min(float(fn[p[4]] @ big) for p in pieces[v])
        for j in range(k):
            u = (j + rng.random()) / k
            p = pieces[v][min(int(np.searchsorted(cdf, u)), len(cdf) - 1)]
            r1, r2 = rng.random(), rng.random()
            s1 = math.sqrt(r1)
            # uniform in the sub-triangle, kept off its edges by EDGE_NUDGE
            w = np.array([1.0 - s1, s1 * (1.0 - r2), s1 * r2])
            w = (1.0 - 3.0 * EDGE_NUDGE) * w + EDGE_NUDGE
            q[v, j] = w[0] * p[1] + w[1] * p[2] + w[2] * p[3]
            face[v, j] = fn[p[4]]
            mat[v, j] = triangle_material[p[4]]
    return q, face, mat, found, spread
