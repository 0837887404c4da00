"""Numeric pieces of the stages that are not kernels: emission weights, rims, crease normals, shards."""

import numpy as np
import pytest
import trimesh

from pipeline.stages.visibility import shard_ranges
from workers.emission import emission_weights, emitter_rims
from workers.grid import grid_for_bounds
from workers.voxelize import voxelize


def voxel_power(tris, normal, grid):
    ijk, vnormal, material, centred, spread, covered, share = voxelize(
        grid.to_grid(tris), np.broadcast_to(normal, tris.shape).copy(), np.zeros(len(tris), np.int32),
        np.ones(1, np.int32), np.array(grid.dims), with_centred=True,
    )
    assert covered.sum() * grid.h**2 == pytest.approx(0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1).sum())
    area = 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1).sum()
    material, rim, rim_area = emitter_rims(grid.to_grid(tris), np.zeros(len(tris), np.int32), np.ones((1, 3)), ijk,
                                           material, vnormal, grid.dims)
    weight = emission_weights(vnormal, covered, share, np.zeros(len(ijk), np.int8), material, np.array([area]), grid.h,
                              rim=rim, rim_area=rim_area)
    column = grid.h**2 / np.abs(vnormal.astype(np.float64)).max(axis=1)
    return (weight * column).sum(), weight, centred


@pytest.mark.parametrize("tilt, shift", [(0.0, 0.0), (0.35, 0.31), (0.8, 0.77)])
def test_free_standing_emitter_keeps_its_power(tilt, shift):
    # a 13.7 x 9.3 light, tilted: covered voxels emit fully, the partly covered ring not at all
    c, s = np.cos(tilt), np.sin(tilt)
    quad = np.array([[0, 0, 0], [13.7, 0, 0], [13.7, 9.3 * c, 9.3 * s], [0, 9.3 * c, 9.3 * s]]) + [2.3 + shift, 2.1, 2.7]
    tris = np.array([quad[[0, 1, 2]], quad[[0, 2, 3]]])
    normal = np.cross(quad[1] - quad[0], quad[3] - quad[0])
    normal /= np.linalg.norm(normal)
    power, weight, centred = voxel_power(tris, normal, grid_for_bounds([0, 0, 0], [20, 20, 20], 20))
    assert (weight >= 0).all() and (weight <= 1).all()
    assert np.median(weight[centred]) == 1.0
    # the voxels along the outline emit the light's exact area in them
    assert power == pytest.approx(13.7 * 9.3, rel=1e-6)  # float32 normals


@pytest.mark.parametrize("diagonal", [0, 1])
def test_light_with_its_corners_on_pixel_centres_keeps_its_power(diagonal):
    # a 6 x 4 light whose corners are pixel centres: a corner's pixel is a quarter of a pixel of
    # light, whichever diagonal splits the quad (two triangles meet at two of the corners)
    grid = grid_for_bounds([0, 0, 0], [20, 20, 20], 20)  # pixel centres at whole coordinates
    quad = np.array([[3.0, 3.0, 5.0], [9.0, 3.0, 5.0], [9.0, 7.0, 5.0], [3.0, 7.0, 5.0]])
    tris = np.array([quad[[0, 1, 2]], quad[[0, 2, 3]]] if diagonal == 0 else [quad[[0, 1, 3]], quad[[1, 2, 3]]])
    power, weight, _ = voxel_power(tris, np.array([0.0, 0.0, 1.0]), grid)
    assert power == pytest.approx(24.0, rel=1e-6)
    assert np.allclose(sorted(weight[weight < 1])[:4], 0.25)  # the four corners


@pytest.mark.parametrize("corner", [(5.2, 5.3, 5.1), (5.4, 5.05, 5.1)])
def test_light_smaller_than_a_voxel_keeps_its_power(corner):
    # area 0.045 voxel^2, with (second case) or without a pixel centre inside
    tri = np.array([[corner, np.add(corner, (0.3, 0, 0)), np.add(corner, (0, 0.3, 0))]])
    grid = grid_for_bounds([0, 0, 0], [10, 10, 10], 10)
    power, weight, centred = voxel_power(tri, np.array([0.0, 0.0, 1.0]), grid)
    assert power == pytest.approx(0.045, rel=1e-6)


def test_light_in_a_ceiling_keeps_its_power_wherever_it_sits():
    # the Cornell case: a light coplanar with its ceiling, at 20 random offsets against the grid;
    # by pixel centres alone its area would be rounded to whole pixels (up to +-2.4% on the Cornell box)
    rng = np.random.default_rng(3)
    w, h = 6.3, 4.1
    grid = grid_for_bounds([0, 0, 0], [33, 33, 11], 33)
    claimed = 0
    for _ in range(20):
        x0, y0 = 8.0 + rng.random(2) * 10.0
        q = lambda a: np.array([a[0], a[1], a[2]])
        quads = [[[1.2, 1.4, 5.5], [31.1, 1.4, 5.5], [31.1, 30.8, 5.5], [1.2, 30.8, 5.5]],
                 [[x0, y0, 5.5], [x0 + w, y0, 5.5], [x0 + w, y0 + h, 5.5], [x0, y0 + h, 5.5]]]
        tris = np.array([[q(c[0]), q(c[1]), q(c[2])] for c in quads] + [[q(c[0]), q(c[2]), q(c[3])] for c in quads])
        tmat = np.array([0, 1, 0, 1], np.int32)
        ijk, vnormal, material, centred, spread, covered, share = voxelize(
            grid.to_grid(tris), np.broadcast_to([0.0, 0.0, 1.0], tris.shape).copy(), tmat,
            np.array([0, 1], np.int32), np.array(grid.dims), with_centred=True,
        )
        exitance = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
        by_centres = material
        material, rim, rim_area = emitter_rims(grid.to_grid(tris), tmat, exitance, ijk, material, vnormal, grid.dims)
        mesh_area = np.array([29.9 * 29.4 - w * h, w * h])
        weight = emission_weights(vnormal, covered, share, np.zeros(len(ijk), np.int8), material, mesh_area, grid.h,
                                  rim=rim, rim_area=rim_area)
        assert weight[material == 1].sum() == pytest.approx(w * h, rel=1e-6)
        # the light claims the ceiling's voxels along its rim: exactly the columns it overlaps
        cols = {(int(a), int(b)) for a, b, _ in ijk[material == 1]}
        (u0, v0), (u1, v1) = ((np.array(c) - np.asarray(grid.origin)[:2]) / grid.h for c in ((x0, y0), (x0 + w, y0 + h)))
        assert cols == {(a, b) for a in range(int(u0), int(u1) + 1) for b in range(int(v0), int(v1) + 1)}
        claimed += int((by_centres[material == 1] != 1).sum())
    assert claimed > 0  # the ceiling's pixel centres had decided some of those voxels


def test_closed_box_emits_everywhere_fully():
    box = trimesh.creation.box(bounds=[[0, 0, 0], [1, 1, 1]])
    box.invert()
    tris = box.triangles
    grid = grid_for_bounds([0, 0, 0], [1, 1, 1], 24)
    ijk, normal, material, centred, spread, covered, share = voxelize(
        grid.to_grid(tris), np.repeat(box.face_normals[:, None], 3, axis=1),
        np.zeros(len(tris), np.int32), np.ones(1, np.int32), np.array(grid.dims), with_centred=True,
    )
    crease = (spread < 0.95).astype(np.int8)
    weight = emission_weights(normal, covered, share, crease, material, np.array([6.0]), 1 / 24)
    assert np.allclose(weight, 1.0)


def test_shards_cover_every_voxel_once():
    ranges = shard_ranges(10_001, 4096)
    assert [r[0] for r in ranges] == [0, 1, 2]
    assert ranges[0][1] == 0 and ranges[-1][2] == 10_001
    assert all(a[2] == b[1] for a, b in zip(ranges, ranges[1:]))


def test_crease_normals_are_the_mean_normal_of_the_surface_in_the_cube():
    # every voxel of a small grid against the clipped areas summed triangle by triangle
    # (every triangle counts, whatever its material)
    from workers.coverage import clipped_area, crease_normals

    rng = np.random.default_rng(1)
    dims = np.array([9, 8, 7])
    tri = rng.random((12, 3, 3)) * (dims - 1) + 0.5
    ijk = np.stack(np.meshgrid(*[np.arange(d) for d in dims], indexing="ij"), -1).reshape(-1, 3).astype(np.int32)
    select = rng.random(len(ijk)) < 0.7
    total, area = crease_normals(tri, ijk, select, dims)
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    want_a = np.zeros(len(ijk))
    want_n = np.zeros((len(ijk), 3))
    for v in np.flatnonzero(select):
        for t in range(len(tri)):
            # int64 corners, as the kernels that call it pass them: one compile
            a = clipped_area(np.ascontiguousarray(tri[t]), *ijk[v].astype(np.int64))
            want_a[v] += a
            want_n[v] += a * fn[t]
    assert want_a.sum() > 20  # the triangles cross many selected cubes
    assert np.allclose(area, want_a, atol=1e-12) and np.allclose(total, want_n, atol=1e-12)


def test_block_edge_voxels_point_the_way_their_surface_does():
    # A block whose top sits 0.1 voxel into a layer: the voxels of that layer along its
    # side hold 0.1 voxel^2 of side per voxel^2 of top at most.  Their normals follow the
    # areas in the cube (workers.emission.crease_voxel_normals), not the voxelizer's count
    # of samples, which gave the top and the side equal say.
    from workers.emission import CREASE_COS, crease_voxel_normals

    grid = grid_for_bounds(np.zeros(3), np.array([1.0, 1.0, 1.0]), 20)
    # (no face on a grid plane, where the cubes on both sides would claim it)
    lo = np.array([0.2 + 0.37 * grid.h, 0.1 + 0.6 * grid.h, 0.3 + 0.21 * grid.h])
    hi = np.array([0.7 + 0.43 * grid.h, 0.5 + 0.1 * grid.h, 0.8 + 0.29 * grid.h])
    box = trimesh.creation.box(bounds=[lo, hi])
    tris = grid.to_grid(box.triangles)
    fn = np.asarray(box.face_normals)
    cn = np.repeat(fn[:, None, :], 3, axis=1)
    ijk, normal, material, centred, spread, covered, share = voxelize(
        tris, cn, np.zeros(len(tris), np.int32), np.zeros(1, np.int32), np.array(grid.dims), with_centred=True)
    crease = (spread < CREASE_COS).astype(np.int8)
    fixed = crease_voxel_normals(tris, ijk, normal, crease, grid.dims)
    assert crease.sum() > 20
    from workers.coverage import clipped_area

    worst_before = worst_after = 1.0
    for v in np.flatnonzero(crease):
        mean = sum(clipped_area(np.ascontiguousarray(t), *ijk[v].astype(np.int64)) * n for t, n in zip(tris, fn))
        mean = mean / np.linalg.norm(mean)
        worst_before = min(worst_before, float(normal[v] @ mean))
        worst_after = min(worst_after, float(fixed[v] @ mean))
    assert worst_after > 1 - 1e-6
    assert worst_before < 0.9  # the voxelizer's normal was more than 25 degrees off somewhere
    assert np.array_equal(fixed[crease == 0], normal[crease == 0])


def test_a_crease_between_two_materials_takes_both_surfaces():
    # A floor (material 0, normal +y) meeting a wall (material 1, normal +x) at a concave
    # edge through the centres of the voxels (1, 1, k).  The edge voxel is the floor's, but
    # its normal comes from both surfaces in its cube (0.5 voxel^2 each): from the floor
    # alone it lay in the wall's plane, and lines ran along the floor out through the wall.
    from workers.emission import crease_voxel_normals

    def quad(a, b, c, d):
        return [np.array([a, b, c], float), np.array([a, c, d], float)]

    floor = quad((1.5, 1.5, 0), (1.5, 1.5, 10), (10, 1.5, 10), (10, 1.5, 0))   # normal +y
    wall = quad((1.5, 1.5, 0), (1.5, 10, 0), (1.5, 10, 10), (1.5, 1.5, 10))    # normal +x
    tris = np.array(floor + wall)
    assert np.cross(tris[0, 1] - tris[0, 0], tris[0, 2] - tris[0, 0])[1] > 0
    assert np.cross(tris[2, 1] - tris[2, 0], tris[2, 2] - tris[2, 0])[0] > 0
    ijk = np.array([[1, 1, 5], [4, 1, 5]], np.int32)       # the edge voxel, and a floor voxel off the edge
    normal = np.array([[0, 1, 0], [0, 1, 0]], np.float32)  # as the voxelizer might leave them
    fixed = crease_voxel_normals(tris, ijk, normal, np.array([1, 0], np.int8), (12, 12, 12))
    assert np.allclose(fixed[0], [np.sqrt(0.5), np.sqrt(0.5), 0], atol=1e-6)
    assert np.array_equal(fixed[1], normal[1])  # not a crease voxel: untouched
