"""Array-level cleanup: the coarse mask, the MOG2 fine mask and the masked blend.

Conventions: every texture is one UDIM tile, ``(S, S, C)`` float32 (albedo linear, C = 3;
displacement in model units, ``(S, S)`` or ``(S, S, 1)``), row 0 the top (see
:mod:`stages.uvraster`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from stages.facemodel.surface import rasterize_vertex_values
from stages.imageio import linear_to_srgb

from .params import CleanParams

__all__ = [
    "CleanMasks",
    "coarse_mask",
    "fine_mask",
    "clean_textures",
    "keep_weight",
    "feather_outward",
    "feather_centred",
    "inpaint_region",
]


def _ellipse(side: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (int(side), int(side)))


def _distance_to(mask: np.ndarray) -> np.ndarray:
    """Euclidean distance (texels) of every texel to the nearest ``True`` texel, (S, S) float32.

    ``True`` texels get 0; with no ``True`` texel at all every distance is huge (1e6).
    """
    if not mask.any():
        return np.full(mask.shape, 1e6, np.float32)
    return cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def feather_outward(mask: np.ndarray, feather_px: float) -> np.ndarray:
    """Soft version of ``mask`` that is 1 on it and ramps to 0 over ``feather_px`` texels outside.

    ``1 - d / (feather_px + 1)`` clipped to [0, 1], ``d`` the distance to the mask; for
    ``feather_px <= 16`` the distance is that of elliptic-disc dilations (integer rings, much
    faster than a distance transform at 4096 px), beyond it the Euclidean distance transform.

    Parameters
    ----------
    mask : (S, S) bool
    feather_px : float
        Ramp width; 0 gives the hard mask.

    Returns
    -------
    (S, S) float32 in [0, 1]
    """
    mask = np.asarray(mask, bool)
    if feather_px <= 0 or not mask.any():
        return mask.astype(np.float32)
    step = np.float32(1.0 / (feather_px + 1.0))
    if feather_px <= 16:
        m8 = mask.astype(np.uint8)
        soft = mask.astype(np.float32)
        for k in range(1, int(np.ceil(feather_px)) + 1):  # a few rings, each vectorised
            ring = cv2.dilate(m8, _ellipse(2 * k + 1))
            np.maximum(soft, ring * np.float32(max(1.0 - k * step, 0.0)), out=soft)
        return soft
    d = _distance_to(mask)
    return np.clip(1.0 - d * step, 0.0, 1.0).astype(np.float32)


def feather_centred(mask: np.ndarray, feather_px: float) -> np.ndarray:
    """Soft version of ``mask`` with a smooth ramp of width ``feather_px`` centred on its border.

    Texels deeper than ``feather_px / 2`` inside are 1, further than that outside 0; the
    border itself is about 0.5 (smoothstep of the signed distance).

    Parameters
    ----------
    mask : (S, S) bool
    feather_px : float

    Returns
    -------
    (S, S) float32 in [0, 1]
    """
    mask = np.asarray(mask, bool)
    if feather_px <= 0 or mask.all() or not mask.any():
        return mask.astype(np.float32)
    d_out = _distance_to(mask)  # outside texels: distance to the region
    d_in = _distance_to(~mask)  # inside texels: distance to the outside
    signed = np.where(mask, d_in - 0.5, 0.5 - d_out)
    x = np.clip(0.5 + signed / np.float32(feather_px), 0.0, 1.0)
    return (x * x * (3.0 - 2.0 * x)).astype(np.float32)


def coarse_mask(
    model,
    size: int,
    feather_px: float = 8,
    regions: Sequence[str] = ("hockey", "neck"),
) -> dict[int, np.ndarray]:
    """Identity-agnostic coarse mask: where expression textures are kept at all.

    The union of the model's vertex ``regions`` is rasterised over every skin tile
    (barycentric interpolation, threshold 0.5, island padding), then feathered with a smooth
    ramp of ``feather_px`` texels centred on the region border.

    Parameters
    ----------
    model : FaceModel
    size : int
        Texels per tile edge.
    feather_px : float
        Width of the soft border; 0 gives a binary mask.
    regions : sequence of str
        Region names of ``model.regions``.

    Returns
    -------
    dict of int -> (size, size) float32 in [0, 1]
        One mask per ``model.skin_tiles`` tile; 1 = keep the expression texture.
    """
    unknown = [r for r in regions if r not in model.regions]
    if unknown or not regions:
        raise ValueError(
            f"unknown coarse-mask region(s) {unknown or list(regions)}; "
            f"the model has: {', '.join(model.regions)}"
        )
    union = np.zeros(model.n_vertices, bool)
    for name in regions:
        union |= np.asarray(model.regions[name], bool)
    tiles = rasterize_vertex_values(model, union.astype(np.float32), int(size))
    return {int(t): feather_centred(img[..., 0] > 0.5, feather_px) for t, (img, _) in tiles.items()}


_SRGB_LUT = (255.0 * linear_to_srgb(np.linspace(0.0, 1.0, 65536))).astype(np.float32)


def _albedo_levels(albedo: np.ndarray) -> np.ndarray:
    """Linear albedo -> sRGB-encoded 0-255 float32 (MOG2 thresholds assume 0-255).

    Through a 16-bit lookup table (error < 0.05 levels), so 4096 px tiles take well under 1 s.
    """
    idx = np.clip(np.asarray(albedo, np.float32), 0.0, 1.0) * np.float32(65535.0) + np.float32(0.5)
    return _SRGB_LUT[idx.astype(np.uint16)]


def displacement_levels(clean: np.ndarray, scale: float | None = None):
    """Affine map of displacement to 0-255 levels fixed by the clean map.

    Parameters
    ----------
    clean : (S, S) float
        Clean neutral displacement.
    scale : float, optional
        Model units spanned by 255 levels; default the 0.5-99.5th percentile range of
        ``clean`` (or 1.0 if that range is zero).

    Returns
    -------
    callable
        ``f(d) -> (S, S) float32`` in [0, 255], the clean median at 127.5.
    """
    lo, mid, hi = np.percentile(clean, [0.5, 50.0, 99.5])
    span = float(scale) if scale is not None else float(hi - lo)
    if not span > 0:
        span = 1.0
    gain = np.float32(255.0 / span)
    mid = np.float32(mid)

    def f(d):
        return np.clip((np.asarray(d, np.float32) - mid) * gain + np.float32(127.5), 0.0, 255.0)

    return f


def _mog2(background: np.ndarray, foreground: np.ndarray, params: CleanParams) -> np.ndarray:
    """MOG2 foreground of ``foreground`` against a model learnt from ``background`` alone."""
    sub = cv2.createBackgroundSubtractorMOG2(
        history=params.history,
        varThreshold=params.var_threshold,
        detectShadows=params.detect_shadows,
    )
    sub.apply(np.ascontiguousarray(background), learningRate=1)
    return sub.apply(np.ascontiguousarray(foreground), learningRate=0) == 255


def _squeeze(d: np.ndarray) -> np.ndarray:
    d = np.asarray(d, np.float32)
    return d[..., 0] if d.ndim == 3 else d


def fine_mask(
    clean_albedo: np.ndarray,
    clean_displacement: np.ndarray,
    raw_albedo: np.ndarray,
    raw_displacement: np.ndarray,
    coarse: np.ndarray,
    params: CleanParams | dict | None = None,
    coverage: np.ndarray | None = None,
) -> np.ndarray:
    """Identity-specific mask of the artefacts an artist removed from the neutral scan.

    MOG2 (Zivkovic 2006) with the clean neutral as background and the raw neutral as
    foreground, once on albedo (sRGB-encoded 0-255) and once on displacement (mapped to 0-255
    by :func:`displacement_levels`); the two masks are OR-ed, then: opening
    (``open_kernel``), closing (``close_kernel``), removal of components smaller than
    ``min_component_area``, dilation by ``dilation_px``, and restriction to ``coarse > 0``
    (and to ``coverage``).

    Parameters
    ----------
    clean_albedo, raw_albedo : (S, S, 3) float
    clean_displacement, raw_displacement : (S, S) or (S, S, 1) float
    coarse : (S, S) float
        Coarse mask of the tile.
    params : CleanParams or dict, optional
    coverage : (S, S) bool, optional
        Texels the raw neutral scan covered; others are never flagged (no evidence).

    Returns
    -------
    (S, S) bool
        True = artefact: replace by the clean neutral in every expression.
    """
    p = CleanParams.from_dict(params)
    cd, rd = _squeeze(clean_displacement), _squeeze(raw_displacement)
    shapes = {clean_albedo.shape[:2], raw_albedo.shape[:2], cd.shape, rd.shape, coarse.shape}
    if len(shapes) != 1:
        raise ValueError(f"fine_mask inputs differ in size: {sorted(shapes)}")
    region = np.asarray(coarse) > 0
    if coverage is not None:
        region = region & np.asarray(coverage, bool)
    out = np.zeros(region.shape, bool)
    rows, cols = np.flatnonzero(region.any(1)), np.flatnonzero(region.any(0))
    if rows.size == 0:
        return out
    # work on the bounding box of the region (plus a margin for the morphology): the texels
    # outside it can never be flagged, and MOG2 is the expensive part at 4096 px
    margin = max(p.open_kernel, p.close_kernel) + 2 * p.dilation_px + 2
    r0, r1 = max(rows[0] - margin, 0), min(rows[-1] + margin + 1, region.shape[0])
    c0, c1 = max(cols[0] - margin, 0), min(cols[-1] + margin + 1, region.shape[1])
    box = np.s_[r0:r1, c0:c1]
    mask = _mog2(_albedo_levels(clean_albedo[box]), _albedo_levels(raw_albedo[box]), p)
    levels = displacement_levels(cd, p.displacement_scale)
    mask |= _mog2(levels(cd[box]), levels(rd[box]), p)
    m = mask.astype(np.uint8)
    if p.open_kernel > 1:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _ellipse(p.open_kernel))
    if p.close_kernel > 1:
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _ellipse(p.close_kernel))
    if p.min_component_area > 1 and m.any():
        _, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        keep = stats[:, cv2.CC_STAT_AREA] >= p.min_component_area
        keep[0] = False
        m = keep[labels].astype(np.uint8)
    if p.dilation_px > 0:
        m = cv2.dilate(m, _ellipse(2 * p.dilation_px + 1))
    out[box] = (m > 0) & region[box]
    return out


def _laplace_system(region: np.ndarray):
    """Sparse 5-point Laplace system of the ``region`` texels (the unknowns) of one box.

    Returns the matrix (SPD: the region never touches the whole box), the unknowns' rows and
    columns, and per direction the known neighbour of each unknown (or None where the
    neighbour is also unknown or outside the box, which drops it: a free border).
    """
    ys, xs = np.nonzero(region)
    n = ys.size
    index = np.full(region.shape, -1, np.int64)
    index[ys, xs] = np.arange(n)
    rows, cols, known = [], [], []
    degree = np.zeros(n)
    for dy, dx in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        yy, xx = ys + dy, xs + dx
        ok = (yy >= 0) & (yy < region.shape[0]) & (xx >= 0) & (xx < region.shape[1])
        degree += ok
        j = np.where(
            ok, index[np.clip(yy, 0, region.shape[0] - 1), np.clip(xx, 0, region.shape[1] - 1)], -1
        )
        inner = ok & (j >= 0)
        rows.append(np.flatnonzero(inner))
        cols.append(j[inner])
        outer = np.flatnonzero(ok & (j < 0))
        known.append((outer, yy[outer], xx[outer]))
    r = np.concatenate([np.arange(n), *rows])
    c = np.concatenate([np.arange(n), *cols])
    v = np.concatenate([degree, -np.ones(r.size - n)])
    return sp.csc_matrix((v, (r, c)), shape=(n, n)), ys, xs, known


def inpaint_region(channels, region: np.ndarray, base=None):
    """Fill the ``region`` texels of each channel from the texels around, in place.

    The fill is the harmonic (membrane) interpolant: the solution of Laplace's equation on the
    region with the texels around it as the boundary values. It is smooth, exact for linear
    ramps, and never leaves the range of the boundary. OpenCV's ``cv2.inpaint`` serves 8-bit
    photographs; on float data its Navier-Stokes method leaves ripples of about a third of a
    feature's depth across a 5-texel strand, and its Telea method overshoots, so this fill is
    a sparse solve (scipy, one LU factorisation for every channel) on the bounding box of the
    region only: the cost follows the marked area, not the tile size.

    With ``base`` the fill is of the difference ``channel - base``, added back to ``base``: a
    repaired texel takes the base there plus the change the texels around it show.

    Parameters
    ----------
    channels : sequence of (S, S) float32 arrays
        Written in place at the ``region`` texels, unchanged elsewhere (bit for bit).
    region : (S, S) bool
    base : sequence of (S, S) arrays, optional
        One per channel.
    """
    region = np.asarray(region, bool)
    if not region.any():
        return
    rows, cols = np.flatnonzero(region.any(1)), np.flatnonzero(region.any(0))
    box = np.s_[max(rows[0] - 1, 0) : rows[-1] + 2, max(cols[0] - 1, 0) : cols[-1] + 2]
    inside = region[box]
    if inside.all():  # no texel around to fill from: leave the channels as they are
        return
    matrix, ys, xs, known = _laplace_system(inside)
    bases = [None if base is None else np.asarray(b[box], np.float64) for b in base or channels]
    rhs = np.zeros((ys.size, len(channels)))
    for k, channel in enumerate(channels):
        view = np.asarray(channel[box], np.float64)
        if bases[k] is not None:
            view = view - bases[k]
        for outer, yy, xx in known:
            rhs[outer, k] += view[yy, xx]
    solution = spla.splu(matrix).solve(rhs)
    for k, channel in enumerate(channels):
        value = solution[:, k] if bases[k] is None else solution[:, k] + bases[k][ys, xs]
        channel[box][ys, xs] = value.astype(channel.dtype)


def keep_weight(
    coarse: np.ndarray,
    fine: np.ndarray,
    coverage: np.ndarray | None,
    feather_px: float,
) -> np.ndarray:
    """Per-texel weight of the expression texture (1 - weight goes to the clean neutral).

    ``coarse * (1 - soft(fine)) * (1 - soft(~coverage))`` where ``soft`` is
    :func:`feather_outward`: replaced texels get exactly 0 and the blend ramps back over
    ``feather_px`` texels outside them. ``fine=None`` leaves the fine-mask factor out (the
    ``transfer`` fill of :func:`clean_textures` repairs those texels instead).

    Returns
    -------
    (S, S) float32 in [0, 1]
    """
    w = np.clip(np.asarray(coarse, np.float32), 0.0, 1.0)
    if fine is not None:
        w = w * (1.0 - feather_outward(np.asarray(fine, bool), feather_px))
    if coverage is not None:
        w *= 1.0 - feather_outward(~np.asarray(coverage, bool), feather_px)
    return w.astype(np.float32)


@dataclass(frozen=True)
class CleanMasks:
    """The masks one expression's textures are cleaned with (:func:`clean_textures`).

    Attributes
    ----------
    coarse : (S, S) float in [0, 1]
    fine : (S, S) bool
    coverage : (S, S) bool or None
        Texels the expression scan covered (None = all).
    """

    coarse: np.ndarray
    fine: np.ndarray
    coverage: np.ndarray | None = None


def clean_textures(
    expr_albedo: np.ndarray,
    expr_displacement: np.ndarray,
    clean_albedo: np.ndarray,
    clean_displacement: np.ndarray,
    masks: CleanMasks,
    feather_px: float = 2.0,
    *,
    weight: np.ndarray | None = None,
    fill: str = "transfer",
):
    """Clean one expression's textures with the identity's masks and clean neutral.

    Texels outside the coarse mask or outside ``coverage`` take the clean neutral values, the
    rest keep the expression's values, and the transition is the soft :func:`keep_weight` (no
    visible seam). Texels under the fine mask hold the neutral's artefacts; with
    ``fill="transfer"`` they take the clean neutral plus the expression's change to it,
    inpainted from the texels around (a fold that crosses a hair strand stays whole, and no
    artefact texel is read); with ``fill="neutral"`` they take the clean neutral as it is,
    with the soft blend around them.

    Parameters
    ----------
    expr_albedo, clean_albedo : (S, S, 3) float
    expr_displacement, clean_displacement : (S, S) or (S, S, 1) float
    masks : CleanMasks
        Coarse mask, fine mask and the scan's coverage.
    feather_px : float
    weight : (S, S) float32, optional
        :func:`keep_weight` of these masks (with ``fine=None`` for the ``transfer`` fill), when
        the caller has it already.
    fill : {"transfer", "neutral"}

    Returns
    -------
    albedo : (S, S, 3) float32
    displacement : (S, S) float32
    """
    if fill not in ("transfer", "neutral"):
        raise ValueError(f"clean_textures: fill must be 'transfer' or 'neutral', got {fill!r}")
    coarse, fine, coverage = masks.coarse, masks.fine, masks.coverage
    ed, cd = _squeeze(expr_displacement), _squeeze(clean_displacement)
    shapes = {expr_albedo.shape[:2], clean_albedo.shape[:2], ed.shape, cd.shape, coarse.shape}
    shapes.add(np.shape(fine))
    if coverage is not None:
        shapes.add(np.shape(coverage))
    if len(shapes) != 1:
        raise ValueError(f"clean_textures inputs differ in size: {sorted(shapes)}")
    ca = np.asarray(clean_albedo, np.float32)
    albedo = np.array(expr_albedo, np.float32)  # a copy, changed in place: bounded memory
    fine = np.asarray(fine, bool)
    if fill == "transfer" and fine.any():
        ed = np.array(ed, np.float32)
        if coverage is not None:  # no change where the scan saw nothing (the blend drops it)
            hole = ~np.asarray(coverage, bool)
            albedo[hole] = ca[hole]
            ed[hole] = cd[hole]
        planes = [albedo[..., c] for c in range(3)] + [ed]  # views: filled in place
        inpaint_region(planes, fine, base=[ca[..., c] for c in range(3)] + [cd])
    if weight is None:
        weight = keep_weight(coarse, fine if fill == "neutral" else None, coverage, feather_px)
    w = weight
    albedo -= ca
    albedo *= w[..., None]
    albedo += ca
    displacement = ed - cd
    displacement *= w
    displacement += cd
    return albedo, displacement
