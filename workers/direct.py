"""Direct light by sampling the emitters: each receiving element's irradiance from explicit points on the lights.

The gather along a fixed direction set sees a light through the same
directions from every voxel, so the direct light of a receiver flickers from
voxel to voxel in a pattern tied to that set (a plaid on a floor under a
panel).  Here every receiver takes its direct irradiance from points on the
emitters' surface instead:

* the emitter elements are grouped into **strata**: cubes of ``block``
  voxels, ``block`` the smallest power of two that leaves at most the
  requested number of strata (:func:`emitter_strata`);
* for each stratum a receiver draws points, each on an element of the stratum
  chosen in proportion to its power (stratified over the draws) and uniformly
  on that element's square (its column area about its anchor, in its plane):
  the estimate ``P_s (E_j / mean E_j) cos cos / (pi r^2)``, ``P_s`` the
  stratum's power, is unbiased, and the strata make it a stratified one; a
  receiver draws ``(NEAR size / distance)^2`` points in a stratum, at least
  ``ceil(samples / S)`` and at most :data:`MAX_PER_STRATUM` (or that floor, if higher);
* one visibility ray per point, through the octree by the sensors' rule
  (``workers.render._seen_from``): it meets a surface only where it crosses the
  plane of an element inside that element's voxel, so a point's light is
  blocked only by what the ray really crosses, not by a voxel it grazes.  The
  point counts when the ray meets an emitting element of its stratum.

The draws come from a counter-based hash of (receiver, stratum, draw), so a
job's direct light is the same on every run and every machine: a resumed job
ends bit for bit as an uninterrupted one.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import prange

from workers.bundles import Octree, Shading
from workers.elements import ANCHOR_SCALE
from workers.jit import kernel
from workers.render import BLOCKED, _seen_from, frames
from workers.octree import EMPTY

# Bump when the sampling rule changes: propagation checkpoints of another rule are not resumed
RULE = 3

# At most this many points a receiver draws in one stratum (a receiver very near a light)
MAX_PER_STRATUM = 64
# A receiver draws (NEAR * size / distance)^2 points in a stratum, at least one: the geometric term
# varies across a stratum as its size over the distance
NEAR = 4.0


class EmitterStrata(NamedTuple):
    """The emitter elements grouped for sampling (:func:`emitter_strata`).

    Fields
    ------
    start : (S + 1,) int64, stratum s holds ``member[start[s]:start[s + 1]]``
    member : (K,) int64 emitter element ids, by stratum
    cdf : (K,) float64 within each stratum, the cumulative share of its power up to and with each member
    power : (S,) float64 voxel^2 W/m^2, the stratum's power: its members' columns times the mean of their E
    centre : (S, 3) float64 grid coordinates, its area-weighted centre
    size : (S,) float64 voxels, the stratum's extent (the block's diagonal)
    emit : (K, 3) float64 each member's emitted exitance over its mean across the channels (its colour)
    point : (K, 3) float64 grid coordinates, each member's anchor point
    normal : (K, 3) float64 its unit normal; t_axis, u_axis : (K, 3) two unit axes of its plane
    side : (K,) float64 voxels, the side of its square (the square root of its column)
    stratum_of : (N,) int32 every element's stratum, -1 for those that do not emit
    """

    start: np.ndarray
    member: np.ndarray
    cdf: np.ndarray
    power: np.ndarray
    centre: np.ndarray
    size: np.ndarray
    emit: np.ndarray
    point: np.ndarray
    normal: np.ndarray
    t_axis: np.ndarray
    u_axis: np.ndarray
    side: np.ndarray
    stratum_of: np.ndarray


def emitter_strata(emit, column, ijk, anchor, normals, strata=64) -> EmitterStrata:
    """Group the emitting elements into at most ``strata`` cubes of a power-of-two side.

    Parameters
    ----------
    emit : (N, 3) W/m^2 every element's emitted exitance (0 for those that do not emit)
    column : (N,) voxel^2 the area each element stands for (``workers.emission.voxel_area``)
    ijk : (N, 3) int their voxels; anchor : (N, 3) int32 their anchors (``workers.elements.ANCHOR_SCALE``)
    normals : (N, 3) their normals (any length > 0)
    strata : the most strata
    """
    n = len(emit)
    ids = np.flatnonzero(np.asarray(emit).max(axis=1) > 0) if n else np.zeros(0, np.int64)
    stratum_of = np.full(n, -1, np.int32)
    if len(ids) == 0:
        z3 = np.zeros((0, 3))
        return EmitterStrata(np.zeros(1, np.int64), ids.astype(np.int64), np.zeros(0), np.zeros(0), z3, np.zeros(0),
                             z3, z3, z3, z3, z3, np.zeros(0), stratum_of)
    cells = np.asarray(ijk, np.int64)[ids]
    block = 1
    while True:
        keys = np.unique(cells // block, axis=0, return_inverse=True)[1].ravel()
        if keys.max() + 1 <= max(1, int(strata)):
            break
        block *= 2
    order = np.argsort(keys, kind="stable")
    member, keys = ids[order].astype(np.int64), keys[order]
    s = int(keys.max()) + 1
    start = np.searchsorted(keys, np.arange(s + 1)).astype(np.int64)
    a = np.asarray(column, np.float64)[member]
    e = np.asarray(emit, np.float64)[member]
    point = np.asarray(ijk, np.float64)[member] + 0.5 + np.asarray(anchor, np.float64)[member] / ANCHOR_SCALE
    area = np.add.reduceat(a, start[:-1])
    centre = np.add.reduceat(point * a[:, None], start[:-1]) / area[:, None]
    # members are drawn in proportion to their power (area times the mean of E over the channels), so a
    # light's dim rim costs no variance; each draw is weighed by its stratum's power over the member's
    w = a * e.mean(axis=1)
    power = np.add.reduceat(w, start[:-1])
    within = np.cumsum(w) - np.repeat(np.concatenate([[0.0], np.cumsum(w)[start[1:-1] - 1]]), np.diff(start))
    cdf = within / np.repeat(power, np.diff(start))
    normal = np.asarray(normals, np.float64)[member]
    normal = normal / np.linalg.norm(normal, axis=1, keepdims=True)
    fr = frames(normal)
    stratum_of[member] = keys
    return EmitterStrata(start, member, cdf, power, centre, np.full(s, math.sqrt(3.0) * block),
                         np.ascontiguousarray(e / e.mean(axis=1)[:, None]), point, normal,
                         np.ascontiguousarray(fr[:, 0]), np.ascontiguousarray(fr[:, 1]), np.sqrt(a), stratum_of)


@kernel(inline="always")
def _mix(x):
    # splitmix64's finalizer: a counter-based hash, so draws need no state
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


@kernel(inline="always")
def _uniform(i, s, k, c):
    # a uniform draw in [0, 1) for receiver i, stratum s, draw k, coordinate c
    x = _mix(np.uint64(i) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(s) * np.uint64(0xD1B54A32D192ED03)
             + np.uint64(k) * np.uint64(0x8CB92BA72F3D8DD7) + np.uint64(c))
    return (x >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@kernel(parallel=True)
def _direct_kernel(octree, shading, points, normals, active, strata, per):
    n = points.shape[0]
    out = np.zeros((n, 3))
    n_strata = strata.power.shape[0]
    for i in prange(n):
        if not active[i]:
            continue
        cell = np.empty(3, np.int64)
        o = np.empty(3)
        d = np.empty(3)
        p = points[i]
        nx, ny, nz = normals[i, 0], normals[i, 1], normals[i, 2]
        e0 = 0.0
        e1 = 0.0
        e2 = 0.0
        for s in range(n_strata):
            c0 = strata.centre[s, 0] - p[0]
            c1 = strata.centre[s, 1] - p[1]
            c2 = strata.centre[s, 2] - p[2]
            dist = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
            ratio = NEAR * strata.size[s] / max(dist, 1e-9)
            m = max(per, min(MAX_PER_STRATUM, int(math.ceil(ratio * ratio))))
            lo = strata.start[s]
            hi = strata.start[s + 1]
            t0 = 0.0
            t1 = 0.0
            t2 = 0.0
            for k in range(m):
                # a member in proportion to its power (the cdf, stratified over the m draws), a point
                # uniform on its square
                u = (k + _uniform(i, s, k, 0)) / m
                a = lo
                b = hi - 1
                while a < b:
                    mid = (a + b) // 2
                    if strata.cdf[mid] > u:
                        b = mid
                    else:
                        a = mid + 1
                j = a
                side = strata.side[j]
                fa = (_uniform(i, s, k, 1) - 0.5) * side
                fb = (_uniform(i, s, k, 2) - 0.5) * side
                q0 = strata.point[j, 0] + fa * strata.t_axis[j, 0] + fb * strata.u_axis[j, 0] - p[0]
                q1 = strata.point[j, 1] + fa * strata.t_axis[j, 1] + fb * strata.u_axis[j, 1] - p[1]
                q2 = strata.point[j, 2] + fa * strata.t_axis[j, 2] + fb * strata.u_axis[j, 2] - p[2]
                r2 = q0 * q0 + q1 * q1 + q2 * q2
                if r2 == 0.0:
                    continue
                r = math.sqrt(r2)
                cp = (q0 * nx + q1 * ny + q2 * nz) / r
                ce = -(q0 * strata.normal[j, 0] + q1 * strata.normal[j, 1] + q2 * strata.normal[j, 2]) / r
                if cp <= 0.0 or ce <= 0.0:
                    continue
                d[0] = q0 / r
                d[1] = q1 / r
                d[2] = q2 / r
                seen = _seen_from(octree, p, d, shading, cell, o)
                if seen == EMPTY or seen == BLOCKED or strata.stratum_of[seen] != s:
                    continue
                g = cp * ce / (math.pi * r2)
                t0 += g * strata.emit[j, 0]
                t1 += g * strata.emit[j, 1]
                t2 += g * strata.emit[j, 2]
            w = strata.power[s] / m
            e0 += t0 * w
            e1 += t1 * w
            e2 += t2 * w
        out[i, 0] = e0
        out[i, 1] = e1
        out[i, 2] = e2
    return out


def direct_irradiance(children, depth, dims, ijk, normals, count, anchor, emit, column, active=None, strata=64):
    """``(N, 3)`` W/m^2 every element's direct irradiance from the emitters, sampled over their area.

    Parameters
    ----------
    children, depth, dims : the job's octree (its leaves hold each voxel's first element) and grid dims
    ijk : (N, 3) int the elements' voxels; normals : (N, 3) their normals; count : (N,) int32, at a
        voxel's first element its number of elements; anchor : (N, 3) int32 (``workers.elements``)
    emit : (N, 3) W/m^2 the elements' emitted exitance; column : (N,) voxel^2 the area each stands for
    active : (N,) bool the receivers to compute (others get 0), default all
    strata : the most strata of emitters (:func:`emitter_strata`), and the fewest points a receiver draws: at
        least ``ceil(strata / S)`` in each of the S strata, more in those it is near

    A receiver sits at its anchor, on its own plane, so its rays never meet
    its own element; a light's element gets what the other lights give it.
    """
    n = len(ijk)
    if n == 0:
        return np.zeros((0, 3))
    st = emitter_strata(emit, column, ijk, anchor, normals, strata)
    if len(st.member) == 0:
        return np.zeros((n, 3))
    nrm = np.asarray(normals, np.float64)
    nrm = np.ascontiguousarray(nrm / np.linalg.norm(nrm, axis=1, keepdims=True))
    count = np.ascontiguousarray(count, np.int32)
    anchor = np.ascontiguousarray(anchor, np.int32)
    shading = Shading(np.zeros((n, 3), np.float32), nrm.astype(np.float32), np.zeros((4, 3)), 1.5, 4, count, anchor)
    octree = Octree(np.ascontiguousarray(children, np.int32), np.int64(depth), np.asarray(dims, np.int64).reshape(3))
    points = np.asarray(ijk, np.float64) + 0.5 + anchor / ANCHOR_SCALE
    active = np.ones(n, bool) if active is None else np.ascontiguousarray(active, bool)
    per = max(1, -(-int(strata) // len(st.power)))  # ceil(strata / S): at least ``strata`` draws in all
    return _direct_kernel(octree, shading, np.ascontiguousarray(points), nrm, active, st, per)


def near_creases(ijk, crease):
    """``(N,) bool``: the voxels ``ijk (N, 3)`` that are a crease voxel (``crease (N,) bool``) or one of its 26
    neighbours."""
    ijk = np.asarray(ijk, np.int64)
    if not crease.any():
        return np.zeros(len(ijk), bool)

    def key(c):
        return (c[:, 0] * 65536 + c[:, 1]) * 65536 + c[:, 2]

    c = ijk[crease]
    near = np.concatenate([key(c + np.array(o, np.int64) - 1) for o in np.ndindex(3, 3, 3)])
    return np.isin(key(ijk), near)
