"""Landmark-localisation metrics of the paper's evaluation (Sec. 5, App. "Eye-Region Metrics").

All functions are vectorised numpy and batched over images (leading axis ``N``).

* :func:`nme` -- mean point-to-point error normalised by the inter-ocular distance
  (:func:`inter_ocular`, outer eye corners, iBUG-68 indices 36 and 45), as on 300W.
* :func:`failure_rate` -- FR@10%: fraction of images whose NME is above the threshold.
* :func:`auc` -- area under the cumulative error distribution (CED) up to the threshold,
  normalised to [0, 1]. With ``F(t) = mean(errors <= t)`` sampled on
  ``t_j = j * threshold / steps`` (``j = 0..steps``)::

      AUC = trapezoid(F(t_j), t_j) / threshold

* :func:`eyelid_error` -- distance of every predicted eyelid point to the ground-truth polyline
  of the same lid (:func:`point_to_polyline`), averaged over lids and points, normalised by
  the face bounding-box diagonal (:func:`bbox_diagonal`).
* :func:`eye_opening_error` -- ``|aperture_pred - aperture_gt| / bbox_diag``, where the
  aperture (:func:`eye_aperture`) is the mean distance between matching upper and lower lid
  points; used where eyes are known to be closed (ground-truth aperture 0).

Inputs are validated: wrong shapes and non-finite coordinates raise :class:`ValueError`.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

__all__ = [
    "auc",
    "bbox_diagonal",
    "eye_aperture",
    "eye_opening_error",
    "eyelid_error",
    "failure_rate",
    "inter_ocular",
    "nme",
    "point_to_polyline",
]

#: iBUG-68 indices of the outer eye corners (0-based).
OUTER_EYE_CORNERS = (36, 45)


def _points(x, name: str, min_ndim: int = 2) -> np.ndarray:
    """Return ``x`` as a finite float array of shape ``(..., 2)``, else raise ValueError."""
    a = np.asarray(x, dtype=float)
    if a.ndim < min_ndim or a.shape[-1] != 2:
        raise ValueError(f"{name}: expected shape (..., 2) with >= {min_ndim} dims, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains non-finite values")
    return a


def _per_image(x, name: str, n: int, positive: bool = True) -> np.ndarray:
    """Return ``x`` as a finite (positive) float array of shape ``(n,)``, else raise."""
    a = np.asarray(x, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains non-finite values")
    if positive and np.any(a <= 0):
        raise ValueError(f"{name}: must be > 0")
    return a


def _errors(errors, threshold: float) -> np.ndarray:
    e = np.asarray(errors, dtype=float)
    if e.ndim != 1 or e.size == 0:
        raise ValueError(f"errors: expected a non-empty (N,) array, got shape {e.shape}")
    if np.any(np.isnan(e)) or np.any(e < 0):
        raise ValueError("errors: must be non-negative and not NaN (+inf counts as a failure)")
    if not (np.isfinite(threshold) and threshold > 0):
        raise ValueError(f"threshold must be finite and > 0, got {threshold}")
    return e


def inter_ocular(gt) -> np.ndarray:
    """Distance between the outer eye corners (iBUG-68 indices 36 and 45).

    Parameters
    ----------
    gt : array_like, shape (N, 68, 2)
        Ground-truth iBUG-68 landmarks.

    Returns
    -------
    ndarray, shape (N,)
    """
    g = _points(gt, "gt", 3)
    if g.ndim != 3 or g.shape[1] != 68:
        raise ValueError(f"gt: expected shape (N, 68, 2), got {g.shape}")
    i, j = OUTER_EYE_CORNERS
    return np.linalg.norm(g[:, i] - g[:, j], axis=-1)


def bbox_diagonal(gt_landmarks) -> np.ndarray:
    """Diagonal of the axis-aligned box spanning the ground-truth landmarks.

    Parameters
    ----------
    gt_landmarks : array_like, shape (N, 68, 2)
        (Any ``(N, K, 2)`` is accepted.)

    Returns
    -------
    ndarray, shape (N,)
    """
    g = _points(gt_landmarks, "gt_landmarks", 3)
    if g.ndim != 3:
        raise ValueError(f"gt_landmarks: expected shape (N, K, 2), got {g.shape}")
    return np.linalg.norm(g.max(axis=1) - g.min(axis=1), axis=-1)


def nme(pred, gt, norm=None) -> np.ndarray:
    """Normalised mean (point-to-point) error per image.

    Parameters
    ----------
    pred, gt : array_like, shape (N, K, 2)
        Predicted and ground-truth landmarks.
    norm : array_like, shape (N,), optional
        Normalisation per image. Defaults to :func:`inter_ocular` of ``gt``, which needs
        ``K == 68``; for other ``K`` it must be given.

    Returns
    -------
    ndarray, shape (N,)
        ``mean_k |pred[n, k] - gt[n, k]| / norm[n]``.

    Raises
    ------
    ValueError
        On shape mismatch, non-finite values, non-positive ``norm`` or missing ``norm``.
    """
    p = _points(pred, "pred", 3)
    g = _points(gt, "gt", 3)
    if p.ndim != 3 or p.shape != g.shape:
        raise ValueError(f"pred {p.shape} and gt {g.shape} must both be (N, K, 2)")
    if norm is None:
        if g.shape[1] != 68:
            raise ValueError(f"norm is required when K != 68 (K = {g.shape[1]})")
        d = inter_ocular(g)
        if np.any(d <= 0):
            raise ValueError("inter-ocular distance is zero for some image")
    else:
        d = _per_image(norm, "norm", g.shape[0])
    return np.linalg.norm(p - g, axis=-1).mean(axis=1) / d


def failure_rate(errors, threshold: float = 0.10) -> float:
    """Fraction of images whose error is above ``threshold`` (FR@10% by default).

    Parameters
    ----------
    errors : array_like, shape (N,)
        Per-image NME (non-negative; ``+inf`` allowed and counts as a failure).
    threshold : float

    Returns
    -------
    float
        ``mean(errors > threshold)``.
    """
    e = _errors(errors, threshold)
    return float(np.mean(e > threshold))


def auc(errors, threshold: float = 0.10, steps: int = 1000) -> float:
    """Area under the cumulative error distribution up to ``threshold``, in [0, 1].

    ``F(t) = mean(errors <= t)`` sampled at ``t_j = j * threshold / steps``, ``j = 0..steps``,
    integrated with the trapezoid rule and divided by ``threshold``.

    Parameters
    ----------
    errors : array_like, shape (N,)
    threshold : float
    steps : int
        Number of trapezoid intervals (>= 1).

    Returns
    -------
    float
    """
    e = _errors(errors, threshold)
    if int(steps) < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    t = np.linspace(0.0, threshold, int(steps) + 1)
    ced = np.mean(e[None, :] <= t[:, None], axis=1)
    area = np.sum(0.5 * (ced[1:] + ced[:-1]) * np.diff(t))
    return float(area / threshold)


def point_to_polyline(points, polyline) -> np.ndarray:
    """Distance of each point to a polyline (union of its segments).

    Parameters
    ----------
    points : array_like, shape (..., P, 2)
    polyline : array_like, shape (..., Q, 2)
        Vertices in order; ``Q >= 1`` (``Q == 1`` is a single point). Leading dimensions
        broadcast against those of ``points``.

    Returns
    -------
    ndarray, shape (..., P)
    """
    p = _points(points, "points")
    line = _points(polyline, "polyline")
    if line.shape[-2] == 1:
        line = np.concatenate([line, line], axis=-2)
    a = line[..., :-1, :][..., None, :, :]  # (..., 1, S, 2)
    ab = (line[..., 1:, :] - line[..., :-1, :])[..., None, :, :]
    ap = p[..., :, None, :] - a  # (..., P, S, 2)
    len2 = np.sum(ab * ab, axis=-1)
    safe = np.where(len2 > 0, len2, 1.0)
    t = np.clip(np.sum(ap * ab, axis=-1) / safe, 0.0, 1.0)
    t = np.where(len2 > 0, t, 0.0)
    d = np.linalg.norm(ap - t[..., None] * ab, axis=-1)
    return d.min(axis=-1)


def _lids(x, name: str) -> list[np.ndarray]:
    if isinstance(x, Mapping):
        arrs = [_points(v, f"{name}[{k!r}]", 3) for k, v in x.items()]
    else:
        a = _points(x, name, 4)
        if a.ndim != 4:
            raise ValueError(f"{name}: expected shape (N, L, P, 2), got {a.shape}")
        arrs = [a[:, i] for i in range(a.shape[1])]
    for a in arrs:
        if a.ndim != 3:
            raise ValueError(f"{name}: each lid must be (N, P, 2), got {a.shape}")
    return arrs


def eyelid_error(pred_lids, gt_lids, bbox_diag) -> np.ndarray:
    """Eyelid point-to-polyline error, normalised by the bounding-box diagonal.

    Every predicted eyelid point is measured against the ground-truth polyline of the same
    lid; distances are averaged over all predicted lid points (lids pooled) of an image.

    Parameters
    ----------
    pred_lids : array_like, shape (N, L, P, 2), or dict of L arrays (N, P_l, 2)
        Predicted eyelid points. A dict allows a different number of points per lid.
    gt_lids : array_like, shape (N, L, Q, 2), or dict of L arrays (N, Q_l, 2)
        Ground-truth eyelid polylines. Dicts are matched by key; otherwise lids are matched
        by position (a dict's insertion order against the array's ``L`` axis).
    bbox_diag : array_like, shape (N,)
        Normalisation, e.g. :func:`bbox_diagonal` of the ground-truth landmarks.

    Returns
    -------
    ndarray, shape (N,)
    """
    if isinstance(pred_lids, Mapping) and isinstance(gt_lids, Mapping):
        if set(pred_lids) != set(gt_lids):
            raise ValueError(f"lid keys differ: {sorted(pred_lids)} vs {sorted(gt_lids)}")
        gt_lids = {k: gt_lids[k] for k in pred_lids}
    pred = _lids(pred_lids, "pred_lids")
    gt = _lids(gt_lids, "gt_lids")
    if len(pred) != len(gt) or not pred:
        raise ValueError(f"pred has {len(pred)} lids, gt has {len(gt)}")
    n = gt[0].shape[0]
    if any(a.shape[0] != n for a in pred + gt):
        raise ValueError("pred_lids and gt_lids must have the same N")
    diag = _per_image(bbox_diag, "bbox_diag", n)
    d = np.concatenate([point_to_polyline(p, g) for p, g in zip(pred, gt, strict=True)], axis=1)
    return d.mean(axis=1) / diag


def eye_aperture(upper, lower) -> np.ndarray:
    """Eye aperture: mean distance between matching upper and lower lid points.

    Parameters
    ----------
    upper, lower : array_like, shape (..., P, 2)
        Upper and lower lid points, point ``i`` of one facing point ``i`` of the other.

    Returns
    -------
    ndarray, shape (...,)
    """
    u = _points(upper, "upper")
    lo = _points(lower, "lower")
    if u.shape != lo.shape:
        raise ValueError(f"upper {u.shape} and lower {lo.shape} must match")
    return np.linalg.norm(u - lo, axis=-1).mean(axis=-1)


def eye_opening_error(pred_upper, pred_lower, gt_upper, gt_lower, bbox_diag) -> np.ndarray:
    """Eye-opening error ``|aperture_pred - aperture_gt| / bbox_diag``.

    Parameters
    ----------
    pred_upper, pred_lower : array_like, shape (N, ..., P, 2)
        Predicted lids, e.g. ``(N, P, 2)`` for one eye or ``(N, E, P, 2)`` for E eyes.
    gt_upper, gt_lower : array_like, shape (N, ..., Q, 2)
        Ground-truth lids, same leading shape as the prediction (``Q`` may differ from
        ``P``). For a closed eye upper and lower coincide (aperture 0).
    bbox_diag : array_like, shape (N,)

    Returns
    -------
    ndarray, shape (N,)
        Per-eye absolute aperture differences, averaged over any eye axes, divided by
        ``bbox_diag``.
    """
    ap = eye_aperture(pred_upper, pred_lower)
    ag = eye_aperture(gt_upper, gt_lower)
    if ap.ndim < 1 or ap.shape != ag.shape:
        raise ValueError(f"pred apertures {ap.shape} and gt apertures {ag.shape} must match")
    diag = _per_image(bbox_diag, "bbox_diag", ap.shape[0])
    diff = np.abs(ap - ag).reshape(ap.shape[0], -1).mean(axis=1)
    return diff / diag
