"""Visibility by families of parallel discrete lines (Chatelier and Malgouyres, 2006).

The paper's walk (``workers.lines``) traces one line per voxel and direction,
so its cost grows with the line length.  Here the lines of one direction are
a *partition* of the grid: every cell belongs to exactly one line of the
family, the surface voxels of a line are linked to their successor in one
pass over the voxels, and I(x, v) is the successor of x on its line (I(x, -v)
its predecessor).  One direction pair costs O(N), whatever the scene's size.

The family of direction ``v``.  Write v in coordinates ``u = s * p`` (``s``
the signs of v, so all of v's components are >= 0) with ``A`` the dominant
axis (ties: the lowest) and ``B < C`` the two others, ``a = |v_A| >= b =
|v_B|, c = |v_C|``.  A cell ``u`` lies on line ``(k1, k2)`` with

    k1 = floor((b u_A - a u_B) / (a + b)),   k2 = floor((c u_A - a u_C) / (a + c))

the two projections on the planes (A, B) and (A, C) are 2D standard (4-connected)
arithmetic lines of thickness ``a + b`` and ``a + c``, and in every slab ``u_A``
a line holds a run of one or two values of ``u_B`` and one or two of ``u_C``.
Cells of a line are ordered by ``u_A``, then ``u_B``, then ``u_C``: every
prefix of a line is 6-connected, so a line cannot cross a 6-separating surface
without meeting one of its voxels (the property the paper's walk has by
construction).  Only integer arithmetic is used.

Own-surface rule and first step.  The same rules as the walk, with the walk's
"first cell after x" replaced by the next cell of x's line (occupied or not):

* a voxel y met on the line is skipped when it belongs to x's own surface
  (``v . n_y > 0``, ``n_x . n_y >= 1/2``, y's centre less than 1.5 voxels above
  x's tangent plane; see ``workers.lines``);
* when the next cell of the line is empty and lies behind x's tangent plane
  (more than half a voxel, any depth on a crease), x sees the occupied
  neighbour facing the line most squarely (``workers.lines._blocking_neighbour``).

Layout of the output (one shard = a batch of direction pairs).  The pass
traces pair by pair (:func:`trace_pairs`: one stream a pair, in a row of N
entries, over every voxel not tangent to v, I(x, v) where ``v . nq_x > 0``,
I(x, -v) where ``< 0``, a hit met from behind flagged by ``BACK_HIT``), and :func:`voxel_major`
then turns the streams into the stored layout: for each voxel x in id
order, its entries for the shard's pairs in pair order (the pairs with
``v . nq_x != 0``, the flags stripped), so a shard row is the walk's rows cut
to the shard's directions.  Voxel-major because neighbouring directions of one
voxel often see the very same voxel: lz4 finds those repeats, which one
stream a pair (or a direction) stored after the other keeps apart.  The
propagation then reads a chunk as a run of whole or partial rows, gathered
straight after decoding while it is in cache.  Ids, not deltas between
consecutive hits: lz4 finds the repeats in ids better than in deltas.
"""

import warnings

import numpy as np
from numba import prange
from numba.core.errors import NumbaPerformanceWarning

from workers.buried import back_weight, is_back
from workers.bundles import AxisLayouts, LineFrame, Neighbours
from workers.jit import index, kernel
from workers.lines import MISS, NORMAL_SCALE, into_solid, own_surface, voxel_at
from workers.octree import EMPTY, locate

# Flag bit of a trace entry whose line meets its hit y from behind (v . n_y > 0,
# ``workers.buried``).  The trace has just read n_y for the own-surface test;
# with the flag, ``voxel_major`` need not read every hit's normal again, at
# random, to sum the back-hit weights.  It strips the flag: stored rows hold plain ids.
# Ids stay below it (the stage checks N < 2**30).
BACK_SHIFT = 30
BACK_HIT = 1 << BACK_SHIFT


def direction_pairs(offsets):
    """Pair each direction with its opposite.

    Parameters
    ----------
    offsets : (D, 3) int32, a centrally symmetric direction set (the discrete sphere)

    Returns
    -------
    pairs : (P, 2) int32, sphere indices ``(i, j)`` with ``offsets[j] == -offsets[i]``
        and ``offsets[i]`` positive on its dominant axis; P = D / 2, in the
        sphere order of the first members.
    """
    off = np.asarray(offsets, np.int64)
    index = {tuple(v): d for d, v in enumerate(off.tolist())}
    pairs = []
    for d, v in enumerate(off.tolist()):
        dom = int(np.argmax(np.abs(v)))  # argmax returns the lowest axis on ties
        if v[dom] > 0:
            opposite = index.get(tuple(-x for x in v))
            if opposite is None:
                raise ValueError(f"direction {v} has no opposite in the direction set")
            pairs.append((d, opposite))
    if 2 * len(pairs) != len(off):
        raise ValueError("direction set is not centrally symmetric")
    return np.array(pairs, np.int32).reshape(-1, 2)


def axis_layouts(ijk, dims):
    """Voxels sorted for the line passes, once per dominant axis.

    For dominant axis A (others B < C), voxels are sorted by (p_A, p_B, p_C);
    a *row* is a run of equal (p_A, p_B), a *slab* a run of equal p_A.

    Returns
    -------
    AxisLayouts (``workers.bundles``): order, row_start, row_b, slab_row and
    order_c, p_C of each voxel in that order: the linking pass reads it in a
    run instead of ijk at random.
    """
    ijk = np.asarray(ijk, np.int64)
    n = len(ijk)
    dims = [int(d) for d in dims]
    orders, starts, bs, slabs = [], [], [], []
    for a in range(3):
        b, c = [x for x in range(3) if x != a]
        o = np.lexsort((ijk[:, c], ijk[:, b], ijk[:, a]))
        pa, pb = ijk[o, a], ijk[o, b]
        new_row = np.ones(n, bool)
        if n:
            new_row[1:] = (pa[1:] != pa[:-1]) | (pb[1:] != pb[:-1])
        first = np.flatnonzero(new_row)
        orders.append(o.astype(np.int32))
        starts.append(np.append(first, n).astype(np.int32))
        bs.append(pb[first].astype(np.int32))
        row_pa = pa[first]
        slabs.append(np.searchsorted(row_pa, np.arange(max(dims) + 1)).astype(np.int32))
    rmax = max(len(s) for s in starts)
    row_start = np.full((3, rmax), n, np.int32)
    row_b = np.zeros((3, rmax - 1 if rmax else 0), np.int32)
    slab_row = np.stack(slabs)
    for a in range(3):
        row_start[a, : len(starts[a])] = starts[a]
        row_b[a, : len(bs[a])] = bs[a]
        # slabs past the last voxel point at the row count of this axis
        slab_row[a] = np.minimum(slab_row[a], len(starts[a]) - 1)
    order = np.ascontiguousarray(np.stack(orders))
    order_c = np.zeros(order.shape, np.int16 if max(dims) < 2**15 else np.int32)
    for a in range(3):
        order_c[a] = ijk[order[a], 2 if a < 2 else 1]  # C: the larger of the other two axes
    return AxisLayouts(order, row_start, row_b, np.ascontiguousarray(slab_row), order_c)


@kernel(inline="always")
def _frame(v0, v1, v2):
    # dominant axis A (lowest on ties), B < C the others, signs s, magnitudes a >= b, c
    m0, m1, m2 = abs(v0), abs(v1), abs(v2)
    if m0 >= m1 and m0 >= m2:
        A, B, C = 0, 1, 2
    elif m1 >= m2:
        A, B, C = 1, 0, 2
    else:
        A, B, C = 2, 0, 1
    return A, B, C


@kernel(inline="always")
def _comp(v0, v1, v2, axis):
    return v0 if axis == 0 else (v1 if axis == 1 else v2)


@kernel(inline="always")
def line_frame(v0, v1, v2):
    """The frame of direction v's lines, a LineFrame (``workers.bundles``): axes, magnitudes and signs."""
    A, B, C = _frame(v0, v1, v2)
    a = np.int64(abs(_comp(v0, v1, v2, A)))
    b = np.int64(abs(_comp(v0, v1, v2, B)))
    c = np.int64(abs(_comp(v0, v1, v2, C)))
    sB = np.int64(1 if _comp(v0, v1, v2, B) >= 0 else -1)
    sC = np.int64(1 if _comp(v0, v1, v2, C) >= 0 else -1)
    return LineFrame(A, B, C, a, b, c, sB, sC)


@kernel
def link_lines(v, dims, layouts, last, nxt, prv):
    """Link every voxel to its neighbours on its line of direction v (one O(N) pass).

    Parameters
    ----------
    v : (v0, v1, v2) int64, the direction, positive on its dominant axis
    dims : (3,) int64 grid shape
    layouts : AxisLayouts from :func:`axis_layouts` (the dominant axis's is read)
    last : (L,) int32 scratch, L >= (dims_A + dims_B + 2) * (dims_A + dims_C + 2)
    nxt, prv : (N,) int32, out: next / previous voxel on the line, -1 at its ends
    """
    v0, v1, v2 = v
    A, B, C, a, b, c, sB, sC = line_frame(v0, v1, v2)
    order = layouts.order[A]
    row_start = layouts.row_start[A]
    row_b = layouts.row_b[A]
    slab_row = layouts.slab_row[A]
    order_c = layouts.order_c[A]
    w1 = a + b
    w2 = a + c
    dA = dims[A]
    dB = dims[B]
    dC = dims[C]
    # ranges of the line keys over the grid (u_B = sB p_B, u_C = sC p_C)
    ub_hi = dB - 1 if sB > 0 else 0
    ub_lo = 0 if sB > 0 else 1 - dB
    uc_hi = dC - 1 if sC > 0 else 0
    uc_lo = 0 if sC > 0 else 1 - dC
    k1_lo = (-a * ub_hi) // w1
    k1_hi = (b * (dA - 1) - a * ub_lo) // w1
    k2_lo = (-a * uc_hi) // w2
    k2_hi = (c * (dA - 1) - a * uc_lo) // w2
    n2 = k2_hi - k2_lo + 1
    nlines = (k1_hi - k1_lo + 1) * n2
    last[:nlines] = -1
    # The keys of every p_B and p_C of the current slab, kept up to date
    # slab by slab (g1 and g2 grow by b and c) instead of one integer
    # division per voxel: a 64-bit division costs more than the rest of a
    # voxel's linking.  k1 - k1_lo and k2 - k2_lo stay >= 0.
    key1 = np.empty(dB, np.int64)
    rem1 = np.empty(dB, np.int64)
    key2 = np.empty(dC, np.int64)
    rem2 = np.empty(dC, np.int64)
    _first_slab_keys(key1, rem1, -a * sB, w1)
    _first_slab_keys(key2, rem2, -a * sC, w2)
    for ua in range(dA):
        if ua > 0:
            _next_slab_keys(key1, rem1, b, w1)
            _next_slab_keys(key2, rem2, c, w2)
        r_lo = slab_row[ua]
        r_hi = slab_row[ua + 1]
        for rr in range(r_hi - r_lo):
            row = r_lo + rr if sB > 0 else r_hi - 1 - rr
            qb = index(row_b[row])
            k1 = key1[qb]
            e_lo = row_start[row]
            e_hi = row_start[row + 1]
            base = (k1 - k1_lo) * n2 - k2_lo
            for ee in range(e_hi - e_lo):
                e = e_lo + ee if sC > 0 else e_hi - 1 - ee
                y = order[index(e)]
                iy = index(y)
                line = index(base + key2[index(order_c[index(e)])])
                p = last[line]
                prv[iy] = p
                nxt[iy] = -1
                if p >= 0:
                    nxt[index(p)] = y
                last[line] = y


@kernel(inline="always")
def _first_slab_keys(key, rem, step, width):
    # key and remainder of g = step * q over width, q = 0 .. len(key) - 1 (slab u_A = 0)
    for q in range(key.shape[0]):
        g = step * q
        key[q] = g // width
        rem[q] = g - key[q] * width


@kernel(inline="always")
def _next_slab_keys(key, rem, grow, width):
    # the same one slab on: g grows by grow < width, so the key by 0 or 1
    for q in range(key.shape[0]):
        r = rem[q] + grow
        if r >= width:
            r -= width
            key[q] += 1
        rem[q] = r


@kernel(inline="always")
def remainders(p0, p1, p2, A, B, C, a, b, c, sB, sC):
    """``r1, r2``: the remainders of cell p's two line keys (``0 <= r1 < a + b``, ``0 <= r2 < a + c``).

    ``g1 = b u_A - a u_B = (a + b) k1 + r1``, ``g2 = c u_A - a u_C = (a + c)
    k2 + r2`` (floor division), from which :func:`_next_code` walks the
    line cell by cell.  Computed here, by two divisions, rather than kept by
    the linking pass: only the walk near x needs them, and few entries walk,
    while keeping them would cost a write at random per voxel and direction
    pair.
    """
    pA = p0 if A == 0 else (p1 if A == 1 else p2)
    pB = p0 if B == 0 else (p1 if B == 1 else p2)
    pC = p0 if C == 0 else (p1 if C == 1 else p2)
    return (b * pA - a * sB * pB) % (a + b), (c * pA - a * sC * pC) % (a + c)


@kernel(inline="always")
def _next_code(r1, r2, a, b, c, forward):
    # Step code from a cell of a line to the next (forward) or previous cell,
    # in the line's frame: 0 = +C, 1 = +B, 2 = +B - C, 3 = +A (negated
    # backwards), from the cell's key remainders.  Forward: u_C + 1 if it
    # is still on this slab's run; else the next row's first u_C; else the
    # next slab, whose runs start where this slab's end (standard lines).
    if forward:
        if r2 >= a:
            return 0
        if r1 >= a:
            return 1 if r2 >= c else 2
        return 3
    if r2 < c:
        return 0
    if r1 < b:
        return 1 if r2 < a else 2
    return 3


@kernel(inline="always")
def _move_rem(code, forward, r1, r2, a, b, c):
    # the remainders of the cell one step on (g1 = b u_A - a u_B, g2 = c u_A - a u_C)
    s = 1 if forward else -1
    if code == 0:
        return r1, r2 - s * a
    if code == 1:
        return r1 - s * a, r2
    if code == 2:
        return r1 - s * a, r2 + s * a
    return r1 + s * b, r2 + s * c


@kernel(inline="always")
def _resolve(x, forward, v0, v1, v2, link, ijk, nq, crease, nb_start, nb_ids, A, B, C, a, b, c, sB, sC):
    # I(x, v) from the links of x's line (see the module docstring).
    #
    # This and the helpers it inlines (_chase, _seen, _flagged,
    # _frame_offset, _facing_neighbour, remainders, workers.lines.voxel_at,
    # own_surface, into_solid) run once per entry of the store and take their
    # arrays and scalars one by one, not as bundles (workers.bundles): in
    # this loop numba's code for arrays reached through a tuple costs time
    # (the trace's speed: python -m bench.trace).
    ix = index(x)
    x0, x1, x2, n0, n1, n2 = voxel_at(x, ijk, nq)
    y = link[ix]
    # Near x, walk the line cell by cell: a cell of a line can lie up to
    # about a voxel off the continuous line, so near a crease or a wall's edge
    # the line may slip out behind x's tangent plane through a cell next to x,
    # or next to the own-surface voxels it passes along the crease.  The
    # first empty cell behind the plane sends the line to the neighbour of x
    # that blocks it, if one faces it.  Near = within one cell (26-neighbour)
    # of x or of the last own-surface voxel passed.
    #
    # The walk differs from the plain chase only where it returns a blocking
    # neighbour: a voxel with no neighbour in its list (most of a flat
    # surface, see neighbour_lists) gets the chase's answer either way, so
    # it skips the walk.  So does a line none of whose cells can be behind.
    walk = nb_start[index(x + 1)] > nb_start[ix]
    beyond = False
    # (set on every path: numba's parallel pass fails on names bound in one branch only)
    threshold = r1 = r2 = nA = nB = nC = np.int64(0)
    if walk:
        threshold = np.int64(0 if crease[ix] else -NORMAL_SCALE)
        r1, r2 = remainders(x0, x1, x2, A, B, C, a, b, c, sB, sC)
        # In the line's frame (u = s * p: A, B, C with v's signs), where a step
        # is +-1 on one axis (or +-(B - C)).  nA, nB, nC: x's normal in that frame.
        nA = n0 if A == 0 else (n1 if A == 1 else n2)
        nB = sB * (n0 if B == 0 else (n1 if B == 1 else n2))
        nC = sC * (n0 if C == 0 else (n1 if C == 1 else n2))
        # A cell D (from x, in the frame) of x's line has the keys of x's:
        # e1 = b D_A - a D_B lies in [-r1, a + b - 1 - r1] and e2 = c D_A -
        # a D_C in [-r2, a + c - 1 - r2], so its height over the tangent plane is
        #
        #     a (D . n) = D_A (a n_A + b n_B + c n_C) - (e1 n_B + e2 n_C),
        #
        # whose first term is |v . n| per slab walked (D_A has the sign of
        # v . n on the way the walk goes).  ``depth`` bounds a (-D . n) over
        # the cells of the walk's first slab, where D_B only moves the walk's
        # way (e1 <= 0 forward, >= 0 backward), and ``deeper`` over all later
        # slabs; a cell is behind where 2 a (D . n) < a threshold.  Most
        # entries have no neighbour listed or fail this test, and few walks
        # find a blocker: the walk is the exception.
        vn = abs(a * nA + b * nB + c * nC)
        if forward:
            depth = -r1 * nB if nB < 0 else np.int64(0)
        else:
            depth = (a + b - 1 - r1) * nB if nB > 0 else np.int64(0)
        e1 = (a + b - 1 - r1) * nB if nB > 0 else -r1 * nB
        e2 = (a + c - 1 - r2) * nC if nC > 0 else -r2 * nC
        beyond = 2 * (e1 + e2 - vn) > -threshold * a
        walk = beyond or 2 * (depth + e2) > -threshold * a
    # the last voxel of x's own surface passed (workers.lines.into_solid)
    a0, a1, a2 = x0, x1, x2
    # one _chase call site: it is inlined, and each copy adds to the compile time
    if walk:
        g = 1 if forward else -1
        searched = False
        dA = 0
        dB = 0
        dC = 0
        pA = 0
        pB = 0
        pC = 0
        yA, yB, yC = _frame_offset(y, ijk, x0, x1, x2, A, B, C, sB, sC)
        while True:
            code = _next_code(r1, r2, a, b, c, forward)
            r1, r2 = _move_rem(code, forward, r1, r2, a, b, c)
            if code == 0:
                dC += g
            elif code == 1:
                dB += g
            elif code == 2:
                dB += g
                dC -= g
            else:
                if not beyond:
                    break  # out of the first slab: no cell from here on is behind
                dA += g
            if abs(dA - pA) > 1 or abs(dB - pB) > 1 or abs(dC - pC) > 1:
                break
            if y >= 0 and dA == yA and dB == yB and dC == yC:
                if not own_surface(y, v0, v1, v2, n0, n1, n2, x0, x1, x2, ijk, nq):
                    return _seen(x, y, v0, v1, v2, a0, a1, a2, ijk, nq)
                iy = index(y)
                a0, a1, a2 = np.int64(ijk[iy, 0]), np.int64(ijk[iy, 1]), np.int64(ijk[iy, 2])
                y = link[iy]
                yA, yB, yC = _frame_offset(y, ijk, x0, x1, x2, A, B, C, sB, sC)
                pA = dA
                pB = dB
                pC = dC
            elif not searched and 2 * (dA * nA + dB * nB + dC * nC) < threshold:
                searched = True
                blocker = _facing_neighbour(x, v0, v1, v2, nb_start, nb_ids, nq)
                if blocker >= 0:
                    return blocker
    return _chase(x, y, v0, v1, v2, n0, n1, n2, x0, x1, x2, a0, a1, a2, link, ijk, nq)


@kernel(inline="always")
def _chase(x, y, v0, v1, v2, n0, n1, n2, x0, x1, x2, a0, a1, a2, link, ijk, nq):
    # The first voxel from y on (y included) along the links that is not on
    # the own surface of x (cell x0..x2, normal n0..n2), MISS past the line's
    # end; a0..a2: the last own-surface voxel passed so far (x to begin with).
    while y >= 0:
        iy = index(y)
        if not own_surface(y, v0, v1, v2, n0, n1, n2, x0, x1, x2, ijk, nq):
            return _seen(x, y, v0, v1, v2, a0, a1, a2, ijk, nq)
        a0, a1, a2 = np.int64(ijk[iy, 0]), np.int64(ijk[iy, 1]), np.int64(ijk[iy, 2])
        y = link[iy]
    return MISS


@kernel(inline="always")
def _seen(x, y, v0, v1, v2, a0, a1, a2, ijk, nq):
    # the entry for a line from x that meets y: x itself where it went straight
    # into a solid (workers.lines.into_solid), else y; flagged if met from
    # behind, x included (v . n_x > 0: the buried rule counts it as the back
    # hit it was, as the walk's rows do)
    return _flagged(into_solid(x, y, v0, v1, v2, a0, a1, a2, ijk, nq), v0, v1, v2, nq)


@kernel(inline="always")
def _flagged(y, v0, v1, v2, nq):
    # hit y >= 0 of a line along v, with BACK_HIT set where the line meets it
    # from behind (workers.buried.is_back; n_y was just read by the
    # own-surface test: in cache).  The flag is shifted in, not set in a
    # branch: a branch here costs the trace about what the flag saves in
    # voxel_major (python -m bench.trace).
    return y | (np.int64(is_back(v0, v1, v2, nq, y)) << BACK_SHIFT)


@kernel(inline="always")
def _frame_offset(y, ijk, x0, x1, x2, A, B, C, sB, sC):
    # ijk[y] - x in the line's frame (0s for y < 0: never compared then)
    if y < 0:
        return np.int64(0), np.int64(0), np.int64(0)
    iy = index(y)
    e0 = np.int64(ijk[iy, 0]) - x0
    e1 = np.int64(ijk[iy, 1]) - x1
    e2 = np.int64(ijk[iy, 2]) - x2
    tA = e0 if A == 0 else (e1 if A == 1 else e2)
    tB = sB * (e0 if B == 0 else (e1 if B == 1 else e2))
    tC = sC * (e0 if C == 0 else (e1 if C == 1 else e2))
    return tA, tB, tC


@kernel(inline="always")
def _facing_neighbour(x, v0, v1, v2, nb_start, nb_ids, nq):
    # the occupied 26-neighbour of x that faces the line most squarely
    # (smallest v . n_y < 0, first in scan order on ties), -1 if none
    best = -1
    best_dot = np.int64(0)
    for k in range(nb_start[x], nb_start[x + 1]):
        y = nb_ids[k]
        dot = v0 * nq[y, 0] + v1 * nq[y, 1] + v2 * nq[y, 2]
        if dot < best_dot:
            best = y
            best_dot = dot
    return best


@kernel(parallel=True)
def neighbour_lists(octree, vox):
    """Occupied 26-neighbours of every voxel that may block its lines, CSR: a Neighbours (``workers.bundles``).

    ``octree``: the Octree; ``vox``: the VoxelSet (ijk, nq int32).

    In scan order (d0, d1, d2 each -1, 0, 1): the order of the blocking
    neighbour's tie rule.  Neighbours with the voxel's own integer normal
    are left out (they never face its lines), so most voxels of a flat
    surface have none; cheaper than 26 octree lookups for every line.
    """
    children, depth, dims = octree
    ijk, nq = vox.ijk, vox.nq
    n = ijk.shape[0]
    count = np.zeros(n + 1, np.int64)
    for x in prange(n):
        c = 0
        for d in range(27):
            y = _neighbour(children, depth, dims, ijk, nq, x, d)
            if y >= 0:
                c += 1
        count[x + 1] = c
    start = np.cumsum(count)
    ids = np.empty(start[n], np.int32)
    for x in prange(n):
        k = start[x]
        for d in range(27):
            y = _neighbour(children, depth, dims, ijk, nq, x, d)
            if y >= 0:
                ids[k] = y
                k += 1
    return Neighbours(start, ids)


@kernel(inline="always")
def _neighbour(children, depth, dims, ijk, nq, x, d):
    # id of the voxel at x + (d // 9 - 1, d // 3 % 3 - 1, d % 3 - 1), -1 if empty, outside or x
    if d == 13:
        return -1
    y0 = np.int64(ijk[x, 0]) + d // 9 - 1
    y1 = np.int64(ijk[x, 1]) + (d // 3) % 3 - 1
    y2 = np.int64(ijk[x, 2]) + d % 3 - 1
    if y0 < 0 or y1 < 0 or y2 < 0 or y0 >= dims[0] or y1 >= dims[1] or y2 >= dims[2]:
        return -1
    leaf, _, _, _, _ = locate(children, depth, y0, y1, y2)
    if leaf == EMPTY:
        return -1
    # a neighbour with x's very normal never faces a line in x's front
    # hemisphere (v . n_y = v . n_x > 0): leave it out, most of a flat surface's are
    if nq[leaf, 0] == nq[x, 0] and nq[leaf, 1] == nq[x, 1] and nq[leaf, 2] == nq[x, 2]:
        return -1
    # nor one x lies behind ((y - x) . n_y > 0, the far face of a wall one voxel
    # thick): it never blocks x's lines (workers.lines._blocking_neighbour)
    if (y0 - ijk[x, 0]) * nq[leaf, 0] + (y1 - ijk[x, 1]) * nq[leaf, 1] + (y2 - ijk[x, 2]) * nq[leaf, 2] > 0:
        return -1
    return leaf


@kernel(parallel=True)
def trace_pairs(neighbours, dims, vox, directions, p0, p1, layouts, threads):
    """Visibility entries of direction pairs ``p0 .. p1-1`` (one shard).

    Parameters
    ----------
    neighbours : Neighbours, occupied 26-neighbours, from :func:`neighbour_lists`
    dims : (3,) int64 grid shape
    vox : VoxelSet (``workers.bundles``): ijk, nq (N, 3) int32 (or int16), crease (N,) int8
    directions : DirectionPairs: offsets (D, 3) int32 directions, pairs (P, 2)
        int32 from :func:`direction_pairs`
    p0, p1 : int, the shard's pairs
    layouts : AxisLayouts from :func:`axis_layouts`
    threads : int, pairs are dealt round-robin to this many workers, each
        with its own scratch (deterministic output whatever the scheduling)

    Returns
    -------
    entries : (p1 - p0, N) int32, pair j's stream in the first
        ``counts[j].sum()`` places of row j (see the module docstring): hit
        ids, with ``BACK_HIT`` set on the hits a line meets from behind, or
        MISS.  A row of N holds any pair's stream (a voxel has at most one
        entry a pair), so the streams need no counting pass beforehand.
    counts : (p1 - p0, 2) int64, the entries of v and of -v (front voxels
        ``v . nq > 0`` and ``< 0``) of each pair
    """
    n = vox.nq.shape[0]
    npairs = p1 - p0
    entries = np.empty((npairs, n), np.int32)
    counts = np.zeros((npairs, 2), np.int64)
    # the parallel loop only deals the workers; their work is one serial
    # kernel (_trace_worker): numba compiles a parallel loop's body several
    # times over, and this body is the largest of the project.  The loop
    # index is int64 where numba types the loop and uint64 where it lowers
    # it: cast, the worker is compiled for one signature, not two.
    for t in prange(threads):
        _trace_worker(np.int64(t), threads, neighbours, dims, vox, directions, p0, layouts, entries, counts)
    return entries, counts


# parallel=True on a kernel with no parallel loop: numba then runs its array
# analysis, which proves the walk's indices in range and drops their
# wrap-around fix-ups; compiled without it this serial kernel traced about
# twice as slowly (python -m bench.trace). numba warns that it found nothing
# to parallelize, which is the point here.
warnings.filterwarnings("ignore", message=r"(?s).*no transformation for parallel execution.*parallel_lines\.py",
                        category=NumbaPerformanceWarning)


@kernel(parallel=True)
def _trace_worker(t, threads, neighbours, dims, vox, directions, p0, layouts, entries, counts):
    # pairs t, t + threads, ... of trace_pairs, with this worker's own scratch
    ijk, nq, crease = vox
    nb_start, nb_ids = neighbours
    offsets, pairs = directions
    n = nq.shape[0]
    npairs = entries.shape[0]
    lines_cap = (dims[0] + dims[1] + dims[2] + 2) ** 2
    last = np.empty(lines_cap, np.int32)
    nxt = np.empty(n, np.int32)
    prv = np.empty(n, np.int32)
    for j in range(t, npairs, threads):
        d = pairs[p0 + j, 0]
        v0 = np.int64(offsets[d, 0])
        v1 = np.int64(offsets[d, 1])
        v2 = np.int64(offsets[d, 2])
        A, B, C, a, b, c, sB, sC = line_frame(v0, v1, v2)
        link_lines((v0, v1, v2), dims, layouts, last, nxt, prv)
        pos = 0
        front = 0
        for x in range(n):
            ix = index(x)
            dot = v0 * nq[ix, 0] + v1 * nq[ix, 1] + v2 * nq[ix, 2]
            if dot > 0:
                h = _resolve(x, True, v0, v1, v2, nxt, ijk, nq, crease, nb_start, nb_ids, A, B, C,
                             a, b, c, sB, sC)
                entries[j, index(pos)] = h
                pos += 1
                front += 1
            elif dot < 0:
                h = _resolve(x, False, -v0, -v1, -v2, prv, ijk, nq, crease, nb_start, nb_ids, A, B, C,
                             a, b, c, sB, sC)
                entries[j, index(pos)] = h
                pos += 1
        counts[j, 0] = front
        counts[j, 1] = pos - front


@kernel(parallel=True)
def voxel_major(entries, nq, directions, p0, p1, chunk, threads, solid_angle):
    """The stored layout of a shard from the pair streams of :func:`trace_pairs`, and its back-hit weights.

    Parameters
    ----------
    entries : (p1 - p0, >= N) int32, the streams of :func:`trace_pairs`, one
        a row (``BACK_HIT`` flags included)
    nq : (N, 3) int integer normals
    directions : DirectionPairs (``workers.bundles``): offsets (D, 3) int32, pairs (P, 2) int32
    p0, p1 : int, the shard's pairs
    chunk : int, entries per stored chunk; threads : int, voxel ranges transposed in parallel
    solid_angle : (D,) float64 sr, the directions' weights A(v)

    Returns
    -------
    rows : (E,) int32, all the streams' entries: for each voxel in id order its entries for pairs
        ``p0 .. p1-1`` with ``v . nq_x != 0``, in pair order.
    heads : (ceil(E / chunk), 2) int64, for each chunk the voxel of its first
        entry and how many of that voxel's entries lie in earlier chunks.
    back : (N,) float64, for each voxel the sum of ``cos(theta) A(v)`` over
        this shard's lines that meet a surface from behind (``workers.buried``),
        summed in pair order.  Taken while the entries pass through here on
        their way into the rows, cheaper than a pass of its own over the
        rows; the trace's ``BACK_HIT`` flags spare reading every hit's normal.
    """
    offsets, pairs = directions
    n = nq.shape[0]
    m = p1 - p0
    vv = np.empty((m, 3), np.int64)
    for j in range(m):
        for a in range(3):
            vv[j, a] = offsets[pairs[p0 + j, 0], a]
    bounds = np.linspace(0, n, threads + 1).astype(np.int64)
    # entries of each voxel, and of each pair inside each voxel range
    per_voxel = np.zeros(n, np.int64)
    per_range = np.zeros((threads, m), np.int64)
    for t in prange(threads):
        for x in range(bounds[t], bounds[t + 1]):
            c = 0
            ix = index(x)
            for j in range(m):
                ij = index(j)
                if vv[ij, 0] * nq[ix, 0] + vv[ij, 1] * nq[ix, 1] + vv[ij, 2] * nq[ix, 2] != 0:
                    per_range[t, ij] += 1
                    c += 1
            per_voxel[ix] = c
    row_start = np.zeros(n + 1, np.int64)
    for x in range(n):
        row_start[x + 1] = row_start[x] + per_voxel[x]
    total = row_start[n]
    rows = np.empty(total, np.int32)
    back = np.zeros(n)
    # Voxels in blocks whose rows fill about 256 kB, and in each block the
    # pairs one after the other: each pair's entries are read in a run and
    # written into rows that stay in cache, rather than running over the
    # voxels with all m streams in step.  256 kB so that the block and the
    # streams' runs fit together in a 1 MB L2 cache.
    block = max(64, (1 << 16) // max(m, 1))
    for t in prange(threads):
        pos = np.zeros(m, np.int64)  # next entry of each stream, from this range's first voxel on
        for j in range(m):
            for u in range(t):
                pos[j] += per_range[u, j]
        fill = np.empty(block, np.int64)
        norm = np.empty(block)  # |n_x|
        vlen = np.empty(m)  # |v|
        for j in range(m):
            vlen[j] = np.sqrt(np.float64(vv[j, 0] * vv[j, 0] + vv[j, 1] * vv[j, 1] + vv[j, 2] * vv[j, 2]))
        for xb in range(bounds[t], bounds[t + 1], block):
            xe = min(xb + block, bounds[t + 1])
            for x in range(xb, xe):
                fill[x - xb] = row_start[x]
                n0 = np.int64(nq[x, 0])
                n1 = np.int64(nq[x, 1])
                n2 = np.int64(nq[x, 2])
                norm[x - xb] = np.sqrt(np.float64(n0 * n0 + n1 * n1 + n2 * n2))
            for j in range(m):
                ij = index(j)
                w_plus = solid_angle[index(pairs[p0 + j, 0])]
                w_minus = solid_angle[index(pairs[p0 + j, 1])]
                for x in range(xb, xe):
                    ix = index(x)
                    dot = vv[ij, 0] * nq[ix, 0] + vv[ij, 1] * nq[ix, 1] + vv[ij, 2] * nq[ix, 2]
                    if dot != 0:
                        f = index(x - xb)
                        y = entries[ij, index(pos[ij])]
                        if y >= 0 and y & BACK_HIT:
                            # the entry is I(x, v) where v . n_x > 0, I(x, -v) where < 0
                            y ^= BACK_HIT
                            back[ix] += back_weight(abs(dot), norm[f], vlen[ij], w_plus if dot > 0 else w_minus)
                        rows[index(fill[f])] = y
                        fill[f] += 1
                        pos[ij] += 1
    n_chunks = (total + chunk - 1) // chunk
    heads = np.empty((n_chunks, 2), np.int64)
    for c in range(n_chunks):
        # the last voxel whose row starts at or before the chunk's first
        # entry (empty rows share their start with the next one)
        x = np.searchsorted(row_start, c * chunk, side="right") - 1
        heads[c, 0] = x
        heads[c, 1] = c * chunk - row_start[x]
    return rows, heads, back
