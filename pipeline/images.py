"""Image files of the pipeline: linear OpenEXR radiance and tone-mapped 8-bit PNG previews.

Every writer is atomic: the image is written to a temporary name in the
destination folder and moved into place with :func:`os.replace`, so an
interrupted run never leaves a half-written file that looks finished.
"""

from __future__ import annotations

import contextlib
import os
import struct
import uuid
import zlib
from pathlib import Path

import numpy as np
import OpenEXR

# largest finite IEEE half: brighter pixels force a float32 EXR
_HALF_MAX = 65504.0


def path_inside(root, *parts) -> Path:
    """``root / parts``, refused unless it is a file inside ``root`` once links and ``..`` are resolved.

    The guard where a job builds an output path from a name it was given
    (a camera's): the config refuses names that are not plain file stems
    (``pipeline.config.file_stem_problem``); this refuses any path that
    would still land outside the job directory, through a name built in
    Python or a link planted in the job directory.

    Raises
    ------
    pipeline.errors.UserError
        Naming the path, when it resolves outside ``root`` or to ``root`` itself.
    """
    from pipeline.errors import UserError

    root = Path(root).resolve()
    path = root.joinpath(*parts)
    resolved = path.resolve()
    if resolved == root or not resolved.is_relative_to(root):
        raise UserError(f"{path}: refusing to write outside the job directory {root} (resolves to {resolved})")
    return path


@contextlib.contextmanager
def _atomic_path(path):
    """Yield a temporary path next to ``path``; move it onto ``path`` on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # a fresh unique name, not mkstemp: mkstemp creates the file with mode
    # 0600 and os.replace would carry that onto the finished image
    tmp = str(path.parent / f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:12]}.tmp")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _check_rgb(rgb):
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[0] == 0 or rgb.shape[1] == 0:
        raise ValueError(f"expected an (H, W, 3) image, got shape {rgb.shape}")
    return rgb


def write_exr(path, rgb, half=True):
    """Write a linear RGB image as a ZIP-compressed scanline OpenEXR file.

    Parameters
    ----------
    path : str or Path
        Destination; written atomically.
    rgb : (H, W, 3) array
        Linear radiance (W/(m^2 sr) in this pipeline).
    half : bool
        Store 16-bit half floats (default; about 3 significant digits, plenty
        for display).  Falls back to 32-bit float when a finite value exceeds
        the half range (65504), which would otherwise turn into infinity.
    """
    rgb = _check_rgb(rgb).astype(np.float32)
    finite = rgb[np.isfinite(rgb)]
    if half and (finite.size == 0 or np.max(np.abs(finite)) <= _HALF_MAX):
        pixels = np.ascontiguousarray(rgb, np.float16)
    else:
        pixels = np.ascontiguousarray(rgb, np.float32)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with _atomic_path(path) as tmp:
        # OpenEXR 3.5 writes garbage from non-contiguous arrays: keep the
        # ascontiguousarray above even if the input already looks contiguous.
        OpenEXR.File(header, {"RGB": pixels}).write(str(tmp))


def read_exr(path):
    """Read the R, G, B channels of an OpenEXR file as an ``(H, W, 3) float32`` array."""
    with OpenEXR.File(str(path)) as f:
        channels = f.channels()
        if "RGB" in channels:
            rgb = channels["RGB"].pixels
        elif "RGBA" in channels:
            rgb = channels["RGBA"].pixels[..., :3]
        else:
            sep = OpenEXR.File(str(path), separate_channels=True).channels()
            missing = [c for c in "RGB" if c not in sep]
            if missing:
                raise ValueError(f"{path}: no {', '.join(missing)} channel(s); has {sorted(sep)}")
            rgb = np.stack([sep[c].pixels for c in "RGB"], axis=-1)
    return np.ascontiguousarray(rgb, np.float32)


def _srgb_oetf(x):
    # IEC 61966-2-1 encoding of linear values in [0, 1]
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def tonemap(rgb, exposure=None):
    """Linear radiance to a displayable 8-bit sRGB image.

    Parameters
    ----------
    rgb : (H, W, 3) array
        Linear radiance; NaN and negative values display as black.
    exposure : float or None
        Linear multiplier applied before clipping.  ``None`` picks it
        automatically so that the 99th percentile of the luminance
        (Rec. 709: ``0.2126 R + 0.7152 G + 0.0722 B``) maps to 0.9: the light
        source and a few highlights clip, the rest of the scene uses the
        whole range.  An all-black image keeps exposure 1.

    Returns
    -------
    (H, W, 3) uint8
        ``round(255 * srgb(clip(exposure * rgb, 0, 1)))``.
    """
    rgb = np.nan_to_num(_check_rgb(rgb).astype(np.float64), nan=0.0, posinf=np.inf, neginf=0.0)
    rgb = np.maximum(rgb, 0.0)
    if exposure is None:
        lum = rgb @ np.array([0.2126, 0.7152, 0.0722])
        lum = lum[np.isfinite(lum)]
        p99 = float(np.percentile(lum, 99)) if lum.size else 0.0
        exposure = 0.9 / p99 if p99 > 0.0 else 1.0
    v = np.clip(rgb * float(exposure), 0.0, 1.0)
    return np.round(255.0 * _srgb_oetf(v)).astype(np.uint8)


def _png_chunk(kind, data):
    body = kind + data
    return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)


def write_png(path, rgb8):
    """Write an 8-bit RGB image ``(H, W, 3) uint8`` as a PNG file (atomically).

    Minimal encoder (zlib + struct, no Pillow): one IDAT chunk, filter type 0
    (none) on every row, no colour-space chunk (viewers assume sRGB).
    """
    rgb8 = _check_rgb(rgb8)
    if rgb8.dtype != np.uint8:
        raise ValueError(f"write_png expects uint8 pixels, got {rgb8.dtype} (use tonemap first)")
    h, w, _ = rgb8.shape
    rows = np.ascontiguousarray(rgb8).reshape(h, w * 3)
    raw = np.concatenate([np.zeros((h, 1), np.uint8), rows], axis=1).tobytes()  # filter byte 0 per row
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)  # 8-bit, colour type 2 (RGB)
    data = (
        b"\x89PNG\r\n\x1a\n"
        + _png_chunk(b"IHDR", ihdr)
        + _png_chunk(b"IDAT", zlib.compress(raw, 6))
        + _png_chunk(b"IEND", b"")
    )
    with _atomic_path(path) as tmp:
        with open(tmp, "xb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())


# A perceptually ordered map from dark blue through green to yellow (viridis'
# stops, sampled every eighth): false colour reads as "more" left to right.
FALSE_COLOUR_STOPS = np.array([
    [68, 1, 84], [71, 44, 122], [59, 81, 139], [44, 113, 142], [33, 144, 141],
    [39, 173, 129], [92, 200, 99], [170, 220, 50], [253, 231, 37]], np.float64)


def false_colour(values, top):
    """``(H, W, 3) uint8`` of scalar ``values (H, W)`` mapped linearly from 0 to ``top`` onto the stops.

    NaN (rays that left the grid) shows black; values above ``top`` clip to the last stop.
    """
    v = np.asarray(values, np.float64)
    x = np.clip(np.nan_to_num(v, nan=0.0) / top if top > 0 else np.zeros_like(v), 0.0, 1.0) * (len(FALSE_COLOUR_STOPS) - 1)
    i = np.minimum(np.floor(x).astype(np.int64), len(FALSE_COLOUR_STOPS) - 2)
    f = (x - i)[..., None]
    rgb = FALSE_COLOUR_STOPS[i] * (1.0 - f) + FALSE_COLOUR_STOPS[i + 1] * f
    rgb[np.isnan(v)] = 0.0
    return np.round(rgb).astype(np.uint8)


def nice_top(values):
    """A round upper end (1, 2 or 5 times a power of ten) for a false-colour scale: at the 99th percentile."""
    v = np.asarray(values, np.float64)
    v = v[np.isfinite(v)]
    p = float(np.percentile(v, 99)) if v.size else 0.0
    if not p > 0:
        return 1.0
    base = 10.0 ** np.floor(np.log10(p))
    for m in (1.0, 2.0, 5.0, 10.0):
        if m * base >= p:
            return m * base
    return 10.0 * base
