"""Direct light sampled on the emitters (``workers.direct``, ``[propagation] direct = "sampled"``).

Checked against the exact irradiance a Lambertian rectangle gives a point
(:func:`reference.lighting.rectangle_irradiance`), with and without an
occluder, for the rules of the strata, and end to end on a panel over a black
floor, where the floor's H is the light's direct light alone.
"""

import numpy as np
import pytest

import pipeline
from reference import lighting
from workers.direct import direct_irradiance, emitter_strata, near_creases
from workers.octree import build_octree, depth_for, morton_order

slow = pytest.mark.slow
DIMS = (32, 32, 32)
LIGHT = (12, 20)  # the light's voxels on x and z, at y = 16
EXITANCE = 100.0


def _scene(blocker=False):
    """A floor of voxels at y = 0 facing up, a light of 8 x 8 voxels at y = 16 facing down (and a blocker of
    6 x 6 voxels at y = 8 facing up, black), one element a voxel; ``(ijk, normals, emit)``."""
    ijk, normal, emit = [], [], []
    for x in range(DIMS[0]):
        for z in range(DIMS[2]):
            ijk.append((x, 0, z)), normal.append((0, 1, 0)), emit.append((0, 0, 0))
    for x in range(*LIGHT):
        for z in range(*LIGHT):
            ijk.append((x, 16, z)), normal.append((0, -1, 0)), emit.append((EXITANCE,) * 3)
    if blocker:
        for x in range(13, 19):
            for z in range(13, 19):
                ijk.append((x, 8, z)), normal.append((0, 1, 0)), emit.append((0, 0, 0))
    ijk = np.array(ijk, np.int32)
    order = morton_order(ijk)  # the octree's leaves and the element ids in one order
    return ijk[order], np.array(normal, np.float64)[order], np.array(emit, np.float64)[order]


def _direct(ijk, normal, emit, strata):
    depth = depth_for(DIMS)
    n = len(ijk)
    return direct_irradiance(build_octree(ijk, depth), depth, DIMS, ijk, normal, np.ones(n, np.int32),
                             np.zeros((n, 3), np.int32), emit, np.ones(n), strata=strata)


def _exact(ijk):
    return np.array([lighting.rectangle_irradiance((x + 0.5, 0.5, z + 0.5), (LIGHT[0],) * 2, (LIGHT[1],) * 2, 16.5,
                                                   EXITANCE) for x, _, z in ijk])


def test_strata_partition_the_emitters_and_their_power():
    ijk, normal, emit = _scene()
    emit[-5:] *= 0.25  # a dim rim
    for strata in (1, 4, 16, 64, 1000):
        st = emitter_strata(emit, np.ones(len(ijk)), ijk, np.zeros_like(ijk), normal, strata)
        s = len(st.power)
        assert 1 <= s <= strata
        assert sorted(st.member.tolist()) == np.flatnonzero(emit[:, 0] > 0).tolist()  # each emitter once
        assert np.allclose(st.cdf[st.start[1:] - 1], 1.0) and np.all(np.diff(st.start) > 0)
        assert st.power.sum() == pytest.approx(emit[:, 0].sum())  # columns of 1 voxel^2, grey light
        assert np.array_equal(st.stratum_of[st.member], np.repeat(np.arange(s), np.diff(st.start)))
    # 64 emitter voxels, at most 64 strata: one voxel each
    assert len(emitter_strata(emit, np.ones(len(ijk)), ijk, np.zeros_like(ijk), normal, 64).power) == 64


def test_direct_light_matches_the_exact_irradiance_and_is_the_same_every_run():
    ijk, normal, emit = _scene()
    h = _direct(ijk, normal, emit, 64)
    floor = emit[:, 0] == 0
    ratio = h[floor, 0] / _exact(ijk[floor])
    # the light's 64 voxels, one stratum each: the draws' noise only
    assert np.abs(ratio.mean() - 1) < 0.003, ratio.mean()
    lo, hi = np.percentile(ratio, [5, 95])
    assert 0.97 < lo and hi < 1.03, (lo, hi)
    assert np.array_equal(h, _direct(ijk, normal, emit, 64))  # counter-based draws: a resume ends bit for bit
    assert np.all(h[~floor] == 0)  # the light sees no light (it faces the floor, which is black)


def test_direct_lights_error_falls_as_its_samples_grow():
    ijk, normal, emit = _scene()
    floor = emit[:, 0] == 0
    exact = _exact(ijk[floor])
    spread = []
    for strata in (4, 64, 1024):
        ratio = _direct(ijk, normal, emit, strata)[floor, 0] / exact
        spread.append(np.percentile(ratio, 95) - np.percentile(ratio, 5))
    assert spread[0] > spread[1] > spread[2], spread


def test_an_occluder_casts_its_shadow_by_what_the_rays_cross():
    ijk, normal, emit = _scene(blocker=True)
    h = _direct(ijk, normal, emit, 64)
    floor = (emit[:, 0] == 0) & (ijk[:, 1] == 0)
    fx, fz = ijk[floor, 0], ijk[floor, 2]
    h = h[floor, 0]
    # under the blocker's centre every line to the light crosses it: umbra
    centre = (fx >= 15) & (fx <= 16) & (fz >= 15) & (fz <= 16)
    assert np.all(h[centre] == 0)
    # far from it, nothing is in the way: the exact light
    far = (np.abs(fx - 15.5) > 12) | (np.abs(fz - 15.5) > 12)
    ratio = h[far] / _exact(ijk[floor][far])
    assert np.abs(np.median(ratio) - 1) < 0.01
    # the penumbra's light lies between
    ring = (~centre) & (np.abs(fx - 15.5) < 4) & (np.abs(fz - 15.5) < 4)
    assert np.all(h[ring] < _exact(ijk[floor][ring]))


def test_near_creases_takes_the_26_neighbours():
    ijk = np.array([[5, 5, 5], [6, 6, 6], [7, 7, 7], [4, 5, 6], [3, 5, 5]])
    crease = np.array([True, False, False, False, False])
    assert near_creases(ijk, crease).tolist() == [True, True, False, True, False]
    assert not near_creases(ijk, np.zeros(5, bool)).any()


@slow
def test_a_panel_over_a_black_floor_gets_its_exact_direct_light(tmp_path):
    config = lighting.panel_over_black_floor(tmp_path, resolution=32, radius=8, samples=256)
    r = pipeline.run(config, tmp_path / "job", verbose=False)
    ratio = lighting.floor_direct_error(pipeline.open(r.job_dir))
    lo, hi = np.percentile(ratio, [5, 95])
    assert 0.98 < lo and hi < 1.02 and abs(ratio.mean() - 1) < 0.005, (lo, hi, ratio.mean())
    lines = lighting.panel_over_black_floor(tmp_path / "lines", resolution=32, radius=8, direct="lines")
    r = pipeline.run(lines, tmp_path / "lines" / "job", verbose=False)
    ratio_lines = lighting.floor_direct_error(pipeline.open(r.job_dir))
    # the lines alias: their spread is wider
    assert np.percentile(ratio_lines, 95) - np.percentile(ratio_lines, 5) > hi - lo
