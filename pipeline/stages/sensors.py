"""Sensor points: irradiance and illuminance where the user asks, gathered from the solved elements.

A sensor set (``[[sensors]]``, or ``radiosity probe JOBDIR POINTS`` after the
fact) is a grid on a plane or a file of points in Radiance's ``x y z dx dy
dz`` format.  Each point sums the emitters' light directly and gathers the
rest along many cosine-distributed rays of its own (``workers.render.probe``):
not from the nearest voxel, and never from behind the surface it lies on.  Per set it writes

``JOBDIR/sensors/NAME.csv`` and ``.npz``
    per point: position, direction, RGB irradiance (W/m^2), illuminance (lux);
``JOBDIR/sensors.csv``
    per set: points, mean / min / max illuminance, uniformity (min / mean).
"""

from __future__ import annotations

import csv
import io
import os
import time
from pathlib import Path

import numpy as np

from pipeline.compiling import notice
from pipeline.config import ConfigError, SensorSpec
from pipeline.progress import Progress, say
from pipeline.scene import scene_sky
from pipeline.stores import JobDir, atomic_write_bytes
from workers import jit
from workers.bundles import Octree
from workers.emission import voxel_area
from workers.render import probe
from workers.results import illuminance
from workers.sky import horizontal_irradiance

SENSORS_DIR = "sensors"
SUMMARY_CSV = "sensors.csv"
_AXES = {"x": 0, "y": 1, "z": 2}


def grid_points(spec: SensorSpec, bounds):
    """``(points (P, 3), normals (P, 3))`` of a grid set over the scene's ``bounds`` ((3,), (3,)) world.

    The plane ``axis = height`` is cut into cells of about ``spacing``
    inside the bounds less ``margin``; a sensor sits at each cell's centre
    (as a lighting calculation grid does), facing ``+axis`` (``-axis``
    for ``"-x"``...).
    """
    axis = _AXES[spec.axis[-1]]
    sign = -1.0 if spec.axis.startswith("-") else 1.0
    lo, hi = (np.asarray(b, np.float64) for b in bounds)
    u, w = [a for a in range(3) if a != axis]
    coords = []
    for a in (u, w):
        start, stop = lo[a] + spec.margin, hi[a] - spec.margin
        if not stop > start:
            raise ConfigError(f"[[sensors]] {spec.name!r}: margin {spec.margin:g} leaves nothing of the scene's "
                              f"extent {hi[a] - lo[a]:g} along {'xyz'[a]}")
        n = max(1, int(round((stop - start) / spec.spacing)))
        coords.append(start + (np.arange(n) + 0.5) * (stop - start) / n)
    cu, cw = np.meshgrid(*coords, indexing="ij")
    points = np.zeros((cu.size, 3))
    points[:, axis] = spec.height
    points[:, u] = cu.ravel()
    points[:, w] = cw.ravel()
    normals = np.zeros_like(points)
    normals[:, axis] = sign
    return points, normals


def read_points(path: Path):
    """``(points (P, 3), directions (P, 3))`` of a Radiance points file: ``x y z dx dy dz`` per line.

    Blank lines and ``#`` comments are skipped.  Raises ConfigError naming
    the file and line of a line that is not six finite numbers, or a zero
    direction.
    """
    rows = []
    try:
        text = Path(path).read_text()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read the sensor points: {err.strerror or err}") from None
    for n, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        try:
            values = [float(v) for v in line.split()]
        except ValueError:
            values = []
        if len(values) != 6 or not all(np.isfinite(values)):
            raise ConfigError(f"{path}: line {n}: a sensor is six numbers x y z dx dy dz, got {line!r}")
        if not any(values[3:]):
            raise ConfigError(f"{path}: line {n}: the direction dx dy dz is zero")
        rows.append(values)
    if not rows:
        raise ConfigError(f"{path}: holds no sensor points")
    a = np.array(rows)
    return a[:, :3], a[:, 3:] / np.linalg.norm(a[:, 3:], axis=1, keepdims=True)


def sensor_points(spec: SensorSpec, bounds):
    """The points and directions of a set, from its file or as a grid."""
    return read_points(spec.points) if spec.points is not None else grid_points(spec, bounds)


# rays of one call of the probe: a set of more is measured in batches, each a step of its progress line
BATCH_RAYS = 1 << 22


def measure(vox, b, emit, background, points, normals, rays, progress=None):
    """Irradiance ``(P, 3)`` W/m^2 at the points (``workers.render.probe``), with every core.

    ``vox``: what locates the elements (children, depth, grid, ijk, count, normal, anchor), ``b``, ``emit``
    (N, 3) W/m^2 their radiosity and emitted exitance.  ``progress(batches)``, if given, returns a
    :class:`pipeline.progress.Progress` that is told each batch of points (:data:`BATCH_RAYS` rays; each
    point's value is its own, whatever the batch).
    """
    jit.set_threads(os.cpu_count())
    octree = Octree(vox.children, vox.depth, np.array(vox.grid.dims, np.int64))
    points, normals = np.asarray(points, np.float64).reshape(-1, 3), np.asarray(normals, np.float64).reshape(-1, 3)
    step = max(1, BATCH_RAYS // max(int(rays), 1))
    starts = range(0, max(len(points), 1), step)
    bar = progress(len(starts)) if progress is not None and len(starts) > 1 else None
    column = voxel_area(vox.normal)
    out = []
    for p0 in starts:
        out.append(probe(octree, np.array(vox.grid.origin), vox.grid.h, points[p0 : p0 + step], normals[p0 : p0 + step],
                         b, vox.count, vox.normal, vox.anchor, background, rays, emit=emit, column=column, ijk=vox.ijk))
        if bar is not None:
            bar.update(1)
    return np.concatenate(out) if len(out) != 1 else out[0]


def daylight_factor(irradiance, horizontal):
    """``(P,)`` %: the illuminance of ``irradiance (P, 3)`` over that of the unobstructed ``horizontal (3,)``."""
    return 100.0 * illuminance(irradiance) / illuminance(horizontal)


def summary(irradiance, horizontal=None):
    """``dict`` of a set's figures: points, lux mean / min / max, uniformity (min / mean), mean RGB irradiance,
    and under an overcast sky (``horizontal``: its unobstructed horizontal irradiance) the daylight
    factor's mean and minimum, %."""
    lux = illuminance(irradiance)
    mean = float(lux.mean()) if len(lux) else float("nan")
    out = {"points": int(len(lux)), "lux_mean": mean, "lux_min": float(lux.min()), "lux_max": float(lux.max()),
           "uniformity": float(lux.min()) / mean if mean > 0 else float("nan"),
           "irradiance_mean": [float(x) for x in irradiance.mean(axis=0)]}
    if horizontal is not None:
        df = daylight_factor(irradiance, horizontal)
        out.update(daylight_factor_mean=float(df.mean()), daylight_factor_min=float(df.min()))
    return out


def write_set(job: JobDir, name, points, normals, irradiance, horizontal=None):
    """``sensors/NAME.csv`` and ``.npz``; returns the set's :func:`summary`.

    ``horizontal`` (3,) W/m^2: under an overcast sky, what it gives an
    unobstructed horizontal plane; each point then also gets its daylight
    factor, %.
    """
    lux = illuminance(irradiance)
    df = daylight_factor(irradiance, horizontal) if horizontal is not None else None
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["x", "y", "z", "dx", "dy", "dz", "E_r", "E_g", "E_b", "lux"]
               + (["daylight_factor"] if df is not None else []))
    for i, (p, d, e, v) in enumerate(zip(points, normals, irradiance, lux)):
        w.writerow([*(f"{c:.9g}" for c in p), *(f"{c:.6g}" for c in d), *(f"{c:.6g}" for c in e), f"{v:.6g}"]
                   + ([f"{df[i]:.6g}"] if df is not None else []))
    folder = job.root / SENSORS_DIR
    folder.mkdir(exist_ok=True)
    atomic_write_bytes(folder / f"{name}.csv", out.getvalue().encode())
    buf = io.BytesIO()
    extra = {} if df is None else {"daylight_factor": df}
    np.savez(buf, points=points, normals=normals, irradiance=irradiance, lux=lux, **extra)
    atomic_write_bytes(folder / f"{name}.npz", buf.getvalue())
    return summary(irradiance, horizontal)


def write_summary(job: JobDir, figures: dict):
    """``sensors.csv``: one row per set, those of earlier runs kept unless measured again."""
    path = job.root / SUMMARY_CSV
    rows = {}
    if path.is_file():
        for row in csv.DictReader(io.StringIO(path.read_text())):
            rows[row["name"]] = row
    for name, f in figures.items():
        rows[name] = {"name": name, "points": f["points"], "lux_mean": f"{f['lux_mean']:.6g}",
                      "lux_min": f"{f['lux_min']:.6g}", "lux_max": f"{f['lux_max']:.6g}",
                      "uniformity": f"{f['uniformity']:.4g}",
                      **{f"E_{c}": f"{v:.6g}" for c, v in zip("rgb", f["irradiance_mean"])},
                      **{k: f"{f[k]:.4g}" for k in ("daylight_factor_mean", "daylight_factor_min") if k in f}}
    out = io.StringIO()
    w = csv.DictWriter(out, ["name", "points", "lux_mean", "lux_min", "lux_max", "uniformity", "E_r", "E_g", "E_b",
                             "daylight_factor_mean", "daylight_factor_min"], lineterminator="\n", restval="")
    w.writeheader()
    for row in rows.values():
        w.writerow(row)
    atomic_write_bytes(path, out.getvalue().encode())


def emitted(vox):
    """``(N, 3)`` W/m^2 the elements' emitted exitance, E times the element's emission weight, as stored
    (float32): a probe after the fact reads the very numbers the job's sensors did."""
    exitance = vox.exitance.astype(np.float32).astype(np.float64)
    return exitance[vox.material] * vox.emission_weight.astype(np.float32).astype(np.float64)[:, None]


def sensors_stage(config, job: JobDir, vox, b, verbose=True, extra=(), only_extra=False):
    """Measure every ``[[sensors]]`` set of the config (unless ``only_extra``) and the ``extra`` sets
    ``[SensorSpec]``; returns their figures by name.  ``vox``: as :func:`measure`, with exitance, material
    and emission_weight."""
    figures = {}
    sets = (() if only_extra else tuple(config.sensors)) + tuple(extra)
    if sets:
        notice("sensors", "sensors", verbose=verbose)
    for spec in sets:
        t0 = time.perf_counter()
        points, normals = sensor_points(spec, vox.bounds)
        # B as stored (float32), for the same reason
        sky = scene_sky(config.scene)
        bar = lambda total: Progress("sensors", total, " batches", enabled=verbose, delay=3.0)  # noqa: E731
        e = measure(vox, b.astype(np.float32), emitted(vox), sky, points, normals, spec.rays, bar)
        horizontal = horizontal_irradiance(sky) if config.scene.sky == "cie-overcast" else None
        f = figures[spec.name] = write_set(job, spec.name, points, normals, e, horizontal)
        say(f"sensors      {spec.name}: {f['points']} points x {spec.rays} rays, illuminance mean {f['lux_mean']:.4g} "
            f"lux, min {f['lux_min']:.4g}, max {f['lux_max']:.4g}, uniformity {f['uniformity']:.3f}, "
            f"{time.perf_counter() - t0:.1f}s -> {SENSORS_DIR}/{spec.name}.csv", verbose)
    if figures:
        write_summary(job, figures)
    return figures
