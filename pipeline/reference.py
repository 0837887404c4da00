"""An external reference for a finished job: the same scene path-traced by Mitsuba 3.

The reference is independent of this package's numerics: the job's own triangles
and materials (``JOBDIR/config.toml`` -> :func:`pipeline.scene.load_scene`) are
handed to Mitsuba 3 (``scalar_rgb`` variant) as one mesh per material with a
``diffuse`` BSDF of reflectance rho and, on emitters, an ``area`` emitter of
radiance E/pi.  Mitsuba's ``path`` integrator (unbounded depth, Russian
roulette) then measures the radiosity at every voxel.

Method (and why)
----------------
For a voxel with centre p and normal n:

1. Where to measure.  A voxel's B stands for the surface inside its cube,
   and for an edge or corner voxel that is parts of two or three faces
   lit very differently (a block's lit top and its dark side).  So by
   default (``patch=4``) the reference is the mean over 4 points spread
   over that surface (:func:`patch_points`: the voxel's material's
   triangles clipped to the cube, points stratified by area, points inside
   a closed object left out); on a flat face this is B at the patch's
   centre to second order.  With
   ``patch=1`` it is B at one point: the closest point q on the triangles
   of the voxel's own material (preferring triangles that face the same
   way as n), nudged 1e-3 voxel towards the triangle's centroid so that it
   never sits exactly on an edge.  Either way each point keeps its
   triangle's face normal n_f.
2. A ``radiancemeter`` sensor is placed at each point q, at ``q + 0.01 h n_f``, looking along
   ``-n_f``: the first hit of its ray is the surface at q, and the path
   integrator returns the outgoing radiance L_o(q) = (E + rho H(q)) / pi of
   that diffuse point, with Mitsuba's own next-event estimation (emitter
   sampling + MIS) at q.  Hence ``B_ref = pi * L_o``, no post-processing.
3. All radiancemeters of a batch of voxels are grouped in one ``batch`` sensor
   whose film is one pixel per point (box filter: each sample lands in its own
   point's pixel), and rendered with ``mi.render``: Mitsuba traces every path
   in C++, on all cores.

Why not the alternatives (measured on the default Cornell job, 2 cores):

* per-ray ``integrator.sample(scene, sampler, ray)`` from a Python loop traces
  these paths at ~0.35e6 paths/s on one core (it holds the GIL);
  ``mi.render`` of the batch sensor traces ~0.85e6 paths/s on the 2 idle
  cores of the development VM (~0.4e6 when they are shared) and scales with
  the cores.
* cosine-sampling H(p) about n with radiance from the path integrator finds
  the light only by hitting it (no NEE at p): the Cornell light covers a
  fraction f ~ 1.5% of the cosine-weighted hemisphere of the floor, so the
  direct part alone has a per-sample relative standard deviation of
  sqrt((1 - f) / f) ~ 8, ~5 for the floor's B (63% direct), against the
  measured ~0.7 of this method (1.1% median standard error at 4096 paths):
  an estimated ~50x more samples for the same noise.  Measuring L_o at the
  surface point lets Mitsuba do NEE at p.
* ``irradiancemeter`` measures one whole shape per sensor: a patch shape per
  voxel would be 25k shapes and a 1x1 film per ``mi.render`` call (one
  thread, one call per voxel), and patches floating above the surface
  occlude their neighbours.

Noise: the samples of a voxel are split over ``passes`` independent renders
(different seeds); the standard error of the voxel's mean is the spread of the
passes over sqrt(passes).  Surface means combine the voxel errors
(independent voxels).

Surfaces
--------
Errors are reported per *surface*: a material, except that the Cornell box's
``white`` is split by geometry (:func:`surface_labels`).

Everything here imports without Mitsuba; the functions that need it import it
and say how to install it when it is missing.
"""

from __future__ import annotations

import hashlib
import math
import time
from pathlib import Path

import numpy as np

INSTALL_HINT = "install the reference extra: pip install -e '.[reference]'"
VARIANT = "scalar_rgb"
# Offset of the radiancemeter above the surface point, in voxels.
SENSOR_OFFSET = 1e-2
# Nudge of the surface point towards its triangle's centroid, in voxels.
EDGE_NUDGE = 1e-3
# Voxels whose reference radiosity (channel sum) is below this fraction of
# the median are left out of the comparison: their reference point receives
# no light at all (floor under a block).
DEFAULT_FLOOR = 0.01
# Targets of issue 3.
SURFACE_TARGET = 0.03
VOXEL_RMSE_TARGET = 0.10

CORNELL_MATERIALS = ("cornell_box:light", "cornell_box:green", "cornell_box:red", "cornell_box:white")
REGENERATE_HINT = ("regenerate it with: python bench/mitsuba_reference.py JOBDIR --subset 20000 --store "
                   "tests/data/cornell_reference.npz (on a job of configs/cornell_box/cornell_box.toml; "
                   "no --subset and cornell_walk_reference.npz for cornell_box_walk.toml)")


def _mitsuba():
    try:
        import mitsuba as mi
    except ImportError:
        raise ImportError(f"pipeline.reference needs Mitsuba 3: {INSTALL_HINT}") from None
    if mi.variant() != VARIANT:
        mi.set_variant(VARIANT)
    return mi


# ----------------------------------------------------------------------------
# the job


def load_job(job_dir) -> dict:
    """The arrays of a finished job that the comparison needs (numpy), and its scene."""
    import zarr

    from pipeline.config import load_config
    from pipeline.scene import load_scene
    from pipeline.stores import JobDir

    job = JobDir(job_dir)
    if not job.config_path.is_file():
        raise FileNotFoundError(f"{job.root}: not a job directory (no config.toml)")
    group = zarr.open_group(str(job.store_path), mode="r")
    if "radiosity/B" not in group:
        raise FileNotFoundError(f"{job.root}: job has no radiosity/B yet: run or resume it first")
    config = load_config(job.config_path)
    return {
        "config": config,
        "scene": load_scene(config),
        "ijk": np.asarray(group["voxels/ijk"][...]),
        "position": np.asarray(group["voxels/position"][...], np.float64),
        "normal": np.asarray(group["voxels/normal"][...], np.float64),
        "material": np.asarray(group["voxels/material"][...]),
        "b": np.asarray(group["radiosity/B"][...], np.float64),
        "voxel_size": float(group.attrs["voxel_size"]),
        "material_names": tuple(group.attrs["material_names"]),
    }


def scene_hash(scene, background=(0.0, 0.0, 0.0), resolution=None) -> str:
    """Content hash of what the reference depends on: triangles, materials, background, resolution."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(scene.triangles, np.float64).tobytes())
    h.update(np.ascontiguousarray(scene.triangle_material, np.int64).tobytes())
    for m in scene.materials:
        h.update(repr((m.name, tuple(map(float, m.reflectance)), tuple(map(float, m.exitance)))).encode())
    h.update(repr((tuple(map(float, background)), resolution)).encode())
    return h.hexdigest()[:20]


def surface_labels(position, normal, material, material_names):
    """Per voxel, the index of its surface, and the surface names.

    A surface is a material, except for the Cornell box (material names
    ``cornell_box:{light,green,red,white}``), whose ``white`` is split by the
    voxel centre p (world, mm) and normal n:

    * ``floor``: n_y > 0.9 and p_y < 20
    * ``ceiling``: n_y < -0.9 and p_y > 530
    * ``back wall``: n_z < -0.9 and p_z > 540
    * the rest of white are the blocks: ``short block`` where p_x + p_z < 536,
      ``tall block`` otherwise.  The line x + z = 536 runs between the two
      footprints (short block corners: x + z <= 512, tall block >= 561).
    """
    material = np.asarray(material)
    names = list(material_names)
    if tuple(sorted(names)) != tuple(sorted(CORNELL_MATERIALS)):
        return material.astype(np.int32), [n.split(":")[-1] if n.startswith("cornell_box:") else n for n in names]
    p = np.asarray(position, np.float64)
    n = np.asarray(normal, np.float64)
    out_names = ["light", "red", "green", "floor", "ceiling", "back wall", "short block", "tall block"]
    label = np.full(len(material), -1, np.int32)
    for short in ("light", "red", "green"):
        label[material == names.index(f"cornell_box:{short}")] = out_names.index(short)
    white = material == names.index("cornell_box:white")
    floor = white & (n[:, 1] > 0.9) & (p[:, 1] < 20.0)
    ceiling = white & (n[:, 1] < -0.9) & (p[:, 1] > 530.0)
    back = white & ~floor & ~ceiling & (n[:, 2] < -0.9) & (p[:, 2] > 540.0)
    block = white & ~floor & ~ceiling & ~back
    label[floor] = out_names.index("floor")
    label[ceiling] = out_names.index("ceiling")
    label[back] = out_names.index("back wall")
    label[block & (p[:, 0] + p[:, 2] < 536.0)] = out_names.index("short block")
    label[block & (p[:, 0] + p[:, 2] >= 536.0)] = out_names.index("tall block")
    return label, out_names


# ----------------------------------------------------------------------------
# voxel centre -> surface point


def _closest_on_triangles(p, a, b, c):
    """Closest points of ``p (n, 3)`` on triangles ``a, b, c (t, 3)``: ``(n, t, 3)``."""
    p = p[:, None, :]
    ab, ac = b - a, c - a
    nrm = np.cross(ab, ac)
    nrm = nrm / np.linalg.norm(nrm, axis=-1, keepdims=True)
    # projection onto the plane, inside test by barycentrics
    q = p - np.sum((p - a) * nrm, axis=-1, keepdims=True) * nrm
    v0, v1, v2 = ab, ac, q - a
    d00 = np.sum(v0 * v0, -1)
    d01 = np.sum(v0 * v1, -1)
    d11 = np.sum(v1 * v1, -1)
    d20 = np.sum(v2 * v0, -1)
    d21 = np.sum(v2 * v1, -1)
    den = d00 * d11 - d01 * d01
    bv = (d11 * d20 - d01 * d21) / den
    bw = (d00 * d21 - d01 * d20) / den
    inside = (bv >= 0) & (bw >= 0) & (bv + bw <= 1)
    best = q
    best_d = np.where(inside, np.sum((p - q) ** 2, -1), np.inf)
    for u, v in ((a, b), (b, c), (c, a)):
        e = v - u
        t = np.clip(np.sum((p - u) * e, -1) / np.sum(e * e, -1), 0.0, 1.0)
        s = u + t[..., None] * e
        d = np.sum((p - s) ** 2, -1)
        take = d < best_d
        best = np.where(take[..., None], s, best)
        best_d = np.where(take, d, best_d)
    return best, best_d


def project_to_surface(points, normals, point_material, triangles, triangle_material, h, chunk=4096):
    """Move each point onto the mesh of its own material.

    Returns ``q (n, 3)`` surface points (nudged ``EDGE_NUDGE * h`` towards the
    triangle's centroid), ``face_normal (n, 3)``, ``triangle (n,)`` index and
    ``distance (n,)`` from the point to the (un-nudged) surface point.
    Triangles whose face normal points away from the point's normal are used
    only when no other triangle of the material exists.
    """
    points = np.asarray(points, np.float64)
    normals = np.asarray(normals, np.float64)
    tri = np.asarray(triangles, np.float64)
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    n = len(points)
    q = np.empty((n, 3))
    face = np.empty((n, 3))
    which = np.full(n, -1, np.int64)
    dist = np.empty(n)
    for m in np.unique(point_material):
        tids = np.flatnonzero(triangle_material == m)
        if len(tids) == 0:
            raise ValueError(f"material {m} has voxels but no triangles")
        a, b, c = tri[tids, 0], tri[tids, 1], tri[tids, 2]
        rows = np.flatnonzero(point_material == m)
        for s in range(0, len(rows), chunk):
            r = rows[s : s + chunk]
            cand, d2 = _closest_on_triangles(points[r], a, b, c)
            facing = normals[r] @ fn[tids].T > 0.0
            cost = np.where(facing, d2, d2 + 1e30)
            k = np.argmin(cost, axis=1)
            which[r] = tids[k]
            q[r] = cand[np.arange(len(r)), k]
            dist[r] = np.sqrt(d2[np.arange(len(r)), k])
    face[:] = fn[which]
    centroid = tri[which].mean(axis=1)
    to_c = centroid - q
    q += EDGE_NUDGE * h * to_c / np.maximum(np.linalg.norm(to_c, axis=1, keepdims=True), 1e-300)
    return q, face, which, dist


def _clip_to_box(poly, lo, hi):
    """Sutherland-Hodgman: the part of convex polygon ``poly`` (list of 3-tuples) inside box [lo, hi]."""
    for axis in range(3):
        for bound, keep_below in ((lo[axis], False), (hi[axis], True)):
            out = []
            n = len(poly)
            for i in range(n):
                a, b = poly[i], poly[(i + 1) % n]
                da = (bound - a[axis]) if keep_below else (a[axis] - bound)
                db = (bound - b[axis]) if keep_below else (b[axis] - bound)
                if da >= 0.0:
                    out.append(a)
                if (da >= 0.0) != (db >= 0.0):
                    t = da / (da - db)
                    out.append(tuple(a[k] + t * (b[k] - a[k]) for k in range(3)))
            poly = out
            if len(poly) < 3:
                return []
    return poly


def patch_points(points, point_material, triangles, triangle_material, h, k=4, seed=0, own_material=True):
    """``k`` points spread over the surface a voxel stands for: the mesh inside its cube.

    A voxel's B is the radiosity of its material's surface inside its cube:
    for an edge voxel parts of two faces.  So its reference is the mean of B
    over that patch, not B at one point.  Each triangle of the voxel's
    material (with ``own_material=False``, of every material: what a line
    that meets the voxel sees in reality, which mixes the colours of two
    walls at their seam) is clipped to the cube ``points[i] +- h/2``; the
    pieces are fanned into sub-triangles and ``k`` points are drawn
    stratified by area (stratum j of the cumulative area holds one uniform
    point), so the plain mean of the k values estimates the patch mean.

    Returns ``q (n, k, 3)``, ``face (n, k, 3)`` the face normal at each point,
    ``material (n, k)`` the material of each point's triangle, ``found (n,)``
    False where the cube holds no surface (those rows are left for the caller
    to fill), and ``spread (n,)``: the smallest cosine between a piece's
    normal and the largest piece's normal (1 on a flat face).
    """
    points = np.asarray(points, np.float64)
    tri = np.asarray(triangles, np.float64)
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    n = len(points)
    key = np.floor(points / h).astype(np.int64)
    index = {tuple(map(int, kk)): i for i, kk in enumerate(key)}
    pieces = [[] for _ in range(n)]  # (area, a, b, c, triangle)
    for t in range(len(tri)):
        lo = np.floor((tri[t].min(axis=0) - 0.5 * h) / h).astype(np.int64)
        hi = np.floor((tri[t].max(axis=0) + 0.5 * h) / h).astype(np.int64)
        poly0 = [tuple(v) for v in tri[t].tolist()]
        for i0 in range(lo[0], hi[0] + 1):
            for i1 in range(lo[1], hi[1] + 1):
                for i2 in range(lo[2], hi[2] + 1):
                    v = index.get((i0, i1, i2))
                    if v is None or (own_material and point_material[v] != triangle_material[t]):
                        continue
                    c = points[v]
                    poly = _clip_to_box(poly0, (c - 0.5 * h).tolist(), (c + 0.5 * h).tolist())
                    for j in range(1, len(poly) - 1):
                        a, b, cc = np.array(poly[0]), np.array(poly[j]), np.array(poly[j + 1])
                        area = 0.5 * float(np.linalg.norm(np.cross(b - a, cc - a)))
                        if area > 1e-12 * h * h:
                            pieces[v].append((area, a, b, cc, t))
    rng = np.random.default_rng(seed)
    q = np.zeros((n, k, 3))
    face = np.zeros((n, k, 3))
    mat = np.repeat(np.asarray(point_material)[:, None], k, axis=1)
    found = np.zeros(n, bool)
    spread = np.ones(n)
    for v in range(n):
        if not pieces[v]:
            continue
        found[v] = True
        areas = np.array([p[0] for p in pieces[v]])
        cdf = np.cumsum(areas) / areas.sum()
        big = fn[pieces[v][int(np.argmax(areas))][4]]
        spread[v] = min(float(fn[p[4]] @ big) for p in pieces[v])
        for j in range(k):
            u = (j + rng.random()) / k
            p = pieces[v][min(int(np.searchsorted(cdf, u)), len(cdf) - 1)]
            r1, r2 = rng.random(), rng.random()
            s1 = math.sqrt(r1)
            # uniform in the sub-triangle, kept off its edges by EDGE_NUDGE
            w = np.array([1.0 - s1, s1 * (1.0 - r2), s1 * r2])
            w = (1.0 - 3.0 * EDGE_NUDGE) * w + EDGE_NUDGE
            q[v, j] = w[0] * p[1] + w[1] * p[2] + w[2] * p[3]
            face[v, j] = fn[p[4]]
            mat[v, j] = triangle_material[p[4]]
    return q, face, mat, found, spread


# ----------------------------------------------------------------------------
# Mitsuba scene


def _shapes(mi, triangles, triangle_material, materials, background=(0.0, 0.0, 0.0)):
    """Scene-dict entries: one ``mi.Mesh`` per material (flat face normals), and the background."""
    out = {}
    for k, (rho, emit) in enumerate(materials):
        tri = np.asarray(triangles, np.float64)[np.asarray(triangle_material) == k]
        if len(tri) == 0:
            continue
        verts = tri.reshape(-1, 3).astype(np.float32)
        faces = np.arange(len(verts), dtype=np.uint32).reshape(-1, 3)
        props = mi.Properties()
        props["bsdf"] = mi.load_dict({"type": "diffuse", "reflectance": {"type": "rgb", "value": [float(x) for x in rho]}})
        if max(emit) > 0.0:
            props["emitter"] = mi.load_dict(
                {"type": "area", "radiance": {"type": "rgb", "value": [float(e) / math.pi for e in emit]}}
            )
        mesh = mi.Mesh(f"material{k}", vertex_count=len(verts), face_count=len(faces), props=props)
        params = mi.traverse(mesh)
        params["vertex_positions"] = verts.ravel()
        params["faces"] = faces.ravel()
        params.update()
        out[f"material{k}"] = mesh
    if max(background) > 0.0:
        out["background"] = {"type": "constant", "radiance": {"type": "rgb", "value": [float(b) / math.pi for b in background]}}
    return out


def _integrator(block_size=0):
    # unbounded depth, Russian roulette from depth 5: unbiased.  A fixed block
    # size makes a seed give the same samples whatever the thread count
    # (Mitsuba seeds each block; block_size 0 picks a size from the threads).
    return {"type": "path", "max_depth": -1, "rr_depth": 5, "block_size": int(block_size)}


def radiosity_at_points(
    triangles, triangle_material, materials, points, normals, point_material, h, *,
    samples=4096, passes=8, seed=0, background=(0.0, 0.0, 0.0), batch=8192, patch=1, verbose=False,
):
    """Mitsuba's radiosity B = pi * L_o at the surface points nearest ``points``.

    Parameters
    ----------
    triangles (T, 3, 3), triangle_material (T,) : the scene.
    materials : sequence of ``(reflectance rgb, exitance rgb)`` per material index.
    points, normals (n, 3), point_material (n,) : where to measure (voxel centres).
    h : the voxel size (sets the sensor offset and the edge nudge).
    samples : paths per point, split over ``passes`` independent renders.
    patch : 1 to measure at the surface point nearest each point; k > 1 for the
        mean over k points spread over the surface inside the voxel's cube
        (:func:`patch_points`), ``samples / k`` paths each, leaving out points
        inside a closed object (``patch_hidden`` counts them).

    Returns a dict: ``b_ref (n, 3)`` float64, ``stderr (n, 3)`` standard error of
    b_ref, ``point``/``face_normal`` the nearest surface point and its face
    normal, ``patch_spread (n,)`` (see :func:`patch_points`; 1 with
    ``patch=1``), ``distance`` from the voxel centre to that point,
    ``bad_hits`` (sensor rays whose first hit is not the intended material
    within 3 offsets), ``seconds``, ``paths_per_second``.
    """
    mi = _mitsuba()
    import drjit as dr

    t0 = time.perf_counter()
    passes = max(1, int(passes))
    k = max(1, int(patch))
    spp = max(1, int(math.ceil(samples / (passes * k))))
    q, face, _, dist = project_to_surface(points, normals, point_material, triangles, triangle_material, h)
    n = len(q)
    spread = np.ones(n)
    if k > 1:
        qk, fk, mk, found, spread = patch_points(points, point_material, triangles, triangle_material, h, k=k, seed=seed)
        # a cube that holds none of its material's surface (a voxel set by a
        # neighbouring triangle's rim) keeps the nearest point
        qk[~found] = q[~found, None, :]
        fk[~found] = face[~found, None, :]
        sensor_q, sensor_face, sensor_material = qk.reshape(-1, 3), fk.reshape(-1, 3), mk.reshape(-1)
    else:
        sensor_q, sensor_face, sensor_material = q, face, np.asarray(point_material)
    origin = sensor_q + SENSOR_OFFSET * h * sensor_face
    direction = -sensor_face
    m_sensors = len(origin)
    weight = np.ones((n, k))
    if k > 1:
        # A patch point inside a closed object (the floor under a Cornell
        # block, which the floor's triangles span) is surface no one sees:
        # seen from the point, the first surface along its normal is a back
        # face.  Such points get no weight; a voxel left with none keeps all.
        probe = mi.load_dict({"type": "scene", **_shapes(mi, triangles, triangle_material, materials, background)})
        for i in range(m_sensors):
            up = mi.Vector3f(*sensor_face[i])
            si = probe.ray_intersect(mi.Ray3f(mi.Point3f(*origin[i]), up))
            if bool(si.is_valid()) and float(dr.dot(si.n, up)) > 0.0:
                weight.flat[i] = 0.0
        weight[weight.sum(axis=1) == 0.0] = 1.0
        weight /= weight.sum(axis=1, keepdims=True)
    per_pass = np.zeros((passes, m_sensors, 3))
    bad = 0
    t_render = 0.0
    for s in range(0, m_sensors, batch):
        rows = range(s, min(m_sensors, s + batch))
        sensor = {
            "type": "batch",
            "film": {"type": "hdrfilm", "width": len(rows), "height": 1, "rfilter": {"type": "box"}, "pixel_format": "rgb"},
            "sampler": {"type": "independent", "sample_count": spp},
        }
        for j, i in enumerate(rows):
            sensor[f"m{j:06d}"] = {
                "type": "radiancemeter",
                "origin": origin[i].tolist(),
                "direction": direction[i].tolist(),
                "film": {"type": "hdrfilm", "width": 1, "height": 1, "rfilter": {"type": "box"}},
            }
        scene = mi.load_dict(
            {"type": "scene", "integrator": _integrator(block_size=32), "sensor": sensor,
             **_shapes(mi, triangles, triangle_material, materials, background)}
        )
        # sanity: each sensor ray must first hit its own material, right below it
        names = {f"material{k}" for k in range(len(materials))}
        for j, i in enumerate(rows):
            si = scene.ray_intersect(mi.Ray3f(mi.Point3f(*origin[i]), mi.Vector3f(*direction[i])))
            ok = bool(si.is_valid()) and si.shape.id() in names and si.shape.id() == f"material{sensor_material[i]}"
            # ... within 3 offsets, from the front (the BSDF is one-sided)
            ok = ok and float(si.t) < 3 * SENSOR_OFFSET * h and float(dr.dot(si.n, mi.Vector3f(*direction[i]))) < 0.0
            bad += not ok
        for kp in range(passes):
            t1 = time.perf_counter()
            img = np.array(mi.render(scene, spp=spp, seed=int(seed) * 1_000_003 + s * 7919 + kp), np.float64)
            t_render += time.perf_counter() - t1
            per_pass[kp, s : s + len(rows)] = img.reshape(len(rows), -1)[:, :3] * math.pi
        if verbose:
            print(f"reference    {min(m_sensors, s + batch)}/{m_sensors} points, {time.perf_counter() - t0:.1f}s", flush=True)
    # a voxel's value in one pass is the weighted mean over its k points; the
    # passes' spread gives the standard error of the voxel's mean
    voxel_pass = np.einsum("pnkc,nk->pnc", per_pass.reshape(passes, n, k, 3), weight)
    mean = voxel_pass.mean(axis=0)
    if passes > 1:
        stderr = voxel_pass.std(axis=0, ddof=1) / math.sqrt(passes)
    else:
        stderr = np.full_like(mean, np.nan)
    return {
        "b_ref": mean,
        "stderr": stderr,
        "point": q,
        "face_normal": face,
        "patch_spread": spread,
        "patch": k,
        "patch_hidden": int((weight == 0.0).sum()),
        "distance": dist,
        "bad_hits": int(bad),
        "samples": spp * passes * k,
        "passes": passes,
        "seconds": time.perf_counter() - t0,
        "render_seconds": t_render,
        "paths_per_second": m_sensors * spp * passes / t_render if t_render > 0 else float("nan"),
    }


def reference_radiosity(job_dir, samples=4096, subset=None, seed=0, passes=8, patch=4, verbose=False) -> dict:
    """Mitsuba's radiosity at the voxels of a finished job.

    subset : None for every voxel, or a number K of voxels drawn at random
        (with ``seed``), or an array of voxel ids.
    patch : points per voxel over the surface inside its cube (1: the one
        nearest point); see :func:`radiosity_at_points`.

    Returns a dict: ``ids (K,)`` voxel ids, ``ijk``, ``position``, ``normal``
    (the job's), ``b_ref (K, 3)`` W/m^2, ``stderr (K, 3)``, ``surface (K,)`` and
    ``surface_names``, ``samples``, ``mitsuba_version``, ``config_hash``,
    ``seconds``, ``paths_per_second``, ``bad_hits`` and the measured surface
    ``point``s.
    """
    mi = _mitsuba()
    job = load_job(job_dir)
    n = len(job["ijk"])
    if subset is None:
        ids = np.arange(n)
    elif np.isscalar(subset):
        rng = np.random.default_rng(seed)
        ids = np.sort(rng.choice(n, size=min(int(subset), n), replace=False))
    else:
        ids = np.asarray(subset, np.int64)
    scene = job["scene"]
    materials = [(m.reflectance, m.exitance) for m in scene.materials]
    if [m.name for m in scene.materials] != list(job["material_names"]):
        raise ValueError(f"{job_dir}: the scene's materials no longer match the store's material_names")
    res = radiosity_at_points(
        scene.triangles, scene.triangle_material, materials,
        job["position"][ids], job["normal"][ids], job["material"][ids], job["voxel_size"],
        samples=samples, passes=passes, seed=seed, background=job["config"].scene.background, patch=patch,
        verbose=verbose,
    )
    label, names = surface_labels(job["position"][ids], job["normal"][ids], job["material"][ids], job["material_names"])
    res.update(
        ids=ids,
        ijk=job["ijk"][ids],
        position=job["position"][ids],
        normal=job["normal"][ids],
        material=job["material"][ids],
        surface=label,
        surface_names=names,
        mitsuba_version=mi.__version__,
        config_hash=scene_hash(scene, job["config"].scene.background, job["config"].voxelization.resolution),
        n_voxels=n,
    )
    return res


# ----------------------------------------------------------------------------
# store / load


_STORED = {
    "ids": np.int32, "ijk": np.int32, "position": np.float32, "normal": np.float32, "material": np.int32,
    "b_ref": np.float32, "stderr": np.float32, "surface": np.int8, "face_normal": np.float32,
    "patch_spread": np.float32,
}


def save_reference(path, ref):
    """Write a reference to a compressed .npz (float32 arrays, a few MB at most)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {k: np.asarray(ref[k]).astype(t) for k, t in _STORED.items()}
    arrays["surface_names"] = np.array(ref["surface_names"])
    for k in ("samples", "passes", "n_voxels", "patch"):
        arrays[k] = np.int64(ref[k])
    arrays["mitsuba_version"] = np.array(ref["mitsuba_version"])
    arrays["config_hash"] = np.array(ref["config_hash"])
    tmp = path.with_name(f".{path.name}.tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)
    return path


def load_reference(path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        ref = {k: z[k] for k in z.files}
    ref["surface_names"] = [str(s) for s in ref["surface_names"]]
    for k in ("samples", "passes", "n_voxels"):
        ref[k] = int(ref[k])
    # references stored before patch means: one point per voxel
    ref["patch"] = int(ref["patch"]) if "patch" in ref else 1
    for k in ("mitsuba_version", "config_hash"):
        ref[k] = str(ref[k])
    for k in ("b_ref", "stderr", "position", "normal"):
        ref[k] = ref[k].astype(np.float64)
    return ref


# ----------------------------------------------------------------------------
# comparison


def seen_voxels(job_dir, oversample=2) -> np.ndarray:
    """``(N,) bool``: the voxels the job's cameras see, the first hit of a ray through each pixel.

    Rays are cast through the octree as the display casts them
    (``workers.render.hit_ids``), at ``oversample`` times each camera's width
    and height.  A scene's meshes run on where no camera looks (a floor
    under its walls, the backs of shelves and pictures on a wall): over the
    seen voxels a comparison measures what the images show.
    """
    import zarr

    from pipeline.config import load_config
    from pipeline.stores import JobDir
    from workers.render import camera_rays, hit_ids

    job = JobDir(job_dir)
    config = load_config(job.config_path)
    group = zarr.open_group(str(job.store_path), mode="r")
    children = np.asarray(group["octree/children"][...])
    seen = np.zeros(group["voxels/ijk"].shape[0], bool)
    for cam in config.cameras:
        origin, dirs = camera_rays(cam.position, cam.look_at, cam.up, cam.fov, oversample * cam.width,
                                   oversample * cam.height)
        ids = hit_ids(children, int(group.attrs["octree_depth"]), np.array(group.attrs["grid_dims"], np.int64),
                      np.array(group.attrs["grid_origin"], np.float64), float(group.attrs["voxel_size"]), origin, dirs)
        seen[ids[ids >= 0]] = True
    return seen


def subset_reference(reference, keep) -> dict:
    """The reference restricted to its voxels where ``keep`` ``(len(ids),) bool`` holds."""
    n = len(reference["ids"])
    return {k: (v[keep] if isinstance(v, np.ndarray) and v.ndim >= 1 and len(v) == n else v) for k, v in reference.items()}


def compare(job_dir, reference, floor=DEFAULT_FLOOR, b=None) -> dict:
    """Compare a job's B with a reference (from :func:`reference_radiosity` or :func:`load_reference`).

    Voxels are matched by id and must have the same ijk (else ``ValueError``).
    Voxels whose reference (channel sum) is below ``floor`` times its median
    are left out: their reference point receives no light (for the Cornell
    box: floor voxels whose centre lies under a block).

    Per surface: area-weighted means of ours and the reference (weight
    h^2 / max|n_i|, the mesh area a voxel stands for), the relative error per
    channel, and the reference's relative standard error of that mean.  On a
    voxel that emits only the fraction w of its material's E (an emitter's
    rim), the reference's E is taken w times too.
    Per voxel: the relative RMSE sqrt(mean(((B - B_ref) / B_ref)^2)) over all
    kept voxels and channels, per channel, the reference's own relative noise
    (RMS of stderr / B_ref) and the RMSE with that noise removed in quadrature.
    """
    import zarr

    from pipeline.stores import JobDir

    job = JobDir(job_dir)
    group = zarr.open_group(str(job.store_path), mode="r")
    ids = np.asarray(reference["ids"], np.int64)
    ijk = np.asarray(group["voxels/ijk"][...])
    if ids.max(initial=-1) >= len(ijk) or not np.array_equal(ijk[ids], np.asarray(reference["ijk"])):
        raise ValueError(
            f"{job_dir}: its voxels differ from the reference's ({len(ijk)} voxels here, reference of a job with "
            f"{reference.get('n_voxels', '?')}): {REGENERATE_HINT}"
        )
    if b is None:
        b = np.asarray(group["radiosity/B"][...], np.float64)
    ours = np.asarray(b, np.float64)[ids]
    ref = np.asarray(reference["b_ref"], np.float64)
    if "voxels/emission_weight" in group:
        # A voxel on an emitter's rim emits the fraction w of E that the
        # emitter covers of it (pipeline.stages.emission_weights): its B is
        # w E + rho H over the voxel, while the reference point lies on the
        # emitter (E + rho H).  Compare like with like.
        w = np.asarray(group["voxels/emission_weight"][...], np.float64)[ids]
        emit = np.asarray(group["materials/exitance"][...], np.float64)[np.asarray(group["voxels/material"][...])[ids]]
        ref = ref - (1.0 - w)[:, None] * emit
    err = np.asarray(reference["stderr"], np.float64)
    normal = np.asarray(group["voxels/normal"][...], np.float64)[ids]
    h = float(group.attrs["voxel_size"])
    area = h * h / np.maximum(np.abs(normal).max(axis=1), 1e-6)
    total = ref.sum(axis=1)
    threshold = floor * float(np.median(total))
    keep = total > threshold
    surface = np.asarray(reference["surface"])
    names = list(reference["surface_names"])

    surfaces = []
    for s, name in enumerate(names):
        sel = surface == s
        use = sel & keep
        if not use.any():
            continue
        w = area[use] / area[use].sum()
        m_ours = w @ ours[use]
        m_ref = w @ ref[use]
        m_err = np.sqrt((w**2) @ (err[use] ** 2))
        with np.errstate(divide="ignore", invalid="ignore"):
            rel = np.where(m_ref > 0, m_ours / m_ref - 1.0, np.nan)
            rel_noise = np.where(m_ref > 0, m_err / m_ref, np.nan)
        surfaces.append(
            {
                "surface": name, "voxels": int(sel.sum()), "used": int(use.sum()),
                "ours": m_ours.tolist(), "reference": m_ref.tolist(), "rel_error": rel.tolist(),
                "ref_rel_stderr": rel_noise.tolist(),
            }
        )

    r = ref[keep]
    with np.errstate(divide="ignore", invalid="ignore"):
        d = (ours[keep] - r) / r
        noise = err[keep] / r
    good = np.isfinite(d) & (r > 0)
    rmse_c = [float(np.sqrt(np.mean(d[good[:, c], c] ** 2))) for c in range(3)]
    rmse = float(np.sqrt(np.mean(d[good] ** 2)))
    # voxels on one flat face (normal within 10 degrees of the face the
    # reference point lies on) versus edge and corner voxels, whose one normal
    # stands for two faces; for those also sum(ours) / sum(reference): their
    # errors of either sign need not cancel (workers.coverage.crease_normals)
    flat_rmse = edge_rmse = edge_sum = float("nan")
    n_flat = 0
    if "face_normal" in reference:
        cos10 = math.cos(math.radians(10))
        flat = np.sum(normal * np.asarray(reference["face_normal"], np.float64), axis=1) > cos10
        if "patch_spread" in reference:
            # the patch inside the cube is one flat face too
            flat &= np.asarray(reference["patch_spread"], np.float64) > cos10
        flat = flat[keep]
        gf, ge = good & flat[:, None], good & ~flat[:, None]
        n_flat = int(flat.sum())
        flat_rmse = float(np.sqrt(np.mean(d[gf] ** 2))) if gf.any() else float("nan")
        edge_rmse = float(np.sqrt(np.mean(d[ge] ** 2))) if ge.any() else float("nan")
        if (~flat).any():
            edge_sum = float(ours[keep][~flat].sum() / r[~flat].sum())
    noise_rms = float(np.sqrt(np.mean(noise[good] ** 2)))
    worst = max((abs(e) for s in surfaces for e in s["rel_error"] if np.isfinite(e)), default=float("nan"))
    return {
        "surfaces": surfaces,
        "voxels": int(len(ids)),
        "voxels_used": int(keep.sum()),
        "floor": float(threshold),
        "voxel_rel_rmse": rmse,
        "voxel_rel_rmse_channels": rmse_c,
        "ref_voxel_rel_noise": noise_rms,
        "ref_voxel_rel_noise_median": float(np.median(noise[good])) if good.any() else float("nan"),
        "voxel_rel_rmse_denoised": float(math.sqrt(max(rmse**2 - noise_rms**2, 0.0))),
        "voxels_flat": n_flat,
        "voxel_rel_rmse_flat": flat_rmse,
        "voxel_rel_rmse_edge": edge_rmse,
        "edge_sum_ratio": edge_sum,
        "worst_surface_error": float(worst),
        "surface_target": SURFACE_TARGET,
        "voxel_rmse_target": VOXEL_RMSE_TARGET,
        "reference_patch": int(reference.get("patch", 1)),
        "meets_surface_target": bool(worst < SURFACE_TARGET),
        "meets_voxel_target": bool(rmse < VOXEL_RMSE_TARGET),
    }


def format_report(report, seconds=None, samples=None) -> str:
    """The comparison as a plain-text table."""
    lines = [
        f"{'surface':<12} {'voxels':>6} {'used':>6}  {'ours mean B (R G B)':>26}  {'Mitsuba mean B':>26}  "
        f"{'rel. error R/G/B':>24}  {'ref. noise':>10}"
    ]
    for s in report["surfaces"]:
        o = " ".join(f"{v:8.3f}" for v in s["ours"])
        r = " ".join(f"{v:8.3f}" for v in s["reference"])
        e = " ".join(f"{100 * v:+7.2f}%" for v in s["rel_error"])
        n = max(s["ref_rel_stderr"])
        lines.append(f"{s['surface']:<12} {s['voxels']:>6} {s['used']:>6}  {o:>26}  {r:>26}  {e:>24}  {100 * n:9.2f}%")
    c = report["voxel_rel_rmse_channels"]
    lines += [
        f"per-voxel relative RMSE: {100 * report['voxel_rel_rmse']:.2f}% (R {100 * c[0]:.2f}%, G {100 * c[1]:.2f}%, "
        f"B {100 * c[2]:.2f}%) over {report['voxels_used']}/{report['voxels']} voxels with B_ref > {report['floor']:.4g}",
        f"  on flat faces ({report['voxels_flat']} voxels, normal within 10 deg of the face, one face in the cube): "
        f"{100 * report['voxel_rel_rmse_flat']:.2f}%; edge/corner voxels: {100 * report['voxel_rel_rmse_edge']:.2f}%"
        + (f" (sum of ours / sum of Mitsuba's {report['edge_sum_ratio']:.3f})" if np.isfinite(report.get("edge_sum_ratio", np.nan)) else ""),
        f"reference noise: per voxel RMS {100 * report['ref_voxel_rel_noise']:.2f}% (median "
        f"{100 * report['ref_voxel_rel_noise_median']:.2f}%); RMSE without it {100 * report['voxel_rel_rmse_denoised']:.2f}%",
        f"targets: surface means within {100 * report['surface_target']:.0f}% -> worst {100 * report['worst_surface_error']:.2f}% "
        f"({'met' if report['meets_surface_target'] else 'NOT met'}); per-voxel RMSE < {100 * report['voxel_rmse_target']:.0f}% "
        f"({'met' if report['meets_voxel_target'] else 'NOT met'})",
        f"reference per voxel: the mean over {report['reference_patch']} points of the surface inside its cube"
        if report.get("reference_patch", 1) > 1 else "reference per voxel: B at the one nearest surface point",
    ]
    if samples is not None or seconds is not None:
        lines.append(f"reference: {samples} paths per voxel, {seconds:.1f}s")
    return "\n".join(lines)


# ----------------------------------------------------------------------------
# images


def _perspective(cam):
    import mitsuba as mi

    return {
        "type": "perspective",
        "fov": float(cam.fov),
        "fov_axis": "y",
        "to_world": mi.ScalarTransform4f().look_at(
            origin=[float(x) for x in cam.position], target=[float(x) for x in cam.look_at], up=[float(x) for x in cam.up]
        ),
        "film": {"type": "hdrfilm", "width": int(cam.width), "height": int(cam.height), "rfilter": {"type": "box"},
                 "pixel_format": "rgb"},
        "sampler": {"type": "independent", "sample_count": 1},
    }


def render_reference_image(job_dir, camera_name, spp=256, seed=0):
    """Mitsuba's image (linear radiance, ``(H, W, 3) float32``) of one of the job's cameras."""
    mi = _mitsuba()
    from pipeline.config import load_config
    from pipeline.scene import load_scene
    from pipeline.stores import JobDir

    job = JobDir(job_dir)
    config = load_config(job.config_path)
    cams = {c.name: c for c in config.cameras}
    if camera_name not in cams:
        raise KeyError(f"{job_dir}: no camera {camera_name!r}; cameras: {', '.join(cams) or 'none'}")
    scene = load_scene(config)
    materials = [(m.reflectance, m.exitance) for m in scene.materials]
    msc = mi.load_dict(
        {"type": "scene", "integrator": _integrator(), "sensor": _perspective(cams[camera_name]),
         **_shapes(mi, scene.triangles, scene.triangle_material, materials, config.scene.background)}
    )
    return np.array(mi.render(msc, spp=int(spp), seed=int(seed)), np.float32)[..., :3]


def _box3(a):
    """3x3 box blur of an (H, W) image (edge pixels average their existing neighbours)."""
    pad = np.pad(a, 1, mode="edge")
    h, w = a.shape
    return sum(pad[i : i + h, j : j + w] for i in range(3) for j in range(3)) / 9.0


def _diff_image(ours, ref, scale=0.5):
    """Signed relative difference of luminance, both images 3x3 box-blurred first (it tames Mitsuba's pixel
    noise): red where ours is brighter, blue where darker, saturated at +-scale.  Returns (uint8 image, rel)."""
    w = np.array([0.2126, 0.7152, 0.0722])
    lo = _box3(ours.astype(np.float64) @ w)
    lr = _box3(ref.astype(np.float64) @ w)
    floor = 1e-3 * max(float(np.percentile(lr, 99)), 1e-12)
    rel = (lo - lr) / np.maximum(lr, floor)
    d = np.clip(rel / scale, -1.0, 1.0)
    img = np.zeros(ours.shape, np.float64)
    img[..., 0] = np.maximum(d, 0.0)
    img[..., 2] = np.maximum(-d, 0.0)
    return np.round(255.0 * img).astype(np.uint8), rel


def render_side_by_side(job_dir, camera_name, spp=256, seed=0) -> dict:
    """Render the camera with Mitsuba and put it next to ours.

    Writes ``JOBDIR/reference/<camera>_mitsuba.exr`` (linear radiance) and
    ``JOBDIR/reference/<camera>_side_by_side.png``: our image
    (``JOBDIR/images/<camera>.exr``), Mitsuba's (both tone-mapped with the
    exposure Mitsuba's image picks) and the relative luminance difference
    (ours - Mitsuba) / Mitsuba of the 3x3-blurred images, red where ours is
    brighter, blue where darker, saturated at +-50%.  Returns the paths and the median and 90th percentile
    of the absolute relative difference over pixels that see the scene.
    """
    from pipeline.images import read_exr, tonemap, write_exr, write_png

    job_dir = Path(job_dir)
    ours = read_exr(job_dir / "images" / f"{camera_name}.exr")
    ref = render_reference_image(job_dir, camera_name, spp=spp, seed=seed)
    out = job_dir / "reference"
    exr = out / f"{camera_name}_mitsuba.exr"
    write_exr(exr, ref, half=False)
    w = np.array([0.2126, 0.7152, 0.0722])
    p99 = float(np.percentile(ref.astype(np.float64) @ w, 99))
    exposure = 0.9 / p99 if p99 > 0 else 1.0
    diff8, rel = _diff_image(ours, ref)
    gap = np.full((ref.shape[0], 4, 3), 255, np.uint8)
    png = out / f"{camera_name}_side_by_side.png"
    write_png(png, np.concatenate([tonemap(ours, exposure), gap, tonemap(ref, exposure), gap, diff8], axis=1))
    seen = (ref.astype(np.float64) @ w) > 0
    a = np.abs(rel[seen]) if seen.any() else np.array([np.nan])
    return {"exr": exr, "png": png, "median_abs_rel_diff": float(np.median(a)), "p90_abs_rel_diff": float(np.percentile(a, 90))}
