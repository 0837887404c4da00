"""Scenes that measure leaks: sealed rooms under a bright sky, thin walls, flipped sheets.

Each builder writes its meshes into a directory and returns ``(objects,
materials)`` for :func:`sealed_job` (or :func:`reference.scenes.run_job`):
``objects`` a list of ``{"mesh": path, "material": name}``, ``materials``
the ``[materials.NAME]`` tables.  Surfaces are grey (reflectance 0.5),
lights black (reflectance 0) with exitance :data:`LIGHT_EXITANCE`, single
sided, facing down.  Lengths are metres.

* :func:`sealed_office`: a closed 5 x 4 x 3 room (x, z, y; y up) lit by a
  ceiling panel.  Nothing inside it may see the background, so its B must not
  depend on ``[scene] background``: the job is run with a sky of
  :data:`SKY` and with a black one and the two are compared on the room's
  interior elements (:func:`interior`).
* :func:`thin_wall_room`: a closed room split by a wall a fraction of a voxel
  thick, lit on one side: the other side (:func:`dark_side`) must be exactly 0.
* :func:`flipped_sheet`: an open floor under a light, its faces one way or
  the other: an open sheet has two sides, so the floor's orientation must
  not change B (:func:`match_elements`).

The benches (``bench.seams``) and the tests (``tests/test_seams.py``) share
these builders and masks.  Masks read the store through the
:mod:`pipeline.schema` constants, one entry per stored row (element).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
import zarr

import pipeline
from pipeline import schema
from pipeline.config import parse_config
from reference.scenes import quad, write_mesh

ROOM = np.array([[0.0, 0.0, 0.0], [5.0, 3.0, 4.0]])  # (lo, hi) of the office: 5 wide (x), 3 high (y), 4 deep (z)
BOX = np.array([[1.6, 0.0, 1.4], [2.4, 0.8, 2.2]])  # the box standing on the office floor
LIGHT_EXITANCE = 100.0  # W/m^2
SKY = 1e4  # W/m^2, the bright background of the sealed-room check
GREY = {"reflectance": [0.5, 0.5, 0.5]}
LIGHT = {"reflectance": [0.0, 0.0, 0.0], "exitance": [LIGHT_EXITANCE] * 3}
TILT_AXIS = np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0)  # aligned with no grid axis nor plane

# the thin-wall room: closed, 2 x 1 x 1, split near x = 1
SPLIT_ROOM = np.array([[0.0, 0.0, 0.0], [2.0, 1.0, 1.0]])


# ----------------------------------------------------------------------------
# geometry


def rotation(tilt_deg, axis=TILT_AXIS):
    """The ``(3, 3)`` rotation by ``tilt_deg`` degrees about the unit ``axis`` (Rodrigues)."""
    a = np.asarray(axis, np.float64)
    a = a / np.linalg.norm(a)
    t = np.radians(tilt_deg)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(t) * k + (1 - np.cos(t)) * (k @ k)


def room_centre(bounds=ROOM):
    return 0.5 * (np.asarray(bounds)[0] + np.asarray(bounds)[1])


def to_world(points, tilt_deg, bounds=ROOM):
    """Room-frame points ``(n, 3)`` in the world: rotated by ``tilt_deg`` about the room's centre."""
    c = room_centre(bounds)
    return (np.asarray(points, np.float64) - c) @ rotation(tilt_deg).T + c


def to_room(points, normals, tilt_deg, bounds=ROOM):
    """World points and normals ``(n, 3)`` back in the room's frame (the inverse of :func:`to_world`)."""
    r = rotation(tilt_deg)
    c = room_centre(bounds)
    return (np.asarray(points, np.float64) - c) @ r + c, np.asarray(normals, np.float64) @ r


def box_quads(bounds, inward):
    """The six faces of an axis-aligned box as quads ``(6, 4, 3)``, wound so their normals point in or out."""
    lo, hi = np.asarray(bounds, np.float64)
    faces = []
    for k in range(3):
        u, w = np.eye(3)[(k + 1) % 3], np.eye(3)[(k + 2) % 3]  # u x w = e_k
        for side in (0, 1):
            # the face at lo faces +e_k (inward) with (u, w); the one at hi the other way
            a, b = (u, w) if (side == 0) == inward else (w, u)
            base = lo.copy()
            base[k] = hi[k] if side else lo[k]
            size = hi - lo
            corners = [base, base + a * size, base + a * size + b * size, base + b * size]
            faces.append(corners)
    return np.array(faces)


# ----------------------------------------------------------------------------
# scenes


def sealed_office(directory, *, one_mesh=False, box_on_floor=True, tilt_deg=0.0, flip_floor=False):
    """A closed 5 x 4 x 3 office of single-sided surfaces, lit by a ceiling panel: ``(objects, materials)``.

    Parameters
    ----------
    directory : where the meshes are written (PLY, one file per object).
    one_mesh : the room as one closed mesh (12 triangles, normals inward)
        instead of six separate quads (walls, floor, ceiling), each its own
        object: they meet at the room's edges, but no mesh connects them.
    box_on_floor : a closed 0.8 m cube (:data:`BOX`, outward normals) whose
        bottom face lies in the floor's plane: a contact.
    tilt_deg : the whole scene rotated by this angle (degrees) about the
        room's centre, about :data:`TILT_AXIS`: at any tilt but 0 no face is
        parallel to a grid plane.
    flip_floor : the floor's faces wound the other way (normal down, out of
        the room); separate quads only, since the pipeline rewinds a closed
        mesh's odd faces.

    The meshes are PLY files of float32 vertices: corners the quads share are
    the same numbers in each, and tilted, the box's bottom lies in the floor's
    plane to about 1e-7 m.

    The light is a 1.2 x 0.6 panel 5 cm under the ceiling (y = 2.95), centred,
    facing down, exitance :data:`LIGHT_EXITANCE`.  Materials, grey: ``wall``
    (the walls, or the whole room as one mesh), ``floor`` and ``ceiling``
    (separate quads), ``box``; and ``light``.
    """
    if one_mesh and flip_floor:
        raise ValueError("a closed mesh with one side wound against the rest is repaired by the pipeline: "
                         "flip_floor needs separate quads")
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    hi = ROOM[1]
    place = lambda pts: to_world(pts, tilt_deg)
    objects = []
    materials = {"wall": dict(GREY), "light": dict(LIGHT)}
    if not one_mesh:
        materials.update(floor=dict(GREY), ceiling=dict(GREY))
    if box_on_floor:
        materials["box"] = dict(GREY)
    quads = box_quads(ROOM, inward=True)  # order: x lo, x hi, y lo (floor), y hi (ceiling), z lo, z hi
    if flip_floor:
        quads[2] = quads[2][::-1]
    if one_mesh:
        vertices = place(quads.reshape(-1, 3))
        q = 4 * np.arange(6)[:, None]
        faces = np.vstack([q + [0, 1, 2], q + [0, 2, 3]])  # each quad's two triangles, as quad() winds them
        # merge the corners the quads share, so the room is one closed, connected mesh
        mesh = trimesh.Trimesh(vertices, faces, process=True)
        assert mesh.is_watertight
        objects.append({"mesh": str(write_mesh(d / "room.ply", mesh.vertices, mesh.faces)), "material": "wall"})
    else:
        names = ["wall_x0", "wall_x1", "floor", "ceiling", "wall_z0", "wall_z1"]
        for name, corners in zip(names, quads):
            mat = name if name in ("floor", "ceiling") else "wall"
            objects.append({"mesh": str(quad(d / f"{name}.ply", place(corners))), "material": mat})
    if box_on_floor:
        mesh = trimesh.creation.box(bounds=BOX)  # closed, outward normals
        objects.append({"mesh": str(write_mesh(d / "box.ply", place(mesh.vertices), mesh.faces)), "material": "box"})
    c = room_centre()
    y = hi[1] - 0.05
    panel = [[c[0] - 0.6, y, c[2] - 0.3], [c[0] + 0.6, y, c[2] - 0.3], [c[0] + 0.6, y, c[2] + 0.3],
             [c[0] - 0.6, y, c[2] + 0.3]]  # (c1 - c0) x (c3 - c0) = -y: facing down
    objects.append({"mesh": str(quad(d / "light.ply", place(panel))), "material": "light"})
    return objects, materials


def thin_wall_geometry(thickness_voxels, resolution):
    """Where the wall of :func:`thin_wall_room` stands: ``(x_lit, x_dark, h)``.

    The voxel is ``h = 2 / resolution`` (the room's longest side over the
    resolution); voxel centres lie on multiples of h from the room's corner,
    and the wall is centred on the one nearest x = 1, so that both its faces,
    ``x_lit`` (facing -x, toward the light) and ``x_dark`` (facing +x), fall in
    the same layer of voxels when the wall is thinner than a voxel.
    """
    h = float((SPLIT_ROOM[1] - SPLIT_ROOM[0]).max()) / resolution
    t = thickness_voxels * h
    xc = round(1.0 / h) * h
    return xc - t / 2, xc + t / 2, h


def thin_wall_room(directory, thickness_voxels, resolution):
    """A closed 2 x 1 x 1 room split near x = 1 by a wall ``thickness_voxels`` voxels thick: ``(objects, materials)``.

    The room is one closed mesh (normals inward), the wall a closed box mesh
    (outward normals) spanning the room's height and depth, its faces at
    :func:`thin_wall_geometry`; a 0.4 x 0.4 light 1 cm under the ceiling
    lights the -x half only.  Materials: ``white`` (the room), ``partition``
    (the wall), ``lamp``.
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    x_lit, x_dark, _ = thin_wall_geometry(thickness_voxels, resolution)
    room = trimesh.creation.box(bounds=SPLIT_ROOM)
    room.invert()
    wall = trimesh.creation.box(bounds=[[x_lit, 0.0, 0.0], [x_dark, 1.0, 1.0]])
    objects = [
        {"mesh": str(write_mesh(d / "room.ply", room.vertices, room.faces)), "material": "white"},
        {"mesh": str(write_mesh(d / "wall.ply", wall.vertices, wall.faces)), "material": "partition"},
        {"mesh": str(quad(d / "lamp.ply", [[0.2, 0.99, 0.2], [0.6, 0.99, 0.2], [0.6, 0.99, 0.6], [0.2, 0.99, 0.6]])),
         "material": "lamp"},
    ]
    materials = {"white": dict(GREY), "partition": dict(GREY),
                 "lamp": {"reflectance": [0.0] * 3, "exitance": [10.0] * 3}}
    return objects, materials


def flipped_sheet(directory, flip):
    """An open 4 x 4 floor sheet under a light, with two walls: ``(objects, materials)``.

    The floor (y = 0, x and z in [0, 4]) faces up, or down with ``flip``; a
    back wall (z = 0) and a side wall (x = 0), 2.5 high, face into the
    corner's space; a 1 x 1 light at y = 2 faces down.  The scene is open to
    a black background.  Materials: ``floor``, ``wall`` grey, ``light``.
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    floor = [[0, 0, 0], [0, 0, 4], [4, 0, 4], [4, 0, 0]]  # (c1 - c0) x (c3 - c0) = +y
    if flip:
        floor = floor[::-1]
    back = [[0, 0, 0], [4, 0, 0], [4, 2.5, 0], [0, 2.5, 0]]  # +z
    side = [[0, 0, 0], [0, 2.5, 0], [0, 2.5, 4], [0, 0, 4]]  # +x
    light = [[1.5, 2, 1.5], [2.5, 2, 1.5], [2.5, 2, 2.5], [1.5, 2, 2.5]]  # -y
    objects = [
        {"mesh": str(quad(d / "floor.ply", floor)), "material": "floor"},
        {"mesh": str(quad(d / "back.ply", back)), "material": "wall"},
        {"mesh": str(quad(d / "side.ply", side)), "material": "wall"},
        {"mesh": str(quad(d / "light.ply", light)), "material": "light"},
    ]
    return objects, {"floor": dict(GREY), "wall": dict(GREY), "light": dict(LIGHT)}


# ----------------------------------------------------------------------------
# running and reading


def office_camera(tilt_deg=0.0, bounds=ROOM):
    """A ``[[cameras]]`` table inside the office, at its centre looking at a wall (32 x 32 pixels).

    A job with a camera leaves out what no output sees: the office's outer
    sides, which a sky lights (``pipeline.stages.visibility.unseen_elements``).
    """
    c = room_centre(bounds)
    at = to_world(np.array([c + (1.0, -0.3, 0.4)]), tilt_deg, bounds)[0]
    up = np.array([0.0, 1.0, 0.0]) @ rotation(tilt_deg).T
    return {"name": "inside", "position": [float(x) for x in c], "look_at": [float(x) for x in at],
            "up": [float(x) for x in up], "fov": 90.0, "width": 32, "height": 32}


def job_config(directory, objects, materials, *, resolution=24, radius=8, visibility="walk", background=0.0,
               name="job", tolerance=1e-4, max_iterations=400, workers=1, cameras=()):
    """The :class:`pipeline.config.JobConfig` of a scene: the tests' settings, ``[scene] background`` uniform grey.

    background : exitance of the background (W/m^2, all three channels).
    visibility : "walk" (Gauss-Seidel sweeps, ``[voxelization] elements``) or
        "parallel" (Jacobi sweeps, one element a voxel).
    cameras : ``[[cameras]]`` tables (:func:`office_camera`).
    """
    raw = {
        "objects": objects,
        "materials": materials,
        "scene": {"background": [float(background)] * 3},
        # the walk with surface elements (workers.elements); the parallel lines hold one a voxel
        "voxelization": {"resolution": int(resolution), "elements": visibility == "walk"},
        "visibility": {"radius": float(radius), "method": visibility, "shard_voxels": 4096, "chunk_voxels": 512},
        "propagation": {"method": "gauss-seidel" if visibility == "walk" else "jacobi",
                        "max_iterations": int(max_iterations), "tolerance": float(tolerance)},
        "cluster": {"workers": int(workers)},
    }
    if cameras:
        raw["cameras"] = list(cameras)
    return parse_config(raw, Path(directory) / f"{name}.toml")


def read_store(job_dir):
    """The arrays the checks read, one row per stored element, as a dict of numpy arrays.

    ``position, normal (n, 3)`` float64 (world, unit), ``b (n, 3)`` float64
    W/m^2, ``material (n,)`` material index, ``ijk (n, 3)`` the element's
    voxel; ``h`` the voxel size, ``names`` the materials' names.
    """
    g = zarr.open_group(str(Path(job_dir) / "store.zarr"), mode="r")
    return {
        "position": g[schema.VOXELS_POSITION.name][...].astype(np.float64),
        "normal": g[schema.VOXELS_NORMAL.name][...].astype(np.float64),
        "b": g[schema.RADIOSITY_B.name][...].astype(np.float64),
        "material": g[schema.VOXELS_MATERIAL.name][...],
        "ijk": g[schema.VOXELS_IJK.name][...],
        "h": float(g.attrs["voxel_size"]),
        "names": list(g.attrs["material_names"]),
    }


def sealed_job(directory, objects, materials, *, sky=SKY, scheduler=None, **settings):
    """Run a scene with a black background, then again in the same job directory under a sky of ``sky``.

    The second run changes only ``[scene] background``, so it reuses the
    first's voxels and visibility store and propagates again.  ``settings``
    go to :func:`job_config`; ``scheduler`` is a dask scheduler's address
    (default: the job's own cluster).  Returns ``(black, bright, results)``:
    :func:`read_store` of each run and their :class:`pipeline.JobResult`.
    """
    directory = Path(directory)
    out, results = [], []
    for background in (0.0, sky):
        config = job_config(directory, objects, materials, background=background, **settings)
        result = pipeline.run(config, directory / "job", scheduler=scheduler, verbose=False)
        results.append(result)
        out.append(read_store(result.job_dir))
    return out[0], out[1], results


def interior(store, tilt_deg=0.0, bounds=ROOM, box=BOX):
    """``(n,) bool``: the elements inside the room that face into it (the ones a sky must not reach).

    An element is interior if its position (in the room's frame, undoing
    ``tilt_deg``) lies inside the room's box shrunk by one voxel, or
    elsewhere (on or beyond the room's boundary) with its normal pointing
    into the room, ``n . (centre - position) > 0``.  Elements under the
    ``box`` (on the floor, more than a voxel inside its footprint, facing into
    the box) are hidden and left out; ``box=None`` for a room without one.
    """
    h = store["h"]
    p, n = to_room(store["position"], store["normal"], tilt_deg, bounds)
    lo, hi = np.asarray(bounds)
    inside = np.all((p > lo + h) & (p < hi - h), axis=1)
    facing = ((room_centre(bounds) - p) * n).sum(axis=1) > 0
    keep = inside | facing
    if box is not None:
        blo, bhi = np.asarray(box)
        under = (np.all((p[:, [0, 2]] > blo[[0, 2]] + h) & (p[:, [0, 2]] < bhi[[0, 2]] - h), axis=1)
                 & (p[:, 1] > blo[1] - h) & (p[:, 1] < bhi[1] + h)
                 & (((0.5 * (blo + bhi) - p) * n).sum(axis=1) > 0))
        keep &= ~under
    return keep


def sky_leak(black, bright, mask):
    """How far the sky reached: figures over the elements of ``mask`` of two runs of one store.

    Returns a dict: ``elements`` (rows), ``voxels`` (distinct voxels),
    ``interior`` (elements in the mask), ``differ`` (of those, elements whose B
    differs in any channel), ``of_sky`` (max |B_sky - B_0| over the sky's
    exitance), ``of_median`` (the same over the median B_0 of the mask, first
    channel), ``identical`` (B bit-identical on the mask), ``median`` (that
    median, W/m^2).
    """
    assert black["b"].shape == bright["b"].shape
    b0, b1 = black["b"][mask], bright["b"][mask]
    diff = np.abs(b1 - b0)
    median = float(np.median(b0[:, 0])) if len(b0) else 0.0
    return {
        "elements": int(len(black["b"])),
        "voxels": int(len(np.unique(black["ijk"], axis=0))),
        "interior": int(mask.sum()),
        "differ": int((diff > 0).any(axis=1).sum()),
        "of_sky": float(diff.max() / SKY) if len(diff) else 0.0,
        "of_median": float(diff.max() / median) if len(diff) and median > 0 else float("nan"),
        "identical": bool(np.array_equal(b0, b1)),
        "median": median,
    }


def dark_side(store, thickness_voxels, resolution):
    """``(n,) bool`` masks ``(dark, lit)`` of :func:`thin_wall_room`'s store.

    dark : every element beyond the wall's voxel layer (x > x_dark's layer),
        and in that layer those of the wall's dark face (normal within 25
        degrees of +x, away from the room's rim).
    lit : the same on the light's side (x below the wall's layer, and the
        wall's lit face).
    Elements of the floor, ceiling and side walls in the wall's own layer
    span both sides and are in neither.
    """
    x_lit, x_dark, h = thin_wall_geometry(thickness_voxels, resolution)
    xc = 0.5 * (x_lit + x_dark)
    p, n = store["position"], store["normal"]
    layer = np.abs(p[:, 0] - xc) < 0.5 * h + 0.5 * (x_dark - x_lit)
    rim = (p[:, 1] > 2 * h) & (p[:, 1] < 1 - 2 * h) & (p[:, 2] > 2 * h) & (p[:, 2] < 1 - 2 * h)
    dark = (~layer & (p[:, 0] > xc)) | (layer & rim & (n[:, 0] > 0.9))
    lit = (~layer & (p[:, 0] < xc)) | (layer & rim & (n[:, 0] < -0.9))
    return dark, lit


def match_elements(a, b, decimals=4):
    """Pair the elements of two stores of one grid: ``(ia, ib)`` index arrays.

    Stores of the same elements (same voxels row by row, normals within
    8 degrees) pair row by row.  Otherwise elements pair by position
    (rounded to ``decimals`` of a voxel) and by normal up to sign: of the elements of ``b`` at an element's position, the
    one whose normal is closest to its own (``|n_a . n_b|`` at least 0.9,
    the same sign first).  Elements without a partner are left out.
    """
    if ("ijk" in a and "ijk" in b and len(a["ijk"]) == len(b["ijk"]) and np.array_equal(a["ijk"], b["ijk"])
            and ((a["normal"] * b["normal"]).sum(axis=1) > 0.99).all()):
        # the same elements in the same order (a voxel's elements are ordered whatever the
        # winding, workers.elements): row by row, as position and normal could not tell
        # apart the parts of one floor split by a box standing on it
        rows = np.arange(len(a["ijk"]), dtype=np.int64)
        return rows, rows
    h = a["h"]
    key = lambda s: [tuple(r) for r in np.round(s["position"] / h, decimals)]
    at = {}
    for j, k in enumerate(key(b)):
        at.setdefault(k, []).append(j)
    ia, ib = [], []
    for i, k in enumerate(key(a)):
        cands = at.get(k, [])
        if not cands:
            continue
        dots = b["normal"][cands] @ a["normal"][i]
        best = int(np.argmax(dots + 10.0 * (dots > 0)))  # the same side first, then the closest
        if abs(dots[best]) >= 0.9:
            ia.append(i)
            ib.append(cands[best])
    return np.array(ia, np.int64), np.array(ib, np.int64)


def relative_difference(b_ref, b_other):
    """Per element ``(n,)``: the largest over the channels of ``|b_other - b_ref| / |b_ref|``.

    ``b_ref, b_other : (n, 3)``.  A channel equal in both counts 0 (also
    where both are 0); one where only ``b_ref`` is 0 counts inf.
    """
    diff = np.abs(np.asarray(b_other, np.float64) - b_ref)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(diff == 0, 0.0, diff / np.abs(b_ref))
    return rel.max(axis=1)
