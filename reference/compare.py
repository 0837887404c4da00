"""A job's radiosity against a reference: errors per surface and per voxel, and their report.

Errors are reported per *surface*: a material, except that the Cornell box's
``white`` is split by geometry (:func:`surface_labels`).  A surface's mean is
area-weighted (weight h^2 / max|n_i|, the mesh area a voxel stands for).  The
reference's standard error of a mean combines the voxels' errors (independent
voxels).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from pipeline import schema

from .files import REGENERATE_HINT
from .job import open_store

# Voxels whose reference radiosity (channel sum) is below this fraction of
# the median are left out of the comparison: their reference point receives
# no light at all (floor under a block).
DEFAULT_FLOOR = 0.01
# Accuracy targets: every surface's mean B within 3% per channel, and a
# per-voxel relative RMSE under 10%.
SURFACE_TARGET = 0.03
VOXEL_RMSE_TARGET = 0.10
# A voxel is on one flat face when its normal lies within this angle of the
# reference point's face (and its patch is flat too).
FLAT_DEGREES = 10.0

CORNELL_MATERIALS = ("cornell_box:light", "cornell_box:green", "cornell_box:red", "cornell_box:white")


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

    Returns ``label (n,) int32`` and the list of names it indexes.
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


def seen_voxels(job_dir, oversample=2) -> np.ndarray:
    """``(N,) bool``: the voxels the job's cameras see, the first hit of a ray through each pixel.

    Rays are cast through the octree as the display casts them
    (``workers.render.hit_ids``), at ``oversample`` times each camera's width
    and height.  A scene's meshes run on where no camera looks (a floor
    under its walls, the backs of shelves and pictures on a wall): over the
    seen voxels a comparison measures what the images show.
    """
    from pipeline.config import load_config
    from workers.render import camera_rays, element_ids, hit_ids

    group, job = open_store(job_dir)
    config = load_config(job.config_path)
    children = np.asarray(group[schema.OCTREE_CHILDREN.name][...])
    seen = np.zeros(group[schema.VOXELS_IJK.name].shape[0], bool)
    grid = (children, int(group.attrs["octree_depth"]), np.array(group.attrs["grid_dims"], np.int64),
            np.array(group.attrs["grid_origin"], np.float64), float(group.attrs["voxel_size"]))
    # the walk's voxels may hold several surface elements: the one each ray faces
    elements = len(voxel_rows(group)) != len(seen)
    if elements:
        faces = (group[schema.ELEMENTS_COUNT.name][...], group[schema.VOXELS_NORMAL.name][...],
                 group[schema.ELEMENTS_ANCHOR.name][...])
    for cam in config.cameras:
        origin, dirs = camera_rays(cam.position, cam.look_at, cam.up, cam.fov, oversample * cam.width,
                                   oversample * cam.height)
        ids = element_ids(*grid, origin, dirs, *faces) if elements else hit_ids(*grid, origin, dirs)
        seen[ids[ids >= 0]] = True
    return seen



def subset_reference(reference, keep) -> dict:
    """The reference restricted to its voxels where ``keep`` ``(len(ids),) bool`` holds."""
    n = len(reference["ids"])
    return {k: (v[keep] if isinstance(v, np.ndarray) and v.ndim >= 1 and len(v) == n else v) for k, v in reference.items()}


class Matched(NamedTuple):
    """A job's voxels next to the reference's, row for row (K matched voxels)."""

    ours: np.ndarray  # (K, 3) float64, the job's B, W/m^2
    ref: np.ndarray  # (K, 3) float64, the reference's B with the job's emission weights, W/m^2
    err: np.ndarray  # (K, 3) float64, the reference's standard error
    normal: np.ndarray  # (K, 3) float64, the job's voxel normals
    area: np.ndarray  # (K,) float64, mesh area each voxel stands for, world^2
    keep: np.ndarray  # (K,) bool, voxels above the floor
    threshold: float  # the floor, in channel-sum W/m^2


def voxel_rows(group) -> np.ndarray:
    """``(V,) int64``: the row of each voxel (in the voxels' Morton order) that a per-voxel reference compares.

    With one element a voxel (the parallel lines) that is the voxel's row.
    The walk's voxels hold surface elements (``workers.elements``): an
    emitter's front if there is one (a voxel of a light in its ceiling was
    the light's), else the traced element on a mesh's own side with the
    largest area in the voxel (the face a reference point of that voxel lies
    on; at an edge, the larger of its faces).
    """
    count = np.asarray(group[schema.ELEMENTS_COUNT.name][...]) if schema.ELEMENTS_COUNT.name in group else None
    n = group[schema.VOXELS_IJK.name].shape[0]
    if count is None or np.count_nonzero(count) == n:
        return np.arange(n)
    first = np.flatnonzero(count)
    front = np.asarray(group[schema.ELEMENTS_FRONT.name][...]).astype(bool)
    traced = np.asarray(group[schema.ELEMENTS_TRACED.name][...]).astype(bool)
    area = np.asarray(group[schema.ELEMENTS_AREA.name][...], np.float64)
    material = np.asarray(group[schema.VOXELS_MATERIAL.name][...])
    emits = (np.asarray(group[schema.MATERIALS_EXITANCE.name][...]).max(axis=1) > 0)[material]
    # an emitter's front first (a reference voxel of a light in its ceiling lies on the light),
    # then traced front sides, by area
    score = np.where(front & traced, area + 1.0, np.where(front, area, -1.0)) + 10.0 * (emits & front)
    voxel = np.repeat(np.arange(len(first)), count[first])
    order = np.lexsort((-score, voxel))  # by voxel, best first
    best = np.empty(len(first), np.int64)
    starts = np.searchsorted(voxel[order], np.arange(len(first)))
    best[:] = order[starts]
    return best


def match(job_dir, reference, floor=DEFAULT_FLOOR, b=None) -> Matched:
    """The job's voxels of the reference, checked to be the same voxels (same ijk, else ``ValueError``).

    A voxel on an emitter's rim emits the fraction w of E that the emitter
    covers of it (``voxels/emission_weight``): its B is w E + rho H over the
    voxel, while the reference point lies on the emitter (E + rho H).  So the
    reference's E is taken w times too: like is compared with like.
    """
    group, _ = open_store(job_dir)
    rows = voxel_rows(group)
    ids = np.asarray(reference["ids"], np.int64)
    if ids.max(initial=-1) < len(rows):
        ids = rows[ids]  # the reference's voxels, as the job's rows
    ijk = np.asarray(group[schema.VOXELS_IJK.name][...])
    if ids.max(initial=-1) >= len(ijk) or not np.array_equal(ijk[ids], np.asarray(reference["ijk"])):
        raise ValueError(
            f"{job_dir}: its voxels differ from the reference's ({len(ijk)} voxels here, reference of a job with "
            f"{reference.get('n_voxels', '?')}): {REGENERATE_HINT}"
        )
    if b is None:
        b = np.asarray(group[schema.RADIOSITY_B.name][...], np.float64)
    ours = np.asarray(b, np.float64)[ids]
    ref = np.asarray(reference["b_ref"], np.float64)
    w = np.asarray(group[schema.VOXELS_EMISSION_WEIGHT.name][...], np.float64)[ids]
    material = np.asarray(group[schema.VOXELS_MATERIAL.name][...])[ids]
    emit = np.asarray(group[schema.MATERIALS_EXITANCE.name][...], np.float64)[material]
    ref = ref - (1.0 - w)[:, None] * emit
    normal = np.asarray(group[schema.VOXELS_NORMAL.name][...], np.float64)[ids]
    h = float(group.attrs["voxel_size"])
    area = h * h / np.maximum(np.abs(normal).max(axis=1), 1e-6)
    total = ref.sum(axis=1)
    threshold = floor * float(np.median(total))
    return Matched(ours, ref, np.asarray(reference["stderr"], np.float64), normal, area, total > threshold,
                   float(threshold))


def surface_means(m: Matched, surface, names) -> list:
    """Per surface with kept voxels: voxel counts, area-weighted means of ours and the reference, the
    relative error per channel and the reference's relative standard error of its mean."""
    surfaces = []
    for s, name in enumerate(names):
        sel = surface == s
        use = sel & m.keep
        if not use.any():
            continue
        w = m.area[use] / m.area[use].sum()
        m_ours = w @ m.ours[use]
        m_ref = w @ m.ref[use]
        m_err = np.sqrt((w**2) @ (m.err[use] ** 2))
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
    return surfaces


def _flat_and_edge(m: Matched, reference, d, good) -> dict:
    """RMSE on voxels of one flat face against edge and corner voxels, whose one normal stands for two faces.

    For the edge voxels also sum(ours) / sum(reference): their errors of
    either sign need not cancel (``workers.coverage.crease_normals``).
    """
    cos_flat = math.cos(math.radians(FLAT_DEGREES))
    flat = np.sum(m.normal * np.asarray(reference["face_normal"], np.float64), axis=1) > cos_flat
    # the patch inside the cube is one flat face too
    flat &= np.asarray(reference["patch_spread"], np.float64) > cos_flat
    flat = flat[m.keep]
    gf, ge = good & flat[:, None], good & ~flat[:, None]
    edge_sum = float("nan")
    if (~flat).any():
        edge_sum = float(m.ours[m.keep][~flat].sum() / m.ref[m.keep][~flat].sum())
    return {
        "voxels_flat": int(flat.sum()),
        "voxel_rel_rmse_flat": float(np.sqrt(np.mean(d[gf] ** 2))) if gf.any() else float("nan"),
        "voxel_rel_rmse_edge": float(np.sqrt(np.mean(d[ge] ** 2))) if ge.any() else float("nan"),
        "edge_sum_ratio": edge_sum,
    }


def voxel_errors(m: Matched, reference) -> dict:
    """Per-voxel relative errors over the kept voxels: RMSE overall and per channel, the reference's own
    relative noise (RMS and median of stderr / B_ref), the RMSE with that noise removed in quadrature, and
    the flat-face and edge split of :func:`_flat_and_edge`."""
    r = m.ref[m.keep]
    with np.errstate(divide="ignore", invalid="ignore"):
        d = (m.ours[m.keep] - r) / r
        noise = m.err[m.keep] / r
    good = np.isfinite(d) & (r > 0)
    rmse = float(np.sqrt(np.mean(d[good] ** 2)))
    noise_rms = float(np.sqrt(np.mean(noise[good] ** 2)))
    return {
        "voxel_rel_rmse": rmse,
        "voxel_rel_rmse_channels": [float(np.sqrt(np.mean(d[good[:, c], c] ** 2))) for c in range(3)],
        "ref_voxel_rel_noise": noise_rms,
        "ref_voxel_rel_noise_median": float(np.median(noise[good])) if good.any() else float("nan"),
        "voxel_rel_rmse_denoised": float(math.sqrt(max(rmse**2 - noise_rms**2, 0.0))),
        **_flat_and_edge(m, reference, d, good),
    }


def compare(job_dir, reference, floor=DEFAULT_FLOOR, b=None) -> dict:
    """Compare a job's B with a reference (from :func:`reference.reference_radiosity` or
    :func:`reference.load_reference`).

    Voxels are matched by id and must have the same ijk (else ``ValueError``).
    Voxels whose reference (channel sum) is below ``floor`` times its median
    are left out: their reference point receives no light (for the Cornell
    box: floor voxels whose centre lies under a block).  ``b (N, 3)``, when
    given, replaces the job's ``radiosity/B``.

    Returns a dict: ``surfaces`` (:func:`surface_means`), the per-voxel
    errors of :func:`voxel_errors`, counts, the floor, the worst surface
    error and whether the targets are met.
    """
    m = match(job_dir, reference, floor, b)
    surfaces = surface_means(m, np.asarray(reference["surface"]), list(reference["surface_names"]))
    errors = voxel_errors(m, reference)
    worst = max((abs(e) for s in surfaces for e in s["rel_error"] if np.isfinite(e)), default=float("nan"))
    return {
        "surfaces": surfaces,
        "voxels": int(len(reference["ids"])),
        "voxels_used": int(m.keep.sum()),
        "floor": m.threshold,
        **errors,
        "worst_surface_error": float(worst),
        "surface_target": SURFACE_TARGET,
        "voxel_rmse_target": VOXEL_RMSE_TARGET,
        "reference_patch": int(reference.get("patch", 1)),
        "meets_surface_target": bool(worst < SURFACE_TARGET),
        "meets_voxel_target": bool(errors["voxel_rel_rmse"] < VOXEL_RMSE_TARGET),
    }


def format_report(report, seconds=None, samples=None) -> str:
    """The comparison of :func:`compare` as a plain-text table (``seconds``, ``samples``: of the reference)."""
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
    edge_sum = report.get("edge_sum_ratio", np.nan)
    lines += [
        f"per-voxel relative RMSE: {100 * report['voxel_rel_rmse']:.2f}% (R {100 * c[0]:.2f}%, G {100 * c[1]:.2f}%, "
        f"B {100 * c[2]:.2f}%) over {report['voxels_used']}/{report['voxels']} voxels with B_ref > {report['floor']:.4g}",
        f"  on flat faces ({report['voxels_flat']} voxels, normal within {FLAT_DEGREES:g} deg of the face, one face in "
        f"the cube): {100 * report['voxel_rel_rmse_flat']:.2f}%; edge/corner voxels: {100 * report['voxel_rel_rmse_edge']:.2f}%"
        + (f" (sum of ours / sum of Mitsuba's {edge_sum:.3f})" if np.isfinite(edge_sum) else ""),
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
