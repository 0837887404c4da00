"""Stage 4, outputs: the numbers a job exists for, from the solved B and H.

``JOBDIR/surfaces.csv``
    one row per object and material: area, mean B and H, illuminance (mean,
    min, max, uniformity), emitted, absorbed and reflected power.
``JOBDIR/energy.json``
    the power balance: emitted + from the sky = absorbed + escaped.
``JOBDIR/view_factors.csv`` and ``.npz``
    on request (``radiosity view-factors``): the surface-to-surface view
    factors aggregated from the stored lines, with reciprocity and closure.

Sensor points are ``pipeline.stages.sensors``.  All values are W/m^2 and lux
(``workers.results.illuminance``); powers are W/m^2 times world units squared.
"""

from __future__ import annotations

import csv
import io
import time

import numpy as np

from pipeline.progress import say
from pipeline.stages.propagation import Radiosity, gather_inputs, gather_sweep, reflectance
from pipeline.stages.visibility import Visibility
from pipeline.stages.voxelize import Voxels
from pipeline.stores import JobDir, atomic_write_bytes, atomic_write_json
from workers.buried import SEALED
from workers.emission import voxel_area
from workers.results import ElementState, energy_balance, groups, surface_table, view_factors

SURFACES_CSV = "surfaces.csv"
ENERGY_JSON = "energy.json"
VIEW_FACTORS = "view_factors"


def element_state(vox: Voxels, vis: Visibility, rad: Radiosity) -> ElementState:
    """The elements' areas and solved values, with the reflectance the propagation used."""
    n = vox.n
    rho = reflectance(vox, vis)
    emit = vox.emitted
    column = voxel_area(vox.normal) * vox.grid.h**2 if n else np.zeros(0)
    # an element's piece of surface; one a voxel, the column it stands for (workers.results)
    area = vox.area * vox.grid.h**2 if vox.elements else column
    counted = (vox.traced > 0) & (vis.buried != SEALED)
    return ElementState(area, column, emit, rho, rad.b, rad.h, rad.sky, counted)


def group_names(vox: Voxels, g):
    """``[(object name, material name, side)]`` of each group, side ``front`` or ``back``."""
    return [(vox.object_names[o], vox.material_names[m], "front" if f else "back")
            for o, m, f in zip(g.object, g.material, g.front)]


def outputs_stage(config, job: JobDir, vox: Voxels, vis: Visibility, rad: Radiosity, verbose=True,
                  with_view_factors=False) -> dict:
    """Write surfaces.csv and energy.json (and the view factors on request); returns the energy balance."""
    t0 = time.perf_counter()
    state = element_state(vox, vis, rad)
    g = groups(vox.object, vox.material, vox.front)
    names = group_names(vox, g)
    table = surface_table(g, state)
    mesh = vox.mesh_area[g.object, g.material] if vox.mesh_area is not None else np.full(g.count, np.nan)
    atomic_write_bytes(job.root / SURFACES_CSV, _surfaces_csv(names, table, mesh).encode())
    balance = energy_balance(state, rad.sky_in)
    atomic_write_json(job.root / ENERGY_JSON, {
        "units": "W/m^2 x world units^2 (W with meshes in metres), per RGB channel",
        **{k: [float(x) for x in v] for k, v in balance.items()},
    })
    worst = float(np.max(np.abs(balance["imbalance"])))
    say(f"outputs      {g.count} surfaces -> {SURFACES_CSV}; energy: emitted + from sky = absorbed + escaped "
        f"to {worst:.1e} ({ENERGY_JSON}), {time.perf_counter() - t0:.1f}s", verbose)
    if with_view_factors:
        write_view_factors(config, job, vox, vis, rad, state, g, names, verbose)
    return balance


def write_view_factors(config, job, vox, vis, rad, state, g, names, verbose=True):
    """view_factors.csv (long form, one row per pair with F > 0) and view_factors.npz; returns (F, A)."""
    t0 = time.perf_counter()
    gather = gather_sweep(job, vox, vis, gather_inputs(vox, vis, config))
    f, a, turned = view_factors(gather, g, state.area, rad.sky, state.counted)
    labels = [f"{o}/{m}" + ("" if side == "front" else ":back") for o, m, side in names] + ["sky"]
    closure = f.sum(axis=1)
    af = a[:, None] * f[:, :-1]
    reciprocity = np.abs(af - af.T) / np.maximum(np.maximum(af, af.T), 1e-300)
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["from", "to", "F", "area_from", "reciprocity_error", "row_sum", "turned_back"])
    for i in range(g.count):
        for j in range(g.count + 1):
            if f[i, j] > 0:
                rec = float(reciprocity[i, j]) if j < g.count else ""
                w.writerow([labels[i], labels[j], f"{f[i, j]:.6g}", f"{a[i]:.6g}",
                            rec if rec == "" else f"{rec:.3g}", f"{closure[i]:.6g}", f"{turned[i]:.3g}"])
    atomic_write_bytes(job.root / f"{VIEW_FACTORS}.csv", out.getvalue().encode())
    buf = io.BytesIO()
    np.savez(buf, F=f, area=a, labels=np.array(labels), row_sum=closure, turned_back=turned)
    atomic_write_bytes(job.root / f"{VIEW_FACTORS}.npz", buf.getvalue())
    say(f"outputs      view factors of {g.count} surfaces -> {VIEW_FACTORS}.csv / .npz: at most "
        f"{100 * float(turned.max()) if g.count else 0:.2g}% of a surface's lines turned back to it (counted as "
        f"its own), {time.perf_counter() - t0:.1f}s", verbose)
    return f, a


def _surfaces_csv(names, t, mesh_area) -> str:
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    rgb = lambda k: [f"{k}_r", f"{k}_g", f"{k}_b"]  # noqa: E731
    w.writerow(["object", "material", "side", "elements", "area", "mesh_area", *rgb("B"), *rgb("H"), "lux_mean", "lux_min",
                "lux_max", "uniformity", *rgb("emitted"), *rgb("absorbed"), *rgb("reflected")])
    for i, (obj, mat, side) in enumerate(names):
        v = lambda k: [f"{x:.6g}" for x in np.ravel(t[k][i])]  # noqa: E731
        w.writerow([obj, mat, side, int(t["elements"][i]), f"{t['area'][i]:.6g}", f"{mesh_area[i]:.6g}", *v("b_mean"),
                    *v("h_mean"), *v("lux_mean"), *v("lux_min"), *v("lux_max"), *v("uniformity"), *v("emitted"),
                    *v("absorbed"), *v("reflected")])
    return out.getvalue()
