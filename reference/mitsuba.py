"""Mitsuba 3's radiosity at points of a scene: the scene, the sensors, the renders and their statistics.

The job's triangles and materials are handed to Mitsuba 3 (``scalar_rgb``
variant) as one mesh per material with a ``diffuse`` BSDF of reflectance rho
and, on emitters, an ``area`` emitter of radiance E/pi.  A ``radiancemeter``
sensor at ``q + SENSOR_OFFSET h n_f`` looks along ``-n_f`` at each surface
point q (face normal n_f): the first hit of its ray is the surface at q, and
the ``path`` integrator (unbounded depth, Russian roulette) returns the
outgoing radiance L_o(q) = (E + rho H(q)) / pi of that diffuse point, with
Mitsuba's own next-event estimation (emitter sampling + MIS) at q.  Hence
``B_ref = pi * L_o``, no post-processing.

All radiancemeters of a batch of points are grouped in one ``batch`` sensor
whose film is one pixel per point (box filter: each sample lands in its own
point's pixel), and rendered with ``mi.render``: Mitsuba traces every path in
C++, on all cores.  Why not the alternatives:

* per-ray ``integrator.sample(scene, sampler, ray)`` from a Python loop holds
  the GIL: one core.
* cosine-sampling H(p) about n with radiance from the path integrator finds
  the light only by hitting it (no next-event estimation at p): the Cornell
  light (130 x 105 mm, 549 mm above the floor) covers a fraction
  f ~ A / (pi d^2) ~ 1.4% of the cosine-weighted hemisphere of the floor's
  centre, so the direct part alone has a per-sample relative standard
  deviation of sqrt((1 - f) / f) ~ 8.  Measuring L_o at the surface point
  lets Mitsuba do next-event estimation at p.
* ``irradiancemeter`` measures one whole shape per sensor: a patch shape per
  voxel would be one shape and one 1x1-film ``mi.render`` call (one thread)
  per voxel, and patches floating above the surface occlude their neighbours.

Noise: the samples of a point are split over ``passes`` independent renders
(different seeds); the standard error of a voxel's mean is the spread of the
passes over sqrt(passes).

Everything in the package imports without Mitsuba; the functions here that
need it import it through :func:`load_mitsuba`, which says how to install it.
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple

import numpy as np

from .compare import surface_labels
from .files import scene_hash
from .geometry import patch_points, project_to_surface
from .job import load_job

INSTALL_HINT = "install the reference extra: pip install -e '.[reference]'"
VARIANT = "scalar_rgb"
# Offset of the radiancemeter above the surface point, in voxels.
SENSOR_OFFSET = 1e-2
# Sensors per batch sensor (one scene, one render per pass).
BATCH = 8192


def load_mitsuba():
    """The ``mitsuba`` module with the ``scalar_rgb`` variant set; ImportError with the install hint without it."""
    try:
        import mitsuba as mi
    except ImportError:
        raise ImportError(f"the reference package needs Mitsuba 3: {INSTALL_HINT}") from None
    if mi.variant() != VARIANT:
        mi.set_variant(VARIANT)
    return mi


class MeshScene(NamedTuple):
    """The scene as Mitsuba gets it."""

    triangles: np.ndarray  # (T, 3, 3) float, world
    triangle_material: np.ndarray  # (T,) int, material index
    materials: list  # per material index: (reflectance rgb, exitance rgb W/m^2)
    background: tuple  # exitance of the sky, rgb W/m^2, or a workers.sky.Sky


class Sensors(NamedTuple):
    """The radiancemeters: one ray per measured surface point (m points)."""

    origin: np.ndarray  # (m, 3) float64, world
    direction: np.ndarray  # (m, 3) float64, unit, towards the surface
    material: np.ndarray  # (m,) int, the material the ray must hit first
    h: float  # the voxel size, world


def shapes(mi, scene: MeshScene) -> dict:
    """Scene-dict entries: one ``mi.Mesh`` per material (flat face normals), and the background."""
    out = {}
    for k, (rho, emit) in enumerate(scene.materials):
        tri = np.asarray(scene.triangles, np.float64)[np.asarray(scene.triangle_material) == k]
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
    if hasattr(scene.background, "up"):  # a workers.sky.Sky
        out["background"] = sky_envmap(mi, scene.background)
    elif max(scene.background) > 0.0:
        out["background"] = {"type": "constant",
                             "radiance": {"type": "rgb", "value": [float(b) / math.pi for b in scene.background]}}
    return out


# rows of the latitude-longitude image of a sky: the horizon's step falls between two rows
SKY_ROWS = 2048


def sky_envmap(mi, sky) -> dict:
    """An ``envmap`` emitter of a ``workers.sky.Sky``: its radiance B(d) / pi as a latitude-longitude image.

    Mitsuba's envmap has its pole on +y; ``to_world`` turns +y to the sky's
    up.  The radiance depends on the altitude only, so the image is one
    column repeated; an even number of rows puts the horizon on a row edge.
    """
    from workers.sky import sky_exitance

    theta = (np.arange(SKY_ROWS) + 0.5) / SKY_ROWS * math.pi  # from the pole
    d = np.stack([np.sin(theta), np.cos(theta), np.zeros_like(theta)], axis=1)  # +y up in the image's frame
    up_sky = type(sky)(np.array([0.0, 1.0, 0.0]), sky.above, sky.slope, sky.below)
    column = sky_exitance(up_sky, d) / math.pi
    image = np.ascontiguousarray(np.repeat(column[:, None, :], 8, axis=1).astype(np.float32))
    up = np.asarray(sky.up, np.float64) / np.linalg.norm(sky.up)
    y = np.array([0.0, 1.0, 0.0])
    axis = np.cross(y, up)
    angle = math.degrees(math.atan2(np.linalg.norm(axis), float(y @ up)))
    to_world = (mi.ScalarTransform4f.rotate(axis.tolist() if np.linalg.norm(axis) > 1e-12 else [1.0, 0.0, 0.0],
                                            angle))
    return {"type": "envmap", "bitmap": mi.Bitmap(image), "to_world": to_world}


def integrator(block_size=0) -> dict:
    """The ``path`` integrator: unbounded depth, Russian roulette from depth 5 (unbiased).

    A fixed block size makes a seed give the same samples whatever the
    thread count (Mitsuba seeds each block; block_size 0 picks a size from
    the threads).
    """
    return {"type": "path", "max_depth": -1, "rr_depth": 5, "block_size": int(block_size)}


def _hidden_weights(mi, scene: MeshScene, sensors: Sensors, n, k) -> np.ndarray:
    """``(n, k)`` weights of each voxel's k patch points: 0 for a point inside a closed object.

    A patch point inside a closed object (the floor under a Cornell block,
    which the floor's triangles span) is surface no one sees: seen from the
    point, the first surface along its normal is a back face.  Such points
    get no weight; a voxel left with none keeps all.  Rows sum to 1.
    """
    import drjit as dr

    weight = np.ones((n, k))
    probe = mi.load_dict({"type": "scene", **shapes(mi, scene)})
    for i in range(len(sensors.origin)):
        up = mi.Vector3f(*(-sensors.direction[i]))
        si = probe.ray_intersect(mi.Ray3f(mi.Point3f(*sensors.origin[i]), up))
        if bool(si.is_valid()) and float(dr.dot(si.n, up)) > 0.0:
            weight.flat[i] = 0.0
    weight[weight.sum(axis=1) == 0.0] = 1.0
    weight /= weight.sum(axis=1, keepdims=True)
    return weight


def _batch_sensor(sensors: Sensors, rows, spp) -> dict:
    """One ``batch`` sensor of the radiancemeters ``rows``, a film of one pixel per sensor."""
    sensor = {
        "type": "batch",
        "film": {"type": "hdrfilm", "width": len(rows), "height": 1, "rfilter": {"type": "box"}, "pixel_format": "rgb"},
        "sampler": {"type": "independent", "sample_count": spp},
    }
    for j, i in enumerate(rows):
        sensor[f"m{j:06d}"] = {
            "type": "radiancemeter",
            "origin": sensors.origin[i].tolist(),
            "direction": sensors.direction[i].tolist(),
            "film": {"type": "hdrfilm", "width": 1, "height": 1, "rfilter": {"type": "box"}},
        }
    return sensor


def _bad_hits(mi, msc, sensors: Sensors, rows, n_materials) -> int:
    """How many of the sensor rays ``rows`` do not first hit their own material, from the front, within 3
    offsets (the BSDF is one-sided)."""
    import drjit as dr

    names = {f"material{k}" for k in range(n_materials)}
    bad = 0
    for i in rows:
        direction = mi.Vector3f(*sensors.direction[i])
        si = msc.ray_intersect(mi.Ray3f(mi.Point3f(*sensors.origin[i]), direction))
        ok = bool(si.is_valid()) and si.shape.id() in names and si.shape.id() == f"material{sensors.material[i]}"
        ok = ok and float(si.t) < 3 * SENSOR_OFFSET * sensors.h and float(dr.dot(si.n, direction)) < 0.0
        bad += not ok
    return bad


def _render_passes(mi, scene: MeshScene, sensors: Sensors, *, spp, passes, seed, batch, verbose):
    """B = pi L_o at every sensor, in each of ``passes`` independent renders.

    Returns ``per_pass (passes, m, 3)`` W/m^2, the count of bad hits
    (:func:`_bad_hits`) and the seconds spent in ``mi.render``.
    """
    t0 = time.perf_counter()
    m_sensors = len(sensors.origin)
    per_pass = np.zeros((passes, m_sensors, 3))
    bad = 0
    t_render = 0.0
    for s in range(0, m_sensors, batch):
        rows = range(s, min(m_sensors, s + batch))
        msc = mi.load_dict(
            {"type": "scene", "integrator": integrator(block_size=32), "sensor": _batch_sensor(sensors, rows, spp),
             **shapes(mi, scene)}
        )
        bad += _bad_hits(mi, msc, sensors, rows, len(scene.materials))
        for kp in range(passes):
            t1 = time.perf_counter()
            img = np.array(mi.render(msc, spp=spp, seed=int(seed) * 1_000_003 + s * 7919 + kp), np.float64)
            t_render += time.perf_counter() - t1
            per_pass[kp, s : s + len(rows)] = img.reshape(len(rows), -1)[:, :3] * math.pi
        if verbose:
            print(f"reference    {min(m_sensors, s + batch)}/{m_sensors} points, {time.perf_counter() - t0:.1f}s", flush=True)
    return per_pass, bad, t_render


def _voxel_mean(per_pass, weight):
    """A voxel's value in one pass is the weighted mean over its k points; the passes' spread gives the
    standard error of the voxel's mean.  Returns ``mean, stderr (n, 3)`` (stderr NaN for one pass)."""
    passes, (n, k) = len(per_pass), weight.shape
    voxel_pass = np.einsum("pnkc,nk->pnc", per_pass.reshape(passes, n, k, 3), weight)
    mean = voxel_pass.mean(axis=0)
    if passes > 1:
        stderr = voxel_pass.std(axis=0, ddof=1) / math.sqrt(passes)
    else:
        stderr = np.full_like(mean, np.nan)
    return mean, stderr


def radiosity_at_points(
    triangles, triangle_material, materials, points, normals, point_material, h, *,
    samples=4096, passes=8, seed=0, background=(0.0, 0.0, 0.0), batch=BATCH, patch=1, verbose=False,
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
        (:func:`reference.geometry.patch_points`), ``samples / k`` paths each,
        leaving out points inside a closed object (``patch_hidden`` counts them).

    Returns a dict: ``b_ref (n, 3)`` float64, ``stderr (n, 3)`` standard error of
    b_ref, ``point``/``face_normal`` the nearest surface point and its face
    normal, ``patch_spread (n,)`` (see :func:`reference.geometry.patch_points`;
    1 with ``patch=1``), ``distance`` from the voxel centre to that point,
    ``bad_hits`` (sensor rays whose first hit is not the intended material
    within 3 offsets), ``seconds``, ``paths_per_second``.
    """
    mi = load_mitsuba()
    t0 = time.perf_counter()
    scene = MeshScene(triangles, triangle_material, materials, background)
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
    sensors = Sensors(sensor_q + SENSOR_OFFSET * h * sensor_face, -sensor_face, sensor_material, h)
    weight = _hidden_weights(mi, scene, sensors, n, k) if k > 1 else np.ones((n, k))
    per_pass, bad, t_render = _render_passes(mi, scene, sensors, spp=spp, passes=passes, seed=seed, batch=batch,
                                             verbose=verbose)
    mean, stderr = _voxel_mean(per_pass, weight)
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
        "paths_per_second": len(sensors.origin) * spp * passes / t_render if t_render > 0 else float("nan"),
    }


# Side of the white patch an irradiance sensor measures, and its lift off the
# sensor's point (so that it never coincides with a surface there), in voxels.
PATCH_SIDE = 1e-3
PATCH_LIFT = 1e-4


def irradiance_at_points(triangles, triangle_material, materials, points, normals, h, *, samples=4096, passes=8,
                         seed=0, background=(0.0, 0.0, 0.0), batch=BATCH, verbose=False):
    """Mitsuba's irradiance E (W/m^2) at points facing ``normals``, as an irradiance meter reads it.

    A tiny square of reflectance 1 (side ``PATCH_SIDE h``, lifted
    ``PATCH_LIFT h`` along its normal) is added at each point, and a
    radiancemeter looks at it: its outgoing radiance is E / pi, with
    Mitsuba's next-event estimation at the point, so ``E = pi L_o``.  The
    patches are too small to shade or light anything else.

    Returns a dict: ``e (n, 3)``, ``stderr (n, 3)``, ``bad_hits``, ``samples``, ``seconds``.
    """
    mi = load_mitsuba()
    t0 = time.perf_counter()
    points = np.asarray(points, np.float64).reshape(-1, 3)
    n_hat = np.asarray(normals, np.float64).reshape(-1, 3)
    n_hat = n_hat / np.linalg.norm(n_hat, axis=1, keepdims=True)
    helper = np.where(np.abs(n_hat[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    t = np.cross(helper, n_hat)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    u = np.cross(n_hat, t)
    a = 0.5 * PATCH_SIDE * h
    c = points + PATCH_LIFT * h * n_hat
    corners = [c - a * t - a * u, c + a * t - a * u, c + a * t + a * u, c - a * t + a * u]
    patches = np.concatenate([np.stack([corners[0], corners[1], corners[2]], 1),
                              np.stack([corners[0], corners[2], corners[3]], 1)])
    m = len(materials)
    scene = MeshScene(np.concatenate([np.asarray(triangles, np.float64), patches]),
                      np.concatenate([np.asarray(triangle_material), np.full(len(patches), m)]),
                      list(materials) + [((1.0, 1.0, 1.0), (0.0, 0.0, 0.0))], background)
    passes = max(1, int(passes))
    spp = max(1, int(math.ceil(samples / passes)))
    sensors = Sensors(c + SENSOR_OFFSET * h * n_hat, -n_hat, np.full(len(points), m), h)
    per_pass, bad, t_render = _render_passes(mi, scene, sensors, spp=spp, passes=passes, seed=seed, batch=batch,
                                             verbose=verbose)
    stderr = per_pass.std(axis=0, ddof=1) / math.sqrt(passes) if passes > 1 else np.full(per_pass.shape[1:], np.nan)
    return {"e": per_pass.mean(axis=0), "stderr": stderr, "bad_hits": int(bad), "samples": spp * passes,
            "seconds": time.perf_counter() - t0}


def _voxel_ids(n, subset, seed) -> np.ndarray:
    """Every voxel id (subset None), K ids drawn at random with ``seed`` (subset an int), or the ids given."""
    if subset is None:
        return np.arange(n)
    if np.isscalar(subset):
        rng = np.random.default_rng(seed)
        return np.sort(rng.choice(n, size=min(int(subset), n), replace=False))
    return np.asarray(subset, np.int64)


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
    mi = load_mitsuba()
    job = load_job(job_dir)
    n = len(job["ijk"])
    ids = _voxel_ids(n, subset, seed)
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
