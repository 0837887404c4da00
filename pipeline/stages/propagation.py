"""Stage 3, propagate: iterate B = E + rho * sum w B(I), streaming the visibility store every sweep.

One loop (:func:`iterate`) for both stores and every accelerator: the
visibility method provides the sweep (``pipeline.stages.sweeps``), the
accelerator (``workers.accelerate``: none, extrapolation or Anderson
mixing) what to do between sweeps.  The state of every sweep is
checkpointed, so a job resumes where it stopped and ends bit for bit as an
uninterrupted one.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from pipeline import schema
from pipeline.config import JobConfig
from pipeline.compiling import notice
from pipeline.progress import Phases, say
from pipeline.scene import scene_sky
from pipeline.stages.keys import digest
from pipeline.stages.sweeps import SweepInputs
from pipeline.stages.visibility import Visibility, method_for
from pipeline.stages.voxelize import Voxels
from pipeline.stores import CheckpointWriter, JobDir, load_checkpoint, write_array
from workers import jit
from workers.accelerate import accelerator, contraction_bound, error_scale
from workers.bundles import ElementSet
from workers.buried import SEALED
from workers.direct import RULE as DIRECT_RULE, direct_irradiance, near_creases
from workers.emission import voxel_area
from workers.propagate import direction_weights, weight_scales
from workers.shoot import SMALL_EMITTER_VOXELS, ShotScene, shoot_emitters, shooters
from workers.silhouette import open_sides
from workers.sky import sky_exitance
from workers.sphere import direction_solid_angles

# Bump when a rule of the propagation changes that the key's inputs do not
# show (the error scale, the buried rule, which voxels shoot): checkpoints
# of another version are not resumed.
PROPAGATION_VERSION = 1


@dataclass(frozen=True)
class Radiosity:
    """The propagation's result.

    b : (N, 3) float64 W/m^2 radiosity, h : (N, 3) float64 W/m^2 irradiance
    (:func:`irradiance`), sky : (N,) float64 the sky view factor (the share
    of each element's lines that leave the grid), sky_in : (N, 3) W/m^2
    the irradiance those lines bring from the sky, iterations, history, the
    sweep resumed from.
    """

    b: np.ndarray
    iterations: int
    history: list
    resumed_from: int
    h: np.ndarray = None
    sky: np.ndarray = None
    sky_in: np.ndarray = None


@dataclass(frozen=True)
class Loop:
    """What :func:`iterate` needs besides the sweep and the accelerator.

    job, key : where the checkpoints go and the key they carry, q : the
    contraction factor of one sweep, emit : (N, 3) the E the error scale
    leaves out, tolerance, max_iterations : the stopping rule.
    """

    job: JobDir
    key: str
    q: float
    emit: np.ndarray
    tolerance: float
    max_iterations: int


def propagation_key(vox: Voxels, vis: Visibility, config: JobConfig, shot: np.ndarray | None = None) -> str:
    """Content hash of everything B depends on: the visibility store, materials, emission, the propagation settings
    and the voxels that shoot (by id: which voxels shoot follows from rules a checkpoint must not outlive)."""
    p = config.propagation
    shot_ids = np.flatnonzero(shot) if shot is not None else np.zeros(0, np.int64)
    return digest(
        "propagation", PROPAGATION_VERSION, vis.key, vox.material, vox.reflectance, vox.exitance, vox.emission_weight,
        config.scene.background, config.scene.sky, config.scene.zenith, config.scene.horizontal, config.scene.ground,
        config.scene.up, p.method, p.normalize_weights, p.extrapolate, p.anderson, p.direction_weights,
        # the samples and the sampling rule key only a sampled direct light
        p.direct, *((p.direct_samples, DIRECT_RULE) if p.direct == "sampled" else ()),
        # an array part of its own: digest hashes arrays by their bytes
        shot_ids, np.flatnonzero(vis.unseen) if vis.unseen is not None else np.zeros(0, np.int64),
    )


def reflectance(vox: Voxels, vis: Visibility) -> np.ndarray:
    """``(N, 3)`` the reflectance the propagation solves with: the materials', 0 for the elements no camera
    or element sees (what they reflect reaches nothing)."""
    rho = vox.reflectance[vox.material] if vox.n else np.zeros((0, 3))
    return rho if vis.unseen is None else np.where(vis.unseen[:, None], 0.0, rho)


def propagation_stage(config: JobConfig, job: JobDir, vox: Voxels, vis: Visibility, verbose=True) -> Radiosity:
    """Iterate B = E + rho * sum w B(I), streaming the visibility store in write order every sweep."""
    p = config.propagation
    n = vox.n
    emit = vox.emitted
    rho = reflectance(vox, vis)
    jit.set_threads(os.cpu_count())
    notice("propagate", "propagate", f"propagate-{vis.method}", verbose=verbose)
    solid = direction_solid_angles(vis.offsets, vis.solid_angle, p.direction_weights)
    scale, sums = weight_scales(vox.nq, vis.offsets, solid, p.normalize_weights)
    wdir = direction_weights(vis.offsets, solid)
    # contraction factor of one sweep: the bound on the remaining error uses it
    q = float(np.max(rho.max(axis=1) * (1.0 if p.normalize_weights else sums))) if n else 0.0
    if p.direct == "sampled":
        shot, emit_kept, emit_sweep, received = _sampled(job, vox, vis, config, emit, rho, verbose)
    else:
        shot, emit_kept, emit_sweep, received = _shoot(vox, vis, wdir, scale, emit, rho, verbose)
    emit_shot = emit - emit_kept  # the shot voxels' E, added back at the end

    key = propagation_key(vox, vis, config, shot)
    start = load_checkpoint(job, key, n, verbose)
    it0, state, history = start if start else (0, {"b": emit_sweep.copy()}, [])
    if start:
        say(f"propagate    resuming from the checkpoint of sweep {it0}", verbose)
    sky = sky_exitance(scene_sky(config.scene), vis.offsets)  # (D, 3) what each direction's lines see outside
    inputs = SweepInputs(vox.nq, vox.ijk, vis.offsets, wdir, scale, emit_sweep, rho, sky, vis.buried, vox.crease)
    sweep, what = method_for(vis.method).sweep(job, vox, vis, inputs, p.method)
    accel = f", Anderson mixing of depth {p.anderson}" if p.anderson else (", extrapolating" if p.extrapolate else "")
    say(
        f"propagate    {p.method}, {what} per sweep, {int(np.count_nonzero(vis.buried))} voxels inside solids, "
        f"contraction <= {q:.4f}, stop when the error bound < {p.tolerance:g}" + accel,
        verbose,
    )
    job.set_status(stage="propagate")
    loop = Loop(job, key, q, emit_kept, p.tolerance, p.max_iterations)
    b, it, converged = iterate(sweep, accelerator(p.anderson, p.extrapolate), loop, state, it0, history, verbose)
    del sweep
    t0 = time.perf_counter()
    with Phases("propagate", enabled=verbose, delay=3.0, detail=lambda: "irradiance and sky view factor"):
        unit = gather_sweep(job, vox, vis, inputs)
        real = gather_sweep(job, vox, vis, inputs, sky) if sky.any() else None
        h, sky_factor, sky_in = irradiance(unit, real, b, emit, emit_shot, rho, received)
    del unit, real
    b = b + emit_shot
    store = job.open_results()
    write_array(store, schema.RADIOSITY_H, h.astype(np.float32))
    write_array(store, schema.RADIOSITY_SKY, sky_factor.astype(np.float32))
    say(f"propagate    irradiance and sky view factor of every element, {time.perf_counter() - t0:.1f}s", verbose)
    arr = write_array(store, schema.RADIOSITY_B, b.astype(np.float32))
    arr.attrs.update(
        {"iterations": it, "method": p.method, "converged": converged, "residuals": [h["change"] for h in history],
         "key": key}
    )
    if not converged:
        say(f"propagate    stopped at max_iterations={p.max_iterations} with error bound {history[-1]['bound']:.3e}",
            verbose)
    return Radiosity(b, it, history, it0, h, sky_factor, sky_in)


# the reflectance of the gathering sweeps: small enough that B = rho s a / (1 - rho s own) is rho s a to 1e-6
GATHER_RHO = 2.0**-20


def gather_inputs(vox: Voxels, vis: Visibility, config: JobConfig) -> SweepInputs:
    """The sweeps' terms that :func:`gather_sweep` uses (the weights, the buried states), for a solved job."""
    p = config.propagation
    solid = direction_solid_angles(vis.offsets, vis.solid_angle, p.direction_weights)
    scale, _ = weight_scales(vox.nq, vis.offsets, solid, p.normalize_weights)
    zero = np.zeros((vox.n, 3))
    return SweepInputs(vox.nq, vox.ijk, vis.offsets, direction_weights(vis.offsets, solid), scale, zero, zero,
                       np.zeros(3), vis.buried, vox.crease)


def gather_sweep(job, vox, vis, inputs: SweepInputs, background=None):
    """``gather(x) -> (N, 3)``: per element ``s sum_j w_j x(I(., v_j))`` over its lines, misses seeing the sky.

    The sweep of the store with E = 0 and a reflectance so small that the
    lines the buried rule (``workers.buried``) lets an element see itself
    weigh nothing: what each element's lines that keep their hits gather,
    plus what its lines that leave the grid see: ``background`` (D, 3), by
    default 1 in every channel and direction (so that ``gather(0)`` is the
    sky view factor).  One Jacobi sweep per call, streaming the store.
    """
    table = np.ones((len(vis.offsets), 3)) if background is None else background
    t = inputs._replace(emit=np.zeros_like(inputs.emit), rho=np.full_like(inputs.rho, GATHER_RHO), background=table)
    sweep, _ = method_for(vis.method).sweep(job, vox, vis, t, "jacobi")
    return lambda x: sweep(np.ascontiguousarray(x, np.float64)) / GATHER_RHO


def irradiance(unit, real, g, emit, emit_shot, rho, received):
    """The irradiance H ``(N, 3)`` W/m^2 of every element, its sky view factor ``(N,)`` and its sky light ``(N, 3)``.

    ``unit`` and ``real`` are :func:`gather_sweep` s with a sky of 1 and with
    the job's (None for a black one); ``g`` (N, 3) is the sweeps' answer (B
    less the shot emitters' E), ``emit`` (N, 3) every element's E,
    ``emit_shot`` that of the shot ones, ``rho`` (N, 3) the propagation's
    reflectance, ``received`` (N, 3) the shot irradiance.

    Where rho > 0, ``H = (B - E) / rho``: the solved B's own irradiance.
    Elsewhere (black, or an element no one sees) H is gathered from the
    store: what its lines meet (``g``), the sky through the lines that leave
    the grid, the shot light, and its own B through the lines the buried
    rule turns back to it.  The sky view factor is the share of an element's
    lines that leave the grid, by the same rules, and the sky light what they
    bring.
    """
    n = len(g)
    if n == 0:
        return np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3))
    # one sweep, two answers, the channels being independent: of 0 the share of
    # the lines that leave the grid, of 1 also of those that meet an element
    # (1 less the weight of the lines turned back to the element)
    shares = unit(np.stack([np.zeros(n), np.ones(n), np.zeros(n)], axis=1))
    sky, seen = shares[:, 0], shares[:, 1]
    sky_in = real(np.zeros((n, 3))) if real is not None else np.zeros((n, 3))
    b = g + emit_shot
    h = np.where(rho > 0, (b - emit) / np.where(rho > 0, rho, 1.0), 0.0)
    black = ~(rho > 0)
    if black.any():
        direct = real(g) if real is not None else unit(g) - sky[:, None]
        explicit = direct + received + (1.0 - seen)[:, None] * b
        h = np.where(black, explicit, h)
    return np.maximum(h, 0.0), sky, sky_in


def iterate(sweep, accel, loop: Loop, state, it0=0, history=None, verbose=False):
    """Sweep until the error bound is below the tolerance or ``max_iterations`` sweeps are done.

    Parameters
    ----------
    sweep : ``sweep(x) -> S(x)``, (N, 3) float64 to a new (N, 3) float64
    accel : an accelerator of ``workers.accelerate`` (:func:`workers.accelerate.accelerator`)
    loop : :class:`Loop`
    state : the arrays of the checkpoint resumed from (``{"b": B_0}`` for a fresh start)
    it0, history : the sweeps done before, and their history (extended in place)

    Returns
    -------
    (answer (N, 3), sweeps done, converged)
    """
    history = [] if history is None else history
    x = accel.resume(state["b"], state)
    converged = bool(history and history[-1]["bound"] < loop.tolerance)
    it = it0
    # the state of sweep k is written while sweep k + 1 runs (pipeline.stores.CheckpointWriter)
    with CheckpointWriter() as checkpoints:
        while it < loop.max_iterations and not converged:
            t0 = time.perf_counter()
            with _sweep_progress(sweep, it + 1, verbose):
                s = sweep(x)  # a new array (Gauss-Seidel works on a copy)
            it += 1
            f = s - x
            top = error_scale(s, loop.emit)
            rel = float(np.abs(f).max()) / top if top > 0 else 0.0
            seen = accel.observe(x, s, f, top, contraction_bound(rel, loop.q))
            converged = seen.bound < loop.tolerance
            x = accel.next_iterate(converged)
            history.append({"iteration": it, "change": rel, "bound": seen.bound, **seen.record,
                            "monotone": bool(len(f) == 0 or f.min() >= -1e-13 * top),
                            "seconds": time.perf_counter() - t0})
            checkpoints.save(loop.job, loop.key, it, accel.checkpoint(converged), history)
            loop.job.set_status(stage="propagate", iteration=it, residual=rel, error_bound=seen.bound)
            say(f"propagate    sweep {it:4d}  residual {rel:.3e}  error bound {seen.bound:.3e}{seen.note}"
                f"  {history[-1]['seconds']:.2f}s", verbose)
    return accel.answer, it, converged


def _sampled(job, vox, vis, config, emit, rho, verbose):
    """Direct light by sampling the emitters (``workers.direct``), in the shot's terms (:func:`_shoot`).

    Every emitting element is "shot": the sweeps iterate on G = B - E, so the
    lines carry only reflected light, and each element's direct irradiance
    comes from points drawn on the emitters.  With one element a voxel, a
    voxel at an edge or a contact (a crease voxel, or one beside it) holds one
    point for two faces, and a point cannot tell which side of the other face
    it is on: those take the lines' direct light instead, one gather sweep of
    the emitters' E.  Elements no output sees, and those sealed inside solids,
    draw nothing.
    """
    n = vox.n
    t0 = time.perf_counter()
    emitting = emit.max(axis=1) > 0 if n else np.zeros(0, bool)
    if not emitting.any():
        return emitting, emit, emit, np.zeros_like(emit)
    active = (vox.traced > 0) & (vis.buried != SEALED)
    if vis.unseen is not None:
        active &= ~vis.unseen
    band = np.zeros(n, bool) if vox.elements else near_creases(vox.ijk, vox.crease > 0)
    received = direct_irradiance(vox.children, vox.depth, vox.grid.dims, vox.ijk, vox.normal, vox.count, vox.anchor,
                                 emit, voxel_area(vox.normal), active & ~band, config.propagation.direct_samples)
    note = ""
    if band.any():
        lines = gather_sweep(job, vox, vis, gather_inputs(vox, vis, config), np.zeros((len(vis.offsets), 3)))(emit)
        received = np.where(band[:, None], lines, received)
        note = f"; {int(np.count_nonzero(band))} at edges and contacts along the lines"
    emit_kept = np.where(emitting[:, None], 0.0, emit)
    say(f"propagate    direct light of {int(np.count_nonzero(active & ~band))} elements from points on "
        f"{int(np.count_nonzero(emitting))} emitter elements in at most {config.propagation.direct_samples} "
        f"strata{note}, {time.perf_counter() - t0:.1f}s", verbose)
    return emitting, emit_kept, emit_kept + rho * received, received


def _sweep_progress(sweep, it, verbose):
    """The line of sweep ``it`` under way, with its chunks gathered so far (silent for a sweep of a few seconds)."""
    count = getattr(sweep, "chunks", None)
    if count is None:
        return Phases("propagate", enabled=verbose, delay=3.0, detail=lambda: f"sweep {it:4d}")
    return Phases("propagate", enabled=verbose, delay=3.0,
                  detail=lambda: f"sweep {it:4d}  {count.done}/{count.total} chunks")


def _shoot(vox, vis, wdir, scale, emit, rho, verbose):
    """The shot (``workers.shoot``): which voxels shoot, and the E the sweeps carry.

    Emitter voxels whose cube sides stand out of their surface (a light
    smaller than a voxel, a floating panel's edge), and all of an emitter of
    a few voxels, shoot their emitted light along the walk's lines before the
    sweeps; the sweeps iterate on G = B - E(shot), gathering only the
    reflected part of those voxels' B.  Returns ``shot (N,) bool``, the E
    the sweeps keep ``(N, 3)``, the E they carry (kept E plus rho times
    the shot irradiance) and the shot irradiance ``(N, 3)``.
    """
    n = vox.n
    t0 = time.perf_counter()
    emitting = emit.max(axis=1) > 0 if n else np.zeros(0, bool)
    shot = np.zeros(n, bool)
    if emitting.any():
        sides = open_sides(vox.ijk, vox.nq, vox.children, vox.depth, emitting & (vox.crease == 0))
        shot = shooters(sides, emitting, vox.material, len(vox.material_names), vis.buried)
    if not shot.any():
        return shot, emit, emit, np.zeros_like(emit)
    emit_kept = np.where(shot[:, None], 0.0, emit)
    # the walk's surface elements shoot along their own lines
    elements = (ElementSet(vox.ijk, vox.nq, vox.anchor, vox.count, vox.proxy, vox.traced, vox.surface)
                if vox.elements else None)
    scene = ShotScene(vox.children, vox.depth, np.asarray(vox.grid.dims, np.int64), vox.ijk, vox.nq, vox.crease,
                      voxel_area(vox.normal), vis.offsets, wdir, scale, elements)
    with Phases("propagate", enabled=verbose, delay=3.0, detail=lambda: "shooting the small emitters' light"):
        received, lines, share = shoot_emitters(scene, emit, shot, vis.buried)
    say(f"propagate    {int(np.count_nonzero(shot))} emitter voxels (open sides, or an emitter of under "
        f"{SMALL_EMITTER_VOXELS} voxels) shot their light along {lines} lines, "
        f"{'none' if share is None else f'{100.0 * share:.1f}%'} of it delivered to a surface, "
        f"{time.perf_counter() - t0:.1f}s", verbose)
    return shot, emit_kept, emit_kept + rho * received, received
