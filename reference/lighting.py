"""Scenes and exact answers for the users' outputs: sensor points, view factors, the energy balance.

* :func:`light_over_floor`: a square light of exitance 100 W/m^2 facing down
  4 units above an 8 x 8 floor, with sensor points whose irradiance from the
  light alone is exact (:func:`rectangle_irradiance`; they face up, so they
  see the light and the black sky, never the floor).
* :func:`panel_over_black_floor`: the same light over a black floor, so that
  the floor's irradiance is the light's direct light alone, exact at every
  element (:func:`floor_direct_error`).
* :func:`unit_cube`: the six inner faces of a unit cube as six objects,
  whose view factors are exact (:data:`CUBE_OPPOSITE`, :data:`CUBE_ADJACENT`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from pipeline.config import parse_config
from reference.scenes import quad
from reference.sealed import box_quads

# the unit cube's view factors between opposite and adjacent faces
# (Howell's catalogue, C-11 and C-14 with unit sides)
CUBE_OPPOSITE = 0.199825
CUBE_ADJACENT = 0.200044
LIGHT_EXITANCE = 100.0
LIGHT_HALF = 1.0  # the light is [-1, 1]^2 at height LIGHT_HEIGHT
LIGHT_HEIGHT = 4.0
# sensors facing up (+y): on the floor, above it, off axis, just below the light
UP_SENSORS = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 2.0, 0.0], [2.0, 0.0, 0.0], [2.0, 1.0, 1.0],
                       [0.3, 3.0, 0.2]])


def _corner_factor(x, y, d):
    # point to a parallel rectangle x by y with a corner above the point, at distance d
    a, b = x / d, y / d
    return (a / math.sqrt(1 + a * a) * math.atan(b / math.sqrt(1 + a * a))
            + b / math.sqrt(1 + b * b) * math.atan(a / math.sqrt(1 + b * b))) / (2.0 * math.pi)


def rectangle_irradiance(point, lo, hi, height, exitance):
    """Irradiance W/m^2 at ``point`` (x, y, z), facing +y, from a Lambertian rectangle ``[lo, hi]`` (x, z) at ``height``.

    Sums signed corner rectangles, so the point's foot may lie outside the rectangle.
    """
    x, y, z = point
    d = height - y

    def signed(u, v):
        return math.copysign(1.0, u) * math.copysign(1.0, v) * _corner_factor(abs(u), abs(v), d)

    f = (signed(hi[0] - x, hi[1] - z) - signed(lo[0] - x, hi[1] - z) - signed(hi[0] - x, lo[1] - z)
         + signed(lo[0] - x, lo[1] - z))
    return exitance * f


def _light_and_floor(directory):
    """The light's and the floor's quads written into ``directory``; ``(its path, their [[objects]] tables)``."""
    d = Path(directory).resolve()
    d.mkdir(parents=True, exist_ok=True)
    s = LIGHT_HALF
    light = quad(d / "light.obj", [[-s, LIGHT_HEIGHT, -s], [s, LIGHT_HEIGHT, -s], [s, LIGHT_HEIGHT, s],
                                   [-s, LIGHT_HEIGHT, s]])
    floor = quad(d / "floor.obj", [[-4, 0, -4], [-4, 0, 4], [4, 0, 4], [4, 0, -4]])
    return d, [{"mesh": str(light), "material": "light"}, {"mesh": str(floor), "material": "floor"}]


def light_over_floor(directory, *, resolution=16, radius=16, method="walk", elements=False, rays=16384):
    """The JobConfig of a square light over a floor, with :data:`UP_SENSORS` as a points file and a work-plane grid.

    Returns ``(config, exact irradiance (P,) at UP_SENSORS)``.
    """
    d, objects = _light_and_floor(directory)
    s = LIGHT_HALF
    (d / "up.pts").write_text("".join(f"{p[0]} {p[1]} {p[2]} 0 1 0\n" for p in UP_SENSORS))
    raw = {
        "objects": objects,
        "materials": {"light": {"reflectance": [0.0] * 3, "exitance": [LIGHT_EXITANCE] * 3},
                      "floor": {"reflectance": [0.5] * 3}},
        "voxelization": {"resolution": resolution, "elements": elements},
        "visibility": {"radius": radius, "method": method},
        "propagation": {"method": "gauss-seidel" if method == "walk" else "jacobi", "tolerance": 1e-6},
        "sensors": [{"name": "up", "points": str(d / "up.pts"), "rays": rays},
                    {"name": "workplane", "axis": "y", "height": 0.8, "spacing": 1.0, "margin": 0.5}],
        "cluster": {"workers": 1},
    }
    exact = np.array([rectangle_irradiance(p, (-s, -s), (s, s), LIGHT_HEIGHT, LIGHT_EXITANCE) for p in UP_SENSORS])
    return parse_config(raw, d / "job.toml"), exact


def panel_over_black_floor(directory, *, resolution=64, radius=16, method="walk", direct="sampled", samples=256):
    """The JobConfig of the square light over a black 8 x 8 floor (reflectance 0): the floor's H is its direct light."""
    d, objects = _light_and_floor(directory)
    raw = {
        "objects": objects,
        "materials": {"light": {"reflectance": [0.0] * 3, "exitance": [LIGHT_EXITANCE] * 3},
                      "floor": {"reflectance": [0.0] * 3}},
        "voxelization": {"resolution": resolution},
        "visibility": {"radius": radius, "method": method},
        "propagation": {"method": "gauss-seidel" if method == "walk" else "jacobi", "tolerance": 1e-6,
                        "direct": direct, "direct_samples": samples},
        "cluster": {"workers": 1},
    }
    return parse_config(raw, d / "job.toml")


def floor_direct_error(results, inside=3.5):
    """``(P,)`` each floor element's H over the exact irradiance from the light (:func:`rectangle_irradiance`) at
    its position, for the elements within ``inside`` of the floor's centre on both axes (away from its rim).

    ``results``: ``pipeline.open`` of a :func:`panel_over_black_floor` job.
    """
    floor = np.array([n == "floor" for n in results.material_names])[results.material]
    pos = results.position[floor]
    keep = (np.abs(pos[:, 0]) < inside) & (np.abs(pos[:, 2]) < inside)
    s = LIGHT_HALF
    exact = np.array([rectangle_irradiance(p, (-s, -s), (s, s), LIGHT_HEIGHT, LIGHT_EXITANCE) for p in pos[keep]])
    return results.h[floor][keep, 0].astype(np.float64) / exact


def unit_cube(directory, *, resolution=24, radius=12, method="walk", elements=True):
    """The JobConfig of a unit cube's six inner faces, each its own object ``face0`` .. ``face5`` (x-, x+, y-, ...).

    Faces 2k and 2k + 1 are opposite.  They emit 1 W/m^2 and reflect half.
    """
    d = Path(directory).resolve()
    d.mkdir(parents=True, exist_ok=True)
    objects = [{"mesh": str(quad(d / f"face{i}.ply", c)), "material": "grey", "name": f"face{i}"}
               for i, c in enumerate(box_quads(((0, 0, 0), (1, 1, 1)), inward=True))]
    raw = {
        "objects": objects,
        "materials": {"grey": {"reflectance": [0.5] * 3, "exitance": [1.0] * 3}},
        "voxelization": {"resolution": resolution, "elements": elements},
        "visibility": {"radius": radius, "method": method},
        "propagation": {"method": "gauss-seidel" if method == "walk" else "jacobi", "tolerance": 1e-6},
        "cluster": {"workers": 1},
    }
    return parse_config(raw, d / "job.toml")
