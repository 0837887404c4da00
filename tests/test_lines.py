"""The octree (section 2.3) and the 6-connected integer line walk (section 4.1)."""

import numba
import numpy as np
import pytest

from reference.scenes import box_shell
from tests import naive
from workers.bundles import Octree, VoxelSet
from workers.lines import MISS, first_hit, line_voxels, quantize_normals
from workers.octree import EMPTY, build_octree, depth_for, locate, morton_order, occupancy_ids
from workers.sphere import discrete_sphere
from workers.visibility import front_counts, trace_rows


def random_scene(seed, dims=(24, 20, 22), fill=0.03):
    """Random voxels with random normals plus two planes, in Morton order."""
    rng = np.random.default_rng(seed)
    occ = rng.random(dims) < fill
    occ[:, 3, :] = True  # a floor
    occ[5, :, :] = True  # a wall
    ijk = np.argwhere(occ).astype(np.int32)
    ijk = ijk[morton_order(ijk)]
    normal = rng.normal(size=ijk.shape)
    normal[ijk[:, 1] == 3] = [0, 1, 0]
    normal[ijk[:, 0] == 5] = [1, 0, 0]
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    ids = np.full(dims, -1, np.int64)
    ids[tuple(ijk.T)] = np.arange(len(ijk))
    crease = (rng.random(len(ijk)) < 0.3).astype(np.int8)  # both first-step rules get exercised
    return ijk, quantize_normals(normal), crease, ids


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_octree_equals_dense_array(seed):
    ijk, _, _, ids = random_scene(seed)
    dims = ids.shape
    depth = depth_for(dims)
    children = build_octree(ijk, depth)
    # C-contiguous int64 points, as workers.silhouette passes them: the kernel compiles once
    cells = np.ascontiguousarray(np.argwhere(np.ones(dims, bool)), np.int64)
    got = occupancy_ids(children, depth, cells)
    assert np.array_equal(got, ids[tuple(cells.T)])
    # complement leaves really are empty cubes, and some are large (empty space is skipped)
    sizes = []
    for p in cells[:: 97]:
        leaf, lx, ly, lz, size = locate(children, depth, *p)
        if leaf == EMPTY:
            sizes.append(size)
            block = ids[lx : lx + size, ly : ly + size, lz : lz + size]
            assert (block == -1).all()
    assert max(sizes) >= 4


def test_octree_rejects_unsorted_or_outside():
    ijk = np.array([[3, 3, 3], [1, 1, 1]], np.int32)
    with pytest.raises(ValueError, match="Morton"):
        build_octree(ijk, 3)
    with pytest.raises(ValueError, match="lie in"):
        build_octree(np.array([[9, 0, 0]], np.int32), 3)


def test_lines_are_6_connected_and_pass_through_v():
    offsets, _ = discrete_sphere(9)
    for v in offsets:
        line = line_voxels(np.zeros(3, np.int64), v.astype(np.int64), 4 * 9 + 4)
        assert (np.abs(np.diff(line, axis=0)).sum(axis=1) == 1).all()  # one face step at a time
        assert (line == v).all(axis=1).any()  # the direction voxel itself is on the line
        # every voxel's closed cube meets the continuous half line t v, t >= 0
        for c in line:
            lo, hi = 0.0, np.inf
            for a in range(3):
                if v[a] == 0:
                    assert abs(c[a]) == 0
                    continue
                t0, t1 = sorted(((c[a] - 0.5) / v[a], (c[a] + 0.5) / v[a]))
                lo, hi = max(lo, t0), min(hi, t1)
            assert lo <= hi + 1e-12, (v, c)


def test_line_walk_equals_exact_rational_walk():
    rng = np.random.default_rng(5)
    offsets, _ = discrete_sphere(6)
    for v in offsets[rng.choice(len(offsets), 40, replace=False)]:
        start = rng.integers(-5, 5, 3)
        fast = line_voxels(start.astype(np.int64), v.astype(np.int64), 30)
        slow = naive.line_voxels(tuple(int(c) for c in start), tuple(int(c) for c in v), 30)
        assert [tuple(p) for p in fast.tolist()] == slow


@pytest.mark.parametrize("seed", [0, 1])
def test_octree_walk_equals_dense_walk(seed):
    ijk, nq, crease, ids = random_scene(seed)
    dims = np.array(ids.shape, np.int64)
    depth = depth_for(dims)
    children = build_octree(ijk, depth)
    offsets, _ = discrete_sphere(5)
    rng = np.random.default_rng(seed)
    occupied = ids >= 0
    checked = 0
    for x in rng.choice(len(ijk), 25, replace=False):
        for v in offsets:
            if int(v @ nq[x]) <= 0:
                continue
            fast = first_hit(Octree(children, depth, dims), VoxelSet(ijk, nq, crease), int(x),
                             (np.int64(v[0]), np.int64(v[1]), np.int64(v[2])))
            slow = naive.first_hit(occupied, ids, ijk, nq, crease, int(x), tuple(int(c) for c in v))
            assert fast == slow, (x, v)
            checked += 1
    assert checked > 1000


def test_trace_rows_layout():
    ijk, nq, crease, ids = random_scene(3)
    dims = np.array(ids.shape, np.int64)
    depth = depth_for(dims)
    children = build_octree(ijk, depth)
    offsets, _ = discrete_sphere(4)
    counts = front_counts(nq, offsets)
    width = int(counts.max())
    rows = trace_rows(Octree(children, depth, dims), VoxelSet(ijk, nq, crease), offsets, 10, 20, width)
    for r, x in enumerate(range(10, 20)):
        front = [v for v in offsets if int(v @ nq[x]) > 0]
        assert (rows[r, len(front):] == -2).all() and (rows[r, : len(front)] >= -1).all()
        assert rows[r, 0] == first_hit(Octree(children, depth, dims), VoxelSet(ijk, nq, crease), x,
                                       tuple(map(np.int64, front[0])))


def tilted_plane():
    """A tilted plane as a staircase of voxels in a 30^3 grid: ijk (Morton order), integer normals."""
    n = np.array([0.3, 1.0, 0.2])
    n /= np.linalg.norm(n)
    pts = [(i, int(np.floor(20 - (0.3 * i + 0.2 * k) + 0.5)), k) for i in range(30) for k in range(30)]
    ijk = np.array(pts, np.int32)
    ijk = ijk[morton_order(ijk)]
    return ijk, quantize_normals(np.tile(n, (len(ijk), 1)))


def test_flat_floor_never_sees_itself():
    # a tilted plane (a staircase of voxels): no line from it may hit it, grazing ones included
    ijk, nq = tilted_plane()
    dims = np.array([30, 30, 30], np.int64)
    depth = depth_for(dims)
    children = build_octree(ijk, depth)
    offsets, _ = discrete_sphere(12)
    width = int(front_counts(nq, offsets).max())
    hits = trace_rows(Octree(children, depth, dims), VoxelSet(ijk, nq, np.zeros(len(ijk), np.int8)), offsets, 0, len(ijk),
                      width)
    assert ((hits == MISS) | (hits == -2)).all()


def test_closed_box_has_no_leaks():
    # the inside of a voxel box: every front line of every voxel hits the box
    ijk, nq, crease = box_shell(12)
    dims = np.array([14, 14, 14], np.int64)
    depth = depth_for(dims)
    children = build_octree(ijk, depth)
    offsets, _ = discrete_sphere(8)
    width = int(front_counts(nq, offsets).max())
    hits = trace_rows(Octree(children, depth, dims), VoxelSet(ijk, nq, crease), offsets, 0, len(ijk), width)
    assert not (hits == MISS).any()


def test_visibility_pass_is_integer_only():
    # compile the walk afresh and read numba's type map: no float anywhere
    fresh = numba.njit(first_hit.py_func)
    ijk, nq, crease = box_shell(4)
    children = build_octree(ijk, 3)
    fresh(Octree(children, 3, np.array([6, 6, 6], np.int64)), VoxelSet(ijk, nq, crease), 0,
          (np.int64(1), np.int64(2), np.int64(3)))
    cres = fresh.overloads[fresh.signatures[0]]
    types = {str(t) for t in cres.type_annotation.typemap.values()}
    assert types and not any("float" in t or "complex" in t for t in types), types
