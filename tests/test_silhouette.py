"""Open sides of emitter voxels (workers.silhouette): which faces, and what share of a line's view."""

import numpy as np
import pytest

from workers.lines import quantize_normals
from workers.octree import build_octree, depth_for, morton_order
from workers.silhouette import open_side_fraction, open_sides

UP = 1  # the axis of the test surfaces' normal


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


@pytest.mark.parametrize("v", [(0, -5, 0), (3, -7, 2), (-6, -6, 1), (9, -2, -4), (1, -1, 1)])
def test_share_of_a_lone_voxel_is_what_its_cube_shows_beyond_the_surface(v):
    # a line meets a lone cube with its whole silhouette, sum |v_k| (the walk's
    # 6-connected lines), (a + b)(a + c) / a (the parallel families', a >= b, c);
    # the surface (normal y) shows |v_y|
    _, ijk, nq, sides = sides_of([(5, 5, 5)])
    a, b, c = sorted(np.abs(v), reverse=True)
    walk = open_side_fraction(*v, nq, sides, 0, False)
    family = open_side_fraction(*v, nq, sides, 0, True)
    assert walk == pytest.approx(1 - abs(v[UP]) / (a + b + c), abs=1e-12)
    assert family == pytest.approx(1 - abs(v[UP]) / ((a + b) * (a + c) / a), abs=1e-12)


def test_share_counts_only_the_open_sides_facing_the_line():
    # the panel's edge voxel at -x: lines arriving from -x see its open side, lines from +x do not
    cells = [(i, 5, k) for i in range(3, 8) for k in range(3, 7)]
    got, ijk, nq, sides = sides_of(cells)
    edge = int(np.flatnonzero((ijk == (3, 5, 4)).all(axis=1))[0])
    inner = int(np.flatnonzero((ijk == (5, 5, 4)).all(axis=1))[0])
    # v from the line's start to the voxel: +x means the start lies at -x
    assert open_side_fraction(4, -3, 0, nq, sides, edge, False) == pytest.approx(4 / 7)
    assert open_side_fraction(-4, -3, 0, nq, sides, edge, False) == 0.0
    assert open_side_fraction(4, -3, 0, nq, sides, inner, False) == 0.0
    # edge-on, along the panel: nothing of its surface shows, only the side
    assert open_side_fraction(4, 0, 1, nq, sides, edge, False) == 1.0


def test_a_surface_that_goes_on_diagonally_closes_the_side():
    # a curved surface voxelized triangle by triangle is 26-connected: across the +x
    # face the surface may go on one voxel aside in z (the sphere-interior case had 224
    # voxels opened that way by a test of the face's column alone)
    got, *_ = sides_of([(5, 5, 5), (6, 5, 6)])
    assert not got[(5, 5, 5)] & bits((0, 1)) and not got[(5, 5, 5)] & bits((2, 1))
    assert got[(5, 5, 5)] == bits((0, -1), (2, -1))
