"""Cumulative error distribution (CED) curves, drawn with OpenCV (no plotting library)."""

from __future__ import annotations

import cv2
import numpy as np

#: BGR colours of the curves, in model order.
COLOURS = [(180, 119, 31), (14, 127, 255), (44, 160, 44), (40, 39, 214), (189, 103, 148),
           (75, 86, 140), (194, 119, 227)]  # fmt: skip


#: Line styles in model order: solid, dashed, dotted, dash-dot-like; (on, off) in pixels.
DASHES = [None, (10, 6), (3, 5), (16, 4), (6, 3), (2, 8), (12, 10)]
#: OpenCV marker types in model order.
MARKERS = [0, 3, 4, 5, 1, 6, 2]  # cross, square, diamond, triangle up, tilted cross, down, star


def ced_curve(errors, threshold: float = 0.10, steps: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """``t`` (steps + 1,) and the fraction of images with error <= t (vectorised)."""
    e = np.asarray(errors, dtype=float).ravel()
    t = np.linspace(0.0, threshold, steps + 1)
    if e.size == 0:
        return t, np.zeros_like(t)
    return t, np.mean(e[None, :] <= t[:, None], axis=1)


def draw_ced(curves: dict, title: str, threshold: float = 0.10, size=(760, 460)) -> np.ndarray:
    """(H, W, 3) uint8 BGR plot of CED curves: ``curves`` model -> per-image NMEs."""
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    left, right, top, bottom = 60, 200, 56, 50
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
    cv2.putText(img, "fraction of images", (5, top - 10), font, 0.45, (0, 0, 0), 1)
    cv2.putText(img, title, (x0, 22), font, 0.6, (0, 0, 0), 1)
    for i, (name, errors) in enumerate(curves.items()):
        t, f = ced_curve(errors, threshold)
        colour = COLOURS[i % len(COLOURS)]
        pts = px(t, f)
        _styled_line(img, pts, colour, DASHES[i % len(DASHES)])
        marker = MARKERS[i % len(MARKERS)]
        for p in pts[(5 + 3 * i) % 10 :: 10]:  # markers, staggered so they do not overlap
            cv2.drawMarker(img, tuple(int(v) for v in p), colour, marker, 9, 2, cv2.LINE_AA)
        ly = top + 20 + 22 * i
        _styled_line(
            img, np.array([[x1 + 10, ly - 4], [x1 + 40, ly - 4]]), colour, DASHES[i % len(DASHES)]
        )
        cv2.drawMarker(img, (x1 + 25, ly - 4), colour, marker, 9, 2, cv2.LINE_AA)
        cv2.putText(img, str(name), (x1 + 46, ly), font, 0.45, (0, 0, 0), 1)
    return img


def _styled_line(img, pts: np.ndarray, colour, dash) -> None:
    """A polyline through ``pts`` (K, 2), solid (``dash`` None) or dashed ``(on, off)`` px."""
    pts = np.asarray(pts, np.float64)
    if dash is None:
        cv2.polylines(
            img, [pts.round().astype(np.int32).reshape(-1, 1, 2)], False, colour, 2, cv2.LINE_AA
        )
        return
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])  # arc length at every point
    on, off = dash
    starts = np.arange(0.0, s[-1], on + off)
    for a in starts:  # dashes along the curve, each a short polyline
        q = np.linspace(a, min(a + on, s[-1]), 6)
        xy = np.stack([np.interp(q, s, pts[:, 0]), np.interp(q, s, pts[:, 1])], -1)
        cv2.polylines(
            img, [xy.round().astype(np.int32).reshape(-1, 1, 2)], False, colour, 2, cv2.LINE_AA
        )
