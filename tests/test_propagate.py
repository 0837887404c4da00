"""The propagation step (equation 3): furnace, naive reference, chunk invariance."""

import numpy as np
import pytest

from pipeline.stages.sweeps import SweepInputs, rows_sweep
from tests import naive
from reference.scenes import box_shell
from tests.test_lines import random_scene
from workers.bundles import Octree, VoxelSet
from workers.octree import build_octree, depth_for
from workers.propagate import direction_weights, weight_scales
from workers.sphere import discrete_sphere
from workers.visibility import front_counts, trace_rows


def traced(ijk, nq, dims, radius, crease=None):
    dims = np.asarray(dims, np.int64)
    depth = depth_for(dims)
    children = build_octree(ijk, depth)
    offsets, solid = discrete_sphere(radius)
    width = int(front_counts(nq, offsets).max())
    crease = np.zeros(len(ijk), np.int8) if crease is None else crease
    hits = trace_rows(Octree(children, depth, dims), VoxelSet(ijk, nq, crease), offsets, 0, len(ijk), width)
    return hits, offsets, solid


def solve(hits, nq, offsets, solid, emit, rho, sweeps, method, normalize=True, chunk=None, background=(0, 0, 0),
          buried=None, ijk=None):
    """``sweeps`` sweeps from B = E by the propagation's own rows sweep, over ``hits`` in chunks of ``chunk`` rows."""
    scale, _ = weight_scales(nq, offsets, solid, normalize)
    buried = np.zeros(len(nq), np.int8) if buried is None else buried
    ijk = np.zeros((len(nq), 3), np.int32) if ijk is None else ijk
    inputs = SweepInputs(nq, ijk, offsets, direction_weights(offsets, solid), scale, emit, rho,
                         np.asarray(background, np.float64), buried, np.zeros(len(nq), np.int8))
    chunk = chunk or len(hits)
    sweep = rows_sweep(lambda c: np.ascontiguousarray(hits[c * chunk : (c + 1) * chunk]), -(-len(hits) // chunk), chunk,
                       method, inputs)
    b = emit.copy()
    for _ in range(sweeps):
        b = sweep(b)
    return b


@pytest.fixture(scope="module")
def box():
    ijk, nq, crease = box_shell(16)
    hits, offsets, solid = traced(ijk, nq, (18, 18, 18), 8, crease)
    return ijk, nq, hits, offsets, solid


@pytest.mark.parametrize("method", ["jacobi", "gauss-seidel"])
def test_closed_box_furnace(box, method):
    # uniform E and rho in a closed box: B = E / (1 - rho) everywhere
    ijk, nq, hits, offsets, solid = box
    n = len(ijk)
    emit = np.full((n, 3), [1.0, 2.0, 0.5])
    rho = np.full((n, 3), [0.5, 0.3, 0.7])
    exact = emit / (1 - rho)
    b = solve(hits, nq, offsets, solid, emit, rho, 80, method)
    # normalised weights: exact up to the iteration error rho^80 (no discretization error at all)
    assert np.abs(b / exact - 1).max() < 1e-9
    # the paper's raw weights: Lemma 1's sum is 1 +- 0.5% at R = 8, which shows up as
    # a furnace error of rho/(1-rho) times that (measured: 0.37% max at rho = 0.7)
    b_paper = solve(hits, nq, offsets, solid, emit, rho, 80, method, normalize=False)
    err = np.abs(b_paper / exact - 1).max()
    assert 1e-4 < err < 1.5e-2


def test_gauss_seidel_converges_faster(box):
    ijk, nq, hits, offsets, solid = box
    n = len(ijk)
    emit = np.zeros((n, 3))
    emit[ijk[:, 1] == 16] = 1.0  # the ceiling glows
    rho = np.full((n, 3), 0.8)
    ref = solve(hits, nq, offsets, solid, emit, rho, 200, "jacobi")
    err = {m: np.abs(solve(hits, nq, offsets, solid, emit, rho, 10, m) - ref).max() for m in ("jacobi", "gauss-seidel")}
    assert err["gauss-seidel"] < 0.7 * err["jacobi"]
    assert np.abs(solve(hits, nq, offsets, solid, emit, rho, 200, "gauss-seidel") - ref).max() < 1e-12 * ref.max() + 1e-12


@pytest.mark.parametrize("method", ["jacobi", "gauss-seidel"])
def test_kernel_equals_naive_equation(method):
    ijk, nq, crease, ids = random_scene(7, dims=(14, 12, 13), fill=0.05)
    hits, offsets, solid = traced(ijk, nq, ids.shape, 4, crease)
    n = len(ijk)
    rng = np.random.default_rng(0)
    emit = rng.random((n, 3)) * (rng.random((n, 1)) < 0.1)
    rho = rng.random((n, 3)) * 0.9
    background = (0.2, 0.1, 0.0)
    # a random third of the voxels taken as buried, half of them sealed and
    # half partial: the rule is per voxel and, on a partial one, per line
    buried = np.where(rng.random(n) < 0.3, rng.integers(1, 3, n), 0).astype(np.int8)
    fast = solve(hits, nq, offsets, solid, emit, rho, 4, method, background=background, buried=buried, ijk=ijk)
    hit_rows, dir_rows = [], []
    for x in range(n):
        front = [(v, a) for v, a in zip(offsets, solid) if int(v @ nq[x]) > 0]
        hit_rows.append([int(y) for y in hits[x, : len(front)]])
        dir_rows.append(front)
    slow = naive.propagate_dense(hit_rows, dir_rows, nq, emit, rho, background, 4, gauss_seidel=(method == "gauss-seidel"),
                                 buried=buried, nq=nq, ijk=ijk)
    assert np.allclose(fast, slow, rtol=1e-12, atol=1e-14)
    # a partial row's back hits exist here, and seeing x on them changes the answer
    sealed = naive.propagate_dense(hit_rows, dir_rows, nq, emit, rho, background, 4, gauss_seidel=(method == "gauss-seidel"),
                                   buried=np.where(buried > 0, 1, 0), nq=nq, ijk=ijk)
    opened = naive.propagate_dense(hit_rows, dir_rows, nq, emit, rho, background, 4, gauss_seidel=(method == "gauss-seidel"),
                                   buried=np.where(buried == 1, 1, 0), nq=nq, ijk=ijk)
    assert not np.allclose(sealed, slow, rtol=1e-6) and not np.allclose(opened, slow, rtol=1e-6)
    # the rule changes the answer
    plain = naive.propagate_dense(hit_rows, dir_rows, nq, emit, rho, background, 4, gauss_seidel=(method == "gauss-seidel"))
    assert not np.allclose(plain, slow, rtol=1e-6)


@pytest.mark.parametrize("method", ["jacobi", "gauss-seidel"])
def test_chunk_invariance(box, method):
    ijk, nq, hits, offsets, solid = box
    n = len(ijk)
    emit = np.zeros((n, 3))
    emit[:40] = 5.0
    rho = np.full((n, 3), 0.6)
    one = solve(hits, nq, offsets, solid, emit, rho, 6, method)
    for chunk in (7, 100, 512):
        assert np.array_equal(one, solve(hits, nq, offsets, solid, emit, rho, 6, method, chunk=chunk))


def test_anderson_mixing_reaches_the_same_fixed_point_in_fewer_sweeps():
    # a linear contraction with several slow modes (what defeats the one-mode
    # extrapolation): Anderson mixing must find the very same fixed point,
    # and much sooner than the plain iteration
    from workers.accelerate import anderson_mix

    rng = np.random.default_rng(3)
    n = 300
    g = rng.random((n, n))
    g *= 0.95 / np.abs(np.linalg.eigvals(g)).max()
    c = rng.random((n, 3))
    exact = np.linalg.solve(np.eye(n) - g, c)

    def sweeps_to(tol, depth):
        x, xs, fs = c.copy(), [], []
        for k in range(1, 2000):
            f = c + g @ x - x
            if np.abs(f).max() < tol:
                return k, x + f
            if depth:
                xs, fs = (xs + [x])[-(depth + 1):], (fs + [f])[-(depth + 1):]
                x = anderson_mix(xs, fs)
            else:
                x = x + f
        raise AssertionError("no convergence")

    plain, x_plain = sweeps_to(1e-10, 0)
    mixed, x_mixed = sweeps_to(1e-10, 3)
    assert np.abs(x_mixed - exact).max() < 1e-8 and np.abs(x_plain - exact).max() < 1e-8
    print(f"to 1e-10: {plain} plain sweeps, {mixed} with Anderson(3)")
    assert mixed < plain / 3


@pytest.mark.parametrize("anderson, extrapolate", [(0, False), (0, True), (3, False)])
def test_loop_reaches_the_furnace_and_resumes_bit_for_bit(box, tmp_path, anderson, extrapolate):
    # the propagation's own loop and accelerators: the closed box's exact answer,
    # and a job stopped after 3 sweeps and resumed from its checkpoint ends as an
    # uninterrupted one, float for float
    from pipeline.stages.propagation import Loop, iterate
    from pipeline.stores import JobDir, load_checkpoint
    from workers.accelerate import accelerator

    ijk, nq, hits, offsets, solid = box
    n = len(ijk)
    emit = np.full((n, 3), [1.0, 2.0, 0.5])
    rho = np.full((n, 3), [0.5, 0.3, 0.7])
    scale, _ = weight_scales(nq, offsets, solid, True)
    inputs = SweepInputs(nq, ijk, offsets, direction_weights(offsets, solid), scale, emit, rho, np.zeros(3),
                         np.zeros(n, np.int8), np.zeros(n, np.int8))
    sweep = rows_sweep(lambda c: np.ascontiguousarray(hits[c * 100 : (c + 1) * 100]), -(-n // 100), 100, "jacobi", inputs)
    whole = Loop(JobDir(tmp_path / "whole"), "key", 0.7, emit, 1e-10, 300)
    b, sweeps, converged = iterate(sweep, accelerator(anderson, extrapolate), whole, {"b": emit.copy()})
    assert converged and np.abs(b / (emit / (1 - rho)) - 1).max() < 1e-8

    job = JobDir(tmp_path / "stopped")
    iterate(sweep, accelerator(anderson, extrapolate), Loop(job, "key", 0.7, emit, 1e-10, 3), {"b": emit.copy()})
    it0, state, history = load_checkpoint(job, "key", n)
    assert it0 == 3
    resumed = Loop(job, "key", 0.7, emit, 1e-10, 300)
    b2, sweeps2, _ = iterate(sweep, accelerator(anderson, extrapolate), resumed, state, it0, history)
    assert sweeps2 == sweeps and np.array_equal(b2, b)
