"""The renders figure's close-up: the shard image with the most strong compression, at full size.

Contact-sheet thumbnails are too small to show a wrinkle. The close-up shows one ``full``
image of a render shard, the one whose face pixels carry the most strong compression (a
tension weight of at least :data:`~stages.evaluate.fidelity.STRONG`, from its ``_weights.npz``), at its own resolution
(enlarged by a whole factor when smaller than :data:`MIN_HEIGHT`, never shrunk), beside
``8 |full - base|`` of the same image and the ``base`` image.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from stages.errors import InputError
from stages.evaluate.fidelity import STRONG, face_mask, read_compression, read_segmentation
from stages.report.figures import BAND

#: Images smaller than this are enlarged by a whole factor (nearest pixel) to at least it.
MIN_HEIGHT = 384
#: Amplification of the |full - base| map.
GAIN = 8.0


def strong_share(folder, stem: str) -> float:
    """Share of the face pixels of image ``stem`` with a compression weight >= ``STRONG`` (0.5)."""
    folder = Path(folder)
    compression = read_compression(folder / f"{stem}_weights.npz")
    face = face_mask(read_segmentation(folder / f"{stem}_seg.png"))
    return float(np.mean(compression[face] >= STRONG)) if face.any() else 0.0


def strongest_image(folder) -> tuple[str, float]:
    """``(stem, share)`` of the shard image with the largest :func:`strong_share` (the first
    such, in stem order)."""
    stems = sorted(p.name.removesuffix("_weights.npz") for p in Path(folder).glob("*_weights.npz"))
    if not stems:
        raise InputError("render shard has no _weights.npz to pick a close-up from", folder)
    shares = [strong_share(folder, s) for s in stems]
    k = int(np.argmax(shares))
    return stems[k], shares[k]


def _tile(img: np.ndarray, label: str) -> np.ndarray:
    tile = np.full((img.shape[0] + BAND, img.shape[1], 3), 255, np.uint8)
    tile[BAND:] = img
    cv2.putText(tile, label, (4, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    return tile


def closeup(base_dir, full_dir) -> np.ndarray:
    """(H, W, 3) uint8 BGR: full | GAIN |full - base| | base of :func:`strongest_image`."""
    stem, share = strongest_image(full_dir)
    imgs = {}
    for name, folder in (("full", full_dir), ("base", base_dir)):
        img = cv2.imread(str(Path(folder) / f"{stem}.png"), cv2.IMREAD_COLOR)
        if img is None:
            raise InputError(f"cannot read render {stem}.png", folder)
        imgs[name] = img
    if imgs["full"].shape != imgs["base"].shape:
        raise InputError(f"render {stem}.png differs in size between base and full", base_dir)
    diff = np.abs(imgs["full"].astype(np.int16) - imgs["base"].astype(np.int16)) * GAIN
    imgs["diff"] = np.clip(diff, 0, 255).astype(np.uint8)
    h = imgs["full"].shape[0]
    scale = max(1, -(-MIN_HEIGHT // h))
    size = f"{h} px" + (f", shown {scale}x" if scale > 1 else "")
    labels = {
        "full": f"full {stem} ({size})",
        "diff": f"{GAIN:g}x |full - base|; {share:.0%} of face w >= {STRONG:g}",
        "base": "base",
    }
    tiles = []
    for name in ("full", "diff", "base"):
        big = cv2.resize(imgs[name], None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
        tiles.append(_tile(big, labels[name]))
    return np.hstack(tiles)
