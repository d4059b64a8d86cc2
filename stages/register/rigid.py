"""Rigid alignment with scale: Umeyama, principal-axes coarse search and trimmed ICP.

A :class:`Similarity` maps model-frame points to scan-frame points, ``scan = s R x + t``
(the convention of the scan simulator's ``transform.json``).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Similarity",
    "coarse_alignment",
    "rotation_angle_deg",
    "trimmed_icp",
    "umeyama",
]


@dataclass
class Similarity:
    """``y = scale * R @ x + t``.

    Attributes
    ----------
    scale : float
    R : (3, 3) float64, a rotation
    t : (3,) float64
    """

    scale: float
    R: np.ndarray
    t: np.ndarray

    @classmethod
    def identity(cls) -> Similarity:
        return cls(1.0, np.eye(3), np.zeros(3))

    @classmethod
    def from_dict(cls, d: dict) -> Similarity:
        return cls(float(d["scale"]), np.asarray(d["R"], float), np.asarray(d["t"], float))

    def apply(self, x: np.ndarray) -> np.ndarray:
        """(N, 3) -> (N, 3)."""
        return self.scale * np.asarray(x) @ self.R.T + self.t

    def inverse_apply(self, y: np.ndarray) -> np.ndarray:
        """(N, 3) -> (N, 3), the inverse map."""
        return ((np.asarray(y) - self.t) / self.scale) @ self.R

    def inverse(self) -> Similarity:
        Rt = self.R.T
        return Similarity(1.0 / self.scale, Rt, -(Rt @ self.t) / self.scale)

    def compose(self, inner: Similarity) -> Similarity:
        """``self(inner(x))``."""
        return Similarity(
            self.scale * inner.scale, self.R @ inner.R, self.scale * self.R @ inner.t + self.t
        )

    def as_dict(self) -> dict:
        return {"scale": float(self.scale), "R": self.R.tolist(), "t": self.t.tolist()}


def rotation_angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Angle of the rotation ``Ra Rb^T`` in degrees."""
    c = (np.trace(Ra @ Rb.T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def umeyama(src: np.ndarray, dst: np.ndarray, weights=None, with_scale: bool = True):
    """Least-squares similarity ``dst ~ s R src + t`` (Umeyama 1991), optionally weighted.

    Parameters
    ----------
    src, dst : (N, 3) float
    weights : (N,) float, optional
    with_scale : bool

    Returns
    -------
    Similarity
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    mu_s = w @ src
    mu_d = w @ dst
    xs = src - mu_s
    xd = dst - mu_d
    cov = (xd * w[:, None]).T @ xs
    U, S, Vt = np.linalg.svd(cov)
    D = np.ones(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2] = -1.0
    R = (U * D) @ Vt
    var_s = float(w @ (xs * xs).sum(axis=1))
    s = float((S * D).sum() / var_s) if with_scale else 1.0
    t = mu_d - s * R @ mu_s
    return Similarity(s, R, t)


def _trim(d: np.ndarray, keep: float, threshold: float | None) -> np.ndarray:
    """Mask of the ``keep`` fraction of smallest distances, also below ``threshold``."""
    limit = np.quantile(d, keep)
    m = d <= limit
    if threshold is not None:
        m &= d <= threshold
    return m


def trimmed_icp(
    src: np.ndarray,
    dst_tree,
    dst: np.ndarray,
    init: Similarity,
    iterations: int = 30,
    keep: float = 0.8,
    threshold: float | None = None,
    with_scale: bool = True,
    tol: float = 1e-7,
):
    """Trimmed point-to-point ICP with scale: ``dst ~ T(src)``.

    Each iteration matches every transformed source point to its nearest destination point,
    keeps the ``keep`` fraction of closest pairs (and pairs within ``threshold``, in
    destination units) and re-solves the similarity by Umeyama.

    Parameters
    ----------
    src : (N, 3) float
    dst_tree : cKDTree over ``dst``
    dst : (M, 3) float
    init : Similarity
    iterations, keep, threshold, with_scale, tol

    Returns
    -------
    T : Similarity
    score : float
        Trimmed mean nearest-neighbour distance at the end, destination units.
    """
    T = init
    prev = np.inf
    score = np.inf
    for _ in range(iterations):  # ICP iterations
        y = T.apply(src)
        d, j = dst_tree.query(y, workers=-1)
        m = _trim(d, keep, threshold)
        if m.sum() < 8:
            m = _trim(d, keep, None)
        score = float(d[m].mean())
        T = umeyama(src[m], dst[j[m]], with_scale=with_scale)
        if abs(prev - score) <= tol * max(score, 1e-30):
            break
        prev = score
    return T, score


def _principal_frame(x: np.ndarray):
    mu = x.mean(axis=0)
    cov = np.cov((x - mu).T)
    w, V = np.linalg.eigh(cov)
    order = np.argsort(w)[::-1]
    return mu, V[:, order], w[order]


def proper_axis_maps() -> list[np.ndarray]:
    """The 24 rotations mapping coordinate axes onto signed coordinate axes."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            P = np.zeros((3, 3))
            P[np.arange(3), perm] = signs
            if np.linalg.det(P) > 0:
                out.append(P)
    return out


def coarse_alignment(
    scan_points: np.ndarray,
    model_reference: np.ndarray,
    model_surface: np.ndarray,
    rng: np.random.Generator,
    n_samples: int = 3000,
    iterations: int = 12,
) -> tuple[Similarity, list[float]]:
    """Model-to-scan similarity without landmarks.

    Principal axes of the scan points and of ``model_reference`` (the model part a scan is
    expected to cover) give 24 axis-aligned candidate rotations and an initial scale (ratio of
    RMS spreads); each candidate is refined by a short trimmed ICP of scan samples onto the
    complete model surface, and the one with the lowest trimmed distance wins.

    Parameters
    ----------
    scan_points : (N, 3) float, scan frame
    model_reference : (R, 3) float, model frame
    model_surface : (S, 3) float, model frame (dense samples of the whole skin surface)
    rng : Generator
    n_samples, iterations : int

    Returns
    -------
    model_to_scan : Similarity
    scores : list of float (scan units), one per candidate
    """
    pick = rng.choice(len(scan_points), size=min(n_samples, len(scan_points)), replace=False)
    scan_s = scan_points[pick]
    mu_s, Vs, ws = _principal_frame(scan_s)
    mu_m, Vm, wm = _principal_frame(model_reference)
    s0 = float(np.sqrt(wm.sum() / ws.sum()))  # scan -> model scale
    from scipy.spatial import cKDTree  # heavy: scipy, only when no landmarks give the pose

    tree = cKDTree(model_surface)
    best, best_score, scores = None, np.inf, []
    for P in proper_axis_maps():  # 24 candidates
        R = Vm @ P @ Vs.T  # scan axes onto model axes
        if np.linalg.det(R) < 0:
            R = Vm @ (P * np.array([1.0, 1.0, -1.0])) @ Vs.T
        init = Similarity(s0, R, mu_m - s0 * R @ mu_s)  # scan -> model
        T, score = trimmed_icp(scan_s, tree, model_surface, init, iterations=iterations, keep=0.7)
        score = score / T.scale  # in scan units: a shrunken scan gains nothing
        scores.append(score)
        if score < best_score:
            best, best_score = T, score
    return best.inverse(), scores
