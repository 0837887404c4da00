"""An external reference for a finished job: the same scene path-traced by Mitsuba 3.

The reference is independent of the pipeline's numerics: the job's own
triangles and materials (``JOBDIR/config.toml`` -> :func:`pipeline.scene.load_scene`)
are path-traced by Mitsuba 3, which measures the radiosity at every voxel
(:func:`reference_radiosity`); :func:`compare` sets the job's B against it
per surface and per voxel.  Install with the ``[reference]`` extra
(``pip install -e '.[reference]'``); without Mitsuba the package still
imports, and stored references (:func:`load_reference`) compare without it.

Where a voxel is measured: a voxel's B stands for the surface inside its
cube.  By default (``patch=4``) the reference is the mean over 4 points
spread over that surface (:func:`patch_points`: the voxel's material's
triangles clipped to the cube, points stratified by area, points inside a
closed object left out); on a flat face this is B at the patch's centre to
second order.  With ``patch=1`` it is B at one point, the closest point on
the triangles of the voxel's own material (:func:`project_to_surface`).

Modules, by concept:

* :mod:`reference.geometry`: points on the mesh near voxel centres (numpy).
* :mod:`reference.mitsuba`: the Mitsuba scene, its sensors and renders.
* :mod:`reference.images`: Mitsuba's image of a camera next to ours.
* :mod:`reference.compare`: surfaces, the voxels a camera sees, the comparison and its report.
* :mod:`reference.files`: stored references (.npz) and the scene hash they carry.
* :mod:`reference.job`: reading a finished job's store.
* :mod:`reference.scenes`: analytic and small test scenes shared by tests and benches.
* :mod:`reference.sealed`: leak scenes (sealed rooms under a sky, thin walls, flipped sheets) and their masks.
"""

from .compare import (
    CORNELL_MATERIALS,
    DEFAULT_FLOOR,
    SURFACE_TARGET,
    VOXEL_RMSE_TARGET,
    compare,
    format_report,
    seen_voxels,
    subset_reference,
    surface_labels,
    voxel_rows,
)
from .files import REGENERATE_HINT, load_reference, save_reference, scene_hash
from .geometry import EDGE_NUDGE, closest_on_triangles, patch_points, project_to_surface
from .images import render_reference_image, render_side_by_side
from .job import load_job
from .mitsuba import INSTALL_HINT, SENSOR_OFFSET, VARIANT, load_mitsuba, radiosity_at_points, reference_radiosity

__all__ = [
    "CORNELL_MATERIALS", "DEFAULT_FLOOR", "EDGE_NUDGE", "INSTALL_HINT", "REGENERATE_HINT", "SENSOR_OFFSET",
    "SURFACE_TARGET", "VARIANT", "VOXEL_RMSE_TARGET",
    "closest_on_triangles", "compare", "format_report", "load_job", "load_mitsuba", "load_reference", "patch_points",
    "project_to_surface", "radiosity_at_points", "reference_radiosity", "render_reference_image",
    "render_side_by_side", "save_reference", "scene_hash", "seen_voxels", "subset_reference", "surface_labels",
    "voxel_rows",
]
