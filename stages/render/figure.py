"""The showcase figure's composition: 8-bit crops, the difference row, labels and the grid.

Numpy and OpenCV only: the renders come from :func:`stages.render.showcase.render_expressions`.
"""

from __future__ import annotations

import os

import cv2
import numpy as np

from stages.imageio import write_image
from stages.render.outputs import srgb8

#: Rows of the figure, top to bottom.
ROWS = ("base", "full")
#: The figure's third row: ``|full - base|`` of every pixel (the largest channel difference,
#: 8-bit levels) times this gain, in OpenCV's inferno colour map; one gain for every column so
#: the expressions compare (32 levels and above are white-yellow).
DIFFERENCE_GAIN = 8
DIFFERENCE_ROW = f"|full-base| x{DIFFERENCE_GAIN}"


def _label(text: str, width: int, height: int, vertical: bool = False) -> np.ndarray:
    """(height, width, 3) uint8 white strip with ``text`` centred (rotated when vertical)."""
    w, h = (height, width) if vertical else (width, height)
    strip = np.full((h, w, 3), 255, np.uint8)
    scale = max(0.4, h / 40.0)
    thick = max(1, int(round(scale * 1.6)))
    (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    org = (max(0, (w - tw) // 2), (h + th) // 2)
    cv2.putText(strip, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), thick, cv2.LINE_AA)
    return np.ascontiguousarray(np.rot90(strip)) if vertical else strip


def compose_figure(crops: dict, names, rows=ROWS, gap: int = 4) -> np.ndarray:
    """The showcase grid: a column per expression, a row per variant, with labels.

    Parameters
    ----------
    crops : dict
        ``(expression, row) -> (H, W, 3) uint8``, all the same shape.
    names : sequence of str
        Expressions, left to right.
    rows : sequence of str
        Variants, top to bottom.
    gap : int
        White pixels between tiles.

    Returns
    -------
    (H_fig, W_fig, 3) uint8
    """
    h, w = crops[(names[0], rows[0])].shape[:2]
    band = max(24, h // 8)
    grid = [[_label("", band, band)] + [_label(n, w, band) for n in names]]
    for r in rows:
        grid.append([_label(r, band, h, vertical=True)] + [crops[(n, r)] for n in names])
    out_rows = []
    for cells in grid:
        parts = []
        for k, cell in enumerate(cells):
            parts.append(cell)
            if k + 1 < len(cells):
                parts.append(np.full((cell.shape[0], gap, 3), 255, np.uint8))
        out_rows.append(np.concatenate(parts, axis=1))
    sep = np.full((gap, out_rows[0].shape[1], 3), 255, np.uint8)
    return np.concatenate([x for r in out_rows for x in (r, sep)][:-1], axis=0)


def variant_difference(a: dict, b: dict) -> np.ndarray:
    """(N,) max-over-channels ``|a - b|`` of two renders' 8-bit sRGB over ``a``'s surface."""
    diff = np.abs(srgb8(a["rgb"]).astype(np.int16) - srgb8(b["rgb"]).astype(np.int16))
    return diff.max(axis=-1)[a["depth"] < 1e9]


def crops_and_stats(renders: dict, names) -> tuple[dict, dict]:
    """8-bit crops ``(expression, row) -> (H, W, 3)`` and the ``|full - base|`` statistics.

    Parameters
    ----------
    renders : dict
        :func:`stages.render.showcase.render_expressions` in the :data:`ROWS` variants.
    names : sequence of str
        Expressions.

    Returns
    -------
    crops : dict
        Also ``(expression, DIFFERENCE_ROW)``: the stretched ``|full - base|`` map.
    stats : dict
        expression -> ``{"mean", "p99", "compressed_pixels"}`` (see :func:`stages.render.showcase.render_showcase`).
    """
    crops, stats = {}, {}
    for name in names:
        for row in ROWS:
            crops[(name, row)] = srgb8(renders[(name, row)]["rgb"])
        full, base = crops[(name, "full")], crops[(name, "base")]
        level = np.abs(full.astype(np.int16) - base.astype(np.int16)).max(axis=-1)
        level = np.clip(level * DIFFERENCE_GAIN, 0, 255).astype(np.uint8)
        crops[(name, DIFFERENCE_ROW)] = cv2.applyColorMap(level, cv2.COLORMAP_INFERNO)[..., ::-1]
        diff = variant_difference(renders[(name, "full")], renders[(name, "base")])
        stats[name] = {
            "mean": float(diff.mean()) if diff.size else 0.0,
            "p99": float(np.percentile(diff, 99)) if diff.size else 0.0,
            "compressed_pixels": int((renders[(name, "full")]["weights"][..., 0] > 0.3).sum()),
        }
    return crops, stats


def write_figure(out_png, figure: np.ndarray, progress) -> str:
    """Write the (H, W, 3) uint8 figure to ``out_png`` (folders made); the path written."""
    out_png = os.fspath(out_png)
    os.makedirs(os.path.dirname(os.path.abspath(out_png)), exist_ok=True)
    write_image(out_png, figure / 255.0)
    progress(f"showcase: wrote {out_png} ({figure.shape[1]} x {figure.shape[0]} px)")
    return out_png
