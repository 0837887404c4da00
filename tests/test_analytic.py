"""Analytic cases through the whole pipeline: form factors and a sphere interior.

The scenes, the closed forms and the measurements are in ``reference/scenes.py``;
``python -m bench.analytic`` sweeps resolution and R over the same cases and
prints the convergence tables the bounds below come from (docs/accuracy.md,
*Analytic cases*).  Each bound states the error the bench measures at its
setting, with a margin of about one percentage point: a change of either error
component (see below) by that much fails the test.

Two error components make up the form-factor error:

* the directions: the pipeline's F tends, as h -> 0 at fixed R, to a
  quadrature over Sigma_R (:func:`scenes.direction_quadrature`).  With the
  default Voronoi weights it is within 1% from R = 6 (+0.22% at R = 24 for
  the squares at distance 1).  The paper's face weights are biased low for an
  emitter seen around a coordinate axis (-1.8% at R = 16, -1.1% at R = 24)
  and that bias falls only with R;
* the voxels: positive, first order in h (squares at distance 0.5, R 16:
  +2.3% at 32 voxels across, +1.5% at 48, +1.1% at 64): an emitter's voxel
  layer is one voxel thick, and a line that crosses its rim cells' side
  faces sees it.

With the face weights the two have opposite signs and partly cancel; with
Voronoi weights the voxel error is what remains, and it falls with h.
"""

import math

import numpy as np
import pytest

from reference import scenes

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
    # the h -> 0 limit of the pipeline at fixed R: Sigma_R's weights alone,
    # for the squares at distance 1.  The paper's face weights are biased low
    # for an emitter around an axis, measured -6.29% (R 6), -2.73% (10),
    # -1.82% (16), -1.12% (24), -0.92% (32), falling about as 1/R.  Voronoi
    # cells (the default) measured +0.82%, +0.84%, +0.24%, +0.22%, +0.10%.
    exact = scenes.ff_parallel_squares(1, 1, 1)
    radii = (6, 10, 16, 24, 32)
    faces = {r: scenes.direction_quadrature_parallel_squares(r, weights="faces") / exact - 1 for r in radii}
    cells = {r: scenes.direction_quadrature_parallel_squares(r) / exact - 1 for r in radii}
    assert all(e < 0 for e in faces.values())
    assert abs(faces[6]) > abs(faces[10]) > abs(faces[16]) > abs(faces[24]) > abs(faces[32])
    assert abs(faces[32]) < 0.0125  # measured 0.92%
    assert all(abs(cells[r]) < 0.01 for r in radii) and abs(cells[32]) < 0.0025
    assert all(abs(cells[r]) < abs(faces[r]) / 3 for r in (10, 16, 24, 32))
    # the other two cases, at the default R = 20: faces +0.36% and -0.60%,
    # cells -0.05% and +0.08%
    assert abs(scenes.direction_quadrature_perpendicular_squares(20) / 0.200044 - 1) < 0.002
    assert abs(scenes.direction_quadrature_coaxial_discs(20) / 0.381966 - 1) < 0.002
    # sanity of the overlap functions: a dense random direction set gives the exact values
    # (Monte Carlo noise about 0.2%)
    rng = np.random.default_rng(0)
    u = rng.normal(size=(2_000_000, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]

    def dense(radius, normal, overlap, weights=None):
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

    def go(key, resolution, radius, method="walk", weights="voronoi"):
        if key not in cases:
            cases[key] = BUILDERS[key](root / key / "meshes")
        k = (key, resolution, radius, method, weights)
        if k not in results:
            results[k] = scenes.run_case(cases[key], resolution, radius,
                                         root / key / f"res{resolution}-R{radius}-{method}-{weights}",
                                         method=method, weights=weights)
        return results[k]

    return go


# (case, resolution, R, bound on the relative error); the measured error in the comment
FORM_FACTOR_BOUNDS = [
    ("squares1", 32, 24, 0.03),  # measured 1.93% (F 0.20367 against 0.19982)
    ("squares05", 48, 16, 0.025),  # measured 1.49% (0.42143 against 0.41525)
    ("squares2", 64, 24, 0.025),  # measured 1.45% (0.06958 against 0.06859), 32 voxels across
    ("perpendicular", 32, 16, 0.015),  # measured 0.31% (0.20067 against 0.20004)
    ("discs", 32, 16, 0.055),  # measured 4.27% (0.39827 against 0.38197), Delaunay triangulation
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
    ("squares1", 32, 24, 0.033),  # measured 2.30%
    ("squares05", 48, 16, 0.03),  # measured 1.98%
    ("squares2", 64, 24, 0.032),  # measured 2.13% (3.00% at resolution 32)
    ("perpendicular", 32, 16, 0.025),  # measured 1.53%
    ("discs", 32, 16, 0.058),  # measured 4.77%
]


@pytest.mark.slow
@pytest.mark.parametrize("key, resolution, radius, bound", PARALLEL_BOUNDS, ids=[b[0] for b in PARALLEL_BOUNDS])
def test_form_factor_parallel_lines(run, key, resolution, radius, bound):
    r = run(key, resolution, radius, "parallel")
    assert r.error < bound, f"{r.case} at resolution {resolution}, R {radius}: F {r.measured['F']:.5f}, exact {r.exact['F']:.5f}"


@pytest.mark.slow
def test_sphere_interior_parallel_lines(run):
    # measured 1.40% at resolution 32, 1.84% at 48 (walk: 1.49%, 1.90%)
    coarse, fine = run("sphere", 32, 10, "parallel"), run("sphere", 48, 10, "parallel")
    assert coarse.error < 0.025 and fine.error < 0.025


@pytest.mark.slow
def test_form_factor_error_falls_with_resolution_and_the_paper_weights_are_biased(run):
    # the voxel error, first order in h: squares at distance 0.5, R 16,
    # measured 2.32% at resolution 32 and 1.11% at 64
    coarse, fine = run("squares05", 32, 16), run("squares05", 64, 16)
    assert fine.error < 0.6 * coarse.error
    # the paper's face weights at R 10 (squares at distance 1, resolution 32):
    # their bias, not the voxels, sets the error; the pipeline is near their
    # h -> 0 limit.  Measured: 3.29% against 0.21% with Voronoi cells.
    paper, ours = run("squares1", 32, 10, weights="faces"), run("squares1", 32, 10)
    assert paper.error > 3 * ours.error
    limit = scenes.direction_quadrature_parallel_squares(10, weights="faces")
    assert paper.measured["F"] == pytest.approx(limit, rel=0.015)  # measured 0.58%


@pytest.mark.slow
def test_fan_disc_form_factor(run):
    # the same disc as a 256-triangle fan, every sliver holding the apex pixel
    # centre: the apex voxel emits one pixel's worth, not 256 (measured 2.44% at (16, 16);
    # 1.65% with the paper's face weights)
    r = run("discsfan", 16, 16)
    assert r.error < 0.04


@pytest.mark.slow
def test_sphere_interior(run):
    # B = E + rho Ebar / (1 - rho) on three bands (E 1, 0, 0.25; rho 0.5), icosphere of 5120 faces.
    # Every voxel of the (up to two voxels thick) layer emits its band's full E,
    # so the error is that of the transport alone.  Measured at R 10: 1.49% at
    # resolution 32, 1.90% at 48 (1.35% and 1.27% with the face weights).
    coarse, fine = run("sphere", 32, 10), run("sphere", 48, 10)
    assert coarse.error < 0.025 and fine.error < 0.025
    assert fine.error == pytest.approx(fine.extra["transport only error"], abs=2e-3)
