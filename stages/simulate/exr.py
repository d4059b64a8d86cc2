"""Byte-reproducible EXR output.

:func:`stages.imageio.write_image` lets OpenImageIO stamp every EXR header with the wall-clock
time (``capDate``), so two identical runs give different checksums. This writer follows the same
conventions (float32 in, channels ``R, G, B`` or ``Y``, half by default, zip, atomic) with a
fixed ``DateTime``. PNGs carry no time stamp and go through :mod:`stages.imageio`.
"""

from __future__ import annotations

import os

import numpy as np
import OpenImageIO as oiio

from stages.imageio import write_image as _write_other
from stages.io import atomic_path

FIXED_DATETIME = "1970:01:01 00:00:00"


def write_image(path, array, dtype: str = "half") -> None:
    """Write ``(H, W)`` or ``(H, W, C)`` finite data atomically (``.exr`` reproducibly)."""
    path = os.fspath(path)
    if not path.lower().endswith(".exr"):
        _write_other(path, array)
        return
    a = np.asarray(array, dtype=np.float32)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3 or not 1 <= a.shape[2] <= 4:
        raise ValueError(f"image array must be (H, W) or (H, W, C<=4), got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{path}: image array holds NaN or infinite values")
    h, w, c = a.shape
    spec = oiio.ImageSpec(w, h, c, {"half": oiio.HALF, "float": oiio.FLOAT}[dtype])
    spec.channelnames = ("Y",) if c == 1 else ("R", "G", "B", "A")[:c]
    spec.alpha_channel = 3 if c == 4 else -1
    spec.attribute("oiio:UnassociatedAlpha", 1)
    spec.attribute("compression", "zip")
    spec.attribute("DateTime", FIXED_DATETIME)
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(tmp)
        if out is None:
            raise OSError(f"{path}: cannot create image writer: {oiio.geterror()}")
        try:
            if not out.open(tmp, spec) or not out.write_image(np.ascontiguousarray(a)):
                raise OSError(f"{path}: cannot write image: {out.geterror()}")
        finally:
            closed = out.close()
        if not closed:
            raise OSError(f"{path}: cannot finish writing image: {out.geterror()}")
