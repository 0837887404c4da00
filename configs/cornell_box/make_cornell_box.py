"""Generate the Cornell box scene files of this directory.

Run ``python configs/cornell_box/make_cornell_box.py`` (from anywhere) to
rewrite, deterministically:

``cornell_box.obj`` + ``cornell_box.mtl``
    The whole box in one OBJ, one ``o``/``g`` and ``usemtl`` per part; the
    materials (reflectance ``Kd``, exitance ``Ke`` in W/m^2) in the MTL.
``parts/<part>.obj``
    The same triangles, one file per part, without materials.
``cornell_box.toml``
    Job config for the single OBJ (materials from the MTL): the default job.
``cornell_box_walk.toml``
    The same scene with the paper's line walk at resolution 48 (quick, and
    the reference method).
``cornell_box_parts.toml``
    The per-part files with ``[materials.*]`` tables holding the MTL values.
``cornell_box_parts_relit.toml``
    As the parts config, with the light's exitance doubled and the red wall
    painted blue: a per-part material change, which a single OBJ cannot take
    (an object's ``material = ...`` overrides a whole file).

Geometry is the Cornell University Program of Computer Graphics "Cornell box
data" (www.graphics.cornell.edu/online/box/data.html), in millimetres: x from
the green wall (x = 0) to the red wall (x = 552.8 .. 556), y up from the floor
to the ceiling (548.8), z from the open front (0) to the back wall (559.2).

Windings are not taken from the published vertex order: each quad is turned so
that its normal (right-hand rule) points into the box for the walls, floor,
ceiling and light, and out of the blocks, and this is asserted before anything
is written.  Quads are split into the triangles (a, b, c), (a, c, d).

Only the standard library and numpy are used.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent

# The light sits 0.1 mm below the ceiling instead of in its plane (y = 548.8,
# as published): two coplanar, overlapping surfaces make "which one is hit
# first" undefined for any reference ray tracer, while 0.1 mm is ~1 % of a
# voxel at resolution 64 (8.7 mm), so the voxelization sees the same layer.
LIGHT_Y = 548.7

# A point inside the box, away from both blocks: every wall normal must point
# towards it.
BOX_CENTRE = (278.0, 274.0, 280.0)

# name -> (material, "wall" | "block", quads as published)
PARTS: dict[str, tuple[str, str, list[list[tuple[float, float, float]]]]] = {
    "floor": ("white", "wall", [
        [(552.8, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 559.2), (549.6, 0.0, 559.2)],
    ]),
    "ceiling": ("white", "wall", [
        [(556.0, 548.8, 0.0), (556.0, 548.8, 559.2), (0.0, 548.8, 559.2), (0.0, 548.8, 0.0)],
    ]),
    "back": ("white", "wall", [
        [(549.6, 0.0, 559.2), (0.0, 0.0, 559.2), (0.0, 548.8, 559.2), (556.0, 548.8, 559.2)],
    ]),
    "left_red": ("red", "wall", [
        # Not planar as published (the red wall leans by 3.2 mm): the split
        # into two triangles follows the published corner order.
        [(552.8, 0.0, 0.0), (549.6, 0.0, 559.2), (556.0, 548.8, 559.2), (556.0, 548.8, 0.0)],
    ]),
    "right_green": ("green", "wall", [
        [(0.0, 0.0, 559.2), (0.0, 0.0, 0.0), (0.0, 548.8, 0.0), (0.0, 548.8, 559.2)],
    ]),
    "short_block": ("white", "block", [
        [(130.0, 165.0, 65.0), (82.0, 165.0, 225.0), (240.0, 165.0, 272.0), (290.0, 165.0, 114.0)],
        [(290.0, 0.0, 114.0), (290.0, 165.0, 114.0), (240.0, 165.0, 272.0), (240.0, 0.0, 272.0)],
        [(130.0, 0.0, 65.0), (130.0, 165.0, 65.0), (290.0, 165.0, 114.0), (290.0, 0.0, 114.0)],
        [(82.0, 0.0, 225.0), (82.0, 165.0, 225.0), (130.0, 165.0, 65.0), (130.0, 0.0, 65.0)],
        [(240.0, 0.0, 272.0), (240.0, 165.0, 272.0), (82.0, 165.0, 225.0), (82.0, 0.0, 225.0)],
    ]),
    "tall_block": ("white", "block", [
        [(423.0, 330.0, 247.0), (265.0, 330.0, 296.0), (314.0, 330.0, 456.0), (472.0, 330.0, 406.0)],
        [(423.0, 0.0, 247.0), (423.0, 330.0, 247.0), (472.0, 330.0, 406.0), (472.0, 0.0, 406.0)],
        [(472.0, 0.0, 406.0), (472.0, 330.0, 406.0), (314.0, 330.0, 456.0), (314.0, 0.0, 456.0)],
        [(314.0, 0.0, 456.0), (314.0, 330.0, 456.0), (265.0, 330.0, 296.0), (265.0, 0.0, 296.0)],
        [(265.0, 0.0, 296.0), (265.0, 330.0, 296.0), (423.0, 330.0, 247.0), (423.0, 0.0, 247.0)],
    ]),
    "light": ("light", "wall", [
        [(343.0, LIGHT_Y, 227.0), (343.0, LIGHT_Y, 332.0), (213.0, LIGHT_Y, 332.0), (213.0, LIGHT_Y, 227.0)],
    ]),
}

# Kd: the usual RGB fits of the measured spectra.  Ke: the standard area light
# of radiance (17, 12, 4) W/(m^2 sr), as exitance pi * L in W/m^2.
MATERIALS: dict[str, dict[str, tuple[float, float, float]]] = {
    "white": {"Kd": (0.725, 0.71, 0.68)},
    "red": {"Kd": (0.63, 0.065, 0.05)},
    "green": {"Kd": (0.14, 0.45, 0.091)},
    "light": {"Kd": (0.78, 0.78, 0.78), "Ke": (math.pi * 17.0, math.pi * 12.0, math.pi * 4.0)},
}


# ----------------------------------------------------------------------------
# geometry


def _newell_normal(quad: np.ndarray) -> np.ndarray:
    """Area-weighted normal (3,) of a polygon (n, 3), also for a slightly non-planar one."""
    return np.cross(quad, np.roll(quad, -1, axis=0)).sum(axis=0) / 2.0


def oriented_triangles(part: str) -> np.ndarray:
    """Triangles (n, 3, 3) of one part, in mm, wound so that normals face the right way."""
    _, kind, quads = PARTS[part]
    quads = np.asarray(quads, np.float64)
    block_centre = np.unique(quads.reshape(-1, 3), axis=0).mean(axis=0)
    tris = []
    for quad in quads:
        toward = (np.asarray(BOX_CENTRE) - quad.mean(axis=0)) if kind == "wall" else (quad.mean(axis=0) - block_centre)
        if np.dot(_newell_normal(quad), toward) < 0.0:
            quad = quad[::-1]
        tris += [quad[[0, 1, 2]], quad[[0, 2, 3]]]
    tris = np.asarray(tris)
    check_orientation(part, tris)
    return tris


def check_orientation(part: str, tris: np.ndarray) -> None:
    """Raise AssertionError unless every triangle of ``part`` faces the way it must."""
    _, kind, quads = PARTS[part]
    normal = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    centroid = tris.mean(axis=1)
    if kind == "wall":
        toward = np.asarray(BOX_CENTRE) - centroid
    else:
        toward = centroid - np.unique(np.asarray(quads).reshape(-1, 3), axis=0).mean(axis=0)
    cos = np.einsum("ij,ij->i", normal, toward) / (np.linalg.norm(normal, axis=1) * np.linalg.norm(toward, axis=1))
    assert np.all(cos > 0.0), f"{part}: triangles {np.flatnonzero(cos <= 0.0)} face the wrong way"
    if part == "light":
        assert np.all(normal[:, 1] < 0.0), "the light must face down (-y)"


def _mesh(tris: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shared vertices (V, 3) and 0-based faces (n, 3) of a triangle list, in first-use order."""
    verts: dict[tuple[float, float, float], int] = {}
    faces = [[verts.setdefault(tuple(map(float, p)), len(verts)) for p in tri] for tri in tris]
    return np.asarray(list(verts), np.float64), np.asarray(faces, np.int64)


def _num(x: float) -> str:
    # repr round-trips exactly ("552.8", not "552.7999999999999545").
    return repr(float(x))


# ----------------------------------------------------------------------------
# files

OBJ_HEADER = f"""\
# Cornell box, Cornell University Program of Computer Graphics "Cornell box data",
# in millimetres.  Generated by make_cornell_box.py -- edit that, not this file.
#
# x: green wall (x = 0) .. red wall (x = 552.8 .. 556); y: floor (0) .. ceiling
# (548.8); z: open front (0) .. back wall (559.2).  Camera: (278, 273, -800)
# looking +z.
#
# Windings: normals (right-hand rule) point into the box for walls, floor,
# ceiling and light, and out of both blocks.  Quads are split into two triangles.
#
# The light is at y = {LIGHT_Y}, 0.1 mm below the ceiling, not coplanar with it
# (548.8) as published: coplanar overlapping faces make the first hit undefined
# in a reference ray tracer; 0.1 mm is ~1 % of a voxel at resolution 64, so the
# voxelization is unaffected.
"""


def write_obj(path: Path, parts: list[str], mtllib: str | None) -> None:
    lines = [OBJ_HEADER]
    if mtllib is not None:
        lines.append(f"mtllib {mtllib}")
    offset = 1  # OBJ indices are 1-based and global to the file
    for part in parts:
        verts, faces = _mesh(oriented_triangles(part))
        lines += ["", f"o {part}", f"g {part}"]
        if mtllib is not None:
            lines.append(f"usemtl {PARTS[part][0]}")
        lines += [f"v {_num(x)} {_num(y)} {_num(z)}" for x, y, z in verts]
        lines += [f"f {a + offset} {b + offset} {c + offset}" for a, b, c in faces]
        offset += len(verts)
    path.write_text("\n".join(lines) + "\n")


def write_mtl(path: Path) -> None:
    lines = [
        "# Cornell box materials.  Generated by make_cornell_box.py.",
        "# Kd: diffuse reflectance in [0, 1).  Ke: exitance in W/m^2 (missing means 0);",
        "# the light's Ke = pi * (17, 12, 4), the standard radiance-(17, 12, 4) area light.",
    ]
    for name, values in MATERIALS.items():
        lines += ["", f"newmtl {name}"]
        lines += [f"{key} {' '.join(_num(c) for c in rgb)}" for key, rgb in values.items()]
    path.write_text("\n".join(lines) + "\n")


def _vec(v) -> str:
    return "[" + ", ".join(_num(c) for c in v) + "]"


CAMERA = """\
[[cameras]]
# The published Cornell camera: focal length 35 mm, 25 mm film, i.e. a vertical
# field of view of 2 atan(12.5 / 35) = 39.3 degrees.
name = "front"
position = [278.0, 273.0, -800.0]
look_at = [278.0, 273.0, 0.0]
up = [0.0, 1.0, 0.0]
fov = 39.3
width = 256
height = 256
"""

SETTINGS = """\
[voxelization]
# Voxels along the longest side of the scene bounds (559.2 mm here): h = 3.5 mm,
# about 156k surface voxels.  The coarsest resolution at which every surface's
# mean B is within 3% of Mitsuba 3 (docs/accuracy.md); coarser, the blocks'
# shadows come out too wide.
resolution = 160

[visibility]
# Radius R (in voxels) of the discrete sphere Sigma_R (paper, section 3.2):
# |Sigma_30| = 9194 directions, about 4600 per front hemisphere, as in the
# paper.  The per-voxel error is mostly how many directions find the light:
# against Mitsuba it falls with R, and R = 30 keeps the per-voxel relative
# RMSE under the 10% of docs/accuracy.md; the job's time grows with R
# (python -m bench.cornell_radius measures both at each R).
# Below R = 16 the far walls show rings.
radius = 30
# Families of parallel lines (workers/parallel_lines.py): one O(N) pass per
# direction pair, whatever the line length.  The paper's octree line walk
# stays as the reference method: cornell_box_walk.toml.
method = "parallel"
# Direction pairs per dask task: 0 picks about 2**25 entries (128 MB of int32
# before compression), 22 tasks here: both workers busy, and an interruption
# loses at most one task per worker.
pairs_per_shard = 0

[propagation]
# Relaxation of B = E + rho * sum(B(I(x, v)) cos A) (paper, section 3.3).
# "jacobi", the only choice with parallel lines (each voxel's directions are
# spread over the whole store).
method = "jacobi"
# Stop after this many sweeps ...
max_iterations = 200
# ... or once the bound on the remaining error of B, change * q / (1 - q) with
# q the contraction factor, relative to the brightest reflected B (max |B - E|),
# falls below this.
tolerance = 1e-3

""" + CAMERA

WALK_SETTINGS = """\
[voxelization]
# The paper's method at a quick size: h = 11.7 mm, about 14k surface voxels
# (docs/accuracy.md; the default config uses 160).
resolution = 48

[visibility]
# |Sigma_16| = 2546 directions, about 1270 per front hemisphere.
radius = 16
# The paper's octree line walk (section 4.1), one line per voxel and direction.
method = "walk"
# Surface voxels per shard: one dask task, traced and written as a unit, then
# marked done.  About 7 shards here: enough to keep 2 workers busy and to make
# resume worthwhile, few enough that task overhead stays small.
shard_voxels = 2048
# Surface voxels per zarr chunk (a multiple divides shard_voxels): 1024 rows of
# about 1270 int32 = 5 MB raw, "blocks of a few MB" (section 4.3).
chunk_voxels = 1024

[propagation]
# "gauss-seidel": in place, in fewer sweeps than "jacobi" (rows of one voxel).
method = "gauss-seidel"
max_iterations = 200
tolerance = 1e-3

""" + CAMERA


def write_single_config(path: Path, settings: str = SETTINGS, title: str = "Cornell box, one OBJ.") -> None:
    text = f"""\
# {title}  Generated by make_cornell_box.py; the numbers below may
# be retuned, the keys stay.

[[objects]]
# Path relative to this file.
mesh = "cornell_box.obj"
# no material key: reflectance and exitance come from cornell_box.mtl (Kd, Ke)

{settings}"""
    path.write_text(text)


def write_parts_config(path: Path, materials: dict[str, dict], title: str, rename: dict[str, str] | None = None) -> None:
    """A config listing every ``parts/<part>.obj`` with an explicit material.

    ``rename`` maps a part to a material other than its usual one (``PARTS``).
    """
    rename = rename or {}
    lines = [
        f"# {title}  Generated by make_cornell_box.py; the numbers may be retuned, the keys stay.",
        "",
    ]
    for part in PARTS:
        material = rename.get(part, PARTS[part][0])
        lines += ["[[objects]]", f'mesh = "parts/{part}.obj"', f'material = "{material}"', ""]
    lines.append("# reflectance: diffuse RGB in [0, 1); exitance: emitted RGB in W/m^2 (default 0).")
    for name, m in materials.items():
        lines += [f"[materials.{name}]", f"reflectance = {_vec(m['Kd'])}"]
        if "Ke" in m:
            lines.append(f"exitance = {_vec(m['Ke'])}")
        lines.append("")
    path.write_text("\n".join(lines) + "\n" + SETTINGS)


def main() -> None:
    parts_dir = HERE / "parts"
    parts_dir.mkdir(exist_ok=True)
    write_obj(HERE / "cornell_box.obj", list(PARTS), "cornell_box.mtl")
    write_mtl(HERE / "cornell_box.mtl")
    for part in PARTS:
        write_obj(parts_dir / f"{part}.obj", [part], None)
    write_single_config(HERE / "cornell_box.toml")
    write_single_config(HERE / "cornell_box_walk.toml", WALK_SETTINGS,
                        "Cornell box, one OBJ, with the paper's line walk at resolution 48.")
    write_parts_config(
        HERE / "cornell_box_parts.toml", MATERIALS, "Cornell box, one OBJ per part, materials from the config."
    )
    relit = {name: dict(m) for name, m in MATERIALS.items() if name != "red"}
    relit["blue"] = {"Kd": (0.05, 0.065, 0.63)}  # the red wall's RGB, reversed
    relit["light"]["Ke"] = tuple(2.0 * c for c in MATERIALS["light"]["Ke"])
    write_parts_config(
        HERE / "cornell_box_parts_relit.toml",
        relit,
        "Cornell box relit: light exitance doubled, left wall blue instead of red.",
        rename={"left_red": "blue"},
    )


if __name__ == "__main__":
    main()
