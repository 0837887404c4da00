"""Lighting scenarios: the job's scene solved again on its visibility store, each into its own folder.

A ``[[scenarios]]`` table changes materials (reflectance, exitance) and may
replace the sky (``[scenarios.scene]``); the geometry, the voxels and the
visibility store are the job's, so a scenario costs its sweeps and outputs,
never a trace.  Each one writes into ``JOBDIR/scenarios/NAME/``
(``pipeline.stores.ScenarioDir``): its ``radiosity.zarr``, checkpoints,
images, sensors, tables and report, next to the job's own results and to
every other scenario's, so that solving one never overwrites another.
``JOBDIR/scenarios.csv`` sets their sensor figures and power side by side.

A scenario may dim or switch off a light, but not make a surface emit that
the job does not: an emitter's voxels are chosen and weighted as a light's
when the scene is voxelized (``workers.emission``), so the rule keeps every
scenario on the job's voxels.
"""

from __future__ import annotations

import csv
import dataclasses
import io

import numpy as np

from pipeline import schema, tomlwrite
from pipeline.config import ConfigError, JobConfig, ScenarioSpec, dump_config
from pipeline.stores import ScenarioDir, atomic_write_bytes, write_array

SCENARIOS_CSV = "scenarios.csv"
JOB_ROW = "(job)"  # the job's own row in scenarios.csv: no scenario name (a file stem) can read so


def check_scenarios(config: JobConfig, material_names, exitance: np.ndarray):
    """Refuse, in one line naming the table, a scenario that names a material the scene does not have
    or makes one emit that does not emit in the job.

    ``material_names`` (M,) and ``exitance`` (M, 3) W/m^2: the scene's materials as voxelized.
    """
    index = {name: m for m, name in enumerate(material_names)}
    for n, spec in enumerate(config.scenarios):
        for change in spec.materials:
            where = (f"{config.source}: [[scenarios]] #{n + 1} ({spec.name}) "
                     f"[scenarios.materials.{tomlwrite.key(change.name)}]")
            m = index.get(change.name)
            if m is None:
                raise ConfigError(f"{where}: no material of that name in the scene (materials: "
                                  f"{', '.join(map(tomlwrite.key, material_names))})")
            if change.exitance is not None and any(change.exitance) and not exitance[m].any():
                raise ConfigError(f"{where} exitance: the material emits nothing in the job, so its surfaces were not "
                                  "voxelized as a light's; give it an exitance in the job and [0, 0, 0] in the "
                                  "scenarios that switch it off")


def scenario_config(config: JobConfig, spec: ScenarioSpec) -> JobConfig:
    """The config a scenario's outputs read: the job's, with the scenario's sky and it alone in ``scenarios``."""
    return config.replace(scene=spec.scene or config.scene, scenarios=(spec,))


def scenario_materials(material_names, reflectance, exitance, spec: ScenarioSpec):
    """``(reflectance (M, 3), exitance (M, 3))`` of the scene's materials in the scenario."""
    reflectance, exitance = np.array(reflectance, np.float64), np.array(exitance, np.float64)
    index = {name: m for m, name in enumerate(material_names)}
    for change in spec.materials:
        if change.reflectance is not None:
            reflectance[index[change.name]] = change.reflectance
        if change.exitance is not None:
            exitance[index[change.name]] = change.exitance
    return reflectance, exitance


def scenario_voxels(vox, spec: ScenarioSpec):
    """The job's Voxels with the scenario's materials (``pipeline.stages.voxelize.Voxels``)."""
    reflectance, exitance = scenario_materials(vox.material_names, vox.reflectance, vox.exitance, spec)
    return dataclasses.replace(vox, reflectance=reflectance, exitance=exitance)


def open_scenario(job, config: JobConfig, spec: ScenarioSpec) -> ScenarioDir:
    """The scenario's folder, with its ``scenario.toml`` written (what ``pipeline.open`` reads back)."""
    folder = ScenarioDir(job, spec.name)
    (folder.state).mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(folder.config_path, dump_config(scenario_config(config, spec)).encode())
    return folder


def write_materials(folder: ScenarioDir, vox):
    """The scenario's material tables, beside its radiosity (what ``pipeline.open`` and a probe read)."""
    group = folder.open_results()
    write_array(group, schema.MATERIALS_REFLECTANCE, vox.reflectance)
    write_array(group, schema.MATERIALS_EXITANCE, vox.exitance)


def write_summary(job, rows: list):
    """``JOBDIR/scenarios.csv``: per scenario (and the job itself, ``(job)``) and sensor set, the set's lux
    figures, with the scenario's emitted and absorbed power, W/m^2 x world units^2 per RGB channel.

    ``rows``: ``[(scenario name, sensor figures {set: summary}, energy balance {emitted, absorbed, ...})]``.
    """
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    rgb = lambda k: [f"{k}_{c}" for c in "rgb"]  # noqa: E731
    w.writerow(["scenario", "sensors", "points", "lux_mean", "lux_min", "lux_max", "uniformity",
                "daylight_factor_mean", *rgb("emitted"), *rgb("absorbed")])
    for name, sensors, energy in rows:
        power = [f"{x:.6g}" for k in ("emitted", "absorbed") for x in energy.get(k, (np.nan,) * 3)]
        for set_name, f in (sensors.items() or [("", None)]):
            figures = (["", "", "", "", "", ""] if f is None else
                       [f["points"], f"{f['lux_mean']:.6g}", f"{f['lux_min']:.6g}", f"{f['lux_max']:.6g}",
                        f"{f['uniformity']:.4g}",
                        f"{f['daylight_factor_mean']:.4g}" if "daylight_factor_mean" in f else ""])
            w.writerow([name, set_name, *figures, *power])
    atomic_write_bytes(job.root / SCENARIOS_CSV, out.getvalue().encode())
