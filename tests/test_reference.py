"""The pipeline against an external reference: the Cornell box path-traced by Mitsuba 3.

``tests/data/cornell_reference.npz`` holds Mitsuba's radiosity at 20,000
random voxels of the default Cornell job (``configs/cornell_box/cornell_box.toml``),
``tests/data/cornell_walk_reference.npz`` at all 14,062 voxels of the paper's line walk
at resolution 48 (``cornell_box_walk.toml``); each voxel's value is the mean over
4 points of its surface inside its cube (the ``reference`` package).
Regenerate with ``python -m bench.mitsuba_reference JOBDIR --subset 20000
--store tests/data/cornell_reference.npz`` on a job of the config (no subset and
``cornell_walk_reference.npz`` for the walk).  The end-to-end tests need no
Mitsuba: they rerun the job and compare with the stored reference.  The
targets: every surface's mean B within 3% per channel, and a per-voxel
relative RMSE under 10% (docs/accuracy.md, *Against Mitsuba 3*).

The tests of the reference machinery itself need Mitsuba and are skipped
without it.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

import reference as R
from pipeline import schema

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "cornell_box" / "cornell_box.toml"
CONFIG_WALK = ROOT / "configs" / "cornell_box" / "cornell_box_walk.toml"
STORED = ROOT / "tests" / "data" / "cornell_reference.npz"
STORED_WALK = ROOT / "tests" / "data" / "cornell_walk_reference.npz"


# ----------------------------------------------------------------------------
# end to end, no Mitsuba needed


def _cornell_against_stored(tmp_path_factory, config_path, stored):
    import pipeline
    from pipeline.config import load_config
    from pipeline.scene import load_scene
    from pipeline.stores import JobDir

    if not stored.is_file():
        pytest.fail(f"{stored} is missing: {R.REGENERATE_HINT}")
    ref = R.load_reference(stored)
    config = load_config(config_path)
    job = tmp_path_factory.mktemp("reference") / "job"
    pipeline.run(config, job, verbose=False)

    import zarr

    ijk = np.asarray(zarr.open_group(str(JobDir(job).store_path), mode="r")[schema.VOXELS_IJK.name][...])
    if len(ijk) != ref["n_voxels"] or not np.array_equal(ijk[ref["ids"]], ref["ijk"]):
        pytest.fail(
            f"the voxels of {config_path.name}'s job ({len(ijk)}) no longer match those of {stored.name} "
            f"({ref['n_voxels']}): {R.REGENERATE_HINT}"
        )
    digest = R.scene_hash(load_scene(config), config.scene.background, config.voxelization.resolution)
    if digest != ref["config_hash"]:
        pytest.fail(f"the Cornell scene (triangles, materials) changed since {stored.name} was stored: {R.REGENERATE_HINT}")
    return R.compare(job, ref), job


@pytest.fixture(scope="module")
def cornell_comparison(tmp_path_factory):
    return _cornell_against_stored(tmp_path_factory, CONFIG, STORED)[0]


@pytest.fixture(scope="module")
def cornell_walk_run(tmp_path_factory):
    return _cornell_against_stored(tmp_path_factory, CONFIG_WALK, STORED_WALK)


@pytest.fixture(scope="module")
def cornell_walk_comparison(cornell_walk_run):
    return cornell_walk_run[0]


@pytest.mark.slow
def test_seen_voxels_are_those_the_camera_sees(cornell_walk_run):
    # the voxels a camera ray meets first: they face the camera (measured: all but 28 of
    # 9,862 outside creases, a ray grazing a staircase), none lies under a block
    import zarr

    from pipeline.config import load_config
    from pipeline.stores import JobDir
    from workers.buried import SEALED

    _, job = cornell_walk_run
    seen = R.seen_voxels(job)
    g = zarr.open_group(str(JobDir(job).store_path), mode="r")
    pos, normal = g[schema.VOXELS_POSITION.name][...], g[schema.VOXELS_NORMAL.name][...]
    crease, buried = g[schema.VOXELS_CREASE.name][...], g[schema.VISIBILITY_BURIED.name][...]
    (cam,) = load_config(JobDir(job).config_path).cameras
    facing = ((np.asarray(cam.position) - pos) * normal).sum(axis=1) > 0
    assert 0.5 < seen.mean() < 0.9  # measured 0.706: the blocks' far sides and what lies under them are not seen
    assert facing[seen & (crease == 0)].mean() > 0.99
    assert (buried == SEALED).any() and not seen[buried == SEALED].any()
    ref = R.load_reference(STORED_WALK)
    keep = seen[ref["ids"]]
    sub = R.subset_reference(ref, keep)
    assert np.array_equal(sub["ids"], ref["ids"][keep]) and np.array_equal(sub["b_ref"], ref["b_ref"][keep])
    assert sub["samples"] == ref["samples"]


# The measured figures beside the assertions are what ``python -m bench.mitsuba_reference
# JOBDIR`` reports for a job of the config (the default one: resolution 160, R = 30, parallel
# lines), as does a failing assertion (docs/accuracy.md, *Against Mitsuba 3*).  The floor is the
# worst surface; the edge and corner voxels, one hemisphere for two faces lit very differently,
# carry most of the per-voxel error.


def _worst(report):
    return max(abs(e) for s in report["surfaces"] for e in s["rel_error"])


@pytest.mark.slow
def test_cornell_accuracy_does_not_regress(cornell_comparison):
    report = cornell_comparison
    assert _worst(report) < 0.03, R.format_report(report)  # measured 2.81%
    assert report["voxel_rel_rmse_flat"] < 0.09, R.format_report(report)  # measured 7.85%
    # edge and corner voxels: one hemisphere for two faces comes out low in sum (measured 0.904)
    assert report["voxel_rel_rmse_edge"] < 0.45, R.format_report(report)  # measured 39.8%
    assert 0.85 < report["edge_sum_ratio"] < 1.0, R.format_report(report)
    light = next(s for s in report["surfaces"] if s["surface"] == "light")
    assert all(abs(e) < 0.01 for e in light["rel_error"])


@pytest.mark.slow
def test_cornell_walk_accuracy_does_not_regress(cornell_walk_comparison):
    # the paper's line walk at resolution 48, R 16: measured worst surface -8.59% (the floor:
    # the blocks' shadows come out too wide), per-voxel RMSE 28.5%
    report = cornell_walk_comparison
    assert _worst(report) < 0.09, R.format_report(report)
    assert report["voxel_rel_rmse"] < 0.32, R.format_report(report)
    assert 0.85 < report["edge_sum_ratio"] < 1.0, R.format_report(report)  # measured 0.896
    light = next(s for s in report["surfaces"] if s["surface"] == "light")
    assert all(abs(e) < 0.01 for e in light["rel_error"])


@pytest.mark.slow
def test_cornell_surface_means_match_mitsuba(cornell_comparison):
    report = cornell_comparison
    table = R.format_report(report)
    bad = [
        f"{s['surface']}: {', '.join(f'{100 * e:+.2f}%' for e in s['rel_error'])}"
        for s in report["surfaces"]
        if not all(abs(e) < R.SURFACE_TARGET for e in s["rel_error"])
    ]
    assert not bad, f"surface means off by more than {100 * R.SURFACE_TARGET:.0f}%: {'; '.join(bad)}\n{table}"


@pytest.mark.slow
def test_cornell_per_voxel_rmse_against_mitsuba(cornell_comparison):
    report = cornell_comparison
    assert report["voxels_used"] > 0.9 * report["voxels"]  # the floor under the blocks is left out
    assert report["voxel_rel_rmse"] < R.VOXEL_RMSE_TARGET, (
        f"per-voxel relative RMSE {100 * report['voxel_rel_rmse']:.2f}% >= {100 * R.VOXEL_RMSE_TARGET:.0f}%\n"
        + R.format_report(report)
    )


@pytest.mark.parametrize("stored", [STORED, STORED_WALK], ids=["default", "walk"])
def test_stored_reference_is_quiet_enough(stored):
    """The stored reference's own noise is far below the errors it measures."""
    ref = R.load_reference(stored)
    assert ref["patch"] == 4
    lit = ref["b_ref"].sum(axis=1) > R.DEFAULT_FLOOR * np.median(ref["b_ref"].sum(axis=1))
    rel = ref["stderr"][lit] / ref["b_ref"][lit]
    assert np.sqrt(np.mean(rel**2)) < 0.3 * R.VOXEL_RMSE_TARGET
    for s in np.unique(ref["surface"]):
        sel = lit & (ref["surface"] == s)
        mean_rel_err = np.sqrt((ref["stderr"][sel] ** 2).sum(axis=0)) / ref["b_ref"][sel].sum(axis=0)
        assert np.all(mean_rel_err < 0.1 * R.SURFACE_TARGET), ref["surface_names"][s]


# ----------------------------------------------------------------------------
# helpers, no Mitsuba needed


def test_closest_point_on_triangles_matches_dense_sampling():
    rng = np.random.default_rng(3)
    tri = rng.normal(size=(5, 3, 3))
    p = rng.normal(size=(40, 3)) * 2
    q, d2 = R.closest_on_triangles(p, tri[:, 0], tri[:, 1], tri[:, 2])
    # dense barycentric samples of each triangle: none is closer than q
    u, v = np.meshgrid(np.linspace(0, 1, 81), np.linspace(0, 1, 81))
    keep = u + v <= 1
    u, v = u[keep], v[keep]
    for t in range(len(tri)):
        s = tri[t, 0] + u[:, None] * (tri[t, 1] - tri[t, 0]) + v[:, None] * (tri[t, 2] - tri[t, 0])
        dense = np.min(np.sum((p[:, None] - s[None]) ** 2, axis=-1), axis=1)
        assert np.all(d2[:, t] <= dense + 1e-12)
        assert np.all(np.sqrt(d2[:, t]) >= np.sqrt(dense) - 0.05)
        assert np.allclose(np.sum((p - q[:, t]) ** 2, axis=1), d2[:, t])


def _quad(corners):
    a, b, c, d = (np.asarray(x, float) for x in corners)
    return [np.array([a, b, c]), np.array([a, c, d])]


def test_patch_points_cover_the_surface_inside_the_cube():
    """Points of a flat voxel lie on its face; an edge voxel's points split between its two faces by area."""
    # a floor y = 0 (normal +y) and a wall x = 0 (normal +x) meeting along the z axis: a concave edge
    floor = _quad([[0, 0, 0], [0, 0, 10], [10, 0, 10], [10, 0, 0]])
    wall = _quad([[0, 0, 0], [0, 10, 0], [0, 10, 10], [0, 0, 10]])
    tri = np.array(floor + wall)
    assert np.cross(tri[0, 1] - tri[0, 0], tri[0, 2] - tri[0, 0])[1] > 0  # the floor faces +y
    tmat = np.zeros(len(tri), np.int64)
    centres = np.array([[5.5, 0.25, 5.5],    # on the floor, 1/4 voxel above it: a flat voxel
                        [0.25, 0.25, 5.5],   # on the edge: 0.75 of floor and 0.75 of wall in its cube
                        [5.5, 5.5, 5.5]])    # in the air: no surface in its cube
    q, face, mat, found, spread = R.patch_points(centres, np.zeros(3, np.int64), tri, tmat, 1.0, k=8, seed=1)
    assert found.tolist() == [True, True, False]
    assert np.all(np.abs(q[:2] - centres[:2, None]) <= 0.5 + 1e-12)  # inside the cube
    assert np.allclose(q[0, :, 1], 0.0) and np.allclose(face[0], [0, 1, 0]) and spread[0] == pytest.approx(1.0)
    on_floor = np.isclose(q[1, :, 1], 0.0)
    on_wall = np.isclose(q[1, :, 0], 0.0)
    assert np.all(on_floor ^ on_wall)
    # equal areas, 8 strata: exactly 4 points each, each with its own face's normal
    assert on_floor.sum() == 4 and on_wall.sum() == 4
    assert np.allclose(face[1][on_floor], [0, 1, 0]) and np.allclose(face[1][on_wall], [1, 0, 0])
    assert spread[1] == pytest.approx(0.0, abs=1e-12)
    # the flat voxel's points are spread over its whole 1 x 1 patch: their mean is near its centre
    many, _, _, _, _ = R.patch_points(centres[:1], np.zeros(1, np.int64), tri, tmat, 1.0, k=400, seed=2)
    assert np.allclose(many[0].mean(axis=0)[[0, 2]], [5.5, 5.5], atol=0.05)
    # another material's surface in the cube does not count, unless asked for (then with its material)
    _, _, _, found_own, _ = R.patch_points(centres[:1], np.ones(1, np.int64), tri, tmat, 1.0, k=4)
    assert not found_own[0]
    _, _, mat_any, found_any, _ = R.patch_points(centres[:1], np.ones(1, np.int64), tri, tmat, 1.0, k=4, own_material=False)
    assert found_any[0] and (mat_any == 0).all()


def test_cornell_surface_rule():
    names = list(R.CORNELL_MATERIALS)
    white = names.index("cornell_box:white")
    pos = np.array([[100, 0, 100], [100, 548.8, 100], [100, 100, 559.2], [186, 165, 169], [368, 330, 351], [300, 0, 500]])
    nrm = np.array([[0, 1, 0], [0, -1, 0], [0, 0, -1], [0, 1, 0], [0, 1, 0], [0, 1, 0]], float)
    label, out = R.surface_labels(pos, nrm, np.full(len(pos), white), names)
    assert [out[i] for i in label] == ["floor", "ceiling", "back wall", "short block", "tall block", "floor"]


def test_import_without_mitsuba_gives_install_hint(monkeypatch):
    monkeypatch.setitem(sys.modules, "mitsuba", None)  # makes `import mitsuba` raise ImportError
    with pytest.raises(ImportError, match=r"pip install -e '\.\[reference\]'"):
        R.load_mitsuba()


# ----------------------------------------------------------------------------
# the reference machinery on analytic cases (needs Mitsuba)


def _closed_cube(size=10.0):
    """12 triangles of the cube [0, size]^3, wound so that normals point inward; face 0 is the floor y = 0."""
    c = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float) * size
    quads = [[0, 4, 5, 1], [3, 2, 6, 7], [0, 3, 7, 4], [1, 5, 6, 2], [0, 1, 2, 3], [4, 7, 6, 5]]
    tris, face = [], []
    for f, (a, b, cc, d) in enumerate(quads):
        for t in ([a, b, cc], [a, cc, d]):
            t = c[t]
            if np.dot(np.cross(t[1] - t[0], t[2] - t[0]), np.full(3, size / 2) - t[0]) < 0:
                t = t[[0, 2, 1]]
            tris.append(t)
            face.append(f)
    return np.array(tris), np.array(face)


def test_uniform_enclosure_irradiance_equals_exitance():
    """Inside a closed cube whose faces all emit E (and reflect nothing), H = E everywhere.

    The reference measures B = E + rho H at a surface point, so the floor gets
    rho = 0.5 (it reflects toward nothing that reflects back): H = (B - E) / rho.
    """
    pytest.importorskip("mitsuba")
    tri, face = _closed_cube()
    tm = (face != 0).astype(np.int64)  # material 0: floor, 1: the other five faces
    e = np.array([1.0, 2.0, 3.0])
    materials = [((0.5, 0.5, 0.5), tuple(e)), ((0.0, 0.0, 0.0), tuple(e))]
    pts = np.array([[5.0, 0.0, 5.0], [0.3, 0.0, 9.5]])  # the floor's centre, and near a corner
    res = R.radiosity_at_points(
        tri, tm, materials, pts, np.array([[0.0, 1.0, 0.0]] * 2), np.zeros(2, np.int64), 0.1,
        samples=4096, passes=16, seed=1,
    )
    assert res["bad_hits"] == 0
    h = (res["b_ref"] - e) / 0.5
    se = res["stderr"] / 0.5
    assert np.all(se < 0.02 * e)
    assert np.all(np.abs(h - e) < 3 * se + 1e-6 * e), (h / e, se / e)


def test_patch_mean_leaves_out_surface_inside_a_closed_object():
    """A voxel at the foot of a block: the floor under the block is in its cube, but no one sees it.

    Uniform enclosure as above (every surface emits E; only the floor
    reflects, 0.5), with a closed block standing on the floor.  The floor
    outside the block sees E everywhere: B = E + 0.5 E.  Under the block it
    sees the block's back faces: B = E.  The patch mean must be the first.
    """
    pytest.importorskip("mitsuba")
    tri, face = _closed_cube()
    block, block_face = _closed_cube(2.0)
    # outward normals, on [4, 6] x [0, 2] x [4, 6], open at the bottom like the Cornell blocks
    block = block[block_face != 0][:, [0, 2, 1]] + np.array([4.0, 0.0, 4.0])
    tri = np.concatenate([tri, block])
    tm = np.concatenate([(face != 0).astype(np.int64), np.ones(len(block), np.int64)])
    e = np.array([1.0, 2.0, 3.0])
    materials = [((0.5, 0.5, 0.5), tuple(e)), ((0.0, 0.0, 0.0), tuple(e))]
    # the cube [3.5, 4.5] x [-0.25, 0.75] x [4.5, 5.5]: half of its floor lies under the block,
    # and the block's side x = 4 crosses it
    centre = np.array([[4.0, 0.25, 5.0]])
    res = R.radiosity_at_points(
        tri, tm, materials, centre, np.array([[0.0, 1.0, 0.0]]), np.zeros(1, np.int64), 1.0,
        samples=4096, passes=8, seed=3, patch=8,
    )
    # the same points (same seed), each with its exact B
    q, _, _, _, _ = R.patch_points(centre, np.zeros(1, np.int64), tri, tm, 1.0, k=8, seed=3)
    assert np.allclose(q[0, :, 1], 0.0)  # the floor voxel's patch: its material's surface only
    hidden = q[0, :, 0] > 4.0
    exact = np.full((8, 1), 1.5) * e
    assert hidden.any() and (~hidden).any()
    assert res["patch_hidden"] == hidden.sum()
    want = exact[~hidden].mean(axis=0)
    assert np.all(np.abs(res["b_ref"][0] - want) < 3 * res["stderr"][0] + 1e-6 * e), (res["b_ref"] / want, res["stderr"])


def test_closed_box_furnace():
    """A closed box of one material: B = E / (1 - rho) (all bounces, Russian roulette)."""
    pytest.importorskip("mitsuba")
    tri, _ = _closed_cube()
    rho, e = np.array([0.5, 0.6, 0.7]), np.array([1.0, 1.0, 1.0])
    res = R.radiosity_at_points(
        tri, np.zeros(len(tri), np.int64), [(tuple(rho), tuple(e))], np.array([[5.0, 5.0, 10.0]]),
        np.array([[0.0, 0.0, -1.0]]), np.zeros(1, np.int64), 0.1, samples=4096, passes=16, seed=2,
    )
    expect = e / (1 - rho)
    assert np.all(np.abs(res["b_ref"][0] - expect) < 3 * res["stderr"][0] + 1e-6), (res["b_ref"] / expect, res["stderr"])
