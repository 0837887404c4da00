"""Voxels that lie inside a solid: what their lines see is the solid's inside.

A surface that runs under an object standing on it (the Cornell floor under
its blocks, a floor under a sofa) is voxelized all the same: its voxels under
the object are surface voxels whose centre lies inside a closed solid.  Every
line from such a voxel travels through the solid and first meets one of the
solid's own voxels *from behind* (``v . n_y > 0``: the line moves the way y
faces, so it arrives at y's back).  Taken at face value, ``B(I(x, v))`` then
hands the buried voxel the radiosity of the block's sunlit top, and the
voxels along the block's foot, half under it, come out several times too
bright against Mitsuba's patch means, and carry much of the edge voxels'
error.

What such a voxel stands for is the visible part of the surface in its cube
(at the block's foot, a strip of floor in the block's contact shadow; deeper
under it, nothing anyone sees), and its lines, which start inside the solid,
do not see what that part sees.  So a buried voxel keeps only the lines that
*escape*: those that meet a surface from the front beyond its
26-neighbourhood.  Its other lines (back hits, which crossed the solid;
misses, which slipped out through the staircase; hits next to it, on the
solid's shell or on its face in contact with the voxel's surface) see the
voxel itself, taken to be as bright as the inside of the solid around it:

    B(x) = E(x) + rho(x) s(x) (F(x) + W_own(x) B(x)),

with ``F(x)`` the weighted sum of B over the escaping lines and ``W_own(x)``
the weight of the others.  The sweeps solve this for B(x)
(``workers.propagate``), so the self-coupling, up to rho deep in a solid,
does not slow them down: the same fixed point, still an affine map with
non-negative coefficients and row sums at most rho.

* Deep under the block (:data:`SEALED`: back hits carry at least
  :data:`SEALED_FRACTION` of the weight) every line is taken as seeing the
  voxel, ``B = E / (1 - rho s W)``: black for a voxel that does not emit,
  and the gather does not even read the row: most of the default Cornell
  job's buried voxels.
* At the block's foot (:data:`PARTIAL`) the escaping lines see the room, and
  the others stand for the block's side next to the foot, about as dim as
  the strip of floor beside it: the structure of a real contact shadow.
  Taking every line of such a voxel as seeing the voxel itself would make
  it black (B = 0) where Mitsuba's patch is 0.02 to 0.5.  The living room's
  buried voxels are mostly of this kind (books that touch each other,
  curtains against the wall, shelves).
* Hits next to the voxel count as not escaping because of the coplanar
  contact: a box standing on a floor shares its bottom face's voxels with
  the floor, and where the bottom face wins a voxel, its lines go down out
  of the grid (B = 0.44 E / (1 - rho) in the touching-boxes furnace).  Partial
  floor voxels beside it that took those hits at face value would put the
  visible floor around the box low (tests/test_stability.py, the
  touching-boxes furnace).
* In a closed furnace (uniform E and rho) a buried voxel stays exactly
  ``E / (1 - rho)``, as every visible voxel does, so the lines that slip into
  hidden voxels lose nothing.  Black back hits would not keep this: the
  furnace with touching boxes in the tests would lose most of the light of
  its hidden voxels, and some of the visible ones that see them.
* Cost.  A partial row is read entry by entry with two random reads per
  entry (the hit's normal and position), which slows the living room's
  sweeps; marking back hits in the store instead would make it much larger
  (a large share of the living room's entries are back hits).

A back hit is not always a buried voxel's: at a concave corner or a crease
a line from a voxel in the open can meet a neighbour's back through the
staircase of two voxel layers, and there the neighbour's B is the best guess
at hand (changing every back hit would darken every Cornell surface).
So the rule is per voxel: a voxel whose back hits carry more than
:data:`BURIED_FRACTION` of its cosine-weighted solid angle is *buried*; every
other voxel keeps its lines as they are.  On the default Cornell job the
buried voxels are the floor under the blocks, and few voxels have back-hit
fractions far from both 0 and 1, so the threshold is not a fine line.

Both visibility methods sum, per voxel, the weight of its back hits into
``visibility/back_weight`` with :func:`back_weight`: :func:`back_weight_rows`
over the walk's rows (:func:`back_hit_weight` tests each hit with
:func:`is_back`), and ``workers.parallel_lines.voxel_major`` as it lays out
a parallel-lines shard (the trace has flagged the back hits with the same
:func:`is_back`).  The stage compares the sum with the voxel's total weight
and stores ``visibility/buried``.  Integer dot products decide a back hit,
as in the visibility pass; the weights are float64 (cosine times solid angle).
"""

import numpy as np

from workers.jit import index, kernel

# A voxel is buried when more than this fraction of its cosine-weighted
# solid angle ends on the back of a surface ...
BURIED_FRACTION = 0.5
# ... and sealed when this much does: the few lines that escape (under 1% of
# the weight) are taken to see the voxel too, so its row is never read.
SEALED_FRACTION = 0.99
# values of ``visibility/buried``
OPEN, SEALED, PARTIAL = 0, 1, 2


@kernel(inline="always")
def is_back(s0, s1, s2, nq, y):
    # the line of direction s (pointing away from x) meets voxel y from behind
    if y < 0:
        return False
    iy = index(y)
    return s0 * np.int64(nq[iy, 0]) + s1 * np.int64(nq[iy, 1]) + s2 * np.int64(nq[iy, 2]) > 0


@kernel(inline="always")
def back_hit_weight(v0, v1, v2, dot, nlen, solid, nq, y):
    """``cos(theta) A(v)`` of the line v from x if it meets voxel y (MISS: never) from behind, else 0.

    ``dot = v . n_x > 0`` and ``nlen = |n_x|``, ``solid = A(v)`` in sr.  For
    the walk's rows; ``workers.parallel_lines.voxel_major`` calls
    :func:`back_weight` itself on the hits the trace flagged, so both methods
    add the very same floats.
    """
    if not is_back(v0, v1, v2, nq, y):
        return 0.0
    return back_weight(dot, nlen, np.sqrt(np.float64(v0 * v0 + v1 * v1 + v2 * v2)), solid)


@kernel(inline="always")
def back_weight(dot, nlen, vlen, solid):
    """``cos(theta) A(v)`` of a back hit: ``dot = v . n_x > 0``, ``nlen = |n_x|``, ``vlen = |v|``, ``solid = A(v)`` sr."""
    return dot / (nlen * vlen) * solid


@kernel
def back_weight_rows(hits, start, nq, offsets, solid_angle):
    """Back-hit weight of the walk's rows ``hits`` (voxels ``start .. start + len(hits) - 1``).

    Parameters
    ----------
    hits : (n, W) int32, I(x, v) over x's front directions in sphere order
    start : int, voxel id of row 0
    nq : (N, 3) int integer normals; offsets : (D, 3) int32; solid_angle : (D,) float64 sr

    Returns
    -------
    (n,) float64 : sum over x's front directions v whose line meets a voxel
        from behind of ``cos(theta) * A(v)`` (sr).
    """
    n = hits.shape[0]
    out = np.zeros(n)
    for r in range(n):
        x = start + r
        n0 = np.int64(nq[x, 0])
        n1 = np.int64(nq[x, 1])
        n2 = np.int64(nq[x, 2])
        nlen = np.sqrt(np.float64(n0 * n0 + n1 * n1 + n2 * n2))
        col = 0
        total = 0.0
        for d in range(offsets.shape[0]):
            v0 = np.int64(offsets[d, 0])
            v1 = np.int64(offsets[d, 1])
            v2 = np.int64(offsets[d, 2])
            dot = v0 * n0 + v1 * n1 + v2 * n2
            if dot <= 0:
                continue
            y = hits[r, col]
            total += back_hit_weight(v0, v1, v2, dot, nlen, solid_angle[d], nq, y)
            col += 1
        out[r] = total
    return out


def buried_voxels(back_weight, sums):
    """``(N,) int8``: OPEN, or SEALED / PARTIAL for a voxel whose back hits carry more than BURIED_FRACTION of its weight.

    back_weight : (N,) float64 sr, from the kernels above summed over shards
    sums : (N,) float64 sr, each voxel's sum of ``cos(theta) * A(v)`` over its
        front directions (``workers.propagate.weight_scales``)
    """
    back_weight = np.asarray(back_weight, np.float64)
    sums = np.asarray(sums, np.float64)
    out = np.full(back_weight.shape, OPEN, np.int8)
    buried = back_weight > BURIED_FRACTION * sums
    out[buried] = PARTIAL
    out[buried & (back_weight >= SEALED_FRACTION * sums)] = SEALED
    return out
