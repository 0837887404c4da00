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
    best = -1
    best_t = 0.0
    square = first
    square_dot = np.inf
    for f in range(first, first + count[first]):
        dn = d[0] * normals[f, 0] + d[1] * normals[f, 1] + d[2] * normals[f, 2]
        if dn < square_dot:
            square_dot = dn
            square = f
        if dn >= 0.0:
            continue
        a0 = cell[0] + 0.5 + anchor[f, 0] / ANCHOR_SCALE
        a1 = cell[1] + 0.5 + anchor[f, 1] / ANCHOR_SCALE
        a2 = cell[2] + 0.5 + anchor[f, 2] / ANCHOR_SCALE
        if (o[0] - a0) * normals[f, 0] + (o[1] - a1) * normals[f, 1] + (o[2] - a2) * normals[f, 2] <= 0.0:
            continue
        t = d[0] * a0 + d[1] * a1 + d[2] * a2
        if best < 0 or t < best_t:
            best = f
            best_t = t
    return best if best >= 0 else square


@kernel
def _shade(octree, o, d, shading, cell, out):
    """Cast one ray and write its filtered radiance (``shading``: a Shading) into ``out (3,)``."""
    children, depth, dims = octree
    radiance, normals, background, radius, power, count, anchor = shading
    first, t = _cast(octree, o, d, cell)
    if first == EMPTY:
        for c in range(3):
            out[c] = background[c]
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
    background : (3,) radiance of rays that leave the grid.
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
    bg = np.asarray(background, np.float64).reshape(3)
    n = len(rad)
    count = np.ones(n, np.int32) if count is None else np.ascontiguousarray(count, np.int32)
    anchor = np.zeros((n, 3), np.int32) if anchor is None else np.ascontiguousarray(anchor, np.int32)
    out = _render_kernel(octree, o, flat, Shading(rad, nrm, bg, float(TENT_RADIUS), NORMAL_POWER, count, anchor))
    return out.reshape(shape + (3,))
