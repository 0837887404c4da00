"""Mesh primitives and checks for the living-room generator (``make_living_room.py``).

Every primitive returns a triangle array ``(n, 3, 3) float64`` in metres, wound
by the right-hand rule: solids (boxes, cylinders, frustums, ellipsoids) with
outward normals, sheets with the normal on the side named by the caller.  Only
numpy is used, so the generator runs without the project installed.

The checks (:func:`check_solid`, :func:`check_sheet`, :func:`check_overlaps`)
are run on every part before anything is written: a wrongly wound face is a
black patch in discrete radiosity (a voxel traces only the hemisphere its
normal points into), and two solids that overlap put surface voxels inside
each other.
"""

from __future__ import annotations

import math

import numpy as np

# Vertices are rounded to 1 micrometre when a part is made, and the checks run
# on the rounded values, i.e. on exactly what the OBJ will hold.
DECIMALS = 6

# Two solids whose bounding boxes overlap by less than this (metres) on some
# axis are touching, not overlapping (a book standing on a shelf).
TOUCH = 1e-6


# ----------------------------------------------------------------------------
# primitives


def quad(a, b, c, d) -> np.ndarray:
    """Two triangles ``(a, b, c), (a, c, d)`` of the planar quad ``abcd`` (normal: right-hand rule)."""
    a, b, c, d = (np.asarray(p, np.float64) for p in (a, b, c, d))
    return np.array([[a, b, c], [a, c, d]])


def box(lo, hi) -> np.ndarray:
    """Axis-aligned closed box ``[lo, hi]``, 12 triangles, normals outward.

    Parameters
    ----------
    lo, hi : (3,) float
        Opposite corners, ``lo < hi`` on every axis.
    """
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    if not (x0 < x1 and y0 < y1 and z0 < z1):
        raise ValueError(f"empty box {lo} .. {hi}")
    return np.concatenate([
        quad((x0, y0, z0), (x0, y0, z1), (x0, y1, z1), (x0, y1, z0)),  # -x
        quad((x1, y0, z0), (x1, y1, z0), (x1, y1, z1), (x1, y0, z1)),  # +x
        quad((x0, y0, z0), (x1, y0, z0), (x1, y0, z1), (x0, y0, z1)),  # -y
        quad((x0, y1, z0), (x0, y1, z1), (x1, y1, z1), (x1, y1, z0)),  # +y
        quad((x0, y0, z0), (x0, y1, z0), (x1, y1, z0), (x1, y0, z0)),  # -z
        quad((x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)),  # +z
    ])


def _axis_frame(p0, p1):
    """Unit axis ``w`` from p0 to p1 and two unit vectors ``u, v`` with ``u x v = w``."""
    w = np.asarray(p1, np.float64) - np.asarray(p0, np.float64)
    w /= np.linalg.norm(w)
    helper = np.array([1.0, 0.0, 0.0]) if abs(w[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(helper, w)
    u /= np.linalg.norm(u)
    return u, np.cross(w, u), w


def frustum(p0, p1, r0, r1, segments=24) -> np.ndarray:
    """Closed truncated cone from the disc (p0, r0) to the disc (p1, r1); ``r1 = 0`` gives a cone.

    The side is ``segments`` flat facets; with the loader's 30 degree crease
    angle, 24 facets (15 degrees apart) shade as a smooth surface while the
    caps stay sharp.
    """
    u, v, _ = _axis_frame(p0, p1)
    angles = 2.0 * math.pi * np.arange(segments) / segments
    ring = np.cos(angles)[:, None] * u + np.sin(angles)[:, None] * v
    bottom = np.asarray(p0, np.float64) + r0 * ring
    tris = []
    if r1 > 0.0:
        top = np.asarray(p1, np.float64) + r1 * ring
        for i in range(segments):
            j = (i + 1) % segments
            tris += [[bottom[i], bottom[j], top[j]], [bottom[i], top[j], top[i]]]
            tris.append([p1, top[i], top[j]])  # top cap, facing +w
    else:
        for i in range(segments):
            j = (i + 1) % segments
            tris.append([bottom[i], bottom[j], p1])
    for i in range(segments):
        j = (i + 1) % segments
        tris.append([p0, bottom[j], bottom[i]])  # bottom cap, facing -w
    return np.asarray(tris, np.float64)


def cylinder(p0, p1, r, segments=24) -> np.ndarray:
    """Closed cylinder of radius ``r`` from p0 to p1."""
    return frustum(p0, p1, r, r, segments)


def ellipsoid(centre, radii, n_lon=24, n_lat=12) -> np.ndarray:
    """Closed UV ellipsoid; the poles lie on the y axis (triangle fans there, no slivers)."""
    c = np.asarray(centre, np.float64)
    r = np.asarray(radii, np.float64)
    lat = math.pi * np.arange(n_lat + 1) / n_lat  # 0 at the +y pole
    lon = 2.0 * math.pi * np.arange(n_lon) / n_lon

    def point(i, j):
        s = math.sin(lat[i])
        return c + r * np.array([s * math.cos(lon[j % n_lon]), math.cos(lat[i]), -s * math.sin(lon[j % n_lon])])

    tris = []
    for i in range(n_lat):
        for j in range(n_lon):
            a, b, cc, d = point(i, j), point(i + 1, j), point(i + 1, j + 1), point(i, j + 1)
            if i > 0:
                tris.append([a, b, d])
            if i < n_lat - 1:
                tris.append([b, cc, d])
    return np.asarray(tris, np.float64)


def zigzag_sheet(x0, x1, y0, y1, z_front, depth, pleats) -> np.ndarray:
    """A pleated curtain: an open sheet folded into ``pleats`` zigzags along x, normals toward -z.

    The sheet runs from x0 to x1 and y0 to y1 and folds between ``z_front``
    and ``z_front + depth``.  It is one surface, not a closed solid: a closed
    cloth thinner than a voxel would put its two sides into one voxel layer,
    where their opposite normals cancel.
    """
    n = 2 * pleats
    xs = np.linspace(x0, x1, n + 1)
    zs = np.where(np.arange(n + 1) % 2 == 0, z_front, z_front + depth)
    tris = []
    for k in range(n):
        a, b = (xs[k], zs[k]), (xs[k + 1], zs[k + 1])
        tris.append(quad((a[0], y0, a[1]), (a[0], y1, a[1]), (b[0], y1, b[1]), (b[0], y0, b[1])))
    return np.concatenate(tris)


# ----------------------------------------------------------------------------
# transforms


def rotation(axis: str, degrees: float) -> np.ndarray:
    """Right-handed rotation matrix (3, 3) about the x, y or z axis.

    Multiples of 90 degrees are built from exact 0 / +-1 entries, so that a
    turned chair keeps exactly axis-aligned faces.
    """
    quarter = degrees / 90.0
    if quarter == round(quarter):
        c, s = [(1, 0), (0, 1), (-1, 0), (0, -1)][int(round(quarter)) % 4]
    else:
        c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    m = np.eye(3)
    m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
    return m


def transform(tris: np.ndarray, matrix=None, offset=(0.0, 0.0, 0.0), pivot=(0.0, 0.0, 0.0)) -> np.ndarray:
    """``matrix @ (p - pivot) + pivot + offset`` for every corner; a rotation keeps the winding."""
    p = np.asarray(tris, np.float64) - np.asarray(pivot, np.float64)
    if matrix is not None:
        p = p @ np.asarray(matrix, np.float64).T
    return p + np.asarray(pivot, np.float64) + np.asarray(offset, np.float64)


def place(tris: np.ndarray, lo) -> np.ndarray:
    """Translate ``tris`` so that the lowest corner of their bounding box is ``lo``.

    Used after tilting a box: the tilt is about any point, then the box is put
    exactly where it must rest (a cushion on a seat, a book on a shelf).
    """
    return tris - tris.reshape(-1, 3).min(axis=0) + np.asarray(lo, np.float64)


# ----------------------------------------------------------------------------
# checks


def _edges(tris: np.ndarray):
    """Directed edges ``(E, 2)`` as vertex ids, vertices merged by exact position."""
    _, vid = np.unique(tris.reshape(-1, 3), axis=0, return_inverse=True)
    vid = vid.reshape(-1, 3)
    return np.concatenate([vid[:, [0, 1]], vid[:, [1, 2]], vid[:, [2, 0]]])


def _edge_counts(tris: np.ndarray):
    """How often each undirected edge occurs, and whether any directed edge occurs twice."""
    directed = _edges(tris)
    _, repeats = np.unique(directed, axis=0, return_counts=True)
    undirected = np.sort(directed, axis=1)
    _, counts = np.unique(undirected, axis=0, return_counts=True)
    return counts, bool((repeats > 1).any())


def face_normals(tris: np.ndarray) -> np.ndarray:
    """Unnormalised right-hand-rule normals ``(n, 3)``, twice the triangle areas long."""
    return np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])


def check_solid(name: str, tris: np.ndarray) -> None:
    """Raise ValueError unless ``tris`` is closed, consistently wound and faces outward.

    Closed and consistent: every edge is shared by exactly two triangles that
    run it in opposite directions.  Outward: the signed volume is positive.
    """
    _check_areas(name, tris)
    counts, repeated = _edge_counts(tris)
    if (counts != 2).any() or repeated:
        raise ValueError(f"{name}: not a closed, consistently wound surface")
    volume = np.einsum("ij,ij->i", tris[:, 0], np.cross(tris[:, 1], tris[:, 2])).sum() / 6.0
    if not volume > 0.0:
        raise ValueError(f"{name}: normals point inward (signed volume {volume:g})")


def check_sheet(name: str, tris: np.ndarray, facing) -> None:
    """Raise ValueError unless the open surface ``tris`` is consistently wound toward ``facing``.

    ``facing(centroids (n, 3)) -> (n, 3)`` gives, per triangle, a direction
    its normal must have a positive component along.
    """
    _check_areas(name, tris)
    counts, repeated = _edge_counts(tris)
    if (counts > 2).any() or repeated:
        raise ValueError(f"{name}: not a consistently wound surface")
    wanted = np.asarray(facing(tris.mean(axis=1)), np.float64)
    bad = np.flatnonzero(np.einsum("ij,ij->i", face_normals(tris), wanted) <= 0.0)
    if len(bad):
        raise ValueError(f"{name}: triangles {bad[:5].tolist()} face the wrong way")


def _check_areas(name: str, tris: np.ndarray) -> None:
    # the scene loader drops near-zero triangles: none may be generated
    area = 0.5 * np.linalg.norm(face_normals(tris), axis=1)
    if (area < 1e-9).any():
        raise ValueError(f"{name}: {int((area < 1e-9).sum())} degenerate triangles")


def check_overlaps(names: list[str], lows: np.ndarray, highs: np.ndarray, same_group=None) -> None:
    """Raise ValueError if two solids' bounding boxes overlap by more than touching.

    Exact for axis-aligned boxes, conservative for the rest; tilted parts are
    placed by their bounding box, so they pass too.  ``same_group(i, j)``
    may excuse a pair (the parts of one rotated armchair, checked in its own
    frame instead).
    """
    lows, highs = np.asarray(lows), np.asarray(highs)
    for i in range(len(names)):
        inter = np.minimum(highs[i], highs[i + 1:]) - np.maximum(lows[i], lows[i + 1:])
        for k in np.flatnonzero((inter > TOUCH).all(axis=1)):
            j = i + 1 + int(k)
            if same_group is None or not same_group(i, j):
                raise ValueError(f"solids {names[i]!r} and {names[j]!r} overlap")
