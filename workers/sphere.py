"""The discrete sphere Sigma_R of section 3.2: the direction set and its weights.

Sigma_R is the set of integer offsets ``v`` with ``|v| <= R`` that have a
6-neighbour at distance ``> R``.  Each such voxel owns the set F(v) of its faces
shared with an outside voxel; together they tile the boundary of the discrete
ball, so their central projections tile the sphere of directions.  The solid
angle of a face f, divided by pi (the paper's A(f)), is approximated from its
centre c: ``A(f) = |c_a| / (pi |c|^3)`` for a face normal to axis ``a``.  The
paper's formula for the +z face of ``v = (i, j, k)`` is the special case
``c = (i, j, k + 1/2)``.

The weight of direction v seen from a voxel with unit normal n is
``cos(theta) * A(v)``, ``cos(theta) = n . v / |v|``, ``A(v) = sum over F(v)``.
By Lemma 1 their sum over the front hemisphere tends to 1 as R grows.

The faces of v are not centred on v's own direction: near an axis the
discrete sphere is a plateau at distance R - 1 whose faces lie at R - 1/2, so
their projections sit closer to the axis than the directions that own them.
A light seen along an axis is then found by directions whose faces cover
``((R - 1) / (R - 1/2))^2`` of its solid angle: 5% too little at R = 20, and
directions on a diagonal get 2-3% too much (``python -m bench.direction_weights``).
The lines follow v itself, so the weight that matches them is the solid angle
of the directions closer to v than to any other direction of Sigma_R: its
spherical Voronoi cell (:func:`voronoi_solid_angles`, the default weights of
the propagation).
"""

import numpy as np
from numba import prange

from workers.jit import kernel


def discrete_sphere(radius):
    """Directions of Sigma_R and their face solid angles.

    Parameters
    ----------
    radius : float
        R, in voxels.

    Returns
    -------
    offsets : (D, 3) int32
        The voxels ``v`` of Sigma_R (offsets from the centre voxel), sorted by
        polar band then azimuth so that consecutive directions are neighbours
        on the sphere (neighbouring directions hit neighbouring voxels, which
        the visibility codec turns into a better compression ratio).
    solid_angle : (D,) float64
        ``A(v) = sum_{f in F(v)} A(f)``: solid angle of the faces, over pi.
    """
    r = float(radius)
    if not r >= 1.0:
        raise ValueError(f"discrete sphere radius must be >= 1, got {radius!r}")
    n = int(np.floor(r)) + 1
    axis = np.arange(-n, n + 1)
    i, j, k = np.meshgrid(axis, axis, axis, indexing="ij")
    d2 = i * i + j * j + k * k
    r2 = r * r
    inside = d2 <= r2
    total = np.zeros(inside.shape, np.float64)
    on_boundary = np.zeros(inside.shape, bool)
    for a, c in enumerate((i, j, k)):
        for s in (1, -1):
            # neighbour v + s e_a outside the ball: face at c + s/2 belongs to F(v)
            nb2 = d2 + 2 * s * c + 1
            face = inside & (nb2 > r2)
            on_boundary |= face
            centre = [i.astype(np.float64), j.astype(np.float64), k.astype(np.float64)]
            centre[a] = centre[a] + 0.5 * s
            norm = np.sqrt(centre[0] ** 2 + centre[1] ** 2 + centre[2] ** 2)
            total += np.where(face, np.abs(centre[a]) / (np.pi * norm**3), 0.0)
    sel = np.nonzero(on_boundary)
    offsets = np.stack([i[sel], j[sel], k[sel]], axis=1).astype(np.int32)
    solid = total[sel]
    order = _sphere_order(offsets)
    return np.ascontiguousarray(offsets[order]), np.ascontiguousarray(solid[order])


def _sphere_order(offsets):
    # Bands of polar angle about +z, about one voxel wide at radius R, each
    # swept in azimuth: a space-filling order of the sphere of directions.
    v = offsets.astype(np.float64)
    rad = np.sqrt((v**2).sum(1))
    polar = np.arccos(np.clip(v[:, 2] / rad, -1.0, 1.0))
    azimuth = np.arctan2(v[:, 1], v[:, 0])
    bands = max(1, int(np.ceil(np.pi * rad.max())))
    band = np.minimum((polar / np.pi * bands).astype(np.int64), bands - 1)
    # serpentine: odd bands sweep the other way, so a band ends where the next begins
    az = np.where(band % 2 == 0, azimuth, -azimuth)
    return np.lexsort((az, band))


def unit_directions(offsets):
    """Unit vectors ``(D, 3) float64`` of the direction offsets."""
    v = offsets.astype(np.float64)
    return v / np.sqrt((v**2).sum(1))[:, None]


def hemisphere_weight_sum(offsets, solid_angle, normal):
    """Lemma 1's sum ``sum_v max(0, n . v/|v|) A(v)`` for a unit normal ``(3,)``."""
    cos = unit_directions(offsets) @ np.asarray(normal, np.float64)
    return float(np.sum(np.where(cos > 0.0, cos, 0.0) * solid_angle))


def direction_solid_angles(offsets, face_solid_angle, rule):
    """A(v) ``(D,) float64`` (sr / pi) under ``[propagation] direction_weights``.

    ``rule`` "voronoi": :func:`voronoi_solid_angles`; "faces": the paper's
    ``face_solid_angle`` from :func:`discrete_sphere`, as given.
    """
    if rule == "faces":
        return np.asarray(face_solid_angle, np.float64)
    if rule == "voronoi":
        return voronoi_solid_angles(offsets)
    raise ValueError(f'direction weights must be "voronoi" or "faces", got {rule!r}')


# Neighbours of a direction, for its Voronoi cell: the directions of Sigma_R
# within this many voxels along each axis.  Angular neighbours on the
# discrete sphere's shell are at most about 2 voxels apart; the wrapper checks
# that the cells tile the sphere, which fails if one ever needed more.
_CELL_REACH = 3
# Half-width of the starting square of a cell in gnomonic coordinates (tan of
# the angle from v): 63 degrees, more than any cell's reach down to R = 1
# (whose cells are the cube's faces, tan = 1).
_CELL_START = 2.0
# Vertices a clipped cell may hold: the square's 4 plus one per neighbour.
_CELL_VERTICES = 4 + (2 * _CELL_REACH + 1) ** 3


def voronoi_solid_angles(offsets):
    """Solid angle of each direction's spherical Voronoi cell, over pi.

    The cell of v is the set of unit vectors closer (in angle) to v/|v| than
    to any other direction of the set.  Computed exactly: in the gnomonic
    projection onto the plane tangent at v/|v| the bisector of two directions
    is a straight line, so the cell is a convex polygon, clipped from a square
    by one half-plane per neighbour; its solid angle is the sum of the
    spherical triangles fanned from v (Van Oosterom and Strackee's formula).

    Parameters
    ----------
    offsets : (D, 3) int32, the discrete sphere's directions (``discrete_sphere``)

    Returns
    -------
    (D,) float64, sr / pi (the units of ``discrete_sphere``'s A(v)); sums to 4.
    """
    off = np.ascontiguousarray(offsets, np.int32)
    if len(off) == 0:
        return np.zeros(0, np.float64)
    reach = int(np.abs(off).max()) + _CELL_REACH
    side = 2 * reach + 1
    lookup = np.full((side, side, side), -1, np.int32)
    lookup[off[:, 0] + reach, off[:, 1] + reach, off[:, 2] + reach] = np.arange(len(off), dtype=np.int32)
    cells = _voronoi_cells(off, lookup, reach)
    total = float(cells.sum())
    if not abs(total - 4.0 * np.pi) <= 1e-9 * 4.0 * np.pi:
        # a cell that missed a neighbour is too large, and the cells overlap
        raise RuntimeError(f"Voronoi cells of {len(off)} directions cover {total:.12f} sr, not 4 pi")
    return cells / np.pi


@kernel(parallel=True)
def _voronoi_cells(off, lookup, reach):
    # solid angle (sr) of each direction's Voronoi cell, see voronoi_solid_angles
    d_count = off.shape[0]
    out = np.empty(d_count, np.float64)
    for d in prange(d_count):
        u0 = np.float64(off[d, 0])
        u1 = np.float64(off[d, 1])
        u2 = np.float64(off[d, 2])
        ul = np.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
        u0 /= ul
        u1 /= ul
        u2 /= ul
        # tangent frame e, f at u: e along the axis least aligned with u
        if abs(u0) <= abs(u1) and abs(u0) <= abs(u2):
            t0, t1, t2 = 1.0, 0.0, 0.0
        elif abs(u1) <= abs(u2):
            t0, t1, t2 = 0.0, 1.0, 0.0
        else:
            t0, t1, t2 = 0.0, 0.0, 1.0
        e0 = t1 * u2 - t2 * u1
        e1 = t2 * u0 - t0 * u2
        e2 = t0 * u1 - t1 * u0
        el = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        e0 /= el
        e1 /= el
        e2 /= el
        f0 = u1 * e2 - u2 * e1
        f1 = u2 * e0 - u0 * e2
        f2 = u0 * e1 - u1 * e0
        px = np.empty(_CELL_VERTICES)
        py = np.empty(_CELL_VERTICES)
        qx = np.empty(_CELL_VERTICES)
        qy = np.empty(_CELL_VERTICES)
        px[0], py[0] = -_CELL_START, -_CELL_START
        px[1], py[1] = _CELL_START, -_CELL_START
        px[2], py[2] = _CELL_START, _CELL_START
        px[3], py[3] = -_CELL_START, _CELL_START
        m = 4
        for i in range(-_CELL_REACH, _CELL_REACH + 1):
            for j in range(-_CELL_REACH, _CELL_REACH + 1):
                for k in range(-_CELL_REACH, _CELL_REACH + 1):
                    w = lookup[off[d, 0] + i + reach, off[d, 1] + j + reach, off[d, 2] + k + reach]
                    if w < 0 or w == d:
                        continue
                    w0 = np.float64(off[w, 0])
                    w1 = np.float64(off[w, 1])
                    w2 = np.float64(off[w, 2])
                    wl = np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
                    # the point u + x e + y f is closer to u than to w where
                    # x (e . w) + y (f . w) <= 1 - u . w
                    a = (e0 * w0 + e1 * w1 + e2 * w2) / wl
                    b = (f0 * w0 + f1 * w1 + f2 * w2) / wl
                    c = 1.0 - (u0 * w0 + u1 * w1 + u2 * w2) / wl
                    # Sutherland-Hodgman against one half-plane
                    k_out = 0
                    for s in range(m):
                        ax, ay = px[s], py[s]
                        bx, by = px[(s + 1) % m], py[(s + 1) % m]
                        ga = a * ax + b * ay - c
                        gb = a * bx + b * by - c
                        if ga <= 0.0:
                            qx[k_out] = ax
                            qy[k_out] = ay
                            k_out += 1
                        if (ga < 0.0 < gb) or (gb < 0.0 < ga):
                            t = ga / (ga - gb)
                            qx[k_out] = ax + t * (bx - ax)
                            qy[k_out] = ay + t * (by - ay)
                            k_out += 1
                    m = k_out
                    for s in range(m):
                        px[s] = qx[s]
                        py[s] = qy[s]
        # fan of spherical triangles (u, p_s, p_s+1); u lies inside the cell
        total = 0.0
        for s in range(m):
            ax = u0 + px[s] * e0 + py[s] * f0
            ay = u1 + px[s] * e1 + py[s] * f1
            az = u2 + px[s] * e2 + py[s] * f2
            bx = u0 + px[(s + 1) % m] * e0 + py[(s + 1) % m] * f0
            by = u1 + px[(s + 1) % m] * e1 + py[(s + 1) % m] * f1
            bz = u2 + px[(s + 1) % m] * e2 + py[(s + 1) % m] * f2
            al = np.sqrt(ax * ax + ay * ay + az * az)
            bl = np.sqrt(bx * bx + by * by + bz * bz)
            ax /= al
            ay /= al
            az /= al
            bx /= bl
            by /= bl
            bz /= bl
            triple = u0 * (ay * bz - az * by) + u1 * (az * bx - ax * bz) + u2 * (ax * by - ay * bx)
            denom = 1.0 + (u0 * ax + u1 * ay + u2 * az) + (u0 * bx + u1 * by + u2 * bz) + (ax * bx + ay * by + az * bz)
            total += 2.0 * np.arctan2(abs(triple), denom)
        out[d] = total
    return out
