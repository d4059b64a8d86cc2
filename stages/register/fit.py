"""Model fit (pose + linear coefficients) and non-rigid per-vertex refinement.

Both work in the model frame against a :class:`~stages.register.geometry.SurfaceQuery` of the
scan in its own frame: model points are mapped into the scan frame to query, and the answers
(closest points, normals) mapped back with the inverse similarity.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.optimize import lsq_linear

from stages.mesh.topology import uniform_laplacian

from .bake import sample_bilinear
from .geometry import SurfaceQuery, vertex_normals
from .rigid import Similarity

__all__ = [
    "AtlasMesh",
    "Correspondences",
    "FitSchedule",
    "RefineSettings",
    "LinearModel",
    "correspondences",
    "fit_model",
    "measured_vertices",
    "refine",
    "solve_bounded",
    "solve_step",
]


@dataclass
class LinearModel:
    """``x(c) = base + sum_k c_k basis_k`` over the model topology.

    Attributes
    ----------
    base : (V, 3) float64
    basis : (K, V, 3) float64
    reg : (K,) float64
        Tikhonov weight per coefficient, per correspondence (scaled by their number).
    lower, upper : (K,) float64 or None
        Box bounds of the coefficients (``-inf`` / ``inf`` where free); None: unbounded.
    """

    base: np.ndarray
    basis: np.ndarray
    reg: np.ndarray
    lower: np.ndarray | None = None
    upper: np.ndarray | None = None

    def vertices(self, c: np.ndarray) -> np.ndarray:
        if len(c) == 0:
            return self.base.copy()
        return self.base + np.tensordot(c, self.basis, axes=(0, 0))


@dataclass
class Correspondences:
    """Closest scan points of model vertices, in the model frame.

    Attributes
    ----------
    index : (n,) int64 model vertex of every pair
    point : (n, 3) closest scan surface point
    normal : (n, 3) scan normal there (oriented like the model normal)
    distance : (n,) model units
    """

    index: np.ndarray
    point: np.ndarray
    normal: np.ndarray
    distance: np.ndarray


def correspondences(
    vertices: np.ndarray,
    normals: np.ndarray,
    candidates: np.ndarray,
    surface: SurfaceQuery,
    pose: Similarity,
    max_distance: float,
    keep: float = 1.0,
    min_normal_dot: float = 0.5,
    return_all: bool = False,
):
    """Model-vertex -> closest-scan-point pairs, rejecting bad ones.

    A pair is rejected when the closest point lies on the scan boundary (the vertex is not
    covered), is farther than ``max_distance`` (model units), when the normals disagree
    (dot below ``min_normal_dot``), or when it is among the worst ``1 - keep`` by distance.

    Parameters
    ----------
    vertices, normals : (V, 3) model frame
    candidates : (n,) int vertex indices to match
    surface : SurfaceQuery in the scan frame
    pose : model -> scan Similarity
    return_all : bool
        Also return the full query result for ``candidates`` and the validity mask.
    """
    q = surface.query(pose.apply(vertices[candidates]))
    point = pose.inverse_apply(q["point"])
    normal = q["normal"] @ pose.R  # rotate back: R^T n for every row
    distance = q["distance"] / pose.scale
    dots = np.einsum("ij,ij->i", normal, normals[candidates])
    ok = ~q["on_boundary"] & (distance <= max_distance) & (dots >= min_normal_dot)
    if keep < 1.0 and ok.sum() > 16:
        limit = np.quantile(distance[ok], keep)
        ok &= distance <= limit
    c = Correspondences(candidates[ok], point[ok], normal[ok], distance[ok])
    if return_all:
        return c, {"point": point, "normal": normal, "distance": distance, "valid": ok}
    return c


class AtlasMesh(NamedTuple):
    """A triangle mesh with its uv atlas (a :class:`~stages.register.scan.Scan` is one too)."""

    vertices: np.ndarray  # (N, 3) float
    tris: np.ndarray  # (K, 3) int
    uvs: np.ndarray  # (T, 2) float
    uv_tris: np.ndarray  # (K, 3) int, row-aligned with tris


def measured_vertices(
    mesh: AtlasMesh,
    normals: np.ndarray,
    displacement: np.ndarray,
    scale: float,
    *,
    sigma: float = 0.0,
    ignore: np.ndarray | None = None,
    fill_sigma: float = 3.0,
) -> np.ndarray:
    """Scan vertices moved along their normals by the scan's own displacement map.

    A scanner extracts its displacement map relative to its mesh, so mesh plus map is the
    measured surface: the map holds the relief finer than the mesh and undoes the mesh's own
    reconstruction error (smooth sensor noise). Sampled at the vertices, the map gives the
    measured surface at the mesh's resolution, which a model fit can follow without fitting
    the noise.

    Parameters
    ----------
    mesh : AtlasMesh or Scan
        ``vertices`` (scan frame), ``tris``, and the scan's atlas ``uvs``, ``uv_tris``.
    normals : (N, 3) float
        Unit vertex normals, oriented outwards (the map's + direction).
    displacement : (H, W) float
        The scan's displacement map, model units along the normal.
    scale : float
        Scan units per model unit (the model -> scan similarity's scale).
    sigma : float
        Gaussian blur of the map before sampling (texels; 0: none).
    ignore : (H', W') float in [0, 1], optional
        Texels whose heights are not the skin's (an artist's edit layer: hair, speckle),
        resized to the map: they take the weighted mean of the texels around them.
    fill_sigma : float
        Gaussian radius (texels) of that mean.

    Returns
    -------
    (N, 3) float64, scan frame. A vertex on several atlas islands (a seam) takes the mean of
    its corners' samples.
    """
    import cv2  # heavy: OpenCV, only for a fit on the measured surface

    vertices, tris, uvs, uv_tris = mesh.vertices, mesh.tris, mesh.uvs, mesh.uv_tris
    img = np.asarray(displacement, dtype=np.float32)
    if ignore is not None:  # ignored texels take the weighted mean of their surroundings
        ign = np.asarray(ignore, np.float32)
        if ign.shape != img.shape[:2]:
            ign = cv2.resize(ign, img.shape[1::-1], interpolation=cv2.INTER_LINEAR)
        w = np.clip(1.0 - ign, 0.0, 1.0)
        num = cv2.GaussianBlur(img * w, (0, 0), float(fill_sigma))
        den = cv2.GaussianBlur(w, (0, 0), float(fill_sigma))
        fill = np.where(den > 1e-3, num / np.maximum(den, 1e-3), img)
        img = w * img + (1.0 - w) * fill
    if sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), float(sigma))
    corner = sample_bilinear(img, uvs[uv_tris].reshape(-1, 2)).astype(np.float64)
    flat = np.asarray(tris).reshape(-1)
    n = len(vertices)
    total = np.bincount(flat, corner, minlength=n)
    count = np.bincount(flat, minlength=n)
    height = np.divide(total, count, out=np.zeros(n), where=count > 0)
    return np.asarray(vertices, np.float64) + (scale * height)[:, None] * normals


def _rotation(omega: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation matrix of the rotation vector ``omega`` (3,)."""
    theta = float(np.linalg.norm(omega))
    if theta < 1e-15:
        return np.eye(3)
    k = omega / theta
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * K @ K


def solve_bounded(N: np.ndarray, g: np.ndarray, lower=None, upper=None) -> np.ndarray:
    """Minimiser of ``x^T N x - 2 g^T x`` (N symmetric positive semi-definite), within bounds.

    Unbounded: the normal equations. Bounded: the equivalent least-squares problem
    ``|W x - W^-T g|^2`` with ``N = W^T W`` (from an eigendecomposition, eigenvalues clipped at
    a tiny positive floor) solved by bounded-variable least squares.

    Parameters
    ----------
    N : (P, P) float64
    g : (P,) float64
    lower, upper : (P,) float64 or None
        Bounds (``-inf`` / ``inf`` where free).

    Returns
    -------
    (P,) float64
    """
    x = np.linalg.solve(N, g)
    if lower is None and upper is None:
        return x
    lo = np.full(len(g), -np.inf) if lower is None else lower
    hi = np.full(len(g), np.inf) if upper is None else upper
    if np.all((x >= lo) & (x <= hi)):  # no bound is active
        return x
    lam, Q = np.linalg.eigh(N)
    lam = np.maximum(lam, 1e-12 * max(float(lam.max()), 1e-300))
    W = np.sqrt(lam)[:, None] * Q.T
    rhs = (Q.T @ g) / np.sqrt(lam)
    # bvls may land a rounding error outside a bound
    return np.clip(lsq_linear(W, rhs, bounds=(lo, hi), method="bvls").x, lo, hi)


def _point_rows(mc, B, q, base, w: float, with_scale: bool):
    """Point-to-point rows of :func:`solve_step`, three per pair (one per coordinate axis).

    Returns
    -------
    rows : list of three (n, K + 7) arrays
    rhs : list of three (n,) arrays
    """
    K = B.shape[0]
    cols = K + 7
    zero = np.zeros(len(mc))
    skew = [  # omega x mc, per axis: coefficients of (omega_x, omega_y, omega_z)
        np.stack([zero, mc[:, 2], -mc[:, 1]], 1),
        np.stack([-mc[:, 2], zero, mc[:, 0]], 1),
        np.stack([mc[:, 1], -mc[:, 0], zero], 1),
    ]
    rows, rhs = [], []
    for a in range(3):  # three coordinate axes
        A_ = np.zeros((len(mc), cols))
        A_[:, :K] = B[:, :, a].T
        A_[:, K] = mc[:, a] if with_scale else 0.0
        A_[:, K + 1 : K + 4] = skew[a]
        A_[:, K + 4 + a] = 1.0
        rows.append(w * A_)
        rhs.append(w * (q[:, a] - base[:, a]))
    return rows, rhs


def _step_solution(model: LinearModel, N, g, n_pairs: int, with_scale: bool) -> np.ndarray:
    """The regularised, bounded solution of :func:`solve_step`'s normal equations."""
    K = model.basis.shape[0]
    cols = K + 7
    reg = np.zeros(cols)
    reg[:K] = np.maximum(model.reg, 1e-9) * n_pairs  # the floor keeps N regular
    reg[K:] = 1e-9 * n_pairs
    if not with_scale:
        reg[K] = 1.0
    lower = upper = None
    if model.lower is not None or model.upper is not None:
        free = np.full(cols - K, np.inf)
        lower = np.concatenate([np.full(K, -np.inf) if model.lower is None else model.lower, -free])
        upper = np.concatenate([np.full(K, np.inf) if model.upper is None else model.upper, free])
    return solve_bounded(N + np.diag(reg), g, lower, upper)


def solve_step(
    model: LinearModel,
    current: np.ndarray,
    corr: Correspondences,
    point_weight: float = 0.1,
    with_scale: bool = True,
    landmarks: tuple | None = None,
):
    """One linearised least-squares step for coefficients and a model-frame similarity.

    Minimises ``sum (n . (S(x(c)) - q))^2 + w_pt |S(x(c)) - q|^2 + n_pairs * sum reg_k c_k^2``
    with ``S(x) = x + delta (x - mu) + omega x (x - mu) + tau`` linearised at ``current``,
    the coefficients within the model's bounds (when it has them).

    Parameters
    ----------
    model : LinearModel
    current : (V, 3) current model vertices (x at the current coefficients)
    corr : Correspondences
    landmarks : (index (L,), points (L, 3) model frame, weight) or None
        Extra point-to-point rows for landmark vertices, each with ``weight`` times the weight
        of a surface pair.

    Returns
    -------
    c : (K,) new coefficients
    S : Similarity, the model-frame increment (to compose after the pose)
    """
    idx = corr.index
    n = corr.normal
    q = corr.point
    m = current[idx]
    mu = m.mean(axis=0)
    mc = m - mu
    K = model.basis.shape[0]
    B = model.basis[:, idx, :]  # (K, n, 3)
    base = model.base[idx]
    cols = K + 7
    # point-to-plane rows
    Ap = np.empty((len(idx), cols))
    Ap[:, :K] = np.einsum("knj,nj->nk", B, n)
    Ap[:, K] = np.einsum("nj,nj->n", mc, n) if with_scale else 0.0
    Ap[:, K + 1 : K + 4] = np.cross(mc, n)
    Ap[:, K + 4 : K + 7] = n
    bp = np.einsum("nj,nj->n", n, q - base)
    rows = []
    rhs = []
    if point_weight > 0:  # point-to-point rows (3 per pair)
        more = _point_rows(mc, B, q, base, np.sqrt(point_weight), with_scale)
        rows += more[0]
        rhs += more[1]
    if landmarks is not None:
        li, lq, lw = landmarks
        more = _point_rows(
            current[li] - mu, model.basis[:, li, :], lq, model.base[li], np.sqrt(lw), with_scale
        )
        rows += more[0]
        rhs += more[1]
    A = np.concatenate([Ap, *rows])
    b = np.concatenate([bp, *rhs])
    x = _step_solution(model, A.T @ A, A.T @ b, len(idx), with_scale)
    c = x[:K]
    delta = float(x[K]) if with_scale else 0.0
    R = _rotation(x[K + 1 : K + 4])
    s = 1.0 + delta
    # S(y) = s R (y - mu) + mu + tau
    S = Similarity(s, R, mu + x[K + 4 : K + 7] - s * R @ mu)
    return c, S


@dataclass(frozen=True)
class FitSchedule:
    """The settings of one :func:`fit_model` phase.

    Attributes
    ----------
    iterations : int
    max_distance, min_distance : float
        The rejection distance shrinks geometrically from ``max_distance`` to ``min_distance``
        over the first half of the iterations (model units).
    keep : float
        Share of the pairs kept, nearest first.
    point_weight : float
        Weight of the point-to-point rows (:func:`solve_step`).
    with_scale : bool
        Solve the similarity's scale as well.
    tol : float
        After the first half, stop once the RMS motion of the fitted surface in one step is
        below it (model units).
    landmark_weight : float
        Total weight of the landmark rows, relative to that of the surface pairs.
    label : str
        The phase's name in the progress lines.
    """

    iterations: int
    max_distance: float
    min_distance: float
    keep: float = 0.9
    point_weight: float = 0.1
    with_scale: bool = True
    tol: float = 0.0
    landmark_weight: float = 0.02
    label: str = "fit"


def fit_model(
    model: LinearModel,
    tris: np.ndarray,
    candidates: np.ndarray,
    surface: SurfaceQuery,
    pose: Similarity,
    coeffs: np.ndarray,
    schedule: FitSchedule,
    *,
    landmarks: tuple | None = None,
    progress=None,
):
    """Alternate closest-point matching and :func:`solve_step`.

    ``landmarks`` = (vertex indices (L,), points (L, 3) in the scan frame) adds point-to-point
    rows whose total weight is ``schedule.landmark_weight`` times that of the surface pairs:
    they keep large expressions (an open jaw) out of local minima of the closest-point pairing.

    The rejection distance shrinks geometrically from ``schedule.max_distance`` to
    ``schedule.min_distance`` over the first half of the iterations (model units); after that
    the loop stops early once the RMS motion of the fitted surface in one step falls below
    ``schedule.tol`` (model units). The coefficients stay within the bounds of ``model`` (when
    it has them).

    Returns
    -------
    coeffs : (K,)
    pose : Similarity (model -> scan)
    info : dict with ``iterations``, ``median`` and ``pairs`` of the last iteration
    """
    f = schedule
    iterations = f.iterations
    c = np.asarray(coeffs, dtype=np.float64).copy()
    info = {"iterations": 0}
    ramp = max(1, (iterations + 1) // 2)  # shrink the threshold over the first half
    thresholds = np.concatenate(
        [np.geomspace(f.max_distance, f.min_distance, ramp), np.full(iterations, f.min_distance)]
    )
    for it in range(iterations):  # fit iterations
        x = model.vertices(c)
        normals = vertex_normals(x, tris)
        corr = correspondences(x, normals, candidates, surface, pose, thresholds[it], keep=f.keep)
        if len(corr.index) < 16:
            break
        lm = None
        if landmarks is not None and f.landmark_weight > 0:
            li, lp = landmarks
            lm = (li, pose.inverse_apply(lp), f.landmark_weight * len(corr.index) / len(li))
        c, S = solve_step(
            model, x, corr, point_weight=f.point_weight, with_scale=f.with_scale, landmarks=lm
        )
        pose = pose.compose(S)
        # how far the fitted surface moved (model frame): coefficient and pose change together
        new_x = S.apply(model.vertices(c)[candidates])
        step = float(np.sqrt(np.mean(((new_x - x[candidates]) ** 2).sum(axis=1))))
        info = {
            "iterations": it + 1,
            "median": float(np.median(corr.distance)),
            "pairs": int(len(corr.index)),
            "step": step,
        }
        if progress is not None:
            progress(
                f"  {f.label} {it + 1}/{iterations}: {len(corr.index)} pairs, median distance "
                f"{info['median']:.4f}, step {step:.2e}, scale {pose.scale:.5g}"
            )
        if it >= ramp and step < f.tol:
            break
    return c, pose, info


@dataclass(frozen=True)
class RefineSettings:
    """The settings of :func:`refine`.

    Attributes
    ----------
    max_distance : float
        Rejection distance of the pairs, model units.
    iterations : int
    smoothness : float
        ``alpha``, the weight of the Laplacian term.
    damping : float
        ``beta``, the weight of the offsets' norm.
    """

    max_distance: float
    iterations: int = 3
    smoothness: float = 10.0
    damping: float = 1e-4


def refine(
    vertices: np.ndarray,
    tris: np.ndarray,
    edges: np.ndarray,
    active: np.ndarray,
    surface: SurfaceQuery,
    pose: Similarity,
    settings: RefineSettings,
    *,
    progress=None,
):
    """Per-vertex offsets beyond the model span.

    Solves ``min sum_i w_i |x_i + d_i - t_i|^2 + alpha |L d|^2 + beta |d|^2`` for the offsets
    ``d`` of the ``active`` vertices, where ``t_i`` is the projection of the current vertex onto
    the tangent plane of its closest scan point (point-to-plane), ``w_i`` is 1 for a valid
    correspondence and 0 otherwise, and ``L`` is the uniform Laplacian of the active
    sub-mesh. One sparse LU factorisation per iteration serves the three coordinates.

    Parameters
    ----------
    vertices : (V, 3) model fit (model frame)
    tris : (T, 3) model triangles (for normals)
    edges : (E, 2) model edges
    active : (V,) bool vertices that may move
    surface, pose : the scan and the model -> scan similarity
    settings : RefineSettings
        Iterations, rejection distance, ``alpha`` and ``beta``.

    Returns
    -------
    refined : (V, 3)
    """
    iterations, max_distance = settings.iterations, settings.max_distance
    smoothness, damping = settings.smoothness, settings.damping
    idx = np.flatnonzero(active)
    n_a = len(idx)
    local = np.full(len(vertices), -1)
    local[idx] = np.arange(n_a)
    e = edges[(local[edges[:, 0]] >= 0) & (local[edges[:, 1]] >= 0)]
    L = uniform_laplacian(local[e], n_a)
    reg = (smoothness * (L.T @ L) + damping * sp.eye(n_a)).tocsc()
    x0 = vertices[idx]
    d = np.zeros((n_a, 3))
    out = vertices.copy()
    for it in range(iterations):  # refinement iterations
        out[idx] = x0 + d
        normals = vertex_normals(out, tris)
        corr = correspondences(out, normals, idx, surface, pose, max_distance, keep=0.98)
        j = local[corr.index]
        xi = out[corr.index]
        target = xi + corr.normal * np.einsum("ij,ij->i", corr.point - xi, corr.normal)[:, None]
        w = np.zeros(n_a)
        w[j] = 1.0
        rhs = np.zeros((n_a, 3))
        rhs[j] = target - x0[j]
        lu = spla.splu((reg + sp.diags(w)).tocsc())
        d = lu.solve(rhs)
        if progress is not None:
            progress(
                f"  refine {it + 1}/{iterations}: {len(j)} pairs, median distance "
                f"{np.median(corr.distance):.4f}, max offset {np.linalg.norm(d, axis=1).max():.4f}"
            )
    out[idx] = x0 + d
    return out
