"""A 5 x 4 x 3 m office under the CIE overcast sky: a window, a desk, a cabinet and a ceiling panel.

z is up, lengths in metres.  The room's six faces face in; the wall at x = 5
has a 2 x 1.2 m window opening (sill at 0.9 m) onto the sky and the ground;
the desk (top at 0.75 m) and the cabinet are closed boxes standing on the
floor; the panel (1.2 x 0.6 m) hangs 2 cm under the ceiling, facing down.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.config import parse_config
from reference.scenes import write_mesh

ROOM = (5.0, 4.0, 3.0)
WINDOW = ((1.0, 3.0), (0.9, 2.1))  # y range, z range on the wall x = 5
DESK = ((1.1, 2.7), (1.15, 1.95), (0.0, 0.75))
CABINET = ((0.1, 0.6), (2.85, 3.85), (0.0, 1.8))
PANEL = ((2.0, 3.2), (1.7, 2.3), 2.98)
HORIZONTAL = 100.0  # W/m^2 the overcast sky gives an unobstructed horizontal plane
PANEL_EXITANCE = 200.0  # W/m^2


def _quad(corners):
    return [corners[0], corners[1], corners[2], corners[3]], [[0, 1, 2], [0, 2, 3]]


def _box(bounds, inward):
    """A closed box's 6 faces (vertices, faces), facing in or out."""
    (x0, x1), (y0, y1), (z0, z1) = bounds
    v = np.array([[x, y, z] for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)], float)
    # faces wound outward: -x, +x, -y, +y, -z, +z
    f = [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6],
         [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    f = np.array(f)
    return v, (f[:, ::-1] if inward else f)


def _room_with_window():
    """The room's faces facing in, the wall x = 5 as four rectangles around the window."""
    lx, ly, lz = ROOM
    (wy0, wy1), (wz0, wz1) = WINDOW
    verts, faces = [], []

    def add(corners):
        base = len(verts)
        verts.extend(corners)
        faces.extend([[base, base + 1, base + 2], [base, base + 2, base + 3]])

    # floor (up), ceiling (down), walls facing in; corners wound so that (c1 - c0) x (c3 - c0) points in
    add([[0, 0, 0], [lx, 0, 0], [lx, ly, 0], [0, ly, 0]])
    add([[0, 0, lz], [0, ly, lz], [lx, ly, lz], [lx, 0, lz]])
    add([[0, 0, 0], [0, ly, 0], [0, ly, lz], [0, 0, lz]])
    add([[0, 0, 0], [0, 0, lz], [lx, 0, lz], [lx, 0, 0]])
    add([[0, ly, 0], [lx, ly, 0], [lx, ly, lz], [0, ly, lz]])
    # the window wall, facing -x, around the opening
    for (y0, y1, z0, z1) in ((0, ly, 0, wz0), (0, ly, wz1, lz), (0, wy0, wz0, wz1), (wy1, ly, wz0, wz1)):
        add([[lx, y0, z0], [lx, y0, z1], [lx, y1, z1], [lx, y1, z0]])
    return np.array(verts, float), np.array(faces)


def office_config(directory, *, resolution=64, radius=20, method="parallel", elements=False, sensors=()):
    """The office's JobConfig in ``directory``: walls, desk, cabinet (grey, white, wood), a panel and the sky."""
    d = Path(directory).resolve()
    d.mkdir(parents=True, exist_ok=True)
    room = write_mesh(d / "room.ply", *_room_with_window())
    desk = write_mesh(d / "desk.ply", *_box(DESK, inward=False))
    cabinet = write_mesh(d / "cabinet.ply", *_box(CABINET, inward=False))
    (px0, px1), (py0, py1), pz = PANEL
    panel = write_mesh(d / "panel.ply", np.array([[px0, py0, pz], [px0, py1, pz], [px1, py1, pz], [px1, py0, pz]]),
                       np.array([[0, 1, 2], [0, 2, 3]]))
    raw = {
        "objects": [{"mesh": str(room), "material": "wall"}, {"mesh": str(desk), "material": "wood"},
                    {"mesh": str(cabinet), "material": "wood"}, {"mesh": str(panel), "material": "panel"}],
        "materials": {"wall": {"reflectance": [0.7, 0.7, 0.7]}, "wood": {"reflectance": [0.45, 0.35, 0.25]},
                      "panel": {"reflectance": [0.0, 0.0, 0.0], "exitance": [PANEL_EXITANCE] * 3}},
        "scene": {"sky": "cie-overcast", "horizontal": [HORIZONTAL] * 3, "ground": 0.2, "up": [0, 0, 1]},
        "voxelization": {"resolution": resolution, "elements": elements},
        "visibility": {"radius": radius, "method": method},
        "propagation": {"method": "gauss-seidel" if method == "walk" else "jacobi", "tolerance": 1e-4},
        "sensors": list(sensors),
        "cluster": {"workers": 0},
    }
    return parse_config(raw, d / "office.toml")
