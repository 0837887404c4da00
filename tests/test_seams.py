"""Light never passes a seam, a thin wall or a contact, and an open sheet has two sides (issue 21).

The scenes are those of :mod:`reference.sealed` (``python -m bench.seams``
measures the same at larger resolutions and writes ``docs/seams.md``):

* a sealed office under a sky of 10^4 W/m^2 gives the same B, bit for bit, on
  every interior element as under a black one: six separate quads, one
  closed mesh, a box standing on the floor, everything tilted by 17 degrees;
  both visibility methods;
* a wall 1/2 and 1/4 of a voxel thick, lit on one side, is exactly black on
  the other;
* an open floor sheet gives the same B (1e-6) with its faces flipped.

The walk traces surface elements (``workers.elements``) and passes them all.
The parallel lines still hold one element per voxel, so their cases are
strict xfails (each starts failing the day it is fixed: take the mark off).
The control (an open room does see the sky) must keep passing.  The
builders' geometry is checked in the fast tier.
"""

import numpy as np
import pytest
import trimesh

import pipeline
from reference import sealed

# a box on a floor and a wall thinner than a voxel put opposite faces in one voxel: said once a job, expected here
pytestmark = pytest.mark.filterwarnings("ignore:.*point opposite ways:UserWarning")
slow = pytest.mark.slow
LEAKS = pytest.mark.xfail(strict=True, reason="the parallel lines keep one surface element per voxel (issue 21)")


def marks(method):
    """The walk traces surface elements; the parallel lines' voxels still leak (a strict xfail)."""
    return () if method == "walk" else (LEAKS,)

RESOLUTION, RADIUS = 24, 8
OFFICES = {
    "quads": dict(box_on_floor=False),
    "one-mesh": dict(one_mesh=True, box_on_floor=False),
    "box": dict(box_on_floor=True),
    "tilted17": dict(box_on_floor=True, tilt_deg=17.0),
}
METHODS = ("walk", "parallel")


def _mesh(path):
    return trimesh.load(str(path), process=False, force="mesh")


# ----------------------------------------------------------------------------
# the builders (fast)


@pytest.mark.parametrize("case", list(OFFICES))
def test_office_faces_point_the_right_way(tmp_path, case):
    # room surfaces inward, the box outward, the light down (in the room's frame), no face
    # parallel to a grid plane once tilted, and the box's bottom in the floor's plane
    kw = OFFICES[case]
    tilt = kw.get("tilt_deg", 0.0)
    objects, materials = sealed.sealed_office(tmp_path, **kw)
    assert {o["material"] for o in objects} <= set(materials)
    centre = sealed.room_centre()
    seen = set()
    for o in objects:
        mesh = _mesh(o["mesh"])
        p, n = sealed.to_room(mesh.triangles_center, mesh.face_normals, tilt)
        out = ((p - centre) * n).sum(axis=1)
        if o["material"] == "light":
            assert np.allclose(n, [0, -1, 0], atol=1e-6) and np.allclose(p[:, 1], sealed.ROOM[1, 1] - 0.05)
        elif o["material"] == "box":
            box_centre = sealed.BOX.mean(axis=0)
            assert (((p - box_centre) * n).sum(axis=1) > 0).all()
            bottom = sealed.to_room(mesh.vertices, np.zeros_like(mesh.vertices), tilt)[0][:, 1].min()
            assert bottom == pytest.approx(0.0, abs=1e-6)  # in the floor's plane (float32 vertices)
        else:
            assert (out < 0).all(), o["mesh"]
        if tilt:
            assert np.abs(mesh.face_normals).max() < 0.99
        seen.add(o["material"])
    assert "light" in seen and ("box" in seen) == kw.get("box_on_floor", True)
    if kw.get("one_mesh"):
        room = _mesh(objects[0]["mesh"])
        assert room.is_watertight and room.is_winding_consistent and room.volume < 0  # closed, normals inward
        assert room.area == pytest.approx(2 * (5 * 4 + 5 * 3 + 4 * 3))


def test_flip_floor_turns_the_floor_only(tmp_path):
    up, _ = sealed.sealed_office(tmp_path / "up", box_on_floor=False)
    down, _ = sealed.sealed_office(tmp_path / "down", box_on_floor=False, flip_floor=True)
    for a, b in zip(up, down):
        na, nb = _mesh(a["mesh"]).face_normals, _mesh(b["mesh"]).face_normals
        assert np.allclose(nb, -na if a["material"] == "floor" else na)
    with pytest.raises(ValueError):
        sealed.sealed_office(tmp_path / "x", one_mesh=True, flip_floor=True)


@pytest.mark.parametrize("thickness", [0.5, 0.25, 2.0])
def test_thin_wall_is_centred_on_a_voxel_layer(tmp_path, thickness):
    # both faces of a wall thinner than a voxel fall in one layer of voxel cubes
    x_lit, x_dark, h = sealed.thin_wall_geometry(thickness, 48)
    assert h == pytest.approx(2.0 / 48) and x_dark - x_lit == pytest.approx(thickness * h)
    layer = lambda x: np.floor(x / h + 0.5)
    assert (layer(x_lit) == layer(x_dark)) == (thickness < 1)
    objects, _ = sealed.thin_wall_room(tmp_path, thickness, 48)
    wall = _mesh(objects[1]["mesh"])
    assert wall.is_watertight and wall.volume > 0
    assert wall.bounds[:, 0] == pytest.approx([x_lit, x_dark])


def test_flipped_sheet_flips_the_floor_only(tmp_path):
    up, _ = sealed.flipped_sheet(tmp_path / "up", False)
    down, _ = sealed.flipped_sheet(tmp_path / "down", True)
    for a, b in zip(up, down):
        na, nb = _mesh(a["mesh"]).face_normals, _mesh(b["mesh"]).face_normals
        assert np.allclose(nb, -na if a["material"] == "floor" else na)
    assert np.allclose(_mesh(up[0]["mesh"]).face_normals, [0, 1, 0])


def test_match_elements_pairs_by_position_and_normal_up_to_sign():
    h = 0.1
    pos = np.array([[0, 0, 0], [0, 0, 0], [0.1, 0, 0], [0.2, 0, 0]], float)
    a = {"h": h, "position": pos, "normal": np.array([[0, 1, 0], [0, -1, 0], [0, 1, 0], [1, 0, 0]], float)}
    # b: the two sides of the first voxel in the other order, the second voxel flipped, the last
    # at 45 degrees (no partner)
    b = {"h": h, "position": pos[[1, 0, 2, 3]] + 1e-7,
         "normal": np.array([[0, 1, 0], [0, -1, 0], [0, -1, 0], [np.sqrt(0.5), np.sqrt(0.5), 0]], float)}
    ia, ib = sealed.match_elements(a, b)
    assert ia.tolist() == [0, 1, 2] and ib.tolist() == [0, 1, 2]
    # stores of the same elements in the same order pair row by row
    ijk = np.array([[0, 0, 0], [0, 0, 0], [1, 0, 0], [2, 0, 0]])
    same = {**a, "ijk": ijk, "normal": -a["normal"]}
    ia, ib = sealed.match_elements({**a, "ijk": ijk}, {**same, "normal": a["normal"][[0, 1, 2, 3]]})
    assert ia.tolist() == [0, 1, 2, 3] and ib.tolist() == [0, 1, 2, 3]
    rel = sealed.relative_difference(np.array([[1.0, 2, 0], [0, 0, 0], [0, 1, 1]]),
                                     np.array([[1.5, 2.5, 0], [0, 0, 0], [1e-9, 1, 1]]))
    assert rel.tolist() == [0.5, 0.0, np.inf]


# ----------------------------------------------------------------------------
# sealed rooms under a sky (slow)


@pytest.fixture(scope="module")
def office(tmp_path_factory):
    """``office(case, resolution, method)``: the black and the sky run of one office, each pair run once a module."""
    runs = {}

    def get(case, resolution, method):
        key = case, resolution, method
        if key not in runs:
            d = tmp_path_factory.mktemp(f"office-{case}-{resolution}-{method}")
            objects, materials = sealed.sealed_office(d, **OFFICES[case])
            runs[key] = sealed.sealed_job(d, objects, materials, resolution=resolution, radius=RADIUS,
                                          visibility=method,
                                          cameras=[sealed.office_camera(OFFICES[case].get("tilt_deg", 0.0))])[:2]
        return runs[key]

    return get


@slow
@pytest.mark.parametrize("case, resolution, method",
                         [pytest.param(c, RESOLUTION, m, marks=marks(m)) for c in OFFICES for m in METHODS]
                         + [pytest.param(c, 48, m, marks=marks(m)) for c in ("box", "tilted17") for m in METHODS])
def test_sealed_room_does_not_see_the_sky(office, case, resolution, method):
    black, bright = office(case, resolution, method)
    kw = OFFICES[case]
    mask = sealed.interior(black, kw.get("tilt_deg", 0.0), box=sealed.BOX if kw.get("box_on_floor") else None)
    f = sealed.sky_leak(black, bright, mask)
    print(f"sealed office {case}, {resolution}, {method}: {f}")
    assert f["interior"] > 1000 and f["median"] > 0.1  # the room is there and lit
    # with one element a voxel (the parallel lines) nearly every interior element differs
    # (python -m bench.seams, docs/seams.md)
    assert f["differ"] == 0 and f["identical"]


@slow
def test_an_open_room_sees_the_sky(tmp_path):
    # the control: the same office without its ceiling does see the sky, so the check above can fail
    objects, materials = sealed.sealed_office(tmp_path, box_on_floor=False)
    objects = [o for o in objects if o["material"] != "ceiling"]
    materials.pop("ceiling")
    black, bright, _ = sealed.sealed_job(tmp_path, objects, materials, resolution=RESOLUTION, radius=RADIUS,
                                         cameras=[sealed.office_camera()])
    f = sealed.sky_leak(black, bright, sealed.interior(black, box=None))
    assert f["interior"] > 1000 and not f["identical"]
    assert f["differ"] > 0.9 * f["interior"] and f["of_sky"] > 0.05


# ----------------------------------------------------------------------------
# thin walls (slow)


def _thin_wall(tmp_path, thickness, method, resolution=48):
    objects, materials = sealed.thin_wall_room(tmp_path, thickness, resolution)
    config = sealed.job_config(tmp_path, objects, materials, resolution=resolution, radius=RADIUS, visibility=method)
    result = pipeline.run(config, tmp_path / "job", verbose=False)
    s = sealed.read_store(result.job_dir)
    dark, lit = sealed.dark_side(s, thickness, resolution)
    return s["b"].max(axis=1), dark, lit


@slow
@pytest.mark.parametrize("thickness, method",
                         [pytest.param(t, m, marks=marks(m)) for t in (0.5, 0.25, 2.0) for m in METHODS])
def test_wall_lit_on_one_side_is_black_on_the_other(tmp_path, thickness, method):
    # 1/2 and 1/4 voxel: both sides in one voxel layer.  2 voxels: the sides apart, but the
    # room's floor, ceiling and side walls run on inside the wall (a contact) and carry light under it
    b, dark, lit = _thin_wall(tmp_path, thickness, method)
    print(f"thin wall {thickness} voxels, {method}: dark max {b[dark].max():.4g}, {int((b[dark] > 0).sum())} of "
          f"{int(dark.sum())} dark elements lit")
    assert dark.sum() > 1000 and lit.sum() > 1000
    assert (b[lit] > 0).mean() > 0.9
    # with one element a voxel every dark element is lit (docs/seams.md)
    assert b[dark].max() == 0.0


# ----------------------------------------------------------------------------
# flipped sheets (slow)


@slow
@pytest.mark.parametrize("method", [pytest.param(m, marks=marks(m)) for m in METHODS])
def test_flipped_sheet_gives_the_same_radiosity(tmp_path, method):
    stores = []
    for flip in (False, True):
        d = tmp_path / ("flipped" if flip else "unflipped")
        objects, materials = sealed.flipped_sheet(d, flip)
        config = sealed.job_config(d, objects, materials, resolution=RESOLUTION, radius=RADIUS, visibility=method)
        stores.append(sealed.read_store(pipeline.run(config, d / "job", verbose=False).job_dir))
    a, b = stores
    ia, ib = sealed.match_elements(a, b)
    floor = a["material"][ia] == a["names"].index("floor")
    assert len(ia) > 0.9 * len(a["b"]) and floor.sum() > 300
    assert (a["b"][ia][floor] > 0).any()  # the floor is lit
    rel = sealed.relative_difference(a["b"][ia], b["b"][ib])
    print(f"flipped sheet, {method}: floor max rel {rel[floor].max():.3g}, rest {rel[~floor].max():.3g}")
    # with one element a voxel the flipped floor faces the black ground (docs/seams.md)
    assert rel.max() <= 1e-6


@slow
@pytest.mark.parametrize("split", [False, True])
def test_furnace_of_elements_is_exact(tmp_path, split):
    # a closed box (one closed mesh, or six separate quads with two sides each) that emits
    # E = 1 everywhere with rho = 0.9: every element the box's faces point to has
    # B = E / (1 - rho) = 10, edges and corners included, and no line leaves
    rho = 0.9
    if split:
        objects = []
        for k in range(3):
            u, w = np.eye(3)[(k + 1) % 3], np.eye(3)[(k + 2) % 3]
            for side in (0, 1):
                a, b = (w, u) if side else (u, w)
                base = np.eye(3)[k] * side
                path = tmp_path / f"face{k}{side}.ply"
                trimesh.Trimesh([base, base + a, base + a + b, base + b], [[0, 1, 2], [0, 2, 3]],
                                process=False).export(path)
                objects.append({"mesh": str(path), "material": "wall"})
    else:
        mesh = trimesh.creation.box(bounds=[(0, 0, 0), (1, 1, 1)])
        mesh.invert()
        mesh.export(tmp_path / "box.obj")
        objects = [{"mesh": str(tmp_path / "box.obj"), "material": "wall"}]
    materials = {"wall": {"reflectance": [rho] * 3, "exitance": [1.0] * 3}}
    config = sealed.job_config(tmp_path, objects, materials, resolution=20, radius=RADIUS, visibility="walk",
                               tolerance=1e-6)
    store = sealed.read_store(pipeline.run(config, tmp_path / "job", verbose=False).job_dir)
    import zarr

    from pipeline import schema

    g = zarr.open_group(str(tmp_path / "job" / "store.zarr"), mode="r")
    front = g[schema.ELEMENTS_FRONT.name][...].astype(bool)
    hits = g[schema.VISIBILITY_HITS.name][...][front]
    b = store["b"][front, 0] / 10.0
    print(f"furnace of elements, {'six quads' if split else 'one mesh'}: {int(front.sum())} elements, "
          f"{int((hits == -1).sum())} of {int((hits >= -1).sum())} lines miss, B / exact in [{b.min():.6f}, {b.max():.6f}]")
    assert (hits == -1).sum() == 0
    assert np.abs(b - 1).max() < 1e-4


@slow
def test_element_lines_are_integer_only():
    # compile the element walk afresh and read numba's type map: no float anywhere (its
    # element test, inlined, included)
    import numba

    from reference.scenes import box_shell
    from workers.bundles import ElementSet, Octree
    from workers.element_lines import element_hit, leaf_elements
    from workers.octree import build_octree

    ijk, nq, _ = box_shell(4)
    n = len(ijk)
    children = leaf_elements(build_octree(ijk, 3), np.arange(n + 1))
    el = ElementSet(ijk, nq, np.zeros((n, 3), np.int32), np.ones(n, np.int32), np.arange(n, dtype=np.int32),
                    np.ones(n, np.int8), np.zeros(n, np.int32))
    fresh = numba.njit(element_hit.py_func)
    hit = fresh(Octree(children, 3, np.array([6, 6, 6], np.int64)), el, 0, (np.int64(1), np.int64(2), np.int64(3)))
    assert hit >= 0  # a closed shell: every line meets it
    cres = fresh.overloads[fresh.signatures[0]]
    types = {str(t) for t in cres.type_annotation.typemap.values()}
    assert types and not any("float" in t or "complex" in t for t in types), types
