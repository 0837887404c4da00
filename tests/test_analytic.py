"""Analytic cases through the whole pipeline: form factors and a sphere interior (issue 3).

The scenes, the closed forms and the measurements are in ``tests/scenes.py``;
``bench/analytic.py`` sweeps resolution and R over the same cases and prints
the convergence tables the bounds below come from.  Each bound states the
error measured at its setting (2-core VM, the code of the bench run), with a
margin of about one percentage point: a change of either error component
(see below) by that much fails the test.

Two error components of opposite sign make up the form-factor error:

* the directions: the pipeline's F tends, as h -> 0 at fixed R, to a
  quadrature over Sigma_R (:func:`scenes.direction_quadrature`), which is
  biased low for an emitter seen around a coordinate axis (-1.8% at R = 16,
  -1.1% at R = 24 for the squares at distance 1) and falls only with R;
* the voxels: positive, falling with h (about +1.7% at 32 voxels across,
  +0.9% at 64, +0.2% at 128, at R = 16).

So at fixed resolution the error need not fall with R (they can cancel),
and the convergence tests below pick settings where one component clearly
dominates; the tables in the bench show both.
"""

import math

import numpy as np
import pytest

from tests import scenes

BUILDERS = scenes.CASES


# ----------------------------------------------------------------------------
# fast: closed forms, scenes, directions (no pipeline)


def test_closed_forms_match_tabulated_values():
    assert scenes.ff_parallel_squares(1, 1, 1) == pytest.approx(0.199825, abs=1e-6)
    assert scenes.ff_parallel_squares(1, 1, 0.5) == pytest.approx(0.41525, abs=1e-5)
    assert scenes.ff_parallel_squares(1, 1, 2) == pytest.approx(0.06859, abs=1e-5)
    assert scenes.ff_perpendicular_rectangles(1, 1, 1) == pytest.approx(0.200044, abs=1e-6)
    assert scenes.ff_coaxial_discs(1, 1, 1) == pytest.approx(0.38197, abs=1e-5)
    assert scenes.ff_coaxial_discs(0.5, 0.5, 0.5) == pytest.approx((3 - math.sqrt(5)) / 2, rel=1e-12)


@pytest.mark.parametrize("key", ["squares1", "squares2", "perpendicular", "discs"])
def test_emitter_and_receiver_face_each_other(tmp_path, key):
    case = BUILDERS[key](tmp_path)
    (emitter, _), (receiver, _) = case.objects
    ne, nr = scenes.face_normals(emitter), scenes.face_normals(receiver)
    ce = np.asarray(scenes.trimesh.load(str(emitter), force="mesh").triangles_center).mean(axis=0)
    cr = np.asarray(scenes.trimesh.load(str(receiver), force="mesh").triangles_center).mean(axis=0)
    # every face of each one has the other's centre in front of it
    assert (ne @ (cr - ce) > 0).all() and (nr @ (ce - cr) > 0).all()
    assert np.allclose(ne, ne[0]) and np.allclose(nr, nr[0])


def test_sphere_bands_face_inward_and_partition_the_sphere(tmp_path):
    case = BUILDERS["sphere"](tmp_path)
    total = 0.0
    for path, _ in case.objects:
        mesh = scenes.trimesh.load(str(path), process=False, force="mesh")
        assert (np.einsum("ij,ij->i", mesh.face_normals, mesh.triangles_center) < 0).all()
        total += mesh.area
    assert total == pytest.approx(4 * math.pi * case.notes["mesh area / 4 pi R^2"], rel=1e-6)  # float32 PLY
    assert case.notes["mesh area / 4 pi R^2"] > 0.998
    # B = E + rho Ebar / (1 - rho) on every band
    assert case.exact["band0"] - case.exact["band1"] == pytest.approx(1.0)


def test_direction_quadrature_converges_with_R():
    # the h -> 0 limit of the pipeline at fixed R: Sigma_R's weights alone.
    # Measured: -6.29% (R 6), -2.73% (10), -1.82% (16), -1.12% (24), -0.92% (32)
    # for the squares at distance 1: always low, falling about as 1/R.
    exact = scenes.ff_parallel_squares(1, 1, 1)
    err = {r: scenes.direction_quadrature_parallel_squares(r) / exact - 1 for r in (6, 10, 16, 24, 32)}
    assert all(e < 0 for e in err.values())
    assert abs(err[6]) > abs(err[10]) > abs(err[16]) > abs(err[24]) > abs(err[32])
    assert abs(err[32]) < 0.0125  # measured 0.92%
    # sanity of the overlap functions: a dense random direction set gives the exact values
    # (Monte Carlo noise about 0.2%)
    rng = np.random.default_rng(0)
    u = rng.normal(size=(2_000_000, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]

    def dense(radius, normal, overlap):
        c = u @ np.asarray(normal, float)
        return float((c[c > 0] * overlap(u[c > 0])).sum() / c[c > 0].sum())

    original = scenes.direction_quadrature
    try:
        scenes.direction_quadrature = dense
        assert scenes.direction_quadrature_parallel_squares(0) == pytest.approx(exact, rel=0.01)
        assert scenes.direction_quadrature_perpendicular_squares(0) == pytest.approx(0.200044, rel=0.01)
        assert scenes.direction_quadrature_coaxial_discs(0) == pytest.approx(0.381966, rel=0.01)
    finally:
        scenes.direction_quadrature = original


# ----------------------------------------------------------------------------
# slow: through the pipeline (a LocalCluster of 2 workers per run)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """run(key, resolution, R) -> scenes.Result; each setting runs once per module."""
    root = tmp_path_factory.mktemp("analytic")
    cases, results = {}, {}

    def go(key, resolution, radius, method="walk"):
        if key not in cases:
            cases[key] = BUILDERS[key](root / key / "meshes")
        k = (key, resolution, radius, method)
        if k not in results:
            results[k] = scenes.run_case(cases[key], resolution, radius, root / key / f"res{resolution}-R{radius}-{method}",
                                         method=method)
        return results[k]

    return go


# (case, resolution, R, bound on the relative error); the measured error in the comment
FORM_FACTOR_BOUNDS = [
    ("squares1", 32, 24, 0.015),  # measured 0.52% (F 0.20086 against 0.19982)
    ("squares05", 48, 16, 0.0175),  # measured 0.75% (0.41835 against 0.41525)
    ("squares2", 32, 24, 0.0225),  # measured 1.19% (0.06940 against 0.06859), 16 voxels across
    ("perpendicular", 32, 16, 0.0175),  # measured 0.82% (0.20167 against 0.20004)
    ("discs", 32, 16, 0.045),  # measured 3.41% (0.39497 against 0.38197), Delaunay triangulation
]


@pytest.mark.slow
@pytest.mark.parametrize("key, resolution, radius, bound", FORM_FACTOR_BOUNDS, ids=[b[0] for b in FORM_FACTOR_BOUNDS])
def test_form_factor(run, key, resolution, radius, bound):
    r = run(key, resolution, radius)
    assert r.error < bound, f"{r.case} at resolution {resolution}, R {radius}: F {r.measured['F']:.5f}, exact {r.exact['F']:.5f}"


# The same cases with parallel-lines visibility (Jacobi sweeps): a line of the family
# passes up to about a voxel off the voxel's centre, so near-field form factors come out
# a little higher than the walk's.  Measured (same settings as above).
PARALLEL_BOUNDS = [
    ("squares1", 32, 24, 0.02),  # measured 0.97%
    ("squares05", 48, 16, 0.025),  # measured 1.30%
    ("squares2", 32, 24, 0.015),  # measured 0.36%
    ("perpendicular", 32, 16, 0.03),  # measured 2.06%
    ("discs", 32, 16, 0.05),  # measured 3.94%
]


@pytest.mark.slow
@pytest.mark.parametrize("key, resolution, radius, bound", PARALLEL_BOUNDS, ids=[b[0] for b in PARALLEL_BOUNDS])
def test_form_factor_parallel_lines(run, key, resolution, radius, bound):
    r = run(key, resolution, radius, "parallel")
    assert r.error < bound, f"{r.case} at resolution {resolution}, R {radius}: F {r.measured['F']:.5f}, exact {r.exact['F']:.5f}"


@pytest.mark.slow
def test_sphere_interior_parallel_lines(run):
    # measured 1.26% at resolution 32, 1.20% at 48 (walk: 1.35%, 1.27%)
    coarse, fine = run("sphere", 32, 10, "parallel"), run("sphere", 48, 10, "parallel")
    assert coarse.error < 0.025 and fine.error < 0.025


@pytest.mark.slow
def test_parallel_squares_error_falls_with_R_and_with_resolution(run):
    # distance 1.  At resolution 32 the direction error dominates at small R:
    # measured 3.40% at R 10, 0.52% at R 24.  At R 24 the voxel error dominates
    # at small resolution: measured 2.52% at resolution 16, 0.52% at 32.
    coarse_r, fine = run("squares1", 32, 10), run("squares1", 32, 24)
    coarse_res = run("squares1", 16, 24)
    assert coarse_r.error > 2 * fine.error
    assert coarse_res.error > 2 * fine.error
    # at R 10 the error is the direction error: the pipeline is near its h -> 0 limit
    limit = scenes.direction_quadrature_parallel_squares(10)
    assert coarse_r.measured["F"] == pytest.approx(limit, rel=0.015)  # measured 0.69%


@pytest.mark.slow
def test_fan_disc_form_factor(run):
    # the same disc as a 256-triangle fan, every sliver holding the apex pixel
    # centre: the apex voxel emits one pixel's worth, not 256 (measured 1.65% at (16, 16))
    r = run("discsfan", 16, 16)
    assert r.error < 0.04


@pytest.mark.slow
def test_sphere_interior(run):
    # B = E + rho Ebar / (1 - rho) on three bands (E 1, 0, 0.25; rho 0.5), icosphere of 5120 faces.
    # Every voxel of the (up to two voxels thick) layer emits its band's full E,
    # so the error is that of the transport alone.  Measured at R 10: 1.35% at
    # resolution 32, 1.27% at 48.
    coarse, fine = run("sphere", 32, 10), run("sphere", 48, 10)
    assert coarse.error < 0.025 and fine.error < 0.025
    assert fine.error == pytest.approx(fine.extra["transport only error"], abs=2e-3)
