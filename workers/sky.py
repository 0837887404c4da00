"""What a line or ray that leaves the grid sees: a uniform background, or the CIE standard overcast sky.

Both are one shape, a ``Sky`` bundle of exitances (W/m^2; the radiance is
the exitance over pi), seen along a unit direction d at altitude
``sin(gamma) = d . up``:

    B(d) = above + slope * sin(gamma)     where sin(gamma) > 0
    B(d) = below                          elsewhere

* uniform: ``above = below = background``, ``slope = 0``;
* CIE standard overcast (CIE S 011, type 1; Moon and Spencer): radiance
  ``L(gamma) = L_z (1 + 2 sin gamma) / 3``, so ``above = pi L_z / 3`` and
  ``slope = 2 pi L_z / 3``; it gives an unobstructed horizontal plane
  ``E_h = 7 pi L_z / 9``.  Below the horizon a Lambertian ground of
  reflectance ``rho_g`` lit by it: ``below = rho_g E_h``.
"""

import math
from typing import NamedTuple

import numpy as np

from workers.jit import kernel


class Sky(NamedTuple):
    """The sky as the kernels read it: up (3,) unit, above / slope / below (3,) W/m^2 exitance."""

    up: np.ndarray
    above: np.ndarray
    slope: np.ndarray
    below: np.ndarray


def as_sky(sky):
    """``sky`` as a :class:`Sky` of float64 arrays: a Sky, or one ``(3,)`` exitance for every direction."""
    if isinstance(sky, Sky):
        return Sky(*(np.ascontiguousarray(a, np.float64).reshape(3) for a in sky))
    return uniform_sky(sky)


def scaled(sky: Sky, factor):
    """``sky`` with its exitances times ``factor`` (1/pi: its radiance, as the render wants it)."""
    return Sky(sky.up, sky.above * factor, sky.slope * factor, sky.below * factor)


def uniform_sky(background):
    """The :class:`Sky` of a background exitance ``(3,)`` W/m^2 in every direction."""
    b = np.asarray(background, np.float64).reshape(3)
    return Sky(np.array([0.0, 0.0, 1.0]), b.copy(), np.zeros(3), b.copy())


def overcast_sky(up, zenith=None, horizontal=None, ground=0.2):
    """The :class:`Sky` of the CIE standard overcast sky of zenith radiance ``zenith`` (3,) W/(m^2 sr), or of
    horizontal irradiance ``horizontal`` (3,) W/m^2, over a ground of reflectance ``ground``, ``up`` (3,)."""
    if (zenith is None) == (horizontal is None):
        raise ValueError("give exactly one of zenith and horizontal")
    lz = (np.asarray(zenith, np.float64) if zenith is not None
          else np.asarray(horizontal, np.float64) * 9.0 / (7.0 * math.pi)).reshape(3)
    u = np.asarray(up, np.float64).reshape(3)
    return Sky(u / np.linalg.norm(u), math.pi * lz / 3.0, 2.0 * math.pi * lz / 3.0,
               float(ground) * horizontal_irradiance_of(lz))


def horizontal_irradiance_of(zenith):
    """``E_h = 7 pi L_z / 9`` (3,) W/m^2: what the overcast sky of zenith radiance ``zenith`` gives a horizontal plane."""
    return 7.0 * math.pi * np.asarray(zenith, np.float64) / 9.0


def horizontal_irradiance(sky: Sky):
    """``(3,)`` W/m^2 an unobstructed horizontal plane receives from ``sky`` (the upper hemisphere).

    ``integral of B(d)/pi cos over the hemisphere = above + 2/3 slope``: the
    background for a uniform sky, ``7 pi L_z / 9`` for the overcast one.
    """
    return np.asarray(sky.above) + 2.0 / 3.0 * np.asarray(sky.slope)


def sky_exitance(sky: Sky, directions):
    """``(..., 3)`` W/m^2 the sky shows along ``directions (..., 3)`` (any length > 0)."""
    d = np.asarray(directions, np.float64)
    s = (d @ np.asarray(sky.up)) / np.linalg.norm(d, axis=-1)
    above = np.asarray(sky.above) + np.asarray(sky.slope) * s[..., None]
    return np.where((s > 0)[..., None], above, np.asarray(sky.below))


def sky_rows(sky: Sky):
    """``(4, 3) float64``: the Sky's up, above, slope and below as the rows of one array, as kernels take it
    (a parallel loop passes a flat array where it cannot pass a bundle inside a bundle)."""
    return np.ascontiguousarray(np.stack([np.asarray(a, np.float64).reshape(3) for a in as_sky(sky)]))


@kernel(inline="always")
def sky_at(rows, d0, d1, d2):
    """``(b0, b1, b2)`` W/m^2 the sky ``rows`` (:func:`sky_rows`) shows along ``(d0, d1, d2)`` (any length > 0)."""
    s = (d0 * rows[0, 0] + d1 * rows[0, 1] + d2 * rows[0, 2]) / math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    if s > 0.0:
        return rows[1, 0] + rows[2, 0] * s, rows[1, 1] + rows[2, 1] * s, rows[1, 2] + rows[2, 2] * s
    return rows[3, 0], rows[3, 1], rows[3, 2]
