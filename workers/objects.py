"""Which scene object (mesh file) each surface voxel or element belongs to.

The result tables (``surfaces.csv``, the view factors) sum over objects, so
every element carries the index of its ``[[objects]]`` entry.  An element is
a piece of one surface, and a surface lies in one mesh file, so its object
follows from its surface.  A voxel of the one-element-a-voxel model may hold
samples of several objects (a box standing on the floor): it takes the
object with the most area among the samples of its own material, the samples
that decided its material.
"""

import numpy as np


def surface_objects(triangle_surface, triangle_object, n_surfaces):
    """``(C,) int32``: the object of each connected surface (its triangles' object; a surface lies in one file).

    triangle_surface, triangle_object : (T,) int32; n_surfaces : C.
    """
    out = np.zeros(int(n_surfaces), np.int32)
    out[np.asarray(triangle_surface, np.int64)] = np.asarray(triangle_object, np.int32)
    return out


def voxel_objects(samples, triangle_object, triangle_material, voxel_material):
    """``(V,) int32``: per voxel, the object with the most area among the samples of the voxel's material.

    Parameters
    ----------
    samples : ``workers.voxelize.VoxelSamples`` of the V voxels (in their order)
    triangle_object, triangle_material : (T,) int32
    voxel_material : (V,) int32, the material ``workers.voxelize.voxelize`` gave each voxel

    A voxel without a sample of its own material (none: the material was
    decided among them) would get object 0.
    """
    starts = np.asarray(samples.starts, np.int64)
    n = len(starts) - 1
    if n == 0:
        return np.zeros(0, np.int32)
    v_of = np.repeat(np.arange(n, dtype=np.int64), np.diff(starts))
    tri = np.asarray(samples.triangle, np.int64)[np.asarray(samples.order, np.int64)]
    keep = np.asarray(triangle_material)[tri] == np.asarray(voxel_material)[v_of]
    v, obj = v_of[keep], np.asarray(triangle_object, np.int64)[tri[keep]]
    area = np.asarray(samples.area, np.float64)[np.asarray(samples.order, np.int64)][keep]
    n_obj = int(obj.max()) + 1 if len(obj) else 1
    key = v * n_obj + obj
    pair, inverse = np.unique(key, return_inverse=True)
    total = np.bincount(inverse, weights=area, minlength=len(pair))
    # per voxel the pair of largest area: sort by (voxel, -area), take each voxel's first
    order = np.lexsort((-total, pair // n_obj))
    first = order[np.concatenate(([True], np.diff(pair[order] // n_obj) > 0))]
    out = np.zeros(n, np.int32)
    out[pair[first] // n_obj] = (pair[first] % n_obj).astype(np.int32)
    return out
