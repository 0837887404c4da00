"""Final gather for display: cast camera rays through the octree and shade the hit voxels.

Rays are walked in grid coordinates (``(world - origin) / h``, voxel ``(i, j, k)``
is the cube ``[i, i+1) x [j, j+1) x [k, k+1)``) with a float 3-D DDA
(Amanatides & Woo) that, like the discrete line walk of the paper (section
4.1), leaves a whole complement leaf of the octree in one step instead of
visiting its voxels one by one.

Tie-breaking is defined so that the leaf walk visits *exactly* the voxels a
plain voxel-by-voxel DDA visits:

* the time at which a ray crosses the plane ``x_a = b`` is always computed as
  ``(b - o_a) / d_a`` (never accumulated), so it is a monotone function of
  ``b`` and two walks compare the very same doubles;
* when several planes are crossed at the same time, the lowest axis
  (x, then y, then z) steps first.

A plain DDA crosses the boundary planes in increasing order of the key
``(time, axis)``.  Leaving a leaf through axis ``a`` at time ``t`` therefore puts
every other axis ``b`` past exactly those of its planes whose key is below
``(t, a)``; :func:`_advance_axis` finds that position from a floor estimate and
corrects it with the same comparison, so rounding in the estimate cannot make
the two walks disagree.
"""

import math

import numpy as np
from numba import prange

from workers.bundles import Octree, Shading
from workers.elements import ANCHOR_SCALE
from workers.jit import kernel
from workers.octree import EMPTY, locate
from workers.sky import sky_at, sky_rows

# Radius of the tent filter of the shading, in voxels: wide enough that the
# 3x3x3 neighbourhood of a wall voxel blends into its neighbours (no blocks),
# small enough that it never reaches beyond that neighbourhood.
TENT_RADIUS = 1.5
# Rays per parallel work item: amortises the scratch allocation and keeps
# neighbouring pixels (coherent rays, same octree paths) on one thread.
_CHUNK = 64
# Exponent of the normal-agreement weight max(0, n_hit . n_nb)^NORMAL_POWER:
# 1 on a flat wall, 0 across a right-angle corner, so corners stay crisp.
NORMAL_POWER = 4


def _normalize(v):
    v = np.asarray(v, np.float64)
    n = np.linalg.norm(v)
    if not n > 0.0:
        raise ValueError(f"cannot normalize a zero vector {v}")
    return v / n


def camera_rays(position, look_at, up, fov_deg, width, height):
    """Pinhole camera rays through the pixel centres.

    Parameters
    ----------
    position, look_at, up : (3,) world coordinates / vector.
    fov_deg : float
        Vertical field of view, in degrees (full angle, top edge to bottom edge).
    width, height : int
        Image size in pixels.

    Returns
    -------
    origin : (3,) float64
        World position of the eye (shared by all rays).
    dirs : (height, width, 3) float64
        Unit world directions; row 0 is the top of the image, column 0 its left.

    Notes
    -----
    ``right = normalize(cross(forward, up))``: a right-handed world seen from a
    camera looking along +z with +y up shows +x on the *left* (the standard
    Cornell box view, red wall at x = 555 on the left).
    """
    position = np.asarray(position, np.float64)
    forward = _normalize(np.asarray(look_at, np.float64) - position)
    right = np.cross(forward, np.asarray(up, np.float64))
    if not np.linalg.norm(right) > 1e-12:
        raise ValueError("camera up vector is parallel to the viewing direction")
    right = _normalize(right)
    true_up = np.cross(right, forward)  # unit: right and forward are orthonormal
    half = math.tan(math.radians(float(fov_deg)) / 2.0)
    aspect = width / height
    # screen coordinates of the pixel centres on the image plane at distance 1
    u = (2.0 * (np.arange(width) + 0.5) / width - 1.0) * half * aspect
    v = (1.0 - 2.0 * (np.arange(height) + 0.5) / height) * half
    dirs = (
        forward[None, None, :]
        + u[None, :, None] * right[None, None, :]
        + v[:, None, None] * true_up[None, None, :]
    )
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    return position.copy(), dirs


@kernel(inline="always")
def _crossed(o, d, b, x, t, a):
    # Does the ray cross the plane coordinate_b = x strictly before the
    # event (t, a), in the (time, axis) order of a plain DDA?
    tb = (x - o[b]) / d[b]
    return tb < t or (tb == t and b < a)


@kernel(inline="always")
def _advance_axis(o, d, b, c, lo, hi, t, a):
    # New cell index along axis b (currently c, staying inside [lo, hi]) once
    # the ray reaches the event (t, a): estimate by floor, then correct.
    g = math.floor(o[b] + t * d[b])
    if d[b] > 0.0:
        g = min(max(g, c), hi)
        while g > c and not _crossed(o, d, b, float(g), t, a):
            g -= 1
        while g < hi and _crossed(o, d, b, float(g + 1), t, a):
            g += 1
    else:
        g = min(max(g, lo), c)
        while g < c and not _crossed(o, d, b, float(g + 1), t, a):
            g += 1
        while g > lo and _crossed(o, d, b, float(g), t, a):
            g -= 1
    return g


@kernel
def _cast(octree, o, d, cell):
    """Walk one ray (grid coordinates) to its first voxel.

    ``octree`` the Octree (``workers.bundles``), ``o (3,)`` origin, ``d (3,)``
    direction (any length > 0); ``cell (3,) int64`` receives the hit voxel's
    coordinates.  Returns ``(voxel id or EMPTY, t of the entry point into the
    hit voxel)``.
    """
    children, depth, dims = octree
    # slab test against the grid box [0, dims]
    tmin = 0.0
    tmax = np.inf
    for a in range(3):
        if d[a] != 0.0:
            t0 = (0.0 - o[a]) / d[a]
            t1 = (dims[a] - o[a]) / d[a]
            if t0 > t1:
                t0, t1 = t1, t0
            tmin = max(tmin, t0)
            tmax = min(tmax, t1)
        elif o[a] < 0.0 or o[a] >= dims[a]:
            return EMPTY, 0.0
    if tmin > tmax:
        return EMPTY, 0.0
    for a in range(3):
        # clamp: the entry point lies on the box face, floor may round out
        cell[a] = min(max(math.floor(o[a] + tmin * d[a]), 0), dims[a] - 1)
    t = tmin
    while True:
        leaf, lx, ly, lz, size = locate(children, depth, cell[0], cell[1], cell[2])
        if leaf != EMPTY:
            return leaf, t
        # exit the whole complement leaf: first face (by (time, axis)) crossed
        a_exit = -1
        t_exit = np.inf
        for a in range(3):
            if d[a] == 0.0:
                continue
            # the leaf may reach past the grid (dims < 2**depth): clip it to
            # the box so the walk leaves the grid exactly where a plain DDA does
            lo = lx if a == 0 else (ly if a == 1 else lz)
            bound = min(lo + size, dims[a]) if d[a] > 0.0 else lo
            ta = (bound - o[a]) / d[a]
            if ta < t_exit:
                t_exit = ta
                a_exit = a
        if a_exit < 0:  # zero direction: the ray goes nowhere
            return EMPTY, 0.0
        for b in range(3):
            if b == a_exit or d[b] == 0.0:
                continue
            lo = lx if b == 0 else (ly if b == 1 else lz)
            hi = min(lo + size, dims[b]) - 1
            cell[b] = _advance_axis(o, d, b, cell[b], lo, hi, t_exit, a_exit)
        lo = lx if a_exit == 0 else (ly if a_exit == 1 else lz)
        cell[a_exit] = min(lo + size, dims[a_exit]) if d[a_exit] > 0.0 else lo - 1
        if cell[a_exit] < 0 or cell[a_exit] >= dims[a_exit]:
            return EMPTY, 0.0
        t = max(t, t_exit)


@kernel(parallel=True)
def _hit_ids_kernel(octree, o, dirs):
    n = dirs.shape[0]
    out = np.empty(n, np.int32)
    for chunk in prange((n + _CHUNK - 1) // _CHUNK):
        cell = np.empty(3, np.int64)  # one scratch per chunk, not a heap allocation per ray
        for p in range(chunk * _CHUNK, min(n, (chunk + 1) * _CHUNK)):
            leaf, _ = _cast(octree, o, dirs[p], cell)
            out[p] = leaf
    return out


@kernel(inline="always")
def _facing(first, count, normals, anchor, cell, o, d):
    """The element of the hit voxel (elements ``first .. first + count[first] - 1``) that the ray sees.

    The first along the ray of those that face it with the ray's origin in
    front of their plane (as a visibility line meets an element,
    ``workers.element_lines``); else the one that faces it most squarely.
    Anchors are in 1/ANCHOR_SCALE voxel from the centre of ``cell``.
    """
    best = _front_facing(first, count, normals, anchor, cell, o, d)
    if best >= 0:
        return best
    square = first
    square_dot = np.inf
    for f in range(first, first + count[first]):
        dn = d[0] * normals[f, 0] + d[1] * normals[f, 1] + d[2] * normals[f, 2]
        if dn < square_dot:
            square_dot = dn
            square = f
    return square


@kernel(inline="always")
def _anchor_point(cell, anchor, f):
    # element f's anchor in grid coordinates: 1/ANCHOR_SCALE voxel from the centre of its voxel ``cell``
    return (cell[0] + 0.5 + anchor[f, 0] / ANCHOR_SCALE, cell[1] + 0.5 + anchor[f, 1] / ANCHOR_SCALE,
            cell[2] + 0.5 + anchor[f, 2] / ANCHOR_SCALE)


@kernel(inline="always")
def _front_facing(first, count, normals, anchor, cell, o, d):
    # the first along the ray of the voxel's elements that face it with the
    # ray's origin o in front of their plane; -1 if none does
    best = -1
    best_t = 0.0
    for f in range(first, first + count[first]):
        dn = d[0] * normals[f, 0] + d[1] * normals[f, 1] + d[2] * normals[f, 2]
        if dn >= 0.0:
            continue
        a0, a1, a2 = _anchor_point(cell, anchor, f)
        if (o[0] - a0) * normals[f, 0] + (o[1] - a1) * normals[f, 1] + (o[2] - a2) * normals[f, 2] <= 0.0:
            continue
        t = d[0] * a0 + d[1] * a1 + d[2] * a2
        if best < 0 or t < best_t:
            best = f
            best_t = t
    return best


@kernel
def _shade(octree, o, d, shading, cell, out):
    """Cast one ray and write its filtered radiance (``shading``: a Shading) into ``out (3,)``."""
    children, depth, dims = octree
    radiance, normals, background, radius, power, count, anchor = shading
    first, t = _cast(octree, o, d, cell)
    if first == EMPTY:
        out[0], out[1], out[2] = sky_at(background, d[0], d[1], d[2])
        return
    leaf = _facing(first, count, normals, anchor, cell, o, d)
    px = o[0] + t * d[0]
    py = o[1] + t * d[1]
    pz = o[2] + t * d[2]
    n0 = normals[leaf, 0]
    n1 = normals[leaf, 1]
    n2 = normals[leaf, 2]
    acc0 = 0.0
    acc1 = 0.0
    acc2 = 0.0
    wsum = 0.0
    # filtered radiance: neighbours on the same flat surface (normals agree)
    # near the hit point; the hit voxel itself always has weight
    # >= 1 - (sqrt(3)/2)/1.5 > 0 since p lies on its boundary.
    for di in range(-1, 2):
        x = cell[0] + di
        if x < 0 or x >= dims[0]:
            continue
        for dj in range(-1, 2):
            y = cell[1] + dj
            if y < 0 or y >= dims[1]:
                continue
            for dk in range(-1, 2):
                z = cell[2] + dk
                if z < 0 or z >= dims[2]:
                    continue
                q0, _, _, _, _ = locate(children, depth, x, y, z)
                if q0 == EMPTY:
                    continue
                ex = px - (x + 0.5)
                ey = py - (y + 0.5)
                ez = pz - (z + 0.5)
                tent = 1.0 - math.sqrt(ex * ex + ey * ey + ez * ez) / radius
                if tent <= 0.0:
                    continue
                # each element of the voxel on the hit's side of the surface
                for q in range(q0, q0 + count[q0]):
                    cosn = n0 * normals[q, 0] + n1 * normals[q, 1] + n2 * normals[q, 2]
                    if cosn <= 0.0:
                        continue
                    w = cosn**power * tent
                    acc0 += w * radiance[q, 0]
                    acc1 += w * radiance[q, 1]
                    acc2 += w * radiance[q, 2]
                    wsum += w
    if wsum > 0.0:
        out[0] = acc0 / wsum
        out[1] = acc1 / wsum
        out[2] = acc2 / wsum
    else:  # degenerate (zero) normal: no filter possible
        for c in range(3):
            out[c] = radiance[leaf, c]


@kernel(parallel=True)
def _render_kernel(octree, o, dirs, shading):
    n = dirs.shape[0]
    out = np.empty((n, 3), np.float32)
    for chunk in prange((n + _CHUNK - 1) // _CHUNK):
        cell = np.empty(3, np.int64)
        for p in range(chunk * _CHUNK, min(n, (chunk + 1) * _CHUNK)):
            _shade(octree, o, dirs[p], shading, cell, out[p])
    return out


def _prepare(octree, origin, h, ray_origin, ray_dirs):
    # world -> grid coordinates; the scale is isotropic, so directions keep
    # their value and t measures distance in voxels.
    children, depth, dims = octree
    dims = np.asarray(dims, np.int64).reshape(3)
    if np.any(dims > (1 << int(depth))):
        raise ValueError(f"grid dims {dims} exceed the octree cube side {1 << int(depth)}")
    o = (np.asarray(ray_origin, np.float64).reshape(3) - np.asarray(origin, np.float64)) / float(h)
    dirs = np.asarray(ray_dirs, np.float64)
    shape = dirs.shape[:-1]
    flat = np.ascontiguousarray(dirs.reshape(-1, 3))
    if not (np.all(np.isfinite(o)) and np.all(np.isfinite(flat))):
        raise ValueError("ray origin and directions must be finite")
    return Octree(np.ascontiguousarray(children, np.int32), np.int64(depth), dims), o, flat, shape


@kernel(parallel=True)
def _element_ids_kernel(octree, o, dirs, count, normals, anchor):
    n = dirs.shape[0]
    out = np.empty(n, np.int32)
    for chunk in prange((n + _CHUNK - 1) // _CHUNK):
        cell = np.empty(3, np.int64)
        for p in range(chunk * _CHUNK, min(n, (chunk + 1) * _CHUNK)):
            first, _ = _cast(octree, o, dirs[p], cell)
            out[p] = EMPTY if first == EMPTY else _facing(first, count, normals, anchor, cell, o, dirs[p])
    return out


def element_ids(children, depth, dims, origin, h, ray_origin, ray_dirs, count, normals, anchor):
    """The surface element each ray sees: of its voxel's, the one :func:`render` shades.

    As :func:`hit_ids`, with the elements' ``count (N,) int32``, ``normals
    (N, 3)`` and ``anchor (N, 3) int32`` (``pipeline.schema.ELEMENTS_COUNT``,
    ``VOXELS_NORMAL``, ``ELEMENTS_ANCHOR``).  Returns ``(H, W) int32``
    element ids, ``EMPTY`` where the ray leaves the grid.
    """
    octree, o, flat, shape = _prepare(Octree(children, depth, dims), origin, h, ray_origin, ray_dirs)
    ids = _element_ids_kernel(octree, o, flat, np.ascontiguousarray(count, np.int32),
                              np.ascontiguousarray(normals, np.float32), np.ascontiguousarray(anchor, np.int32))
    return ids.reshape(shape)


def hit_ids(children, depth, dims, origin, h, ray_origin, ray_dirs):
    """First voxel hit by each ray.

    Parameters
    ----------
    children : (M, 8) int32 octree node table; depth : int, root side ``2**depth``.
    dims : (3,) grid shape in voxels.
    origin : (3,) world position of the grid corner; h : voxel edge (world units).
    ray_origin : (3,) world; ray_dirs : (H, W, 3) world directions (nonzero).

    Returns
    -------
    (H, W) int32 voxel id, or -1 (``EMPTY``) where the ray leaves the grid.
    """
    octree, o, flat, shape = _prepare(Octree(children, depth, dims), origin, h, ray_origin, ray_dirs)
    return _hit_ids_kernel(octree, o, flat).reshape(shape)


def render(octree, origin, h, radiance, normals, ray_origin, ray_dirs, background=(0, 0, 0), count=None, anchor=None):
    """Render the voxel radiance seen by camera rays.

    Parameters
    ----------
    octree : Octree (``workers.bundles``): children (M, 8) int32 node table,
        depth int (root side ``2**depth``), dims (3,) grid shape in voxels.
    origin : (3,) world position of the grid corner; h : voxel edge (world units).
    radiance : (N, 3) float32
        Per-voxel outgoing radiance, W/(m^2 sr) (the pipeline passes B / pi).
    normals : (N, 3) float32
        Unit voxel normals (their sign only matters relative to neighbours).
    ray_origin : (3,) world; ray_dirs : (H, W, 3) world directions (nonzero).
    background : (3,) radiance of rays that leave the grid, or a ``workers.sky.Sky`` (in radiance) that
        depends on the ray's direction.
    count, anchor : (N,) int32, (N, 3) int32, the surface elements of each
        voxel (``pipeline.schema.ELEMENTS_COUNT``, ``ELEMENTS_ANCHOR``): a ray
        sees the element of its voxel that faces it.  None: one element a voxel.

    Returns
    -------
    (H, W, 3) float32 linear radiance.  At the entry point ``p`` of the ray into
    the hit voxel it is the average of the radiance of the voxels of the 3x3x3
    neighbourhood, weighted by ``max(0, n_hit . n_nb)**4 * tent(|p - centre_nb|)``
    (tent radius 1.5 voxels): smooth along a flat wall, sharp across a corner.
    """
    octree, o, flat, shape = _prepare(octree, origin, h, ray_origin, ray_dirs)
    rad = np.ascontiguousarray(radiance, np.float32)
    nrm = np.ascontiguousarray(normals, np.float32)
    if rad.ndim != 2 or rad.shape[1] != 3 or nrm.shape != rad.shape:
        raise ValueError(f"radiance {rad.shape} and normals {nrm.shape} must both be (N, 3)")
    bg = sky_rows(background)
    n = len(rad)
    count = np.ones(n, np.int32) if count is None else np.ascontiguousarray(count, np.int32)
    anchor = np.zeros((n, 3), np.int32) if anchor is None else np.ascontiguousarray(anchor, np.int32)
    out = _render_kernel(octree, o, flat, Shading(rad, nrm, bg, float(TENT_RADIUS), NORMAL_POWER, count, anchor))
    return out.reshape(shape + (3,))


# ----------------------------------------------------------------------------
# sensor points

# Most voxels a sensor's ray passes through before it finds an element that
# faces it: a bound on the loop, far above any grid's diagonal.
_MAX_STEPS = 1 << 16


# How far outside its voxel's cube a ray may cross an element's plane and still
# meet it, voxels: closes the cracks rounding would open between the cubes
# of one surface.
_CUBE_SLACK = 1e-6


# What a sensor's ray sees when the first surface it crosses shows it its back:
# the inside of a closed object (an open surface has an element on each side)
BLOCKED = -2


@kernel(inline="always")
def _crossing(first, count, normals, anchor, cell, p, d):
    # The first element plane, of the voxel's, that the ray from p crosses
    # inside the cube: the element if it faces the ray (p in front of it),
    # BLOCKED if the ray crosses it from behind, -1 if it crosses none.  A
    # ray that passes a voxel beside its surface does not meet it, and a
    # point on a plane (ahead = 0) neither meets it nor is behind it.
    best = -1
    best_t = 0.0
    for f in range(first, first + count[first]):
        dn = d[0] * normals[f, 0] + d[1] * normals[f, 1] + d[2] * normals[f, 2]
        if dn == 0.0:
            continue
        a0, a1, a2 = _anchor_point(cell, anchor, f)
        ahead = (a0 - p[0]) * normals[f, 0] + (a1 - p[1]) * normals[f, 1] + (a2 - p[2]) * normals[f, 2]
        t = ahead / dn
        if not t > 0.0:
            continue  # the plane is behind the ray's start, or p lies on it
        inside = True
        for a in range(3):
            q = p[a] + t * d[a]
            if q < cell[a] - _CUBE_SLACK or q > cell[a] + 1.0 + _CUBE_SLACK:
                inside = False
        if inside and (best == -1 or t < best_t):
            best = f if dn < 0.0 else BLOCKED
            best_t = t
    return best


@kernel(inline="always")
def _seen_from(octree, p, d, shading, cell, o):
    """The element a ray from ``p`` along ``d`` sees: the first whose plane it crosses inside the element's voxel,
    if that element faces it; BLOCKED if it shows the ray its back; EMPTY if the ray leaves the grid.

    Unlike a camera ray (:func:`_facing`), a sensor's ray starts among the
    surfaces, often inside the voxel of the surface the sensor lies on, and
    the light it gathers depends on where exactly it meets a surface: a
    voxel none of whose elements' planes the ray crosses from the front
    inside the cube is passed through.  So a point never sees the surface it
    sits on from behind, and a surface is as wide as it is, not as its
    voxels (a ray that grazes the side of a light's voxel misses the light).
    A ray that meets a surface's back is inside a closed object (an open
    surface has an element on each side): it sees black.
    ``o (3,)`` is scratch for the walk's current origin.
    """
    children, depth, dims = octree
    count = shading.count
    normals = shading.normals
    anchor = shading.anchor
    for a in range(3):
        o[a] = p[a]
    for _ in range(_MAX_STEPS):
        first, _t = _cast(octree, o, d, cell)
        if first == EMPTY:
            return EMPTY
        f = _crossing(first, count, normals, anchor, cell, p, d)
        if f != -1:
            return f
        # leave this voxel: the nearest of its faces ahead, a hair beyond
        t_exit = np.inf
        for a in range(3):
            if d[a] > 0.0:
                t_exit = min(t_exit, (cell[a] + 1.0 - o[a]) / d[a])
            elif d[a] < 0.0:
                t_exit = min(t_exit, (cell[a] - o[a]) / d[a])
        step = max(t_exit, 0.0) + 1e-7
        c0, c1, c2 = cell[0], cell[1], cell[2]
        for a in range(3):
            o[a] += step * d[a]
        while (math.floor(o[0]) == c0 and math.floor(o[1]) == c1 and math.floor(o[2]) == c2):
            for a in range(3):  # rounding left the origin in the voxel: push on
                o[a] += 1e-6 * d[a]
    return EMPTY


# Sub-samples per side of an emitter element's square, at most, for a point
# close to it: the element is taken as a point source only from afar.
_MAX_SUBSAMPLES = 8


@kernel(inline="always")
def _direct(octree, p, n, shading, emitters, cell, o, d):
    # E_direct at p facing n: every emitter element seen from p, its emitted
    # exitance over its column (a square of that area about its anchor, in its
    # plane), cos cos / (pi r^2), split into sub-squares when p is near
    ids, emit, centre, normal, area, t_axis, u_axis = emitters
    e0 = 0.0
    e1 = 0.0
    e2 = 0.0
    for k in range(ids.shape[0]):
        r0 = centre[k, 0] - p[0]
        r1 = centre[k, 1] - p[1]
        r2 = centre[k, 2] - p[2]
        dist2 = r0 * r0 + r1 * r1 + r2 * r2
        if dist2 == 0.0:
            continue
        dist = math.sqrt(dist2)
        d[0] = r0 / dist
        d[1] = r1 / dist
        d[2] = r2 / dist
        if d[0] * n[0] + d[1] * n[1] + d[2] * n[2] <= 0.0:
            continue
        if d[0] * normal[k, 0] + d[1] * normal[k, 1] + d[2] * normal[k, 2] >= 0.0:
            continue  # p is behind the emitter
        seen = _seen_from(octree, p, d, shading, cell, o)
        if seen != ids[k]:
            continue
        side = math.sqrt(area[k])
        m = min(_MAX_SUBSAMPLES, max(1, int(math.ceil(2.0 * side / dist))))
        total = 0.0
        for a in range(m):
            for b in range(m):
                fa = ((a + 0.5) / m - 0.5) * side
                fb = ((b + 0.5) / m - 0.5) * side
                q0 = centre[k, 0] + fa * t_axis[k, 0] + fb * u_axis[k, 0] - p[0]
                q1 = centre[k, 1] + fa * t_axis[k, 1] + fb * u_axis[k, 1] - p[1]
                q2 = centre[k, 2] + fa * t_axis[k, 2] + fb * u_axis[k, 2] - p[2]
                r = q0 * q0 + q1 * q1 + q2 * q2
                cp = (q0 * n[0] + q1 * n[1] + q2 * n[2]) / math.sqrt(r)
                ce = -(q0 * normal[k, 0] + q1 * normal[k, 1] + q2 * normal[k, 2]) / math.sqrt(r)
                if cp > 0.0 and ce > 0.0:
                    total += cp * ce / (math.pi * r)
        f = total * area[k] / (m * m)
        e0 += f * emit[k, 0]
        e1 += f * emit[k, 1]
        e2 += f * emit[k, 2]
    return e0, e1, e2


@kernel(parallel=True)
def _probe_kernel(octree, points, frames, local, shading, reflected, emitters):
    # per point: the emitters' light directly (_direct), and the mean of the
    # reflected part of B over cosine-distributed rays (E = pi * mean(L) =
    # mean(B)); the background through the rays that leave the grid
    n = points.shape[0]
    k = local.shape[0]
    out = np.zeros((n, 3))
    sky = shading.background
    for i in prange(n):
        cell = np.empty(3, np.int64)
        o = np.empty(3)
        d = np.empty(3)
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        for j in range(k):
            for a in range(3):
                d[a] = local[j, 0] * frames[i, 0, a] + local[j, 1] * frames[i, 1, a] + local[j, 2] * frames[i, 2, a]
            f = _seen_from(octree, points[i], d, shading, cell, o)
            if f == BLOCKED:
                continue
            if f == EMPTY:
                s0, s1, s2 = sky_at(sky, d[0], d[1], d[2])
                a0 += s0
                a1 += s1
                a2 += s2
            else:
                a0 += reflected[f, 0]
                a1 += reflected[f, 1]
                a2 += reflected[f, 2]
        e0, e1, e2 = _direct(octree, points[i], frames[i, 2], shading, emitters, cell, o, d)
        out[i, 0] = a0 / k + e0
        out[i, 1] = a1 / k + e1
        out[i, 2] = a2 / k + e2
    return out


def cosine_directions(k):
    """``(k, 3)`` float64 unit directions about +z, cosine-distributed: a Fibonacci spiral on the disc, lifted.

    Equal-area points on the unit disc (the golden-angle spiral) projected up
    to the hemisphere (Malley's method) are spread as cos(theta) / pi: the
    mean of the radiance over them, times pi, is the irradiance.
    """
    i = np.arange(k, dtype=np.float64)
    r = np.sqrt((i + 0.5) / k)
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    x, y = r * np.cos(phi), r * np.sin(phi)
    return np.stack([x, y, np.sqrt(np.maximum(0.0, 1.0 - x * x - y * y))], axis=1)


def frames(normals):
    """``(P, 3, 3)`` orthonormal frames (tangent, bitangent, normal) of unit ``normals (P, 3)``."""
    n = np.asarray(normals, np.float64)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    helper = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    t = np.cross(helper, n)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    return np.stack([t, np.cross(n, t), n], axis=1)


def probe(octree, origin, h, points, normals, b, count, element_normals, anchor, background=(0, 0, 0), rays=4096,
          emit=None, column=None, ijk=None):
    """Irradiance ``(P, 3)`` W/m^2 at points: the emitters' light directly, the rest along cosine-distributed rays.

    Parameters
    ----------
    octree : Octree (``workers.bundles``) of the job's elements
    origin : (3,) world position of the grid corner; h : voxel edge (world units)
    points : (P, 3) world; normals : (P, 3) the way each sensor faces (any length > 0)
    b : (N, 3) the elements' radiosity, W/m^2
    count, element_normals, anchor : the elements of each voxel (``pipeline.schema.ELEMENTS_COUNT``,
        ``VOXELS_NORMAL``, ``ELEMENTS_ANCHOR``)
    background : (3,) W/m^2, the exitance a ray that leaves the grid sees, or a ``workers.sky.Sky``
    rays : rays per point
    emit : (N, 3) W/m^2 the elements' emitted exitance E (None: nothing emits), column : (N,) voxel^2 the
        area each stands for (``workers.emission.voxel_area``), ijk : (N, 3) their voxels (needed with emit)

    Light from an emitter element (its E over its column, a square about its
    anchor) is summed directly, with one visibility ray to its anchor: a small
    light found by few of the rays would make the estimate noisy.  The rest,
    B - E, along ``rays`` rays spread as cos(theta) / pi (their mean is the
    irradiance): each ray sees the first element whose plane it crosses inside
    the element's voxel (:func:`_seen_from`), black if it shows its back (the
    point is inside a closed object); a ray that leaves the grid takes the
    background.
    """
    oct_, _, _, _ = _prepare(octree, origin, h, origin, np.ones((1, 3)))
    pts = (np.asarray(points, np.float64).reshape(-1, 3) - np.asarray(origin, np.float64)) / float(h)
    if not np.all(np.isfinite(pts)):
        raise ValueError("sensor points must be finite")
    n = len(b)
    count = np.ascontiguousarray(count, np.int32) if count is not None else np.ones(n, np.int32)
    anchor = np.ascontiguousarray(anchor, np.int32) if anchor is not None else np.zeros((n, 3), np.int32)
    nrm = np.ascontiguousarray(element_normals, np.float32)
    shading = Shading(np.ascontiguousarray(b, np.float32), nrm, sky_rows(background),
                      float(TENT_RADIUS), NORMAL_POWER, count, anchor)
    if len(pts) == 0:
        return np.zeros((0, 3))
    emit = np.zeros((n, 3)) if emit is None else np.asarray(emit, np.float64)
    reflected = np.ascontiguousarray(np.maximum(np.asarray(b, np.float64) - emit, 0.0))
    return _probe_kernel(oct_, np.ascontiguousarray(pts), np.ascontiguousarray(frames(normals)),
                         np.ascontiguousarray(cosine_directions(int(rays))), shading, reflected,
                         _emitters(emit, column, nrm, anchor, ijk))


def _emitters(emit, column, normals, anchor, ijk):
    """The emitting elements as the direct sum reads them: ids, E (K, 3), centres (grid coordinates), normals,
    column areas (voxel^2) and two axes of each one's plane."""
    ids = np.flatnonzero(emit.max(axis=1) > 0).astype(np.int64)
    column = np.ones(len(emit)) if column is None else np.asarray(column, np.float64)
    centre = (np.asarray(ijk, np.float64)[ids] + 0.5 + anchor[ids] / ANCHOR_SCALE if len(ids)
              else np.zeros((0, 3)))
    normal = np.asarray(normals, np.float64)[ids]
    normal = normal / np.linalg.norm(normal, axis=1, keepdims=True) if len(ids) else normal.reshape(0, 3)
    fr = frames(normal) if len(ids) else np.zeros((0, 3, 3))
    return (ids, np.ascontiguousarray(emit[ids]), np.ascontiguousarray(centre), np.ascontiguousarray(normal),
            np.ascontiguousarray(column[ids]), np.ascontiguousarray(fr[:, 0]), np.ascontiguousarray(fr[:, 1]))
