"""Load the meshes of a job into one triangle soup with materials and normals.

Every ``[[objects]]`` entry of the config is one mesh file, loaded with trimesh
(OBJ + MTL, PLY, STL, glTF / GLB).  Its triangles are baked into world
coordinates (scene-graph transforms applied), degenerate triangles are
dropped, and each triangle gets

* an index into :attr:`Scene.materials`: the config material named by the
  object's ``material = ...`` key, or else the mesh's own OBJ/MTL material
  (``Kd`` is the reflectance, ``Ke`` the exitance in W/m^2);
* three corner normals (:func:`workers.normals.corner_normals`, computed per
  submesh so that faces of different parts never smooth into each other).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from pipeline.config import ConfigError, JobConfig, MaterialSpec
from workers.elements import surface_components
from workers.normals import corner_normals as _corner_normals

# Triangles with area below this fraction of the squared bounding-box diagonal
# of their mesh file are dropped: they have no well-defined normal and cover
# no voxel anyway.
DEGENERATE_AREA = 1e-12


@dataclass(frozen=True)
class Scene:
    """All triangles of a job in world coordinates.

    triangles : (T, 3, 3) float64
        Corner positions in world units (those of the mesh files).
    corner_normals : (T, 3, 3) float64
        Unit shading normals at the corners; the face normal follows the
        winding (right-hand rule).
    triangle_material : (T,) int32
        Index into ``materials``.
    triangle_surface : (T,) int32
        The connected surface of each triangle (``workers.elements.surface_components``,
        per mesh file): numbered over the whole scene.
    surface_closed : (C,) bool
        The surface is closed and consistently wound: it has one side, the
        one its faces point to; an open surface has two.
    materials : tuple[MaterialSpec, ...]
        Distinct materials, named after the config table (``white``) or, for a
        mesh's own material, ``"<mesh stem>:<MTL name>"`` (``cornell_box:red``).
    triangle_object : (T,) int32
        The ``[[objects]]`` entry (mesh file) of each triangle, in config order.
    object_names : tuple[str, ...]
        Its ``name``, else the mesh file's stem; ``#2``, ``#3``... keep them distinct.
    """

    triangles: np.ndarray
    corner_normals: np.ndarray
    triangle_material: np.ndarray
    materials: tuple
    triangle_surface: np.ndarray = None
    surface_closed: np.ndarray = None
    triangle_object: np.ndarray = None
    object_names: tuple = ()

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Smallest and largest corner coordinates, two (3,) float64 arrays."""
        flat = self.triangles.reshape(-1, 3)
        return flat.min(axis=0), flat.max(axis=0)


def load_scene(config: JobConfig) -> Scene:
    """Load every object of ``config`` into a :class:`Scene`.

    Raises
    ------
    ConfigError
        A mesh file cannot be loaded, holds no triangles, has no material
        while its object names none, or has an MTL material outside the valid
        range (reflectance in [0, 1), exitance >= 0).
    """
    table = _MaterialTable()
    # Config materials are registered first so they always keep their config
    # name, whatever MTL names come later.
    for obj in config.objects:
        if obj.material is not None:
            table.add(config.materials[obj.material])

    triangles, normals, material_ids, surfaces, closed, objects = [], [], [], [], [], []
    for obj in config.objects:
        override = None if obj.material is None else table.add(config.materials[obj.material])
        first = len(triangles)
        for tri, nrm, mat in _load_object(obj.mesh, override, table, config.source):
            triangles.append(tri)
            normals.append(nrm)
            material_ids.append(np.full(len(tri), mat, np.int32))
        # a file's surfaces: its submeshes (one per material) joined where they share edges
        label, shut = surface_components(np.concatenate(triangles[first:]))
        surfaces.append((label + sum(len(c) for c in closed)).astype(np.int32))
        closed.append(shut)
        objects.append(np.full(sum(len(t) for t in triangles[first:]), len(objects), np.int32))

    return Scene(
        triangles=np.concatenate(triangles),
        corner_normals=np.concatenate(normals),
        triangle_material=np.concatenate(material_ids),
        materials=tuple(table.materials),
        triangle_surface=np.concatenate(surfaces),
        surface_closed=np.concatenate(closed),
        triangle_object=np.concatenate(objects),
        object_names=object_names(config),
    )


def scene_sky(spec):
    """The ``workers.sky.Sky`` of a config's ``[scene]`` (a ``pipeline.config.SceneSpec``)."""
    from workers.sky import overcast_sky, uniform_sky

    if spec.sky == "cie-overcast":
        return overcast_sky(spec.up, zenith=spec.zenith, horizontal=spec.horizontal, ground=spec.ground)
    return uniform_sky(spec.background)


def object_names(config: JobConfig) -> tuple[str, ...]:
    """Each ``[[objects]]`` entry's name: its ``name`` key, else its mesh file's stem, made distinct by ``#2``, ``#3``..."""
    names, seen = [], set()
    for obj in config.objects:
        base = obj.name if obj.name is not None else obj.mesh.stem
        name, n = base, 1
        while name in seen:
            n += 1
            name = f"{base}#{n}"
        seen.add(name)
        names.append(name)
    return tuple(names)


# ----------------------------------------------------------------------------
# one mesh file


def _load_object(mesh_path: Path, override: int | None, table: "_MaterialTable", source: Path):
    """Yield ``(triangles (n, 3, 3), corner normals (n, 3, 3), material index)`` per submesh."""
    submeshes = _read_submeshes(mesh_path)
    _check_finite(mesh_path, submeshes)

    # One degeneracy threshold for the whole file, from its world-space bounds.
    corners = np.concatenate([m.vertices[m.faces].reshape(-1, 3) for _, m in submeshes])
    diagonal2 = float(np.sum((corners.max(axis=0) - corners.min(axis=0)) ** 2))
    if diagonal2 == 0.0:
        raise ConfigError(f"{mesh_path}: all {len(corners)} triangle corners coincide at "
                          f"{corners[0].tolist()}: the mesh has no extent; nothing to load")
    min_area = DEGENERATE_AREA * diagonal2

    kept_any = False
    for name, mesh in submeshes:
        vertices = np.asarray(mesh.vertices, np.float64)
        faces = np.asarray(mesh.faces, np.int64)
        tri = vertices[faces]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        good = area >= min_area
        if not good.any():
            continue  # nothing left to carry its material: do not register it
        kept_any = True
        vertices, faces = _consistent_winding(vertices, faces[good], mesh_path)
        material = override if override is not None else table.add(_mesh_material(mesh_path, name, mesh, source))
        yield vertices[faces], _corner_normals(vertices, faces), material
    if not kept_any:
        raise ConfigError(f"{mesh_path}: every triangle is degenerate (zero area); nothing to load")


def _check_finite(mesh_path: Path, submeshes):
    """Refuse a vertex with a NaN or infinite coordinate, naming it: it would poison the bounds and the grid.

    The index counts the vertices of the file's submeshes in order (for a
    single-part OBJ or PLY, the file's own vertex order, from 0).
    """
    base = 0
    for name, mesh in submeshes:
        vertices = np.asarray(mesh.vertices, np.float64)
        bad = ~np.isfinite(vertices).all(axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            kind = "NaN" if np.isnan(vertices[i]).any() else "infinite"
            part = f" (submesh {name!r}, its vertex {i})" if len(submeshes) > 1 else ""
            more = f"; {int(bad.sum()) - 1} more such vertices" if bad.sum() > 1 else ""
            raise ConfigError(f"{mesh_path}: vertex {base + i} (counting from 0){part} has a {kind} coordinate "
                              f"{vertices[i].tolist()}{more}; fix or remove it")
        base += len(vertices)


def _consistent_winding(vertices, faces, mesh_path):
    """Faces re-wound so that neighbours agree, keeping the majority's orientation.

    A surface voxel traces only the hemisphere its normal points into, so a
    face wound the wrong way would be a black patch that sees nothing.  Where
    faces sharing an edge disagree, the minority is flipped, with a warning
    that names the file; a consistent mesh is returned as it is.
    """
    merged = trimesh.Trimesh(vertices, faces, process=True)
    if merged.is_winding_consistent or len(merged.faces) != len(faces):
        return vertices, faces
    before = merged.face_normals.copy()
    trimesh.repair.fix_winding(merged)
    flipped = np.einsum("ij,ij->i", merged.face_normals, before) < 0
    if flipped.sum() * 2 > len(flipped):  # fix_winding kept the minority's side: turn all over
        merged.invert()
        flipped = ~flipped
    if flipped.any():
        import warnings

        warnings.warn(f"{mesh_path}: {int(flipped.sum())} of {len(flipped)} faces were wound against their "
                      "neighbours and have been flipped", stacklevel=3)
    return np.asarray(merged.vertices, np.float64), np.asarray(merged.faces, np.int64)


def _read_submeshes(mesh_path: Path) -> list[tuple[str, trimesh.Trimesh]]:
    """The file's triangle meshes with scene-graph transforms baked in, as ``(name, mesh)``.

    trimesh's OBJ loader groups faces by ``usemtl`` (not by ``o`` / ``g``), so
    for OBJ this is one submesh per material.
    """
    try:
        # load_scene is what trimesh.load(force=None) calls first; taking the
        # Scene directly avoids load()'s "one geometry -> bare Trimesh" special
        # case.  process=False keeps vertices and faces as written (no merging,
        # no reordering).
        loaded = trimesh.load_scene(str(mesh_path), process=False)
    except Exception as err:  # trimesh raises anything from KeyError to struct.error
        raise ConfigError(f"{mesh_path}: cannot load mesh: {type(err).__name__}: {err}") from None

    submeshes = []
    # dump() copies every geometry instance moved to its node transform; a
    # mirroring transform also flips the winding so normals stay outward.
    for mesh in loaded.dump():
        if isinstance(mesh, trimesh.Trimesh) and len(mesh.faces):
            submeshes.append((str(mesh.metadata.get("node", mesh.metadata.get("name"))), mesh))
    if not submeshes:
        raise ConfigError(f"{mesh_path}: holds no triangles (empty, or only points/lines)")
    return submeshes


# ----------------------------------------------------------------------------
# materials


def _mesh_material(mesh_path: Path, node: str, mesh: trimesh.Trimesh, source: Path) -> MaterialSpec:
    """The :class:`MaterialSpec` of a submesh's own (OBJ/MTL) material."""
    material = getattr(mesh.visual, "material", None)
    kwargs = getattr(material, "kwargs", None) or {}
    # trimesh gives untextured meshes a ColorVisuals (no material) and textured
    # meshes without an MTL an anonymous SimpleMaterial without kwargs: both
    # mean "no material" here.
    if material is None or (isinstance(material, trimesh.visual.material.SimpleMaterial) and not kwargs and material.name is None):
        hint = ""
        if mesh_path.suffix.lower() == ".obj" and "usemtl" in _read_text(mesh_path):
            # trimesh drops ALL materials of an OBJ, silently, when its mtllib
            # file is missing or any MTL value fails to parse (a one-value
            # "Kd 0.5" is enough).
            hint = (
                " (the OBJ uses usemtl, but trimesh attached no MTL material: is the mtllib file next to it,"
                " and does every Kd line hold three numbers?)"
            )
        raise ConfigError(
            f"{mesh_path}: has no material{hint}; give the object a material = ... in the config {source}"
        )
    if not isinstance(material, trimesh.visual.material.SimpleMaterial):
        # glTF PBR: baseColorFactor is quantised to uint8 by trimesh and
        # emissiveFactor has no agreed unit, so neither is guessed at.
        raise ConfigError(
            f"{mesh_path}: submesh {node!r} has a {type(material).__name__} {material.name!r}; only OBJ/MTL"
            f" Kd/Ke materials are read: give the object a material = ... in the config {source}"
        )

    mtl_name = material.name if material.name is not None else node
    where = f"{mesh_path}: material {mtl_name!r}"
    if "kd" not in kwargs:
        raise ConfigError(f"{where}: has no (parseable) Kd reflectance; give it 'Kd r g b' or set material = ... in {source}")
    reflectance = _rgb(kwargs["kd"], f"{where}: Kd")
    exitance = _rgb(kwargs.get("ke", (0.0, 0.0, 0.0)), f"{where}: Ke")
    if not all(0.0 <= c < 1.0 for c in reflectance):
        raise ConfigError(f"{where}: Kd (reflectance) must be in [0, 1) per channel, got {list(reflectance)}")
    if not all(c >= 0.0 for c in exitance):
        raise ConfigError(f"{where}: Ke (exitance, W/m^2) must be >= 0 per channel, got {list(exitance)}")
    return MaterialSpec(name=f"{mesh_path.stem}:{mtl_name}", reflectance=reflectance, exitance=exitance)


def _rgb(value, where: str) -> tuple[float, float, float]:
    """Three floats from an MTL value: a float, a list of floats or of strings.

    trimesh's MTL parser stores ``Kd`` as floats (one value becomes a scalar)
    but every other key, ``Ke`` included, as the raw list of strings.
    """
    items = [value] if isinstance(value, (int, float, str)) else list(np.ravel(np.asarray(value, dtype=object)))
    try:
        floats = [float(v) for v in items]
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: must be numbers, got {value!r}") from None
    if len(floats) == 1:
        floats *= 3  # "Kd 0.5" means grey
    if len(floats) != 3 or not all(math.isfinite(v) for v in floats):
        raise ConfigError(f"{where}: must be three finite numbers r g b, got {value!r}")
    return tuple(floats)


def _read_text(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except OSError:
        return ""


class _MaterialTable:
    """Distinct materials in order of first use, deduplicated by name.

    Two different materials with one name (the same MTL name in two files
    with the same stem) get ``#2``, ``#3``, ... so that neither is lost.
    """

    def __init__(self):
        self.materials: list[MaterialSpec] = []
        self._index: dict[str, int] = {}

    def add(self, material: MaterialSpec) -> int:
        name, n = material.name, 1
        while name in self._index:
            i = self._index[name]
            if self.materials[i] == MaterialSpec(name, material.reflectance, material.exitance):
                return i
            n += 1
            name = f"{material.name}#{n}"
        if name != material.name:
            material = MaterialSpec(name, material.reflectance, material.exitance)
        self._index[name] = len(self.materials)
        self.materials.append(material)
        return self._index[name]
