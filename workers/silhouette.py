"""An emitter's voxels seen edge-on: the open sides of their cubes.

A line meets a voxel wherever it crosses the voxel's cube, so from direction
``v`` a voxel on its own shows the cube's whole silhouette, ``sum_k |v_k|``
(in units of ``h^2 / |v|``), where the piece of surface it stands for shows
``|n . v|`` times its area.  Inside a surface the neighbours cover a voxel's
side faces and the lines meet only its faces across the surface, which is
right: a flat layer of voxels shows exactly its projected area.  On the open
outline of a surface (a floating panel's edge), and all over a surface
smaller than a voxel, the side faces show too.  An emitter there gave its
receivers light through cube faces it does not have: a 0.3 x 0.2 light in one
0.5 voxel gave the floor below 1.83 times its power, though the voxel emits
exactly the light's power (``workers.emission.emission_weights``).  Such
voxels shoot their light instead of being gathered (``workers.shoot``).

A side is *open* where the surface does not go on across it: for each axis
``k`` other than the normal's dominant axis ``a``, the face at ``+e_k`` (or
``-e_k``) is open when none of the nine voxels across it (``y + e_k`` and its
eight neighbours in the plane of that face) is a surface voxel.  A digital
plane steps by at most one voxel along ``a`` from one column to the next, and
a curved surface voxelized triangle by triangle along different axes is
26-connected, so inside any surface one of the nine is there: a closed
furnace, a sphere's inside, a light set into its ceiling (the Cornell box)
have no open side at all.  Faces along ``a`` are the surface's own.  Crease
voxels (a box's edges) hold two faces of their surface and are left out:
their side faces are the other face's.
"""

import numpy as np

from workers.octree import EMPTY, occupancy_ids


def open_sides(ijk, nq, children, depth, candidates):
    """Open sides of the ``candidates`` voxels, ``(N,) uint8``: bit ``2k`` for ``+e_k``, ``2k + 1`` for ``-e_k``.

    Parameters
    ----------
    ijk : (N, 3) int32 voxel coordinates, nq : (N, 3) int32 integer normals
    children, depth : the occupancy octree (``workers.octree``)
    candidates : (N,) bool, the voxels to test (the emitters, creases left out)

    Another surface within a voxel of a side closes it too: the correction
    is only made where nothing is there.
    """
    ijk = np.asarray(ijk, np.int64)
    sides = np.zeros(len(ijk), np.uint8)
    ids = np.flatnonzero(candidates)
    if len(ids) == 0:
        return sides
    size = 1 << depth
    a = np.abs(np.asarray(nq)[ids]).argmax(axis=1)  # dominant axis of each normal
    eye = np.eye(3, dtype=np.int64)
    for k in range(3):
        i, j = [m for m in range(3) if m != k]
        for bit, sign in ((2 * k, 1), (2 * k + 1, -1)):
            found = np.zeros(len(ids), bool)
            for si in (-1, 0, 1):
                for sj in (-1, 0, 1):
                    p = ijk[ids] + sign * eye[k] + si * eye[i] + sj * eye[j]
                    inside = ((p >= 0) & (p < size)).all(axis=1)
                    got = np.full(len(ids), EMPTY, np.int64)
                    if inside.any():
                        got[inside] = occupancy_ids(children, depth, np.ascontiguousarray(p[inside], np.int64))
                    found |= got != EMPTY
            open_ = ~found & (a != k)
            sides[ids[open_]] |= np.uint8(1 << bit)
    return sides
