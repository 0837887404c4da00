"""Emitter voxels that shoot their light (workers.shoot): the factor at the receiver, and the power delivered."""

import numpy as np
import pytest

from workers.buried import OPEN
from workers.bundles import DirectionWeights, Shot, VoxelSet
from workers.lines import quantize_normals
from workers.octree import build_octree, depth_for, morton_order
from workers.propagate import direction_weights, weight_scales
from workers.shoot import centre_factor, shoot_lines, shot_irradiance
from workers.sphere import discrete_sphere

DIMS = (48, 24, 48)


def scene(light, light_normal, floor_y=2, half=20):
    """A (2 half + 1)^2 floor facing up at height ``floor_y``, and one light voxel; ids in Morton order."""
    cells = [(i, floor_y, k) for i in range(24 - half, 25 + half) for k in range(24 - half, 25 + half)] + [light]
    normals = [(0.0, 1.0, 0.0)] * (len(cells) - 1) + [light_normal]
    ijk = np.asarray(cells, np.int32)
    nrm = np.asarray(normals, np.float64)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    order = morton_order(ijk)
    ijk, nrm = ijk[order], nrm[order]
    depth = depth_for(DIMS)
    x = int(np.flatnonzero((ijk == light).all(axis=1))[0])
    return ijk, quantize_normals(nrm), build_octree(ijk, depth), depth, x


def shoot(ijk, nq, children, depth, x, radius=20, area=None):
    offsets, solid = discrete_sphere(radius)
    wdir = direction_weights(offsets, solid)
    scale, _ = weight_scales(nq, offsets, solid, True)
    ids = np.array([x], np.int64)
    hits = shoot_lines(children, depth, np.asarray(DIMS, np.int64), ijk, nq, np.zeros(len(ijk), np.int8), offsets, ids)
    emit = np.zeros((len(ijk), 3))
    emit[x] = 100.0
    area = np.ones(len(ijk)) if area is None else area  # axis-aligned surfaces: one voxel^2 each
    out = np.zeros((len(ijk), 3))
    vox = VoxelSet(ijk, nq, np.zeros(len(ijk), np.int8))
    sent = shot_irradiance(Shot(ids, hits), DirectionWeights(offsets, wdir), vox, scale, emit, area,
                           np.full(len(ijk), OPEN, np.int8), out)
    return out, sent, hits


def test_a_line_straight_down_takes_the_light_at_the_receivers_centre():
    # from (24, 10, 24) down to the floor voxel (24, 2, 24): the line enters its cube
    # at 7.5 voxels, its centre is 8 voxels away, so the factor is (7.5 / 8)^2
    ijk, nq, _, _, x = scene((24, 10, 24), (0.0, -1.0, 0.0))
    y = int(np.flatnonzero((ijk == (24, 2, 24)).all(axis=1))[0])
    assert centre_factor(x, y, 0, -3, 0, ijk, nq) == pytest.approx((7.5 / 8) ** 2, rel=1e-12)


def test_a_line_into_the_side_of_a_receivers_outline_counts_only_above_its_surface():
    # a light two voxels off the floor's -x edge (4, 2, 24) and one above, facing +x
    ijk, nq, _, _, x = scene((2, 3, 24), (1.0, 0.0, 0.0))
    y = int(np.flatnonzero((ijk == (4, 2, 24)).all(axis=1))[0])
    # (5, -4, 0) enters the edge's cube through its side at height 1.8, under the
    # floor's plane (2), which it crossed before: it passed beside the floor
    assert centre_factor(x, y, 5, -4, 0, ijk, nq) == 0.0
    # (5, -2, 0) enters at 2.4 (t = 0.3), above the plane: K(centre) / K(entry point)
    d, p = np.array([2.0, -1.0, 0.0]), 0.3 * np.array([5.0, -2.0, 0.0])
    assert centre_factor(x, y, 5, -2, 0, ijk, nq) == pytest.approx(kernel(d) / kernel(p), rel=1e-9)


def kernel(q):
    # cos(theta) cos(theta') / r^2 from the light (normal +x) to a point q away, on the floor (normal +y)
    return q[0] * -q[1] / (q @ q) ** 2


def test_a_light_over_a_floor_gives_each_voxel_its_point_to_centre_irradiance():
    # The light 8 voxels over a 41 x 41 floor: what the floor gets, summed, is what
    # E cos cos / (pi r^2) from the light's centre to the floor voxels' centres gives
    # Measured 1.0067; without the factor 1.0154 (the floor voxels' near faces, half a
    # voxel nearer the light).
    ijk, nq, children, depth, x = scene((24, 10, 24), (0.0, -1.0, 0.0))
    out, sent, _ = shoot(ijk, nq, children, depth, x)
    floor = np.arange(len(ijk)) != x
    d = ijk[floor].astype(np.float64) - ijk[x]
    r2 = (d * d).sum(axis=1)
    exact = 100.0 * (d[:, 1] ** 2) / (r2 * np.pi * r2)  # cos theta = cos theta' = |d_y| / r
    got = out[floor, 0]
    print(f"floor: {got.sum():.4f} against {exact.sum():.4f} ({got.sum() / exact.sum():.4f})")
    assert got.sum() == pytest.approx(exact.sum(), rel=0.01)
    # what was delivered is what the floor got (areas are 1 voxel^2 here)
    assert sent[0] == pytest.approx(got.sum(), rel=1e-12)
    # and near the light's foot, where the near faces matter most: the 9 x 9 voxels
    # under it got 1.0091 (1.0981 without the factor)
    near = (np.abs(d[:, 0]) <= 4) & (np.abs(d[:, 2]) <= 4)
    assert got[near].sum() == pytest.approx(exact[near].sum(), rel=0.03)


def test_the_light_goes_by_the_areas_of_shooter_and_receiver():
    # a voxel standing for twice the surface sends twice the power; a receiver standing
    # for twice the surface gets the same power over twice the area (half the irradiance)
    ijk, nq, children, depth, x = scene((24, 10, 24), (0.0, -1.0, 0.0))
    out, sent, _ = shoot(ijk, nq, children, depth, x)
    area = np.ones(len(ijk))
    area[x] = 2.0
    floor = np.flatnonzero(np.arange(len(ijk)) != x)
    area[floor[::2]] = 3.0
    out2, sent2, _ = shoot(ijk, nq, children, depth, x, area=area)
    assert sent2[0] == pytest.approx(2 * sent[0], rel=1e-12)
    assert np.allclose(out2[floor, 0], 2 * out[floor, 0] / area[floor], rtol=1e-12, atol=0)
    assert sent2[0] == pytest.approx((out2[:, 0] * area).sum(), rel=1e-12)


def test_a_light_facing_away_lights_nothing():
    # facing up, from under... the floor is below it: every line goes up and leaves the grid
    ijk, nq, children, depth, x = scene((24, 10, 24), (0.0, 1.0, 0.0))
    out, sent, hits = shoot(ijk, nq, children, depth, x)
    assert (hits[0][hits[0] != -2] == -1).all()  # all traced lines miss
    assert not out.any() and not sent.any()


def test_a_line_that_meets_a_surface_from_behind_delivers_nothing():
    # the light under the floor, facing up: its lines meet the floor's back
    ijk, nq, children, depth, x = scene((24, 0, 24), (0.0, 1.0, 0.0), floor_y=2)
    out, sent, hits = shoot(ijk, nq, children, depth, x)
    assert (hits[0] >= 0).sum() > 1000  # the floor is met, from behind
    assert not out.any() and not sent.any()
