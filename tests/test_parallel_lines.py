"""Visibility by families of parallel lines (workers/parallel_lines.py) against its definition."""

import numba
import numpy as np
import pytest

from tests import naive
from reference.scenes import box_shell
from tests.test_lines import random_scene, tilted_plane
from workers.lines import MISS
from workers.octree import build_octree, depth_for
from workers.parallel_lines import (
    BACK_HIT,
    _move_rem,
    _next_code,
    axis_layouts,
    direction_pairs,
    line_frame,
    link_lines,
    neighbour_lists,
    remainders,
    trace_pairs,
    voxel_major,
)
from workers.buried import back_weight_rows
from workers.bundles import Chunk, DirectionPairs, DirectionWeights, Gathered, Octree, RowScratch, SweepTerms, VoxelSet
from workers.propagate import (
    direction_weights,
    finish_jacobi,
    gather_chunk,
    jacobi_rows,
    pair_sky,
    pair_weights,
    sky_table,
    weight_scales,
)
from workers.sphere import discrete_sphere
from workers.visibility import front_counts


def grid_step(code, A, B, C, sB, sC):
    """A forward step code of ``_next_code`` as a grid offset (3,), restated from its definition."""
    frame = {0: (0, 0, 1), 1: (0, 1, 0), 2: (0, 1, -1), 3: (1, 0, 0)}[int(code)]
    step = np.zeros(3, np.int64)
    step[A], step[B], step[C] = frame[0], sB * frame[1], sC * frame[2]
    return step


def with_ends(entries, counts):
    """A copy of trace_pairs' streams with each row's unused tail (never written) set to -7, for comparisons."""
    out = entries.copy()
    for j, k in enumerate(counts.sum(axis=1)):
        out[j, k:] = -7
    return out


def trace_all(ijk, nq, crease, dims, offsets, threads=2):
    """All streams of a scene, decoded: ``{(pair, sign): hits}`` in voxel id order.

    Traced with int16 copies of ijk and nq, as the visibility stage does, so
    the tests compile the kernel for the types the pipeline runs (one compile
    of trace_pairs is most of the fast tier's time), and the naive reference
    checks the narrow inputs.
    """
    dims = np.asarray(dims, np.int64)
    depth = depth_for(dims)
    children = build_octree(ijk, depth)
    pairs = direction_pairs(offsets)
    vox = VoxelSet(ijk, nq, crease)
    traced = VoxelSet(ijk.astype(np.int16), nq.astype(np.int16), crease)
    entries, counts = trace_pairs(neighbour_lists(Octree(children, depth, dims), vox), dims, traced,
                                  DirectionPairs(offsets, pairs), 0, len(pairs), axis_layouts(ijk, dims), threads)
    assert entries.shape == (len(pairs), len(ijk))
    entries = with_ends(entries, counts)
    # each pair's stream holds I(x, v) for v . n_x > 0 and I(x, -v) for v . n_x < 0, in id order
    out = {}
    for j in range(len(pairs)):
        v = offsets[pairs[j, 0]].astype(np.int64)
        dot = nq.astype(np.int64) @ v
        # the counts are the front voxels of v and of -v
        assert counts[j].tolist() == [(dot > 0).sum(), (dot < 0).sum()]
        stream = entries[j, : counts[j].sum()].astype(np.int64)
        flagged = (stream >= 0) & (stream & BACK_HIT != 0)
        stream = np.where(flagged, stream ^ BACK_HIT, stream)
        side = dot[dot != 0]
        # BACK_HIT marks exactly the hits met from behind: the line's direction
        # (v or -v) against the hit's normal, v . n_y > 0
        hit = stream >= 0
        facing = np.sign(side)[hit] * (nq[stream[hit]].astype(np.int64) @ v)
        assert np.array_equal(flagged[hit], facing > 0)
        assert stream.max(initial=-1) < len(ijk)
        out[j, 0], out[j, 1] = stream[side > 0], stream[side < 0]
    return pairs, counts, entries, out


def test_pairs_are_opposite_and_cover_the_sphere():
    offsets, _ = discrete_sphere(9)
    pairs = direction_pairs(offsets)
    assert 2 * len(pairs) == len(offsets)
    assert sorted(pairs.ravel().tolist()) == list(range(len(offsets)))
    assert (offsets[pairs[:, 0]] == -offsets[pairs[:, 1]]).all()
    dom = np.abs(offsets[pairs[:, 0]]).argmax(axis=1)
    assert (offsets[pairs[:, 0]][np.arange(len(pairs)), dom] > 0).all()


@pytest.mark.parametrize("radius", [3, pytest.param(7, marks=pytest.mark.slow)])
def test_lines_partition_the_grid_and_every_prefix_is_6_connected(radius):
    # every cell of a full grid is a voxel: the links are the lines themselves
    dims = np.array([9, 8, 10], np.int64)
    ijk = np.argwhere(np.ones(dims, bool)).astype(np.int32)
    ids = np.full(tuple(dims), -1)
    ids[tuple(ijk.T)] = np.arange(len(ijk))
    layout = axis_layouts(ijk, dims)
    offsets, _ = discrete_sphere(radius)
    n = len(ijk)
    last = np.empty((dims.sum() + 2) ** 2, np.int32)
    nxt, prv = np.empty(n, np.int32), np.empty(n, np.int32)
    for i, _ in direction_pairs(offsets):
        v = offsets[i].astype(np.int64)
        A, B, C, a, b, c, sB, sC = line_frame(*v)
        link_lines(tuple(v), dims, layout, last, nxt, prv)
        rem = np.array([remainders(*p, A, B, C, a, b, c, sB, sC) for p in ijk.astype(np.int64).tolist()])
        assert (rem >= 0).all() and (rem[:, 0] < a + b).all() and (rem[:, 1] < a + c).all()
        assert (prv[nxt[nxt >= 0]] == np.flatnonzero(nxt >= 0)).all()  # links are mutual
        starts = np.flatnonzero(prv < 0)
        seen = 0
        for s in starts:
            line, x = [s], s
            while nxt[x] >= 0:
                code = _next_code(rem[x, 0], rem[x, 1], a, b, c, True)
                step = grid_step(code, A, B, C, sB, sC)
                # the remainders say where the next cell is, both ways
                back = _move_rem(code, True, rem[x, 0], rem[x, 1], a, b, c)
                cell = ijk[x] + step
                if ((cell >= 0) & (cell < dims)).all():  # else the line leaves the grid there
                    assert tuple(ijk[nxt[x]]) == tuple(cell), (v, ijk[x], cell)
                    assert tuple(rem[nxt[x]]) == back
                    assert _next_code(*back, a, b, c, False) == code
                x = nxt[x]
                line.append(x)
            cells = ijk[line].astype(np.int64)
            # each cell touches (6-neighbour) an earlier one: every prefix is 6-connected
            for k in range(1, len(cells)):
                assert (np.abs(cells[:k] - cells[k]).sum(axis=1) == 1).any(), (v, cells[: k + 1])
            # one or two values of each other axis per slab of the dominant one
            for ua in np.unique(cells[:, A]):
                sl = cells[cells[:, A] == ua]
                assert len(np.unique(sl[:, B])) <= 2 and len(np.unique(sl[:, C])) <= 2
            seen += len(line)
        assert seen == n  # each voxel on exactly one line


@pytest.mark.parametrize("seed", [0, 1, pytest.param(2, marks=pytest.mark.slow)])
def test_trace_pairs_equals_the_definition(seed):
    ijk, nq, crease, ids = random_scene(seed)
    offsets, _ = discrete_sphere(4)
    pairs, counts, _, got = trace_all(ijk, nq, crease, ids.shape, offsets)
    occupied = ids >= 0
    checked = 0
    # the naive walk is plain Python and slow on all 67 pairs: every fourth
    # pair on one scene, every sixth on the others, keeps the fast tier fast
    for j, (i, _) in enumerate(pairs):
        if j % (6 if seed else 4):
            continue
        plus, minus = naive.parallel_line_hits(occupied, ids, ijk, nq, crease, tuple(int(c) for c in offsets[i]))
        for k, want in ((0, plus), (1, minus)):
            assert counts[j, k] == len(want)
            assert got[j, k].tolist() == [want[x] for x in sorted(want)], (offsets[i], k)
            checked += len(want)
    assert checked > (15_000 if seed == 0 else 10_000)  # 17,451 (seed 0), 12,236 and 12,440 (seeds 1, 2)


def test_remainders_wider_than_a_byte():
    # The key remainders (< a + b) are computed where the walk needs them, not
    # stored per voxel, so they may exceed a byte: directions whose remainders
    # need more than a byte (a + b or a + c > 128, as on a sphere of R >= 91),
    # against the definition.
    ijk, nq, crease, ids = random_scene(1)
    # positive on the dominant axis, so direction_pairs pairs each with its opposite; every dominant axis
    front = np.array([[100, 99, 3], [97, -5, 96], [-7, 90, -89], [95, -93, -94], [66, 64, 65], [-3, 99, 100]], np.int32)
    offsets = np.concatenate([front, -front])
    pairs, _, _, got = trace_all(ijk, nq, crease, ids.shape, offsets, threads=1)
    assert pairs[:, 0].tolist() == list(range(len(front)))
    occupied = ids >= 0
    for j, (i, _) in enumerate(pairs):
        a, b, c = sorted(np.abs(offsets[i]).tolist(), reverse=True)
        assert max(a + b, a + c) > 128
        plus, minus = naive.parallel_line_hits(occupied, ids, ijk, nq, crease, tuple(int(c) for c in offsets[i]))
        for k, want in ((0, plus), (1, minus)):
            assert len(want) > 0 and got[j, k].tolist() == [want[x] for x in sorted(want)], (offsets[i], k)


@pytest.mark.slow
def test_thread_count_does_not_change_the_store():
    ijk, nq, crease, ids = random_scene(4)
    offsets, _ = discrete_sphere(5)
    one = trace_all(ijk, nq, crease, ids.shape, offsets, threads=1)[2]
    two = trace_all(ijk, nq, crease, ids.shape, offsets, threads=3)[2]
    assert np.array_equal(one, two)


def test_closed_box_has_no_leaks():
    ijk, nq, crease = box_shell(12)
    offsets, _ = discrete_sphere(8)
    _, counts, _, got = trace_all(ijk, nq, crease, (14, 14, 14), offsets)
    hits = np.concatenate(list(got.values()))
    assert len(hits) == counts.sum() > 0
    assert not (hits == MISS).any()
    # and no line sees its own start
    assert (hits >= 0).all()


def test_tilted_plane_never_sees_itself():
    ijk, nq = tilted_plane()
    offsets, _ = discrete_sphere(12)
    _, counts, _, got = trace_all(ijk, nq, np.zeros(len(ijk), np.int8), (30, 30, 30), offsets)
    # the back side (v . n < 0) is not the plane's to see either: only misses
    assert counts[:, 0].sum() > 0
    assert all((h == MISS).all() for h in got.values())


@pytest.mark.slow  # a fresh, uncached compile of the whole shard kernel
def test_parallel_pass_is_integer_only():
    # a fresh, serial compile of the linking pass and of the whole shard kernel: no float in numba's type map
    ijk, nq, crease = box_shell(4)
    dims = np.array([6, 6, 6], np.int64)
    layout = axis_layouts(ijk, dims)
    offsets, _ = discrete_sphere(2)
    pairs = direction_pairs(offsets)
    children = build_octree(ijk, 3)
    vox = VoxelSet(ijk, nq, crease)
    nb = neighbour_lists(Octree(children, 3, dims), vox)
    for fn, args in (
        (trace_pairs, (nb, dims, vox, DirectionPairs(offsets, pairs), 0, len(pairs), layout, 1)),
    ):
        fresh = numba.njit(fn.py_func)
        fresh(*args)
        cres = fresh.overloads[fresh.signatures[0]]
        types = {str(t) for t in cres.type_annotation.typemap.values()}
        assert types and not any("float" in t or "complex" in t for t in types), types


def test_chunk_gather_equals_the_row_sweep():
    # the same I(x, v) laid out as the walk's rows gives the same Jacobi sweep,
    # also when the stored chunks cut voxel rows (37 entries: most chunks do)
    ijk, nq, crease, ids = random_scene(5)
    n = len(ijk)
    offsets, solid = discrete_sphere(4)
    pairs, _, entries, got = trace_all(ijk, nq, crease, ids.shape, offsets)
    # rows are in sphere order of the front directions
    dots = nq.astype(np.int64) @ offsets.astype(np.int64).T  # (N, D)
    col = np.cumsum(dots > 0, axis=1) - 1
    rows = np.full((n, int(front_counts(nq, offsets).max())), -2, np.int32)
    fill = np.zeros(n, np.int64)
    for j, (dp, dm) in enumerate(pairs):
        for k, d, xs in ((0, dp, np.flatnonzero(dots[:, dp] > 0)), (1, dm, np.flatnonzero(dots[:, dp] < 0))):
            rows[xs, col[xs, d]] = got[j, k]
            fill[xs] += 1
    assert (fill == front_counts(nq, offsets)).all()
    # the gather keeps a row's weights while the normal stays the same: the
    # floor and the wall give runs of one normal, the random voxels none
    same = (nq[1:] == nq[:-1]).all(axis=1)
    assert 100 < same.sum() < n - 100
    rng = np.random.default_rng(0)
    b = rng.random((n, 3))
    emit, rho = rng.random((n, 3)), 0.9 * rng.random((n, 3))
    # a sky of its own along every direction: the two layouts must look up the same one
    background = rng.random((len(offsets), 3))
    scale, _ = weight_scales(nq, offsets, solid, True)
    wdir = direction_weights(offsets, solid)
    # some rows see only themselves, some themselves on their back hits (workers.buried)
    buried = np.where(rng.random(n) < 0.3, rng.integers(1, 3, n), 0).astype(np.int8)
    back_rows = back_weight_rows(rows, 0, nq, offsets, solid)
    want = np.empty_like(b)
    vox = VoxelSet(ijk, nq, crease)
    terms = SweepTerms(scale, emit, rho, sky_table(background, len(offsets)), buried)
    jacobi_rows(rows, 0, vox, DirectionWeights(offsets, wdir), terms, b, want)
    # voxel_major and gather_chunk get the int16 normals the parallel stage
    # passes them (pipeline.stages.parallel, .sweeps): the types the pipeline
    # runs, compiled once for the suite
    nq16 = nq.astype(np.int16)
    vox16 = VoxelSet(ijk, nq16, crease)
    backs = []
    for chunk in (37, 1 << 20):
        # two shards of pairs, as the stage stores them, each gathered chunk by chunk
        acc = np.zeros((2, n, 3))
        own = np.zeros((2, n))
        half = len(pairs) // 2
        for t, (p0, p1) in enumerate(((0, half), (half, len(pairs)))):
            stored, heads, shard_back = voxel_major(entries[p0:p1], nq16, DirectionPairs(offsets, pairs), p0, p1,
                                                    chunk, 2, solid)
            backs.append(shard_back)
            weights = pair_weights(pairs, p0, p1, offsets, wdir)
            for k in range(len(heads)):
                part = stored[k * chunk : (k + 1) * chunk]
                scratch = RowScratch(np.empty(len(weights.v)), np.empty(len(weights.v), np.int64))
                gather_chunk(Chunk(part, len(part), heads[k, 0], heads[k, 1]), weights, vox16, b,
                             pair_sky(pairs, p0, p1, background), buried, Gathered(acc[t], own[t]), scratch)
        got_b = np.empty_like(b)
        finish_jacobi(acc, own, emit, rho, scale, got_b)
        assert np.allclose(got_b, want, rtol=1e-12, atol=1e-12), chunk
    # the back-hit weight (workers.buried) of the two layouts, against numpy
    # over every (x, v): cos * A(v) where I(x, v) has v . n_y > 0
    back = backs[-2] + backs[-1]  # the two shards of the last chunk size
    y = np.take_along_axis(rows, np.clip(col, 0, None), axis=1)  # (N, D) I(x, v) where v is a front direction
    nqf = nq.astype(np.float64)
    cos = dots / (np.linalg.norm(nqf, axis=1)[:, None] * np.linalg.norm(offsets.astype(np.float64), axis=1)[None, :])
    meets_back = (dots > 0) & (y >= 0) & (np.einsum("dk,ndk->nd", offsets.astype(np.float64), nqf[np.clip(y, 0, None)]) > 0)
    expect = (np.where(meets_back, cos, 0.0) * solid[None, :]).sum(axis=1)
    assert meets_back.any() and np.allclose(back, expect, rtol=1e-12, atol=1e-15)
    assert np.allclose(back_rows, expect, rtol=1e-12, atol=1e-15)


def test_voxel_major_is_each_voxels_row_in_pair_order():
    ijk, nq, crease, ids = random_scene(6)
    offsets, solid = discrete_sphere(5)
    pairs, counts, entries, got = trace_all(ijk, nq, crease, ids.shape, offsets)
    total = counts.sum()
    chunk = 53
    nq16 = nq.astype(np.int16)  # the parallel stage's type (see test_chunk_gather_equals_the_row_sweep)
    stored, heads, back = voxel_major(entries, nq16, DirectionPairs(offsets, pairs), 0, len(pairs), chunk, 3, solid)
    one = voxel_major(entries, nq16, DirectionPairs(offsets, pairs), 0, len(pairs), chunk, 1, solid)
    # whatever the thread count, bit for bit
    assert np.array_equal(one[0], stored) and np.array_equal(one[1], heads) and np.array_equal(one[2], back)
    # restated: walk the voxels, and for each the pairs in order, taking the
    # next entry of that pair's v or -v stream
    dots = (nq.astype(np.int64) @ offsets[pairs[:, 0]].astype(np.int64).T).tolist()  # (N, P)
    nxt = {key: 0 for key in got}
    want = []
    for x in range(len(ijk)):
        for j, dot in enumerate(dots[x]):
            if dot:
                side = 0 if dot > 0 else 1
                want.append(int(got[j, side][nxt[j, side]]))
                nxt[j, side] += 1
    assert stored.tolist() == want and len(want) == total
    # each chunk's head: the voxel of its first entry, and that voxel's entries before it
    row_of = np.repeat(np.arange(len(ijk)), (np.array(dots) != 0).sum(axis=1))
    assert len(heads) == -(-total // chunk)
    for k, (x, skip) in enumerate(heads):
        assert row_of[k * chunk] == x
        assert skip == k * chunk - np.searchsorted(row_of, x)
