"""Labelled mosaics of preview images (the figure panels of the HTML report)."""

from __future__ import annotations

import os

import cv2
import numpy as np

from stages.errors import InputError
from stages.io import atomic_path


def _read(path) -> np.ndarray:
    img = cv2.imread(os.fspath(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError("cannot read preview image", path)
    return img


#: Label band above every tile (pixels).
BAND = 28
#: A figure panel fits a screen: at most this tall and wide (pixels).
MAX_HEIGHT, MAX_WIDTH = 1000, 2000


def fit_layout(aspects, height: int, columns: int, max_height=MAX_HEIGHT, max_width=MAX_WIDTH):
    """(tile height, columns) for tiles of the width/height ``aspects`` that fits the limits.

    More columns first (up to the tile count and the width limit), then smaller tiles (down
    to 48 px), so that ``rows * (height + BAND) <= max_height``.
    """
    n = len(aspects)
    widest = max(aspects) if n else 1.0
    h = int(height)
    while True:
        w = max(1, round(widest * h))
        cols = max(1, min(columns, n))
        while cols < n and -(-n // cols) * (h + BAND) > max_height and (cols + 1) * w <= max_width:
            cols += 1
        if -(-n // cols) * (h + BAND) <= max_height or h <= 48:
            return h, cols
        h -= 8


def mosaic(
    images: list,
    labels: list,
    height: int = 256,
    columns: int = 4,
    max_height: int = MAX_HEIGHT,
    max_width: int = MAX_WIDTH,
) -> np.ndarray:
    """Images scaled to one height (width padded to the widest), a label above each, in a grid
    that fits ``max_height`` x ``max_width`` (:func:`fit_layout`; ``height`` and ``columns``
    are where it starts)."""
    if not images:
        return np.full((height, height, 3), 255, np.uint8)
    height, columns = fit_layout(
        [im.shape[1] / im.shape[0] for im in images], height, columns, max_height, max_width
    )
    scaled = [
        cv2.resize(im, (max(1, round(im.shape[1] * height / im.shape[0])), height),
                   interpolation=cv2.INTER_AREA)
        for im in images
    ]  # fmt: skip
    width = max(s.shape[1] for s in scaled)
    tiles = []
    for s, label in zip(scaled, labels, strict=True):  # one tile per preview
        tile = np.full((height + BAND, width, 3), 255, np.uint8)
        tile[BAND:, : s.shape[1]] = s
        cv2.putText(
            tile, str(label)[:60], (4, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA
        )
        tiles.append(tile)
    cols = max(1, min(columns, len(tiles)))
    rows = -(-len(tiles) // cols)
    blank = np.full_like(tiles[0], 255)
    tiles += [blank] * (rows * cols - len(tiles))
    return np.vstack([np.hstack(tiles[r * cols : (r + 1) * cols]) for r in range(rows)])


def stack(top: np.ndarray, below: np.ndarray) -> np.ndarray:
    """Two BGR images one above the other, the narrower padded with white on the right."""
    width = max(top.shape[1], below.shape[1])

    def pad(im):
        return np.pad(im, ((0, 0), (0, width - im.shape[1]), (0, 0)), constant_values=255)

    return np.vstack([pad(top), pad(below)])


def write_mosaic(paths, labels, out_path, height: int = 256, columns: int = 4,
                 below: np.ndarray | None = None) -> None:  # fmt: skip
    """Read the previews, build the mosaic (:func:`mosaic`), write it as PNG (atomically);
    ``below``: an image placed under the mosaic at its own size."""
    img = mosaic([_read(p) for p in paths], list(labels), height, columns)
    if below is not None:
        img = stack(img, below)
    with atomic_path(out_path) as tmp:
        if not cv2.imwrite(tmp, img):
            raise InputError("cannot write the figure", out_path)
