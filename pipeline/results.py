"""A finished job's results, read back from its store: ``pipeline.open(JOBDIR)``.

    results = pipeline.open("job")          # or "job/scenarios/NAME", a lighting scenario's
    results.b, results.h            # (N, 3) W/m^2 radiosity and irradiance per element
    results.position, results.normal
    results.probe(points, normals)  # (P, 3) W/m^2 at new sensor points, from the stored B

Every array is checked against its crc32c manifest (``pipeline.integrity``)
before it is used: a damaged store is refused, naming the array.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline import schema
from pipeline.config import SensorSpec, load_config
from pipeline.errors import UserError
from pipeline.integrity import check_whole_array
from pipeline.scene import scene_sky
from pipeline.stores import job_dir_at
from workers.elements import ANCHOR_SCALE
from workers.grid import Grid


@dataclass(frozen=True)
class Results:
    """The solved elements of a job (N of them) and what locates them.

    position : (N, 3) world, where each element sits (its anchor); normal : (N, 3) unit, the way it faces;
    material, object : (N,) int32 indices into material_names, object_names; front : (N,) bool the mesh's
    side; b, h : (N, 3) float32 W/m^2 radiosity and irradiance; sky : (N,) its sky view factor;
    grid : the voxel grid; bounds : the scene's bounding box; background : the sky (``workers.sky.Sky``, W/m^2);
    octree : (children (M, 8) int32, depth), count (N,) int32, anchor (N, 3) int32, ijk (N, 3) int32: what
    rays walk; exitance (M, 3) W/m^2 per material, emission_weight (N,) (``pipeline.schema``).
    """

    job_dir: Path
    config: object
    position: np.ndarray
    normal: np.ndarray
    material: np.ndarray
    object: np.ndarray
    front: np.ndarray
    b: np.ndarray
    h: np.ndarray
    sky: np.ndarray
    material_names: tuple
    object_names: tuple
    grid: Grid
    bounds: tuple
    background: tuple
    octree: tuple
    count: np.ndarray
    anchor: np.ndarray
    ijk: np.ndarray
    exitance: np.ndarray
    emission_weight: np.ndarray

    @property
    def n(self):
        return len(self.b)

    def probe(self, points, normals, rays=4096):
        """Irradiance ``(P, 3)`` W/m^2 at world ``points (P, 3)`` facing ``normals`` ((P, 3) or one (3,) for all;
        ``workers.render.probe``)."""
        from pipeline.stages.sensors import measure

        points = np.asarray(points, np.float64).reshape(-1, 3)
        normals = np.broadcast_to(np.asarray(normals, np.float64).reshape(-1, 3), points.shape)
        return measure(self._as_voxels(), self.b, self.emit, self.background, points, normals, rays)

    def measure_set(self, spec: SensorSpec, verbose=False):
        """Measure a sensor set into ``sensors/NAME.csv`` / ``.npz`` and ``sensors.csv``; returns its figures."""
        from pipeline.stages.sensors import sensors_stage

        return sensors_stage(self.config, job_dir_at(self.job_dir), self._as_voxels(), self.b, verbose, extra=[spec],
                             only_extra=True)[spec.name]

    def _as_voxels(self):
        # what pipeline.stages.sensors reads of a Voxels
        from types import SimpleNamespace

        children, depth = self.octree
        return SimpleNamespace(children=children, depth=depth, grid=self.grid, count=self.count, normal=self.normal,
                               anchor=self.anchor, bounds=self.bounds, ijk=self.ijk, material=self.material,
                               exitance=self.exitance, emission_weight=self.emission_weight)

    @property
    def emit(self):
        """``(N, 3)`` W/m^2 each element's emitted exitance (its material's E times its emission weight)."""
        from pipeline.stages.sensors import emitted

        return emitted(self)


def open_results(job_dir) -> Results:
    """Read a finished job's results, or one of its scenarios' (``JOBDIR/scenarios/NAME``); UserError if it is
    not one, or an array it needs is damaged."""
    job = job_dir_at(job_dir)
    if not job.config_path.is_file() or not job.store_path.is_dir():
        raise UserError(f"{job.root}: not a job directory (no config.toml and store.zarr)")
    if not job.status().get("finished"):
        raise UserError(f"{job.root}: the job has not finished (radiosity status {job.root}); run or resume it first")
    # a scenario's scenario.toml holds its sky already (pipeline.scenarios.scenario_config); its
    # materials are in its own store
    config = load_config(job.config_path)
    group = job.open_store(mode="r")
    results = job.open_results(mode="r") if job.results_path.is_dir() else None

    def read(spec, where=group, path=job.store_path):
        if where is None or spec.name not in where:
            raise UserError(f"{job.root}: the store has no {spec.name}: written by another version, or damaged; "
                            f"run the job again")
        arr = where[spec.name]
        bad = check_whole_array(path, arr, spec.name)
        if bad:
            key, reason = bad[0]
            raise UserError(f"{job.root}: {spec.name} chunk {key} is damaged ({reason}); run the job again")
        return arr[...]

    def result(spec):
        # what the propagation wrote: the job's store, or the scenario's radiosity.zarr
        return read(spec, results, job.results_path)

    attrs = group.attrs
    grid = Grid(tuple(attrs["grid_origin"]), float(attrs["voxel_size"]), tuple(attrs["grid_dims"]))
    ijk = read(schema.VOXELS_IJK)
    anchor = read(schema.ELEMENTS_ANCHOR)
    position = grid.centres(ijk) + anchor / ANCHOR_SCALE * grid.h
    bounds = tuple(np.asarray(b, np.float64) for b in attrs["scene_bounds"])
    return Results(
        job.root, config, position, read(schema.VOXELS_NORMAL), read(schema.VOXELS_MATERIAL),
        read(schema.VOXELS_OBJECT), read(schema.ELEMENTS_FRONT).astype(bool), result(schema.RADIOSITY_B),
        result(schema.RADIOSITY_H), result(schema.RADIOSITY_SKY), tuple(attrs["material_names"]),
        tuple(attrs["object_names"]), grid, bounds, scene_sky(config.scene),
        (read(schema.OCTREE_CHILDREN), int(attrs["octree_depth"])), read(schema.ELEMENTS_COUNT), anchor, ijk,
        result(schema.MATERIALS_EXITANCE).astype(np.float64), read(schema.VOXELS_EMISSION_WEIGHT).astype(np.float64),
    )
