"""Open sides of emitter voxels (workers.silhouette): which faces of their cubes stand out of their surface."""

import numpy as np

from workers.lines import quantize_normals
from workers.octree import build_octree, depth_for, morton_order
from workers.silhouette import open_sides


def voxel_set(cells, normal=(0.0, 1.0, 0.0)):
    ijk = np.asarray(cells, np.int32)
    ijk = ijk[morton_order(ijk)]
    depth = depth_for((16, 16, 16))
    nq = quantize_normals(np.tile(np.asarray(normal, np.float64) / np.linalg.norm(normal), (len(ijk), 1)))
    return ijk, nq, build_octree(ijk, depth), depth


def sides_of(cells, normal=(0.0, 1.0, 0.0)):
    ijk, nq, children, depth = voxel_set(cells, normal)
    sides = open_sides(ijk, nq, children, depth, np.ones(len(ijk), bool))
    return {tuple(c): int(s) for c, s in zip(ijk, sides)}, ijk, nq, sides


def bits(*faces):
    # faces as (axis, sign)
    return sum(1 << (2 * k + (0 if s > 0 else 1)) for k, s in faces)


def test_a_voxel_on_its_own_has_its_four_sides_open():
    got, *_ = sides_of([(5, 5, 5)])
    assert got[(5, 5, 5)] == bits((0, 1), (0, -1), (2, 1), (2, -1))  # never the faces across its surface (y)


def test_a_flat_panel_opens_only_its_outline():
    cells = [(i, 5, k) for i in range(3, 8) for k in range(3, 7)]
    got, *_ = sides_of(cells)
    assert got[(5, 5, 4)] == 0  # inside
    assert got[(3, 5, 4)] == bits((0, -1))  # an edge
    assert got[(7, 5, 6)] == bits((0, 1), (2, 1))  # a corner
    assert sum(v != 0 for v in got.values()) == 2 * 5 + 2 * 4 - 4


def test_a_tilted_plane_has_no_open_side_inside():
    # a naive digital plane of normal (1, 3, 0): its columns step by at most one voxel in y
    cells = [(i, 8 - (i + 1) // 3, k) for i in range(0, 12) for k in range(2, 9)]
    got, *_ = sides_of(cells, normal=(1.0, 3.0, 0.0))
    inside = [c for c in got if 0 < c[0] < 11 and 2 < c[2] < 8]
    assert inside and all(got[c] == 0 for c in inside)
    assert got[(0, 8, 5)] == bits((0, -1)) and got[(11, 4, 5)] == bits((0, 1))


def test_a_panel_set_into_a_wall_has_no_open_side():
    # a light in its ceiling (the Cornell box): the ceiling's voxels go on around it
    ceiling = [(i, 5, k) for i in range(0, 12) for k in range(0, 12)]
    ijk, nq, children, depth = voxel_set(ceiling)
    light = (ijk[:, 0] >= 4) & (ijk[:, 0] < 8) & (ijk[:, 2] >= 4) & (ijk[:, 2] < 8)
    assert not open_sides(ijk, nq, children, depth, light).any()


def test_a_surface_that_goes_on_diagonally_closes_the_side():
    # a curved surface voxelized triangle by triangle is 26-connected: across the +x
    # face the surface may go on one voxel aside in z (the sphere-interior case had 224
    # voxels opened that way by a test of the face's column alone)
    got, *_ = sides_of([(5, 5, 5), (6, 5, 6)])
    assert not got[(5, 5, 5)] & bits((0, 1)) and not got[(5, 5, 5)] & bits((2, 1))
    assert got[(5, 5, 5)] == bits((0, -1), (2, -1))
