"""Cumulative error distribution (CED) curves, drawn with OpenCV (no plotting library)."""

from __future__ import annotations

import numpy as np

#: BGR colours of the curves, in model order.
COLOURS = [(180, 119, 31), (14, 127, 255), (44, 160, 44), (40, 39, 214), (189, 103, 148),
           (75, 86, 140), (194, 119, 227)]  # fmt: skip


def ced_curve(errors, threshold: float = 0.10, steps: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """``t`` (steps + 1,) and the fraction of images with error <= t (vectorised)."""
    e = np.asarray(errors, dtype=float).ravel()
    t = np.linspace(0.0, threshold, steps + 1)
    if e.size == 0:
        return t, np.zeros_like(t)
    return t, np.mean(e[None, :] <= t[:, None], axis=1)


def draw_ced(curves: dict, title: str, threshold: float = 0.10, size=(640, 420)) -> np.ndarray:
    """(H, W, 3) uint8 BGR plot of CED curves: ``curves`` model -> per-image NMEs."""
    import cv2

    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    left, right, top, bottom = 60, 170, 40, 50
    x0, x1, y0, y1 = left, w - right, h - bottom, top

    def px(t, f):
        return (
            np.stack([x0 + (x1 - x0) * t / threshold, y0 + (y1 - y0) * f], axis=-1)
            .round()
            .astype(np.int32)
        )

    font = cv2.FONT_HERSHEY_SIMPLEX
    for k in range(6):  # grid and tick labels
        f = k / 5
        (gx, gy) = px(threshold * f, f)
        cv2.line(img, (x0, int(gy)), (x1, int(gy)), (225, 225, 225), 1)
        cv2.line(img, (int(gx), y0), (int(gx), y1), (225, 225, 225), 1)
        cv2.putText(img, f"{f:.1f}", (x0 - 35, int(gy) + 4), font, 0.4, (0, 0, 0), 1)
        cv2.putText(
            img, f"{100 * threshold * f:.0f}", (int(gx) - 6, y0 + 18), font, 0.4, (0, 0, 0), 1
        )
    cv2.rectangle(img, (x0, y1), (x1, y0), (0, 0, 0), 1)
    cv2.putText(
        img, "NME (% inter-ocular)", ((x0 + x1) // 2 - 70, h - 12), font, 0.45, (0, 0, 0), 1
    )
    cv2.putText(img, "images", (5, top - 12), font, 0.45, (0, 0, 0), 1)
    cv2.putText(img, title, (x0, 24), font, 0.55, (0, 0, 0), 1)
    for i, (name, errors) in enumerate(curves.items()):
        t, f = ced_curve(errors, threshold)
        colour = COLOURS[i % len(COLOURS)]
        cv2.polylines(img, [px(t, f).reshape(-1, 1, 2)], False, colour, 2, cv2.LINE_AA)
        ly = top + 20 + 22 * i
        cv2.line(img, (x1 + 12, ly - 4), (x1 + 36, ly - 4), colour, 2)
        cv2.putText(img, str(name), (x1 + 42, ly), font, 0.45, (0, 0, 0), 1)
    return img
