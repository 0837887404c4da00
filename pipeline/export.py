"""Results on the user's own meshes: ``radiosity export JOBDIR``.

Each object's triangles (in world coordinates, as the job loaded them) are
written with per-vertex values to ``JOBDIR/mesh/NAME.ply`` and ``.glb``:

* vertex properties (PLY) / attributes (glTF, with a leading underscore as
  glTF wants for custom ones): ``B_r B_g B_b`` radiosity and ``H_r H_g H_b``
  irradiance in W/m², ``lux`` the illuminance;
* 8-bit vertex colours: the radiance B/pi tone-mapped as the images are
  (``pipeline.images.tonemap``), one exposure for the whole scene, so that
  Blender, MeshLab and any glTF viewer show the lit scene.

Triangles longer than ``max_edge`` voxels (2 by default) are split first,
so that a wall of two triangles shows its light as the voxels resolved it;
finer meshes are written as they are.  Triangles do not share vertices: each
corner carries the value of its own face's surface and side
(``workers.mesh_values``), so a value never crosses an edge to another face.  The front side (the one the faces point to) is
exported; an open surface's back is in the store.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from pipeline.images import tonemap
from pipeline.progress import say
from pipeline.results import open_results
from pipeline.scene import load_scene
from pipeline.stores import atomic_write_bytes
from workers.mesh_values import corner_values, sample_points
from workers.results import illuminance

MESH_DIR = "mesh"
FORMATS = ("ply", "glb")
MAX_EDGE = 2.0  # voxels


def export(job_dir, formats=FORMATS, max_edge=MAX_EDGE, verbose=True):
    """Write every object's mesh with its per-vertex values.

    Returns ``{object name: {"paths": [...], "vertices": (V, 3), "B": (V, 3), "H": (V, 3), "lux": (V,)}}``,
    what was written, float32 as in the files.

    ``max_edge``: triangles with a longer edge (in voxels) are split; 0 keeps them as they are.
    """
    import trimesh

    results = open_results(job_dir)
    scene = load_scene(results.config)
    grid = results.grid
    tri, parent = _split(scene.triangles, max_edge * grid.h) if max_edge > 0 else (scene.triangles,
                                                                                   np.arange(len(scene.triangles)))
    obj, mat = scene.triangle_object[parent], scene.triangle_material[parent]
    t = len(tri)
    face = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    face /= np.linalg.norm(face, axis=1, keepdims=True)
    m = len(results.material_names)
    keys = np.repeat(obj.astype(np.int64) * m + mat, 3)
    element_keys = results.object.astype(np.int64) * m + results.material
    children, depth = results.octree
    values, found = corner_values(
        (children, depth, np.asarray(grid.dims, np.int64)), sample_points(grid.to_grid(tri)).reshape(-1, 3),
        np.repeat(face, 3, axis=0), keys, results.count, results.normal, results.anchor, element_keys,
        np.concatenate([results.b, results.h], axis=1).astype(np.float64),
    )
    b, h = values[:, :3], values[:, 3:]
    colours = tonemap((b / np.pi)[None, :, :])[0]
    folder = results.job_dir / MESH_DIR
    folder.mkdir(exist_ok=True)
    written = {}
    for o, name in enumerate(results.object_names):
        corners = np.flatnonzero(np.repeat(obj == o, 3))
        if not len(corners):
            continue
        mesh = trimesh.Trimesh(tri.reshape(-1, 3)[corners], np.arange(len(corners)).reshape(-1, 3), process=False)
        mesh.visual.vertex_colors = np.concatenate([colours[corners], np.full((len(corners), 1), 255, np.uint8)], 1)
        for k, c in enumerate("rgb"):
            mesh.vertex_attributes[f"B_{c}"] = b[corners, k].astype(np.float32)
            mesh.vertex_attributes[f"H_{c}"] = h[corners, k].astype(np.float32)
        mesh.vertex_attributes["lux"] = illuminance(h[corners]).astype(np.float32)
        paths = []
        for fmt in formats:
            path = folder / f"{name}.{fmt}"
            buf = io.BytesIO()
            mesh.export(buf, file_type=fmt)
            atomic_write_bytes(path, buf.getvalue())
            paths.append(path)
        a = mesh.vertex_attributes
        written[name] = {"paths": paths, "vertices": np.asarray(mesh.vertices),
                         "B": np.stack([a[f"B_{c}"] for c in "rgb"], 1), "H": np.stack([a[f"H_{c}"] for c in "rgb"], 1),
                         "lux": a["lux"]}
    missing = int(np.count_nonzero(~found))
    say(f"export       {len(results.object_names)} objects, {t} triangles -> {folder}/NAME.{{{','.join(formats)}}}"
        + (f"; {missing} of {3 * t} corners found no element of their surface and side (0)" if missing else ""),
        verbose)
    return written


def _split(triangles, max_edge):
    """``(triangles (T', 3, 3), parent (T',))``: each triangle split until no edge exceeds ``max_edge``."""
    import trimesh

    t = len(triangles)
    vertices, faces, parent = trimesh.remesh.subdivide_to_size(triangles.reshape(-1, 3), np.arange(3 * t).reshape(t, 3),
                                                               max_edge, max_iter=16, return_index=True)
    return np.asarray(vertices)[np.asarray(faces)], np.asarray(parent)


def read_ply_values(path: Path) -> dict:
    """The per-vertex arrays of an exported PLY: ``x y z``, the values and the colours, by property name."""
    import trimesh

    mesh = trimesh.load(str(path), process=False)
    data = mesh.metadata["_ply_raw"]["vertex"]["data"]
    return {name: np.asarray(data[name]) for name in data.dtype.names}
