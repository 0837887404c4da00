"""Scenes with known answers for the discrete radiosity pipeline: meshes, configs, closed forms.

Every case writes its meshes (one PLY file per object, so each object gets its
own config material) into a directory, runs through the real pipeline
(:func:`pipeline.run`) and measures its result from the job's store, to be
compared with a closed form:

* **Form factors** (:func:`parallel_squares`, :func:`perpendicular_squares`,
  :func:`coaxial_discs`).  One black emitter (E = 1 W/m^2, rho = 0), one
  receiver (rho_r = 0.5) and a black open background.  Light the receiver
  reflects back lands on the black emitter and stops there, so the receiver's
  radiosity is exactly ``B = rho_r F_{receiver->emitter}(x) E`` and its area
  mean is ``rho_r F E``: the measured form factor is ``mean(B) / (rho_r E)``.
* **Sphere interior** (:func:`sphere_bands`).  A closed sphere seen from the
  inside, cut into bands of different exitance and one reflectance rho.  Every
  point of a sphere's interior sees every surface element dA with the same
  form factor dA / (4 pi R^2), so ``B(x) = E(x) + rho Ebar / (1 - rho)`` with
  Ebar the area-weighted mean exitance.

Means over a part are *area* means: each voxel is weighted by the area of the
mesh it stands for (:func:`planar_weights`, :func:`column_weights`), not
counted once.  The plain voxel mean is reported next to it, because the
boundary voxels of a part stand for less area than the others: a unit square
voxelized at n voxels across has (n+1)^2 voxels, and its edge voxels (centres
on the edge, by the grid's half-voxel shift) stand for half a voxel.

* **Small lights** (:func:`small_light_job`).  A light smaller than a voxel
  above a floor or beside a wall: the power the receiver gets against
  E A cos cos / (pi r^2) summed over the voxel centres
  (:func:`received_and_exact`).

The benches (``bench.analytic``, ``bench.direction_weights``,
``bench.small_light``) and the tests (``tests/test_analytic.py``,
``tests/test_sphere.py``, ``tests/test_stability.py``) share these builders.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import trimesh
import zarr

import pipeline
from pipeline import schema
from pipeline.config import parse_config
from pipeline.stores import visibility_rows
from workers.grid import box_shell as grid_box_shell
from workers.lines import quantize_normals

RHO_RECEIVER = 0.5
E_EMITTER = 1.0


# ----------------------------------------------------------------------------
# closed forms


def ff_parallel_squares(a, b, c):
    """F from one a x b rectangle to a directly opposed, parallel, equal one at distance c."""
    x, y = a / c, b / c
    return (2.0 / (math.pi * x * y)) * (
        math.log(math.sqrt((1 + x * x) * (1 + y * y) / (1 + x * x + y * y)))
        + x * math.sqrt(1 + y * y) * math.atan(x / math.sqrt(1 + y * y))
        + y * math.sqrt(1 + x * x) * math.atan(y / math.sqrt(1 + x * x))
        - x * math.atan(x)
        - y * math.atan(y)
    )


def ff_perpendicular_rectangles(w, h, l):
    """F from a w x l rectangle to an h x l one sharing its edge of length l, at 90 degrees."""
    H, W = h / l, w / l
    a = (1 + W * W) * (1 + H * H) / (1 + W * W + H * H)
    b = W * W * (1 + W * W + H * H) / ((1 + W * W) * (W * W + H * H))
    c = H * H * (1 + H * H + W * W) / ((1 + H * H) * (H * H + W * W))
    return (1.0 / (math.pi * W)) * (
        W * math.atan(1 / W)
        + H * math.atan(1 / H)
        - math.sqrt(H * H + W * W) * math.atan(1 / math.sqrt(H * H + W * W))
        + 0.25 * math.log(a * b**(W * W) * c**(H * H))
    )


def ff_coaxial_discs(r1, r2, a):
    """F from a disc of radius r1 to a coaxial parallel disc of radius r2 at distance a."""
    R1, R2 = r1 / a, r2 / a
    s = 1 + (1 + R2 * R2) / (R1 * R1)
    return 0.5 * (s - math.sqrt(s * s - 4 * (R2 / R1) ** 2))


def direction_quadrature(radius, normal, overlap, weights="voronoi"):
    """A receiver's area-mean form factor with the pipeline's directions but no voxels.

    A receiver voxel with unit normal ``normal`` sees along each direction v
    of Sigma_R with weight ``w(v) = cos(theta) A(v)``, normalised over its
    front hemisphere (``[propagation] normalize_weights``, the default);
    A(v) is v's Voronoi cell or, with ``weights="faces"``, the paper's
    (``[propagation] direction_weights``).
    Averaged over the receiver, direction v hits the emitter from the
    fraction ``overlap(u)`` of the receiver (u = v / |v|, ``(D, 3)``).  As the
    voxels shrink at fixed R the pipeline's area-mean F therefore tends to
    ``sum_v w(v) overlap(v)``; its error against the exact F is the part of
    the pipeline's error that only a larger R removes.
    """
    from workers.sphere import direction_solid_angles, discrete_sphere

    offsets, faces = discrete_sphere(radius)
    solid_angle = direction_solid_angles(offsets, faces, weights)
    u = offsets / np.linalg.norm(offsets, axis=1)[:, None]
    c = u @ np.asarray(normal, np.float64)
    front = c > 0
    w = c[front] * solid_angle[front]
    return float((w * overlap(u[front])).sum() / w.sum())


def cone_weight_bias(offsets, solid_angle, around, half_angle_deg, n_axes=1000, spread_deg=6.0, seed=0):
    """Mean relative error of a direction set's weights on a small light.

    ``sum_v cos(theta) A(v)`` over the directions v of ``offsets`` inside a
    cone (the irradiance of a uniform disc light, over its exact value
    ``sin^2`` of the half angle), averaged over ``n_axes`` cone axes
    scattered within ``spread_deg`` of ``around``: the bias of one light seen
    from many receivers, without the aliasing of any one of them.
    """
    from workers.sphere import unit_directions

    rng = np.random.default_rng(seed)
    z = np.asarray(around, float) / np.linalg.norm(around)
    # uniform on the cap: cos of the angle to z uniform, azimuth uniform
    ct = rng.uniform(np.cos(np.radians(spread_deg)), 1.0, n_axes)
    phi = rng.uniform(0.0, 2 * np.pi, n_axes)
    e = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    e /= np.linalg.norm(e)
    f = np.cross(z, e)
    st = np.sqrt(1 - ct * ct)
    axes = ct[:, None] * z + (st * np.cos(phi))[:, None] * e + (st * np.sin(phi))[:, None] * f
    cos = axes @ unit_directions(offsets).T
    c = np.cos(np.radians(half_angle_deg))
    return float(np.mean(((solid_angle * cos) * (cos >= c)).sum(axis=1) / (1 - c * c) - 1))


def direction_quadrature_parallel_squares(radius, distance=1.0, side=1.0, weights="voronoi"):
    """:func:`direction_quadrature` of :func:`parallel_squares` (receiver facing -z)."""

    def overlap(u):
        t = distance / -u[:, 2]
        return np.clip(1 - np.abs(u[:, 0] * t) / side, 0, None) * np.clip(1 - np.abs(u[:, 1] * t) / side, 0, None)

    return direction_quadrature(radius, (0, 0, -1), overlap, weights)


def direction_quadrature_perpendicular_squares(radius, side=1.0, weights="voronoi"):
    """:func:`direction_quadrature` of :func:`perpendicular_squares` (receiver in y = 0 facing +y)."""

    def overlap(u):
        # from (x, 0, z) the line meets z = 0 at (x + a z, b z): a = u_x/|u_z|, b = u_y/|u_z|;
        # the fraction of x that stays on the emitter is 1 - |a| z / s, while b z <= s
        down = u[:, 2] < 0
        uz = np.where(down, -u[:, 2], 1.0)
        a, b = np.abs(u[:, 0]) / uz, u[:, 1] / uz
        zmax = np.minimum(side, np.minimum(np.where(b > 0, side / np.maximum(b, 1e-300), np.inf), side / np.maximum(a, 1e-300)))
        return np.where(down, (zmax - a * zmax**2 / (2 * side)) / side, 0.0)

    return direction_quadrature(radius, (0, 1, 0), overlap, weights)


def direction_quadrature_coaxial_discs(radius, disc_radius=0.5, distance=0.5, weights="voronoi"):
    """:func:`direction_quadrature` of :func:`coaxial_discs` (receiver facing -z): overlap of shifted discs."""

    def overlap(u):
        shift = distance * np.hypot(u[:, 0], u[:, 1]) / -u[:, 2]
        q = np.clip(shift / (2 * disc_radius), 0, 1)
        # lens area of two circles of radius r at distance shift, over pi r^2
        return (2 / np.pi) * (np.arccos(q) - q * np.sqrt(1 - q * q))

    return direction_quadrature(radius, (0, 0, -1), overlap, weights)


# ----------------------------------------------------------------------------
# meshes


def box_shell(size):
    """Voxels of the inside faces of a cube [1, size]^3, inward normals (averaged at edges), crease flags:
    ``workers.grid.box_shell`` with the normals quantized."""
    ijk, normal, crease = grid_box_shell(size)
    return ijk, quantize_normals(normal), crease


CORNELL_PARTS = Path(__file__).resolve().parents[1] / "configs" / "cornell_box" / "parts"
CAMERA_TOML = """[[cameras]]
name = "front"
position = [278.0, 273.0, -800.0]
look_at = [278.0, 273.0, 0.0]
fov = 39.3
width = 48
height = 48
"""


def cornell_parts_config(tmp_path, name="job.toml", *, resolution=32, radius=8, shard=1024, chunk=256,
                         red=(0.63, 0.065, 0.05), light=(53.407, 37.699, 12.566), method="walk", pairs=0,
                         chunk_entries=65536, tolerance=1e-4, camera=True, workers=2):
    """The Cornell box of configs/cornell_box/parts/ as a job config written to ``tmp_path / name``; returns its path."""
    parts = {
        "floor": "white", "ceiling": "white", "back": "white", "left_red": "red",
        "right_green": "green", "short_block": "white", "tall_block": "white", "light": "light",
    }
    camera_toml = CAMERA_TOML if camera else ""
    lines = []
    for part, mat in parts.items():
        lines += ["[[objects]]", f'mesh = "{CORNELL_PARTS / (part + ".obj")}"', f'material = "{mat}"', ""]
    lines += f"""
[materials.white]
reflectance = [0.725, 0.71, 0.68]
[materials.red]
reflectance = {list(red)}
[materials.green]
reflectance = [0.14, 0.45, 0.091]
[materials.light]
reflectance = [0.78, 0.78, 0.78]
exitance = {list(light)}
[voxelization]
resolution = {resolution}
[visibility]
radius = {radius}
method = "{method}"
shard_voxels = {shard}
chunk_voxels = {chunk}
pairs_per_shard = {pairs}
chunk_entries = {chunk_entries}
[propagation]
method = "{"gauss-seidel" if method == "walk" else "jacobi"}"
max_iterations = 100
tolerance = {tolerance}
{camera_toml}[cluster]
workers = {workers}
""".splitlines()
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def write_mesh(path: Path, vertices, faces) -> Path:
    """Write a PLY file (faces wound counter-clockwise about their normal, right-hand rule)."""
    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=False)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh.export(str(path))
    return path


def quad(path, corners):
    """A quad ``c0 c1 c2 c3`` as two triangles; its normal is ``(c1 - c0) x (c3 - c0)``."""
    return write_mesh(path, corners, [[0, 1, 2], [0, 2, 3]])


def disc(path, centre, radius, normal_sign, segments=256, style="delaunay", spacing=None):
    """A disc in the plane z = centre[2], normal ``normal_sign * z``: a regular ``segments``-gon.

    ``style``:

    * ``"delaunay"`` (default): a hexagonal lattice of interior points
      (``spacing``, default radius / 12) plus the ``segments`` rim points,
      Delaunay-triangulated: well-shaped triangles of about ``spacing``.
    * ``"fan"``: ``segments`` slivers around the centre vertex, all sharing it.
    """
    t = 2 * np.pi * np.arange(segments) / segments
    ring = np.stack([radius * np.cos(t), radius * np.sin(t)], 1)
    if style == "fan":
        points = np.vstack([[0.0, 0.0], ring])
        i = np.arange(segments)
        faces = np.stack([np.zeros(segments, np.int64), 1 + i, 1 + (i + 1) % segments], 1)
    elif style == "delaunay":
        from scipy.spatial import Delaunay

        a = radius / 12 if spacing is None else spacing
        n = int(np.ceil(radius / a)) + 1
        i, j = np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1), indexing="ij")
        lattice = np.stack([a * (i + 0.5 * j), a * (np.sqrt(3) / 2) * j], -1).reshape(-1, 2)
        lattice = lattice[np.hypot(lattice[:, 0], lattice[:, 1]) < radius - 0.5 * a]
        points = np.vstack([lattice, ring])
        faces = Delaunay(points).simplices.astype(np.int64)
        e1, e2 = points[faces[:, 1]] - points[faces[:, 0]], points[faces[:, 2]] - points[faces[:, 0]]
        flip = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] < 0
        faces[flip] = faces[flip][:, [0, 2, 1]]
    else:
        raise ValueError(f"style must be 'delaunay' or 'fan', got {style!r}")
    if normal_sign < 0:
        faces = faces[:, [0, 2, 1]]
    vertices = np.column_stack([points + np.asarray(centre[:2], np.float64), np.full(len(points), float(centre[2]))])
    return write_mesh(path, vertices, faces)


def face_normals(path):
    mesh = trimesh.load(str(path), process=False, force="mesh")
    return np.asarray(mesh.face_normals)


# ----------------------------------------------------------------------------
# cases


@dataclass
class Case:
    """One analytic scene.

    objects : (mesh path, material name) per object
    materials : ``[materials.NAME]`` tables (``reflectance``, ``exitance``)
    exact : {label: exact value}; ``measure(store)`` returns {label: measured}
    extent : longest side of the scene bounds (``resolution`` voxels span it)
    feature : length of the case's feature (a square's side, a disc's or the
        sphere's diameter) in world units: ``resolution * feature / extent``
        voxels span it
    """

    name: str
    objects: list
    materials: dict
    exact: dict
    measure: Callable
    extent: float
    feature: float
    notes: dict = field(default_factory=dict)
    # (resolution) -> objects, for scenes whose meshes depend on the grid
    objects_for: Callable | None = None
    # (R) -> the value the pipeline tends to as h -> 0 at fixed R, where known
    limit_at: Callable | None = None

    def objects_at(self, resolution):
        return self.objects if self.objects_for is None else self.objects_for(resolution)

    def across(self, resolution):
        """Voxels across the case's feature at this resolution."""
        return resolution * self.feature / self.extent


def config(case: Case, resolution, radius, source: Path, *, workers=2, tolerance=1e-6, method="walk", weights="voronoi"):
    """The :class:`JobConfig` of a case at one (resolution, R); no cameras.

    method : the visibility method, "walk" (Gauss-Seidel sweeps) or "parallel" (Jacobi sweeps).
    weights : ``[propagation] direction_weights``, "voronoi" or "faces".
    """
    raw = {
        "objects": [{"mesh": str(p), "material": m} for p, m in case.objects_at(resolution)],
        "materials": case.materials,
        "scene": {"background": [0.0, 0.0, 0.0]},
        "voxelization": {"resolution": int(resolution)},
        "visibility": {"radius": float(radius), "method": method, "shard_voxels": 4096, "chunk_voxels": 1024},
        "propagation": {"method": "gauss-seidel" if method == "walk" else "jacobi", "max_iterations": 200,
                        "tolerance": tolerance, "direction_weights": weights},
        "cluster": {"workers": workers},
    }
    return parse_config(raw, Path(source) / f"{case.name}.toml")


def _materials_for_form_factor():
    return {
        "emitter": {"reflectance": [0.0, 0.0, 0.0], "exitance": [E_EMITTER] * 3},
        "receiver": {"reflectance": [RHO_RECEIVER] * 3, "exitance": [0.0, 0.0, 0.0]},
    }


def _store_arrays(job):
    g = zarr.open_group(str(Path(job) / "store.zarr"), mode="r")
    return {
        "g": g,
        "names": list(g.attrs["material_names"]),
        "h": float(g.attrs["voxel_size"]),
        "pos": g[schema.VOXELS_POSITION.name][...].astype(np.float64),
        "normal": g[schema.VOXELS_NORMAL.name][...].astype(np.float64),
        "material": g[schema.VOXELS_MATERIAL.name][...],
        "b": g[schema.RADIOSITY_B.name][...].astype(np.float64),
        # the sides the meshes' faces point to: the receivers' and the sphere's inner sides
        "front": g[schema.ELEMENTS_FRONT.name][...].astype(bool),
    }


def planar_weights(uv, h, inside, sub=8):
    """Area of mesh each voxel of a planar part stands for, over h^2.

    ``uv (n, 2)`` are the voxel centres' in-plane coordinates; the voxel's
    column is the h x h cell around it, and ``inside(u, v)`` tells whether a
    point of the plane is on the mesh.  The cell is supersampled ``sub x sub``;
    exact for a straight edge through cell centres or cell faces.
    """
    s = (np.arange(sub) + 0.5) / sub - 0.5
    du, dv = np.meshgrid(s * h, s * h, indexing="ij")
    u = uv[:, 0, None] + du.ravel()[None]
    v = uv[:, 1, None] + dv.ravel()[None]
    return inside(u, v).mean(axis=1)


def column_weights(normal):
    """Area a voxel of a curved surface stands for, over h^2: one column, ``1 / max|n_i|``."""
    return 1.0 / np.abs(normal).max(axis=1)


def _planar_receiver_measure(axis, inside):
    """measure(store) for a planar receiver normal to ``axis``: the form factor, area- and voxel-weighted."""
    other = [a for a in range(3) if a != axis]

    def measure(job):
        s = _store_arrays(job)
        sel = (s["material"] == s["names"].index("receiver")) & s["front"]
        b = s["b"][sel, 0] / (RHO_RECEIVER * E_EMITTER)
        w = planar_weights(s["pos"][sel][:, other], s["h"], inside)
        return {"F": float((w * b).sum() / w.sum())}, {"F voxel mean": float(b.mean()), "receiver voxels": int(sel.sum())}

    return measure


def parallel_squares(directory, distance=1.0, side=1.0, edges="centres"):
    """Directly opposed parallel squares: emitter at z = 0 facing +z, receiver at z = distance facing -z.

    ``edges``: where the squares' edges fall in the grid.

    * ``"centres"``: the squares alone make the scene bounds, and the grid's
      half-voxel shift puts their edges through voxel centres (what any scene
      gets for the planes of its bounds).  A square n voxels across then has
      (n + 1)^2 voxels, and its edge voxels stand for half a voxel of mesh.
    * ``"faces"``: sub-voxel black marker triangles at (-h/2, -h/2) and
      (s + h/2, s + h/2) in the receiver's plane stretch the bounds so that
      the squares' edges fall on voxel faces: n = resolution - 1 voxels
      across (for distance <= side) whose pixel centres all lie inside.  The
      traced edges may still add a ring of voxels without a pixel centre
      (rounding decides: 33^2 voxels per square at resolution 32), which the
      emission weights and the area mean then count as uncovered.  The
      markers are black like the sky and lie in the receiver's plane, so they
      change nothing the receiver sees but the grid: F should not depend on
      where the edges fall, and the difference measures the placement error.
    """
    d = Path(directory)
    s = side
    emitter = quad(d / "emitter.ply", [[0, 0, 0], [s, 0, 0], [s, s, 0], [0, s, 0]])
    receiver = quad(d / "receiver.ply", [[0, 0, distance], [0, s, distance], [s, s, distance], [s, 0, distance]])
    inside = lambda u, v: (u >= 0) & (u <= s) & (v >= 0) & (v <= s)
    materials = _materials_for_form_factor()
    objects_for = None
    if edges == "faces":
        materials["marker"] = {"reflectance": [0.0, 0.0, 0.0], "exitance": [0.0, 0.0, 0.0]}

        def objects_for(resolution):
            # markers at (-h/2, -h/2) and (s + h/2, s + h/2): the longest side is s + h, or the distance
            h = s / (resolution - 1)
            if distance > s + h:
                h = distance / resolution
            a, b, c, e = -h / 2, -h / 2 + h / 8, s + h / 2, s + h / 2 - h / 8
            z = distance
            marker = write_mesh(
                d / f"marker-{resolution}.ply",
                [[a, a, z], [b, a, z], [a, b, z], [c, c, z], [c, e, z], [e, c, z]],
                [[0, 1, 2], [3, 4, 5]],
            )
            return [(emitter, "emitter"), (receiver, "receiver"), (marker, "marker")]

    elif edges != "centres":
        raise ValueError(f"edges must be 'centres' or 'faces', got {edges!r}")
    return Case(
        name=f"parallel squares, distance {distance:g}" + (", edges on voxel faces" if edges == "faces" else ""),
        objects=[(emitter, "emitter"), (receiver, "receiver")],
        materials=materials,
        exact={"F": ff_parallel_squares(s, s, distance)},
        measure=_planar_receiver_measure(2, inside),
        extent=max(s, distance),
        feature=s,
        objects_for=objects_for,
        limit_at=lambda radius: direction_quadrature_parallel_squares(radius, distance, s),
    )


def perpendicular_squares(directory, side=1.0):
    """Unit squares sharing the edge x = 0..1, y = z = 0: emitter in z = 0 facing +z, receiver in y = 0 facing +y."""
    d = Path(directory)
    s = side
    emitter = quad(d / "emitter.ply", [[0, 0, 0], [s, 0, 0], [s, s, 0], [0, s, 0]])
    receiver = quad(d / "receiver.ply", [[0, 0, 0], [0, 0, s], [s, 0, s], [s, 0, 0]])
    inside = lambda u, v: (u >= 0) & (u <= s) & (v >= 0) & (v <= s)
    return Case(
        name="perpendicular squares, shared edge",
        objects=[(emitter, "emitter"), (receiver, "receiver")],
        materials=_materials_for_form_factor(),
        exact={"F": ff_perpendicular_rectangles(s, s, s)},
        measure=_planar_receiver_measure(1, inside),
        extent=s,
        feature=s,
        limit_at=lambda r: direction_quadrature_perpendicular_squares(r, s),
    )


def coaxial_discs(directory, radius=0.5, distance=0.5, segments=256, style="delaunay"):
    """Coaxial parallel discs of one radius: emitter at z = 0 facing +z, receiver at z = distance facing -z.

    ``style`` is the triangulation of :func:`disc`.
    """
    d = Path(directory)
    emitter = disc(d / "emitter.ply", [0.0, 0.0, 0.0], radius, +1, segments, style)
    receiver = disc(d / "receiver.ply", [0.0, 0.0, distance], radius, -1, segments, style)
    # the fan is a regular polygon: inside test against its edges, not the circle
    apothem = radius * math.cos(math.pi / segments)

    def inside(u, v):
        t = np.arctan2(v, u)
        k = np.floor(t / (2 * np.pi / segments))
        mid = (k + 0.5) * (2 * np.pi / segments)
        return u * np.cos(mid) + v * np.sin(mid) <= apothem

    polygon = 0.5 * segments * radius**2 * math.sin(2 * math.pi / segments)
    return Case(
        name=(f"coaxial discs, r = a = {radius:g}" if radius == distance else f"coaxial discs, r {radius:g}, a {distance:g}")
        + f", {style} triangulation",
        objects=[(emitter, "emitter"), (receiver, "receiver")],
        materials=_materials_for_form_factor(),
        # the form factor of the circle; the 256-gon's area is 1e-4 smaller
        exact={"F": ff_coaxial_discs(radius, radius, distance)},
        measure=_planar_receiver_measure(2, inside),
        extent=max(2 * radius, distance),
        feature=2 * radius,
        notes={"polygon area / circle area": polygon / (math.pi * radius**2)},
        limit_at=lambda r: direction_quadrature_coaxial_discs(r, radius, distance),
    )


def repropagate(job, emit, rho, tolerance=1e-9, weights="voronoi"):
    """Solve equation (3) again on a job's visibility store with other per-voxel E and rho, in numpy.

    ``emit, rho : (N,)`` one channel.  Normalised weights (Voronoi cells, or
    the paper's faces with ``weights="faces"``) and a black background, like
    the pipeline's defaults.  For diagnostics: with ``emit``
    the materials' E on every voxel (no emission weights), the result is the
    transport alone.
    """
    import scipy.sparse as sp

    g = zarr.open_group(str(Path(job) / "store.zarr"), mode="r")
    nq = g[schema.VOXELS_NORMAL_INT.name][...].astype(np.float64)
    from workers.sphere import direction_solid_angles

    offsets_int = g[schema.DIRECTIONS_OFFSET.name][...]
    offsets = offsets_int.astype(np.float64)
    solid = direction_solid_angles(offsets_int, g[schema.DIRECTIONS_SOLID_ANGLE.name][...], weights)
    hits = visibility_rows(g)
    n = len(nq)
    u = offsets / np.linalg.norm(offsets, axis=1)[:, None]
    rows, cols, vals = [], [], []
    for a in range(0, n, 2048):
        b = min(n, a + 2048)
        dots = offsets @ nq[a:b].T  # (D, rows), integer-valued
        for r in range(b - a):
            front = np.nonzero(dots[:, r] > 0)[0]
            w = (u[front] @ nq[a + r]) / np.linalg.norm(nq[a + r]) * solid[front]
            w /= w.sum()
            h = hits[a + r, : len(front)]
            keep = h >= 0
            rows.append(np.full(int(keep.sum()), a + r))
            cols.append(h[keep])
            vals.append(w[keep])
    m = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    m = sp.diags(np.asarray(rho, np.float64)) @ m
    emit = np.asarray(emit, np.float64)
    b = emit.copy()
    for _ in range(10_000):
        nxt = emit + m @ b
        if np.abs(nxt - b).max() <= tolerance * max(np.abs(nxt).max(), 1e-300):
            return nxt
        b = nxt
    return b


def sphere_bands(directory, rho=0.5, bands=((0.5, 1.0), (-0.5, 0.0), (-1.0, 0.25)), subdivisions=4, radius=1.0,
                 transport_only=False):
    """Interior of a sphere (an icosphere, normals inward) in bands by face-centroid z.

    ``bands`` are ``(z_low, E)`` from the top: faces whose centroid z is above
    ``z_low`` (and below the previous band's) form one object with exitance E;
    all share reflectance ``rho``.  ``transport_only``: also solve the job's
    store again with every voxel emitting its band's full E
    (:func:`repropagate`; extra ``"transport only"``), which separates the
    transport's error from that of the pipeline's emission weights.
    """
    d = Path(directory)
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    mesh.invert()  # normals point inward
    zc = mesh.triangles_center[:, 2]
    area = mesh.area_faces
    objects, materials, exits, areas = [], {}, [], []
    upper = np.inf
    for n, (low, e) in enumerate(bands):
        sel = (zc > low * radius) & (zc <= upper)
        upper = low * radius
        sub = mesh.submesh([np.nonzero(sel)[0]], append=True)
        name = f"band{n}"
        objects.append((write_mesh(d / f"{name}.ply", sub.vertices, sub.faces), name))
        materials[name] = {"reflectance": [rho] * 3, "exitance": [float(e)] * 3}
        exits.append(float(e))
        areas.append(float(area[sel].sum()))
    assert abs(sum(areas) - mesh.area) < 1e-9 * mesh.area
    ebar = float(np.dot(exits, areas) / sum(areas))
    exact = {name: e + rho * ebar / (1 - rho) for (_, name), e in zip(objects, exits)}

    def measure(job):
        s = _store_arrays(job)
        w = column_weights(s["normal"])
        out, extra = {}, {}
        for _, name in objects:
            sel = (s["material"] == s["names"].index(name)) & s["front"]
            out[name] = float((w[sel] * s["b"][sel, 0]).sum() / w[sel].sum())
            extra[f"{name} voxel mean"] = float(s["b"][sel, 0].mean())
        # pointwise: every voxel against its own band's exact value
        exact_per_voxel = np.array([exact[s["names"][m]] for m in s["material"]])
        rel = np.abs(s["b"][:, 0] / exact_per_voxel - 1)[s["front"]]
        extra["pointwise max"] = float(rel.max())
        extra["pointwise rms"] = float(np.sqrt((w[s["front"]] * rel**2).sum() / w[s["front"]].sum()))
        extra["background hits"] = int((visibility_rows(s["g"]) == -1).sum())
        if transport_only:
            # the same store solved with every voxel emitting its material's full E
            e_full = np.array([materials[n]["exitance"][0] for n in s["names"]])[s["material"]]
            b1 = repropagate(job, e_full, np.full(len(e_full), rho))
            tr = {}
            for _, name in objects:
                sel = (s["material"] == s["names"].index(name)) & s["front"]
                tr[name] = float((w[sel] * b1[sel]).sum() / w[sel].sum())
            extra["transport only"] = tr
            extra["transport only error"] = max(abs(tr[k] / exact[k] - 1) for k in tr)
        return out, extra

    return Case(
        name=f"sphere interior, {len(bands)} bands, rho {rho:g}",
        objects=objects,
        materials=materials,
        exact=exact,
        measure=measure,
        extent=2 * radius,
        feature=2 * radius,
        notes={"Ebar": ebar, "mesh area / 4 pi R^2": mesh.area / (4 * math.pi * radius**2)},
    )


# ----------------------------------------------------------------------------
# running


@dataclass
class Result:
    case: str
    resolution: int
    radius: float
    voxels: int
    directions: int
    seconds: float
    measured: dict
    exact: dict
    extra: dict

    @property
    def errors(self):
        return {k: abs(self.measured[k] / self.exact[k] - 1) for k in self.exact}

    @property
    def error(self):
        """Largest relative error over the case's labels."""
        return max(self.errors.values())


def emission_factors(job):
    """Per material: the mean over its voxels of the factor the pipeline multiplies E by
    (``voxels/emission_weight``), as {name: float}; 1 for a material without voxels."""
    g = zarr.open_group(str(Path(job) / "store.zarr"), mode="r")
    names = list(g.attrs["material_names"])
    material = g[schema.VOXELS_MATERIAL.name][...]
    w = g[schema.VOXELS_EMISSION_WEIGHT.name][...].astype(np.float64)
    return {n: float(w[material == m].mean()) if (material == m).any() else 1.0 for m, n in enumerate(names)}


def run_case(case: Case, resolution, radius, out: Path, *, workers=2, method="walk", weights="voronoi") -> Result:
    """Run the case through :func:`pipeline.run` into ``out`` and measure it."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    result = pipeline.run(config(case, resolution, radius, out, workers=workers, method=method, weights=weights), out / "job",
                          verbose=False)
    seconds = time.perf_counter() - t0
    assert result.converged, f"{case.name}: propagation did not converge"
    measured, extra = case.measure(result.job_dir)
    extra["h"] = float(zarr.open_group(str(result.job_dir / "store.zarr"), mode="r").attrs["voxel_size"])
    extra["emission factor"] = emission_factors(result.job_dir)
    return Result(case.name, int(resolution), float(radius), result.voxels, result.directions, seconds, measured, dict(case.exact), extra)


# The analytic cases by name, shared by tests/test_analytic.py and bench.analytic.
CASES = {
    "squares1": lambda d: parallel_squares(d, distance=1.0),
    "squares1f": lambda d: parallel_squares(d, distance=1.0, edges="faces"),
    "squares05": lambda d: parallel_squares(d, distance=0.5),
    "squares2": lambda d: parallel_squares(d, distance=2.0),
    "perpendicular": lambda d: perpendicular_squares(d),
    "discs": lambda d: coaxial_discs(d),
    "discsfan": lambda d: coaxial_discs(d, style="fan"),
    "sphere": lambda d: sphere_bands(d, subdivisions=4, transport_only=True),
}


# ----------------------------------------------------------------------------
# small lights


def run_job(directory, objects, materials, *, resolution=24, radius=8, name="job", visibility="walk", **propagation):
    """A small job through :func:`pipeline.run` in ``directory / name``, with the tests' settings.

    objects : ``[{"mesh": path, "material": name}]``; materials : ``[materials.NAME]`` tables.
    visibility : "walk" (with Gauss-Seidel sweeps) or "parallel" (with Jacobi sweeps).
    propagation : more ``[propagation]`` settings (tolerance 1e-4, at most 400 sweeps unless given).

    Returns the :class:`pipeline.JobResult`, the job's store (zarr group, read-only)
    and the propagation's history (one dict per sweep, from its checkpoint).
    """
    directory = Path(directory)
    raw = {
        "objects": objects,
        "materials": materials,
        "voxelization": {"resolution": resolution},
        "visibility": {"radius": radius, "method": visibility, "shard_voxels": 4096, "chunk_voxels": 512},
        "propagation": {"method": "gauss-seidel" if visibility == "walk" else "jacobi", "max_iterations": 400,
                        "tolerance": 1e-4, **propagation},
        "cluster": {"workers": 1},
    }
    config = parse_config(raw, directory / f"{name}.toml")
    result = pipeline.run(config, directory / name, verbose=False)
    g = zarr.open_group(str(result.job_dir / "store.zarr"), mode="r")
    history = json.loads((result.job_dir / "state" / "checkpoint.json").read_text())["history"]
    return result, g, history


def small_light_job(directory, receiver="floor", visibility="walk", size=(0.3, 0.2), resolution=16):
    """A light of exitance 100 facing down 4 units above an 8 x 8 floor, or beside an 8 x 4 wall.

    The light is ``size`` (0.3 x 0.2 by default: smaller than one voxel of
    0.5 at resolution 16), centred at height 4; the wall stands 3 units to
    its side (facing it, below its plane).  The receiver has reflectance 0.5.
    Returns the job's store (zarr group) and the ``(N,) bool`` masks of the
    light's and the receiver's voxels.
    """
    directory = Path(directory)
    a, b = size[0] / 2, size[1] / 2
    light = quad(directory / "light.obj", [[-a, 4, -b], [a, 4, -b], [a, 4, b], [-a, 4, b]])
    if receiver == "floor":
        other = quad(directory / "floor.obj", [[-4, 0, -4], [-4, 0, 4], [4, 0, 4], [4, 0, -4]])
    else:
        other = quad(directory / "wall.obj", [[3, 0, -4], [3, 0, 4], [3, 4, 4], [3, 4, -4]])
    mats = {"light": {"reflectance": [0.0, 0.0, 0.0], "exitance": [100.0, 100.0, 100.0]},
            "floor": {"reflectance": [0.5, 0.5, 0.5]}}
    _, g, _ = run_job(directory, [{"mesh": str(light), "material": "light"}, {"mesh": str(other), "material": "floor"}],
                      mats, resolution=resolution, radius=30, visibility=visibility)
    names = g.attrs["material_names"]
    mat = g[schema.VOXELS_MATERIAL.name][...]
    # the meshes' own sides: the light's face toward the receiver, the receiver's toward the light
    front = g[schema.ELEMENTS_FRONT.name][...].astype(bool)
    return g, (mat == names.index("light")) & front, (mat == names.index("floor")) & front


def received_and_exact(g, light, rec):
    """Power a receiver of reflectance 0.5 gets from a light of exitance 100, and E A cos cos / (pi r^2) summed.

    ``g`` is the job's store, ``light`` and ``rec`` the ``(N,) bool`` masks of
    :func:`small_light_job`.  The exact sum takes each of the light's voxels
    as a small emitter of its own emitted area (emission weight times h^2) at
    its centre, over the receiver's voxel centres: those are where the method
    puts both ends (a light at 4.0 whose voxel centre is 4.25 would be
    (4.25 / 4)^2 - 1 = 13% off the floor for that alone), so what it checks is the power and its
    cos(theta') falloff.  Returns ``(received, exact)`` in W.
    """
    h = g.attrs["voxel_size"]
    b = g[schema.RADIOSITY_B.name][...].astype(np.float64)
    pos = g[schema.VOXELS_POSITION.name][...].astype(np.float64)
    normal = g[schema.VOXELS_NORMAL.name][...].astype(np.float64)
    area = g[schema.VOXELS_EMISSION_WEIGHT.name][...][light] * h * h
    d = pos[rec][:, None, :] - pos[light][None, :, :]  # (receivers, light voxels, 3)
    r2 = (d * d).sum(axis=2)
    cos_rec = np.clip(-(d * normal[rec][:, None, :]).sum(axis=2), 0, None) / np.sqrt(r2)
    cos_light = np.clip((d * normal[light][None, :, :]).sum(axis=2), 0, None) / np.sqrt(r2)
    exact = (100.0 * area * cos_rec * cos_light / (np.pi * r2)).sum() * h * h
    return (b[rec, 0] / 0.5).sum() * h * h, exact
