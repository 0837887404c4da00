"""Direct light of an emitter's outline and of small emitters, shot from the emitter along the walk's lines.

The sweeps gather: x takes ``B(I(x, v))`` over its directions, and a line
meets a voxel wherever it crosses the voxel's cube.  Inside a surface the
neighbours cover a voxel's side faces, so a layer of voxels shows exactly
its projected area.  On the open outline of an emitter (a floating panel's
edge, all of a light smaller than a voxel, ``workers.silhouette``) the side
faces show too: a 0.3 x 0.2 light in one 0.5 voxel gave the floor below 1.83
times its power (the walk; 2.14 times with parallel lines), although the
voxel emits exactly the light's power.  Parallel lines add their own error:
a family's line holds up to two cells of a slab, so a light of three voxels
in a row (0.08, 0.8 and 0.08 of E) was met mostly at its dim ends and gave
0.63 of its irradiance.

So those voxels, and all of an emitter of a few voxels (the parallel lines'
gather also met a small emitter's inside too seldom behind its shot
outline), do not send their emitted light through the gather.  Each shoots
it instead, once, before the sweeps: from emitter voxel x along every
direction v of its front hemisphere, the line of the walk (``workers.lines.
first_hit``, the paper's integer line through the octree) carries the power

    E(x) a(x) w(x, v) f,    w(x, v) = s(x) cos(theta(x, v)) A(v),

to the voxel y it meets first, which gets it as irradiance over its own area
a(y).  ``a = 1 / max|n_i|`` voxel^2 is the area of surface one voxel stands
for (a digital plane has one voxel per column along its dominant axis) and
``s(x)`` the per-voxel factor of the sweeps' weights, so the weights of x's
lines sum to 1: x sends out ``E(x) a(x)``, the power ``workers.emission.
emission_weights`` gave it, with the cosine law of its normal, whatever its
cube looks like.  ``f`` (:func:`centre_factor`) moves each line's share from
the receiver's near face to its centre; it averages out to about 1 (1.0067
of the power delivered to a floor under a light).  The sweeps then gather
only the reflected part of a shot voxel's B.

A line reaches y's front hemisphere only where ``v . n_y < 0``: one that
meets y from behind or edge-on delivers nothing (y's gather never looks
that way), so a shot emitter is one-sided, and so do lines that leave the
grid, lines into a solid (the walk returns x itself, ``workers.lines.
into_solid``) and lines the buried rule drops at the receiver
(``workers.buried``: none of a SEALED voxel, only the escaping ones of a
PARTIAL voxel).  Only OPEN voxels shoot.
"""

from typing import NamedTuple

import numpy as np
from numba import prange

from workers.buried import OPEN, PARTIAL, SEALED
from workers.bundles import DirectionWeights, Octree, Shot, VoxelSet
from workers.jit import index, kernel
from workers.element_lines import element_hit
from workers.lines import NO_DIRECTION, first_hit
from workers.propagate import _escapes


@kernel(parallel=True)
def shoot_lines(children, depth, dims, ijk, nq, crease, offsets, ids):
    """I(x, v) of the voxels ``ids`` for every direction of the sphere.

    Parameters
    ----------
    children, depth, dims, ijk, nq, crease : the scene, as
        ``workers.visibility.trace_rows`` takes them
    offsets : (D, 3) int32 discrete-sphere directions
    ids : (M,) int64 voxel ids

    Returns
    -------
    hits : (M, D) int32, column d for direction d (sphere order): the voxel
        met, MISS, or NO_DIRECTION where ``v_d . nq_x <= 0`` (not traced).
    """
    octree = Octree(children, depth, dims)
    vox = VoxelSet(ijk, nq, crease)
    m = ids.shape[0]
    hits = np.full((m, offsets.shape[0]), NO_DIRECTION, np.int32)
    for r in prange(m):
        x = ids[r]
        for d in range(offsets.shape[0]):
            v0 = np.int64(offsets[d, 0])
            v1 = np.int64(offsets[d, 1])
            v2 = np.int64(offsets[d, 2])
            if v0 * nq[x, 0] + v1 * nq[x, 1] + v2 * nq[x, 2] > 0:
                hits[r, d] = first_hit(octree, vox, x, (v0, v1, v2))
    return hits


@kernel(inline="always")
def centre_factor(x, y, v0, v1, v2, ijk, nq):
    """``K(c_y) / K(p)`` for the line from voxel x's centre along v that meets voxel y at ``p``, or 0.

    ``K(q) = cos(theta_x) cos(theta_y) / |q - c_x|^2`` at a point q, with
    x's and y's normals; ``p`` is where the line enters y's cube, ``c_y``
    y's centre.  A receiver's cube stands half a voxel out of its surface
    toward the light, and the lines y meets are those through its near face:
    ``w / K(p)`` sums over them to the area they measure, so with this
    factor y gets the light at its centre, ``E a(x) K(c_y) / pi``, over that
    area (for a floor 8 voxels under a light, its near faces took 5.7%
    more of the light's power than the surface through the centres, in the
    pipeline's small-light scene; 1.5% on the wider floor of tests/test_shoot.py).  The
    walk's gather does the same on its side: a small emitter's cube shows
    its silhouette about its centre.

    0 where the line enters y's cube only past y's tangent plane (``t_in >
    t_c``: through the side of a receiver's outline, under its surface, so it
    never crossed the surface y stands for), and where either centre lies
    behind the other's tangent plane.
    """
    ix = index(x)
    iy = index(y)
    d0 = np.float64(ijk[iy, 0] - ijk[ix, 0])
    d1 = np.float64(ijk[iy, 1] - ijk[ix, 1])
    d2 = np.float64(ijk[iy, 2] - ijk[ix, 2])
    m0 = np.float64(nq[iy, 0])
    m1 = np.float64(nq[iy, 1])
    m2 = np.float64(nq[iy, 2])
    l0 = np.float64(nq[ix, 0])
    l1 = np.float64(nq[ix, 1])
    l2 = np.float64(nq[ix, 2])
    vy = v0 * m0 + v1 * m1 + v2 * m2  # < 0: the line meets y's front
    vx = v0 * l0 + v1 * l1 + v2 * l2  # > 0: a front direction of x
    dy = d0 * m0 + d1 * m1 + d2 * m2
    dx = d0 * l0 + d1 * l1 + d2 * l2
    if vy >= 0.0 or vx <= 0.0 or dy >= 0.0 or dx <= 0.0:
        return 0.0
    t_c = dy / vy
    t_in = 0.0
    for k in range(3):
        vk = np.float64(v0 if k == 0 else (v1 if k == 1 else v2))
        dk = d0 if k == 0 else (d1 if k == 1 else d2)
        if vk != 0.0:
            t_in = max(t_in, (dk - (0.5 if vk > 0 else -0.5)) / vk)
    if t_in > t_c:
        return 0.0
    vv = np.float64(v0 * v0 + v1 * v1 + v2 * v2)
    dd = d0 * d0 + d1 * d1 + d2 * d2
    return (dx * -dy / (dd * dd)) * (t_in * t_in * vv * vv / (vx * -vy))


@kernel
def shot_irradiance(shot, dirs, vox, scale, emit, area, buried, out):
    """Add the irradiance the shot lines ``shot.hits`` of voxels ``shot.ids`` deliver to ``out`` ``(N, 3)``, W/m^2.

    ``out[y] += E(x) a(x) w(x, v) f / a(y)`` for each line of x that meets y in
    y's front hemisphere (module docstring), ``f`` from :func:`centre_factor`.
    ``shot``: a Shot (``workers.bundles``), whose ``ids`` must be OPEN voxels
    (``workers.buried``): a buried voxel's lines see itself, so the
    propagation does not shoot from one.  ``dirs``: DirectionWeights, offsets
    and ``wdir (D,) = A(v) / |v|``; ``vox``: VoxelSet (ijk, nq; crease is not
    read); ``scale (N,)``: the sweeps' per-voxel factor
    (``workers.propagate.weight_scales``), so ``w = scale[x] (v . nq_x)
    wdir[d]``; ``emit (N, 3)`` W/m^2, ``area (N,)`` voxel^2, ``buried (N,)``
    the receivers' state: none of a SEALED voxel's lines, only the escaping
    ones of a PARTIAL voxel.

    Returns the power delivered, ``(3,)`` in W per voxel^2 (the rest left the
    grid, met a surface from behind, or passed its receiver's surface).
    """
    ids, hits = shot
    offsets, wdir = dirs
    ijk, nq = vox.ijk, vox.nq
    sent = np.zeros(3)
    for r in range(ids.shape[0]):
        x = ids[r]
        ix = index(x)
        p = area[ix] * scale[ix]
        for d in range(offsets.shape[0]):
            y = hits[r, d]
            if y < 0 or y == x:
                continue
            iy = index(y)
            v0 = np.int64(offsets[d, 0])
            v1 = np.int64(offsets[d, 1])
            v2 = np.int64(offsets[d, 2])
            if buried[iy] == SEALED or (buried[iy] == PARTIAL and not _escapes(y, x, -v0, -v1, -v2, nq, ijk)):
                continue
            f = centre_factor(x, y, v0, v1, v2, ijk, nq)
            if f == 0.0:
                continue  # met from behind or edge-on, or past its surface
            w = p * (v0 * nq[ix, 0] + v1 * nq[ix, 1] + v2 * nq[ix, 2]) * wdir[d] * f
            for c in range(3):
                out[iy, c] += w * emit[ix, c] / area[iy]
                sent[c] += w * emit[ix, c]
    return sent


# An emitting material of fewer voxels shoots all of them, not only those with
# open sides: the parallel lines' gather meets the inside of such an emitter
# too seldom.  A line of a family holds up to two cells of a slab, and where
# the first is a shot voxel of the outline it hides the one behind it
# (``python -m bench.small_light --panel`` measures a panel's irradiance).
SMALL_EMITTER_VOXELS = 32
# Shooters per batch of shot lines: the hits of one batch are (batch, D) int32.
SHOOT_BATCH = 1024


def shooters(sides, emitting, material, n_materials, buried):
    """``(N,) bool``: the emitter voxels that shoot their emitted light.

    Those with open sides (``sides (N,)`` from ``workers.silhouette.
    open_sides``, nonzero where open) and all of an emitter of fewer than
    SMALL_EMITTER_VOXELS voxels, of the OPEN voxels (``buried (N,) int8``).
    ``emitting (N,) bool``, ``material (N,) int32``, ``n_materials`` M.
    """
    counts = np.bincount(material[emitting], minlength=n_materials)
    return ((sides != 0) | (emitting & (counts[material] < SMALL_EMITTER_VOXELS))) & (buried == OPEN)


class ShotScene(NamedTuple):
    """What the shot reads: the octree and voxels as ``shoot_lines`` takes them, the weights as ``shot_irradiance``."""

    children: np.ndarray  # (nodes, 8) int32
    depth: int
    dims: np.ndarray  # (3,) int64
    ijk: np.ndarray  # (N, 3) int32
    nq: np.ndarray  # (N, 3) int32
    crease: np.ndarray  # (N,) int8
    area: np.ndarray  # (N,) float64 voxel^2 (workers.emission.voxel_area)
    offsets: np.ndarray  # (D, 3) int32
    wdir: np.ndarray  # (D,) float64
    scale: np.ndarray  # (N,) float64
    elements: object = None  # ElementSet: the walk's surface elements shoot along their own lines


@kernel(parallel=True)
def shoot_element_lines(octree, el, offsets, ids):
    """:func:`shoot_lines` for surface elements (``workers.element_lines.element_hit``): ``(M, D) int32``."""
    nq = el.nq
    m = ids.shape[0]
    hits = np.full((m, offsets.shape[0]), NO_DIRECTION, np.int32)
    for r in prange(m):
        x = ids[r]
        if el.traced[x] == 0:
            continue
        for d in range(offsets.shape[0]):
            v0 = np.int64(offsets[d, 0])
            v1 = np.int64(offsets[d, 1])
            v2 = np.int64(offsets[d, 2])
            if v0 * nq[x, 0] + v1 * nq[x, 1] + v2 * nq[x, 2] > 0:
                hits[r, d] = element_hit(octree, el, x, (v0, v1, v2))
    return hits


def shoot_emitters(scene: ShotScene, emit, shot, buried, batch=SHOOT_BATCH):
    """Irradiance ``(N, 3)`` W/m^2 the ``shot (N,) bool`` voxels' emitted light gives each voxel.

    Each shot voxel (OPEN, see ``workers.buried``) sends its power along the
    walk's line of every front direction of the sphere, in batches of
    ``batch`` voxels.  ``emit (N, 3)`` W/m^2, ``buried (N,) int8``.

    Returns ``(irradiance, lines, share)``: the lines shot, and the share of
    the shot voxels' power E a that reached a receiver's front (None when
    they have no power).
    """
    ids = np.flatnonzero(shot).astype(np.int64)
    out = np.zeros((len(scene.ijk), 3))
    sent = np.zeros(3)
    lines = 0
    for i in range(0, len(ids), batch):
        chunk = ids[i : i + batch]
        if scene.elements is not None:
            hits = shoot_element_lines(Octree(scene.children, scene.depth, scene.dims), scene.elements,
                                       scene.offsets, chunk)
        else:
            hits = shoot_lines(scene.children, scene.depth, scene.dims, scene.ijk, scene.nq, scene.crease,
                               scene.offsets, chunk)
        lines += int(np.count_nonzero(hits != NO_DIRECTION))
        sent += shot_irradiance(Shot(chunk, hits), DirectionWeights(scene.offsets, scene.wdir),
                                VoxelSet(scene.ijk, scene.nq, scene.crease), scene.scale, emit, scene.area, buried, out)
    power = float((emit[ids] * scene.area[ids, None]).sum())
    return out, lines, (float(sent.sum()) / power if power > 0 else None)
