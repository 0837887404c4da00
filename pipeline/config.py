"""Job configuration: frozen dataclasses loaded from a TOML file.

Every error names the file and the key (``cornell.toml: [visibility] radius:
must be > 0, got -3``) so a user can fix the config without reading code.  The
config is passed explicitly to every stage; there is no global state.

Keys (all documented in README.md, section "Configuration"):

``[[objects]]``        ``mesh`` (path, relative to the config file), ``material`` (optional)
``[materials.NAME]``   ``reflectance = [r, g, b]`` in [0, 1), ``exitance = [r, g, b]`` >= 0 W/m^2
``[scene]``            ``background = [r, g, b]`` exitance seen by lines that leave the grid
``[voxelization]``     ``resolution`` (voxels along the longest side of the scene bounds)
``[visibility]``       ``radius`` (R), ``method``, ``shard_voxels``, ``chunk_voxels``, ``pairs_per_shard``, ``chunk_entries``
``[propagation]``      ``method``, ``max_iterations``, ``tolerance``, ``normalize_weights``, ``direction_weights``, ``extrapolate``, ``anderson``
``[[cameras]]``        ``name``, ``position``, ``look_at``, ``up``, ``fov``, ``width``, ``height``
``[cluster]``          ``workers``, ``scheduler``
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import warnings
from dataclasses import dataclass, field
from pathlib import Path


class ConfigError(ValueError):
    """A config file is missing a key or holds a bad value; the message names both."""


@dataclass(frozen=True)
class ObjectSpec:
    """One mesh file of the scene.

    mesh : absolute path of a file trimesh can load (OBJ+MTL, PLY, STL, glTF/GLB).
    material : name of a ``[materials.NAME]`` table that overrides the mesh's own
        materials, or None to use the mesh's MTL ``Kd`` / ``Ke``.
    """

    mesh: Path
    material: str | None = None


@dataclass(frozen=True)
class MaterialSpec:
    """An ideal diffuse material.

    reflectance : (3,) RGB in [0, 1), the paper's rho.
    exitance : (3,) RGB >= 0 in W/m^2, the paper's E (emitted radiance is E/pi).
    """

    name: str
    reflectance: tuple[float, float, float]
    exitance: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class SceneSpec:
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class VoxelizationSpec:
    resolution: int = 64


@dataclass(frozen=True)
class VisibilitySpec:
    """How I(x, v) is computed and stored.

    method : "walk" (the paper's octree line walk, one line per voxel and
        direction; rows of one voxel) or "parallel" (families of parallel
        lines, one O(N) pass per direction pair; streams of one direction).
    shard_voxels, chunk_voxels : walk only, voxels per dask task / per zarr chunk.
    pairs_per_shard : parallel only, direction pairs per dask task; 0 picks
        about 16 M entries (64 MB before compression) per task.
    chunk_entries : parallel only, int32 entries per zarr chunk.
    """

    radius: float = 20.0
    method: str = "walk"
    shard_voxels: int = 4096
    chunk_voxels: int = 1024
    pairs_per_shard: int = 0
    chunk_entries: int = 1 << 22


@dataclass(frozen=True)
class PropagationSpec:
    method: str = "gauss-seidel"
    max_iterations: int = 200
    tolerance: float = 1e-3
    normalize_weights: bool = True
    # weight of a direction: "voronoi" (the solid angle of the directions
    # nearest to it, workers.sphere.voronoi_solid_angles) or "faces" (the
    # paper's A(v), the solid angle of its frontier faces, biased near the axes)
    direction_weights: str = "voronoi"
    extrapolate: bool = True
    # depth m of Anderson mixing (workers.accelerate.anderson_mix); 0: off.
    # When on it replaces the extrapolation.
    anderson: int = 0


@dataclass(frozen=True)
class CameraSpec:
    """A pinhole camera; ``fov`` is the vertical field of view in degrees."""

    name: str
    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    fov: float = 40.0
    width: int = 256
    height: int = 256


@dataclass(frozen=True)
class ClusterSpec:
    """workers : LocalCluster worker processes (0: one per core).
    scheduler : address of an existing dask scheduler, or None for a LocalCluster."""

    workers: int = 0
    scheduler: str | None = None


@dataclass(frozen=True)
class JobConfig:
    source: Path
    objects: tuple[ObjectSpec, ...]
    materials: dict[str, MaterialSpec] = field(default_factory=dict)
    scene: SceneSpec = SceneSpec()
    voxelization: VoxelizationSpec = VoxelizationSpec()
    visibility: VisibilitySpec = VisibilitySpec()
    propagation: PropagationSpec = PropagationSpec()
    cameras: tuple[CameraSpec, ...] = ()
    cluster: ClusterSpec = ClusterSpec()

    def replace(self, **changes) -> "JobConfig":
        return dataclasses.replace(self, **changes)


# ----------------------------------------------------------------------------
# loading

_TOP_KEYS = {"objects", "materials", "scene", "voxelization", "visibility", "propagation", "cameras", "cluster"}


class _Reader:
    """Typed access to one TOML table, with errors that name file and key."""

    def __init__(self, source: Path, where: str, table):
        if not isinstance(table, dict):
            raise ConfigError(f"{source}: {where}: must be a table, got {table!r}")
        self.source, self.where, self.table = source, where, table
        self.used: set[str] = set()

    def fail(self, key, message):
        raise ConfigError(f"{self.source}: {self.where} {key}: {message}")

    def get(self, key, default=None, required=False):
        self.used.add(key)
        if key not in self.table:
            if required:
                self.fail(key, "missing (required)")
            return default
        return self.table[key]

    def number(self, key, default=None, *, integer=False, lo=None, hi=None, lo_open=False, required=False):
        value = self.get(key, default, required)
        if value is None:
            return None
        ok_types = (int,) if integer else (int, float)
        if isinstance(value, bool) or not isinstance(value, ok_types) or (not integer and not math.isfinite(value)):
            self.fail(key, f"must be {'an integer' if integer else 'a finite number'}, got {value!r}")
        if lo is not None and (value < lo or (lo_open and value == lo)):
            self.fail(key, f"must be {'>' if lo_open else '>='} {lo}, got {value!r}")
        if hi is not None and value > hi:
            self.fail(key, f"must be <= {hi}, got {value!r}")
        return int(value) if integer else float(value)

    def vector(self, key, default=None, *, lo=None, hi_open=None, required=False):
        value = self.get(key, default, required)
        if value is None:
            return None
        if not isinstance(value, (list, tuple)) or len(value) != 3 or not all(
            isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in value
        ):
            self.fail(key, f"must be a list of three finite numbers [r, g, b] / [x, y, z], got {value!r}")
        if lo is not None and min(value) < lo:
            self.fail(key, f"every component must be >= {lo}, got {value!r}")
        if hi_open is not None and max(value) >= hi_open:
            self.fail(key, f"every component must be < {hi_open}, got {value!r}")
        return tuple(float(c) for c in value)

    def string(self, key, default=None, *, choices=None, required=False):
        value = self.get(key, default, required)
        if value is None:
            return None
        if not isinstance(value, str):
            self.fail(key, f"must be a string, got {value!r}")
        if choices is not None and value not in choices:
            self.fail(key, f"must be one of {', '.join(map(repr, choices))}, got {value!r}")
        return value

    def boolean(self, key, default):
        value = self.get(key, default)
        if not isinstance(value, bool):
            self.fail(key, f"must be true or false, got {value!r}")
        return value

    def done(self):
        unknown = sorted(set(self.table) - self.used)
        if unknown:
            self.fail(unknown[0], f"unknown key (known: {', '.join(sorted(self.used))})")


def load_config(path) -> JobConfig:
    """Read a TOML job config; mesh paths are resolved relative to the file."""
    source = Path(path).resolve()
    try:
        text = source.read_text()
    except OSError as err:
        raise ConfigError(f"{source}: cannot read config: {err.strerror}") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{source}: not valid TOML: {err}") from None
    return parse_config(raw, source)


def parse_config(raw: dict, source: Path) -> JobConfig:
    """Build a :class:`JobConfig` from a parsed TOML document."""
    source = Path(source)
    unknown = sorted(set(raw) - _TOP_KEYS)
    if unknown:
        raise ConfigError(f"{source}: unknown top-level key {unknown[0]!r} (known: {', '.join(sorted(_TOP_KEYS))})")

    materials = {}
    mats_raw = raw.get("materials", {})
    if not isinstance(mats_raw, dict):
        raise ConfigError(f"{source}: [materials]: must be a table of [materials.NAME] tables")
    for name, table in mats_raw.items():
        r = _Reader(source, f"[materials.{name}]", table)
        materials[name] = MaterialSpec(
            name=name,
            reflectance=r.vector("reflectance", required=True, lo=0.0, hi_open=1.0),
            exitance=r.vector("exitance", (0.0, 0.0, 0.0), lo=0.0),
        )
        r.done()

    objs_raw = raw.get("objects")
    if not objs_raw:
        raise ConfigError(f"{source}: [[objects]]: the scene needs at least one object with a mesh")
    if not isinstance(objs_raw, list):
        raise ConfigError(f"{source}: objects: must be an array of tables [[objects]]")
    objects = []
    for n, table in enumerate(objs_raw):
        r = _Reader(source, f"[[objects]] #{n + 1}", table)
        mesh = Path(r.string("mesh", required=True))
        mesh = mesh if mesh.is_absolute() else (source.parent / mesh)
        if not mesh.is_file():
            r.fail("mesh", f"file not found: {mesh}")
        material = r.string("material")
        if material is not None and material not in materials:
            r.fail("material", f"no [materials.{material}] table (defined: {', '.join(sorted(materials)) or 'none'})")
        r.done()
        objects.append(ObjectSpec(mesh=mesh.resolve(), material=material))
    unused = sorted(set(materials) - {o.material for o in objects})
    if unused:
        # a table no object names changes nothing: MTL materials are not overridden by name
        warnings.warn(
            f"{source}: {', '.join(f'[materials.{m}]' for m in unused)} not used: an object takes a [materials.NAME] "
            f"table only where its material key names it, and otherwise keeps its mesh's own MTL Kd / Ke",
            stacklevel=2,
        )

    r = _Reader(source, "[scene]", raw.get("scene", {}))
    scene = SceneSpec(background=r.vector("background", (0.0, 0.0, 0.0), lo=0.0))
    r.done()

    r = _Reader(source, "[voxelization]", raw.get("voxelization", {}))
    vox = VoxelizationSpec(resolution=r.number("resolution", VoxelizationSpec.resolution, integer=True, lo=4, hi=4096))
    r.done()

    r = _Reader(source, "[visibility]", raw.get("visibility", {}))
    vis = VisibilitySpec(
        radius=r.number("radius", VisibilitySpec.radius, lo=1.0, hi=200.0),
        method=r.string("method", VisibilitySpec.method, choices=("walk", "parallel")),
        shard_voxels=r.number("shard_voxels", VisibilitySpec.shard_voxels, integer=True, lo=1),
        chunk_voxels=r.number("chunk_voxels", VisibilitySpec.chunk_voxels, integer=True, lo=1),
        pairs_per_shard=r.number("pairs_per_shard", VisibilitySpec.pairs_per_shard, integer=True, lo=0),
        chunk_entries=r.number("chunk_entries", VisibilitySpec.chunk_entries, integer=True, lo=1024),
    )
    if vis.shard_voxels % vis.chunk_voxels:
        r.fail("shard_voxels", f"must be a multiple of chunk_voxels ({vis.chunk_voxels}), got {vis.shard_voxels}")
    r.done()

    r = _Reader(source, "[propagation]", raw.get("propagation", {}))
    # Gauss-Seidel updates a voxel once all its directions are gathered: that
    # needs the walk's rows; the parallel store holds one direction at a time.
    method_default = "jacobi" if vis.method == "parallel" else PropagationSpec.method
    prop = PropagationSpec(
        method=r.string("method", method_default, choices=("jacobi", "gauss-seidel")),
        max_iterations=r.number("max_iterations", PropagationSpec.max_iterations, integer=True, lo=1),
        tolerance=r.number("tolerance", PropagationSpec.tolerance, lo=0.0, lo_open=True),
        normalize_weights=r.boolean("normalize_weights", PropagationSpec.normalize_weights),
        direction_weights=r.string("direction_weights", PropagationSpec.direction_weights, choices=("voronoi", "faces")),
        extrapolate=r.boolean("extrapolate", PropagationSpec.extrapolate),
        anderson=r.number("anderson", PropagationSpec.anderson, integer=True, lo=0, hi=8),
    )
    if prop.method == "gauss-seidel" and vis.method == "parallel":
        r.fail("method", '"gauss-seidel" needs [visibility] method = "walk" (rows of one voxel); use "jacobi"')
    r.done()

    cams_raw = raw.get("cameras", [])
    if not isinstance(cams_raw, list):
        raise ConfigError(f"{source}: cameras: must be an array of tables [[cameras]]")
    cameras = []
    for n, table in enumerate(cams_raw):
        r = _Reader(source, f"[[cameras]] #{n + 1}", table)
        cam = CameraSpec(
            name=r.string("name", f"camera{n}"),
            position=r.vector("position", required=True),
            look_at=r.vector("look_at", required=True),
            up=r.vector("up", (0.0, 1.0, 0.0)),
            fov=r.number("fov", 40.0, lo=0.0, lo_open=True, hi=179.0),
            width=r.number("width", 256, integer=True, lo=1, hi=16384),
            height=r.number("height", 256, integer=True, lo=1, hi=16384),
        )
        fwd = [b - a for a, b in zip(cam.position, cam.look_at)]
        if math.hypot(*fwd) == 0.0:
            r.fail("look_at", "must differ from position")
        cross = (fwd[1] * cam.up[2] - fwd[2] * cam.up[1], fwd[2] * cam.up[0] - fwd[0] * cam.up[2], fwd[0] * cam.up[1] - fwd[1] * cam.up[0])
        if math.hypot(*cross) == 0.0:
            r.fail("up", "must not be parallel to the viewing direction")
        if any(c.name == cam.name for c in cameras):
            r.fail("name", f"duplicate camera name {cam.name!r}")
        r.done()
        cameras.append(cam)

    r = _Reader(source, "[cluster]", raw.get("cluster", {}))
    cluster = ClusterSpec(workers=r.number("workers", 0, integer=True, lo=0), scheduler=r.string("scheduler"))
    r.done()

    return JobConfig(
        source=source,
        objects=tuple(objects),
        materials=materials,
        scene=scene,
        voxelization=vox,
        visibility=vis,
        propagation=prop,
        cameras=tuple(cameras),
        cluster=cluster,
    )


def dump_config(config: JobConfig) -> str:
    """The resolved config as TOML (absolute mesh paths), written into the job directory."""

    def vec(v):
        return "[" + ", ".join(repr(float(c)) for c in v) + "]"

    out = [f"# resolved from {config.source}", ""]
    for obj in config.objects:
        out += ["[[objects]]", f"mesh = {str(obj.mesh)!r}".replace("'", '"')]
        if obj.material is not None:
            out.append(f'material = "{obj.material}"')
        out.append("")
    for name, m in config.materials.items():
        out += [f'[materials."{name}"]', f"reflectance = {vec(m.reflectance)}", f"exitance = {vec(m.exitance)}", ""]
    out += ["[scene]", f"background = {vec(config.scene.background)}", ""]
    out += ["[voxelization]", f"resolution = {config.voxelization.resolution}", ""]
    v = config.visibility
    out += [
        "[visibility]", f"radius = {v.radius!r}", f'method = "{v.method}"', f"shard_voxels = {v.shard_voxels}",
        f"chunk_voxels = {v.chunk_voxels}", f"pairs_per_shard = {v.pairs_per_shard}", f"chunk_entries = {v.chunk_entries}", "",
    ]
    p = config.propagation
    out += [
        "[propagation]",
        f'method = "{p.method}"',
        f"max_iterations = {p.max_iterations}",
        f"tolerance = {p.tolerance!r}",
        f"normalize_weights = {'true' if p.normalize_weights else 'false'}",
        f'direction_weights = "{p.direction_weights}"',
        f"extrapolate = {'true' if p.extrapolate else 'false'}",
        f"anderson = {p.anderson}",
        "",
    ]
    for c in config.cameras:
        out += [
            "[[cameras]]",
            f'name = "{c.name}"',
            f"position = {vec(c.position)}",
            f"look_at = {vec(c.look_at)}",
            f"up = {vec(c.up)}",
            f"fov = {c.fov!r}",
            f"width = {c.width}",
            f"height = {c.height}",
            "",
        ]
    out += ["[cluster]", f"workers = {config.cluster.workers}"]
    if config.cluster.scheduler:
        out.append(f'scheduler = "{config.cluster.scheduler}"')
    return "\n".join(out) + "\n"
