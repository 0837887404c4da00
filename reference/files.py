"""Stored references: Mitsuba's radiosity at a job's voxels, in a compressed ``.npz``.

A stored reference lets the end-to-end tests compare a job with Mitsuba
without Mitsuba: ``tests/data/cornell_reference.npz`` (20,000 random voxels
of the default Cornell job) and ``tests/data/cornell_walk_reference.npz``
(every voxel of the walk config's job).  Each file carries the
:func:`scene_hash` of the scene it was computed for, so that a changed scene
is noticed rather than compared with a stale reference.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

REGENERATE_HINT = ("regenerate it with: python -m bench.mitsuba_reference JOBDIR --subset 20000 --store "
                   "tests/data/cornell_reference.npz (on a job of configs/cornell_box/cornell_box.toml; "
                   "no --subset and cornell_walk_reference.npz for cornell_box_walk.toml)")

# The per-voxel arrays of a stored reference and the dtype each is stored in
# (float32: a few MB at most for the Cornell box).
STORED_ARRAYS = {
    "ids": np.int32, "ijk": np.int32, "position": np.float32, "normal": np.float32, "material": np.int32,
    "b_ref": np.float32, "stderr": np.float32, "surface": np.int8, "face_normal": np.float32,
    "patch_spread": np.float32,
}


def scene_hash(scene, background=(0.0, 0.0, 0.0), resolution=None) -> str:
    """Content hash of what the reference depends on: triangles, materials, background, resolution.

    ``scene`` is a :class:`pipeline.scene.Scene`; returns 20 hex digits.
    """
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(scene.triangles, np.float64).tobytes())
    h.update(np.ascontiguousarray(scene.triangle_material, np.int64).tobytes())
    for m in scene.materials:
        h.update(repr((m.name, tuple(map(float, m.reflectance)), tuple(map(float, m.exitance)))).encode())
    h.update(repr((tuple(map(float, background)), resolution)).encode())
    return h.hexdigest()[:20]


def save_reference(path, ref) -> Path:
    """Write a reference (from :func:`reference.reference_radiosity`) to a compressed .npz at ``path``.

    The per-voxel arrays are stored in the dtypes of ``STORED_ARRAYS``, with
    ``surface_names``, ``samples``, ``passes``, ``n_voxels``, ``patch``,
    ``mitsuba_version`` and ``config_hash``.  The file is written under a
    temporary name and renamed, so that a reader never sees half of it.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {k: np.asarray(ref[k]).astype(t) for k, t in STORED_ARRAYS.items()}
    arrays["surface_names"] = np.array(ref["surface_names"])
    for k in ("samples", "passes", "n_voxels", "patch"):
        arrays[k] = np.int64(ref[k])
    arrays["mitsuba_version"] = np.array(ref["mitsuba_version"])
    arrays["config_hash"] = np.array(ref["config_hash"])
    tmp = path.with_name(f".{path.name}.tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)
    return path


def load_reference(path) -> dict:
    """A reference written by :func:`save_reference`: arrays as numpy (b_ref, stderr, position, normal in
    float64), ``surface_names`` a list of str, the counts int, versions and hash str."""
    with np.load(path, allow_pickle=False) as z:
        ref = {k: z[k] for k in z.files}
    ref["surface_names"] = [str(s) for s in ref["surface_names"]]
    for k in ("samples", "passes", "n_voxels", "patch"):
        ref[k] = int(ref[k])
    for k in ("mitsuba_version", "config_hash"):
        ref[k] = str(ref[k])
    for k in ("b_ref", "stderr", "position", "normal"):
        ref[k] = ref[k].astype(np.float64)
    return ref
