"""Model fit (pose + linear coefficients) and non-rigid per-vertex refinement.

Both work in the model frame against a :class:`~stages.register.geometry.SurfaceQuery` of the
scan in its own frame: model points are mapped into the scan frame to query, and the answers
(closest points, normals) mapped back with the inverse similarity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .geometry import SurfaceQuery, uniform_laplacian, vertex_normals
from .rigid import Similarity

__all__ = ["Correspondences", "LinearModel", "correspondences", "fit_model", "refine"]


@dataclass
class LinearModel:
    """``x(c) = base + sum_k c_k basis_k`` over the model topology.

    Attributes
    ----------
    base : (V, 3) float64
    basis : (K, V, 3) float64
    reg : (K,) float64
        Tikhonov weight per coefficient, per correspondence (scaled by their number).
    """

    base: np.ndarray
    basis: np.ndarray
    reg: np.ndarray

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


def _rotation(omega: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation matrix of the rotation vector ``omega`` (3,)."""
    theta = float(np.linalg.norm(omega))
    if theta < 1e-15:
        return np.eye(3)
    k = omega / theta
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * K @ K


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
    with ``S(x) = x + delta (x - mu) + omega x (x - mu) + tau`` linearised at ``current``.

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

    def point_rows(mc_, B_, q_, base_, w):
        zero = np.zeros(len(mc_))
        skew = [  # omega x mc, per axis: coefficients of (omega_x, omega_y, omega_z)
            np.stack([zero, mc_[:, 2], -mc_[:, 1]], 1),
            np.stack([-mc_[:, 2], zero, mc_[:, 0]], 1),
            np.stack([mc_[:, 1], -mc_[:, 0], zero], 1),
        ]
        for a in range(3):  # three coordinate axes
            A_ = np.zeros((len(mc_), cols))
            A_[:, :K] = B_[:, :, a].T
            A_[:, K] = mc_[:, a] if with_scale else 0.0
            A_[:, K + 1 : K + 4] = skew[a]
            A_[:, K + 4 + a] = 1.0
            rows.append(w * A_)
            rhs.append(w * (q_[:, a] - base_[:, a]))

    if point_weight > 0:  # point-to-point rows (3 per pair)
        point_rows(mc, B, q, base, np.sqrt(point_weight))
    if landmarks is not None:
        li, lq, lw = landmarks
        point_rows(current[li] - mu, model.basis[:, li, :], lq, model.base[li], np.sqrt(lw))
    A = np.concatenate([Ap, *rows])
    b = np.concatenate([bp, *rhs])
    N = A.T @ A
    g = A.T @ b
    reg = np.zeros(cols)
    reg[:K] = model.reg * len(idx)
    reg[K:] = 1e-9 * len(idx)
    if not with_scale:
        reg[K] = 1.0
    x = np.linalg.solve(N + np.diag(reg), g)
    c = x[:K]
    delta = float(x[K]) if with_scale else 0.0
    R = _rotation(x[K + 1 : K + 4])
    s = 1.0 + delta
    # S(y) = s R (y - mu) + mu + tau
    S = Similarity(s, R, mu + x[K + 4 : K + 7] - s * R @ mu)
    return c, S


def fit_model(
    model: LinearModel,
    tris: np.ndarray,
    candidates: np.ndarray,
    surface: SurfaceQuery,
    pose: Similarity,
    coeffs: np.ndarray,
    *,
    iterations: int,
    max_distance: float,
    min_distance: float,
    keep: float = 0.9,
    point_weight: float = 0.1,
    with_scale: bool = True,
    tol: float = 0.0,
    landmarks: tuple | None = None,
    landmark_weight: float = 0.02,
    progress=None,
    label: str = "fit",
):
    """Alternate closest-point matching and :func:`solve_step`.

    ``landmarks`` = (vertex indices (L,), points (L, 3) in the scan frame) adds point-to-point
    rows whose total weight is ``landmark_weight`` times that of the surface pairs: they keep
    large expressions (an open jaw) out of local minima of the closest-point pairing.

    The rejection distance shrinks geometrically from ``max_distance`` to ``min_distance``
    over the first half of the iterations (model units); after that the loop stops early once
    the RMS motion of the fitted surface in one step falls below ``tol`` (model units).

    Returns
    -------
    coeffs : (K,)
    pose : Similarity (model -> scan)
    info : dict with ``iterations``, ``median`` and ``pairs`` of the last iteration
    """
    c = np.asarray(coeffs, dtype=np.float64).copy()
    info = {"iterations": 0}
    ramp = max(1, (iterations + 1) // 2)  # shrink the threshold over the first half
    thresholds = np.concatenate(
        [np.geomspace(max_distance, min_distance, ramp), np.full(iterations, min_distance)]
    )
    for it in range(iterations):  # fit iterations
        x = model.vertices(c)
        normals = vertex_normals(x, tris)
        corr = correspondences(x, normals, candidates, surface, pose, thresholds[it], keep=keep)
        if len(corr.index) < 16:
            break
        lm = None
        if landmarks is not None and landmark_weight > 0:
            li, lp = landmarks
            lm = (li, pose.inverse_apply(lp), landmark_weight * len(corr.index) / len(li))
        c, S = solve_step(
            model, x, corr, point_weight=point_weight, with_scale=with_scale, landmarks=lm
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
                f"  {label} {it + 1}/{iterations}: {len(corr.index)} pairs, median distance "
                f"{info['median']:.4f}, step {step:.2e}, scale {pose.scale:.5g}"
            )
        if it >= ramp and step < tol:
            break
    return c, pose, info


def refine(
    vertices: np.ndarray,
    tris: np.ndarray,
    edges: np.ndarray,
    active: np.ndarray,
    surface: SurfaceQuery,
    pose: Similarity,
    *,
    iterations: int = 3,
    max_distance: float,
    smoothness: float = 10.0,
    damping: float = 1e-4,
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
    iterations : int
    max_distance : float, model units
    smoothness : float, alpha
    damping : float, beta

    Returns
    -------
    refined : (V, 3)
    """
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
