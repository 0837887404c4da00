"""The sky a line or ray sees when it leaves the grid: uniform, or the CIE standard overcast sky (issue 24).

Checked against the analytic unobstructed case, E_h = 7 pi / 9 L_z on a
horizontal plane, for the sensors' rays, the discrete sphere's quadrature
and a whole job, and the ground below the horizon.
"""

import numpy as np
import pytest

import pipeline
from pipeline.config import ConfigError, parse_config
from reference import lighting
from workers.bundles import Octree
from workers.octree import build_octree, depth_for
from workers.propagate import direction_weights, weight_scales
from workers.render import probe
from workers.sky import horizontal_irradiance, overcast_sky, sky_at, sky_exitance, sky_rows, uniform_sky
from workers.sphere import direction_solid_angles, discrete_sphere

slow = pytest.mark.slow
LZ = np.array([100.0, 80.0, 60.0])  # zenith radiance, W/(m^2 sr)


def test_overcast_sky_is_the_cie_luminance_and_gives_seven_ninths_pi_lz():
    sky = overcast_sky((0, 0, 1), zenith=LZ, ground=0.2)
    assert np.allclose(horizontal_irradiance(sky), 7 * np.pi / 9 * LZ)
    assert np.allclose(overcast_sky((0, 0, 2), horizontal=7 * np.pi / 9 * LZ).above, sky.above)
    for altitude in (5.0, 30.0, 60.0, 90.0):
        g = np.radians(altitude)
        d = np.array([np.cos(g), 0.0, np.sin(g)])
        assert np.allclose(sky_exitance(sky, d) / np.pi, LZ * (1 + 2 * np.sin(g)) / 3)
    # below the horizon: the ground, lit by the sky, reflecting 0.2 of it
    assert np.allclose(sky_exitance(sky, [0.3, 0.1, -0.5]), 0.2 * 7 * np.pi / 9 * LZ)
    # the kernels' reading is numpy's
    rng = np.random.default_rng(1)
    for d in rng.normal(size=(50, 3)):
        assert np.allclose(sky_at(sky_rows(sky), *d), sky_exitance(sky, d))
    assert np.allclose(sky_exitance(uniform_sky([1.0, 2.0, 3.0]), rng.normal(size=(4, 3))), [1.0, 2.0, 3.0])


@pytest.mark.parametrize("radius", [8, 16])
def test_the_spheres_directions_integrate_the_overcast_sky(radius):
    # what a horizontal element's lines gather from the sky: sum_v w_v B(v) with the normalised weights
    offsets, solid = discrete_sphere(radius)
    sky = overcast_sky((0, 0, 1), zenith=LZ)
    nq = np.array([[0, 0, 4096]], np.int32)
    w = direction_solid_angles(offsets, solid, "voronoi")
    scale, _ = weight_scales(nq, offsets, w, True)
    wdir = direction_weights(offsets, w)
    dot = offsets @ nq[0]
    up = dot > 0
    got = scale[0] * ((dot[up] * wdir[up])[:, None] * sky_exitance(sky, offsets[up])).sum(axis=0)
    assert np.allclose(got / horizontal_irradiance(sky), 1.0, atol=0.01)


def test_an_unobstructed_sensor_reads_seven_ninths_pi_lz_and_the_ground():
    # one tiny surface far below, as bright as the ground; sensors facing up see only the sky, facing
    # down only the ground (and that surface)
    ijk = np.array([[0, 0, 0]], np.int32)
    nq = np.array([[0, 0, 4096]], np.int32)
    depth = depth_for((16, 16, 16))
    sky = overcast_sky((0, 0, 1), zenith=LZ, ground=0.3)
    pts = np.array([[8.0, 8.0, 8.0], [8.0, 8.0, 8.0]])
    e = probe(Octree(build_octree(ijk, depth), depth, np.array([16, 16, 16])), np.zeros(3), 1.0, pts,
              [[0, 0, 1.0], [0, 0, -1.0]], 0.3 * horizontal_irradiance(sky)[None, :], np.ones(1, np.int32),
              np.array([[0, 0, 1.0]]),
              np.zeros((1, 3), np.int32), sky, 4096)
    assert np.allclose(e[0] / horizontal_irradiance(sky), 1.0, atol=0.01)
    assert np.allclose(e[1], 0.3 * horizontal_irradiance(sky), rtol=1e-12)


@pytest.mark.parametrize("scene, message", [
    ({"sky": "cie-overcast"}, "exactly one of zenith and horizontal"),
    ({"sky": "cie-overcast", "zenith": [1, 1, 1], "horizontal": [1, 1, 1]}, "exactly one"),
    ({"sky": "cie-overcast", "zenith": [1, 1, 1], "background": [1, 1, 1]}, "replaces the background"),
    ({"zenith": [1, 1, 1]}, "only for sky"),
    ({"sky": "clear"}, "sky"),
    ({"up": [0, 0, 0]}, "must not be zero"),
])
def test_sky_config_errors_name_the_key(tmp_path, scene, message):
    mesh = lighting.quad(tmp_path / "q.obj", [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    raw = {"objects": [{"mesh": str(mesh), "material": "m"}], "materials": {"m": {"reflectance": [0.5] * 3}},
           "scene": scene}
    with pytest.raises(ConfigError, match=r"\[scene\]") as err:
        parse_config(raw, tmp_path / "job.toml")
    assert message in str(err.value)


@slow
def test_an_open_floor_under_the_overcast_sky(tmp_path):
    floor = lighting.quad(tmp_path / "floor.obj", [[-4, 0, -4], [-4, 0, 4], [4, 0, 4], [4, 0, -4]])
    eh = 7 * np.pi / 9 * LZ
    raw = {"objects": [{"mesh": str(floor), "material": "floor"}],
           "materials": {"floor": {"reflectance": [0.5] * 3}},
           "scene": {"sky": "cie-overcast", "horizontal": eh.tolist(), "ground": 0.2, "up": [0, 1, 0]},
           "voxelization": {"resolution": 16}, "visibility": {"radius": 12, "method": "walk"},
           "propagation": {"method": "gauss-seidel", "tolerance": 1e-6},
           "sensors": [{"name": "above", "axis": "y", "height": 0.5, "spacing": 2.0, "margin": 1.0, "rays": 4096},
                       {"name": "below", "axis": "-y", "height": -0.5, "spacing": 2.0, "margin": 1.0, "rays": 256}],
           "cameras": [{"name": "c", "position": [0, 3, -9], "look_at": [0, 0, 0], "width": 32, "height": 32}],
           "cluster": {"workers": 1}}
    result = pipeline.run(parse_config(raw, tmp_path / "job.toml"), tmp_path / "job", verbose=False)
    above = np.load(result.job_dir / "sensors" / "above.npz")
    # unobstructed above a floor: the daylight factor is 100%
    assert np.allclose(above["daylight_factor"], 100.0, atol=1.0)
    # below the floor, facing down: the ground only
    below = np.load(result.job_dir / "sensors" / "below.npz")
    assert np.allclose(below["irradiance"], 0.2 * eh, rtol=1e-6)
    # the floor's elements gather the sky through the sphere's directions
    store = pipeline.open(result.job_dir)
    top = store.normal[:, 1] > 0.9
    assert np.allclose(np.median(store.h[top], axis=0) / eh, 1.0, atol=0.02)
    assert np.abs(result.energy["imbalance"]).max() < 0.05, result.energy
    assert result.energy["from_sky"].min() > 0
