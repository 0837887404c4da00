"""Tests of the camera, the octree ray caster and the image files.

The ray caster is checked against a plain voxel-by-voxel DDA on a dense
occupancy array, written here in pure python.  Both walks compute a plane
crossing time as ``(b - o) / d`` and step the lowest axis first on ties (see
the docstring of ``workers.render``), so the octree walk, which jumps over
whole complement leaves, must find *exactly* the same first voxel for every
ray, grazing and corner-crossing rays included.
"""

import math
import struct
import zlib

import numpy as np
import pytest

from pipeline.images import read_exr, tonemap, write_exr, write_png
from workers.bundles import Octree
from workers.octree import build_octree, depth_for, morton_order
from workers.render import camera_rays, hit_ids, render

CORNELL = dict(position=(278.0, 273.0, -800.0), look_at=(278.0, 273.0, 0.0), up=(0.0, 1.0, 0.0))


# ---------------------------------------------------------------- camera


def test_centre_pixel_looks_forward():
    o, d = camera_rays(fov_deg=39.3, width=65, height=49, **CORNELL)
    assert o.shape == (3,) and d.shape == (49, 65, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(d[24, 32], [0.0, 0.0, 1.0], atol=1e-12)
    # row 0 is the top of the image
    assert d[0, 32, 1] > 0.0 > d[-1, 32, 1]


def _pixel_of(point, o, d):
    # pixel whose ray points most nearly at the world point
    v = np.asarray(point, float) - o
    v /= np.linalg.norm(v)
    return np.unravel_index(np.argmax(d @ v), d.shape[:2])


def test_cornell_view_shows_plus_x_on_the_left():
    o, d = camera_rays(fov_deg=39.3, width=64, height=64, **CORNELL)
    (_, col_red), (_, col_green) = _pixel_of((500, 273, 300), o, d), _pixel_of((50, 273, 300), o, d)
    assert col_red < 32 < col_green  # red wall (x = 555) on the left


@pytest.mark.parametrize("height", [48, 49])
def test_vertical_fov(height):
    fov = 40.0
    o, d = camera_rays(fov_deg=fov, width=33, height=height, **CORNELL)
    top = d[0, 16]
    angle = math.degrees(math.acos(np.clip(top @ [0.0, 0.0, 1.0], -1, 1)))
    # the top pixel *centre* sits half a pixel below the edge of the field
    expected = math.degrees(math.atan((1 - 1 / height) * math.tan(math.radians(fov / 2))))
    assert angle == pytest.approx(expected, abs=1e-9)
    assert angle == pytest.approx(fov / 2, abs=fov / height)


# ---------------------------------------------------------- ray casting


def _octree(ijk):
    ijk = np.asarray(ijk, np.int32)
    ijk = ijk[morton_order(ijk)]
    return ijk, build_octree(ijk, depth_for(ijk.max(axis=0) + 1))


def _reference_hits(ids, o, dirs):
    """Plain DDA over a dense id grid (-1 = empty), same tie-breaking as the octree walk."""
    dims = ids.shape
    out = np.full(dirs.shape[:-1], -1, np.int32)
    for pix in np.ndindex(*dirs.shape[:-1]):
        d = [float(x) for x in dirs[pix]]
        tmin, tmax = 0.0, math.inf
        inside = True
        for a in range(3):
            if d[a] != 0.0:
                t0, t1 = (0.0 - o[a]) / d[a], (dims[a] - o[a]) / d[a]
                t0, t1 = min(t0, t1), max(t0, t1)
                tmin, tmax = max(tmin, t0), min(tmax, t1)
            elif not 0.0 <= o[a] < dims[a]:
                inside = False
        if not inside or tmin > tmax:
            continue
        cell = [min(max(math.floor(o[a] + tmin * d[a]), 0), dims[a] - 1) for a in range(3)]
        while True:
            v = ids[cell[0], cell[1], cell[2]]
            if v >= 0:
                out[pix] = v
                break
            best, axis = math.inf, -1
            for a in range(3):
                if d[a] != 0.0:
                    b = cell[a] + 1 if d[a] > 0 else cell[a]
                    t = (b - o[a]) / d[a]
                    if t < best:
                        best, axis = t, a
            cell[axis] += 1 if d[axis] > 0 else -1
            if not 0 <= cell[axis] < dims[axis]:
                break
    return out


def _random_scene(rng, n=40, count=300):
    ijk = rng.integers(0, n, size=(count, 3))
    wall = np.array([(i, j, n - 3) for i in range(n) for j in range(n)])  # a wall across z
    ijk = np.unique(np.concatenate([ijk, wall]), axis=0).astype(np.int32)
    ijk, children = _octree(ijk)
    ids = np.full((n, n, n), -1, np.int32)
    ids[tuple(ijk.T)] = np.arange(len(ijk))
    return ijk, children, ids


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hit_ids_match_dense_dda(seed):
    rng = np.random.default_rng(seed)
    _, children, ids = _random_scene(rng)
    dims = ids.shape
    origin, h = np.array([-10.0, 5.0, 2.0]), 0.25
    depth = depth_for(dims)  # 40 < 2**6: leaves reach past the grid
    # cameras outside the grid (clipped by the slab test) and inside it
    eyes = [(20.0, 21.0, -30.0), (-15.0, 47.0, 10.0), (60.0, -5.0, 55.0), (20.3, 19.7, 5.2)]
    for eye in eyes:
        eye_world = origin + h * np.array(eye)
        o, d = camera_rays(eye_world, origin + h * np.array([20.0, 20.0, 20.0]), (0, 1, 0), 70.0, 40, 30)
        got = hit_ids(children, depth, dims, origin, h, o, d)
        want = _reference_hits(ids, np.array(eye), d)
        assert got.dtype == np.int32 and got.shape == (30, 40)
        np.testing.assert_array_equal(got, want)
        assert (got >= 0).mean() > 0.1  # the scene is actually seen


def test_hit_ids_exact_ties():
    # Rays from lattice points along small lattice directions (components in
    # -2..2; scaling by 2 is exact in floating point) reach voxel edges and
    # corners at exactly equal times.  Origins with odd offsets between their
    # coordinates make those ties fall *inside* complement leaves, where the
    # leaf walk resolves them with _advance_axis rather than by stepping.
    rng = np.random.default_rng(7)
    _, children, ids = _random_scene(rng, n=24, count=400)
    dims = ids.shape
    steps = np.array([v for v in np.ndindex(5, 5, 5) if v != (2, 2, 2)], float) - 2.0
    origins = [(1.0, 4.0, 11.0), (12.0, 12.0, 12.0), (5.0, 18.0, 3.0), (-3.0, 9.0, 14.0), (7.0, 13.0, 30.0)]
    for eye in origins:
        d = (steps / np.linalg.norm(steps, axis=1, keepdims=True)).reshape(1, -1, 3)
        got = hit_ids(children, depth_for(dims), dims, (0.0, 0.0, 0.0), 1.0, eye, d)
        np.testing.assert_array_equal(got, _reference_hits(ids, np.array(eye), d))


def test_rays_missing_the_grid_get_background():
    ijk, children = _octree([(1, 1, 1), (2, 2, 2)])
    o, d = camera_rays((10.0, 10.0, -10.0), (10.0, 10.0, 0.0), (0, 1, 0), 10.0, 8, 8)  # looks beside the grid
    assert np.all(hit_ids(children, depth_for((4, 4, 4)), (4, 4, 4), (0, 0, 0), 1.0, o, d) == -1)
    img = render(Octree(children, depth_for((4, 4, 4)), (4, 4, 4)), (0, 0, 0), 1.0,
                 np.ones((2, 3), np.float32), np.ones((2, 3), np.float32) / np.sqrt(3), o, d, background=(1, 2, 3))
    assert img.dtype == np.float32 and img.shape == (8, 8, 3)
    np.testing.assert_array_equal(img, np.broadcast_to([1, 2, 3], img.shape))


# -------------------------------------------------------------- shading


def _closed_box(lo=2, hi=17):
    """Voxels of the six walls of the cube [lo, hi]^3, normals pointing inward."""
    ijk, nrm = [], []
    for v in np.ndindex(hi + 1, hi + 1, hi + 1):
        v = np.array(v)
        if np.any(v < lo):
            continue
        n = np.where(v == lo, 1.0, 0.0) - np.where(v == hi, 1.0, 0.0)
        if np.any(n):
            ijk.append(v)
            nrm.append(n / np.linalg.norm(n))  # edge/corner voxels: mean of the walls
    ijk = np.array(ijk, np.int32)
    order = morton_order(ijk)
    return ijk[order], np.array(nrm, np.float32)[order]


def test_uniform_box_renders_constant():
    ijk, normals = _closed_box()
    dims = (20, 20, 20)
    children = build_octree(ijk, depth_for(dims))
    radiance = np.tile(np.array([[0.3, 0.5, 0.7]], np.float32), (len(ijk), 1))
    origin, h = np.array([1.0, -2.0, 3.0]), 0.1
    eye = origin + h * np.array([9.3, 10.1, 8.7])
    for target, up in [((1, 0, 0), (0, 1, 0)), ((0, 0, -1), (0, 1, 0)), ((0.3, -1, 0.2), (1, 0, 0))]:
        o, d = camera_rays(eye, eye + np.array(target, float), up, 120.0, 48, 40)
        img = render(Octree(children, depth_for(dims), dims), origin, h, radiance, normals, o, d,
                     background=(-1, -1, -1))
        np.testing.assert_allclose(img, np.broadcast_to(radiance[0], img.shape), rtol=1e-5, atol=1e-6)


def test_shading_is_smooth_on_a_wall_and_sharp_at_a_corner():
    # floor z-slab with a radiance ramp along x, plus a bright wall at x = 10
    # standing on its edge (the corner voxels (10, j, 1) belong to the wall)
    ijk, nrm, rad = [], [], []
    for i in range(10):
        for j in range(12):
            ijk.append((i, j, 1)), nrm.append((0, 0, 1)), rad.append((i, i, i))
    for j in range(12):
        for k in range(1, 12):
            ijk.append((10, j, k)), nrm.append((-1, 0, 0)), rad.append((100, 100, 100))
    ijk, nrm, rad = np.array(ijk, np.int32), np.array(nrm, np.float32), np.array(rad, np.float32)
    order = morton_order(ijk)
    ijk, nrm, rad = ijk[order], nrm[order], rad[order]
    dims = (12, 12, 12)
    children = build_octree(ijk, depth_for(dims))
    # straight-down rays along a line of constant y across the floor
    xs = np.linspace(0.6, 9.4, 200)
    d = np.tile([0.0, 0.0, -1.0], (1, len(xs), 1))
    img = np.concatenate([
        render(Octree(children, depth_for(dims), dims), (0, 0, 0), 1.0, rad, nrm, (x, 6.3, 11.5), d[:, :1])
        for x in xs
    ], axis=1)[0, :, 0]
    assert np.all(np.diff(img) >= -1e-5)  # the ramp stays monotone, no bright wall bleeding in
    assert img.max() <= 9.0 + 1e-5
    steps = np.diff(img)
    assert steps.max() < 0.5  # no voxel-sized jumps of 1.0: the filter interpolates


# ---------------------------------------------------------------- images


def test_exr_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    rgb = (rng.random((17, 23, 3)) * 50).astype(np.float32)
    path = tmp_path / "img.exr"
    write_exr(path, rgb)
    back = read_exr(path)
    assert back.dtype == np.float32 and back.shape == rgb.shape
    np.testing.assert_allclose(back, rgb, rtol=2**-11, atol=1e-7)  # half precision
    # non-contiguous input (a transposed view) must not come back scrambled
    view = np.transpose(rgb, (1, 0, 2))
    write_exr(path, view)
    np.testing.assert_allclose(read_exr(path), view, rtol=2**-11, atol=1e-7)
    # values beyond the half range are kept (float32 file) instead of turning into inf
    big = rgb * 1e4
    write_exr(path, big)
    np.testing.assert_array_equal(read_exr(path), big)
    assert [p.name for p in tmp_path.iterdir()] == ["img.exr"]  # no temporary left behind


def _png_chunks(data):
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, chunks = 8, []
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos:pos + 4])
        kind, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + length]
        (crc,) = struct.unpack(">I", data[pos + 8 + length:pos + 12 + length])
        assert crc == zlib.crc32(kind + body) & 0xFFFFFFFF
        chunks.append((kind, body))
        pos += 12 + length
    return chunks


def test_png_is_valid(tmp_path):
    rng = np.random.default_rng(4)
    rgb8 = rng.integers(0, 256, size=(13, 29, 3), dtype=np.uint8)
    path = tmp_path / "img.png"
    write_png(path, rgb8)
    chunks = _png_chunks(path.read_bytes())
    assert chunks[0][0] == b"IHDR" and chunks[-1][0] == b"IEND"
    w, h, bits, colour, comp, filt, interlace = struct.unpack(">IIBBBBB", chunks[0][1])
    assert (w, h, bits, colour, comp, filt, interlace) == (29, 13, 8, 2, 0, 0, 0)
    raw = zlib.decompress(b"".join(body for kind, body in chunks if kind == b"IDAT"))
    rows = np.frombuffer(raw, np.uint8).reshape(13, 1 + 29 * 3)
    assert np.all(rows[:, 0] == 0)  # filter type none
    np.testing.assert_array_equal(rows[:, 1:].reshape(13, 29, 3), rgb8)
    assert [p.name for p in tmp_path.iterdir()] == ["img.png"]


def test_tonemap_auto_exposure():
    rgb = np.full((10, 10, 3), 5.0, np.float32)
    out = tonemap(rgb)
    assert out.dtype == np.uint8 and out.shape == (10, 10, 3)
    expected = round(255 * (1.055 * 0.9 ** (1 / 2.4) - 0.055))  # p99 luminance -> 0.9, then sRGB
    assert np.all(out == expected)
    assert np.all(tonemap(np.zeros((4, 4, 3))) == 0)
    np.testing.assert_array_equal(tonemap(rgb, exposure=1.0), 255)  # clipped
