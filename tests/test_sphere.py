"""The discrete sphere Sigma_R (section 3.2) and Lemma 1."""

import numpy as np
import pytest

from reference import scenes
from tests import naive
from workers.sphere import discrete_sphere, hemisphere_weight_sum, unit_directions, voronoi_solid_angles


@pytest.mark.parametrize("radius", [1, 2.5, 4, 7, 10])
def test_sphere_is_its_definition(radius):
    offsets, _ = discrete_sphere(radius)
    assert sorted(map(tuple, offsets.tolist())) == sorted(naive.sphere_voxels(radius))


def test_paper_cardinalities():
    # section 5: |Sigma_30| = 9194; "around 15000" for R = 38
    assert len(discrete_sphere(30)[0]) == 9194
    assert 14500 < len(discrete_sphere(38)[0]) < 15500


def test_solid_angles_tile_the_sphere():
    # the faces F(v) tile the frontier of the ball: their solid angles sum to 4 pi
    # (point-centre approximation of each face: 0.5% off at R = 3, 7e-5 at R = 8)
    errors = []
    for radius in (3, 8, 20):
        _, solid = discrete_sphere(radius)
        errors.append(abs(np.pi * solid.sum() / (4 * np.pi) - 1))
        assert (solid > 0).all()
    assert errors[0] < 6e-3 and errors[1] < 1e-4 and errors[2] < 1e-5


def test_paper_face_formula():
    # A(f) of the +z face of v = (i, j, k) is (k + 1/2) / (pi (i^2 + j^2 + (k + 1/2)^2)^(3/2)).
    # The pole v = (0, 0, 10) owns its +z face and, since (1, 0, 10) is outside
    # the ball, its four side faces, each seen edge-on at |c_a| = 1/2.
    offsets, solid = discrete_sphere(10)
    pole = np.nonzero((offsets == [0, 0, 10]).all(1))[0][0]
    top = 10.5 / (np.pi * 10.5**3)
    side = 0.5 / (np.pi * (0.25 + 100) ** 1.5)
    assert solid[pole] == pytest.approx(top + 4 * side)


def test_lemma_1_weight_sum_tends_to_one():
    rng = np.random.default_rng(1)
    normals = np.vstack([[0, 0, 1], [1, 1, 0] / np.sqrt(2), rng.normal(size=(6, 3))])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    worst = []
    for radius in (4, 8, 16, 32):
        offsets, solid = discrete_sphere(radius)
        worst.append(max(abs(hemisphere_weight_sum(offsets, solid, n) - 1.0) for n in normals))
    # measured: 6.5e-3, 2.2e-3, 1.5e-3, 9.7e-4 -- falls with R, and below 0.2% from R = 16
    assert worst == sorted(worst, reverse=True)
    assert worst[-1] < 1.2e-3 and worst[0] > 2 * worst[-1]
    # a z-facing voxel sums to about 1.001 at R = 30
    offsets, solid = discrete_sphere(30)
    assert hemisphere_weight_sum(offsets, solid, [0, 0, 1]) == pytest.approx(1.001, abs=2e-4)


def test_order_keeps_neighbours_close():
    # consecutive directions are neighbours on the sphere (helps the codec)
    offsets, _ = discrete_sphere(20)
    u = unit_directions(offsets)
    step = np.degrees(np.arccos(np.clip((u[1:] * u[:-1]).sum(1), -1, 1)))
    assert np.median(step) < 4.0


@pytest.mark.parametrize("radius", [1, 3, 8, 20, 38])
def test_voronoi_cells_are_the_spherical_voronoi_diagram(radius):
    # exact cells: they sum to 4 pi (the kernel raises if a cell missed a
    # neighbour) and equal scipy's SphericalVoronoi (qhull: another algorithm)
    from scipy.spatial import SphericalVoronoi

    offsets, _ = discrete_sphere(radius)
    cells = voronoi_solid_angles(offsets)
    assert cells.sum() == pytest.approx(4.0, abs=1e-10)
    reference = SphericalVoronoi(unit_directions(offsets)).calculate_areas() / np.pi
    assert np.abs(cells - reference).max() < 1e-9 * reference.min()


def test_voronoi_weights_remove_the_axis_bias_of_the_face_weights():
    # A light seen along an axis: the paper's face weights find it 5% too
    # dim at R = 20 (measured -4.9% for a 10-degree cone, -2.8% for 20);
    # on a diagonal 2% too bright.  Voronoi cells: within 1% (measured -0.1% and
    # +0.2% on the axis, -1.0% and -0.1% on the diagonal, aliasing included).
    offsets, faces = discrete_sphere(20)
    cells = voronoi_solid_angles(offsets)
    for around, sign in (([0, 0, 1], -1), ([1, 1, 1], 1)):
        for deg in (10, 20):
            paper = scenes.cone_weight_bias(offsets, faces, around, deg)
            ours = scenes.cone_weight_bias(offsets, cells, around, deg)
            assert sign * paper > 0.015, (around, deg, paper)
            assert abs(ours) < 0.012, (around, deg, ours)


def test_direction_solid_angles_follows_the_rule():
    from workers.sphere import direction_solid_angles

    offsets, faces = discrete_sphere(6)
    assert np.array_equal(direction_solid_angles(offsets, faces, "faces"), faces)
    assert np.array_equal(direction_solid_angles(offsets, faces, "voronoi"), voronoi_solid_angles(offsets))
    with pytest.raises(ValueError, match="voronoi"):
        direction_solid_angles(offsets, faces, "centres")
