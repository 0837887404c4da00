"""Job configuration: frozen dataclasses loaded from a TOML file.

Every error names the file and the key (``cornell.toml: [visibility] radius:
must be >= 1.0, got 0``) so a user can fix the config without reading code.
The config is passed explicitly to every stage; there is no global state.

Every key is declared once, in :data:`KEYS` (section, key, kind, default,
bounds, meaning).  The parser reads its defaults and bounds there and refuses
any key not declared, and ``python -m pipeline.doctables`` prints the same
table into docs/configuration.md, so the documentation cannot drift from the
parser.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import unicodedata
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from pipeline import tomlwrite
from pipeline.errors import UserError


class ConfigError(UserError, ValueError):
    """A config file is missing a key or holds a bad value; the message names both."""


@dataclass(frozen=True)
class ObjectSpec:
    """One mesh file of the scene.

    mesh : absolute path of a file trimesh can load (OBJ+MTL, PLY, STL, glTF/GLB).
    material : name of a ``[materials.NAME]`` table that overrides the mesh's own
        materials, or None to use the mesh's MTL ``Kd`` / ``Ke``.
    name : what the result tables call it (``surfaces.csv``, the view factors),
        or None for the mesh file's stem.
    """

    mesh: Path
    material: str | None = None
    name: str | None = None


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
    """What a line that leaves the grid sees (``workers.sky``).

    sky : ``"uniform"`` (the ``background`` exitance in every direction) or ``"cie-overcast"`` (the
    CIE standard overcast sky above the horizon, a ground below); zenith : (3,) the overcast sky's
    zenith radiance W/(m^2 sr), or horizontal : (3,) the horizontal irradiance W/m^2 it gives an
    unobstructed plane (exactly one of them); ground : the ground's reflectance; up : the world's up.
    """

    background: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sky: str = "uniform"
    zenith: tuple[float, float, float] | None = None
    horizontal: tuple[float, float, float] | None = None
    ground: float = 0.2
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)


@dataclass(frozen=True)
class VoxelizationSpec:
    resolution: int = 64
    elements: bool = False


@dataclass(frozen=True)
class VisibilitySpec:
    """How I(x, v) is computed and stored.

    method : "walk" (the paper's octree line walk, one line per voxel and
        direction; rows of one voxel) or "parallel" (families of parallel
        lines, one O(N) pass per direction pair; streams of one direction).
    shard_voxels, chunk_voxels : walk only, voxels per dask task / per zarr
        chunk; shard_voxels 0 picks at most 4096, fewer in a small job
        (``pipeline.shards.shard_voxels``).
    pairs_per_shard : parallel only, direction pairs per dask task; 0 picks
        about 2**25 entries (32 M, 128 MB of int32 before compression) per
        task, fewer in a small job (``pipeline.shards.pairs_per_shard``).
    chunk_entries : parallel only, int32 entries per zarr chunk.
    """

    radius: float = 20.0
    method: str = "walk"
    shard_voxels: int = 0
    chunk_voxels: int = 1024
    pairs_per_shard: int = 0
    chunk_entries: int = 1 << 22


@dataclass(frozen=True)
class PropagationSpec:
    """How the sweeps relax B = E + rho * sum_v B(I(x, v)) cos A(v).

    direction_weights : "voronoi" (the solid angle of the directions nearest
        to v, ``workers.sphere.voronoi_solid_angles``) or "faces" (the
        paper's A(v), the solid angle of v's frontier faces).
    anderson : depth m of Anderson mixing (``workers.accelerate``); 0 is off.
        When on it replaces the extrapolation.
    direct : "lines" (the emitters' light arrives along the visibility lines, as all light does) or
        "sampled" (each element takes it from points drawn on the emitters, ``workers.direct``;
        the lines then carry only the reflected light).
    direct_samples : with "sampled", the fewest points an element draws on the emitters, and the most
        strata they are grouped into (``workers.direct``).
    """

    method: str = "gauss-seidel"
    max_iterations: int = 200
    tolerance: float = 1e-3
    normalize_weights: bool = True
    direction_weights: str = "voronoi"
    extrapolate: bool = True
    anderson: int = 0
    direct: str = "lines"
    direct_samples: int = 256


@dataclass(frozen=True)
class CameraSpec:
    """A pinhole camera; ``fov`` is the vertical field of view in degrees; ``exposure`` the PNG's linear
    multiplier of the radiance, or None for one picked from the image."""

    name: str
    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    fov: float = 40.0
    width: int = 256
    height: int = 256
    exposure: float | None = None


@dataclass(frozen=True)
class SensorSpec:
    """A set of sensor points: a grid on a plane, or a file of points (``pipeline.stages.sensors``).

    name : stem of its files ``sensors/NAME.csv`` and ``.npz``
    points : a file of ``x y z dx dy dz`` lines (Radiance's rtrace input), or None for a grid
    axis : the grid's plane is perpendicular to this axis, its sensors face ``+axis`` (``"-z"``: down)
    height : the plane's coordinate along the axis, world units
    spacing : between grid points, world units; margin : kept from the scene's bounds, world units
    rays : rays each point gathers along
    """

    name: str
    points: Path | None = None
    axis: str = "z"
    height: float | None = None
    spacing: float | None = None
    margin: float = 0.0
    rays: int = 4096


@dataclass(frozen=True)
class ClusterSpec:
    """workers : LocalCluster worker processes (0: one per core).
    scheduler : address of an existing dask scheduler, or None for a LocalCluster.
    connect_timeout : seconds to reach the scheduler before the job fails.
    worker_wait : seconds a job waits with no worker connected before it fails.
    tls_ca_file, tls_cert, tls_key : absolute paths of the TLS CA bundle, client
        certificate and key for a ``tls://`` scheduler, or None."""

    workers: int = 0
    scheduler: str | None = None
    connect_timeout: float = 5.0
    worker_wait: float = 60.0
    tls_ca_file: Path | None = None
    tls_cert: Path | None = None
    tls_key: Path | None = None


@dataclass(frozen=True)
class MaterialChange:
    """A scenario's change to one material of the scene, by its name (a ``[materials.NAME]`` table's, or
    ``meshstem:mtlname`` for a mesh's own); None keeps the job's value.

    reflectance : (3,) RGB in [0, 1) or None; exitance : (3,) RGB >= 0 W/m^2 or None.
    """

    name: str
    reflectance: tuple[float, float, float] | None = None
    exitance: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class ScenarioSpec:
    """A lighting scenario (``pipeline.scenarios``): the job's scene solved again on its visibility store
    with other materials, lights or sky, into ``JOBDIR/scenarios/NAME/``.

    name : the folder's name, a plain file stem; materials : the changed materials;
    scene : a whole ``[scene]`` (sky, background) in place of the job's, or None to keep it.
    """

    name: str
    materials: tuple[MaterialChange, ...] = ()
    scene: SceneSpec | None = None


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
    sensors: tuple[SensorSpec, ...] = ()
    scenarios: tuple[ScenarioSpec, ...] = ()

    def replace(self, **changes) -> "JobConfig":
        return dataclasses.replace(self, **changes)


# ----------------------------------------------------------------------------
# the keys

REQUIRED = type("Required", (), {"__repr__": lambda self: "REQUIRED"})()
"""Default of a key that must be given."""


@dataclass(frozen=True)
class Key:
    """One config key: where it lives, what it holds, its default and bounds.

    section : the TOML table as a user writes it: ``"[visibility]"``,
        ``"[[objects]]"`` (an array of tables), ``"[materials.NAME]"``.
    kind : "integer", "number" (a finite float), "vector" (three finite
        numbers), "string", "boolean" or "path" (a string, relative to the
        config file).
    default : the value when the key is absent; :data:`REQUIRED` if it must
        be given; None for "not set".
    lo, hi : bounds (every component, for a vector); ``lo_open`` / ``hi_open``
        make them strict.
    choices : the allowed strings.
    shown : the default as the documentation prints it, where it is not one
        value (it depends on another key).
    meaning : one sentence for the documentation.
    """

    section: str
    key: str
    kind: str
    default: object
    meaning: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple[str, ...] | None = None
    shown: str | None = None


_V, _P, _C = VisibilitySpec, PropagationSpec, CameraSpec

KEYS_SCENE: tuple[Key, ...] = (
    Key("[scene]", "background", "vector", SceneSpec.background,
        "exitance in W/m^2 seen by the lines that leave the grid (an open sky)", lo=0.0),
    Key("[scene]", "sky", "string", SceneSpec.sky,
        "`uniform`: the background in every direction; `cie-overcast`: the CIE standard overcast sky "
        "(radiance L_z (1 + 2 sin γ) / 3 at altitude γ) above the horizon and a ground below it "
        "(docs/outputs.md)", choices=("uniform", "cie-overcast")),
    Key("[scene]", "zenith", "vector", None,
        "the overcast sky's zenith radiance L_z, RGB W/(m² sr); or give `horizontal`", lo=0.0),
    Key("[scene]", "horizontal", "vector", None,
        "the overcast sky's horizontal irradiance E_h = 7π/9 L_z on an unobstructed plane, RGB W/m²; "
        "or give `zenith`", lo=0.0),
    Key("[scene]", "ground", "number", SceneSpec.ground,
        "the ground's reflectance below the horizon of an overcast sky: it shows ground × E_h", lo=0.0, hi=1.0),
    Key("[scene]", "up", "vector", SceneSpec.up, "the world's up, for the sky's altitude; not zero"),
)
"""The keys of ``[scene]``, which ``[scenarios.scene]`` repeats."""

KEYS: tuple[Key, ...] = (
    Key("[[objects]]", "mesh", "path", REQUIRED,
        "a mesh file trimesh loads: OBJ (+MTL), PLY, STL, glTF/GLB, relative to the config file; "
        "the scene needs at least one object"),
    Key("[[objects]]", "material", "string", None,
        "name of a `[materials.NAME]` table that overrides the mesh's own materials; without it the "
        "MTL's `Kd` gives the reflectance and `Ke` the exitance (meshes without an MTL need it)"),
    Key("[[objects]]", "name", "string", None,
        "what the result tables (`surfaces.csv`, the view factors) call the object; without it the mesh "
        "file's stem, with `#2`, `#3`... where two objects would share one"),
    Key("[materials.NAME]", "reflectance", "vector", REQUIRED,
        "RGB reflectance, the paper's rho; a table applies only to the objects whose `material` names it, "
        "and a table no object names is reported with a warning",
        lo=0.0, hi=1.0, hi_open=True),
    Key("[materials.NAME]", "exitance", "vector", MaterialSpec.exitance,
        "RGB exitance E in W/m^2, the paper's E (emitted radiance is E/pi)", lo=0.0),
    *KEYS_SCENE,
    Key("[voxelization]", "resolution", "integer", VoxelizationSpec.resolution,
        "voxels along the longest side of the scene bounds: the voxel size is h = longest side / resolution",
        lo=4, hi=4096),
    Key("[voxelization]", "elements", "boolean", VoxelizationSpec.elements,
        "surface elements (walk only): each side of each distinct surface in a voxel is its own element, "
        "so closed rooms are tight under a sky, thin walls and contacts keep their sides apart and an open "
        "sheet has two sides (docs/method.md)"),
    Key("[visibility]", "radius", "number", _V.radius,
        "R, the radius in voxels of the discrete sphere of directions", lo=1.0, hi=200.0),
    Key("[visibility]", "method", "string", _V.method,
        '"walk": the paper\'s octree line walk, one line per voxel and direction; "parallel": families '
        "of parallel discrete lines, one O(N) pass per direction pair", choices=("walk", "parallel")),
    Key("[visibility]", "shard_voxels", "integer", _V.shard_voxels,
        "walk: voxels per dask task, a multiple of `chunk_voxels`; 0 picks at most 4096, and in a small job "
        "fewer, so that every worker gets 4 tasks", lo=0),
    Key("[visibility]", "chunk_voxels", "integer", _V.chunk_voxels,
        "walk: rows per zarr chunk of `visibility/hits`", lo=1),
    Key("[visibility]", "pairs_per_shard", "integer", _V.pairs_per_shard,
        "parallel: direction pairs per dask task; 0 picks about 2**25 entries (128 MB of int32) per task, and "
        "in a small job fewer, so that every worker gets 4 tasks", lo=0),
    Key("[visibility]", "chunk_entries", "integer", _V.chunk_entries,
        "parallel: int32 entries per zarr chunk of `visibility/lines`", lo=1024),
    Key("[propagation]", "method", "string", _P.method,
        '"gauss-seidel" (in place) or "jacobi"; parallel lines allow only "jacobi", their default',
        choices=("jacobi", "gauss-seidel"), shown='"gauss-seidel" (walk), "jacobi" (parallel)'),
    Key("[propagation]", "max_iterations", "integer", _P.max_iterations, "the most sweeps", lo=1),
    Key("[propagation]", "tolerance", "number", _P.tolerance,
        "stop once the bound on the remaining error of B, change * q / (1 - q), relative to max |B - E|, "
        "falls below this", lo=0.0, lo_open=True),
    Key("[propagation]", "normalize_weights", "boolean", _P.normalize_weights,
        "divide each voxel's weights cos * A(v) by their sum; false gives the paper's raw weights"),
    Key("[propagation]", "direction_weights", "string", _P.direction_weights,
        '"voronoi": A(v) is the solid angle of v\'s spherical Voronoi cell; "faces": the paper\'s A(v), '
        "the solid angle of v's frontier faces", choices=("voronoi", "faces")),
    Key("[propagation]", "extrapolate", "boolean", _P.extrapolate,
        "every other sweep, step ahead along the last change by a step that stays below the fixed point"),
    Key("[propagation]", "anderson", "integer", _P.anderson,
        "depth m of Anderson mixing of the last m + 1 sweeps, in place of the extrapolation; 0 is off",
        lo=0, hi=8),
    Key("[propagation]", "direct", "string", _P.direct,
        '"lines": the emitters\' light arrives along the visibility lines, like all light; "sampled": every '
        "element takes it from points drawn on the emitters' surface through the sensors' visibility rule, "
        "without the direction set's pattern, and the lines carry only the reflected light (docs/method.md)",
        choices=("lines", "sampled")),
    Key("[propagation]", "direct_samples", "integer", _P.direct_samples,
        'with direct = "sampled": the fewest points each element draws on the emitters, which are grouped into '
        "at most this many strata of a power-of-two side; ceil(samples / strata) points in each, more in those "
        "nearer than four times their size", lo=1, hi=4096),
    Key("[[cameras]]", "name", "string", "camera0",
        "stem of the camera's images `images/NAME.exr` and `.png`: a plain file stem (see File names below)",
        shown='"camera0", "camera1", ...'),
    Key("[[cameras]]", "position", "vector", REQUIRED, "world coordinates of the pinhole"),
    Key("[[cameras]]", "look_at", "vector", REQUIRED, "world point the camera looks at; not its position"),
    Key("[[cameras]]", "up", "vector", _C.up, "world up; not parallel to the viewing direction"),
    Key("[[cameras]]", "fov", "number", _C.fov, "vertical field of view in degrees", lo=0.0, lo_open=True, hi=179.0),
    Key("[[cameras]]", "width", "integer", _C.width, "image width in pixels", lo=1, hi=16384),
    Key("[[cameras]]", "height", "integer", _C.height, "image height in pixels", lo=1, hi=16384),
    Key("[[cameras]]", "exposure", "number", _C.exposure,
        "the PNG's linear multiplier of the radiance (W/(m² sr)), fixed so that runs compare; without it one "
        "is picked from the image (its 99th percentile of luminance at 0.9); the EXR is never scaled",
        lo=0.0, lo_open=True),
    Key("[[sensors]]", "name", "string", "sensors0",
        "stem of the sensor set's files `sensors/NAME.csv` and `.npz`: a plain file stem", shown='"sensors0", ...'),
    Key("[[sensors]]", "points", "path", None,
        "a file of sensor points, one `x y z dx dy dz` per line (position, the way it faces; Radiance's "
        "rtrace input), relative to the config file; without it the set is a grid (`height`, `spacing`)"),
    Key("[[sensors]]", "axis", "string", SensorSpec.axis,
        "a grid's plane is perpendicular to this axis and its sensors face along it; `-z` faces down",
        choices=("x", "y", "z", "-x", "-y", "-z")),
    Key("[[sensors]]", "height", "number", None, "a grid's plane: its coordinate along `axis`, world units"),
    Key("[[sensors]]", "spacing", "number", None, "a grid's pitch, world units", lo=0.0, lo_open=True),
    Key("[[sensors]]", "margin", "number", SensorSpec.margin,
        "a grid keeps this far inside the scene's bounds on its plane, world units", lo=0.0),
    Key("[[sensors]]", "rays", "integer", SensorSpec.rays,
        "rays each sensor gathers along (cosine-distributed over its hemisphere)", lo=16, hi=1 << 20),
    Key("[[scenarios]]", "name", "string", REQUIRED,
        "the scenario's folder `scenarios/NAME/`, where its results go: a plain file stem; a scenario is "
        "the job's scene solved again on its visibility store, with the materials of its "
        "`[scenarios.materials.NAME]` tables and the sky of its `[scenarios.scene]` (docs/outputs.md)"),
    Key("[scenarios.materials.NAME]", "reflectance", "vector", None,
        "the material's reflectance in this scenario; unset keeps the job's. NAME is a `[materials.NAME]` "
        "table's or a mesh's own `meshstem:mtlname`", lo=0.0, hi=1.0, hi_open=True),
    Key("[scenarios.materials.NAME]", "exitance", "vector", None,
        "the material's exitance in this scenario, W/m^2; unset keeps the job's. Only a material that emits "
        "in the job may (its surfaces were voxelized as a light's): to try a light off, give it its "
        "exitance in `[materials]` and `[0, 0, 0]` here", lo=0.0),
    *(dataclasses.replace(k, section="[scenarios.scene]", meaning=k.meaning + " (a `[scenarios.scene]` "
      "table replaces `[scene]` as a whole: a key it leaves out takes its default, not the job's)")
      for k in KEYS_SCENE),
    Key("[cluster]", "workers", "integer", ClusterSpec.workers,
        "LocalCluster worker processes; 0 is one per core", lo=0),
    Key("[cluster]", "scheduler", "string", ClusterSpec.scheduler,
        "address of an existing dask scheduler; unset starts a LocalCluster"),
    Key("[cluster]", "connect_timeout", "number", ClusterSpec.connect_timeout,
        "seconds to reach the scheduler (before voxelizing) before the job fails, naming the address",
        lo=0.0, lo_open=True),
    Key("[cluster]", "worker_wait", "number", ClusterSpec.worker_wait,
        "seconds the job waits while no worker is connected (none yet, or all gone) before it fails; "
        "it warns at once", lo=0.0),
    Key("[cluster]", "tls_ca_file", "path", ClusterSpec.tls_ca_file,
        "CA bundle (PEM) that signs the scheduler's certificate, for a `tls://` scheduler"),
    Key("[cluster]", "tls_cert", "path", ClusterSpec.tls_cert,
        "client certificate (PEM) for a `tls://` scheduler; may hold the key too"),
    Key("[cluster]", "tls_key", "path", ClusterSpec.tls_key,
        "client private key (PEM) for a `tls://` scheduler, when not in `tls_cert`"),
)

_KEY = {(k.section, k.key): k for k in KEYS}


# ----------------------------------------------------------------------------
# names that become files

STEM_MAX_CHARS = 100
"""The longest file stem in characters (and :data:`STEM_MAX_BYTES` in UTF-8)."""
STEM_MAX_BYTES = 200
"""A stem's UTF-8 bytes at most: file names stop at 255 bytes, and the writers add ``.exr`` and a temporary suffix."""
STEM_PUNCTUATION = "_-.+ "
"""The characters a file stem may hold besides letters and digits."""
_RESERVED_STEMS = {"CON", "PRN", "AUX", "NUL", *(f"COM{i}" for i in range(1, 10)), *(f"LPT{i}" for i in range(1, 10))}


def file_stem_problem(name: str) -> str | None:
    """Why ``name`` is not a plain file stem, in a phrase; None if it is one.

    A plain file stem names a file in the folder it is written to and no
    other: 1 to :data:`STEM_MAX_CHARS` characters (at most
    :data:`STEM_MAX_BYTES` bytes of UTF-8), each a letter or digit of any
    script (``str.isalnum``) or one of ``_ - . +`` and space; not starting
    with ``.``, ``-`` or a space, not ending with ``.`` or a space, no
    ``..``, and not a name Windows reserves for a device (``CON``, ``NUL``,
    ``COM1`` ...).  So no path separator, no NUL or other control character,
    nothing hidden and nothing that climbs out of the folder.
    """
    shown = repr(name)
    if not isinstance(name, str):
        return f"must be a string, got {shown}"
    if not name:
        return "must not be empty"
    if len(name) > STEM_MAX_CHARS or len(name.encode("utf-8", "surrogatepass")) > STEM_MAX_BYTES:
        return f"must be at most {STEM_MAX_CHARS} characters and {STEM_MAX_BYTES} bytes of UTF-8, got {len(name)} characters"
    bad = next((ch for ch in name if not (ch.isalnum() or ch in STEM_PUNCTUATION)), None)
    if bad is not None:
        return (f"must be a plain file stem (letters, digits, '_', '-', '.', '+', space): {bad!r} is not allowed, "
                f"got {shown}")
    if name[0] in ".- ":
        return f"must not start with {name[0]!r} (a hidden file or an option), got {shown}"
    if name[-1] in ". ":
        return f"must not end with {name[-1]!r}, got {shown}"
    if ".." in name:
        return f"must not hold '..', got {shown}"
    if name.split(".")[0].rstrip(" ").upper() in _RESERVED_STEMS:
        return f"must not be a device name that Windows reserves, got {shown}"
    return None


def _same_file_name(a: str, b: str) -> bool:
    # case-insensitive and normalizing file systems (macOS, Windows) see these as one file
    def norm(s):
        return unicodedata.normalize("NFC", s).casefold()

    return norm(a) == norm(b)


_DECLARED = object()  # Reader.read: take the declared default


def _top_name(section: str) -> str:
    """``"[[objects]]"`` -> ``"objects"``, ``"[materials.NAME]"`` -> ``"materials"``."""
    return section.strip("[]").split(".")[0]


_TOP_KEYS = {_top_name(k.section) for k in KEYS}


# ----------------------------------------------------------------------------
# loading


class _Reader:
    """Typed access to one TOML table, with errors that name file and key.

    ``section`` is the table's name in :data:`KEYS`; ``where`` names it in
    errors (``"[[cameras]] #2"``, ``"[materials.grey]"``).
    """

    def __init__(self, source: Path, section: str, table, where: str | None = None, tables=()):
        where = where or section
        if not isinstance(table, dict):
            raise ConfigError(f"{source}: {where}: must be a table, got {table!r}")
        self.source, self.section, self.where, self.table = source, section, where, table
        # ``tables``: the sub-tables the caller reads itself, named among the known keys
        self.known = sorted([k.key for k in KEYS if k.section == section] + list(tables))

    def fail(self, key, message):
        # the key as TOML writes it: a crafted key (a newline, a quote) stays one line
        raise ConfigError(f"{self.source}: {self.where} {tomlwrite.key(key)}: {message}")

    def existing_file(self, key, value):
        """``value`` (a path, relative to the config file) as an absolute path to a file; fail naming ``key``."""
        path = Path(value)
        path = path if path.is_absolute() else self.source.parent / path
        if not path.is_file():
            self.fail(key, f"file not found: {path}")
        return path.resolve()

    def file_stem_name(self, key, name, taken, what):
        """Fail naming ``key`` unless ``name`` is a plain file stem, distinct without case from ``taken``."""
        problem = file_stem_problem(name)
        if problem:
            self.fail(key, problem)
        if any(_same_file_name(t, name) for t in taken):
            self.fail(key, f"duplicate {what} name {name!r} (names are file names, told apart without case)")

    def read(self, key, default=_DECLARED):
        """The value of a declared key, checked against its kind and bounds.

        ``default`` overrides the declared default where it depends on
        another key (the propagation method, a camera's name).
        """
        spec = _KEY[(self.section, key)]
        if default is _DECLARED:
            default = spec.default
        required = default is REQUIRED
        default = None if required else default
        if spec.kind in ("integer", "number"):
            return self._number(key, default, integer=spec.kind == "integer", lo=spec.lo, hi=spec.hi,
                                lo_open=spec.lo_open, required=required)
        if spec.kind == "vector":
            return self._vector(key, default, lo=spec.lo, hi_open=spec.hi if spec.hi_open else None,
                                required=required)
        if spec.kind in ("string", "path"):
            return self._string(key, default, choices=spec.choices, required=required)
        return self._boolean(key, default)

    def _get(self, key, default=None, required=False):
        if key not in self.table:
            if required:
                self.fail(key, "missing (required)")
            return default
        return self.table[key]

    def _number(self, key, default=None, *, integer=False, lo=None, hi=None, lo_open=False, required=False):
        value = self._get(key, default, required)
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

    def _vector(self, key, default=None, *, lo=None, hi_open=None, required=False):
        value = self._get(key, default, required)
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

    def _string(self, key, default=None, *, choices=None, required=False):
        value = self._get(key, default, required)
        if value is None:
            return None
        if not isinstance(value, str):
            self.fail(key, f"must be a string, got {value!r}")
        if choices is not None and value not in choices:
            self.fail(key, f"must be one of {', '.join(map(repr, choices))}, got {value!r}")
        return value

    def _boolean(self, key, default):
        value = self._get(key, default)
        if not isinstance(value, bool):
            self.fail(key, f"must be true or false, got {value!r}")
        return value

    def done(self):
        unknown = sorted(set(self.table) - set(self.known))
        if unknown:
            self.fail(unknown[0], f"unknown key (known: {', '.join(self.known)})")


def load_config(path) -> JobConfig:
    """Read a TOML job config; mesh paths are resolved relative to the file."""
    source = Path(path).resolve()
    try:
        text = source.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"{source}: cannot read config: {err.strerror}") from None
    except UnicodeDecodeError as err:
        raise ConfigError(f"{source}: not UTF-8 text (byte {err.start} is {err.object[err.start]:#04x}); "
                          "save the config as UTF-8") from None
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
        r = _Reader(source, "[materials.NAME]", table, where=f"[materials.{tomlwrite.key(name)}]")
        materials[name] = MaterialSpec(name=name, reflectance=r.read("reflectance"), exitance=r.read("exitance"))
        r.done()

    objs_raw = raw.get("objects")
    if not objs_raw:
        raise ConfigError(f"{source}: [[objects]]: the scene needs at least one object with a mesh")
    if not isinstance(objs_raw, list):
        raise ConfigError(f"{source}: objects: must be an array of tables [[objects]]")
    objects = []
    for n, table in enumerate(objs_raw):
        r = _Reader(source, "[[objects]]", table, where=f"[[objects]] #{n + 1}")
        mesh = r.existing_file("mesh", r.read("mesh"))
        material = r.read("material")
        if material is not None and material not in materials:
            r.fail("material", f"no [materials.{tomlwrite.key(material)}] table "
                               f"(defined: {', '.join(map(tomlwrite.key, sorted(materials))) or 'none'})")
        name = r.read("name")
        if name is not None and not str(name).strip():
            r.fail("name", "must not be empty")
        r.done()
        objects.append(ObjectSpec(mesh=mesh, material=material, name=name))
    unused = sorted(set(materials) - {o.material for o in objects})
    if unused:
        # a table no object names changes nothing: MTL materials are not overridden by name
        warnings.warn(
            f"{source}: {', '.join(f'[materials.{tomlwrite.key(m)}]' for m in unused)} not used: an object takes a [materials.NAME] "
            f"table only where its material key names it, and otherwise keeps its mesh's own MTL Kd / Ke",
            stacklevel=2,
        )

    scene = _scene(_Reader(source, "[scene]", raw.get("scene", {})))

    r = _Reader(source, "[voxelization]", raw.get("voxelization", {}))
    vox = VoxelizationSpec(resolution=r.read("resolution"), elements=r.read("elements"))
    r.done()

    r = _Reader(source, "[visibility]", raw.get("visibility", {}))
    vis = VisibilitySpec(
        radius=r.read("radius"),
        method=r.read("method"),
        shard_voxels=r.read("shard_voxels"),
        chunk_voxels=r.read("chunk_voxels"),
        pairs_per_shard=r.read("pairs_per_shard"),
        chunk_entries=r.read("chunk_entries"),
    )
    if vis.shard_voxels % vis.chunk_voxels:
        r.fail("shard_voxels", f"must be a multiple of chunk_voxels ({vis.chunk_voxels}), got {vis.shard_voxels}")
    if vox.elements and vis.method != "walk":
        raise ConfigError(f'{source}: [voxelization] elements = true needs [visibility] method = "walk" '
                          f'(the parallel lines hold one element a voxel), got "{vis.method}"')
    r.done()

    r = _Reader(source, "[propagation]", raw.get("propagation", {}))
    # Gauss-Seidel updates a voxel once all its directions are gathered: that
    # needs the walk's rows; the parallel store holds one direction at a time.
    method_default = "jacobi" if vis.method == "parallel" else PropagationSpec.method
    prop = PropagationSpec(
        method=r.read("method", method_default),
        max_iterations=r.read("max_iterations"),
        tolerance=r.read("tolerance"),
        normalize_weights=r.read("normalize_weights"),
        direction_weights=r.read("direction_weights"),
        extrapolate=r.read("extrapolate"),
        anderson=r.read("anderson"),
        direct=r.read("direct"),
        direct_samples=r.read("direct_samples"),
    )
    if prop.method == "gauss-seidel" and vis.method == "parallel":
        r.fail("method", '"gauss-seidel" needs [visibility] method = "walk" (rows of one voxel); use "jacobi"')
    r.done()

    cams_raw = raw.get("cameras", [])
    if not isinstance(cams_raw, list):
        raise ConfigError(f"{source}: cameras: must be an array of tables [[cameras]]")
    cameras = []
    for n, table in enumerate(cams_raw):
        r = _Reader(source, "[[cameras]]", table, where=f"[[cameras]] #{n + 1}")
        cam = CameraSpec(
            name=r.read("name", f"camera{n}"),
            position=r.read("position"),
            look_at=r.read("look_at"),
            up=r.read("up"),
            fov=r.read("fov"),
            width=r.read("width"),
            height=r.read("height"),
            exposure=r.read("exposure"),
        )
        fwd = [b - a for a, b in zip(cam.position, cam.look_at)]
        if math.hypot(*fwd) == 0.0:
            r.fail("look_at", "must differ from position")
        cross = (fwd[1] * cam.up[2] - fwd[2] * cam.up[1], fwd[2] * cam.up[0] - fwd[0] * cam.up[2], fwd[0] * cam.up[1] - fwd[1] * cam.up[0])
        if math.hypot(*cross) == 0.0:
            r.fail("up", "must not be parallel to the viewing direction")
        r.file_stem_name("name", cam.name, [c.name for c in cameras], "camera")
        r.done()
        cameras.append(cam)

    sens_raw = raw.get("sensors", [])
    if not isinstance(sens_raw, list):
        raise ConfigError(f"{source}: sensors: must be an array of tables [[sensors]]")
    sensors = []
    for n, table in enumerate(sens_raw):
        r = _Reader(source, "[[sensors]]", table, where=f"[[sensors]] #{n + 1}")
        points = r.read("points")
        points = None if points is None else r.existing_file("points", points)
        sensor = SensorSpec(name=r.read("name", f"sensors{n}"), points=points, axis=r.read("axis"),
                            height=r.read("height"), spacing=r.read("spacing"), margin=r.read("margin"),
                            rays=r.read("rays"))
        if points is None and (sensor.height is None or sensor.spacing is None):
            r.fail("height" if sensor.height is None else "spacing",
                   "a grid of sensors needs both height and spacing (or give a points file)")
        if points is not None and (sensor.height is not None or sensor.spacing is not None):
            r.fail("points", "a points file and a grid (height, spacing) exclude each other")
        r.file_stem_name("name", sensor.name, [x.name for x in sensors], "sensor set")
        r.done()
        sensors.append(sensor)

    scenarios = _scenarios(source, raw.get("scenarios", []), materials)

    r = _Reader(source, "[cluster]", raw.get("cluster", {}))
    tls = {}
    for key in ("tls_ca_file", "tls_cert", "tls_key"):
        value = r.read(key)
        tls[key] = None if value is None else r.existing_file(key, value)
    cluster = ClusterSpec(workers=r.read("workers"), scheduler=r.read("scheduler"),
                          connect_timeout=r.read("connect_timeout"), worker_wait=r.read("worker_wait"), **tls)
    r.done()

    return JobConfig(
        source=source,
        objects=tuple(objects),
        sensors=tuple(sensors),
        materials=materials,
        scene=scene,
        voxelization=vox,
        visibility=vis,
        propagation=prop,
        cameras=tuple(cameras),
        cluster=cluster,
        scenarios=scenarios,
    )


def _scene(r: "_Reader") -> SceneSpec:
    """A ``[scene]`` table (or a scenario's ``[scenarios.scene]``), checked."""
    scene = SceneSpec(background=r.read("background"), sky=r.read("sky"), zenith=r.read("zenith"),
                      horizontal=r.read("horizontal"), ground=r.read("ground"), up=r.read("up"))
    if math.hypot(*scene.up) == 0.0:
        r.fail("up", "must not be zero")
    if scene.sky == "cie-overcast":
        if (scene.zenith is None) == (scene.horizontal is None):
            r.fail("zenith", "an overcast sky needs exactly one of zenith and horizontal")
        if any(scene.background):
            r.fail("background", "an overcast sky replaces the background: leave it out")
    elif scene.zenith is not None or scene.horizontal is not None:
        r.fail("zenith" if scene.zenith is not None else "horizontal", 'only for sky = "cie-overcast"')
    r.done()
    return scene


def _scenarios(source: Path, raw, materials: dict) -> tuple[ScenarioSpec, ...]:
    """The ``[[scenarios]]`` tables, checked as far as the config alone allows (names of a mesh's own
    materials are checked against the scene by ``pipeline.scenarios.check_scenarios``)."""
    if not isinstance(raw, list):
        raise ConfigError(f"{source}: scenarios: must be an array of tables [[scenarios]]")
    out = []
    for n, table in enumerate(raw):
        where = f"[[scenarios]] #{n + 1}"
        if not isinstance(table, dict):
            raise ConfigError(f"{source}: {where}: must be a table, got {table!r}")
        r = _Reader(source, "[[scenarios]]", {k: v for k, v in table.items() if k not in ("materials", "scene")},
                    where=where, tables=("materials", "scene"))
        name = r.read("name")
        r.file_stem_name("name", name, [x.name for x in out], "scenario")
        r.done()
        changes = []
        mats = table.get("materials", {})
        if not isinstance(mats, dict):
            raise ConfigError(f"{source}: {where} materials: must be a table of [scenarios.materials.NAME] tables")
        for mat, t in mats.items():
            m = _Reader(source, "[scenarios.materials.NAME]", t,
                        where=f"{where} [scenarios.materials.{tomlwrite.key(mat)}]")
            change = MaterialChange(mat, reflectance=m.read("reflectance"), exitance=m.read("exitance"))
            if change.reflectance is None and change.exitance is None:
                m.fail("reflectance", "give reflectance or exitance (or both): a table that changes nothing")
            base = materials.get(mat)
            if base is not None and change.exitance is not None and any(change.exitance) and not any(base.exitance):
                m.fail("exitance", f"[materials.{tomlwrite.key(mat)}] emits nothing in the job, so its surfaces were "
                                   "not voxelized as a light's; give it its exitance there and [0, 0, 0] in the "
                                   "scenarios that switch it off")
            m.done()
            changes.append(change)
        scene = None
        if "scene" in table:
            scene = _scene(_Reader(source, "[scenarios.scene]", table["scene"], where=f"{where} [scenarios.scene]"))
        out.append(ScenarioSpec(name=name, materials=tuple(changes), scene=scene))
    return tuple(out)


def config_document(config: JobConfig) -> dict:
    """The resolved config as the TOML document :func:`parse_config` reads back to ``config``.

    Every value is written, defaults included, with absolute mesh paths;
    keys that are not set (an object's ``material``, ``[cluster]
    scheduler``) are left out.
    """

    def vec(v):
        return [float(c) for c in v]

    v, p, c = config.visibility, config.propagation, config.cluster
    return {
        "objects": [
            {"mesh": str(o.mesh), **({} if o.material is None else {"material": o.material}),
             **({} if o.name is None else {"name": o.name})} for o in config.objects
        ],
        "materials": {name: {"reflectance": vec(m.reflectance), "exitance": vec(m.exitance)}
                      for name, m in config.materials.items()},
        "scene": _scene_document(config.scene),
        "voxelization": {"resolution": config.voxelization.resolution, "elements": config.voxelization.elements},
        "visibility": {
            "radius": float(v.radius), "method": v.method, "shard_voxels": v.shard_voxels,
            "chunk_voxels": v.chunk_voxels, "pairs_per_shard": v.pairs_per_shard, "chunk_entries": v.chunk_entries,
        },
        "propagation": {
            "method": p.method, "max_iterations": p.max_iterations, "tolerance": float(p.tolerance),
            "normalize_weights": p.normalize_weights, "direction_weights": p.direction_weights,
            "extrapolate": p.extrapolate, "anderson": p.anderson, "direct": p.direct,
            "direct_samples": p.direct_samples,
        },
        "cameras": [
            {"name": cam.name, "position": vec(cam.position), "look_at": vec(cam.look_at), "up": vec(cam.up),
             "fov": float(cam.fov), "width": cam.width, "height": cam.height,
             **({} if cam.exposure is None else {"exposure": float(cam.exposure)})}
            for cam in config.cameras
        ],
        "sensors": [
            {"name": x.name, **({"points": str(x.points)} if x.points is not None else
                                {"axis": x.axis, "height": float(x.height), "spacing": float(x.spacing),
                                 "margin": float(x.margin)}), "rays": x.rays}
            for x in config.sensors
        ],
        "scenarios": [
            {"name": x.name,
             **({"materials": {m.name: {k: vec(getattr(m, k)) for k in ("reflectance", "exitance")
                                        if getattr(m, k) is not None} for m in x.materials}} if x.materials else {}),
             **({} if x.scene is None else {"scene": _scene_document(x.scene)})}
            for x in config.scenarios
        ],
        "cluster": {
            "workers": c.workers, "connect_timeout": float(c.connect_timeout), "worker_wait": float(c.worker_wait),
            **({} if c.scheduler is None else {"scheduler": c.scheduler}),
            **{k: str(getattr(c, k)) for k in ("tls_ca_file", "tls_cert", "tls_key") if getattr(c, k) is not None},
        },
    }


def _scene_document(scene: SceneSpec) -> dict:
    vec = lambda v: [float(c) for c in v]  # noqa: E731
    return {"background": vec(scene.background), "sky": scene.sky, "ground": float(scene.ground), "up": vec(scene.up),
            **{k: vec(getattr(scene, k)) for k in ("zenith", "horizontal") if getattr(scene, k) is not None}}


def dump_config(config: JobConfig) -> str:
    """The resolved config as TOML, written into the job directory; ``load_config`` reads it back to ``config``.

    Written by :mod:`pipeline.tomlwrite`, so any string (quotes, backslashes,
    newlines, brackets, any Unicode) round-trips.  A config built in Python
    passes the file-stem check of its camera and scenario names here, before a job writes
    anything with them.

    Raises
    ------
    ConfigError
        A camera or scenario name is not a plain file stem (:func:`file_stem_problem`) or
        repeats another (without case), or a value has no TOML form (a path that is not valid Unicode).
    """
    for table, items in (("cameras", config.cameras), ("scenarios", config.scenarios)):
        for n, item in enumerate(items):
            problem = file_stem_problem(item.name)
            if not problem and any(_same_file_name(c.name, item.name) for c in items[:n]):
                problem = f"duplicate {table[:-1]} name {item.name!r} (names are file names, told apart without case)"
            if problem:
                raise ConfigError(f"{config.source}: [[{table}]] #{n + 1} name: {problem}")
    try:
        return tomlwrite.dumps(config_document(config), header="resolved from " + tomlwrite.string(str(config.source)))
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{config.source}: cannot write the resolved config: {err}") from None
