"""Slow, obviously-correct references for the fast kernels (plain Python, exact rationals).

Nothing here shares code with ``workers/``: the references re-derive each
definition from the paper, so a bug in a kernel cannot hide in its reference.
"""

from fractions import Fraction
from itertools import product

import numpy as np

NORMAL_SCALE = 4096  # the integer-normal convention under test (workers.lines)


def sphere_voxels(radius):
    """Sigma_R straight from its definition: |v| <= R with a 6-neighbour at distance > R."""
    r2 = radius * radius
    n = int(radius) + 1
    out = []
    for v in product(range(-n, n + 1), repeat=3):
        if sum(c * c for c in v) > r2:
            continue
        for a in range(3):
            for s in (1, -1):
                w = list(v)
                w[a] += s
                if sum(c * c for c in w) > r2:
                    break
            else:
                continue
            out.append(v)
            break
    return out


def walk(start, v):
    """Voxels crossed by the half line start + t v, t >= 0, voxel c = [c - 1/2, c + 1/2]^3.

    Yields the voxels after ``start``, forever.  Exact rational crossing
    times; when several planes are crossed at the same t the lowest axis steps
    first (the 6-connected tie rule).
    """
    m = list(start)
    while True:
        best = None
        for a in range(3):
            if v[a] == 0:
                continue
            plane = m[a] + Fraction(1, 2) * (1 if v[a] > 0 else -1)
            t = (plane - start[a]) / Fraction(v[a])
            if best is None or t < best[0]:
                best = (t, a)
        a = best[1]
        m[a] += 1 if v[a] > 0 else -1
        yield tuple(m)


def line_voxels(start, v, count):
    """The first ``count`` voxels of the line, ``start`` included."""
    out = [tuple(start)]
    for m in walk(tuple(start), v):
        if len(out) == count:
            return out
        out.append(m)


def own_surface(ijk, nq, x, y, v):
    """The own-surface rule: a line from x along v passes through voxel y.

    It is leaving y's surface (v . n_y > 0), n_y is within 60 degrees of n_x,
    and y's centre is less than 1.5 voxels above x's tangent plane.
    """
    nx, ny = [int(t) for t in nq[x]], [int(t) for t in nq[y]]
    height = sum((int(ijk[y][k]) - int(ijk[x][k])) * nx[k] for k in range(3))
    leaving = sum(v[k] * ny[k] for k in range(3)) > 0
    same = sum(nx[k] * ny[k] for k in range(3)) >= NORMAL_SCALE * NORMAL_SCALE // 2
    return leaving and same and 2 * height < 3 * NORMAL_SCALE


def blocking_neighbour(occupied, ids, ijk, nq, x, v):
    """The occupied 26-neighbour of x facing direction v most squarely, x itself if none.

    Smallest v . n_y < 0, scan order d0, d1, d2 in -1..1, strict improvement,
    among the neighbours y that x does not lie behind ((y - x) . n_y <= 0).
    """
    dims = occupied.shape
    p = tuple(int(t) for t in ijk[x])
    best, best_dot = x, 0
    for d in product(range(-1, 2), repeat=3):
        y = tuple(p[k] + d[k] for k in range(3))
        if not all(0 <= y[k] < dims[k] for k in range(3)) or not occupied[y] or ids[y] == x:
            continue
        dot = sum(v[k] * int(nq[ids[y]][k]) for k in range(3))
        behind = sum(d[k] * int(nq[ids[y]][k]) for k in range(3)) > 0  # x lies behind y's face
        if dot < best_dot and not behind:
            best, best_dot = int(ids[y]), dot
    return best


def into_solid(ijk, nq, x, y, v, anchor):
    """x where the line from x meets y from behind next to its anchor (x or the last own-surface voxel passed), else y."""
    back = sum(v[k] * int(nq[y][k]) for k in range(3)) > 0
    near = max(abs(int(ijk[y][k]) - int(anchor[k])) for k in range(3)) <= 1
    return x if back and near else y


def first_hit(occupied, ids, ijk, nq, crease, x, v):
    """I(x, v) on a dense grid, walking voxel by voxel with :func:`line_voxels`'s rule.

    occupied : (X, Y, Z) bool, ids : (X, Y, Z) int voxel id per occupied cell,
    ijk : (N, 3), nq : (N, 3) integer normals, crease : (N,) 0/1.  Returns an id, -1 for a miss.
    The own-surface rule of workers/lines.py, restated: pass through voxels
    y whose surface the line is leaving (v . n_y > 0), whose normal is within
    60 degrees of n_x and whose centre is less than 1.5 voxels above x's
    tangent plane; a first step into empty space behind x's tangent plane
    (more than half a voxel behind unless x is a crease voxel) returns the
    occupied 26-neighbour facing the line most squarely (scan order d0, d1,
    d2 in -1..1, strict improvement, not one x lies behind), else x.  A
    voxel met from behind within one cell of x or of the last own-surface
    voxel passed gives x (the line went into a solid x's surface touches).
    """
    dims = occupied.shape
    xs = tuple(int(c) for c in ijk[x])
    nx = [int(c) for c in nq[x]]
    anchor = xs
    for step, m in enumerate(walk(xs, v), start=1):
        if not all(0 <= m[b] < dims[b] for b in range(3)):
            return -1
        rel = [m[b] - xs[b] for b in range(3)]
        height = sum(rel[b] * nx[b] for b in range(3))
        if not occupied[m]:
            if step == 1 and 2 * height < (0 if crease[x] else -NORMAL_SCALE):
                return blocking_neighbour(occupied, ids, ijk, nq, x, v)
            continue
        y = int(ids[m])
        if y == x:
            continue
        if own_surface(ijk, nq, x, y, v):
            anchor = m
            continue
        return into_solid(ijk, nq, x, y, v, anchor)


def propagate_dense(hits_rows, dirs_rows, normals, emit, rho, background, sweeps, normalize=True, gauss_seidel=False,
                    buried=None, nq=None, ijk=None):
    """Radiosity iteration straight from equation (3), in float64 Python loops over rows.

    hits_rows[x] : hit ids of x's front directions (-1: background),
    dirs_rows[x] : the matching (offset v, A(v)) pairs, normals : (N, 3).
    buried[x] : x lies inside a solid (``workers.buried``), and the lines
    that see x itself are taken at the new B(x) (solved for): 1 (sealed), every
    line of x sees x itself; 2 (partial), every line that does not escape
    does: one that meets its voxel from behind (``v . nq_y > 0``), leaves the
    grid (-1) or meets a voxel next to x (Chebyshev distance 1).  Needs
    ``nq`` and ``ijk`` (N, 3) then.
    """
    n = len(hits_rows)
    b = np.array(emit, np.float64).copy()
    for _ in range(sweeps):
        src = b if gauss_seidel else b.copy()
        for x in range(n):
            nx = np.asarray(normals[x], np.float64)
            nx = nx / np.linalg.norm(nx)
            acc = np.zeros(3)
            wsum = 0.0
            wown = 0.0  # weight of the lines that see x itself by the buried rule
            for y, (v, a) in zip(hits_rows[x], dirs_rows[x]):
                v = np.asarray(v, np.float64)
                w = float(nx @ v / np.linalg.norm(v)) * a
                wsum += w
                sees_itself = False
                if buried is not None and buried[x] == 1:
                    sees_itself = True
                elif buried is not None and buried[x] == 2:
                    escapes = (y >= 0 and int(np.dot(v, nq[y])) <= 0
                               and np.abs(np.asarray(ijk[y], int) - np.asarray(ijk[x], int)).max() > 1)
                    sees_itself = not escapes
                if sees_itself:
                    wown += w
                else:
                    acc += w * (src[y] if y >= 0 else np.asarray(background))
            s = 1.0 / wsum if normalize else 1.0
            # B = E + rho s (acc + wown B), solved for B
            b[x] = (emit[x] + rho[x] * s * acc) / (1.0 - rho[x] * s * wown)
    return b


def parallel_line_hits(occupied, ids, ijk, nq, crease, v):
    """I(x, v) and I(x, -v) by the parallel-lines definition, straight from it.

    For a direction ``v`` positive on its dominant axis A (lowest on ties;
    B < C the other axes, s the signs of v, u = s * p, a = |v_A| >= b, c):
    cell u lies on line (floor((b u_A - a u_B) / (a + b)), floor((c u_A - a u_C) / (a + c))),
    and a line's cells are ordered by (u_A, u_B, u_C).  I(x, v) is the first
    voxel after x on x's line that the own-surface rule does not skip (see
    :func:`first_hit`); I(x, -v) the first before it.  Near-x rule: while
    the line's cells after x stay within one cell (26-neighbourhood) of x or
    of the last own-surface voxel passed, the first empty one behind x's
    tangent plane (more than half a voxel behind unless x is a crease voxel)
    looks for the 26-neighbour of x facing the line most squarely (as in
    :func:`first_hit`) and returns it if there is one.

    Returns two dicts ``{x: hit}`` over the voxels with ``v . n_x > 0`` and ``< 0``.
    """
    dims = occupied.shape
    v = [int(c) for c in v]
    mags = [abs(c) for c in v]
    A = mags.index(max(mags))
    assert v[A] > 0
    B, C = [k for k in range(3) if k != A]
    s = [1 if c >= 0 else -1 for c in v]
    a, b, c = mags[A], mags[B], mags[C]

    def key(p):
        u = [s[k] * p[k] for k in range(3)]
        return ((b * u[A] - a * u[B]) // (a + b), (c * u[A] - a * u[C]) // (a + c)), (u[A], u[B], u[C])

    lines = {}
    for y, p in enumerate(ijk.tolist()):
        line, rank = key(p)
        lines.setdefault(line, []).append((rank, y))
    for members in lines.values():
        members.sort()

    def next_cell(p, forward):
        # the next (previous) cell of p's line: one of its 26 neighbours
        line, rank = key(p)
        best = None
        for d in product(range(-1, 2), repeat=3):
            q = tuple(p[k] + d[k] for k in range(3))
            ql, qr = key(q)
            if ql == line and ((qr > rank) if forward else (qr < rank)):
                if best is None or ((qr < best[0]) if forward else (qr > best[0])):
                    best = (qr, q)
        return best[1]

    def resolve(x, w, forward):
        p = tuple(int(t) for t in ijk[x])
        nx = [int(t) for t in nq[x]]
        line, rank = key(p)
        searched = False
        q, last, anchor = p, rank, p
        while True:
            q = next_cell(q, forward)
            if max(abs(q[k] - anchor[k]) for k in range(3)) > 1:
                break
            last = key(q)[1]
            inside = all(0 <= q[k] < dims[k] for k in range(3))
            if inside and occupied[q]:
                if not own_surface(ijk, nq, x, int(ids[q]), w):
                    return into_solid(ijk, nq, x, int(ids[q]), w, anchor)
                anchor = q
            elif not searched and 2 * sum((q[k] - p[k]) * nx[k] for k in range(3)) < (0 if crease[x] else -NORMAL_SCALE):
                searched = True
                y = blocking_neighbour(occupied, ids, ijk, nq, x, w)
                if y != x:
                    return y
        later = [y for r, y in lines[line] if ((r > last) if forward else (r < last))]
        for y in later if forward else later[::-1]:
            if not own_surface(ijk, nq, x, y, w):
                return into_solid(ijk, nq, x, y, w, anchor)
            anchor = tuple(int(t) for t in ijk[y])
        return -1

    plus, minus = {}, {}
    for x in range(len(ijk)):
        dot = sum(v[k] * int(nq[x][k]) for k in range(3))
        if dot > 0:
            plus[x] = resolve(x, v, True)
        elif dot < 0:
            minus[x] = resolve(x, [-t for t in v], False)
    return plus, minus
