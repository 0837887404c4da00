"""Generate the living-room benchmark scene: the paper's ~10^6-voxel experiment.

Malgouyres' two experiments (section 5) light a furnished living room on a
315 x 315 x 190 grid (about a million surface voxels, R = 30) and on a
420 x 420 x 250 grid (R = 38).  Their mesh is not published; this script
builds a room of the same size, 6.3 x 6.3 x 3.8 m, with no download.

Run ``python configs/living_room/make_living_room.py [--scale S ...] [--out DIR]``
(from anywhere).  It writes into DIR (default: this directory),
deterministically:

``living_room.obj`` + ``living_room.mtl``
    The whole room, in metres, one ``o``/``g`` and ``usemtl`` per solid; the
    materials (reflectance ``Kd``, exitance ``Ke`` in W/m^2) in the MTL.  The
    geometry is the same whatever the scale.
``living_room.toml`` (S = 1), ``living_room_s{P}-{Q}.toml`` (S = P/Q), ``living_room_s{S}.toml`` (whole S)
    One job config per ``--scale``, named after S in lowest terms: S = 1/8
    (or 0.125) writes ``living_room_s1-8.toml``, S = 2 ``living_room_s2.toml``.

``--scale S`` multiplies the surface-voxel count: the voxel size is
h = 2 cm / sqrt(S), so ``[voxelization] resolution`` (voxels along the
longest side of the scene bounds, 6.3 m) is round(6.3 m / h): 111, 158, 223,
315 and 445 for S = 1/8, 1/4, 1/2, 1 and 2.  S is a fraction ("1/8") or a
decimal ("0.125"); the option may be repeated.  ``--scale 16/9`` gives
h = 1.5 cm, resolution 420: the grid of the paper's second experiment.

Conventions: y is up (the cameras' default), x runs from the left wall
(x = 0) to the right wall (x = 6.3), z from the front wall (z = 0) to the
window wall, whose inner face is at z = 6.1; the window opening is a real
hole, and its reveal runs out to z = 6.3, where lines leave the grid and see
``[scene] background``, the sky.

* The room envelope (floor, ceiling, walls, window reveal) is one surface,
  wound inward; everything else is a closed solid wound outward, or an open
  sheet (curtains, the ceiling light) with its front toward the room.
* Solids touch (a book on its shelf, a chair on the floor) but never
  overlap, and two solids of one material share no vertex: trimesh loads an
  OBJ as one mesh per material, and shared vertices would join the solids.
* Lights: the ceiling panel (a downward sheet 5 mm under the ceiling, in
  the ceiling's voxel layer, where emitters win) and the floor lamp's shade.

All of this is checked before anything is written.  Only click, numpy and
the sibling module ``room_shapes`` are used.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import click
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(1, str(Path(__file__).resolve().parents[2]))  # the project, for workers.grid
from workers.grid import grid_for_bounds  # noqa: E402  (the pipeline's own grid rule)
from room_shapes import (  # noqa: E402  (the sibling module, found through the line above)
    DECIMALS,
    box,
    check_overlaps,
    check_sheet,
    check_solid,
    cylinder,
    ellipsoid,
    frustum,
    place,
    quad,
    rotation,
    transform,
    zigzag_sheet,
)

HERE = Path(__file__).resolve().parent

# Room: x in [0, WIDTH], y in [0, HEIGHT], z in [0, DEPTH] inside; the window
# wall's reveal adds REVEAL, so the scene bounds are 6.3 x 3.8 x 6.3 m.
WIDTH, HEIGHT, DEPTH, REVEAL = 6.3, 3.8, 6.1, 0.2
WINDOW_X = (1.95, 4.35)
WINDOW_Y = (0.9, 2.5)
ROOM_CENTRE = np.array([WIDTH / 2, HEIGHT / 2, DEPTH / 2])

# The voxel size at scale 1: the paper's 315 voxels across 6.3 m.
H_SCALE_1 = 0.02
# Whether the configs set [visibility] method = "parallel" (the direction-
# family visibility pass, workers/parallel_lines.py) or leave the line as a
# comment, for a pipeline/config.py that does not know the key.
PARALLEL_VISIBILITY = True
# Same seed, same books: the files are deterministic.
SEED = 20031

# Kd: diffuse reflectance (every channel < 1); Ke: exitance in W/m^2, lights
# only.  Plausible measured-looking values: paints 0.7-0.8, woods 0.15-0.65,
# fabrics and book covers 0.05-0.75.
MATERIALS: dict[str, dict[str, tuple[float, float, float]]] = {
    "wall": {"Kd": (0.76, 0.74, 0.69)},
    "ceiling": {"Kd": (0.8, 0.8, 0.78)},
    "floor_oak": {"Kd": (0.46, 0.31, 0.18)},
    "rug": {"Kd": (0.52, 0.12, 0.1)},
    "window_frame": {"Kd": (0.78, 0.78, 0.76)},
    "radiator": {"Kd": (0.72, 0.72, 0.7)},
    "curtain": {"Kd": (0.62, 0.55, 0.42)},
    "metal": {"Kd": (0.25, 0.25, 0.26)},
    "brass": {"Kd": (0.55, 0.42, 0.2)},
    "sofa_fabric": {"Kd": (0.18, 0.26, 0.38)},
    "cushion": {"Kd": (0.72, 0.52, 0.16)},
    "armchair_fabric": {"Kd": (0.45, 0.2, 0.12)},
    "loveseat_fabric": {"Kd": (0.12, 0.3, 0.2)},
    "walnut": {"Kd": (0.26, 0.15, 0.08)},
    "birch": {"Kd": (0.65, 0.5, 0.33)},
    "shelf_back": {"Kd": (0.55, 0.42, 0.28)},
    "lacquer": {"Kd": (0.7, 0.7, 0.66)},
    "tv": {"Kd": (0.05, 0.05, 0.05)},
    "ceramic": {"Kd": (0.7, 0.68, 0.6)},
    "terracotta": {"Kd": (0.55, 0.27, 0.15)},
    "leaf_dark": {"Kd": (0.06, 0.22, 0.05)},
    "leaf_light": {"Kd": (0.12, 0.36, 0.08)},
    "canvas_warm": {"Kd": (0.66, 0.36, 0.12)},
    "canvas_cool": {"Kd": (0.14, 0.3, 0.52)},
    "book_red": {"Kd": (0.55, 0.08, 0.07)},
    "book_navy": {"Kd": (0.06, 0.1, 0.35)},
    "book_green": {"Kd": (0.1, 0.35, 0.15)},
    "book_cream": {"Kd": (0.75, 0.7, 0.55)},
    "book_black": {"Kd": (0.05, 0.05, 0.05)},
    "book_ochre": {"Kd": (0.65, 0.45, 0.1)},
    "book_teal": {"Kd": (0.1, 0.4, 0.4)},
    "book_grey": {"Kd": (0.42, 0.42, 0.44)},
    # 1.2 x 0.6 m panel, 43 W: a bright office-style LED panel, warm white.
    "ceiling_light": {"Kd": (0.8, 0.8, 0.8), "Ke": (60.0, 56.0, 48.0)},
    # the closed drum shade glows all over, 0.65 m^2: about 17 W, warmer
    "lamp_shade": {"Kd": (0.75, 0.7, 0.6), "Ke": (32.0, 26.0, 17.0)},
}
BOOK_COLOURS = [name for name in MATERIALS if name.startswith("book_")]

# Exitance of the sky seen through the window (W/m^2): an overcast-to-blue
# sky, dimmer than the panel but over a 3.8 m^2 opening: 40-60 W enter.
SKY = (8.0, 10.0, 14.0)


# ----------------------------------------------------------------------------
# the scene as a list of parts


@dataclass
class Part:
    """One OBJ object: a closed solid (``kind="solid"``) or an open sheet facing ``facing``."""

    name: str
    material: str
    tris: np.ndarray
    kind: str = "solid"
    facing: object = None
    group: str | None = None  # parts of one rotated group, checked in their own frame


class Room:
    """Collects parts; every name is unique, every material known."""

    def __init__(self):
        self.parts: list[Part] = []
        self._names: set[str] = set()

    def add(self, name, material, tris, kind="solid", facing=None, group=None):
        if name in self._names:
            raise ValueError(f"duplicate part name {name!r}")
        if material not in MATERIALS:
            raise ValueError(f"{name}: unknown material {material!r}")
        self._names.add(name)
        tris = np.round(np.asarray(tris, np.float64), DECIMALS) + 0.0  # + 0.0: no "-0.0" in the file
        self.parts.append(Part(name, material, tris, kind, facing, group))

    def triangles(self) -> np.ndarray:
        return np.concatenate([p.tris for p in self.parts])


def _toward_room(centroids):
    return ROOM_CENTRE - centroids


# ----------------------------------------------------------------------------
# envelope


def _grid_quads(fixed_axis, value, us, vs, skip=()):
    """Quads of the plane ``axis = value`` over the breakpoints ``us`` x ``vs`` (the other two axes, in order).

    Every wall shares the breakpoints of its neighbours, so the envelope has
    no T-junctions.  ``skip`` lists (i, j) cells left open (the window).
    Windings are fixed later (:func:`_inward`).
    """
    ua, va = [a for a in range(3) if a != fixed_axis]
    tris = []
    for i in range(len(us) - 1):
        for j in range(len(vs) - 1):
            if (i, j) in skip:
                continue
            corners = []
            for u, v in [(us[i], vs[j]), (us[i + 1], vs[j]), (us[i + 1], vs[j + 1]), (us[i], vs[j + 1])]:
                p = [0.0, 0.0, 0.0]
                p[fixed_axis], p[ua], p[va] = value, u, v
                corners.append(p)
            tris.append(quad(*corners))
    return np.concatenate(tris)


def _inward(tris):
    """Each triangle turned so that its normal points toward the room centre."""
    normal = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    flip = np.einsum("ij,ij->i", normal, ROOM_CENTRE - tris.mean(axis=1)) < 0
    tris = tris.copy()
    tris[flip] = tris[flip][:, ::-1]
    return tris


def build_envelope(room: Room) -> None:
    xs = [0.0, WINDOW_X[0], WINDOW_X[1], WIDTH]
    ys = [0.0, WINDOW_Y[0], WINDOW_Y[1], HEIGHT]
    zs = [0.0, DEPTH]
    room.add("floor", "floor_oak", _inward(_grid_quads(1, 0.0, zs, xs)), "sheet", _toward_room)
    room.add("ceiling", "ceiling", _inward(_grid_quads(1, HEIGHT, zs, xs)), "sheet", _toward_room)
    walls = np.concatenate([
        _grid_quads(2, 0.0, xs, ys),  # front
        _grid_quads(2, DEPTH, xs, ys, skip={(1, 1)}),  # window wall, the hole is cell (1, 1)
        _grid_quads(0, 0.0, ys, zs),  # left
        _grid_quads(0, WIDTH, ys, zs),  # right
    ])
    z0, z1 = DEPTH, DEPTH + REVEAL
    (x0, x1), (y0, y1) = WINDOW_X, WINDOW_Y
    reveal = np.concatenate([
        quad((x0, y0, z0), (x1, y0, z0), (x1, y0, z1), (x0, y0, z1)),  # sill
        quad((x0, y1, z0), (x1, y1, z0), (x1, y1, z1), (x0, y1, z1)),  # head
        quad((x0, y0, z0), (x0, y1, z0), (x0, y1, z1), (x0, y0, z1)),  # left jamb
        quad((x1, y0, z0), (x1, y1, z0), (x1, y1, z1), (x1, y0, z1)),  # right jamb
    ])
    # one part with the walls: the reveal shares their window edges
    room.add("walls", "wall", _inward(np.concatenate([walls, reveal])), "sheet", _toward_room)


def build_window(room: Room) -> None:
    """Sash frame, mullion and transoms in the middle of the reveal: four open panes."""
    (x0, x1), (y0, y1) = WINDOW_X, WINDOW_Y
    z = (DEPTH + 0.07, DEPTH + 0.13)
    bar, xm = 0.05, 0.5 * (x0 + x1)
    yt = 0.5 * (y0 + y1) + 0.3  # transom above the middle, as in a tall casement
    pieces = {
        "bottom": ((x0, y0), (x1, y0 + bar)),
        "top": ((x0, y1 - bar), (x1, y1)),
        # the side bars stop 1 mm short of the bottom and top bars: no shared vertices within a material
        "left": ((x0, y0 + bar + 0.001), (x0 + bar, y1 - bar - 0.001)),
        "right": ((x1 - bar, y0 + bar + 0.001), (x1, y1 - bar - 0.001)),
        "mullion": ((xm - 0.03, y0 + bar + 0.001), (xm + 0.03, y1 - bar - 0.001)),
        "transom_l": ((x0 + bar + 0.001, yt - 0.03), (xm - 0.031, yt + 0.03)),
        "transom_r": ((xm + 0.031, yt - 0.03), (x1 - bar - 0.001, yt + 0.03)),
    }
    for name, ((a, b), (c, d)) in pieces.items():
        room.add(f"window_{name}", "window_frame", box((a, b, z[0]), (c, d, z[1])))


# ----------------------------------------------------------------------------
# furniture builders, each in its own local frame


def sofa_parts(width, depth, seats, fabric):
    """A sofa (or armchair) facing +z, its back at z = 0, centred on x = 0, standing at y = 0.

    Returns ``[(name, material, tris)]``: feet, base, arms, back, seat and
    back cushions.  The base is 1 cm narrower than the arms and the back 5 mm
    clear of them, so that no two parts of one material share a vertex.
    """
    w2, arm = width / 2, 0.16
    parts = []
    for k, (fx, fz) in enumerate([(-1, 0), (1, 0), (-1, 1), (1, 1)]):
        x = fx * (w2 - 0.09)
        z = 0.04 if fz == 0 else depth - 0.09
        parts.append((f"foot{k}", "walnut", box((x - 0.025, 0.0, z), (x + 0.025, 0.1, z + 0.05))))
    parts.append(("base", fabric, box((-w2 + 0.01, 0.1, 0.0), (w2 - 0.01, 0.4, depth))))
    parts.append(("arm_l", fabric, box((-w2, 0.4, 0.0), (-w2 + arm, 0.64, depth))))
    parts.append(("arm_r", fabric, box((w2 - arm, 0.4, 0.0), (w2, 0.64, depth))))
    parts.append(("back", fabric, box((-w2 + arm + 0.005, 0.4, 0.0), (w2 - arm - 0.005, 0.86, 0.2))))
    inner0, inner1 = -w2 + arm + 0.005, w2 - arm - 0.005
    cw = (inner1 - inner0 - 0.01 * (seats - 1)) / seats
    for k in range(seats):
        x = inner0 + k * (cw + 0.01)
        parts.append((f"seat{k}", "cushion", box((x, 0.4, 0.205), (x + cw, 0.55, depth - 0.01))))
        # leaning back by 12 degrees: a rotation about x by -12 degrees tips +y toward -z
        cushion = transform(box((0.0, 0.0, 0.0), (cw, 0.42, 0.16)), rotation("x", -12.0))
        parts.append((f"back_cushion{k}", "cushion", place(cushion, (x, 0.555, 0.205))))
    return parts


def chair_parts():
    """A dining chair facing +z, seat centred on the origin, 0.44 x 0.44 m, seat top at 0.48 m."""
    parts = []
    for k, (sx, sz) in enumerate([(-1, -1), (1, -1), (-1, 1), (1, 1)]):
        x, z = sx * 0.1925, sz * 0.1925
        parts.append((f"leg{k}", "walnut", box((x - 0.0175, 0.0, z - 0.0175), (x + 0.0175, 0.44, z + 0.0175))))
    parts.append(("seat", "walnut", box((-0.22, 0.44, -0.22), (0.22, 0.48, 0.22))))
    for k, sx in enumerate([-1, 1]):
        x = sx * 0.1925
        parts.append((f"post{k}", "walnut", box((x - 0.0175, 0.48, -0.21), (x + 0.0175, 0.95, -0.175))))
    for k, (y0, y1) in enumerate([(0.8, 0.92), (0.62, 0.68)]):
        parts.append((f"rail{k}", "walnut", box((-0.175, y0, -0.2), (0.175, y1, -0.185))))
    return parts


def table_parts(x0, x1, z0, z1, y0, height, top=0.04, leg=0.07, inset=0.05, apron=0.1):
    """A table: top, four legs inset from the corners, and aprons between the legs."""
    yt = y0 + height - top
    parts = [("top", "walnut", box((x0, yt, z0), (x1, y0 + height, z1)))]
    for k, (lx, lz) in enumerate([(x0 + inset, z0 + inset), (x1 - inset - leg, z0 + inset),
                                  (x0 + inset, z1 - inset - leg), (x1 - inset - leg, z1 - inset - leg)]):
        parts.append((f"leg{k}", "walnut", box((lx, y0, lz), (lx + leg, yt, lz + leg))))
    if apron:
        a0, a1, t = inset + 0.01, inset + 0.03, inset + leg
        parts += [
            ("apron_f", "walnut", box((x0 + t, yt - apron, z0 + a0), (x1 - t, yt, z0 + a1))),
            ("apron_b", "walnut", box((x0 + t, yt - apron, z1 - a1), (x1 - t, yt, z1 - a0))),
            ("apron_l", "walnut", box((x0 + a0, yt - apron, z0 + t), (x0 + a1, yt, z1 - t))),
            ("apron_r", "walnut", box((x1 - a1, yt - apron, z0 + t), (x1 - a0, yt, z1 - t))),
        ]
    return parts


def add_group(room: Room, prefix, parts, matrix=None, offset=(0.0, 0.0, 0.0), rotated=False):
    """Add a furniture group's parts, turned by ``matrix`` and moved by ``offset``.

    A group turned by other than a multiple of 90 degrees (``rotated``) is
    checked for overlaps in its own frame here; in the world frame its parts'
    bounding boxes grow and would overlap each other.
    """
    if rotated:
        lows = [t.reshape(-1, 3).min(axis=0) for _, _, t in parts]
        highs = [t.reshape(-1, 3).max(axis=0) for _, _, t in parts]
        check_overlaps([f"{prefix}_{n}" for n, _, _ in parts], lows, highs)
    for name, material, tris in parts:
        room.add(f"{prefix}_{name}", material, transform(tris, matrix, offset), group=prefix if rotated else None)


# ----------------------------------------------------------------------------
# books


def _u(rng, lo, hi):
    # dimensions in whole tenths of a millimetre: readable, and still distinct
    return round(float(rng.uniform(lo, hi)), 4)


def fill_compartment(rng, prefix, x0, x1, y0, y1, z_back, z_front):
    """Books for one shelf compartment ``[x0, x1] x [y0, y1]``, filled left to right.

    Mostly upright books with 3-6 mm between them (no coincident faces), now
    and then a book leaning on its left neighbour, a flat stack, a vase, or
    an empty stretch.  Books stand on ``y0`` with their spines 3-20 mm behind
    ``z_front`` (the compartment opens toward +z).

    Returns ``[(name, material, tris)]``.
    """
    parts = []
    clear = y1 - y0 - 0.012
    depth = z_front - z_back - 0.005
    x = x0 + _u(rng, 0.004, 0.02)
    n = 0
    while True:
        kind = rng.random()
        name = f"{prefix}_{n:02d}"
        front = z_front - _u(rng, 0.003, 0.02)
        if kind < 0.06 and x1 - x > 0.34:  # a flat stack
            width, y = _u(rng, 0.2, 0.28), y0
            for k in range(int(rng.integers(3, 7))):
                t = _u(rng, 0.015, 0.045)
                if y + t > y0 + clear:
                    break
                d = _u(rng, 0.14, min(0.22, depth))
                dx = _u(rng, 0.0, 0.02)
                lo, hi = (x + dx, y, front - d), (x + dx + width - 0.02, y + t, front)
                parts.append((f"{name}_{k}", _book_colour(rng), box(lo, hi)))
                y += t  # stacked books touch
            x += width + _u(rng, 0.005, 0.02)
        elif kind < 0.08 and x1 - x > 0.12:  # a vase
            r, h = _u(rng, 0.035, 0.05), _u(rng, 0.12, min(0.26, clear))
            cx, cz = x + r + 0.01, front - depth / 2 + 0.02
            parts.append((f"{name}_vase", "ceramic", frustum((cx, y0, cz), (cx, y0 + h, cz), r * 0.8, r, segments=16)))
            x += 2 * r + 0.02 + _u(rng, 0.005, 0.02)
        elif kind < 0.1:  # an empty stretch
            x += _u(rng, 0.04, 0.1)
        else:  # an upright book, sometimes leaning left on its neighbour
            t = _u(rng, 0.015, 0.055)
            h = _u(rng, 0.17, min(0.31, clear))
            d = _u(rng, 0.13, min(0.24, depth))
            book = box((0.0, 0.0, -d), (t, h, 0.0))
            if kind > 0.95:
                book = transform(book, rotation("z", float(rng.uniform(8.0, 18.0))))  # the top tips toward -x
            width = float(np.ptp(book[..., 0]))
            if x + width > x1 - 0.003:
                break
            parts.append((name, _book_colour(rng), place(book, (x, y0, front - d))))
            x += width + _u(rng, 0.003, 0.006)
        n += 1
        if x > x1 - 0.02:
            break
    return parts


def _book_colour(rng):
    return BOOK_COLOURS[int(rng.integers(len(BOOK_COLOURS)))]


def bookcase_parts(rng, width=0.9, height=2.2, depth=0.35, shelves=5):
    """A filled bookcase in its own frame: x in [0, width], back at z = 0, open toward +z.

    Sides, back panel, plinth, bottom, shelves, top, and the books.  Boards
    are 2 cm thick and inset 1 cm from the sides' front and back edges, so
    that no two boards share a vertex.
    """
    t, zf = 0.02, depth
    parts = [
        ("side_l", "birch", box((0.0, 0.0, 0.0), (t, height, zf))),
        ("side_r", "birch", box((width - t, 0.0, 0.0), (width, height, zf))),
        ("back", "shelf_back", box((t, 0.0, 0.0), (width - t, height, 0.01))),
        ("plinth", "birch", box((t, 0.0, zf - 0.04), (width - t, 0.08, zf - 0.02))),
    ]
    bottom, top = 0.08, height - t
    gap = (top - bottom - t - shelves * t) / (shelves + 1)
    boards = [bottom + k * (gap + t) for k in range(shelves + 1)] + [top]
    for k, y in enumerate(boards):
        parts.append((f"board{k}", "birch", box((t, y, 0.01), (width - t, y + t, zf - 0.01))))
    for k in range(shelves + 1):
        parts += fill_compartment(rng, f"book{k}", t, width - t, boards[k] + t, boards[k + 1], 0.01, zf - 0.01)
    return parts


def wall_shelf_parts(rng, width=1.3, depth=0.22):
    """A floating wall shelf with books, in its frame: x in [0, width], back at z = 0."""
    parts = [("board", "birch", box((0.0, 0.0, 0.0), (width, 0.03, depth)))]
    return parts + fill_compartment(rng, "book", 0.02, width - 0.02, 0.03, 0.36, 0.0, depth)


# ----------------------------------------------------------------------------
# the room


def build_bookcases(room: Room, rng) -> None:
    """Five bookcases along the front wall, one on each side wall near it, one on the window
    wall, and a book shelf over the TV.

    Each is built facing +z and turned to face the room; 1 cm between
    neighbours, so that their sides neither overlap nor share vertices.
    """
    for k in range(5):
        add_group(room, f"bookcase{k}", bookcase_parts(rng), None, (0.35 + k * 0.91, 0.0, 0.02))
    # left wall, facing +x (local x runs to world -z), right wall facing -x (local x runs to +z)
    add_group(room, "bookcase5", bookcase_parts(rng), rotation("y", 90.0), (0.02, 0.0, 1.4))
    add_group(room, "bookcase6", bookcase_parts(rng), rotation("y", -90.0), (WIDTH - 0.02, 0.0, 0.3))
    # window wall, right of the curtains, facing -z
    add_group(room, "bookcase7", bookcase_parts(rng), rotation("y", 180.0), (5.95, 0.0, DEPTH - 0.02))
    add_group(room, "wall_shelf", wall_shelf_parts(rng), rotation("y", -90.0), (WIDTH - 0.005, 1.85, 1.55))


def build_living_area(room: Room) -> None:
    """Sofa on the left wall, coffee table on a rug, a loveseat under the window, an armchair, a floor lamp."""
    # sofa: built facing +z, turned to face +x, its back 8 cm from the left wall
    add_group(room, "sofa", sofa_parts(2.2, 0.95, 3, "sofa_fabric"), rotation("y", 90.0), (0.08, 0.0, 3.0))
    rug_top = 0.012
    room.add("rug", "rug", box((1.25, 0.0, 1.9), (3.35, rug_top, 4.1)))
    add_group(room, "coffee_table", table_parts(1.6, 2.5, 2.45, 3.55, rug_top, 0.42, leg=0.05, inset=0.03, apron=0))
    room.add("coffee_table_shelf", "walnut", box((1.68, 0.11, 2.49), (2.42, 0.13, 3.51)))
    y = rug_top + 0.42
    for k, (t, dx, colour) in enumerate([(0.03, 0.0, "book_red"), (0.025, 0.012, "book_cream"), (0.04, 0.005, "book_navy")]):
        room.add(f"coffee_table_book{k}", colour, box((1.75 + dx, y, 2.6 + dx), (2.0 + dx, y + t, 2.9 + dx)))
        y += t
    room.add("coffee_table_bowl", "ceramic", frustum((2.2, rug_top + 0.42, 3.2), (2.2, rug_top + 0.5, 3.2), 0.07, 0.12))
    # a two-seat sofa under the window, facing the room (-z)
    add_group(room, "loveseat", sofa_parts(1.6, 0.9, 2, "loveseat_fabric"), rotation("y", 180.0), (2.3, 0.0, 5.2))
    # armchair: 25 degrees off facing -x, toward the coffee table
    add_group(room, "armchair", sofa_parts(0.9, 0.85, 1, "armchair_fabric"), rotation("y", -65.0), (4.35, 0.0, 1.75),
              rotated=True)
    # floor lamp behind the sofa's far arm
    cx, cz = 0.42, 4.5
    room.add("lamp_base", "metal", cylinder((cx, 0.0, cz), (cx, 0.03, cz), 0.16))
    room.add("lamp_pole", "brass", cylinder((cx, 0.03, cz), (cx, 1.4, cz), 0.015, segments=12))
    room.add("lamp_shade", "lamp_shade", frustum((cx, 1.4, cz), (cx, 1.72, cz), 0.23, 0.16))


def build_dining(room: Room) -> None:
    """A 1.6 x 0.9 m table right of the window, with two chairs on each long side."""
    add_group(room, "dining_table", table_parts(4.2, 5.8, 3.95, 4.85, 0.0, 0.76))
    for k, x in enumerate([4.6, 5.4]):
        add_group(room, f"chair{k}", chair_parts(), None, (x, 0.0, 3.9))  # faces +z, the table
        add_group(room, f"chair{k + 2}", chair_parts(), rotation("y", 180.0), (x, 0.0, 4.9))


def build_window_side(room: Room) -> None:
    """Radiator fins under the window, curtains on either side, the curtain rod."""
    for k in range(24):
        x = 2.45 + 0.06 * k
        room.add(f"radiator_fin{k:02d}", "radiator", box((x, 0.12, 5.98), (x + 0.025, 0.72, 6.06)))
    for side, (x0, x1) in {"l": (1.35, 2.15), "r": (4.15, 4.95)}.items():
        room.add(f"curtain_{side}", "curtain", zigzag_sheet(x0, x1, 0.06, 2.7, 5.84, 0.1, 8), "sheet",
                 lambda c: np.tile([0.0, 0.0, -1.0], (len(c), 1)))
    room.add("curtain_rod", "brass", cylinder((1.25, 2.76, 5.9), (5.05, 2.76, 5.9), 0.015, segments=12))
    for k, x in enumerate([1.3, 3.14, 4.98]):
        room.add(f"curtain_bracket{k}", "brass", box((x, 2.75, 5.92), (x + 0.02, 2.77, DEPTH)))


def build_sideboard(room: Room) -> None:
    """A low cabinet on the right wall with four doors, and a TV on a stand."""
    x0, x1, z0, z1 = 5.83, 6.28, 1.3, 3.1
    for k, (x, z) in enumerate([(x0 + 0.04, z0 + 0.04), (x1 - 0.09, z0 + 0.04), (x0 + 0.04, z1 - 0.09), (x1 - 0.09, z1 - 0.09)]):
        room.add(f"sideboard_foot{k}", "walnut", box((x, 0.0, z), (x + 0.05, 0.1, z + 0.05)))
    room.add("sideboard_body", "lacquer", box((x0, 0.1, z0), (x1, 0.8, z1)))
    door = (z1 - z0 - 0.05) / 4
    for k in range(4):
        z = z0 + 0.01 + k * (door + 0.01)
        room.add(f"sideboard_door{k}", "birch", box((x0 - 0.02, 0.12, z), (x0, 0.78, z + door)))
        zk = z + (door - 0.03 if k % 2 == 0 else 0.0)
        room.add(f"sideboard_knob{k}", "brass", box((x0 - 0.04, 0.6, zk + 0.005), (x0 - 0.02, 0.62, zk + 0.025)))
    room.add("tv_plate", "tv", box((5.95, 0.8, 2.05), (6.2, 0.815, 2.35)))
    room.add("tv_neck", "tv", box((6.05, 0.815, 2.17), (6.09, 0.95, 2.23)))
    room.add("tv_screen", "tv", box((6.04, 0.95, 1.58), (6.1, 1.65, 2.82)))
    room.add("sideboard_vase", "ceramic", frustum((6.05, 0.8, 2.95), (6.05, 1.1, 2.95), 0.05, 0.07, segments=16))


def build_plants(room: Room) -> None:
    """A potted cypress in the back-left corner, a round bush between the sideboard and the dining table."""
    cx, cz = 0.45, 5.55
    room.add("cypress_pot", "terracotta", frustum((cx, 0.0, cz), (cx, 0.45, cz), 0.18, 0.24))
    room.add("cypress_trunk", "walnut", cylinder((cx, 0.45, cz), (cx, 0.6, cz), 0.03, segments=12))
    tiers = [(0.6, 1.05, 0.36, 0.12), (1.05, 1.45, 0.3, 0.1), (1.45, 1.8, 0.24, 0.08), (1.8, 2.1, 0.17, 0.0)]
    for k, (y0, y1, r0, r1) in enumerate(tiers):
        room.add(f"cypress_tier{k}", ["leaf_dark", "leaf_light"][k % 2], frustum((cx, y0, cz), (cx, y1, cz), r0, r1))
    cx, cz = 5.95, 3.5
    room.add("bush_pot", "terracotta", frustum((cx, 0.0, cz), (cx, 0.4, cz), 0.16, 0.21))
    room.add("bush_stem", "walnut", cylinder((cx, 0.4, cz), (cx, 0.65, cz), 0.025, segments=12))
    room.add("bush_crown", "leaf_light", ellipsoid((cx, 0.95, cz), (0.3, 0.3, 0.3)))


def build_pictures(room: Room) -> None:
    """Framed pictures: two above the sofa (left wall), one right of the bookcases (front wall)."""
    for k, (z0, z1, canvas) in enumerate([(2.05, 2.85, "canvas_warm"), (3.15, 3.95, "canvas_cool")]):
        y0, y1, f = 1.3, 1.95, 0.05
        # frame bars 3.5 cm deep, 1.5 cm off the wall; the side bars 2 mm shallower at both
        # ends, so that they share no vertex with the top and bottom bars
        room.add(f"picture{k}_top", "brass", box((0.015, y1 - f, z0), (0.05, y1, z1)))
        room.add(f"picture{k}_bottom", "brass", box((0.015, y0, z0), (0.05, y0 + f, z1)))
        room.add(f"picture{k}_left", "brass", box((0.017, y0 + f, z0), (0.048, y1 - f, z0 + f)))
        room.add(f"picture{k}_right", "brass", box((0.017, y0 + f, z1 - f), (0.048, y1 - f, z1)))
        room.add(f"picture{k}_canvas", canvas, box((0.015, y0 + f, z0 + f), (0.035, y1 - f, z1 - f)))
    x0, x1, y0, y1, f = 5.2, 6.0, 1.2, 2.2, 0.05
    room.add("picture2_top", "brass", box((x0, y1 - f, 0.015), (x1, y1, 0.05)))
    room.add("picture2_bottom", "brass", box((x0, y0, 0.015), (x1, y0 + f, 0.05)))
    room.add("picture2_left", "brass", box((x0, y0 + f, 0.017), (x0 + f, y1 - f, 0.048)))
    room.add("picture2_right", "brass", box((x1 - f, y0 + f, 0.017), (x1, y1 - f, 0.048)))
    room.add("picture2_canvas", "canvas_cool", box((x0 + f, y0 + f, 0.015), (x1 - f, y1 - f, 0.035)))


def build_lights(room: Room) -> None:
    """The ceiling panel: a downward sheet 5 mm under the ceiling, over the room's centre."""
    y = HEIGHT - 0.005
    x0, x1, z0, z1 = 2.55, 3.75, 2.75, 3.35
    panel = quad((x0, y, z0), (x1, y, z0), (x1, y, z1), (x0, y, z1))
    room.add("ceiling_light", "ceiling_light", panel, "sheet", lambda c: np.tile([0.0, -1.0, 0.0], (len(c), 1)))


def build_room() -> Room:
    """Every part of the scene, checked."""
    rng = np.random.default_rng(SEED)
    room = Room()
    build_envelope(room)
    build_window(room)
    build_lights(room)
    build_bookcases(room, rng)
    build_living_area(room)
    build_dining(room)
    build_window_side(room)
    build_sideboard(room)
    build_plants(room)
    build_pictures(room)
    check_room(room)
    return room


# ----------------------------------------------------------------------------
# checks


def check_room(room: Room) -> None:
    """Raise ValueError on a wrongly wound part, an overlap, a shared vertex, or a part outside the room."""
    for part in room.parts:
        if part.kind == "solid":
            check_solid(part.name, part.tris)
        else:
            check_sheet(part.name, part.tris, part.facing)
    solids = [p for p in room.parts if p.kind == "solid"]
    lows = np.array([p.tris.reshape(-1, 3).min(axis=0) for p in solids])
    highs = np.array([p.tris.reshape(-1, 3).max(axis=0) for p in solids])
    groups = [p.group for p in solids]
    check_overlaps([p.name for p in solids], lows, highs,
                   same_group=lambda i, j: groups[i] is not None and groups[i] == groups[j])
    inside_lo, inside_hi = np.zeros(3), np.array([WIDTH, HEIGHT, DEPTH + REVEAL])
    for p, lo, hi in zip(solids, lows, highs):
        if (lo < inside_lo).any() or (hi > inside_hi).any():
            raise ValueError(f"{p.name}: outside the room ({lo} .. {hi})")
        if hi[2] > DEPTH and not p.name.startswith("window_"):
            raise ValueError(f"{p.name}: pokes through the window wall")
    _check_shared_vertices(room)


def _check_shared_vertices(room: Room) -> None:
    """No vertex position may belong to two parts of one material (see the module docstring)."""
    by_material: dict[str, list[Part]] = {}
    for p in room.parts:
        by_material.setdefault(p.material, []).append(p)
    for material, parts in by_material.items():
        if len(parts) < 2:
            continue
        owners = np.concatenate([np.full(len(np.unique(p.tris.reshape(-1, 3), axis=0)), k) for k, p in enumerate(parts)])
        points = np.concatenate([np.unique(p.tris.reshape(-1, 3), axis=0) for p in parts])
        _, first, counts = np.unique(points, axis=0, return_index=True, return_counts=True)
        if (counts > 1).any():
            dup = points[first[np.flatnonzero(counts > 1)[0]]]
            who = sorted({parts[owners[k]].name for k in np.flatnonzero((points == dup).all(axis=1))})
            raise ValueError(f"material {material!r}: parts {who} share the vertex {dup.tolist()}")


# ----------------------------------------------------------------------------
# files


def _num(x: float) -> str:
    # repr of a value rounded to DECIMALS is its short decimal form ("2.45")
    return repr(float(x))


def _mesh(tris: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shared vertices (V, 3) and 0-based faces (n, 3) of a triangle list, in first-use order."""
    verts: dict[tuple[float, float, float], int] = {}
    faces = [[verts.setdefault(tuple(map(float, p)), len(verts)) for p in tri] for tri in tris]
    return np.asarray(list(verts), np.float64), np.asarray(faces, np.int64)


def write_obj(path: Path, room: Room, mtllib: str) -> None:
    lines = [
        "# Living room, 6.3 x 3.8 x 6.3 m, in metres.  Generated by make_living_room.py -- edit that, not this file.",
        "# y up; x: left wall (0) .. right wall (6.3); z: front wall (0) .. window wall (6.1, reveal to 6.3).",
        "# The room envelope is wound inward, every other solid outward; curtains and the ceiling light",
        "# are open sheets facing the room.",
        "",
        f"mtllib {mtllib}",
    ]
    offset = 1  # OBJ indices are 1-based and global to the file
    for part in room.parts:
        verts, faces = _mesh(part.tris)
        lines += ["", f"o {part.name}", f"g {part.name}", f"usemtl {part.material}"]
        lines += [f"v {_num(x)} {_num(y)} {_num(z)}" for x, y, z in verts]
        lines += [f"f {a + offset} {b + offset} {c + offset}" for a, b, c in faces]
        offset += len(verts)
    path.write_text("\n".join(lines) + "\n")


def write_mtl(path: Path) -> None:
    lines = [
        "# Living room materials.  Generated by make_living_room.py.",
        "# Kd: diffuse reflectance in [0, 1).  Ke: exitance in W/m^2 (missing means 0), lights only.",
    ]
    for name, values in MATERIALS.items():
        lines += ["", f"newmtl {name}"]
        lines += [f"{key} {' '.join(_num(c) for c in rgb)}" for key, rgb in values.items()]
    path.write_text("\n".join(lines) + "\n")


def parse_scale(text: str) -> Fraction:
    """``"1/8"``, ``"0.125"`` or ``"2"`` as an exact positive Fraction."""
    try:
        scale = Fraction(text.strip())
    except (ValueError, ZeroDivisionError):
        raise click.BadParameter(f"not a number or fraction: {text!r}") from None
    if scale <= 0:
        raise click.BadParameter(f"must be > 0, got {text!r}")
    return scale


def config_name(scale: Fraction) -> str:
    """``living_room.toml`` at scale 1, ``living_room_s1-8.toml`` at 1/8, ``living_room_s2.toml`` at 2."""
    if scale == 1:
        return "living_room.toml"
    tag = f"{scale.numerator}" if scale.denominator == 1 else f"{scale.numerator}-{scale.denominator}"
    return f"living_room_s{tag}.toml"


def grid_for(bmin, bmax, scale: Fraction) -> tuple[int, float, tuple[int, int, int]]:
    """Resolution, voxel size and grid dims for ``scale``, as the pipeline will compute them."""
    extent = float(np.max(bmax - bmin))
    resolution = int(round(extent * math.sqrt(scale) / H_SCALE_1))
    grid = grid_for_bounds(bmin, bmax, resolution)
    return resolution, grid.h, grid.dims


CAMERAS = """\
[[cameras]]
# From the front-right corner toward the window: sofa, lamp, dining table, curtains.
name = "window"
position = [5.7, 1.65, 0.7]
look_at = [2.0, 1.05, 4.8]
up = [0.0, 1.0, 0.0]
fov = 60.0
width = 320
height = 240

[[cameras]]
# From beside the window toward the bookcases on the front wall.
name = "books"
position = [4.6, 1.6, 5.4]
look_at = [2.2, 1.0, 0.4]
up = [0.0, 1.0, 0.0]
fov = 60.0
width = 320
height = 240
"""


def write_config(path: Path, mesh: str, scale: Fraction, bmin, bmax) -> None:
    resolution, h, dims = grid_for(bmin, bmax, scale)
    if PARALLEL_VISIBILITY:
        method = (
            "# Families of parallel lines (workers/parallel_lines.py): one O(N) pass per\n"
            "# direction pair instead of one octree walk per voxel and direction.  Its\n"
            "# pairs_per_shard and chunk_entries keep their automatic defaults.\n"
            'method = "parallel"'
        )
    else:
        method = '# method = "parallel"'
    text = f"""\
# Living room at scale {scale}: h = 2 cm / sqrt({scale}), the voxel count about {scale} x that of
# scale 1 (~10^6; README.md here lists the counts).  Generated by
# make_living_room.py --scale {scale}; the numbers below may be retuned, the keys stay.

[[objects]]
# Path relative to this file.
mesh = "{mesh}"
# no material key: reflectance and exitance come from the MTL (Kd, Ke)

[scene]
# Exitance (W/m^2) seen by lines that leave through the window: a bluish sky.
background = [{", ".join(_num(c) for c in SKY)}]

[voxelization]
# Voxels along the longest side of the scene bounds ({float(np.max(bmax - bmin)):g} m): h = {h * 100:.4g} cm,
# grid {dims[0]} x {dims[1]} x {dims[2]} (the paper's first experiment: 315 x 315 x 190 at 2 cm).
resolution = {resolution}

[visibility]
# R = 30 as in the paper's first experiment: |Sigma_30| = 9194 directions,
# at most 4597 per front hemisphere (the row width W of visibility/hits).
radius = 30
{method}
# Walk only: surface voxels per shard (one dask task, traced and written as a
# unit, then marked done).  At scale 1 (~10^6 voxels) that is 31 shards: enough
# to keep a dozen workers busy and to lose little on a resume, while a task's
# output buffer (32768 rows x 4597 int32 = 0.6 GB) fits a worker comfortably.
shard_voxels = 32768
# Walk only: rows per zarr chunk of visibility/hits (must divide shard_voxels):
# 4096 x 4597 int32 = 75 MB raw, a few times less on disk; propagation holds
# two chunks at a time.
chunk_voxels = 4096

[propagation]
# Jacobi sweeps, B_i from B_(i-1) as in the paper (section 3.3).
method = "jacobi"
max_iterations = 200
# Stop once the bound on the remaining relative error of B falls below this.
tolerance = 1e-4
# Anderson mixing of the last 6 sweeps instead of the one-mode extrapolation:
# the room converges at about 0.5 a sweep with several modes near that rate,
# where the extrapolation's step stays small (docs/method.md, *Stopping rule and
# acceleration*); python -m bench.scale --living-room reports the sweeps.
anderson = 6

{CAMERAS}"""
    path.write_text(text)


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--scale", "scales", multiple=True, default=("1",), show_default=True,
              help="factor on the voxel count (h = 2 cm / sqrt(S)): 1/8, 0.25, 1, 2, ...; repeatable")
@click.option("--out", "out", type=click.Path(file_okay=False, path_type=Path), default=HERE,
              help="directory for the OBJ, MTL and TOML files [default: this script's directory]")
def main(scales, out: Path) -> None:
    """Write the living-room scene (OBJ + MTL) and one job config per --scale."""
    parsed = [parse_scale(s) for s in scales]
    room = build_room()
    out.mkdir(parents=True, exist_ok=True)
    write_obj(out / "living_room.obj", room, "living_room.mtl")
    write_mtl(out / "living_room.mtl")
    tris = room.triangles().reshape(-1, 3)
    bmin, bmax = tris.min(axis=0), tris.max(axis=0)
    for scale in parsed:
        path = out / config_name(scale)
        write_config(path, "living_room.obj", scale, bmin, bmax)
        resolution, h, dims = grid_for(bmin, bmax, scale)
        click.echo(f"{path}: scale {scale}, resolution {resolution}, h = {h * 100:.3f} cm, grid {dims[0]}x{dims[1]}x{dims[2]}")
    click.echo(f"{out / 'living_room.obj'}: {len(room.parts)} parts, {len(tris) // 3} triangles")


if __name__ == "__main__":
    main()
