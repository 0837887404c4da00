"""Scene loading (pipeline.scene), corner normals (workers.normals) and the Cornell box files."""

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from pipeline.config import ConfigError, load_config, parse_config
from pipeline.scene import Scene, load_scene
from workers.normals import corner_normals

CORNELL = Path(__file__).resolve().parents[1] / "configs" / "cornell_box"
BOX_CENTRE = np.array([278.0, 274.0, 280.0])
WHITE, RED, GREEN = (0.725, 0.71, 0.68), (0.63, 0.065, 0.05), (0.14, 0.45, 0.091)
LIGHT_KE = (math.pi * 17, math.pi * 12, math.pi * 4)


def job(tmp_path, objects, materials=None):
    raw = {"objects": objects}
    if materials:
        raw["materials"] = materials
    return parse_config(raw, source=tmp_path / "job.toml")


def face_normals(triangles):
    n = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def angle_deg(a, b):
    cos = np.sum(a * b, axis=-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


@pytest.fixture(scope="module")
def cornell():
    return load_scene(load_config(CORNELL / "cornell_box.toml"))


def by_name(scene: Scene):
    return {m.name: i for i, m in enumerate(scene.materials)}


# ----------------------------------------------------------------------------
# the Cornell box


def test_cornell_loads_with_four_materials(cornell):
    assert isinstance(cornell, Scene)
    # 8 parts: 6 quads (floor, ceiling, back, 2 walls, light) + 2 blocks of 5 quads.
    assert cornell.triangles.shape == (32, 3, 3)
    assert cornell.corner_normals.shape == (32, 3, 3)
    assert cornell.triangles.dtype == cornell.corner_normals.dtype == np.float64
    assert cornell.triangle_material.dtype == np.int32
    assert sorted(by_name(cornell)) == ["cornell_box:green", "cornell_box:light", "cornell_box:red", "cornell_box:white"]
    counts = {m.name: int(np.sum(cornell.triangle_material == i)) for i, m in enumerate(cornell.materials)}
    assert counts == {"cornell_box:white": 26, "cornell_box:red": 2, "cornell_box:green": 2, "cornell_box:light": 2}
    lo, hi = cornell.bounds()
    np.testing.assert_array_equal(lo, [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(hi, [556.0, 548.8, 559.2])


def test_cornell_mtl_values_are_exact(cornell):
    mats = {m.name: m for m in cornell.materials}
    # Exact float equality: the values come from the MTL text, not trimesh's uint8 colours.
    assert mats["cornell_box:white"].reflectance == WHITE
    assert mats["cornell_box:red"].reflectance == RED
    assert mats["cornell_box:green"].reflectance == GREEN
    assert mats["cornell_box:light"].reflectance == (0.78, 0.78, 0.78)
    assert mats["cornell_box:light"].exitance == LIGHT_KE
    assert mats["cornell_box:light"].exitance[0] == pytest.approx(53.407, abs=1e-3)
    for name in ("white", "red", "green"):
        assert mats[f"cornell_box:{name}"].exitance == (0.0, 0.0, 0.0)


def test_cornell_orientation(cornell):
    ids = by_name(cornell)
    tris = cornell.triangles
    n = face_normals(tris)
    centroid = tris.mean(axis=1)
    is_block = np.zeros(len(tris), bool)
    for lo, hi in (((82, 0, 65), (290, 165, 272)), ((265, 0, 247), (472, 330, 456))):
        inside = np.all((tris >= np.array(lo) - 1e-9) & (tris <= np.array(hi) + 1e-9), axis=(1, 2))
        is_block |= inside
        block_centre = np.unique(tris[inside].reshape(-1, 3), axis=0).mean(axis=0)
        out = np.sum(n[inside] * (centroid[inside] - block_centre), axis=1)
        assert np.all(out > 0.0), "block normals must point out of the block"
    assert is_block.sum() == 20
    walls = ~is_block
    assert np.all(np.sum(n[walls] * (BOX_CENTRE - centroid[walls]), axis=1) > 0.0), "walls must face the box centre"
    light = cornell.triangle_material == ids["cornell_box:light"]
    np.testing.assert_allclose(n[light], [[0.0, -1.0, 0.0]] * 2, atol=1e-12)
    red = cornell.triangle_material == ids["cornell_box:red"]
    green = cornell.triangle_material == ids["cornell_box:green"]
    assert np.all(centroid[red, 0] > 549.0) and np.all(n[red, 0] < -0.99)
    assert np.all(centroid[green, 0] == 0.0) and np.all(n[green, 0] == 1.0)
    # Every part but the red wall is flat, so its corner normals are its face
    # normals; the red wall leans (it is not planar as published): its two
    # triangles differ by ~0.5 degree and are smoothed into each other.
    off = angle_deg(cornell.corner_normals, n[:, None, :])
    assert off[~red].max() < 1e-6
    assert 0.0 < off[red].max() < 0.5


def test_cornell_parts_configs_match_single_obj(cornell):
    parts = load_scene(load_config(CORNELL / "cornell_box_parts.toml"))
    relit = load_scene(load_config(CORNELL / "cornell_box_parts_relit.toml"))

    def key(scene):
        # Triangles with their material values, order-free.
        rows = [
            tuple(np.round(t, 9).ravel()) + scene.materials[m].reflectance + scene.materials[m].exitance
            for t, m in zip(scene.triangles, scene.triangle_material)
        ]
        return sorted(rows)

    assert key(parts) == key(cornell)
    mats = {m.name: m for m in relit.materials}
    assert set(mats) == {"white", "blue", "green", "light"}
    assert mats["blue"].reflectance == (0.05, 0.065, 0.63)
    assert mats["light"].exitance == tuple(2 * c for c in LIGHT_KE)
    blue = relit.triangle_material == by_name(relit)["blue"]
    assert blue.sum() == 2 and np.all(relit.triangles[blue][..., 0] > 549.0)


def test_cornell_files_are_regenerated_identically(tmp_path, monkeypatch):
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_cornell_box", CORNELL / "make_cornell_box.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    monkeypatch.setattr(module, "HERE", tmp_path)
    module.main()
    for made in sorted(tmp_path.rglob("*.*")):
        shipped = CORNELL / made.relative_to(tmp_path)
        assert shipped.read_text() == made.read_text(), f"{shipped} is stale: rerun make_cornell_box.py"


# ----------------------------------------------------------------------------
# materials


def test_config_material_overrides_mesh_material(tmp_path):
    config = job(
        tmp_path,
        [{"mesh": str(CORNELL / "cornell_box.obj"), "material": "grey"}],
        {"grey": {"reflectance": [0.5, 0.5, 0.5]}},
    )
    scene = load_scene(config)
    assert [m.name for m in scene.materials] == ["grey"]
    assert scene.materials[0].exitance == (0.0, 0.0, 0.0)  # the light's Ke is overridden too
    assert np.all(scene.triangle_material == 0) and len(scene.triangles) == 32


def test_a_materials_table_no_object_names_is_reported(tmp_path):
    # [materials.light] does not override the MTL's "light" by name: the job warns that
    # the table is unused, naming the file and the table, instead of ignoring it
    with pytest.warns(UserWarning, match=r"job.toml: \[materials.light\] not used: an object takes"):
        config = job(tmp_path, [{"mesh": str(CORNELL / "cornell_box.obj")}],
                     {"light": {"reflectance": [0.5, 0.5, 0.5], "exitance": [0.0, 0.0, 0.0]}})
    assert max(m.exitance[0] for m in load_scene(config).materials) > 0  # the MTL's light still emits


def test_materials_deduplicated_across_objects(tmp_path):
    box = trimesh.creation.box()
    box.export(tmp_path / "a.stl")
    box.apply_translation([3, 0, 0])
    box.export(tmp_path / "b.ply")
    config = job(
        tmp_path,
        [
            {"mesh": "a.stl", "material": "m"},
            {"mesh": "b.ply", "material": "m"},
            {"mesh": str(CORNELL / "cornell_box.obj")},
            {"mesh": str(CORNELL / "parts" / "light.obj"), "material": "lamp"},
        ],
        {"m": {"reflectance": [0.2, 0.3, 0.4]}, "lamp": {"reflectance": [0.5, 0.5, 0.5], "exitance": [1, 2, 3]}},
    )
    scene = load_scene(config)
    names = [m.name for m in scene.materials]
    assert len(names) == len(set(names)) == 6
    assert names[:2] == ["m", "lamp"]
    assert np.sum(scene.triangle_material == 0) == 24
    assert np.sum(scene.triangle_material == 1) == 2
    assert len(scene.triangles) == 24 + 32 + 2


def test_stl_without_material_raises(tmp_path):
    trimesh.creation.box().export(tmp_path / "plain.stl")
    with pytest.raises(ConfigError, match=r"plain\.stl: has no material.*material = .*job\.toml"):
        load_scene(job(tmp_path, [{"mesh": "plain.stl"}]))


def write_obj(tmp_path, mtl_text, name="thing"):
    (tmp_path / f"{name}.mtl").write_text(mtl_text)
    (tmp_path / f"{name}.obj").write_text(
        f"mtllib {name}.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nusemtl paint\nf 1 2 3\nusemtl glow\nf 1 2 4\n"
    )
    return f"{name}.obj"


def test_mtl_reflectance_out_of_range_raises(tmp_path):
    mesh = write_obj(tmp_path, "newmtl paint\nKd 1.0 0.5 0.5\nnewmtl glow\nKd 0.5 0.5 0.5\nKe 1 1 1\n")
    with pytest.raises(ConfigError, match=r"thing\.obj: material 'paint': Kd .*\[1\.0, 0\.5, 0\.5\]"):
        load_scene(job(tmp_path, [{"mesh": mesh}]))


def test_mtl_negative_exitance_raises(tmp_path):
    mesh = write_obj(tmp_path, "newmtl paint\nKd 0.1 0.5 0.5\nnewmtl glow\nKd 0.5 0.5 0.5\nKe 1 -1 1\n")
    with pytest.raises(ConfigError, match=r"thing\.obj: material 'glow': Ke"):
        load_scene(job(tmp_path, [{"mesh": mesh}]))


def test_mtl_materials_and_exitance(tmp_path):
    mesh = write_obj(tmp_path, "newmtl paint\nKd 0.1 0.2 0.3\nnewmtl glow\nKd 0.5 0.5 0.5\nKe 10 20.5 0\n")
    scene = load_scene(job(tmp_path, [{"mesh": mesh}]))
    mats = {m.name: m for m in scene.materials}
    assert mats["thing:paint"] == mats["thing:paint"].__class__("thing:paint", (0.1, 0.2, 0.3), (0.0, 0.0, 0.0))
    assert mats["thing:glow"].exitance == (10.0, 20.5, 0.0)
    glow = scene.triangle_material == by_name(scene)["thing:glow"]
    np.testing.assert_array_equal(scene.triangles[glow][0], [[0, 0, 0], [1, 0, 0], [0, 0, 1]])


def test_missing_mtl_file_raises_with_hint(tmp_path):
    mesh = write_obj(tmp_path, "newmtl paint\nKd 0.1 0.2 0.3\n")
    (tmp_path / "thing.mtl").unlink()
    with pytest.raises(ConfigError, match=r"thing\.obj: has no material \(the OBJ uses usemtl"):
        load_scene(job(tmp_path, [{"mesh": mesh}]))


# ----------------------------------------------------------------------------
# formats and geometry


def test_ply_and_glb_load(tmp_path):
    box = trimesh.creation.box(extents=[1.0, 2.0, 3.0])
    box.export(tmp_path / "box.ply")
    glb_scene = trimesh.Scene()
    ball = trimesh.creation.icosphere(subdivisions=2)
    glb_scene.add_geometry(ball, transform=trimesh.transformations.translation_matrix([10, 0, 0]))
    glb_scene.export(tmp_path / "ball.glb")
    config = job(
        tmp_path,
        [{"mesh": "box.ply", "material": "m"}, {"mesh": "ball.glb", "material": "m"}],
        {"m": {"reflectance": [0.5, 0.5, 0.5]}},
    )
    scene = load_scene(config)
    assert len(scene.triangles) == 12 + 320
    lo, hi = scene.bounds()
    np.testing.assert_allclose(lo, [-0.5, -1.0, -1.5])
    # the GLB node transform was applied (glTF stores float32)
    np.testing.assert_allclose(hi, [10.0 + ball.bounds[1, 0], 1.0, 1.5], rtol=1e-6)
    tris = scene.triangles[12:]
    assert np.all(np.sum(face_normals(tris) * (tris.mean(axis=1) - [10, 0, 0]), axis=1) > 0)


def test_unloadable_and_empty_meshes_raise(tmp_path):
    (tmp_path / "junk.ply").write_bytes(b"this is not a ply file at all")
    with pytest.raises(ConfigError, match=r"junk\.ply"):
        load_scene(job(tmp_path, [{"mesh": "junk.ply", "material": "m"}], {"m": {"reflectance": [0.5] * 3}}))
    (tmp_path / "points.obj").write_text("v 0 0 0\nv 1 0 0\n")
    with pytest.raises(ConfigError, match=r"points\.obj: holds no triangles"):
        load_scene(job(tmp_path, [{"mesh": "points.obj", "material": "m"}], {"m": {"reflectance": [0.5] * 3}}))


def test_degenerate_triangles_dropped(tmp_path):
    (tmp_path / "d.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\nf 1 2 3\nf 1 2 4\nf 1 1 3\n")
    scene = load_scene(job(tmp_path, [{"mesh": "d.obj", "material": "m"}], {"m": {"reflectance": [0.5] * 3}}))
    np.testing.assert_array_equal(scene.triangles, [[[0, 0, 0], [1, 0, 0], [0, 1, 0]]])
    np.testing.assert_array_equal(scene.corner_normals, [[[0, 0, 1]] * 3])
    (tmp_path / "all.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")
    with pytest.raises(ConfigError, match=r"all\.obj: every triangle is degenerate"):
        load_scene(job(tmp_path, [{"mesh": "all.obj", "material": "m"}], {"m": {"reflectance": [0.5] * 3}}))


# ----------------------------------------------------------------------------
# corner normals


def unmerge(mesh):
    """Every face with its own three vertices, as OBJ loaders often produce."""
    vertices = mesh.vertices[mesh.faces].reshape(-1, 3)
    return vertices, np.arange(len(vertices)).reshape(-1, 3)


def test_box_corner_normals_are_flat():
    box = trimesh.creation.box(extents=[1.0, 2.0, 3.0])
    for vertices, faces in ((box.vertices, box.faces), unmerge(box)):
        normals = corner_normals(vertices, faces)
        assert normals.shape == (12, 3, 3)
        np.testing.assert_allclose(normals, np.repeat(box.face_normals[:, None, :], 3, axis=1), atol=1e-12)


def test_icosphere_corner_normals_are_smooth():
    sphere = trimesh.creation.icosphere(subdivisions=3)
    for vertices, faces in ((sphere.vertices, sphere.faces), unmerge(sphere)):
        normals = corner_normals(vertices, faces)
        radial = vertices[faces] / np.linalg.norm(vertices[faces], axis=2, keepdims=True)
        np.testing.assert_allclose(np.linalg.norm(normals, axis=2), 1.0, atol=1e-12)
        assert angle_deg(normals, radial).max() < 5.0
        # and not merely the face normals: those are off by several degrees
        assert angle_deg(normals, sphere.face_normals[:, None, :]).max() > 3.0


def test_corner_normals_follow_winding_and_crease():
    # Two triangles folded along the x axis by 20 degrees, plus one flipped copy.
    a = math.radians(20.0)
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -math.cos(a), math.sin(a)]])
    faces = np.array([[0, 1, 2], [1, 0, 3]])
    smooth = corner_normals(vertices, faces, crease_deg=30.0)
    flat = corner_normals(vertices, faces, crease_deg=10.0)
    fn = face_normals(vertices[faces])
    assert fn[0] @ [0, 0, 1] == pytest.approx(1.0)
    np.testing.assert_allclose(flat, np.repeat(fn[:, None], 3, axis=1), atol=1e-12)
    # On the shared edge both faces average to the same normal, 10 degrees from each.
    np.testing.assert_allclose(smooth[0, 0], smooth[1, 1], atol=1e-12)
    assert angle_deg(smooth[0, 0], fn[0]) == pytest.approx(10.0)
    np.testing.assert_allclose(smooth[0, 2], fn[0], atol=1e-12)  # the apex touches one face only
    # Reversed winding reverses the normals; an opposite face never smooths in.
    np.testing.assert_allclose(corner_normals(vertices, faces[:, ::-1], 30.0), -smooth[:, ::-1], atol=1e-12)
    both = corner_normals(vertices, np.array([[0, 1, 2], [0, 2, 1]]))
    np.testing.assert_allclose(both[0], [[0, 0, 1]] * 3, atol=1e-12)
    np.testing.assert_allclose(both[1], [[0, 0, -1]] * 3, atol=1e-12)


def test_corner_normals_area_weighted():
    # A big and a small face meet at vertex 0 at a 20 degree fold.
    a = math.radians(20.0)
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 10, 0], [0, -math.cos(a), math.sin(a)]])
    faces = np.array([[0, 1, 2], [1, 0, 3]])
    n = corner_normals(vertices, faces)[0, 0]
    areas = np.array([5.0, 0.5])
    fn = face_normals(vertices[faces])
    expected = (areas[:, None] * fn).sum(axis=0)
    np.testing.assert_allclose(n, expected / np.linalg.norm(expected), atol=1e-12)


def test_corner_normals_empty():
    assert corner_normals(np.zeros((0, 3)), np.zeros((0, 3), int)).shape == (0, 3, 3)
