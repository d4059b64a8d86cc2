"""Labelled preview panels of textures: one panel per texture, a grid of labelled rows.

The image-panel primitives of the stages' preview figures (wrinkle maps, grafting, the tension
atlas) and of the report: a low-level module that imports only NumPy, OpenCV and
:mod:`stages.imageio`. Tension maps are coloured by the caller
(:func:`stages.uvraster.tension_preview`) and shown as ``rgb`` panels.
"""

from __future__ import annotations

import cv2
import numpy as np

from stages.imageio import srgb_to_linear


def panel(image, size: int, kind: str = "rgb", scale: float | None = None) -> np.ndarray:
    """A linear RGB preview panel ``(size, size, 3)`` of one texture.

    kind ``rgb``: shown as is; ``signed``: grey 0.5 at zero, ``+-scale`` at white/black
    (``scale`` default max |value|).
    """
    img = np.asarray(image, dtype=np.float32)
    if img.ndim == 2:
        img = img[..., None]
    if kind == "signed":
        s = scale if scale else max(float(np.abs(img).max()), 1e-12)
        img = srgb_to_linear(np.clip(0.5 + 0.5 * img[..., :1] / s, 0.0, 1.0))
    if img.shape[2] == 1:
        img = np.repeat(img, 3, axis=2)
    return cv2.resize(img[..., :3], (size, size), interpolation=cv2.INTER_AREA)


def _label(img, text):
    img = np.ascontiguousarray(img)
    cv2.putText(img, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (1.0, 1.0, 1.0), 1, cv2.LINE_AA)
    return img


def grid(rows, bars=()) -> np.ndarray:
    """Stack rows of labelled ``(S, S, 3)`` panels ``[(label, panel), ...]``, padded black,
    with the colour bars ``bars`` (:func:`colour_bar` strips) below them."""
    strips = [np.concatenate([_label(p, t) for t, p in row], axis=1) for row in rows if row]
    width = max(s.shape[1] for s in strips)
    strips += [b[:, :width] for b in bars]
    strips = [np.pad(s, ((0, 0), (0, width - s.shape[1]), (0, 0))) for s in strips]
    return np.concatenate(strips, axis=0)


def colour_bar(kind: str, scale: float = 1.0, unit: str = "", width: int = 512) -> np.ndarray:
    """A labelled colour bar ``(40, width, 3)`` (linear RGB) for the panels of :func:`panel`.

    kind ``signed``: black at ``-scale``, grey at 0, white at ``+scale`` (``unit`` after the
    numbers; displacement in model units is labelled in mm when ``unit`` is ``"cm"``);
    ``tension``: two ramps, compression 0 to ``scale`` in red and expansion 0 to ``scale``
    in green (``scale`` below 1 where a preview gain brightened the weights).
    """
    h, bar = 40, 14
    out = np.zeros((h, width, 3), np.float32)
    x = np.linspace(0.0, 1.0, width - 20, dtype=np.float32)
    font, white = cv2.FONT_HERSHEY_SIMPLEX, (1.0, 1.0, 1.0)
    if kind == "signed":
        shown, u = (10.0 * scale, "mm") if unit == "cm" else (scale, unit)
        out[4 : 4 + bar, 10:-10] = srgb_to_linear(x)[None, :, None]
        for frac, text in ((0.0, f"-{shown:.3g}"), (0.5, "0"), (1.0, f"+{shown:.3g} {u}".strip())):
            size = cv2.getTextSize(text, font, 0.4, 1)[0][0]
            px = int(np.clip(10 + frac * (width - 20) - size / 2, 0, width - size))
            cv2.putText(out, text, (px, h - 6), font, 0.4, white, 1, cv2.LINE_AA)
    elif kind == "tension":
        half = (width - 30) // 2
        ramp = np.linspace(0.0, 1.0, half, dtype=np.float32)
        out[4 : 4 + bar, 10 : 10 + half, 0] = ramp
        out[4 : 4 + bar, 20 + half : 20 + 2 * half, 1] = ramp
        top = f"{scale:.3g}"
        for px, text in ((10, "compression 0"), (10 + half - 8 * len(top), top),
                         (20 + half, "expansion 0"), (20 + 2 * half - 8 * len(top), top)):  # fmt: skip
            cv2.putText(out, text, (px, h - 6), font, 0.4, white, 1, cv2.LINE_AA)
    else:
        raise ValueError(f"colour_bar: kind must be 'signed' or 'tension', got {kind!r}")
    return out
