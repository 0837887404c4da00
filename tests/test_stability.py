"""Numerical stability on hard cases, through the real pipeline.

Every case here is a whole job through a dask LocalCluster, so the module is in the
slow tier; the kernels they exercise are checked against their naive references in
the fast tier (test_lines, test_parallel_lines, test_propagate, ...).
"""


import warnings

import numpy as np
import pytest
import trimesh
import zarr

import pipeline
from pipeline import schema
from pipeline.config import parse_config
from pipeline.stages.voxelize import voxelize_stage
from pipeline.stores import JobDir, visibility_rows
from reference.scenes import received_and_exact, small_light_job
from reference.scenes import run_job as job
from workers.silhouette import open_sides

pytestmark = pytest.mark.slow


def box_mesh(path, lo=(0, 0, 0), hi=(1, 1, 1), inward=True):
    mesh = trimesh.creation.box(bounds=[lo, hi])
    if inward:
        mesh.invert()
    mesh.export(path)
    return str(path)


def quad_mesh(path, corners):
    corners = np.asarray(corners, float)
    trimesh.Trimesh(corners, [[0, 1, 2], [0, 2, 3]], process=False).export(path)
    return str(path)


@pytest.fixture(scope="module")
def furnace_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("furnace")
    box_mesh(d / "box.obj")
    return d


@pytest.mark.parametrize("method", ["jacobi", "gauss-seidel"])
@pytest.mark.parametrize("rho", [0.5, 0.9, 0.99, 0.999])
def test_furnace_converges_to_e_over_one_minus_rho(furnace_dir, tmp_path, rho, method):
    mats = {"wall": {"reflectance": [rho, rho / 2, rho], "exitance": [1.0, 2.0, 0.0]}}
    result, g, history = job(tmp_path, [{"mesh": str(furnace_dir / "box.obj"), "material": "wall"}], mats, method=method)
    b = g[schema.RADIOSITY_B.name][...].astype(np.float64)
    exact = np.array([1.0, 2.0, 0.0]) / (1 - np.array([rho, rho / 2, rho]))
    assert np.isfinite(b).all()
    assert np.abs(b[:, :2] / exact[:2] - 1).max() < 5e-3  # 0.5%; measured: < 1e-6
    assert (b[:, 2] == 0).all()
    assert all(h["monotone"] for h in history)  # every sweep raised B (never overshoots)
    # plain iteration needs log(1e-4 (1 - rho)) / log(rho) sweeps: about 16 000 at 0.999
    print(f"furnace rho={rho} {method}: {result.iterations} sweeps, max error {np.abs(b[:, :2] / exact[:2] - 1).max():.2e}")
    assert result.converged and result.iterations <= 40


@pytest.mark.parametrize("rho", [0.9, 0.999])
def test_parallel_lines_furnace(furnace_dir, tmp_path, rho):
    # the same closed box with the parallel-lines visibility (Jacobi): no line leaks either
    mats = {"wall": {"reflectance": [rho, rho / 2, rho], "exitance": [1.0, 2.0, 0.0]}}
    result, g, history = job(tmp_path, [{"mesh": str(furnace_dir / "box.obj"), "material": "wall"}], mats,
                             visibility="parallel")
    assert (visibility_rows(g) != -1).all()
    b = g[schema.RADIOSITY_B.name][...].astype(np.float64)
    exact = np.array([1.0, 2.0, 0.0]) / (1 - np.array([rho, rho / 2, rho]))
    assert np.abs(b[:, :2] / exact[:2] - 1).max() < 5e-3
    assert all(h["monotone"] for h in history)
    assert result.converged and result.iterations <= 40


def test_furnace_without_extrapolation_needs_many_sweeps_and_still_stops_honestly(furnace_dir, tmp_path):
    # plain Gauss-Seidel at rho = 0.9: the change of a sweep is 1/(1 - rho) = 10x smaller than the
    # remaining error; the stopping rule must bound the error, not the change
    mats = {"wall": {"reflectance": [0.9, 0.9, 0.9], "exitance": [1.0, 1.0, 1.0]}}
    obj = [{"mesh": str(furnace_dir / "box.obj"), "material": "wall"}]
    result, g, history = job(tmp_path, obj, mats, extrapolate=False, tolerance=1e-3)
    _, g_exact, _ = job(tmp_path, obj, mats, tolerance=1e-9, name="exact")  # the discrete solution
    b = g[schema.RADIOSITY_B.name][...].astype(np.float64)
    exact = g_exact[schema.RADIOSITY_B.name][...].astype(np.float64)
    err = np.abs(b - exact).max() / exact.max()
    assert result.converged and err <= 1e-3
    # a rule on the change alone would have stopped much earlier, with a larger error
    first_small = next(h["iteration"] for h in history if h["change"] < 1e-3)
    assert first_small < result.iterations - 5
    assert all(h["monotone"] for h in history)
    assert result.iterations > 30  # measured: 35 plain sweeps


@pytest.mark.parametrize("visibility", ["walk", "parallel"])
def test_single_plane_does_not_light_itself(tmp_path, visibility):
    # an emitting plane facing up under an open (black) sky: every line leaves to the sky,
    # none hits the plane itself, so B = E exactly (rho would amplify any self-hit)
    plane = quad_mesh(tmp_path / "plane.obj", [[0, 0, 0], [0, 0, 1], [1, 0.3, 1], [1, 0.3, 0]])  # tilted
    mats = {"glow": {"reflectance": [0.9, 0.9, 0.9], "exitance": [1.0, 1.0, 1.0]}}
    _, g, _ = job(tmp_path, [{"mesh": plane, "material": "glow"}], mats, resolution=40, radius=12, visibility=visibility)
    hits = visibility_rows(g)
    assert ((hits == -1) | (hits == -2)).all()
    # B = E (times the covered share of a voxel at the plane's outline): no rho * B(self) term
    assert np.allclose(g[schema.RADIOSITY_B.name][...], g[schema.VOXELS_EMISSION_WEIGHT.name][...][:, None], rtol=1e-6)


def test_open_scene_sees_the_background(tmp_path):
    # a black floor under a uniform sky of exitance S receives irradiance S: B = rho S
    plane = quad_mesh(tmp_path / "floor.obj", [[0, 0, 0], [0, 0, 1], [1, 0, 1], [1, 0, 0]])
    raw_mats = {"floor": {"reflectance": [0.5, 0.25, 0.0]}}
    config = parse_config(
        {
            "objects": [{"mesh": plane, "material": "floor"}],
            "materials": raw_mats,
            "scene": {"background": [2.0, 2.0, 2.0]},
            "voxelization": {"resolution": 24},
            "visibility": {"radius": 8},
            "cluster": {"workers": 1},
        },
        tmp_path / "sky.toml",
    )
    result = pipeline.run(config, tmp_path / "sky", verbose=False)
    b = zarr.open_group(str(result.job_dir / "store.zarr"), mode="r")[schema.RADIOSITY_B.name][...]
    assert np.allclose(b, [1.0, 0.5, 0.0], rtol=1e-5)


def test_small_light_emits_its_power(tmp_path):
    g, light, _ = small_light_job(tmp_path)
    h = g.attrs["voxel_size"]
    weight = g[schema.VOXELS_EMISSION_WEIGHT.name][...]
    # its one voxel (0.25 of area) emits the 0.06 of the real light
    assert light.sum() == 1
    assert 100.0 * (weight[light] * h * h).sum() == pytest.approx(100.0 * 0.06, rel=1e-6)


@pytest.mark.parametrize("visibility", ["walk", "parallel"])
@pytest.mark.parametrize("receiver", ["floor", "wall"])
def test_small_light_gives_a_distant_receiver_the_right_power(tmp_path, receiver, visibility):
    # Lines meet the light's voxel wherever they cross its cube, so a gathered light
    # would show its cube's sides too and give the floor far more than it should; the
    # light's voxel shoots its light instead (workers.shoot).
    g, light, rec = small_light_job(tmp_path, receiver, visibility)
    received, exact = received_and_exact(g, light, rec)
    print(f"small light, {receiver}, {visibility}: {received:.4f} W against {exact:.4f} ({received / exact:.4f})")
    # The ratio is printed above (pytest -s): about 1.01 of exact with either method
    # (the light's own reflectance is 0, so only its shot light reaches the receiver);
    # `python -m bench.small_light` prints it over resolutions 12-32.
    assert received == pytest.approx(exact, rel=0.03)
    if receiver == "floor":
        # and the real light at its real place, 4 above the floor: E A F, F = 0.5541
        # (1.062 here: the floor's voxel centres reach 4.25 out, a quarter voxel past its edge)
        assert received == pytest.approx(100.0 * 0.06 * 0.5541, rel=0.08)


@pytest.mark.parametrize("visibility", ["walk", "parallel"])
@pytest.mark.parametrize("receiver", ["floor", "wall"])
def test_floating_panel_light_is_not_brighter_edge_on(tmp_path, receiver, visibility):
    # a 2 x 1.5 panel (20 voxels, floating): its outline's
    # sides are open, and an emitter of under 32 voxels shoots all its voxels.  Before
    # workers.silhouette the floor got 1.140 and the wall 1.491 of exact (walk), 1.116 and 1.499
    # (parallel lines); measured here 1.003 and 1.008 with either method
    g, light, rec = small_light_job(tmp_path, receiver, visibility, size=(2.0, 1.5))
    received, exact = received_and_exact(g, light, rec)
    print(f"panel light, {receiver}, {visibility}: {received:.4f} W against {exact:.4f} ({received / exact:.4f})")
    assert received == pytest.approx(exact, rel=0.04)


@pytest.mark.parametrize("visibility", ["walk", "parallel"])
def test_larger_panel_shoots_only_its_outline(tmp_path, visibility):
    # at resolution 32 the panel has 63 voxels: its outline shoots, its inside is gathered
    # (measured: floor 1.023 with the walk, 1.025 with parallel lines)
    g, light, rec = small_light_job(tmp_path, "floor", visibility, size=(2.0, 1.5), resolution=32)
    received, exact = received_and_exact(g, light, rec)
    print(f"panel light, 63 voxels, {visibility}: {received:.4f} W against {exact:.4f} ({received / exact:.4f})")
    assert light.sum() >= 32
    # an inside that is gathered: light voxels with no open side (measured 35, and 28 on the outline)
    sides = open_sides(g[schema.VOXELS_IJK.name][...], g[schema.VOXELS_NORMAL_INT.name][...],
                       g[schema.OCTREE_CHILDREN.name][...],
                       g.attrs["octree_depth"], light & (g[schema.VOXELS_CREASE.name][...] == 0))
    assert (sides[light] == 0).sum() >= 10 and (sides[light] != 0).sum() >= 10
    assert received == pytest.approx(exact, rel=0.04)


def test_a_small_light_does_not_light_what_lies_behind_it(tmp_path):
    # a light facing down, a ceiling above it and a black floor: the light's back emits
    # nothing, so the ceiling stays black (a gathered emitter's voxel gave lines meeting
    # it from behind its E too)
    light = quad_mesh(tmp_path / "light.obj", [[-0.15, 4, -0.1], [0.15, 4, -0.1], [0.15, 4, 0.1], [-0.15, 4, 0.1]])
    floor = quad_mesh(tmp_path / "floor.obj", [[-4, 0, -4], [-4, 0, 4], [4, 0, 4], [4, 0, -4]])
    ceiling = quad_mesh(tmp_path / "ceiling.obj", [[-4, 6, -4], [4, 6, -4], [4, 6, 4], [-4, 6, 4]])
    objects = [{"mesh": light, "material": "light"}, {"mesh": floor, "material": "black"},
               {"mesh": ceiling, "material": "white"}]
    mats = {"light": {"reflectance": [0.0] * 3, "exitance": [100.0] * 3}, "black": {"reflectance": [0.0] * 3},
            "white": {"reflectance": [0.7] * 3}}
    _, g, _ = job(tmp_path, objects, mats, resolution=16, radius=12)
    names = g.attrs["material_names"]
    mat = g[schema.VOXELS_MATERIAL.name][...]
    b = g[schema.RADIOSITY_B.name][...]
    assert b[mat == names.index("white")].max() == 0.0
    assert b[mat == names.index("light")].min() > 0


@pytest.mark.parametrize("visibility", ["walk", "parallel"])
def test_shot_light_resumes_exactly(tmp_path, visibility):
    # a job stopped after one sweep and run again shoots the light again (the shot is
    # not checkpointed): the same B, bit for bit, as a job never stopped
    light = quad_mesh(tmp_path / "light.obj", [[-0.15, 4, -0.1], [0.15, 4, -0.1], [0.15, 4, 0.1], [-0.15, 4, 0.1]])
    floor = quad_mesh(tmp_path / "floor.obj", [[-4, 0, -4], [-4, 0, 4], [4, 0, 4], [4, 0, -4]])
    wall = quad_mesh(tmp_path / "wall.obj", [[3, 0, -4], [3, 0, 4], [3, 4, 4], [3, 4, -4]])
    objects = [{"mesh": light, "material": "light"}, {"mesh": floor, "material": "white"},
               {"mesh": wall, "material": "white"}]
    mats = {"light": {"reflectance": [0.0] * 3, "exitance": [100.0] * 3}, "white": {"reflectance": [0.7] * 3}}
    first, _, _ = job(tmp_path, objects, mats, resolution=16, radius=12, visibility=visibility, name="stopped",
                      max_iterations=1)
    assert first.iterations == 1 and not first.converged
    resumed, g, _ = job(tmp_path, objects, mats, resolution=16, radius=12, visibility=visibility, name="stopped")
    clean, g_clean, _ = job(tmp_path, objects, mats, resolution=16, radius=12, visibility=visibility, name="clean")
    assert resumed.converged and resumed.iterations == clean.iterations > 1
    assert np.array_equal(g[schema.RADIOSITY_B.name][...], g_clean[schema.RADIOSITY_B.name][...])


def test_dynamic_range_of_two_lights(tmp_path):
    # two lights 1e6 apart in one closed box: the dim light's contribution survives the bright one
    box = box_mesh(tmp_path / "box.obj", (0, 0, 0), (2, 2, 2))
    a = quad_mesh(tmp_path / "a.obj", [[0.2, 1.99, 0.2], [0.6, 1.99, 0.2], [0.6, 1.99, 0.6], [0.2, 1.99, 0.6]])
    objects = [{"mesh": box, "material": "wall"}, {"mesh": a, "material": "lamp"}]
    base = {"wall": {"reflectance": [0.5, 0.5, 0.5]}, "lamp": {"reflectance": [0.0, 0.0, 0.0], "exitance": [1e6, 0.0, 1e6]}}
    _, g_bright, _ = job(tmp_path, objects, base, name="bright")
    # the green channel carries only a 1.0 W/m^2 light: same geometry, scaled 1e-6
    dim = {"wall": base["wall"], "lamp": {"reflectance": [0.0, 0.0, 0.0], "exitance": [1e6, 1.0, 1e6]}}
    _, g_both, _ = job(tmp_path, objects, dim, name="both")
    bb = g_both[schema.RADIOSITY_B.name][...].astype(np.float64)
    # linearity: green = red * 1e-6 everywhere, to float32 precision of the stored result
    assert np.allclose(bb[:, 1], bb[:, 0] * 1e-6, rtol=1e-5, atol=0)


def test_inconsistent_winding_is_repaired_with_a_warning(tmp_path):
    # a closed room whose faces point inward, but 3 of its 12 triangles are wound backwards
    room = trimesh.creation.box(bounds=[[0, 0, 0], [1, 1, 1]])
    room.invert()
    faces = room.faces.copy()
    faces[[0, 5, 9]] = faces[[0, 5, 9]][:, ::-1]
    trimesh.Trimesh(room.vertices, faces, process=False).export(tmp_path / "room.obj")
    mats = {"wall": {"reflectance": [0.5, 0.5, 0.5], "exitance": [1.0, 1.0, 1.0]}}
    with pytest.warns(UserWarning, match=r"room.obj: 3 of 12 faces were wound against"):
        _, g, _ = job(tmp_path, [{"mesh": str(tmp_path / "room.obj"), "material": "wall"}], mats)
    b = g[schema.RADIOSITY_B.name][...]
    assert np.abs(b / 2.0 - 1).max() < 5e-3  # the furnace holds: every face faces inward again


@pytest.mark.parametrize("visibility", ["walk", "parallel"])
def test_touching_boxes_in_a_closed_room(tmp_path, visibility):
    # concave corners (box on floor, box against box): the furnace still holds, so no line leaks
    room = box_mesh(tmp_path / "room.obj", (0, 0, 0), (2, 1, 2))
    a = box_mesh(tmp_path / "a.obj", (0.3, 0, 0.3), (0.9, 0.5, 0.9), inward=False)
    b = box_mesh(tmp_path / "b.obj", (0.9, 0, 0.4), (1.4, 0.3, 0.8), inward=False)
    mats = {"wall": {"reflectance": [0.9, 0.9, 0.9], "exitance": [1.0, 1.0, 1.0]}}
    objects = [{"mesh": p, "material": "wall"} for p in (room, a, b)]
    _, g, _ = job(tmp_path, objects, mats, resolution=40, radius=10, visibility=visibility)
    hits = visibility_rows(g)
    b_ = g[schema.RADIOSITY_B.name][...].astype(np.float64)
    pos = g[schema.VOXELS_POSITION.name][...]
    h = float(g.attrs["voxel_size"])
    # hidden surfaces: the floor under a box (it shares its voxels with the box's bottom
    # face, opposite normals) and the faces where the boxes touch, at x = 0.9
    under = (pos[:, 1] < 0.05) & (
        ((pos[:, 0] > 0.3) & (pos[:, 0] < 0.9) & (pos[:, 2] > 0.3) & (pos[:, 2] < 0.9))
        | ((pos[:, 0] > 0.9) & (pos[:, 0] < 1.4) & (pos[:, 2] > 0.4) & (pos[:, 2] < 0.8))
    )
    seam = (np.abs(pos[:, 0] - 0.9) < h) & (pos[:, 1] < 0.3) & (pos[:, 2] > 0.4 - h) & (pos[:, 2] < 0.8 + h)
    hidden = under | seam
    buried = g[schema.VISIBILITY_BURIED.name][...].astype(bool)
    # workers.buried: only hidden voxels are buried, and nearly all of them (measured
    # 223 and 222 of 238, walk and parallel)
    assert not (buried & ~hidden).any()
    assert buried.sum() > 0.9 * hidden.sum()
    assert (hits == -1).sum() < 5e-4 * (hits >= -1).sum()  # measured 1.5e-4 (walk and parallel)
    # A buried voxel's lines that do not escape see itself, so in a furnace it stays at
    # E / (1 - rho) and the lines that slip into the hidden voxels lose nothing.  rho = 0.9
    # amplifies 10x.  The walk stays within the job's tolerance (the job stops at an error
    # bound of 1e-4 of max |B - E|, 9e-5 of B here); parallel lines, which see more of the
    # hidden seam voxels, within a few percent at worst (a partial voxel's hits next to
    # it, the boxes' bottoms in contact with the floor, are not taken as escaping).
    worst, median = (2e-5, 1e-5) if visibility == "walk" else (3e-2, 3e-4)
    assert np.abs(b_[~hidden] / 10.0 - 1).max() < worst
    assert np.median(np.abs(b_[~hidden] / 10.0 - 1)) < median


@pytest.mark.parametrize("visibility", ["walk", "parallel"])
def test_floor_under_a_block_is_buried_and_dark(tmp_path, visibility):
    # A floor that runs on under a block (the Cornell box's does): its voxels there lie inside
    # a solid and every line from them meets the block from behind.  They must not take the
    # block's lit top (workers.buried): no light reaches them, while the lit floor around
    # the block is not touched by the rule.
    room = box_mesh(tmp_path / "room.obj", (0, 0, 0), (2, 1.5, 2))
    block = box_mesh(tmp_path / "block.obj", (0.6, 0, 0.6), (1.4, 0.6, 1.4), inward=False)
    light = quad_mesh(tmp_path / "light.obj", [(0.7, 1.45, 0.7), (1.3, 1.45, 0.7), (1.3, 1.45, 1.3), (0.7, 1.45, 1.3)])
    mats = {"wall": {"reflectance": [0.7, 0.7, 0.7], "exitance": [0.0, 0.0, 0.0]},
            "lamp": {"reflectance": [0.0, 0.0, 0.0], "exitance": [10.0, 10.0, 10.0]}}
    objects = [{"mesh": room, "material": "wall"}, {"mesh": block, "material": "wall"},
               {"mesh": light, "material": "lamp"}]
    _, g, _ = job(tmp_path, objects, mats, resolution=32, radius=8, visibility=visibility)
    b_ = g[schema.RADIOSITY_B.name][...].astype(np.float64).sum(axis=1)
    pos = g[schema.VOXELS_POSITION.name][...]
    nrm = g[schema.VOXELS_NORMAL.name][...]
    h = float(g.attrs["voxel_size"])
    buried = g[schema.VISIBILITY_BURIED.name][...].astype(bool)
    floor = (pos[:, 1] < h) & (nrm[:, 1] > 0.9)
    inside = (np.abs(pos[:, 0] - 1.0) < 0.4 - h) & (np.abs(pos[:, 2] - 1.0) < 0.4 - h)
    outside = (np.abs(pos[:, 0] - 1.0) > 0.4 + h) | (np.abs(pos[:, 2] - 1.0) > 0.4 + h)
    deep = floor & inside
    assert deep.sum() > 100 and buried[deep].all()
    # no buried voxel outside the block's footprint (one voxel of slack at its rim)
    assert not (buried & outside).any()
    # no light inside a solid: exactly black (the block's top is lit: taken at face value,
    # the lines from under the block would hand its B to the floor there)
    top = (np.abs(pos[:, 1] - 0.6) < h) & (nrm[:, 1] > 0.9) & inside
    assert b_[top].min() > 1.0
    assert b_[deep].max() == 0.0
    assert b_[floor & outside].min() > 0.05


def split_room(tmp_path, thickness):
    """A closed 2 x 1 x 1 room split at x = 0.99 by a wall ``thickness`` thick, a lamp on its -x side: objects, materials."""
    room = box_mesh(tmp_path / "room.obj", (0, 0, 0), (2, 1, 1))
    trimesh.creation.box(bounds=[[0.99, 0, 0], [0.99 + thickness, 1, 1]]).export(tmp_path / "wall.obj")
    lamp = quad_mesh(tmp_path / "lamp.obj", [[0.2, 0.99, 0.2], [0.6, 0.99, 0.2], [0.6, 0.99, 0.6], [0.2, 0.99, 0.6]])
    mats = {"white": {"reflectance": [0.5, 0.5, 0.5]}, "partition": {"reflectance": [0.5, 0.5, 0.5]},
            "lamp": {"reflectance": [0.0, 0.0, 0.0], "exitance": [10.0, 10.0, 10.0]}}
    objects = [{"mesh": str(room), "material": "white"}, {"mesh": str(tmp_path / "wall.obj"), "material": "partition"},
               {"mesh": lamp, "material": "lamp"}]
    return objects, mats


def split_room_job(tmp_path, thickness, visibility):
    """The job of :func:`split_room` at resolution 80 (a voxel of 0.025)."""
    _, g, _ = job(tmp_path, *split_room(tmp_path, thickness), resolution=80, radius=10, visibility=visibility)
    return g


@pytest.mark.parametrize("thickness, thin", [(0.0125, True), (0.025, False)])
def test_a_wall_thinner_than_a_voxel_is_reported(tmp_path, thickness, thin):
    # light leaks through a wall thinner than a voxel (the strict xfail below): the
    # voxelize stage says so, naming the job file and the wall's material
    objects, mats = split_room(tmp_path, thickness)
    config = parse_config({"objects": objects, "materials": mats, "voxelization": {"resolution": 80}},
                          tmp_path / "job.toml")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        voxelize_stage(config, JobDir(tmp_path / "job"), verbose=False)
    said = [str(w.message) for w in caught if "point opposite ways" in str(w.message)]
    assert len(said) == (1 if thin else 0)
    if thin:
        assert "job.toml" in said[0] and "'partition' (" in said[0] and "'white'" not in said[0]


@pytest.mark.parametrize("visibility", ["walk", "parallel"])
def test_one_voxel_thick_double_sided_wall_does_not_leak(tmp_path, visibility):
    # A wall one voxel thick between a lit half and a dark half of a closed
    # room.  Its two faces fall in two voxel layers, each with its own normal, and no
    # light reaches the far side: exactly black.
    h = 2.0 / 80  # the grid's voxel at resolution 80 over the room's 2 units
    g = split_room_job(tmp_path, h, visibility)
    assert g.attrs["voxel_size"] == pytest.approx(h)
    pos = g[schema.VOXELS_POSITION.name][...]
    normal = g[schema.VOXELS_NORMAL.name][...]
    b = g[schema.RADIOSITY_B.name][...]
    # the wall's two faces: a lit layer facing -x, a dark one facing +x (away from the
    # room's walls, floor and ceiling, whose voxels meet them at the wall's rim)
    inner = (pos[:, 1] > 2 * h) & (pos[:, 1] < 1 - 2 * h) & (pos[:, 2] > 2 * h) & (pos[:, 2] < 1 - 2 * h)
    # (voxel centres lie on multiples of h: the planes of the scene's bounds pass through them)
    lit = inner & (np.abs(pos[:, 0] - round(0.99 / h) * h) < 0.3 * h)
    dark_face = inner & (np.abs(pos[:, 0] - round((0.99 + h) / h) * h) < 0.3 * h)
    assert lit.sum() > 1000 and dark_face.sum() > 1000
    assert (normal[lit, 0] < -0.99).all() and (normal[dark_face, 0] > 0.99).all()
    assert b[lit].min() > 0.0
    dark = pos[:, 0] > round(0.99 / h) * h + 0.5 * h
    assert b[dark].max() == 0.0


@pytest.mark.xfail(strict=True, reason="one voxel holds one surface element: the two sides of a wall thinner "
                   "than a voxel share it, so light leaks through (a known limitation)")
def test_thin_double_sided_wall_does_not_leak(tmp_path):
    # a wall half a voxel thick (0.0125, voxel 0.025) between a lit half and a dark half
    g = split_room_job(tmp_path, 0.0125, "walk")
    pos = g[schema.VOXELS_POSITION.name][...]
    b = g[schema.RADIOSITY_B.name][...]
    dark = pos[:, 0] > 1.05
    assert b[dark].max() == 0.0


def split_box(directory):
    """The unit cube as six separate quads, normals inward: closed, but no face shares an edge with another mesh."""
    objects = []
    for k in range(3):
        u, w = np.eye(3)[(k + 1) % 3], np.eye(3)[(k + 2) % 3]  # u x w = e_k
        for side in (0, 1):
            a, b = (w, u) if side else (u, w)  # the face at x_k = 1 turns the other way
            base = np.eye(3)[k] * side
            corners = [base, base + a, base + a + b, base + b]
            objects.append({"mesh": quad_mesh(directory / f"face{k}{side}.ply", corners), "material": "wall"})
    return objects


SPLIT_BOX_MATERIALS = {"wall": {"reflectance": [0.9] * 3, "exitance": [1.0] * 3}}


@pytest.mark.parametrize("visibility", ["walk", "parallel"])
def test_box_of_six_separate_faces_is_a_sane_furnace(tmp_path, visibility):
    # The furnace of test_furnace_converges_to_e_over_one_minus_rho, its faces
    # voxelized one mesh at a time (the test prints its figures with pytest -s).
    # At resolution 20 the walk loses no line and B = 10 everywhere; parallel
    # lines lose a few dozen lines, all at corner voxels, which come out a few
    # percent low: the corner's lines that meet its neighbours from behind see
    # the corner itself, which the lost lines darken.
    result, g, _ = job(tmp_path, split_box(tmp_path), SPLIT_BOX_MATERIALS, resolution=20, visibility=visibility)
    rows = visibility_rows(g)
    lines = int((rows >= -1).sum())  # hits and misses; padding is below -1
    lost = int((rows == -1).sum())
    b = g[schema.RADIOSITY_B.name][...].astype(np.float64) / 10.0
    print(f"split box, {visibility}: {lost} of {lines} lines miss, B / exact in [{b.min():.4f}, {b.max():.4f}]")
    assert result.converged and np.isfinite(b).all()
    assert b.max() < 1 + 1e-3 and b.min() > 0.94
    assert lost < 1e-4 * lines
    if visibility == "walk":
        assert lost == 0 and b.min() > 1 - 1e-3


@pytest.mark.xfail(strict=True, reason="parallel lines lose 36 of 677,070 lines at 6 of the 8 corner voxels "
                   "(resolution 20; the walk loses none): the definition itself (tests/naive.py, "
                   "parallel_line_hits) misses them, so it is the near-x rule, not the kernel")
def test_box_of_six_separate_faces_loses_no_parallel_line(tmp_path):
    _, g, _ = job(tmp_path, split_box(tmp_path), SPLIT_BOX_MATERIALS, resolution=20, visibility="parallel")
    assert (visibility_rows(g) != -1).all()


@pytest.mark.parametrize("visibility, method", [("walk", "jacobi"), ("walk", "gauss-seidel"), ("parallel", "jacobi")])
def test_anderson_mixing_furnace(furnace_dir, tmp_path, visibility, method):
    # rho = 0.999 in the closed box with Anderson mixing instead of the
    # extrapolation: the same answer within 0.5%, in a few sweeps.
    # Gauss-Seidel too: its sweep works in place, so S(x) must not be the
    # very array x, or the first residual is 0 and the job stops "converged"
    # after one sweep.
    rho = 0.999
    mats = {"wall": {"reflectance": [rho, rho / 2, rho], "exitance": [1.0, 2.0, 0.0]}}
    result, g, history = job(tmp_path, [{"mesh": str(furnace_dir / "box.obj"), "material": "wall"}], mats,
                             visibility=visibility, method=method, anderson=3)
    b = g[schema.RADIOSITY_B.name][...].astype(np.float64)
    exact = np.array([1.0, 2.0, 0.0]) / (1 - np.array([rho, rho / 2, rho]))
    assert np.isfinite(b).all() and (b[:, 2] == 0).all()
    assert np.abs(b[:, :2] / exact[:2] - 1).max() < 5e-3
    print(f"anderson furnace {visibility}, {method}: {result.iterations} sweeps, max error {np.abs(b[:, :2] / exact[:2] - 1).max():.2e}")
    # the sweeps are printed above (pytest -s): a few for the walk's Jacobi,
    # far more for Gauss-Seidel, whose residual grows every other sweep at
    # first, and each time the mixing restarts (the history's "mixed"):
    # slower, but the same answer
    assert result.converged and result.iterations <= (40 if method == "jacobi" else 220)
