"""The pipeline against an external reference: the Cornell box path-traced by Mitsuba 3.

``tests/data/cornell_reference.npz`` holds Mitsuba's radiosity at every voxel
of the default Cornell job (``pipeline/reference.py``; regenerate with
``python bench/mitsuba_reference.py JOBDIR --store tests/data/cornell_reference.npz``
on a job of ``configs/cornell_box/cornell_box.toml``).  The end-to-end test
needs no Mitsuba: it reruns the default job and compares with the stored
reference.  The targets are those of issue 3: every surface's mean B within
3% per channel, and a per-voxel relative RMSE under 10%.

The tests of the reference machinery itself need Mitsuba and are skipped
without it.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline import reference as R

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "cornell_box" / "cornell_box.toml"
CONFIG_PARALLEL = ROOT / "configs" / "cornell_box" / "cornell_box_parallel.toml"
STORED = ROOT / "tests" / "data" / "cornell_reference.npz"


# ----------------------------------------------------------------------------
# end to end, no Mitsuba needed


def _default_cornell_against_stored(tmp_path_factory, config_path):
    import pipeline
    from pipeline.config import load_config
    from pipeline.scene import load_scene
    from pipeline.stores import JobDir

    if not STORED.is_file():
        pytest.fail(f"{STORED} is missing: {R.REGENERATE_HINT}")
    ref = R.load_reference(STORED)
    config = load_config(config_path)
    job = tmp_path_factory.mktemp("reference") / "job"
    pipeline.run(config, job, verbose=False)

    import zarr

    ijk = np.asarray(zarr.open_group(str(JobDir(job).store_path), mode="r")["voxels/ijk"][...])
    if len(ijk) != ref["n_voxels"] or not np.array_equal(ijk[ref["ids"]], ref["ijk"]):
        pytest.fail(
            f"the default Cornell job's voxels ({len(ijk)}) no longer match those of the stored Mitsuba reference "
            f"({ref['n_voxels']}): {R.REGENERATE_HINT}"
        )
    digest = R.scene_hash(load_scene(config), config.scene.background, config.voxelization.resolution)
    if digest != ref["config_hash"]:
        pytest.fail(f"the default Cornell scene (triangles, materials) changed since the reference was stored: {R.REGENERATE_HINT}")
    return R.compare(job, ref)


@pytest.fixture(scope="module")
def cornell_comparison(tmp_path_factory):
    return _default_cornell_against_stored(tmp_path_factory, CONFIG)


@pytest.fixture(scope="module")
def cornell_parallel_comparison(tmp_path_factory):
    # the shipped twin of the default config; the scene-hash check below keeps the two in step
    return _default_cornell_against_stored(tmp_path_factory, CONFIG_PARALLEL)


# Measured at the default settings (resolution 64, R = 20): worst surface mean -5.3% (the floor:
# block shadows one voxel too wide; -6.8% with the paper's face weights, which also find the
# light 5% dim along the axis), per-voxel relative RMSE 31% (edge voxels and the weak G/B
# channels of the coloured walls).  The targets are not met yet: strict xfail, so the
# day they are met these tests fail and must lose the mark.
TARGETS_NOT_MET = pytest.mark.xfail(strict=True, reason="issue 3 targets not met at the default settings")


@pytest.mark.slow
def test_cornell_accuracy_does_not_regress(cornell_comparison):
    report = cornell_comparison
    worst = max(abs(e) for s in report["surfaces"] for e in s["rel_error"])
    # measured 5.34% (6.84% with the paper's face weights, 7.82% before the voxelizer's area/share fix)
    assert worst < 0.065, R.format_report(report)
    assert report["voxel_rel_rmse"] < 0.34, R.format_report(report)  # measured 30.7%
    light = next(s for s in report["surfaces"] if s["surface"] == "light")
    assert all(abs(e) < 0.01 for e in light["rel_error"])  # the emitter itself: -0.6%


@pytest.mark.slow
def test_cornell_parallel_lines_accuracy_does_not_regress(cornell_parallel_comparison):
    # the default Cornell job with parallel-lines visibility (Jacobi): measured worst surface
    # -6.14% (the floor, as with the walk: -5.34%; -7.32% with the face weights), per-voxel
    # RMSE 34.6% (walk 30.7%)
    report = cornell_parallel_comparison
    worst = max(abs(e) for s in report["surfaces"] for e in s["rel_error"])
    assert worst < 0.075, R.format_report(report)
    assert report["voxel_rel_rmse"] < 0.38, R.format_report(report)
    light = next(s for s in report["surfaces"] if s["surface"] == "light")
    assert all(abs(e) < 0.01 for e in light["rel_error"])


@pytest.mark.slow
@TARGETS_NOT_MET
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
@TARGETS_NOT_MET
def test_cornell_per_voxel_rmse_against_mitsuba(cornell_comparison):
    report = cornell_comparison
    assert report["voxels_used"] > 0.9 * report["voxels"]  # the floor under the blocks is left out
    assert report["voxel_rel_rmse"] < R.VOXEL_RMSE_TARGET, (
        f"per-voxel relative RMSE {100 * report['voxel_rel_rmse']:.2f}% >= {100 * R.VOXEL_RMSE_TARGET:.0f}%\n"
        + R.format_report(report)
    )


def test_stored_reference_is_quiet_enough():
    """The stored reference's own noise is far below the errors it measures."""
    ref = R.load_reference(STORED)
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
    q, d2 = R._closest_on_triangles(p, tri[:, 0], tri[:, 1], tri[:, 2])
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
        R._mitsuba()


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
