"""What the voxelize stage derives per voxel from the voxelizer's samples.

Crease normals, the rims of emitters and the fraction of its material's
exitance each voxel emits, and the voxels that hold opposite faces (a
surface thinner than a voxel).  All numpy; the kernels they call are in
``workers.coverage``.
"""

import numpy as np

from workers.coverage import crease_normals, outline_coverage
from workers.voxelize import outline_edges

# Voxels whose samples' normals stray more than 18 degrees from the voxel's
# own lie on a crease (see workers.lines.first_hit).
CREASE_COS = 0.95
# A voxel whose samples' normals stray more than 120 degrees from its own holds
# faces that point opposite ways: both sides of a surface thinner than a voxel,
# or two faces in contact (a box's edges and corners stay within 90 degrees).
THIN_COS = -0.5


def crease_flags(spread):
    """``(N,) int8``: 1 for a crease voxel (box edge or corner), from the voxelizer's ``spread (N,)``."""
    return (spread < CREASE_COS).astype(np.int8)


def thin_counts(spread, material, n_materials):
    """Voxels per material that hold faces pointing opposite ways, ``(M,) int64`` (``spread (N,)``)."""
    thin = spread < THIN_COS
    return np.bincount(material[thin], minlength=n_materials)


def crease_voxel_normals(tri_grid, ijk, normal, crease, dims):
    """``normal (N, 3) float32`` with each crease voxel's normal the mean of the surfaces in its cube.

    The voxelizer weighs the faces meeting in a voxel by their pixel-centre
    samples; on a crease voxel that can be far from the surface the cube
    holds (``workers.coverage.crease_normals``).  Every surface in the cube
    counts, whatever its material: the normal decides the voxel's hemisphere
    and its tangent-plane tests, and at a concave edge between two materials
    (a red wall on a white floor) a normal from the voxel's own surface alone
    lies in the other surface's plane, so lines that should meet the wall at
    once would run along the floor out through it and see the background.
    Where the faces' normals cancel (the two sides of a thin wall) the
    voxelizer's normal stays.

    Parameters
    ----------
    tri_grid : (T, 3, 3) triangles in grid coordinates (voxels)
    ijk : (N, 3) int32 voxel coordinates
    normal : (N, 3) float32 the voxelizer's normals
    crease : (N,) int8, 1 on a crease voxel
    dims : (3,) grid dimensions
    """
    select = np.asarray(crease, bool)
    if not select.any():
        return normal
    total, area = crease_normals(np.ascontiguousarray(tri_grid, np.float64), np.ascontiguousarray(ijk), select,
                                 np.asarray(dims, np.int64))
    length = np.linalg.norm(total, axis=1)
    use = select & (length > 0.01 * area)  # False where the cube holds none of its surface (0 > 0)
    normal = np.array(normal, copy=True)
    normal[use] = (total[use] / length[use, None]).astype(normal.dtype)
    return normal


def emitter_rims(tri_grid, triangle_material, exitance, ijk, material, normal, dims):
    """Voxels on the outline of an emitting surface, and the emitter's exact area in each.

    Parameters
    ----------
    tri_grid : (T, 3, 3) triangles in grid coordinates, triangle_material : (T,) int32
    exitance : (M, 3) per material, ijk : (N, 3) int32, material : (N,) int32,
    normal : (N, 3) float32, dims : (3,) grid dimensions

    Returns
    -------
    ``material (N,)`` with the rim voxels of coplanar non-emitters given to
    the emitter that passes through them, ``rim (N,) bool`` and ``area (N,)
    float64`` voxel^2 (see ``workers.coverage``).
    """
    material = np.array(material, copy=True)
    rim = np.zeros(len(ijk), bool)
    area = np.zeros(len(ijk))
    emitting = np.flatnonzero(np.asarray(exitance).max(axis=1) > 0)
    if not np.isin(triangle_material, emitting).any():
        return material, rim, area
    # an edge that another triangle of any material shares is no outline: there the
    # surface goes on in another material (the bands of a sphere, a panel built onto a
    # wall), and the voxels along it are covered.  The Cornell light's edges are its own.
    outline_all = outline_edges(np.ascontiguousarray(tri_grid, np.float64))
    ijk_c = np.ascontiguousarray(ijk)
    normal_c = np.ascontiguousarray(normal)
    for m in emitting:
        sel = triangle_material == m
        tri = np.ascontiguousarray(tri_grid[sel], np.float64)
        outline = np.ascontiguousarray(outline_all[sel])
        own = material == m
        if len(tri) == 0 or not own.any() or not outline.any():
            continue  # a closed emitter: every voxel is covered
        free = ~np.isin(material, emitting)
        r, claimed, a = outline_coverage(tri, outline, ijk_c, normal_c, own, free, np.asarray(dims, np.int64))
        material[claimed] = m
        rim |= r
        area[r] = a[r]
    return material, rim, area


def fill_rims(weight, column_area, rim, material, mesh_area, rounds=8):
    """Scale each emitter's rim weights so that its voxels radiate exactly ``E * mesh_area``.

    A rim voxel's own cube holds only part of its column's surface where the
    emitter is tilted against the grid (at 45 degrees about 1/sqrt(2)), and
    the rest may lie in a cube that is no voxel, so a tilted light would lose
    part of its power.  The rim takes up the difference between the mesh
    power and the interior's, no weight above 1 (the surplus goes to the
    rim voxels left below 1).  Only where that is a correction (the rim's
    power moves by at most 2x): an interior that already radiates more than
    the mesh (the staircase of a curved emitter) is left as it is.

    weight, column_area : (N,) float64 (column_area in world units^2),
    rim : (N,) bool, material : (N,) int32, mesh_area : (M,) world units^2.
    """
    weight = weight.copy()
    for m in np.unique(material[rim]):
        sel = rim & (material == m)
        interior = float((weight * column_area)[(material == m) & ~rim].sum())
        need = float(mesh_area[m]) - interior
        for _ in range(rounds):
            free = sel & (weight < 1.0)
            fixed = float((weight * column_area)[sel & ~free].sum())
            have = float((weight * column_area)[free].sum())
            if have <= 0.0:
                break
            scale = (need - fixed) / have
            if not 0.5 <= scale <= 2.0:
                break
            weight[free] = np.minimum(weight[free] * scale, 1.0)
            if abs(scale - 1.0) < 1e-12:
                break
    return weight


def voxel_area(normal):
    """``(N,) float64`` voxel^2 of surface one voxel stands for (its column), from ``normal (N, 3)``.

    A digital plane has one voxel per column along its dominant axis.
    """
    return 1.0 / np.abs(np.asarray(normal, np.float64)).max(axis=1)


def emission_weights(normal, covered, share, crease, material, mesh_area, h, *, rim=None, rim_area=None):
    """Fraction of its exitance each voxel emits, ``(N,) float64``.

    * A voxel holding a pixel-centre sample is covered by its surface and
      emits fully: a closed furnace, a sphere interior, any voxel layer of a
      real surface then has B = E locally.  On the outline of an open
      surface its pixel centres lie on the edge and count half (a quarter at
      a right-angled corner): it emits that ``share``.  Crease voxels (a
      box's edges and corners, where the shares of three faces add to only
      3/4) emit fully.
    * A voxel with only edge samples of a surface's interior triangles (the
      second voxel layer of a curved surface) emits fully too.  One with
      only edge samples of outline triangles holds a sliver, a triangle
      smaller than a pixel, or the ring around an open surface: it emits
      the covered fraction of its column (``covered`` from the
      voxelizer, voxel^2; a voxel looks like ``1 / max|n_i|`` voxel^2 of its
      surface from afar).
    * Where ``rim`` is given (the voxels an outline edge of an emitter
      passes through, :func:`emitter_rims`), those emit the exact fraction
      ``rim_area / column`` instead (pixel centres round the outline to
      whole pixels, about half a voxel times the perimeter), scaled so that
      the emitter radiates exactly its mesh power (:func:`fill_rims`).
    * An emitter whose voxels would then radiate more than 1.5 times its
      mesh power ``E * mesh_area`` is smaller than its voxels (a light
      smaller than a voxel, a thin strip): all its voxels are scaled down to
      the mesh power.  A large emitter's surplus is the staircase of a real
      surface and stays.

    Parameters
    ----------
    normal : (N, 3) float32, covered, share : (N,) from the voxelizer (voxel^2, 1),
    crease : (N,) int8, material : (N,) int32, mesh_area : (M,) world units^2 per
    material, h : voxel size (world units), rim : (N,) bool, rim_area : (N,) voxel^2.
    """
    column = voxel_area(normal)
    # shares are sums of float32 sample weights: snap the whole ones
    share = np.where(share > 1.0 - 1e-5, 1.0, share)
    weight = np.where(crease > 0, 1.0, np.where(share > 0, np.minimum(share, 1.0), np.minimum(covered / column, 1.0)))
    if rim is not None:
        weight = np.where(rim, np.minimum(rim_area / column, 1.0), weight)
        weight = fill_rims(weight, column * h * h, rim, material, mesh_area)
    return scaled_to_mesh_power(weight, column * h * h, material, mesh_area)


def scaled_to_mesh_power(weight, area, material, mesh_area):
    """``weight (N,)`` with each emitter whose voxels would radiate more than 1.5 times its mesh power
    scaled to exactly its mesh power: it is smaller than its voxels.

    area : (N,) world units^2 one row stands for (its column), material : (N,) int,
    mesh_area : (M,) world units^2 per material.
    """
    power = np.bincount(material, weights=weight * area, minlength=len(mesh_area))
    too_big = power > 1.5 * mesh_area
    scale = np.where(too_big, mesh_area / np.where(power > 0, power, 1.0), 1.0)
    return weight * scale[material]


def element_emission_weights(normal, clipped, share, front):
    """Fraction of its material's exitance each surface element emits, ``(N,) float64``.

    An element whose piece holds pixel centres emits their pixel share, at
    most 1: a whole pixel inside a surface (every layer of a real surface has
    B = E locally: furnaces stay exact), half of one on an open outline
    through the voxel's centre.  One without (a sliver of the outline, a
    triangle smaller than a pixel) emits its area inside the cube over the
    column's, ``clipped / (1 / max|n_i|)``, at most 1.  Only the side the
    mesh's faces point to emits: an emitter is one-sided.

    normal : (N, 3) unit normals, clipped : (N,) voxel^2, share : (N,), front : (N,) bool
    (``workers.elements.Elements``).
    """
    column = voxel_area(normal)
    share = np.where(share > 1.0 - 1e-5, 1.0, share)  # sums of float32 shares: snap the whole ones
    weight = np.where(share > 0, np.minimum(share, 1.0), np.minimum(np.asarray(clipped, np.float64) / column, 1.0))
    return np.where(front, weight, 0.0)


def triangle_areas(triangles):
    """``(T,) float64`` area of each triangle of ``triangles (T, 3, 3)`` (world units^2)."""
    return 0.5 * np.linalg.norm(np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]), axis=1)
