"""The users' outputs: sensor points, surfaces.csv, the energy balance, view factors (issue 24).

Sensor points are checked against the exact irradiance a Lambertian
rectangle gives a point (:mod:`reference.lighting`), in a furnace (every
surface B = 1: every point reads 1), and for the rule that a point never sees
the surface it lies on from behind.  View factors are checked on the unit
cube against Howell's values.
"""

import csv
import subprocess
import sys

import numpy as np
import pytest

import pipeline
from pipeline.config import ConfigError, parse_config
from pipeline.stages.sensors import grid_points, read_points
from reference import lighting
from reference.scenes import box_shell
from workers.bundles import Octree
from workers.octree import build_octree, depth_for, morton_order
from workers.render import cosine_directions, probe
from workers.results import Groups, illuminance, view_factors

slow = pytest.mark.slow


def _probe(ijk, nq, b, points, normals, dims, rays=1024, background=(0, 0, 0)):
    depth = depth_for(dims)
    n = len(ijk)
    normal = nq / np.linalg.norm(nq, axis=1, keepdims=True)
    return probe(Octree(build_octree(ijk, depth), depth, np.array(dims)), np.zeros(3), 1.0, np.array(points, float),
                 np.array(normals, float), b, np.ones(n, np.int32), normal, np.zeros((n, 3), np.int32), background,
                 rays)


def test_cosine_directions_are_spread_as_cos_over_pi():
    d = cosine_directions(20000)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
    assert d[:, 2].min() > 0
    # E[cos] = 2/3 and E[cos^2] = 1/2 under cos(theta)/pi
    assert abs(d[:, 2].mean() - 2 / 3) < 1e-4 and abs((d[:, 2] ** 2).mean() - 0.5) < 1e-4
    # no preferred azimuth
    assert np.abs(d[:, :2].mean(axis=0)).max() < 1e-3


def _element_box(size):
    """The inner faces of a cube [1, size]^3 as surface elements: one per face a shell voxel lies on.

    Each face's plane passes through its voxels' centres (anchors 0); an
    edge voxel holds two elements, a corner three, as ``workers.elements``
    makes them.  Returns ``(ijk (N, 3), normals (N, 3), count (N,), children, depth)``.
    """
    from workers.element_lines import leaf_elements

    vox, _, _ = box_shell(size)
    ijk, normal, first = [], [], []
    for v in vox:
        first.append(len(ijk))
        for a in range(3):
            for end, sign in ((1, 1.0), (size, -1.0)):
                if v[a] == end:
                    ijk.append(v)
                    normal.append(np.eye(3)[a] * sign)
    first.append(len(ijk))
    ijk, first = np.array(ijk, np.int32), np.array(first, np.int64)
    count = np.zeros(len(ijk), np.int32)
    count[first[:-1]] = np.diff(first)
    depth = depth_for((size + 2,) * 3)
    return ijk, np.array(normal), count, leaf_elements(build_octree(vox, depth), first), depth


def test_points_in_a_furnace_read_its_radiosity():
    # every inner face of a closed box has B = 3: a point anywhere inside, facing any way, reads 3
    ijk, normal, count, children, depth = _element_box(10)
    n = len(ijk)
    points = np.array([[6.0, 6.0, 6.0], [2.5, 6.0, 6.0], [6.0, 3.0, 9.0], [4.2, 7.7, 5.1], [1.6, 1.7, 10.4]])
    normals = np.array([[0, 0, 1], [1, 0, 0], [0, -1, 0], [1, 2, -3], [1, 1, -1]], float)
    e = probe(Octree(children, depth, np.array([12, 12, 12])), np.zeros(3), 1.0, points, normals,
              np.full((n, 3), 3.0), count, normal, np.zeros((n, 3), np.int32), (0, 0, 0), 4096)
    assert np.allclose(e, 3.0, rtol=0, atol=1e-12)


def test_a_point_on_a_surface_never_sees_it_from_behind():
    # a floor of B = 5 at z = 4 (one voxel layer, facing up) in a 16^3 grid, nothing else, a black sky
    g = np.arange(16)
    i, j = np.meshgrid(g, g, indexing="ij")
    ijk = np.stack([i.ravel(), j.ravel(), np.full(i.size, 4)], 1).astype(np.int32)
    ijk = ijk[morton_order(ijk)]
    nq = np.tile([0, 0, 4096], (len(ijk), 1)).astype(np.int32)
    b = np.full((len(ijk), 3), 5.0)
    # in the floor's voxel (its plane is z = 4.5), below the plane: nothing either way (the
    # floor from behind, then the black sky); above it facing up: the sky
    inside = _probe(ijk, nq, b, [[8.0, 8.0, 4.3], [8.0, 8.0, 4.3], [8.0, 8.0, 4.7]],
                    [[0, 0, 1], [0, 0, -1], [0, 0, 1]], (16, 16, 16))
    assert np.all(inside == 0.0)
    # above the plane facing down, in the voxel and above it: the floor, but what passes beyond its 16 x 16 edge
    above = _probe(ijk, nq, b, [[8.0, 8.0, 4.7], [8.0, 8.0, 5.5]], [[0, 0, -1], [0, 0, -1]], (16, 16, 16),
                   rays=4096)
    for e, d in zip(above[:, 0], (0.2, 1.0)):
        assert abs(e / (5.0 * 4 * lighting._corner_factor(8.0, 8.0, d)) - 1) < 0.01


def test_a_point_outside_every_surface_reads_the_background():
    ijk = np.array([[1, 1, 1]], np.int32)
    nq = np.array([[0, 0, 4096]], np.int32)
    e = _probe(ijk, nq, np.ones((1, 3)), [[5.0, 5.0, 5.0]], [[0, 0, 1]], (8, 8, 8), background=(2.0, 1.0, 0.5))
    assert np.array_equal(e, [[2.0, 1.0, 0.5]])


def test_illuminance_is_radiances_convention():
    assert illuminance([1.0, 1.0, 1.0]) == pytest.approx(179.0)
    assert illuminance([[0.0, 1.0, 0.0]])[0] == pytest.approx(179.0 * 0.670)


def test_view_factors_aggregate_by_area_and_close():
    # three elements in two groups; the fake store: element e's lines meet x at F[e] and the sky at sky[e]
    f = np.array([[0.0, 0.5, 0.2], [0.3, 0.0, 0.4], [0.6, 0.1, 0.0]])
    sky = np.array([0.1, 0.2, 0.3])
    own = 1.0 - f.sum(axis=1) - sky  # the lines the buried rule turns back
    g = Groups(np.array([0, 0, 1]), np.array([0, 0]), np.array([0, 1]), np.array([True, True]))
    area = np.array([1.0, 3.0, 2.0])
    F, a, turned = view_factors(lambda x: f @ x + sky[:, None], g, area, sky, np.ones(3, bool))
    assert np.allclose(a, [4.0, 2.0])
    to1 = (1.0 * (f[0, 0] + f[0, 1] + own[0]) + 3.0 * (f[1, 0] + f[1, 1] + own[1])) / 4.0
    assert F[0, 0] == pytest.approx(to1)
    assert F[1, 0] == pytest.approx(f[2, 0] + f[2, 1])
    assert F[1, 2] == pytest.approx(sky[2])
    assert np.allclose(F.sum(axis=1), 1.0)
    assert np.allclose(turned, [(1.0 * own[0] + 3.0 * own[1]) / 4.0, own[2]])


def test_sensor_grid_cells_and_points_file(tmp_path):
    from pipeline.config import SensorSpec

    spec = SensorSpec(name="wp", axis="-z", height=0.8, spacing=1.0, margin=0.5)
    points, normals = grid_points(spec, (np.zeros(3), np.array([5.0, 4.0, 3.0])))
    assert points.shape == (4 * 3, 3)  # 4 m x 3 m inside the margin, 1 m cells
    assert np.allclose(points[:, 2], 0.8) and np.allclose(normals, [0, 0, -1])
    assert np.allclose(np.unique(points[:, 0]), [1.0, 2.0, 3.0, 4.0])
    path = tmp_path / "p.pts"
    path.write_text("# x y z dx dy dz\n1 2 3 0 0 2\n\n4 5 6 1 0 0  # a comment\n")
    p, d = read_points(path)
    assert p.tolist() == [[1, 2, 3], [4, 5, 6]] and d.tolist() == [[0, 0, 1], [1, 0, 0]]
    path.write_text("1 2 3 0 0\n")
    with pytest.raises(ConfigError, match=r"p\.pts: line 1: a sensor is six numbers"):
        read_points(path)
    path.write_text("1 2 3 0 0 0\n")
    with pytest.raises(ConfigError, match="line 1: the direction dx dy dz is zero"):
        read_points(path)


@pytest.mark.parametrize("sensor, message", [
    ({"name": "a", "height": 0.8}, "height and spacing"),
    ({"name": "a", "spacing": 0.5}, "height and spacing"),
    ({"name": "a", "points": "p.pts", "height": 1.0}, "exclude each other"),
    ({"name": "a", "points": "missing.pts"}, "file not found"),
    ({"name": "a", "height": 1, "spacing": 0.5, "axis": "w"}, "axis"),
    ({"name": "a/b", "height": 1, "spacing": 0.5}, "name"),
])
def test_sensor_config_errors_name_the_key(tmp_path, sensor, message):
    mesh = lighting.quad(tmp_path / "q.obj", [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    (tmp_path / "p.pts").write_text("0 0 1 0 0 1\n")
    raw = {"objects": [{"mesh": str(mesh), "material": "m"}], "materials": {"m": {"reflectance": [0.5] * 3}},
           "sensors": [sensor]}
    with pytest.raises(ConfigError, match=r"\[\[sensors\]\] #1") as err:
        parse_config(raw, tmp_path / "job.toml")
    assert message in str(err.value)


# ----------------------------------------------------------------------------
# whole jobs


@pytest.fixture(scope="module")
def light_job(tmp_path_factory):
    d = tmp_path_factory.mktemp("light")
    config, exact = lighting.light_over_floor(d)
    result = pipeline.run(config, d / "job", verbose=False)
    return result, exact


@slow
def test_sensor_points_match_the_exact_irradiance_of_a_light(light_job):
    result, exact = light_job
    z = np.load(result.job_dir / "sensors" / "up.npz")
    err = z["irradiance"][:, 0] / exact - 1
    # the light's voxels: a 2 x 2 light at h = 0.5 covers 5 x 5 voxels, its rim ones in part
    assert np.abs(err).max() < 0.06, err
    rows = list(csv.DictReader(open(result.job_dir / "sensors.csv")))
    assert [r["name"] for r in rows] == ["up", "workplane"]
    assert int(rows[1]["points"]) == 49  # 7 x 7 one-unit cells inside the half-unit margin
    assert float(rows[1]["uniformity"]) == pytest.approx(float(rows[1]["lux_min"]) / float(rows[1]["lux_mean"]),
                                                         rel=1e-3)


@slow
def test_surface_elements_light_radiates_its_mesh_power(tmp_path):
    # the light's corners are pixel centres (h = 0.5): each is a quarter of a pixel of light
    # (python -m bench.outputs measures its sensors against the exact irradiance)
    from pipeline.stages.voxelize import voxelize_stage
    from pipeline.stores import JobDir
    from workers.emission import voxel_area

    config, _ = lighting.light_over_floor(tmp_path, elements=True)
    job = JobDir(tmp_path / "job")
    job.root.mkdir()
    vox = voxelize_stage(config, job, verbose=False)
    emitted = (vox.exitance[vox.material, 0] * vox.emission_weight) @ (voxel_area(vox.normal) * vox.grid.h**2)
    assert emitted == pytest.approx(lighting.LIGHT_EXITANCE * 4.0, rel=1e-6)


@slow
def test_probe_after_the_fact_reads_what_the_job_read(light_job, tmp_path):
    result, _ = light_job
    results = pipeline.open(result.job_dir)
    pts = lighting.UP_SENSORS
    again = results.probe(pts, np.tile([0.0, 1.0, 0.0], (len(pts), 1)), rays=16384)
    assert np.array_equal(again, np.load(result.job_dir / "sensors" / "up.npz")["irradiance"])
    (tmp_path / "two.pts").write_text("0 1 0 0 1 0\n2 1 1 0 1 0\n")
    run = subprocess.run([sys.executable, "-m", "pipeline.cli", "probe", str(result.job_dir), str(tmp_path / "two.pts"),
                          "--rays", "16384"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    two = np.load(result.job_dir / "sensors" / "two.npz")["irradiance"]
    assert np.array_equal(two, again[[1, 4]])


@slow
def test_surfaces_table_and_energy_balance(light_job):
    result, _ = light_job
    rows = {r["object"]: r for r in csv.DictReader(open(result.job_dir / "surfaces.csv"))}
    assert set(rows) == {"light", "floor"}
    assert float(rows["floor"]["mesh_area"]) == pytest.approx(64.0)
    assert float(rows["light"]["mesh_area"]) == pytest.approx(4.0)
    # the floor absorbs half of what reaches it and reflects the other half
    assert float(rows["floor"]["absorbed_r"]) == pytest.approx(float(rows["floor"]["reflected_r"]), rel=1e-5)
    e = result.energy
    assert e["from_sky"].tolist() == [0.0, 0.0, 0.0]
    assert e["emitted"][0] == pytest.approx(float(rows["light"]["emitted_r"]))
    # a light over an open floor: most escapes; emitted = absorbed + escaped up to the
    # method's non-reciprocity (workers.results.energy_balance)
    assert np.abs(e["imbalance"]).max() < 0.05, e


@slow
def test_export_round_trip_and_values_on_the_mesh(light_job):
    import trimesh

    from pipeline.export import export, read_ply_values

    result, _ = light_job
    written = export(result.job_dir, verbose=False)
    assert set(written) == {"light", "floor"}
    for name, w in written.items():
        ply = read_ply_values(result.job_dir / "mesh" / f"{name}.ply")
        assert np.array_equal(np.stack([ply["x"], ply["y"], ply["z"]], 1), w["vertices"].astype(np.float32))
        for k, c in enumerate("rgb"):
            assert np.array_equal(ply[f"B_{c}"], w["B"][:, k]) and np.array_equal(ply[f"H_{c}"], w["H"][:, k])
        assert np.array_equal(ply["lux"], w["lux"])
        glb = trimesh.load(str(result.job_dir / "mesh" / f"{name}.glb"), process=False, force="mesh")
        assert np.allclose(glb.vertices, w["vertices"], atol=1e-5)
        assert np.array_equal(np.ravel(glb.vertex_attributes["_lux"]), w["lux"])
        assert np.array_equal(glb.visual.vertex_colors[:, :3], np.stack([ply["red"], ply["green"], ply["blue"]], 1))
    # the floor's vertices carry the elements' H, which sensors facing up at the same places read; the
    # elements' direct light aliases from voxel to voxel (README, Known limitations), the sensors' does not
    floor = written["floor"]
    inner = np.abs(floor["vertices"][:, [0, 2]]).max(axis=1) < 3.0
    sensors = pipeline.open(result.job_dir).probe(floor["vertices"][inner] + [0, 0.01, 0], [0, 1.0, 0], rays=4096)
    assert abs(floor["H"][inner, 0].mean() / sensors[:, 0].mean() - 1) < 0.03
    assert np.abs(floor["H"][inner, 0] / sensors[:, 0] - 1).max() < 0.2
    # the light's own vertices carry the light's B, never the floor's
    assert written["light"]["B"][:, 0].min() > 10 * floor["B"][:, 0].max()


@pytest.fixture(scope="module")
def cube_job(tmp_path_factory):
    d = tmp_path_factory.mktemp("cube")
    result = pipeline.run(lighting.unit_cube(d), d / "job", verbose=False, view_factors=True)
    z = np.load(result.job_dir / "view_factors.npz")
    labels = list(z["labels"])
    inner = [labels.index(f"face{i}/grey") for i in range(6)]
    return z["F"], z["area"], inner, result.job_dir, z["turned_back"]


def _cube_errors(F, inner):
    f = F[np.ix_(inner, inner)]
    opposite = np.array([f[i, i ^ 1] for i in range(6)]) / lighting.CUBE_OPPOSITE - 1
    adjacent = np.array([f[i, j] for i in range(6) for j in range(6) if i // 2 != j // 2]) / lighting.CUBE_ADJACENT - 1
    return opposite, adjacent


@slow
def test_unit_cube_view_factors(cube_job):
    F, area, inner, job_dir, turned = cube_job
    assert "<svg" in (job_dir / "report.html").read_text()  # the sweeps' convergence, drawn
    opposite, adjacent = _cube_errors(F, inner)
    # the walk's surface elements at 24 voxels a side, R = 12
    assert np.abs(opposite).max() < 0.04 and np.abs(adjacent).max() < 0.02, (opposite, adjacent)
    assert np.allclose(F[inner].sum(axis=1), 1.0, atol=1e-9)
    # no line of a face is turned back or lost: every one meets a face or the sky
    assert np.all(turned[inner] < 1e-9)
    assert np.all(F[inner][:, -1] < 1e-3)  # the inner faces see no sky
    af = area[inner, None] * F[np.ix_(inner, inner)]
    assert np.abs(af - af.T).max() / af.max() < 0.02  # reciprocity


@slow
@pytest.mark.xfail(strict=True, reason="opposite faces come out a few percent low: a face's voxel layer "
                                       "stops lines that pass beside it (issue 22, sub-voxel occlusion)")
def test_unit_cube_view_factors_within_one_percent(cube_job):
    F, _, inner, _, _ = cube_job
    opposite, adjacent = _cube_errors(F, inner)
    assert np.abs(opposite).max() < 0.01 and np.abs(adjacent).max() < 0.01


def test_camera_exposure_is_read_and_written_back(tmp_path):
    from pipeline.config import config_document, dump_config, load_config

    mesh = lighting.quad(tmp_path / "q.obj", [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    raw = {"objects": [{"mesh": str(mesh), "material": "m"}], "materials": {"m": {"reflectance": [0.5] * 3}},
           "cameras": [{"name": "a", "position": [0.5, 0.5, 3], "look_at": [0.5, 0.5, 0], "exposure": 0.25},
                       {"name": "b", "position": [0.5, 0.5, 3], "look_at": [0.5, 0.5, 0]}]}
    config = parse_config(raw, tmp_path / "job.toml")
    assert [c.exposure for c in config.cameras] == [0.25, None]
    (tmp_path / "again.toml").write_text(dump_config(config))
    assert load_config(tmp_path / "again.toml").cameras == config.cameras
    assert "exposure" not in config_document(config)["cameras"][1]
    raw["cameras"][0]["exposure"] = 0.0
    with pytest.raises(ConfigError, match=r"\[\[cameras\]\] #1 exposure"):
        parse_config(raw, tmp_path / "job.toml")


def test_false_colour_scale_and_stops():
    from pipeline.images import FALSE_COLOUR_STOPS, false_colour, nice_top

    assert nice_top([0.0, 130.0, 180.0]) == 200.0 and nice_top([3.2]) == 5.0 and nice_top([0.0]) == 1.0
    img = false_colour(np.array([[0.0, 50.0, 100.0, 250.0, np.nan]]), 100.0)
    assert img[0, 0].tolist() == FALSE_COLOUR_STOPS[0].tolist()
    assert img[0, 2].tolist() == img[0, 3].tolist() == FALSE_COLOUR_STOPS[-1].tolist()  # clipped at the top
    assert img[0, 1].tolist() == FALSE_COLOUR_STOPS[4].tolist()  # the middle stop
    assert img[0, 4].tolist() == [0, 0, 0]


@slow
def test_report_page_is_self_contained(light_job):
    result, _ = light_job
    page = (result.job_dir / "report.html").read_text()
    for heading in ("Summary", "Sensors", "Surfaces", "Energy balance", "Convergence"):
        assert f"<h2>{heading}</h2>" in page
    assert "workplane" in page and "floor" in page
    assert "the last with a residual of 0" in page  # the floor sees only the light and the sky
    # nothing fetched from elsewhere: the only URL is the SVG namespace
    assert page.count("http") == page.count('xmlns="http://www.w3.org/2000/svg"')
    assert "<script" not in page


@slow
def test_a_script_without_a_main_guard_is_refused_at_once(tmp_path):
    script = tmp_path / "job.py"
    script.write_text("import pipeline\nfrom reference import lighting\n"
                      f"config, _ = lighting.light_over_floor({str(tmp_path / 's')!r})\n"
                      f"pipeline.run(config, {str(tmp_path / 'job')!r}, verbose=False)\n")
    run = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert run.returncode != 0
    assert "no __main__ guard" in run.stderr and 'if __name__ == "__main__":' in run.stderr
    assert not (tmp_path / "job" / "store.zarr").exists()  # refused before any work


def test_validate_checks_a_config_and_its_files_and_runs_nothing(tmp_path):
    from click.testing import CliRunner

    from pipeline.cli import main

    from pipeline.config import dump_config

    config, _ = lighting.light_over_floor(tmp_path)
    path = tmp_path / "job.toml"
    path.write_text(dump_config(config))
    ok = CliRunner().invoke(main, ["validate", str(path)])
    assert ok.exit_code == 0 and "valid" in ok.output and "2 sensor sets" in ok.output
    assert not any(p.name == "store.zarr" for p in tmp_path.rglob("*"))
    (tmp_path / "up.pts").write_text("0 0 0 0 0\n")
    bad = CliRunner().invoke(main, ["validate", str(path)])
    assert bad.exit_code == 2 and "up.pts: line 1" in bad.output
