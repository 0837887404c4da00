"""The voxel grid: where voxel (i, j, k) sits in the world.

Voxel ``(i, j, k)`` is the cube ``origin + h * [i, i+1) x [j, j+1) x [k, k+1)``
with centre ``origin + h * (ijk + 0.5)``.  "Grid coordinates" of a world point
``p`` are ``(p - origin) / h``: a voxel index is their floor.
"""

from dataclasses import dataclass

import numpy as np

# Empty voxels kept around the scene bounds, so that lines leaving the scene
# cross at least one complement voxel before they leave the grid.
PAD = 1


@dataclass(frozen=True)
class Grid:
    """origin : (3,) world position of the grid's lowest corner.
    h : voxel edge length, in world units.
    dims : (3,) number of voxels along x, y, z."""

    origin: tuple[float, float, float]
    h: float
    dims: tuple[int, int, int]

    def to_grid(self, points):
        """World points ``(..., 3)`` to grid coordinates ``(..., 3) float64``."""
        return (np.asarray(points, np.float64) - np.asarray(self.origin)) / self.h

    def centres(self, ijk):
        """World positions ``(N, 3) float64`` of the centres of voxels ``ijk (N, 3)``."""
        return np.asarray(self.origin) + (np.asarray(ijk, np.float64) + 0.5) * self.h


def grid_for_bounds(bmin, bmax, resolution):
    """Grid with ``resolution`` voxels along the longest side of the box ``[bmin, bmax]``.

    The origin is shifted by half a voxel so that the planes of the bounding
    box (walls, floors: the most common planes of a scene) pass through voxel
    centres, never along voxel faces where rounding would put neighbouring
    triangles of one wall into two different voxel layers and open holes.
    """
    bmin = np.asarray(bmin, np.float64)
    bmax = np.asarray(bmax, np.float64)
    extent = float(np.max(bmax - bmin))
    if not extent > 0.0:
        raise ValueError(f"scene bounds are degenerate: {bmin} .. {bmax}")
    h = extent / int(resolution)
    origin = bmin - (PAD + 0.5) * h
    dims = np.floor((bmax - origin) / h).astype(np.int64) + 1 + PAD
    return Grid(tuple(float(c) for c in origin), float(h), tuple(int(d) for d in dims))


def box_shell(size):
    """The voxels of the inside faces of a cube ``[1, size]^3``, in Morton order.

    Returns ``(ijk (V, 3) int32, normal (V, 3) float64, crease (V,) int8)``:
    unit inward normals (averaged at edges and corners), 1 at an edge or corner.
    """
    from workers.octree import morton_order

    g = np.arange(1, size + 1)
    i, j, k = np.meshgrid(g, g, g, indexing="ij")
    shell = (i == 1) | (i == size) | (j == 1) | (j == size) | (k == 1) | (k == size)
    ijk = np.stack([i[shell], j[shell], k[shell]], 1).astype(np.int32)
    normal = np.zeros(ijk.shape)
    for a in range(3):
        normal[:, a] = (ijk[:, a] == 1) * 1.0 - (ijk[:, a] == size) * 1.0
    crease = ((normal != 0).sum(axis=1) > 1).astype(np.int8)  # edges and corners
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    order = morton_order(ijk)
    return ijk[order], normal[order], crease[order]
