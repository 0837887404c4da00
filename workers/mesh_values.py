"""Per-corner values of the scene's own triangles from the solved elements (``radiosity export``).

A corner takes the tent-filtered mean of the elements near it that belong to
its own surface and side: the same object and material, and a normal within
60 degrees of its triangle's face normal.  So a value never crosses an edge
to another face (a box's side and top, a wall and the floor meeting it), nor
a thin sheet to its other side.  The filter is the render's (a tent of 1.5
voxels about each element's anchor, weighted by normal agreement to the
fourth power), sampled a little inside the triangle from the corner.
"""

import math

import numpy as np
from numba import prange

from workers.elements import ANCHOR_SCALE
from workers.jit import kernel
from workers.octree import EMPTY, locate

# the render's filter (workers.render): radius in voxels and normal power
TENT_RADIUS = 1.5
NORMAL_POWER = 4
# an element counts for a corner whose face normal is within acos(SAME_SIDE) of its own
SAME_SIDE = 0.5
# how far a corner's sample point moves towards its triangle's centroid, voxels (at most a third of the way)
INSET = 0.5


def sample_points(triangles):
    """``(T, 3, 3)`` grid points a little inside each triangle ``(T, 3, 3)`` (grid coordinates) from its corners."""
    tri = np.asarray(triangles, np.float64)
    centroid = tri.mean(axis=1, keepdims=True)
    towards = centroid - tri
    length = np.linalg.norm(towards, axis=2, keepdims=True)
    step = np.minimum(INSET, length / 3.0)
    return tri + towards * np.where(length > 0, step / np.where(length > 0, length, 1.0), 0.0)


@kernel(parallel=True)
def _corner_values(children, depth, dims, points, normals, keys, count, e_normals, anchor, e_keys,
                   values):
    p_count = points.shape[0]
    k = values.shape[1]
    out = np.zeros((p_count, k))
    found = np.zeros(p_count, np.bool_)
    for p in prange(p_count):
        cx = int(math.floor(points[p, 0]))
        cy = int(math.floor(points[p, 1]))
        cz = int(math.floor(points[p, 2]))
        wsum = 0.0
        for di in range(-1, 2):
            x = cx + di
            if x < 0 or x >= dims[0]:
                continue
            for dj in range(-1, 2):
                y = cy + dj
                if y < 0 or y >= dims[1]:
                    continue
                for dk in range(-1, 2):
                    z = cz + dk
                    if z < 0 or z >= dims[2]:
                        continue
                    q0, _, _, _, _ = locate(children, depth, x, y, z)
                    if q0 == EMPTY:
                        continue
                    for q in range(q0, q0 + count[q0]):
                        if e_keys[q] != keys[p]:
                            continue
                        cosn = (normals[p, 0] * e_normals[q, 0] + normals[p, 1] * e_normals[q, 1]
                                + normals[p, 2] * e_normals[q, 2])
                        if cosn < SAME_SIDE:
                            continue
                        ex = x + 0.5 + anchor[q, 0] / ANCHOR_SCALE - points[p, 0]
                        ey = y + 0.5 + anchor[q, 1] / ANCHOR_SCALE - points[p, 1]
                        ez = z + 0.5 + anchor[q, 2] / ANCHOR_SCALE - points[p, 2]
                        tent = 1.0 - math.sqrt(ex * ex + ey * ey + ez * ez) / TENT_RADIUS
                        if tent <= 0.0:
                            continue
                        w = cosn**NORMAL_POWER * tent
                        for c in range(k):
                            out[p, c] += w * values[q, c]
                        wsum += w
        if wsum > 0.0:
            found[p] = True
            for c in range(k):
                out[p, c] /= wsum
    return out, found


def corner_values(octree, points, normals, keys, count, element_normals, anchor, element_keys, values):
    """Values ``(P, K)`` at sample points from the elements of their own surface and side, and ``found (P,) bool``.

    Parameters
    ----------
    octree : Octree (``workers.bundles``) of the job's elements (leaves hold each voxel's first element)
    points : (P, 3) grid coordinates (:func:`sample_points`); normals : (P, 3) unit face normals
    keys : (P,) int64 the surface each point belongs to (object * materials + material)
    count, element_normals, anchor : the elements of each voxel (``pipeline.schema``)
    element_keys : (N,) int64 each element's surface, as ``keys``
    values : (N, K) float64 what to carry (B, H, ...)

    A point with no element of its surface and side within the filter gets 0 and ``found`` False.
    """
    children, depth, dims = octree
    return _corner_values(np.ascontiguousarray(children, np.int32), np.int64(depth), np.asarray(dims, np.int64),
                          np.ascontiguousarray(points, np.float64), np.ascontiguousarray(normals, np.float64),
                          np.ascontiguousarray(keys, np.int64), np.ascontiguousarray(count, np.int32),
                          np.ascontiguousarray(element_normals, np.float64), np.ascontiguousarray(anchor, np.int32),
                          np.ascontiguousarray(element_keys, np.int64), np.ascontiguousarray(values, np.float64))
