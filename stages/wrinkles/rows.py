"""Row sources: read ``(X, rows, S, C)`` blocks of a stack of images, from memory or from files.

A row source has ``shape = (X, H, W, C)`` and ``rows(r0, r1) -> (X, r1 - r0, W, C) float32``.
:class:`ImageStack` reads image files scanline block by scanline block through OpenImageIO, so a
stack of many 4096 px textures is never held whole. Headers are checked when the stack is opened
(missing file, unreadable, wrong size or channel count) and every block is checked for NaN/inf,
each problem raised as one :class:`~stages.errors.InputError` naming the file.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import OpenImageIO as oiio

from stages.errors import InputError
from stages.imageio import read_image

__all__ = ["ArrayRows", "ImageStack", "as_rows", "image_header"]


class ArrayRows:
    """Row source over an in-memory ``(X, H, W, C)`` array (or memmap)."""

    def __init__(self, array):
        self.array = array
        self.shape = tuple(array.shape)

    def rows(self, r0: int, r1: int) -> np.ndarray:
        return np.asarray(self.array[:, r0:r1], dtype=np.float32)


def as_rows(source):
    """A row source as is, or an array wrapped in :class:`ArrayRows`."""
    return source if hasattr(source, "rows") else ArrayRows(source)


def image_header(path) -> tuple[int, int, int]:
    """``(height, width, channels)`` of an image file without reading its pixels.

    Raises
    ------
    InputError
        The file is missing or OpenImageIO cannot open it.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise InputError("file does not exist", path)
    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise InputError(f"cannot open image: {oiio.geterror() or 'unknown error'}", path)
    try:
        spec = inp.spec()
        return spec.height, spec.width, spec.nchannels
    finally:
        inp.close()


class _ImageRows:
    """Scanline-block reader of one image file (whole-image fallback for tiled files)."""

    def __init__(self, path, channels: int, size: tuple[int, int]):
        self.path = os.fspath(path)
        if not os.path.isfile(self.path):
            raise InputError("file does not exist", self.path)
        self.inp = oiio.ImageInput.open(self.path)
        if self.inp is None:
            raise InputError(f"cannot open image: {oiio.geterror() or 'unknown error'}", path)
        spec = self.inp.spec()
        h, w, c = spec.height, spec.width, spec.nchannels
        if c != channels:
            self.close()
            raise InputError(f"expected {channels} channels, found {c}", self.path)
        if (h, w) != tuple(size):
            self.close()
            raise InputError(
                f"expected size {size[0]}x{size[1]} (HxW) like the other inputs, found {h}x{w}",
                self.path,
            )
        self.channels = c
        self.whole = None
        if spec.tile_width > 0 or spec.format.basetype not in (
            oiio.BASETYPE.HALF,
            oiio.BASETYPE.FLOAT,
            oiio.BASETYPE.DOUBLE,
        ):  # tiled or integer files (PNG masks): small enough to read once
            self.close()
            self.whole = read_image(self.path, channels=channels, size=size)

    def rows(self, r0: int, r1: int) -> np.ndarray:
        if self.whole is not None:
            return self.whole[r0:r1]
        px = self.inp.read_scanlines(0, 0, r0, r1, 0, 0, self.channels, oiio.FLOAT)
        if px is None:
            raise InputError(f"cannot read rows {r0}-{r1}: {self.inp.geterror()}", self.path)
        px = np.asarray(px, dtype=np.float32).reshape(r1 - r0, -1, self.channels)
        if not np.isfinite(px).all():
            bad = ~np.isfinite(px)
            r, c, ch = np.argwhere(bad)[0]
            raise InputError(
                f"{int(bad.sum())} non-finite (NaN/inf) texel value(s) in rows {r0}-{r1}, "
                f"first at row {r0 + r}, column {c}, channel {ch}",
                self.path,
            )
        return px

    def close(self):
        if getattr(self, "inp", None) is not None:
            self.inp.close()
            self.inp = None


class ImageStack:
    """Row source over X image files of one size and channel count.

    Parameters
    ----------
    paths : sequence of path
    channels : int
        Expected channel count of every file.
    size : (int, int), optional
        Expected ``(H, W)``; default the first file's size.
    threads : int
        Files read concurrently per block (OpenImageIO releases the GIL while decoding).

    Use as a context manager (or call :meth:`close`) to release the open files.
    """

    def __init__(self, paths, channels: int, size=None, threads: int = 1):
        paths = [os.fspath(p) for p in paths]
        if not paths:
            raise ValueError("an image stack needs at least one file")
        if size is None:
            h, w, _ = image_header(paths[0])
            size = (h, w)
        self.size = tuple(int(s) for s in size)
        self.paths = paths
        self.readers = []
        try:
            for p in paths:  # one open reader per file
                self.readers.append(_ImageRows(p, channels, self.size))
        except BaseException:
            self.close()
            raise
        self.shape = (len(paths), *self.size, channels)
        self.pool = ThreadPoolExecutor(threads) if threads > 1 and len(paths) > 1 else None

    def rows(self, r0: int, r1: int) -> np.ndarray:
        out = np.empty((len(self.readers), r1 - r0, self.shape[2], self.shape[3]), np.float32)

        def read(i):
            out[i] = self.readers[i].rows(r0, r1)

        if self.pool is None:
            for i in range(len(self.readers)):  # one file per expression
                read(i)
        else:
            list(self.pool.map(read, range(len(self.readers))))
        return out

    def close(self):
        if getattr(self, "pool", None) is not None:
            self.pool.shutdown()
            self.pool = None
        for r in self.readers:
            r.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
