"""Content keys: what decides whether a stored result may be reused."""

from __future__ import annotations

import hashlib

import numpy as np


def digest(*parts) -> str:
    """A 20-hex-digit sha256 of ``parts``: arrays by dtype, shape and bytes, anything else by its repr."""
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, np.ndarray):
            h.update(str(p.dtype).encode() + str(p.shape).encode())
            h.update(np.ascontiguousarray(p).tobytes())
        else:
            h.update(repr(p).encode())
        h.update(b"|")
    return h.hexdigest()[:20]
