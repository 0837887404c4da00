"""What a job reports per surface: photometry, per-surface tables, the energy balance, view factors.

Everything here is numpy over the elements' arrays; ``pipeline.stages.outputs``
reads them from the store and writes the files.

Two areas per element, in world units squared.  Its *area* is the surface
it stands for: a surface element's piece of surface in its voxel (they sum
to the mesh's area), or, one element a voxel, the column of surface a voxel
stands for (``workers.emission.voxel_area``); means are weighted by it.  Its
*column* is the area the discrete transport gives it: every element gathers
and radiates over its voxel's column, whatever its piece, and its emission
weight is relative to it.  Powers are computed over columns, so that the
balance is the method's own; W/m^2 times world units squared, watts when
the meshes are in metres.
"""

from typing import NamedTuple

import numpy as np

# Radiance's conversion of RGB irradiance (W/m^2) to illuminance (lux):
# 179 lm/W times its luminance weights of the three primaries.
LUMINOUS_EFFICACY = 179.0
LUMINANCE_WEIGHTS = np.array([0.265, 0.670, 0.065])


def illuminance(rgb):
    """``(...,)`` lux of RGB irradiance ``(..., 3)`` W/m^2 (or cd/m^2 of RGB radiance W/(m^2 sr)), Radiance's convention."""
    return LUMINOUS_EFFICACY * np.asarray(rgb, np.float64) @ LUMINANCE_WEIGHTS


class Groups(NamedTuple):
    """The surfaces the tables report: one per (object, material, side) present.

    index : (N,) int64 the group of each element; object, material : (G,) int64,
    front : (G,) bool the side the mesh's faces point to (an open surface's
    other side is a group of its own).
    """

    index: np.ndarray
    object: np.ndarray
    material: np.ndarray
    front: np.ndarray

    @property
    def count(self):
        return len(self.object)


def groups(obj, material, front):
    """:class:`Groups` of the elements' ``obj``, ``material`` and ``front`` ``(N,)``, by object, material, front first."""
    obj = np.asarray(obj, np.int64)
    material = np.asarray(material, np.int64)
    back = (np.asarray(front) == 0).astype(np.int64)
    n_mat = int(material.max()) + 1 if len(material) else 1
    key, index = np.unique((obj * n_mat + material) * 2 + back, return_inverse=True)
    return Groups(index.astype(np.int64), key // 2 // n_mat, key // 2 % n_mat, key % 2 == 0)


class ElementState(NamedTuple):
    """The solved state of N elements: area, column (N,) world^2, emit / rho / b / h (N, 3) W/m^2 and 1,
    sky (N,) 1, counted (N,) bool: the elements whose values are taken for minima (not inside a solid, not
    pressed against another surface)."""

    area: np.ndarray
    column: np.ndarray
    emit: np.ndarray
    rho: np.ndarray
    b: np.ndarray
    h: np.ndarray
    sky: np.ndarray
    counted: np.ndarray


def surface_table(g: Groups, s: ElementState):
    """Per group: area, area-weighted mean / min / max of B, H and lux, uniformity, powers.

    Returns a dict of arrays, each ``(G,)`` or ``(G, 3)``: ``elements``,
    ``area`` (world^2), ``b_mean``, ``h_mean`` (W/m^2, (G, 3)),
    ``lux_mean``, ``lux_min``, ``lux_max``, ``uniformity`` (min / mean lux),
    ``emitted``, ``absorbed``, ``reflected`` (W, (G, 3): E C, (1 - rho) H C,
    rho H C over the columns C).  Minima and maxima are over the counted elements.
    """
    n_g = g.count
    w = s.area
    total = np.bincount(g.index, weights=w, minlength=n_g)
    safe = np.where(total > 0, total, 1.0)

    def mean(v):
        return np.stack([np.bincount(g.index, weights=w * v[:, c], minlength=n_g) for c in range(3)], 1) / safe[:, None]

    def power(v):
        return np.stack([np.bincount(g.index, weights=s.column * v[:, c], minlength=n_g) for c in range(3)], 1)

    lux = illuminance(s.h)
    lo = np.full(n_g, np.inf)
    hi = np.full(n_g, -np.inf)
    np.minimum.at(lo, g.index[s.counted], lux[s.counted])
    np.maximum.at(hi, g.index[s.counted], lux[s.counted])
    lo[~np.isfinite(lo)] = np.nan
    hi[~np.isfinite(hi)] = np.nan
    lux_mean = np.bincount(g.index, weights=w * lux, minlength=n_g) / safe
    return {
        "elements": np.bincount(g.index, minlength=n_g),
        "area": total,
        "b_mean": mean(s.b),
        "h_mean": mean(s.h),
        "lux_mean": lux_mean,
        "lux_min": lo,
        "lux_max": hi,
        "uniformity": np.where(lux_mean > 0, lo / np.where(lux_mean > 0, lux_mean, 1.0), np.nan),
        "emitted": power(s.emit),
        "absorbed": power((1.0 - s.rho) * s.h),
        "reflected": power(s.rho * s.h),
    }


def energy_balance(s: ElementState, sky_in):
    """The job's power balance, ``dict`` of (3,) W per channel and the relative imbalance.

    Over the elements' columns C: ``emitted`` sum E C, ``from_sky`` what
    the sky sends in (sum C H_sky, ``sky_in (N, 3)`` W/m^2 the irradiance each
    element's lines that leave the grid bring), ``absorbed`` sum
    (1 - rho) H C, ``escaped`` what leaves through the lines that leave the
    grid (sum B C F_sky), and
    ``imbalance`` (emitted + from_sky - absorbed - escaped) / (emitted +
    from_sky).  The discrete method gathers along each element's own lines,
    so its transport is reciprocal only on average: the imbalance measures
    by how much.
    """
    a = s.column[:, None]
    emitted = (s.emit * a).sum(axis=0)
    from_sky = (np.asarray(sky_in, np.float64) * a).sum(axis=0)
    absorbed = ((1.0 - s.rho) * s.h * a).sum(axis=0)
    escaped = (s.b * s.sky[:, None] * a).sum(axis=0)
    source = emitted + from_sky
    imbalance = np.where(source > 0, (source - absorbed - escaped) / np.where(source > 0, source, 1.0), 0.0)
    return {"emitted": emitted, "from_sky": from_sky, "absorbed": absorbed, "escaped": escaped,
            "imbalance": imbalance}


def view_factors(gather, g: Groups, area, sky, counted):
    """Group-to-group view factors, ``(F (G, G + 1), A (G,))``, aggregated from the stored lines.

    Parameters
    ----------
    gather : ``gather(x (N, 3)) -> (N, 3)``, per element what its lines meet
        of ``x`` plus the share of them that leave the grid
        (``pipeline.stages.propagation.gather_sweep``; one sweep of the store
        per call, three groups at a time)
    g : Groups; area : (N,) world^2 the surface each element stands for;
        sky : (N,) the share of each element's
        lines that leave the grid; counted : (N,) bool the elements the rows
        sum over (those inside a solid see only themselves).

    Returns
    -------
    ``(F, A, turned)``: ``F[i, j] = sum_{e in i} A_e F_ej / A_i`` over the
    counted elements, the last column the sky view factor; ``A`` the counted
    area of each group; ``turned`` (G,) the area-weighted share of the
    groups' lines that met neither an element nor the sky: those the buried
    rule turns back to their element (``workers.buried``), which ``F`` counts
    towards the element's own group (so every row sums to 1), and any line
    the store lost.
    """
    n, n_g = len(area), g.count
    w = np.where(counted, area, 0.0)
    af = np.zeros((n_g, n_g + 1))
    met = np.zeros(n)
    for j0 in range(0, n_g, 3):
        js = list(range(j0, min(n_g, j0 + 3)))
        x = np.zeros((n, 3))
        for c, j in enumerate(js):
            x[:, c] = g.index == j
        f = gather(x) - sky[:, None]
        for c, j in enumerate(js):
            af[:, j] = np.bincount(g.index, weights=w * f[:, c], minlength=n_g)
            met += f[:, c]
    own = 1.0 - met - sky
    af[np.arange(n_g), np.arange(n_g)] += np.bincount(g.index, weights=w * own, minlength=n_g)
    af[:, n_g] = np.bincount(g.index, weights=w * sky, minlength=n_g)
    a = np.bincount(g.index, weights=w, minlength=n_g)
    safe = np.where(a > 0, a, 1.0)
    turned = np.bincount(g.index, weights=w * own, minlength=n_g) / safe
    return af / safe[:, None], a, turned
