"""The report's figure panels: the mosaic and the renders close-up."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from stages.errors import InputError
from stages.imageio import write_image
from stages.render.config import SEGMENTATION_IDS
from stages.report.closeup import GAIN, MIN_HEIGHT, closeup, strong_share, strongest_image
from stages.report.figures import BAND, write_mosaic

SIZE = 64


def _image(folder, stem, compression, stripe):
    """One shard image: a skin square, its compression weight, and in ``full`` a dark stripe."""
    seg = np.zeros((SIZE, SIZE), np.uint8)
    seg[8:56, 8:56] = SEGMENTATION_IDS["skin"]
    w = np.zeros((SIZE, SIZE, 2), np.float16)
    w[8 : 8 + compression, 8:56, 0] = 0.8  # rows of strong compression
    for variant in ("base", "full"):
        d = folder / variant
        d.mkdir(parents=True, exist_ok=True)
        rgb = np.full((SIZE, SIZE, 3), 0.5, np.float32)
        if variant == "full" and stripe:
            rgb[30:32, 10:50] = 0.3  # the wrinkle the full variant renders
        write_image(d / f"{stem}.png", rgb)
        write_image(d / f"{stem}_seg.png", seg[..., None] / 255.0)
        np.savez_compressed(d / f"{stem}_weights.npz", image=w)


def test_closeup_shows_the_most_compressed_image_at_full_size(tmp_path):
    _image(tmp_path, "000000", compression=6, stripe=False)
    _image(tmp_path, "000001", compression=24, stripe=True)
    full, base = tmp_path / "full", tmp_path / "base"
    assert strong_share(full, "000001") == pytest.approx(24 / 48)
    assert strongest_image(full) == ("000001", pytest.approx(0.5))
    img = closeup(base, full)
    scale = MIN_HEIGHT // SIZE  # enlarged by a whole factor, never shrunk
    assert img.shape == (SIZE * scale + BAND, 3 * SIZE * scale, 3)
    diff = img[BAND:, SIZE * scale : 2 * SIZE * scale].astype(int)
    stripe = diff[30 * scale : 32 * scale, 10 * scale : 50 * scale]
    level = round(0.5 * 255) - round(0.3 * 255)  # sRGB levels of the stripe's change
    assert stripe.min() == min(255, GAIN * level)
    diff[30 * scale : 32 * scale, 10 * scale : 50 * scale] = 0
    assert diff.max() == 0  # nothing else changed


def test_closeup_bad_shard(tmp_path):
    (tmp_path / "full").mkdir()
    with pytest.raises(InputError, match="no _weights.npz"):
        strongest_image(tmp_path / "full")


def test_mosaic_with_an_image_below(tmp_path):
    _image(tmp_path, "000000", compression=24, stripe=True)
    sheet = tmp_path / "sheet.png"
    write_image(sheet, np.full((100, 300, 3), 0.2, np.float32))
    below = closeup(tmp_path / "base", tmp_path / "full")
    out = tmp_path / "fig.png"
    write_mosaic([sheet], ["sheet"], out, height=100, columns=1, below=below)
    img = cv2.imread(str(out))
    assert img.shape[0] == 100 + BAND + below.shape[0]
    assert img.shape[1] == max(300, below.shape[1])
    assert np.array_equal(img[100 + BAND :, : below.shape[1]], below)
