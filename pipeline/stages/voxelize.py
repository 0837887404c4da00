"""Stage 1, voxelize: scene -> surface voxels, normals, materials, emission weights and the octree."""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass

import numpy as np

from pipeline import schema, warmup
from pipeline.config import JobConfig
from pipeline.compiling import notice
from pipeline.progress import Phases, say
from pipeline.scene import load_scene
from pipeline.stores import JobDir, write_array
from workers.element_lines import leaf_elements
from workers.elements import build_elements, with_neighbour_samples
from workers.emission import (
    crease_flags,
    crease_voxel_normals,
    element_emission_weights,
    emission_weights,
    voxel_area,
    emitter_rims,
    scaled_to_mesh_power,
    thin_counts,
    triangle_areas,
)
from workers.grid import Grid, grid_for_bounds
from workers.lines import NORMAL_SCALE, quantize_normals
from workers.objects import surface_objects, voxel_objects
from workers.octree import build_octree, depth_for, morton_order
from workers.voxelize import reorder_voxels, voxelize


@dataclass(frozen=True)
class Voxels:
    """The voxelized scene, in memory: its N surface elements (ids are rows) and their V voxels.

    With ``[voxelization] elements`` a voxel holds one element per side of
    each distinct surface in it (``workers.elements``); without, one (N = V).

    ijk : (N, 3) int32, the element's voxel; normal : (N, 3) float32, nq : (N, 3) int32,
    crease : (N,) int8, material : (N,) int32, children : octree (its leaves
    hold each voxel's first element), depth : int, grid : Grid,
    reflectance / exitance : (M, 3) float64 per material.
    emission_weight : (N,) float64, fraction of its material's exitance each
        element emits (see ``workers.emission``).
    anchor : (N, 3) int32, where its lines start (1/ANCHOR_SCALE voxel from the voxel's centre),
    count : (N,) int32, at a voxel's first element its number of elements,
    proxy : (N,) int32, the element a line that meets it sees,
    traced : (N,) int8, 1 where the element's lines are traced,
    front : (N,) int8, 1 for the side the mesh's faces point to,
    surface : (N,) int32, the connected surface it belongs to (``pipeline.scene.Scene``),
    area : (N,) float64, its piece's area in its voxel, voxel^2 (0 without elements).
    elements : bool, ``[voxelization] elements``: the rows are surface elements (else one a voxel).
    object : (N,) int32, its ``[[objects]]`` entry (``workers.objects``); object_names : their names.
    mesh_area : (O, M) float64, world^2 of mesh of each object and material.
    bounds : ((3,), (3,)) world, the scene's bounding box.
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
    anchor: np.ndarray = None
    count: np.ndarray = None
    proxy: np.ndarray = None
    traced: np.ndarray = None
    front: np.ndarray = None
    surface: np.ndarray = None
    area: np.ndarray = None
    elements: bool = False
    object: np.ndarray = None
    object_names: tuple = ()
    mesh_area: np.ndarray = None
    bounds: tuple = None

    @property
    def n(self):
        return int(self.ijk.shape[0])

    @property
    def emitted(self):
        """``(N, 3) float64`` W/m^2 each element's emitted exitance: its material's E times its emission weight."""
        if not self.n:
            return np.zeros((0, 3))
        return self.exitance[self.material] * self.emission_weight[:, None]

    @property
    def voxels(self):
        """V, the number of voxels."""
        return int(np.count_nonzero(self.count))


def voxelize_stage(config: JobConfig, job: JobDir, verbose=True, scene=None) -> Voxels:
    """Scene -> surface voxels, normals, materials and the octree; written to the store.

    ``scene``: the config's ``pipeline.scene.Scene`` if the caller has loaded it already.
    """
    scene = load_scene(config) if scene is None else scene
    elements = config.voxelization.elements
    notice("voxelize", "voxelize", *(("voxelize-elements",) if elements else ()), verbose=verbose)
    if not (config.cluster.scheduler or elements):
        # the visibility's kernels compile on the core this stage leaves idle (a first run only)
        warmup.start(job, config.visibility.method, verbose)
    with Phases("voxelize", 4 if elements else 5, enabled=verbose) as phases:
        vox = _voxels(config, job, scene, phases)
    grid = vox.grid
    what = f"{vox.n} surface elements in {int(vox.voxels)} voxels" if elements else f"{vox.n} surface voxels"
    say(f"voxelize     {len(scene.triangles)} triangles -> {what}, grid {grid.dims[0]}x{grid.dims[1]}x{grid.dims[2]}, "
        f"voxel {grid.h:.4g} world units, octree {len(vox.children)} nodes", verbose)
    return vox


def _voxels(config, job, scene, phases):
    """The scene's Voxels, written to the store; ``phases`` (:class:`pipeline.progress.Phases`) told each step."""
    phases.phase("voxelizing the triangles")
    bmin, bmax = scene.bounds()
    grid = grid_for_bounds(bmin, bmax, config.voxelization.resolution)
    depth = depth_for(grid.dims)
    exitance = np.array([m.exitance for m in scene.materials], np.float64).reshape(-1, 3)
    reflectance = np.array([m.reflectance for m in scene.materials], np.float64).reshape(-1, 3)
    names = [m.name for m in scene.materials]
    tri_grid = grid.to_grid(scene.triangles)
    # emitters win voxels they share with a coplanar surface (the Cornell light in its ceiling)
    priority = (exitance.max(axis=1) > 0).astype(np.int32)
    n_obj, n_mat = len(scene.object_names), len(names)
    pair_area = np.bincount(scene.triangle_object * n_mat + scene.triangle_material,
                            weights=triangle_areas(scene.triangles), minlength=n_obj * n_mat).reshape(n_obj, n_mat)
    if config.voxelization.elements:
        vox = _elements(scene, grid, depth, tri_grid, priority, names, reflectance, exitance, phases)
        vox = dataclasses.replace(vox, mesh_area=pair_area, bounds=(bmin, bmax))
        phases.phase("writing the store")
        _write(job, vox)
        return vox
    # the samples are kept only where a voxel's object must be chosen among several
    several = n_obj > 1
    out = voxelize(tri_grid, scene.corner_normals, scene.triangle_material, priority, np.array(grid.dims),
                   with_centred=True, with_samples=several)
    ijk, normal, material, centred, spread, covered, share = out[:7]
    obj = (voxel_objects(out[7], scene.triangle_object, scene.triangle_material, material) if several
           else np.zeros(len(ijk), np.int32))
    del out
    phases.phase("normals at edges and corners")
    # a crease voxel (box edge or corner) averages faces more than 18 degrees apart
    crease = crease_flags(spread)
    _warn_thin_surfaces(config, thin_counts(spread, material, len(names)), names)
    normal = crease_voxel_normals(tri_grid, ijk, normal, crease, grid.dims)
    phases.phase("emission weights")
    mesh_area = np.bincount(scene.triangle_material, weights=triangle_areas(scene.triangles), minlength=len(names))
    material, rim, rim_area = emitter_rims(tri_grid, scene.triangle_material, exitance, ijk, material, normal,
                                           grid.dims)
    weight = emission_weights(normal, covered, share, crease, material, mesh_area, grid.h, rim=rim,
                              rim_area=rim_area)
    phases.phase("octree")
    order = morton_order(ijk)
    ijk, normal, material, weight, crease = ijk[order], normal[order], material[order], weight[order], crease[order]
    n = len(ijk)
    vox = Voxels(ijk, normal, quantize_normals(normal), crease, material, build_octree(ijk, depth), depth, grid,
                 tuple(names), reflectance, exitance, weight, np.zeros((n, 3), np.int32), np.ones(n, np.int32),
                 np.arange(n, dtype=np.int32), np.ones(n, np.int8), np.ones(n, np.int8), np.zeros(n, np.int32),
                 np.zeros(n), object=obj[order], object_names=scene.object_names, mesh_area=pair_area,
                 bounds=(bmin, bmax))
    phases.phase("writing the store")
    _write(job, vox)
    return vox


def _elements(scene, grid, depth, tri_grid, priority, names, reflectance, exitance, phases):
    """The scene's surface elements (``workers.elements``) as Voxels, in the voxels' Morton order."""
    ijk, _, _, samples = voxelize(tri_grid, scene.corner_normals, scene.triangle_material, priority,
                                  np.array(grid.dims), with_samples=True)
    phases.phase("surface samples of the neighbours")
    order = morton_order(ijk)
    samples = with_neighbour_samples(reorder_voxels(samples, order), tri_grid, scene.corner_normals, ijk[order])
    phases.phase("surface elements, octree and emission")
    el = build_elements(tri_grid, samples, scene.triangle_surface, scene.triangle_material, scene.surface_closed,
                        ijk[order], emitting=priority > 0)
    count = np.zeros(len(el.voxel), np.int32)
    count[el.first[:-1][np.diff(el.first) > 0]] = np.diff(el.first)[np.diff(el.first) > 0]
    children = leaf_elements(build_octree(el.voxel_ijk, depth), el.first)
    weight = np.where(el.hidden, 0.0, element_emission_weights(el.normal, el.clipped, el.share, el.front))
    # an emitter smaller than its voxels would radiate their whole cubes: scaled to its mesh power
    mesh_area = np.bincount(scene.triangle_material, weights=triangle_areas(scene.triangles), minlength=len(names))
    weight = scaled_to_mesh_power(weight, voxel_area(el.normal) * grid.h**2, el.material, mesh_area)
    # a voxel of several parts (an edge, a corner, a contact) is a crease: its
    # sides are no emitter's open outline (workers.silhouette)
    return Voxels(np.ascontiguousarray(el.voxel_ijk[el.voxel]), el.normal, quantize_normals(el.normal),
                  (el.parts > 1).astype(np.int8), el.material, children, depth, grid, tuple(names), reflectance,
                  exitance, weight, el.anchor, count, el.proxy,
                  ((el.proxy == np.arange(len(el.proxy))) & ~el.hidden).astype(np.int8), el.front.astype(np.int8),
                  el.object, el.area, True,
                  surface_objects(scene.triangle_surface, scene.triangle_object, len(scene.surface_closed))[el.object],
                  scene.object_names)


def _write(job, vox):
    group = job.open_store()
    group.attrs.update(
        {
            "grid_origin": list(vox.grid.origin),
            "voxel_size": vox.grid.h,
            "grid_dims": list(vox.grid.dims),
            "octree_depth": vox.depth,
            "normal_scale": NORMAL_SCALE,
            "elements": bool(vox.elements),
            "material_names": list(vox.material_names),
            "object_names": list(vox.object_names),
            "scene_bounds": [[float(c) for c in b] for b in vox.bounds],
        }
    )
    write_array(group, schema.VOXELS_IJK, vox.ijk)
    write_array(group, schema.VOXELS_POSITION, vox.grid.centres(vox.ijk))
    write_array(group, schema.VOXELS_NORMAL, vox.normal)
    write_array(group, schema.VOXELS_NORMAL_INT, vox.nq)
    write_array(group, schema.VOXELS_MATERIAL, vox.material)
    write_array(group, schema.VOXELS_CREASE, vox.crease)
    write_array(group, schema.MATERIALS_REFLECTANCE, vox.reflectance)
    write_array(group, schema.MATERIALS_EXITANCE, vox.exitance)
    write_array(group, schema.VOXELS_EMISSION_WEIGHT, vox.emission_weight)
    write_array(group, schema.OCTREE_CHILDREN, vox.children)
    write_array(group, schema.ELEMENTS_ANCHOR, vox.anchor)
    write_array(group, schema.ELEMENTS_COUNT, vox.count)
    write_array(group, schema.ELEMENTS_PROXY, vox.proxy)
    write_array(group, schema.ELEMENTS_TRACED, vox.traced)
    write_array(group, schema.ELEMENTS_FRONT, vox.front)
    write_array(group, schema.ELEMENTS_SURFACE, vox.surface)
    write_array(group, schema.ELEMENTS_AREA, vox.area)
    write_array(group, schema.VOXELS_OBJECT, vox.object)


def _warn_thin_surfaces(config, counts, names):
    """Warn, naming the materials, about voxels that hold opposite faces (``counts (M,)``, ``workers.emission.thin_counts``)."""
    if not counts.any():
        return
    listed = [m for m in np.argsort(-counts, kind="stable") if counts[m]]
    named = ", ".join(f"{names[m]!r} ({int(counts[m])})" for m in listed[:3]) + (", ..." if len(listed) > 3 else "")
    warnings.warn(
        f"{config.source}: {int(counts.sum())} surface voxels hold faces that point opposite ways ({named}): both "
        f"sides of a surface thinner than a voxel, or two faces in contact. A voxel carries one normal, so light "
        f"passes through such a thin surface from one side to the other (faces in contact are hidden, which is "
        f"harmless); a [voxelization] resolution whose voxel is smaller than the thickness keeps the two sides "
        f"apart (README.md, Known limitations)",
        stacklevel=4,
    )
