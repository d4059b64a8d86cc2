"""An automatic artefact mask for a baked neutral that no artist has marked.

Hair strands, stubble, sensor speckle and specular highlights on a scan are small and sharp:
a strand is a texel or two wide, a highlight a few millimetres across, and each differs from
the skin around it by much more than skin differs from itself over the same distance. So a
texel is an artefact when it lies far from the *local median* of the texels around it, in the
albedo (sRGB levels, where a highlight or a dark strand is tens of levels off) or in the
displacement (a raised strand, a speckle's height spike), the median being taken over a
window wider than any artefact and so following the skin, not the artefact.

This is a median-based outlier test, the classic dust-and-scratch filter of image editors;
OpenCV's ``cv2.medianBlur`` computes the local medians (uint8 for windows above 5 texels, in
constant time per texel). A scene-level segmentation (a hair model) would find larger hair
regions, but none ships with the packages the pipeline uses.

The thresholds are in the images' own units and robust statistics:

* albedo: the largest channel difference to the local median, in sRGB levels (0-255), above
  ``albedo_levels``;
* displacement: the difference to the local median above ``displacement_sigmas`` times the
  tile's robust spread of that difference (1.4826 x its median absolute deviation over the
  covered texels), so the threshold follows the scan's own height noise and units.

The region is then grown by ``grow_px`` texels (a baked artefact's border texels are partly
artefact), limited to covered texels and kept off the face's own sharp features: the model's
``keep_regions`` (brows, eyes, lips by default: eyebrow hair and the lip line differ from the
skin around them as much as a strand does, and an artist leaves them), grown by
``keep_margin_px``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from stages.schema import defaults, from_mapping

from .core import _albedo_levels, coarse_mask

__all__ = ["AutoMaskParams", "auto_artefact_region", "keep_mask"]


#: Defaults of the ``clean.auto_mask`` config section (the schema is their one source).
_DEFAULTS = defaults("clean", "auto_mask")


@dataclass(frozen=True)
class AutoMaskParams:
    """Parameters of :func:`auto_artefact_region` (``clean.auto_mask``; the schema describes
    each)."""

    #: Median window side over the tile side (odd, at least 3 texels): 19 texels at 512 px.
    window_frac: float = _DEFAULTS["window_frac"]
    #: Albedo outlier threshold in sRGB levels.
    albedo_levels: float = _DEFAULTS["albedo_levels"]
    #: Displacement outlier threshold in robust standard deviations.
    displacement_sigmas: float = _DEFAULTS["displacement_sigmas"]
    #: Texels grown around the outliers.
    grow_px: int = _DEFAULTS["grow_px"]
    #: Model regions never marked (the face's own features).
    keep_regions: tuple = tuple(_DEFAULTS["keep_regions"])
    #: Texels the kept regions are grown by.
    keep_margin_px: int = _DEFAULTS["keep_margin_px"]

    def __post_init__(self):
        object.__setattr__(self, "keep_regions", tuple(self.keep_regions))

    @classmethod
    def from_dict(cls, values=None) -> AutoMaskParams:
        """Build from a config mapping (``None`` = defaults); unknown keys are an InputError."""
        return from_mapping(cls, values, "clean.auto_mask")

    def window(self, size: int) -> int:
        w = max(3, int(round(self.window_frac * size)))
        return w if w % 2 else w + 1


def keep_mask(model, size: int, params: AutoMaskParams) -> dict:
    """``{tile: (size, size) bool}``: the model's ``keep_regions`` in UV, grown by the margin."""
    if not params.keep_regions:
        return {int(t): np.zeros((size, size), bool) for t in model.skin_tiles}
    tiles = coarse_mask(model, size, feather_px=0, regions=list(params.keep_regions))
    side = 2 * params.keep_margin_px + 1
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (side, side))
    return {t: cv2.dilate((m > 0.5).astype(np.uint8), k) > 0 for t, m in tiles.items()}


def _median_u8(channel: np.ndarray, window: int) -> np.ndarray:
    return cv2.medianBlur(np.ascontiguousarray(channel, np.uint8), window).astype(np.float32)


def _fill_uncovered(img: np.ndarray, covered: np.ndarray) -> np.ndarray:
    """Uncovered texels take the covered median, so the local median near a hole follows skin."""
    out = img.copy()
    if covered.any() and not covered.all():
        out[~covered] = np.median(img[covered], axis=0)
    return out


def auto_artefact_region(
    albedo: np.ndarray,
    displacement: np.ndarray,
    covered: np.ndarray,
    params: AutoMaskParams | None = None,
    keep: np.ndarray | None = None,
) -> np.ndarray:
    """Texels of one baked neutral tile that hold artefacts, by the local-median outlier test.

    Parameters
    ----------
    albedo : (S, S, 3) float
        Linear albedo.
    displacement : (S, S) float
        Displacement in model units.
    covered : (S, S) bool
        Texels the scan covers.
    params : AutoMaskParams, optional
    keep : (S, S) bool, optional
        Texels never marked (:func:`keep_mask`).

    Returns
    -------
    (S, S) bool
    """
    p = params or AutoMaskParams()
    covered = np.asarray(covered, bool)
    size = covered.shape[0]
    w = p.window(size)
    levels = _fill_uncovered(_albedo_levels(albedo), covered)
    diff_a = np.zeros(covered.shape, np.float32)
    for c in range(3):  # three channels, one median each
        ch = np.clip(levels[..., c] + 0.5, 0, 255)
        np.maximum(diff_a, np.abs(levels[..., c] - _median_u8(ch, w)), out=diff_a)
    region = diff_a > p.albedo_levels
    d = np.asarray(displacement, np.float32)
    d = d[..., 0] if d.ndim == 3 else d
    if covered.any():
        lo, hi = np.percentile(d[covered], [0.1, 99.9])
        span = float(hi - lo) if hi > lo else 1.0
        # 8-bit levels over the robust range for the median; the difference in model units
        q = _fill_uncovered(np.clip((d - lo) / span * 255.0, 0, 255), covered)
        med = _median_u8(q + 0.5, w) / np.float32(255.0) * np.float32(span) + np.float32(lo)
        diff_d = d - med
        spread = 1.4826 * float(np.median(np.abs(diff_d[covered] - np.median(diff_d[covered]))))
        if spread > 0:
            region |= np.abs(diff_d) > p.displacement_sigmas * spread
    if p.grow_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * p.grow_px + 1,) * 2)
        region = cv2.dilate(region.astype(np.uint8), k) > 0
    region &= covered
    if keep is not None:
        region &= ~np.asarray(keep, bool)
    return region
