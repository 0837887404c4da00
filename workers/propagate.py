"""Step 2 of section 4.2: one sweep of the radiosity iteration over a chunk of rows.

    B(x) = E(x) + rho(x) * s(x) * sum_j w_j(x) * B(I(x, v_j))

with ``w_j(x) = cos(theta(x, v_j)) A(v_j)`` over the front directions of x
(the same integer test ``v . nq_x > 0`` that laid out the visibility row), a
line that left the grid contributing the sky's exitance along v_j, and ``s(x)``
either ``1`` (the paper's weights) or ``1 / sum_j w_j(x)``.  The paper's sum
tends to 1 only as R grows (Lemma 1): at R = 30 a z-facing voxel sums to
1.001, enough to make a closed scene with rho near 1 gain energy, so by
default each voxel's weights are normalised to sum exactly to 1.

B is accumulated and kept in float64: a sweep adds about |Sigma_R|/2
products per voxel, and float32 would lose the small contributions of dim
indirect light next to a bright emitter.
"""

import numpy as np
from numba import prange

from workers.buried import PARTIAL, SEALED, is_back
from workers.bundles import PairWeights
from workers.jit import index, kernel
from workers.lines import MISS


def weight_scales(nq, offsets, solid_angle, normalize):
    """Per-voxel factor ``s(x) / |nq_x|`` ``(N,) float64`` and the raw weight sums ``(N,)``.

    The sweep computes ``cos = (v . nq) / (|v| |nq|)``; folding ``1/|nq|`` and
    the normalisation into one factor keeps the inner loop to one multiply.

    Both depend on the integer normal alone, and voxels share few of them
    (a few hundred distinct ones in the default Cornell job), so each is
    summed once per distinct normal rather than once per voxel.  Each voxel
    gets exactly the numbers its own pass would give.
    """
    nq = np.asarray(nq)
    if len(nq) == 0:
        return np.empty(0), np.empty(0)
    # one int64 key per normal (components are within +-2^13 of 0)
    q = nq.astype(np.int64) + (1 << 14)
    key = (q[:, 0] << 30) | (q[:, 1] << 15) | q[:, 2]
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    scale, sums = _weight_scales(np.ascontiguousarray(nq[first]), offsets, solid_angle, normalize)
    return scale[inverse], sums[inverse]


@kernel(parallel=True)
def _weight_scales(nq, offsets, solid_angle, normalize):
    n = nq.shape[0]
    inv_len = 1.0 / np.sqrt((offsets.astype(np.float64) ** 2).sum(axis=1))
    scale = np.empty(n, np.float64)
    sums = np.empty(n, np.float64)
    for x in prange(n):
        nlen = np.sqrt(np.float64(nq[x, 0]) ** 2 + np.float64(nq[x, 1]) ** 2 + np.float64(nq[x, 2]) ** 2)
        total = 0.0
        for d in range(offsets.shape[0]):
            dot = offsets[d, 0] * nq[x, 0] + offsets[d, 1] * nq[x, 1] + offsets[d, 2] * nq[x, 2]
            if dot > 0:
                total += dot * inv_len[d] * solid_angle[d]
        total /= nlen
        sums[x] = total
        scale[x] = 1.0 / (nlen * total) if normalize else 1.0 / nlen
    return scale, sums


@kernel(inline="always")
def _add_hit(a0, a1, a2, w, y, b, sky, k):
    # the running sum plus w B(y): the sky's exitance along the line's
    # direction (row k of the table ``sky``) for a line that left the grid
    # (MISS), nothing for other negative ids (padding)
    if y >= 0:
        u = index(y)  # unsigned: no negative-index fix-up (workers.jit.index)
        return a0 + w * b[u, 0], a1 + w * b[u, 1], a2 + w * b[u, 2]
    if y == MISS:
        return a0 + w * sky[k, 0], a1 + w * sky[k, 1], a2 + w * sky[k, 2]
    return a0, a1, a2


@kernel(inline="always")
def _add_pair_hit(a0, a1, a2, w, y, b, sky, code):
    # _add_hit for an entry of a parallel-lines row: ``code`` is its pair i
    # (direction v) or -1 - i (-v), ``sky`` the shard's (2P, 3) table of
    # pair_sky; the row of the table is worked out only for a miss
    if y >= 0:
        u = index(y)
        return a0 + w * b[u, 0], a1 + w * b[u, 1], a2 + w * b[u, 2]
    if y == MISS:
        k = 2 * code if code >= 0 else 2 * (-1 - code) + 1
        return a0 + w * sky[k, 0], a1 + w * sky[k, 1], a2 + w * sky[k, 2]
    return a0, a1, a2


def sky_table(background, n_directions):
    """``(D, 3) float64`` the exitance each sphere direction's line sees when it leaves the grid.

    ``background``: a ``(D, 3)`` table (``workers.sky.sky_exitance`` of the
    sphere's directions), or one ``(3,)`` exitance for every direction.
    """
    bg = np.asarray(background, np.float64)
    if bg.ndim == 1:
        return np.ascontiguousarray(np.broadcast_to(bg.reshape(1, 3), (int(n_directions), 3)))
    if bg.shape != (int(n_directions), 3):
        raise ValueError(f"a sky table must be ({n_directions}, 3), got {bg.shape}")
    return np.ascontiguousarray(bg)


def pair_sky(pairs, p0, p1, table):
    """``(2P, 3)`` the sky table of a shard's pairs ``p0 .. p1``: rows ``2i`` for v, ``2i + 1`` for -v (:func:`gather_chunk`)."""
    first, second = pairs[p0:p1, 0], pairs[p0:p1, 1]
    return np.ascontiguousarray(np.stack([table[first], table[second]], axis=1).reshape(-1, 3))


@kernel(inline="always")
def _escapes(x, y, s0, s1, s2, nq, ijk):
    # A line of a PARTIAL voxel x (at a solid's foot) along s keeps its hit y
    # only if it meets a surface from the front beyond x's 26-neighbourhood:
    # a back hit has crossed the solid, a miss has slipped out through the
    # staircase, and a hit next to x is the solid's shell or its face in
    # contact with x's surface (workers.buried)
    if y < 0 or is_back(s0, s1, s2, nq, y):
        return False
    iy = index(y)
    ix = index(x)
    return (abs(ijk[iy, 0] - ijk[ix, 0]) > 1 or abs(ijk[iy, 1] - ijk[ix, 1]) > 1
            or abs(ijk[iy, 2] - ijk[ix, 2]) > 1)


@kernel(inline="always")
def _gather(hits, r, x, nq, ijk, offsets, wdir, b, background, buried):
    # sum_j w_j(x) B(I(x, v_j)) over the lines that keep their hits, and the
    # weight of those that see x itself by the buried rule (workers.buried);
    # both without the per-voxel factor
    a0 = 0.0
    a1 = 0.0
    a2 = 0.0
    own = 0.0
    col = 0
    if buried[x] == SEALED:
        # deep inside a solid: every line sees x itself, the row is not read
        for d in range(offsets.shape[0]):
            dot = offsets[d, 0] * nq[x, 0] + offsets[d, 1] * nq[x, 1] + offsets[d, 2] * nq[x, 2]
            if dot > 0:
                own += dot * wdir[d]
        return a0, a1, a2, own
    partial = buried[x] == PARTIAL
    for d in range(offsets.shape[0]):
        dot = offsets[d, 0] * nq[x, 0] + offsets[d, 1] * nq[x, 1] + offsets[d, 2] * nq[x, 2]
        if dot <= 0:
            continue
        y = hits[r, col]
        col += 1
        if partial and not _escapes(x, y, offsets[d, 0], offsets[d, 1], offsets[d, 2], nq, ijk):
            own += dot * wdir[d]  # at a solid's foot: only the lines that escape keep their hits
        else:
            a0, a1, a2 = _add_hit(a0, a1, a2, dot * wdir[d], y, b, background, d)
    return a0, a1, a2, own


@kernel(inline="always")
def _solve_own(e, rho, s, a, own):
    # B = E + rho s (a + own B), solved for B: the lines of a buried voxel that
    # see it itself are taken at the new value, so its self-coupling (up to
    # rho, deep in a solid) does not slow the sweeps.  The same fixed point;
    # still affine with non-negative coefficients and row sums <= rho.  With
    # own = 0 (every other voxel) it is E + rho s a exactly: x / 1.0 == x.
    return (e + rho * s * a) / max(1.0 - rho * s * own, 1e-12)


@kernel(inline="always")
def _update(hits, r, x, nq, ijk, offsets, wdir, scale, emit, rho, b, background, buried):
    # the right-hand side of equation (3) for voxel x, row r of the chunk.
    # This and _gather run once per row and take their arrays one by one, not
    # as bundles (workers.bundles): in this loop numba's code for arrays
    # reached through a tuple costs time.
    a0, a1, a2, own = _gather(hits, r, x, nq, ijk, offsets, wdir, b, background, buried)
    s = scale[x]
    return (_solve_own(emit[x, 0], rho[x, 0], s, a0, own), _solve_own(emit[x, 1], rho[x, 1], s, a1, own),
            _solve_own(emit[x, 2], rho[x, 2], s, a2, own))


@kernel(parallel=True)
def jacobi_rows(hits, row0, vox, dirs, terms, b_old, b_new):
    """Jacobi sweep of rows ``row0 .. row0 + len(hits)``: reads ``b_old``, writes ``b_new``.

    Parameters
    ----------
    hits : (rows, width) int32 visibility rows
    row0 : int, voxel id of the first row
    vox : VoxelSet (``workers.bundles``): nq (N, 3) int32 integer normals,
        ijk (N, 3) int32 voxel coordinates (crease is not read)
    dirs : DirectionWeights: offsets (D, 3) int32, wdir (D,) float64 ``A(v) / |v|``
    terms : SweepTerms: scale (N,) float64 from :func:`weight_scales`; emit,
        rho (N, 3) float64 exitance (W/m^2) and reflectance per voxel;
        background (D, 3) float64 exitance seen by the line of each direction
        that leaves the grid (:func:`sky_table`);
        buried (N,) int8, voxels inside a solid (``workers.buried``): every
        line of a SEALED voxel, and every line of a PARTIAL one that does not
        escape (a back hit, a miss, a hit next to it), sees the voxel itself
    b_old, b_new : (N, 3) float64 radiosity, W/m^2

    Returns
    -------
    float : largest absolute change of B over these rows.
    """
    ijk, nq = vox.ijk, vox.nq
    offsets, wdir = dirs
    scale, emit, rho, background, buried = terms
    rows = hits.shape[0]
    change = np.zeros(rows, np.float64)
    for r in prange(rows):
        x = row0 + r
        n0, n1, n2 = _update(hits, r, x, nq, ijk, offsets, wdir, scale, emit, rho, b_old, background, buried)
        change[r] = max(abs(n0 - b_old[x, 0]), abs(n1 - b_old[x, 1]), abs(n2 - b_old[x, 2]))
        b_new[x, 0] = n0
        b_new[x, 1] = n1
        b_new[x, 2] = n2
    return change.max() if rows else 0.0


@kernel
def gauss_seidel_rows(hits, row0, vox, dirs, terms, b):
    """In-place Gauss-Seidel sweep of the rows, in row order (section 4.2).

    Same parameters as :func:`jacobi_rows` with one array ``b`` updated in
    place: voxel x already sees the new values of the voxels before it.  Kept
    sequential so the result does not depend on thread scheduling.
    """
    ijk, nq = vox.ijk, vox.nq
    offsets, wdir = dirs
    scale, emit, rho, background, buried = terms
    worst = 0.0
    for r in range(hits.shape[0]):
        x = row0 + r
        n0, n1, n2 = _update(hits, r, x, nq, ijk, offsets, wdir, scale, emit, rho, b, background, buried)
        worst = max(worst, abs(n0 - b[x, 0]), abs(n1 - b[x, 1]), abs(n2 - b[x, 2]))
        b[x, 0] = n0
        b[x, 1] = n1
        b[x, 2] = n2
    return worst


def direction_weights(offsets, solid_angle):
    """``A(v) / |v|`` ``(D,) float64``: the per-direction part of the weights."""
    return solid_angle / np.sqrt((offsets.astype(np.float64) ** 2).sum(axis=1))


def pair_weights(pairs, p0, p1, offsets, wdir):
    """The PairWeights ``(v (P, 3) int64, w (P, 2) float64)`` of a shard's pairs, for :func:`gather_chunk`.

    ``w[j] = (A(v) / |v|, -A(-v) / |v|)``: times ``v . n`` (positive on the
    side of v, negative on the side of -v) it is the weight of the entry.
    """
    first, second = pairs[p0:p1, 0], pairs[p0:p1, 1]
    return PairWeights(offsets[first].astype(np.int64), np.stack([wdir[first], -wdir[second]], axis=1))


@kernel(inline="always")
def _row_weights(vv, ww, n0, n1, n2, wbuf, ibuf):
    # The weights of the row of a voxel with normal n, in pair order, into
    # wbuf, and each entry's pair into ibuf (i for v, -1 - i for -v); returns
    # the row's width.  x has an entry for pair i unless v is tangent to it
    # (v . n = 0): I(x, v) for v . n > 0, I(x, -v) for v . n < 0
    width = 0
    for i in range(vv.shape[0]):
        ii = index(i)
        dot = vv[ii, 0] * n0 + vv[ii, 1] * n1 + vv[ii, 2] * n2
        if dot != 0:
            wbuf[index(width)] = dot * (ww[ii, 0] if dot > 0 else ww[ii, 1])
            ibuf[index(width)] = i if dot > 0 else -1 - i
            width += 1
    return width


@kernel
def gather_chunk(chunk, weights, vox, b, background, buried, gathered, scratch):
    """Add one decoded chunk of a parallel-lines shard to the gather ``gathered.acc``.

    The chunk holds ``count`` entries of the shard's voxel-major rows
    (``workers.parallel_lines.voxel_major``), starting ``skip`` entries into
    the row of voxel ``x0``.  ``acc[x] += sum_v w(x, v) B(I(x, v))`` over the
    chunk's entries; a row cut by a chunk boundary is summed in two parts.
    Serial: the propagation runs one call per decoded chunk in each of its
    threads, straight after decoding, while the chunk is still in cache.

    A row's weights depend on the voxel's normal alone, and neighbouring ids
    mostly lie on one flat face: the weights of a row (its pairs with
    ``v . n != 0``, in pair order) are kept in ``wbuf`` and computed again
    only when the normal changes, so the inner loop is a multiply-add per entry.

    Parameters
    ----------
    chunk : Chunk (``workers.bundles``): rows (>= count,) int32 hit ids,
        count, x0, skip : int
    weights : PairWeights, from :func:`pair_weights`
    vox : VoxelSet: nq (N, 3) int, ijk (N, 3) int32 voxel coordinates (crease is not read)
    b : (N, 3) float64 radiosity read by this sweep
    background : (2P, 3) float64 exitance seen by a line of each pair's
        directions that leaves the grid, W/m^2 (:func:`pair_sky`)
    buried : (N,) int8, voxels inside a solid (``workers.buried``): every
        line of a SEALED voxel, and every line of a PARTIAL one that does not
        escape (a back hit, a miss, a hit next to it), sees the voxel itself
    gathered : Gathered, accumulated in place: acc (N, 3) float64, and own
        (N,) float64, the weight of the lines of buried voxels that see the
        voxel itself (:func:`finish_jacobi`)
    scratch : RowScratch: weights (>= P,) float64, pair (>= P,) int64 (a
        row's weights and the pair of each entry)
    """
    rows, count, x0, skip = chunk
    vv, ww = weights
    ijk, nq = vox.ijk, vox.nq
    acc, own = gathered
    wbuf, ibuf = scratch
    k = 0
    x = x0
    # normal of the weights in wbuf (none yet), and their count
    p0 = np.int64(0)
    p1 = np.int64(0)
    p2 = np.int64(0)
    have = False
    width = 0
    while k < count:
        ix = index(x)
        n0 = np.int64(nq[ix, 0])
        n1 = np.int64(nq[ix, 1])
        n2 = np.int64(nq[ix, 2])
        if not have or n0 != p0 or n1 != p1 or n2 != p2:
            width = _row_weights(vv, ww, n0, n1, n2, wbuf, ibuf)
            p0, p1, p2, have = n0, n1, n2, True
        # the part of x's row in this chunk: past the entries of the previous
        # chunk (first voxel only), up to the chunk's end (last voxel only)
        j0 = skip
        skip = 0
        j1 = min(width, j0 + count - k)
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        if buried[ix] == SEALED:
            # deep inside a solid: every line sees x itself (workers.buried),
            # so the row's entries are not even read
            for j in range(j0, j1):
                own[x] += wbuf[j]
        elif buried[ix] == PARTIAL:
            # at a solid's foot: only the lines that escape keep their hits;
            # an entry's direction is its pair's v (ibuf >= 0) or -v
            for j in range(j0, j1):
                y = rows[k + j - j0]
                i = ibuf[j]
                sign = 1 if i >= 0 else -1
                i = i if i >= 0 else -1 - i
                if _escapes(x, y, sign * vv[i, 0], sign * vv[i, 1], sign * vv[i, 2], nq, ijk):
                    a0, a1, a2 = _add_hit(a0, a1, a2, wbuf[j], y, b, background, 2 * i + (0 if sign > 0 else 1))
                else:
                    own[x] += wbuf[j]
        else:
            # unsigned indices (workers.jit.index): this loop runs once per
            # entry of the store every sweep
            base = index(k - j0)
            for j in range(index(j0), index(j1)):
                a0, a1, a2 = _add_pair_hit(a0, a1, a2, wbuf[j], rows[base + j], b, background, ibuf[j])
        k += j1 - j0
        acc[ix, 0] += a0
        acc[ix, 1] += a1
        acc[ix, 2] += a2
        x += 1


@kernel(parallel=True)
def finish_jacobi(acc, own, emit, rho, scale, b_new):
    """``B_new = E + rho * s * sum_t acc[t]`` ``(N, 3)``, after all shards of a sweep are gathered.

    Where the buried rule (``workers.buried``) had lines of x see x itself,
    ``own`` (T, N) holds their weight, and ``B = E + rho s (acc + own B)`` is
    solved for B, as in the walk's sweeps.
    """
    n = emit.shape[0]
    for x in prange(n):
        w = 0.0
        for t in range(own.shape[0]):
            w += own[t, x]
        for k in range(3):
            total = 0.0
            for t in range(acc.shape[0]):
                total += acc[t, x, k]
            b_new[x, k] = _solve_own(emit[x, k], rho[x, k], scale[x], total, w)
