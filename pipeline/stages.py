"""The four stages: voxelize -> visibility -> propagate -> render.

Each stage reads what the previous one left in the job store and writes its
own arrays; ``pipeline/job.py`` calls them top to bottom.  The numeric work is
in ``workers/``; this module moves arrays between the store, dask and the
kernels.
"""

from __future__ import annotations

import concurrent.futures
import hashlib
import math
import os
import time
import types
import warnings
from dataclasses import dataclass

import numpy as np

from pipeline.config import JobConfig
from pipeline.progress import Progress, say
from pipeline.scene import load_scene
from pipeline.stores import (
    CheckpointWriter,
    JobDir,
    create_back_weight,
    create_visibility,
    drop_other_visibility_markers,
    load_checkpoint,
    remove_path,
    shards_done,
    write_array,
)
from workers import jit
from workers.bundles import (Chunk, DirectionPairs, DirectionWeights, Gathered, Octree, RowScratch, Shot, SweepTerms,
                             VoxelSet)
from workers.grid import Grid, grid_for_bounds
from workers.lines import NORMAL_SCALE, quantize_normals
from workers.coverage import crease_normals, outline_coverage
from workers.octree import build_octree, depth_for, morton_order
from workers.accelerate import anderson_mix, extrapolate, ratio_bounds, remaining_error
from workers.propagate import direction_weights, gauss_seidel_rows, jacobi_rows, weight_scales
from workers.silhouette import open_sides
from workers.sphere import direction_solid_angles, discrete_sphere
from workers.buried import OPEN, back_weight_rows, buried_voxels
from workers.visibility import front_counts, trace_rows
from workers.voxelize import outline_edges, voxelize

# Bump when the line walk or its own-surface rule changes: stores traced by
# an older walk must not be reused.
VISIBILITY_VERSION = "walk-6"  # 5: visibility/back_weight; 6: lines into a solid see x (workers.lines.into_solid)
# The same for the parallel-lines pass (workers/parallel_lines.py).
PARALLEL_VERSION = "parallel-6"  # 4: voxel-major rows, visibility/line_heads; 5: back_weight; 6: into_solid
# Parallel method, pairs_per_shard = 0: about this many entries per task
# (128 MB of int32 before compression), so a task's output fits in memory
# next to the scene while a shard still takes seconds, not minutes.  Twice
# the 2**24 of before 12-18 (34 pairs a shard at the paper's scale instead of
# 17): a stored row then holds about 34 entries of a voxel, not 17, and the
# gather's work per row (normal, weights, buried test, the sum's store) is
# shared by twice the entries (README, The paper's experiment).
SHARD_ENTRIES = 1 << 25
# Voxels whose samples' normals stray more than 18 degrees from the voxel's
# own lie on a crease (see workers.lines.first_hit).
CREASE_COS = 0.95


@dataclass(frozen=True)
class Voxels:
    """The voxelized scene, in memory.

    ijk : (N, 3) int32, normal : (N, 3) float32, nq : (N, 3) int32,
    crease : (N,) int8, material : (N,) int32, children : octree, depth : int, grid : Grid,
    reflectance / exitance : (M, 3) float64 per material.
    emission_weight : (N,) float64, fraction of its material's exitance each
        voxel emits (see :func:`emission_weights`).
    """

    ijk: np.ndarray
    normal: np.ndarray
    nq: np.ndarray
    crease: np.ndarray
    material: np.ndarray
    children: np.ndarray
    depth: int
    grid: Grid
    material_names: tuple
    reflectance: np.ndarray
    exitance: np.ndarray
    emission_weight: np.ndarray

    @property
    def n(self):
        return int(self.ijk.shape[0])


def _digest(*parts) -> str:
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, np.ndarray):
            h.update(str(p.dtype).encode() + str(p.shape).encode())
            h.update(np.ascontiguousarray(p).tobytes())
        else:
            h.update(repr(p).encode())
        h.update(b"|")
    return h.hexdigest()[:20]


# ----------------------------------------------------------------------------
# 1. voxelize


def voxelize_stage(config: JobConfig, job: JobDir, verbose=True) -> Voxels:
    """Scene -> surface voxels, normals, materials and the octree; written to the store."""
    scene = load_scene(config)
    bmin, bmax = scene.bounds()
    grid = grid_for_bounds(bmin, bmax, config.voxelization.resolution)
    depth = depth_for(grid.dims)
    exitance = np.array([m.exitance for m in scene.materials], np.float64).reshape(-1, 3)
    reflectance = np.array([m.reflectance for m in scene.materials], np.float64).reshape(-1, 3)
    # emitters win voxels they share with a coplanar surface (the Cornell light in its ceiling)
    priority = (exitance.max(axis=1) > 0).astype(np.int32)
    ijk, normal, material, centred, spread, covered, share = voxelize(
        grid.to_grid(scene.triangles), scene.corner_normals, scene.triangle_material, priority, np.array(grid.dims),
        with_centred=True,
    )
    # a crease voxel (box edge or corner) averages faces more than 18 degrees apart
    crease = (spread < CREASE_COS).astype(np.int8)
    _warn_thin_surfaces(config, spread, material, [m.name for m in scene.materials])
    normal = crease_voxel_normals(grid.to_grid(scene.triangles), ijk, normal, crease,
                                  grid.dims)
    tri_area = 0.5 * np.linalg.norm(np.cross(scene.triangles[:, 1] - scene.triangles[:, 0],
                                             scene.triangles[:, 2] - scene.triangles[:, 0]), axis=1)
    mesh_area = np.bincount(scene.triangle_material, weights=tri_area, minlength=len(scene.materials))
    material, rim, rim_area = emitter_rims(grid.to_grid(scene.triangles), scene.triangle_material, exitance, ijk, material,
                                           normal, grid.dims)
    weight = emission_weights(normal, covered, share, crease, material, mesh_area, grid.h, rim, rim_area)
    order = morton_order(ijk)
    ijk, normal, material, weight, crease = ijk[order], normal[order], material[order], weight[order], crease[order]
    nq = quantize_normals(normal)
    children = build_octree(ijk, depth)

    group = job.open_store()
    group.attrs.update(
        {
            "grid_origin": list(grid.origin),
            "voxel_size": grid.h,
            "grid_dims": list(grid.dims),
            "octree_depth": depth,
            "normal_scale": NORMAL_SCALE,
            "material_names": [m.name for m in scene.materials],
        }
    )
    write_array(group, "voxels/ijk", ijk)
    write_array(group, "voxels/position", grid.centres(ijk))
    write_array(group, "voxels/normal", normal)
    write_array(group, "voxels/normal_int", nq)
    write_array(group, "voxels/material", material)
    write_array(group, "voxels/crease", crease)
    write_array(group, "materials/reflectance", reflectance)
    write_array(group, "materials/exitance", exitance)
    write_array(group, "voxels/emission_weight", weight)
    write_array(group, "octree/children", children)
    say(
        f"voxelize     {len(scene.triangles)} triangles -> {len(ijk)} surface voxels, grid {grid.dims[0]}x{grid.dims[1]}x{grid.dims[2]}, "
        f"voxel {grid.h:.4g} world units, octree {len(children)} nodes",
        verbose,
    )
    return Voxels(
        ijk, normal, nq, crease, material, children, depth, grid, tuple(m.name for m in scene.materials),
        reflectance, exitance, weight,
    )


# A voxel whose samples' normals stray more than 120 degrees from its own holds
# faces that point opposite ways: both sides of a surface thinner than a voxel,
# or two faces in contact (a box's edges and corners stay within 90 degrees).
THIN_COS = -0.5


def _warn_thin_surfaces(config, spread, material, names):
    """Warn, naming the materials, about voxels that hold opposite faces (``spread (N,)`` from the voxelizer)."""
    thin = spread < THIN_COS
    if not thin.any():
        return
    counts = np.bincount(material[thin], minlength=len(names))
    listed = [m for m in np.argsort(-counts, kind="stable") if counts[m]]
    named = ", ".join(f"{names[m]!r} ({int(counts[m])})" for m in listed[:3]) + (", ..." if len(listed) > 3 else "")
    warnings.warn(
        f"{config.source}: {int(thin.sum())} surface voxels hold faces that point opposite ways ({named}): both "
        f"sides of a surface thinner than a voxel, or two faces in contact. A voxel carries one normal, so light "
        f"passes through such a thin surface from one side to the other (faces in contact are hidden, which is "
        f"harmless); a [voxelization] resolution whose voxel is smaller than the thickness keeps the two sides "
        f"apart (README, Known limitations)",
        stacklevel=3,
    )


def crease_voxel_normals(tri_grid, ijk, normal, crease, dims):
    """``normal (N, 3) float32`` with each crease voxel's normal the mean of the surfaces in its cube.

    The voxelizer weighs the faces meeting in a voxel by their pixel-centre
    samples; on a crease voxel that can be far from the surface the cube
    holds (``workers.coverage.crease_normals``).  Every surface in the cube
    counts, whatever its material: the normal decides the voxel's hemisphere
    and its tangent-plane tests, and at a concave edge between two materials
    (a red wall on a white floor) a normal from the voxel's own surface alone
    lies in the other surface's plane, so half the lines that should meet
    the wall at once ran along the floor out through it and saw the
    background.  Counting both took the default Cornell job's per-voxel RMSE
    against Mitsuba from 9.62% to 9.33% (edge voxels 46% -> 40%, their sum
    ratio 0.864 -> 0.904), and the same box with one material per part from
    9.72% to 8.94%, its floor from -4.8% to -3.3%.  Where the faces' normals
    cancel (the two sides of a thin wall) the voxelizer's normal stays.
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

    Returns ``material (N,)`` with the rim voxels of coplanar non-emitters
    given to the emitter that passes through them, ``rim (N,) bool`` and
    ``area (N,) float64`` voxel^2 (see ``workers.coverage``).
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


def _fill_rims(weight, column_area, rim, material, mesh_area, rounds=8):
    """Scale each emitter's rim weights so that its voxels radiate exactly ``E * mesh_area``.

    A rim voxel's own cube holds only part of its column's surface where the
    emitter is tilted against the grid (at 45 degrees about 1/sqrt(2)), and
    the rest may lie in a cube that is no voxel: a tilted light loses about 2%
    of its power that way.  The rim takes up the difference between the mesh
    power and the interior's, no weight above 1 (the surplus goes to the
    rim voxels left below 1).  Only where that is a correction (the rim's
    power moves by at most 2x): an interior that already radiates more than
    the mesh (the staircase of a curved emitter) is left as it is.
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


def _voxel_area(normal):
    # voxel^2 of surface one voxel stands for (its column): a digital plane has
    # one voxel per column along its dominant axis
    return 1.0 / np.abs(np.asarray(normal, np.float64)).max(axis=1)


def emission_weights(normal, covered, share, crease, material, mesh_area, h, rim=None, rim_area=None):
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
      the emitter radiates exactly its mesh power (:func:`_fill_rims`).
    * An emitter whose voxels would then radiate more than 1.5 times its
      mesh power ``E * mesh_area`` is smaller than its voxels (a light
      smaller than a voxel, a thin strip): all its voxels are scaled down to
      the mesh power.  A large emitter's surplus is the staircase of a real
      surface and stays.

    mesh_area : (M,) world units^2 per material, h : voxel size.
    """
    column = _voxel_area(normal)
    # shares are sums of float32 sample weights: snap the whole ones
    share = np.where(share > 1.0 - 1e-5, 1.0, share)
    weight = np.where(crease > 0, 1.0, np.where(share > 0, np.minimum(share, 1.0), np.minimum(covered / column, 1.0)))
    if rim is not None:
        weight = np.where(rim, np.minimum(rim_area / column, 1.0), weight)
        weight = _fill_rims(weight, column * h * h, rim, material, mesh_area)
    power = np.bincount(material, weights=weight * column * h * h, minlength=len(mesh_area))
    too_big = power > 1.5 * mesh_area
    scale = np.where(too_big, mesh_area / np.where(power > 0, power, 1.0), 1.0)
    return weight * scale[material]


# ----------------------------------------------------------------------------
# 2. visibility


@dataclass(frozen=True)
class Visibility:
    """What the propagation needs to read the visibility store.

    method : "walk" (``visibility/hits``, rows of width ``width``) or
    "parallel" (``visibility/lines``, one row per shard of direction pairs:
    ``pairs`` (P, 2) sphere indices, ``counts`` (P, 2) voxels on each side of
    each pair, ``pairs_per_shard``, ``heads`` (S, K, 2) where each chunk starts).
    ``buried (N,) int8``: OPEN, or SEALED / PARTIAL for the voxels whose lines
    that meet a surface from behind carry more than half their weight, summed
    over the shards' ``visibility/back_weight`` (``workers.buried``; also
    stored as ``visibility/buried``).
    """

    key: str
    width: int
    offsets: np.ndarray
    solid_angle: np.ndarray
    reused: bool
    shards_total: int
    shards_computed: int
    method: str = "walk"
    pairs: np.ndarray | None = None
    counts: np.ndarray | None = None
    pairs_per_shard: int = 0
    heads: np.ndarray | None = None
    buried: np.ndarray | None = None


def _buried(job, vox, offsets, solid, back):
    # voxels inside a solid, from the back-hit weights and the raw weight sums
    buried = buried_voxels(back, weight_scales(vox.nq, offsets, solid, False)[1]) if vox.n else np.zeros(0, np.int8)
    write_array(job.open_store(), "visibility/buried", buried)
    return buried


def visibility_key(vox: Voxels, radius: float, method: str = "walk") -> str:
    """Content hash of everything the visibility store depends on: geometry, voxelization, R, method."""
    version = VISIBILITY_VERSION if method == "walk" else PARALLEL_VERSION
    return _digest(version, vox.ijk, vox.nq, vox.crease, tuple(vox.grid.dims), float(radius))


def _drop_visibility(group):
    # a new store of either method replaces whatever visibility arrays the job had
    for name in ("visibility/hits", "visibility/lines", "visibility/line_counts", "visibility/line_heads", "visibility/pairs",
                 "visibility/back_weight", "visibility/buried"):
        if name in group:
            del group[name]


def shard_ranges(n, shard_voxels):
    return [(s, s * shard_voxels, min(n, (s + 1) * shard_voxels)) for s in range(math.ceil(n / shard_voxels))]


def visibility_stage(config: JobConfig, job: JobDir, vox: Voxels, client, verbose=True) -> Visibility:
    """Trace I(x, v) for all voxels, one dask task per shard, into ``visibility/hits``."""
    spec = config.visibility
    if spec.method == "parallel":
        return parallel_visibility_stage(config, job, vox, client, verbose)
    offsets, solid = discrete_sphere(spec.radius)
    key = visibility_key(vox, spec.radius)
    counts = front_counts(vox.nq, offsets)
    width = int(counts.max()) if vox.n else 0
    group = job.open_store()
    shards = shard_ranges(vox.n, spec.shard_voxels)

    existing = group.get("visibility/hits")
    matches = (
        existing is not None
        and existing.attrs.get("key") == key
        and existing.shape == (vox.n, width)
        and existing.chunks[0] == min(spec.chunk_voxels, max(vox.n, 1))
    )
    if not matches:
        drop_other_visibility_markers(job, key)
        remove_path(job.shard_marker_dir(key))
        _drop_visibility(group)
        write_array(group, "directions/offset", offsets)
        write_array(group, "directions/solid_angle", solid)
        create_visibility(
            group, vox.n, width, spec.chunk_voxels, key,
            {"radius": spec.radius, "directions": int(len(offsets)), "version": VISIBILITY_VERSION},
        )
        create_back_weight(group, 1, vox.n, spec.chunk_voxels, key)
    done = shards_done(job, key) if matches else set()
    todo = [s for s in shards if s[0] not in done]

    def result(computed):
        back = np.asarray(job.open_store()["visibility/back_weight"][0, : vox.n], np.float64)
        return Visibility(key, width, offsets, solid, computed == 0, len(shards), computed,
                          buried=_buried(job, vox, offsets, solid, back))

    if not todo:
        say(f"visibility   reusing store {key}: geometry, voxelization and R unchanged ({len(shards)} shards)", verbose)
        return result(0)
    if done:
        say(f"visibility   resuming: {len(done)}/{len(shards)} shards already done, {len(todo)} to trace", verbose)
    say(
        f"visibility   N={vox.n} voxels, |Sigma_R|={len(offsets)} (R={spec.radius}), {int(counts.sum())} lines, "
        f"{len(shards)} shards of {spec.shard_voxels} on {len(client.scheduler_info()['workers'])} workers",
        verbose,
    )

    store = str(job.store_path)
    markers = str(job.shard_marker_dir(key))
    bar = Progress("visibility", len(shards), " shards", enabled=verbose)
    bar.done = len(done)
    job.set_status(stage="visibility", shards_done=len(done), shards_total=len(shards))
    from distributed import as_completed

    futures = [
        client.submit(visibility_task, store, markers, key, s, a, b, width, pure=False, key=f"visibility-{key[:8]}-{s}")
        for s, a, b in todo
    ]
    n_done = len(done)
    for fut in as_completed(futures):
        fut.result()  # re-raises a worker's error here
        n_done += 1
        bar.update(1)
        job.set_status(shards_done=n_done)
    return result(len(todo))


_TASK_INPUTS: dict = {}


def _task_inputs(store_path, key):
    # One worker runs many shards of the same store: read the octree and the
    # voxel arrays once per process, not once per task.
    cached = _TASK_INPUTS.get("entry")
    if cached and cached[0] == (store_path, key):
        return cached[1]
    import zarr

    group = zarr.open_group(store_path, mode="r")
    inputs = (
        np.asarray(group["octree/children"][...]),
        int(group.attrs["octree_depth"]),
        np.asarray(group.attrs["grid_dims"], np.int64),
        np.asarray(group["voxels/ijk"][...]),
        np.asarray(group["voxels/normal_int"][...]),
        np.asarray(group["voxels/crease"][...]),
        np.asarray(group["directions/offset"][...]),
        np.asarray(group["directions/solid_angle"][...], np.float64),
    )
    _TASK_INPUTS["entry"] = ((store_path, key), inputs)
    return inputs


def visibility_task(store_path, marker_dir, key, shard, start, stop, width, threads=None):
    """Dask task: trace rows ``start:stop``, write their chunks, then the shard's marker.

    Returns a small dict (shard, rows, seconds) for progress and timings.
    """
    import zarr
    from pathlib import Path

    from pipeline.stores import atomic_write_json

    jit.set_threads(_worker_threads() if threads is None else threads)
    t0 = time.perf_counter()
    children, depth, dims, ijk, nq, crease, offsets, solid = _task_inputs(store_path, key)
    hits = trace_rows(Octree(children, depth, dims), VoxelSet(ijk, nq, crease), offsets, start, stop, width)
    back = back_weight_rows(hits, start, nq, offsets, solid)
    arr = zarr.open_array(store_path, path="visibility/hits", mode="r+")
    if arr.attrs.get("key") != key:
        raise RuntimeError(f"{store_path}: visibility store was replaced while shard {shard} ran")
    arr[start:stop] = hits
    back_arr = zarr.open_array(store_path, path="visibility/back_weight", mode="r+")
    back_arr[0, start:stop] = back
    _fsync_chunks(store_path, arr, start, stop)
    _fsync_files(_chunk_files(store_path, "back_weight", [(0, c) for c in range(start // back_arr.chunks[1],
                                                                                 -(-stop // back_arr.chunks[1]))]))
    info = {"shard": shard, "rows": stop - start, "seconds": time.perf_counter() - t0}
    # the marker comes last: a shard without one is traced again by a resume
    atomic_write_json(Path(marker_dir) / f"shard-{shard:06d}.done", info)
    return info


def pairs_per_shard(spec, n, n_pairs, stored=None):
    """Direction pairs per task: the config's; else ``stored``, the pairs per shard of a store of this
    geometry, if there is one; else about SHARD_ENTRIES entries (a pair has <= N).

    The entries do not depend on the shards, so with ``pairs_per_shard = 0``
    a store made before the automatic choice changed (12-18) is reused, or
    resumed, as it is.
    """
    if spec.pairs_per_shard:
        return max(1, min(spec.pairs_per_shard, n_pairs))
    if isinstance(stored, int) and 0 < stored <= n_pairs:
        return stored
    return max(1, min(n_pairs, SHARD_ENTRIES // max(n, 1)))


def parallel_visibility_stage(config: JobConfig, job: JobDir, vox: Voxels, client, verbose=True) -> Visibility:
    """I(x, v) by families of parallel lines: one dask task per shard of direction pairs.

    Each task links the voxels of every line of its pairs' directions (all N
    voxels: a line crosses the whole scene) and writes row ``shard`` of
    ``visibility/lines`` and its pairs' rows of ``visibility/line_counts``.
    """
    from pipeline.stores import create_lines
    from workers.parallel_lines import BACK_HIT, direction_pairs

    spec = config.visibility
    if vox.n >= BACK_HIT:
        # the trace flags back hits in a bit of the voxel id
        raise ValueError(f"{vox.n:,} voxels: [visibility] method = \"parallel\" takes fewer than {BACK_HIT:,}; "
                         "lower [voxelization] resolution or use method = \"walk\"")
    offsets, solid = discrete_sphere(spec.radius)
    pairs = direction_pairs(offsets)
    key = visibility_key(vox, spec.radius, "parallel")
    group = job.open_store()
    existing = group.get("visibility/lines")
    same = existing is not None and existing.attrs.get("key") == key
    pps = pairs_per_shard(spec, vox.n, len(pairs), existing.attrs.get("pairs_per_shard") if same else None)
    n_shards = math.ceil(len(pairs) / pps) if len(pairs) else 0
    width = pps * max(vox.n, 1)  # a pair has at most one entry per voxel
    matches = (
        same
        and existing.shape == (n_shards, width)
        and existing.attrs.get("pairs_per_shard") == pps
        and existing.chunks[1] == min(spec.chunk_entries, width)
    )
    if not matches:
        drop_other_visibility_markers(job, key)
        remove_path(job.shard_marker_dir(key))
        _drop_visibility(group)
        write_array(group, "directions/offset", offsets)
        write_array(group, "directions/solid_angle", solid)
        write_array(group, "visibility/pairs", pairs)
        create_lines(
            group, n_shards, width, pps, len(pairs), spec.chunk_entries, key,
            {"radius": spec.radius, "directions": int(len(offsets)), "version": PARALLEL_VERSION},
        )
        create_back_weight(group, n_shards, vox.n, max(vox.n, 1), key)
    done = shards_done(job, key) if matches else set()
    todo = [s for s in range(n_shards) if s not in done]

    def result(computed):
        group = job.open_store()
        counts = np.asarray(group["visibility/line_counts"][...], np.int64)
        heads = np.asarray(group["visibility/line_heads"][...], np.int64)
        back_arr = group["visibility/back_weight"]
        back = np.zeros(vox.n)
        # S x N floats would not fit at scale: 16 shards' rows at a time (zarr
        # decodes a block's chunks side by side: 1.8 s against 3.0 s one row at
        # a time at the paper's scale, scratch timing), added one by one in shard
        # order, so the sum is the same float for float
        for s0 in range(0, n_shards, 16):
            for row in back_arr[s0 : s0 + 16, : vox.n]:
                back += row
        return Visibility(key, width, offsets, solid, computed == 0, n_shards, computed, "parallel", pairs, counts, pps,
                          heads, _buried(job, vox, offsets, solid, back))

    if not todo:
        say(f"visibility   reusing store {key}: geometry, voxelization and R unchanged ({n_shards} shards)", verbose)
        return result(0)
    if done:
        say(f"visibility   resuming: {len(done)}/{n_shards} shards already done, {len(todo)} to trace", verbose)
    say(
        f"visibility   parallel lines: N={vox.n} voxels, |Sigma_R|={len(offsets)} (R={spec.radius}), "
        f"{len(pairs)} direction pairs, {n_shards} shards of {pps} pairs on {len(client.scheduler_info()['workers'])} workers",
        verbose,
    )
    store = str(job.store_path)
    markers = str(job.shard_marker_dir(key))
    bar = Progress("visibility", n_shards, " shards", enabled=verbose)
    bar.done = len(done)
    job.set_status(stage="visibility", shards_done=len(done), shards_total=n_shards)
    from distributed import as_completed

    futures = [
        client.submit(lines_task, store, markers, key, s, s * pps, min(len(pairs), (s + 1) * pps), pure=False,
                      key=f"lines-{key[:8]}-{s}")
        for s in todo
    ]
    n_done = len(done)
    for fut in as_completed(futures):
        fut.result()
        n_done += 1
        bar.update(1)
        job.set_status(shards_done=n_done)
    return result(len(todo))


def _lines_inputs(store_path, key):
    cached = _TASK_INPUTS.get("lines")
    if cached and cached[0] == (store_path, key):
        return cached[1]
    import zarr

    from workers.parallel_lines import axis_layouts, neighbour_lists

    children, depth, dims, ijk, nq, crease, offsets, solid = _task_inputs(store_path, key)
    group = zarr.open_group(store_path, mode="r")
    pairs = np.asarray(group["visibility/pairs"][...])
    # The pass streams ijk and nq once per direction pair: int16 copies (grid
    # and normal scale both fit) halve that memory traffic, and the pass is
    # memory-bound at the paper's scale.
    small = int(dims.max()) < 2**15
    ijk_c = ijk.astype(np.int16) if small else ijk
    nq_c = nq.astype(np.int16)
    inputs = (neighbour_lists(Octree(children, depth, dims), VoxelSet(ijk, nq, crease)), dims, ijk_c, nq_c, crease,
              offsets, pairs,
              axis_layouts(ijk, dims), solid)
    _TASK_INPUTS["lines"] = ((store_path, key), inputs)
    return inputs


def lines_task(store_path, marker_dir, key, shard, p0, p1, threads=None):
    """Dask task: the parallel-lines pass over pairs ``p0 .. p1-1``; chunks, then the marker."""
    import zarr
    from pathlib import Path

    from pipeline.stores import atomic_write_json
    from workers.parallel_lines import trace_pairs, voxel_major

    threads = jit.set_threads(_worker_threads() if threads is None else threads)
    t0 = time.perf_counter()
    neighbours, dims, ijk, nq, crease, offsets, pairs, layout, solid = _lines_inputs(store_path, key)
    entries, counts = trace_pairs(neighbours, dims, VoxelSet(ijk, nq, crease), DirectionPairs(offsets, pairs), p0, p1,
                                  layout, threads)
    lines = zarr.open_array(store_path, path="visibility/lines", mode="r+")
    chunk = lines.chunks[1]
    rows, heads, back = voxel_major(entries, nq, DirectionPairs(offsets, pairs), p0, p1, chunk, threads, solid)
    del entries
    total = len(rows)
    t1 = time.perf_counter()
    if lines.attrs.get("key") != key:
        raise RuntimeError(f"{store_path}: visibility store was replaced while shard {shard} ran")
    lines[shard, :total] = rows
    count_arr = zarr.open_array(store_path, path="visibility/line_counts", mode="r+")
    count_arr[p0:p1] = counts
    head_arr = zarr.open_array(store_path, path="visibility/line_heads", mode="r+")
    head_arr[shard, : len(heads)] = heads
    back_arr = zarr.open_array(store_path, path="visibility/back_weight", mode="r+")
    back_arr[shard, : len(back)] = back
    root = Path(store_path) / "visibility"
    _fsync_files(
        [root / "lines" / "c" / str(shard) / str(k) for k in range(-(-total // chunk))]
        + [root / "line_counts" / "c" / str(p0 // count_arr.chunks[0]) / "0"]
        + [root / "line_heads" / "c" / str(shard) / "0" / "0"]
        + _chunk_files(store_path, "back_weight", [(shard, 0)])
    )
    info = {"shard": shard, "pairs": p1 - p0, "entries": total, "seconds": time.perf_counter() - t0,
            "trace_seconds": t1 - t0}
    atomic_write_json(Path(marker_dir) / f"shard-{shard:06d}.done", info)
    return info


def _worker_threads():
    try:
        from distributed import get_worker

        return get_worker().state.nthreads
    except (ImportError, ValueError):
        return os.cpu_count()


def _fsync_files(paths):
    # flush chunk files (and their folders) before a marker vouches for them (see _fsync_chunks);
    # paths that do not exist (a store that is not local) are skipped
    dirs = set()
    for path in paths:
        if path.exists():
            fd = os.open(path, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
            dirs.add(path.parent)
    for d in dirs:
        fd = os.open(d, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _chunk_files(store_path, name, chunks):
    # the files of chunks (i, j) of the 2-d array visibility/<name> in a local store
    from pathlib import Path

    folder = Path(store_path) / "visibility" / name / "c"
    return [folder / str(i) / str(j) for i, j in chunks]


def _fsync_chunks(store_path, arr, start, stop):
    # zarr's local store renames each chunk into place but does not fsync it:
    # flush the shard's chunk files before its marker vouches for them, so a
    # power cut cannot leave a marker for chunks that never reached the disk.
    from pathlib import Path

    folder = Path(store_path) / "visibility" / "hits" / "c"
    if not folder.is_dir():  # not a local store: durability is the store's business
        return
    rows = arr.chunks[0]
    _fsync_files([folder / str(c) / "0" for c in range(start // rows, -(-stop // rows))])


# ----------------------------------------------------------------------------
# 3. propagate


@dataclass(frozen=True)
class Radiosity:
    b: np.ndarray  # (N, 3) float64, W/m^2
    iterations: int
    history: list
    resumed_from: int


def propagation_key(vox: Voxels, vis: Visibility, config: JobConfig, shot: np.ndarray | None = None) -> str:
    p = config.propagation
    return _digest(
        vis.key, vox.material, vox.reflectance, vox.exitance, vox.emission_weight, config.scene.background, p.method,
        # anderson only when on: jobs without it keep the keys (and checkpoints) they had
        p.normalize_weights, p.extrapolate, *([("anderson", p.anderson)] if p.anderson else []),
        # likewise the weights: jobs with the paper's keep their keys
        *([("direction_weights", p.direction_weights)] if p.direction_weights != "faces" else []),
        # checkpoints hold error bounds: since they are relative to max |B - E|, not max |B|,
        # an older checkpoint's "converged" no longer means the same
        ("error_scale", "reflected"),
        # the lines that escape at a solid's foot keep their hits (workers.buried, 12-17, second change)
        ("buried", "partial"),
        # the emitter voxels that shoot their light (workers.shoot, 12-18, second change:
        # before, the gather took a share of it), by id: which voxels shoot follows from
        # rules (open sides, SMALL_EMITTER_VOXELS) a checkpoint must not outlive; jobs
        # without keep their keys
        # (the ids as an array part of their own: _digest hashes arrays by their bytes, the
        # repr of a tuple would cut a long array short)
        *([("emitter_sides", "shot"), np.flatnonzero(shot)] if shot is not None and shot.any() else []),
    )


def propagation_stage(config: JobConfig, job: JobDir, vox: Voxels, vis: Visibility, verbose=True) -> Radiosity:
    """Iterate B = E + rho * sum w B(I), streaming the visibility store in write order every sweep."""
    p = config.propagation
    n = vox.n
    emit = vox.exitance[vox.material] * vox.emission_weight[:, None] if n else np.zeros((0, 3))
    rho = vox.reflectance[vox.material] if n else np.zeros((0, 3))
    background = np.asarray(config.scene.background, np.float64)
    jit.set_threads(os.cpu_count())
    solid = direction_solid_angles(vis.offsets, vis.solid_angle, p.direction_weights)
    scale, sums = weight_scales(vox.nq, vis.offsets, solid, p.normalize_weights)
    wdir = direction_weights(vis.offsets, solid)
    # voxels inside a solid (a floor under a block): all their lines see the voxel itself
    buried = vis.buried
    # contraction factor of one sweep: the bound on the remaining error uses it
    q = float(np.max(rho.max(axis=1) * (1.0 if p.normalize_weights else sums))) if n else 0.0

    emitting = emit.max(axis=1) > 0 if n else np.zeros(0, bool)
    # emitter voxels whose cube sides stand out of their surface (a light smaller
    # than a voxel, a floating panel's edge), and all of an emitter of a few
    # voxels, shoot their emitted light along the walk's lines before the sweeps
    # (workers.shoot); the sweeps iterate on G = B - E(shot), gathering only the
    # reflected part of those voxels' B
    shot, emit_sweep = np.zeros(n, bool), emit
    t0 = time.perf_counter()
    if emitting.any():
        sides = open_sides(vox.ijk, vox.nq, vox.children, vox.depth, emitting & (vox.crease == 0))
        counts = np.bincount(vox.material[emitting], minlength=len(vox.material_names))
        shot = ((sides != 0) | (emitting & (counts[vox.material] < SMALL_EMITTER_VOXELS))) & (buried == OPEN)
    # the E the sweeps carry, and the shot voxels' E the job adds back at the end
    emit_kept = np.where(shot[:, None], 0.0, emit) if shot.any() else emit
    emit_shot = emit - emit_kept
    if shot.any():
        received, lines, share = _shoot(vox, vis, wdir, scale, emit, shot, buried)
        emit_sweep = emit_kept + rho * received
        say(f"propagate    {int(np.count_nonzero(shot))} emitter voxels (open sides, or an emitter of under "
            f"{SMALL_EMITTER_VOXELS} voxels) shot their light along {lines} lines, {share} of it delivered to a "
            f"surface, {time.perf_counter() - t0:.1f}s", verbose)

    key = propagation_key(vox, vis, config, shot)
    start = load_checkpoint(job, key, n)
    if start:
        it0, state, history = start
        b, delta_prev = state["b"], state.get("delta_prev")
        say(f"propagate    resuming from the checkpoint of sweep {it0}", verbose)
    else:
        it0, b, delta_prev, history = 0, emit_sweep.copy(), None, []
    if vis.method == "parallel":
        sweep, what = _lines_sweep(job, vox, vis, wdir, scale, emit_sweep, rho, background, buried)
    else:
        sweep, what = _rows_sweep(job, vox, vis, p.method, wdir, scale, emit_sweep, rho, background, buried)
    accel = f", Anderson mixing of depth {p.anderson}" if p.anderson else (", extrapolating" if p.extrapolate else "")
    say(
        f"propagate    {p.method}, {what} per sweep, {int(np.count_nonzero(buried))} voxels inside solids, contraction <= {q:.4f}, "
        f"stop when the error bound < {p.tolerance:g}" + accel,
        verbose,
    )
    job.set_status(stage="propagate")
    if p.anderson:
        return _anderson_loop(config, job, sweep, key, q, b, emit_kept, it0, start[1] if start else {}, history, verbose,
                              emit_shot)

    converged = bool(history and history[-1]["bound"] < p.tolerance)
    it = it0
    # the state of sweep k is written while sweep k + 1 runs (pipeline.stores.CheckpointWriter)
    with CheckpointWriter() as checkpoints:
        while it < p.max_iterations and not converged:
            t0 = time.perf_counter()
            b_old = b  # a sweep returns a new array (Gauss-Seidel works on a copy)
            b = sweep(b)
            it += 1
            delta = b - b_old
            top = _error_scale(b, emit_kept)
            rel = float(np.abs(delta).max()) / top if top > 0 else 0.0
            bound = _contraction_bound(rel, q)
            lo = hi = used = None
            ratios = ratio_bounds(delta_prev, delta, 1e-13 * top) if delta_prev is not None else None
            if ratios is not None:
                lo, hi = ratios
                used = lo if p.extrapolate and 0.0 < lo < 1.0 else 0.0
                if top > 0:
                    bound = min(bound, remaining_error(delta, used, hi) / top)
                if used:
                    b = extrapolate(b, delta, used)
            # after a jump the next change is no longer G times this one: skip a sweep
            delta_prev = None if used else delta
            history.append(
                {"iteration": it, "change": rel, "bound": bound, "ratio_lo": lo, "ratio_hi": hi,
                 "extrapolated": bool(used), "monotone": bool(n == 0 or delta.min() >= -1e-13 * top),
                 "seconds": time.perf_counter() - t0}
            )
            state = {"b": b} if delta_prev is None else {"b": b, "delta_prev": delta_prev}
            checkpoints.save(job, key, it, state, history)
            job.set_status(stage="propagate", iteration=it, residual=rel, error_bound=bound)
            say(
                f"propagate    sweep {it:4d}  residual {rel:.3e}  error bound {bound:.3e}"
                + (f"  ratios [{lo:.4f}, {hi:.4f}]" if lo is not None else "")
                + ("  extrapolated" if used else "")
                + f"  {history[-1]['seconds']:.2f}s",
                verbose,
            )
            converged = bound < p.tolerance

    return _finish_propagation(config, job, key, b + emit_shot, it, history, it0, converged, verbose)


# An emitting material of fewer voxels shoots all of them, not only those with
# open sides.  The parallel lines' gather met the inside of such an emitter too
# seldom: a line of a family holds up to two cells of a slab, and where the
# first is a shot voxel of the outline it hides the one behind it.  A 2 x 1.5
# panel of 12 and 20 voxels gave 0.84 to 0.95 of its irradiance with only its
# outline shot, of 30 to 63 voxels 0.98 to 1.03 (bench/small_light.py --panel on
# that version, not kept).
SMALL_EMITTER_VOXELS = 32


def _finish_propagation(config, job, key, b, it, history, it0, converged, verbose=True):
    p = config.propagation
    group = job.open_store()
    arr = write_array(group, "radiosity/B", b.astype(np.float32))
    arr.attrs.update(
        {"iterations": it, "method": p.method, "converged": converged, "residuals": [h["change"] for h in history], "key": key}
    )
    if not converged:
        say(f"propagate    stopped at max_iterations={p.max_iterations} with error bound {history[-1]['bound']:.3e}", verbose)
    return Radiosity(b, it, history, it0)


def _error_scale(b, emit):
    """What the error bound is relative to: the brightest reflected radiosity, max |B - E|.

    Relative to max |B| the bound would be relative to the lights: in the
    Cornell box the light's B is 120 times the brightest wall's, and a bound
    of 1e-3 of it left the walls 1% short of the converged answer.  The
    emitted part E is exact from the first sweep; what the iteration still
    changes is the reflected part.  Falls back to max |B| where nothing
    reflects.
    """
    if len(b) == 0:
        return 0.0
    top = float(np.abs(b - emit).max())
    return top if top > 0 else float(np.abs(b).max())


def _anderson_loop(config, job, sweep, key, q, b, emit, it0, state, history, verbose, shot_emit):
    """The propagation loop with Anderson mixing (``[propagation] anderson = m``).

    Each sweep maps the mixed iterate x to S(x); the error bound is the
    contraction bound on S(x), ``q/(1-q) |S(x) - x|``, so the stopping rule
    stays honest, and the answer written is S(x) itself, never a mixture.
    Every checkpoint holds the next iterate and the last m + 1 pairs
    (x, S(x)); the residuals are recomputed from them with the very same
    subtraction, so a resumed job continues bit for bit as an uninterrupted
    one would.
    """
    p = config.propagation
    n = len(b)
    depth = 0
    while f"x{depth}" in state:
        depth += 1
    xs = [state[f"x{i}"] for i in range(depth)]
    gs = [state[f"g{i}"] for i in range(depth)]  # S(x) of each x in xs
    fs = [g - x for x, g in zip(xs, gs)]
    last = gs[-1] if gs else b  # S(x) of the last sweep: what the job writes
    converged = bool(history and history[-1]["bound"] < p.tolerance)
    it = it0
    with CheckpointWriter() as checkpoints:
        while it < p.max_iterations and not converged:
            t0 = time.perf_counter()
            last = sweep(b)
            it += 1
            f = last - b
            top = _error_scale(last, emit)
            change = float(np.abs(f).max()) if n else 0.0
            rel = change / top if top > 0 else 0.0
            bound = _contraction_bound(rel, q)
            # restart the mixing when the residual grew: the history no longer
            # describes the map near the iterate
            if fs and change > float(np.abs(fs[-1]).max()):
                xs, gs, fs = [], [], []
            keep = p.anderson + 1
            xs, gs, fs = (xs + [b])[-keep:], (gs + [last])[-keep:], (fs + [f])[-keep:]
            converged = bound < p.tolerance
            b = last if converged else anderson_mix(xs, fs)
            history.append(
                {"iteration": it, "change": rel, "bound": bound, "ratio_lo": None, "ratio_hi": None,
                 "extrapolated": False, "mixed": len(xs) - 1, "monotone": bool(n == 0 or f.min() >= -1e-13 * top),
                 "seconds": time.perf_counter() - t0}
            )
            arrays = {"b": b}
            if not converged:
                arrays.update({f"x{i}": x for i, x in enumerate(xs)})
                arrays.update({f"g{i}": g for i, g in enumerate(gs)})
            checkpoints.save(job, key, it, arrays, history)
            job.set_status(stage="propagate", iteration=it, residual=rel, error_bound=bound)
            say(
                f"propagate    sweep {it:4d}  residual {rel:.3e}  error bound {bound:.3e}  mixing {len(xs) - 1}"
                f"  {history[-1]['seconds']:.2f}s",
                verbose,
            )
    return _finish_propagation(config, job, key, last + shot_emit, it, history, it0, converged, verbose)


def _contraction_bound(rel, q):
    # ||B* - B_i|| <= q/(1-q) ||B_i - B_{i-1}|| for a q-contraction: for
    # rho near 1 the last change alone underestimates the remaining
    # error by 1/(1-rho), so the stopping rule is on a bound, not on it.
    return rel * q / (1.0 - q) if q < 1.0 else float("inf")


def _prefetched(read, count):
    # decompress item c+1 in a thread while the kernel gathers over item c (kernels release the GIL)
    if not count:
        return
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:
        pending = pool.submit(read, 0)
        for c in range(count):
            item = pending.result()
            if c + 1 < count:
                pending = pool.submit(read, c + 1)
            yield c, item


def _rows_sweep(job, vox, vis, method, wdir, scale, emit, rho, background, buried):
    """One sweep over the walk's rows, chunk by chunk in write order: ``sweep(b) -> b``."""
    n = vox.n
    hits = job.open_store()["visibility/hits"]
    chunk = hits.chunks[0]
    n_chunks = math.ceil(n / chunk) if n else 0

    def read(c):
        return np.asarray(hits[c * chunk : min(n, (c + 1) * chunk)])

    def sweep(b):
        # Gauss-Seidel updates in place, but into a copy: callers keep the
        # input (Anderson mixing holds it as x next to S(x); the same array
        # for both made every residual 0)
        b_new = b.copy() if method == "gauss-seidel" else np.empty_like(b)
        for c, rows in _prefetched(read, n_chunks):
            if method == "gauss-seidel":
                gauss_seidel_rows(rows, c * chunk, VoxelSet(vox.ijk, vox.nq, vox.crease),
                                  DirectionWeights(vis.offsets, wdir), SweepTerms(scale, emit, rho, background, buried),
                                  b_new)
            else:
                jacobi_rows(rows, c * chunk, VoxelSet(vox.ijk, vox.nq, vox.crease), DirectionWeights(vis.offsets, wdir),
                            SweepTerms(scale, emit, rho, background, buried), b, b_new)
        return b_new

    return sweep, f"{n_chunks} chunks of {chunk} rows"


def _read_into_reused(path, local):
    # a chunk file's bytes, read into this thread's buffer (grown when needed),
    # not into a fresh bytes object: that would fault in new pages every sweep
    size = os.path.getsize(path)
    buf = getattr(local, "buf", None)
    if buf is None or len(buf) < size:
        buf = local.buf = bytearray(max(size, 1 << 20))
    view = memoryview(buf)[:size]
    with open(path, "rb") as f:
        f.readinto(view)
    return view


def _blosc_for(arr):
    # numcodecs' Blosc matching a zarr array's only codec, or None if the
    # array is stored any other way (then reads go through zarr)
    from numcodecs import Blosc
    from zarr.codecs import BloscCodec

    import sys

    codecs = [c for c in arr.metadata.codecs if not type(c).__name__.startswith("Bytes")]
    if sys.byteorder != "little" or len(codecs) != 1 or not isinstance(codecs[0], BloscCodec):
        return None
    return Blosc()  # Blosc frames carry their own codec, level and shuffle


def line_chunks(vis: Visibility, chunk: int):
    """The parallel store's shards ``[(p0, p1)]`` (pair ranges) and every chunk in write order ``[(shard, k, entries)]``."""
    pps = vis.pairs_per_shard
    shards = [(s * pps, min(len(vis.pairs), (s + 1) * pps)) for s in range(vis.shards_total)]
    totals = [int(vis.counts[p0:p1].sum()) for p0, p1 in shards]
    work = [(s, k, min(chunk, totals[s] - k * chunk)) for s in range(len(shards)) for k in range(-(-totals[s] // chunk))]
    return shards, work


class _LineChunks:
    """The parallel store's chunks in write order, each decoded by one of ``threads`` threads.

    ``run(visit)`` calls ``visit(t, s, rows, n_k, head)`` for every chunk:
    thread t decodes every T-th chunk into its own buffer and the visit uses
    it at once, while it is still in cache, so the decoded store is not
    written out to memory and read back (4 bytes an entry each way).  Blosc
    and the kernels both release the GIL, so the threads run on all cores.
    Chunks are dealt, not claimed: which thread handles which chunk (and so
    the rounding of what each thread accumulates) must not depend on timing
    (resumed jobs end bit for bit).
    """

    def __init__(self, job, vis):
        self.lines = job.open_store()["visibility/lines"]
        self.vis = vis
        self.chunk = self.lines.chunks[1]
        self.shards, self.work = line_chunks(vis, self.chunk)
        self.threads = max(1, min(os.cpu_count() or 1, len(self.work)))
        self.folder = job.store_path / "visibility" / "lines" / "c"
        self.codec = _blosc_for(self.lines)
        # each thread's buffers, kept from sweep to sweep (decoding into fresh
        # memory is slower, page faults included): the decoded chunk, and the
        # compressed bytes (``_read_into_reused`` grows ``.buf`` when needed)
        self.outs = [np.empty(self.chunk, np.int32) for _ in range(self.threads)]
        self.inputs = [types.SimpleNamespace(buf=None) for _ in range(self.threads)]

    def _worker(self, t, visit):
        out = self.outs[t]
        for i in range(t, len(self.work), self.threads):
            s, k, n_k = self.work[i]
            path = self.folder / str(s) / str(k)
            if self.codec is not None and path.is_file():
                self.codec.decode(_read_into_reused(path, self.inputs[t]), out=out)
                rows = out
            else:  # stored some other way (or a chunk zarr left unwritten): through zarr
                rows = np.asarray(self.lines[s, k * self.chunk : k * self.chunk + n_k])
            visit(t, s, rows, n_k, self.vis.heads[s, k])

    def run(self, visit):
        with concurrent.futures.ThreadPoolExecutor(max_workers=self.threads) as pool:
            for f in [pool.submit(self._worker, t, visit) for t in range(self.threads)]:
                f.result()


def _lines_sweep(job, vox, vis, wdir, scale, emit, rho, background, buried):
    """One Jacobi sweep over the parallel store, chunk by chunk in write order: ``sweep(b) -> b_new``."""
    from workers.propagate import finish_jacobi, gather_chunk, pair_weights

    chunks = _LineChunks(job, vis)
    pps, threads = vis.pairs_per_shard, chunks.threads
    weights = [pair_weights(vis.pairs, p0, p1, vis.offsets, wdir) for p0, p1 in chunks.shards]
    acc = np.zeros((threads, vox.n, 3))
    own = np.zeros((threads, vox.n))  # weight of the lines of buried voxels that see the voxel itself
    nq = vox.nq.astype(np.int16)  # read once per chunk: half the bytes
    ijk = np.ascontiguousarray(vox.ijk)  # read only on the rows of voxels at a solid's foot
    wbufs = [np.empty(max(1, pps), np.float64) for _ in range(threads)]  # a row's weights
    ibufs = [np.empty(max(1, pps), np.int64) for _ in range(threads)]  # and the pair of each entry

    def sweep(b):
        acc[...] = 0.0
        own[...] = 0.0

        def visit(t, s, rows, n_k, head):
            gather_chunk(Chunk(rows, n_k, int(head[0]), int(head[1])), weights[s], VoxelSet(ijk, nq, vox.crease), b,
                         background, buried, Gathered(acc[t], own[t]), RowScratch(wbufs[t], ibufs[t]))

        chunks.run(visit)
        b_new = np.empty_like(b)
        finish_jacobi(acc, own, emit, rho, scale, b_new)
        return b_new

    return sweep, f"{len(chunks.shards)} shards of {pps} direction pairs ({len(chunks.work)} chunks)"


# Shooters per batch of shot lines: the hits of one batch, (batch, D) int32, take
# 37 MB at |Sigma_30| = 9194.
SHOOT_BATCH = 1024


def _shoot(vox, vis, wdir, scale, emit, shot, buried):
    """Irradiance ``(N, 3)`` W/m^2 the ``shot`` voxels' emitted light gives each voxel; the lines shot; the share delivered.

    Each shot voxel (OPEN, see ``workers.buried``) sends its power along the
    walk's line of every front direction of the sphere (``workers.shoot``),
    in batches of SHOOT_BATCH voxels.  The share is the part of the shot
    voxels' power E a that reached a receiver's front, as a percentage.
    """
    from workers.lines import NO_DIRECTION
    from workers.shoot import shoot_lines, shot_irradiance

    ids = np.flatnonzero(shot).astype(np.int64)
    dims = np.asarray(vox.grid.dims, np.int64)
    area = _voxel_area(vox.normal)
    out = np.zeros((vox.n, 3))
    sent = np.zeros(3)
    lines = 0
    for i in range(0, len(ids), SHOOT_BATCH):
        batch = ids[i : i + SHOOT_BATCH]
        hits = shoot_lines(vox.children, vox.depth, dims, vox.ijk, vox.nq, vox.crease, vis.offsets, batch)
        lines += int(np.count_nonzero(hits != NO_DIRECTION))
        sent += shot_irradiance(Shot(batch, hits), DirectionWeights(vis.offsets, wdir),
                                VoxelSet(vox.ijk, vox.nq, vox.crease), scale, emit, area, buried, out)
    power = float((emit[ids] * area[ids, None]).sum())
    share = f"{100.0 * float(sent.sum()) / power:.1f}%" if power > 0 else "none"
    return out, lines, share


# ----------------------------------------------------------------------------
# 4. render


def render_stage(config: JobConfig, job: JobDir, vox: Voxels, b: np.ndarray, verbose=True):
    """Ray-cast every camera into the voxel octree; write linear EXR and a tone-mapped PNG."""
    from pipeline.images import tonemap, write_exr, write_png
    from workers.render import camera_rays, render

    jit.set_threads(os.cpu_count())
    radiance = (b / np.pi).astype(np.float32)
    background = np.asarray(config.scene.background, np.float64) / np.pi
    paths = []
    for cam in config.cameras:
        t0 = time.perf_counter()
        origin, dirs = camera_rays(cam.position, cam.look_at, cam.up, cam.fov, cam.width, cam.height)
        img = render(
            Octree(vox.children, vox.depth, np.array(vox.grid.dims, np.int64)), np.array(vox.grid.origin), vox.grid.h,
            radiance, vox.normal, origin, dirs, background,
        )
        exr = job.images / f"{cam.name}.exr"
        png = job.images / f"{cam.name}.png"
        write_exr(exr, img)
        write_png(png, tonemap(img))
        paths.append((exr, png))
        say(f"render       {cam.name}: {cam.width}x{cam.height} in {time.perf_counter() - t0:.2f}s -> {png}", verbose)
    return paths
