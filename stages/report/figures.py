"""Labelled mosaics of preview images (the figure panels of the HTML report)."""

from __future__ import annotations

import os

import numpy as np

from stages.errors import InputError


def _read(path) -> np.ndarray:
    import cv2

    img = cv2.imread(os.fspath(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError("cannot read preview image", path)
    return img


def mosaic(images: list, labels: list, height: int = 256, columns: int = 4) -> np.ndarray:
    """Images scaled to ``height`` (width padded to the widest), a label above each, in a grid."""
    import cv2

    if not images:
        return np.full((height, height, 3), 255, np.uint8)
    scaled = [
        cv2.resize(im, (max(1, round(im.shape[1] * height / im.shape[0])), height),
                   interpolation=cv2.INTER_AREA)
        for im in images
    ]  # fmt: skip
    width = max(s.shape[1] for s in scaled)
    band = 24
    tiles = []
    for s, label in zip(scaled, labels, strict=True):  # one tile per preview
        tile = np.full((height + band, width, 3), 255, np.uint8)
        tile[band:, : s.shape[1]] = s
        cv2.putText(tile, str(label)[:60], (4, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
        tiles.append(tile)
    cols = max(1, min(columns, len(tiles)))
    rows = -(-len(tiles) // cols)
    blank = np.full_like(tiles[0], 255)
    tiles += [blank] * (rows * cols - len(tiles))
    return np.vstack([np.hstack(tiles[r * cols : (r + 1) * cols]) for r in range(rows)])


def write_mosaic(paths, labels, out_path, height: int = 256, columns: int = 4) -> None:
    """Read the previews, build the mosaic, write it as PNG (atomically)."""
    import cv2

    from stages.io import atomic_path

    img = mosaic([_read(p) for p in paths], list(labels), height, columns)
    with atomic_path(out_path) as tmp:
        if not cv2.imwrite(tmp, img):
            raise InputError("cannot write the figure", out_path)
