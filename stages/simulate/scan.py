"""Raw scan geometry: own topology, partial coverage, own UV atlas, arbitrary rigid pose.

A scan is the true skin surface (model-topology expression mesh, skin faces) triangulated and
split 1-to-4 (edge midpoints, vectorised), displaced along its normals by the true displacement
sampled at each vertex's model UV, with sensor noise, holes (back of the head, under the chin,
folds of its own UV projection) and a cylindrical UV atlas of its own. Every scan triangle keeps
the model UVs of its corners, so its textures can be resampled from model UV exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from stages.atlas import skin_triangles


@dataclass
class ScanGeometry:
    """A scan's mesh in the model frame before displacement and pose.

    Attributes
    ----------
    vertices : (N, 3) float64
        Undisplaced positions (on the true model surface), model frame.
    tris : (K, 3) int64
    uvs : (N, 2) float64
        The scan's own UV atlas in ``[0, 1]^2`` (tile 1001).
    corner_model_uv : (K, 3, 2) float64
        Model UV of every triangle corner (continuous inside each triangle).
    vertex_model_uv : (N, 2) float64
        One model UV per vertex (a corner's; used to sample displacement).
    """

    vertices: np.ndarray
    tris: np.ndarray
    uvs: np.ndarray
    corner_model_uv: np.ndarray
    vertex_model_uv: np.ndarray


def subdivide(vertices: np.ndarray, tris: np.ndarray, corner_uv: np.ndarray):
    """One 1-to-4 midpoint split.

    Parameters
    ----------
    vertices : (V, 3) float
    tris : (M, 3) int
    corner_uv : (M, 3, 2) float

    Returns
    -------
    vertices : (V + E, 3), tris : (4M, 3), corner_uv : (4M, 3, 2)
    """
    M = len(tris)
    e = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    e.sort(axis=1)
    uniq, inv = np.unique(e, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    mid = len(vertices) + inv
    m01, m12, m20 = mid[:M], mid[M : 2 * M], mid[2 * M :]
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    new_v = np.concatenate([vertices, 0.5 * (vertices[uniq[:, 0]] + vertices[uniq[:, 1]])])
    new_t = np.concatenate(
        [
            np.stack([a, m01, m20], 1),
            np.stack([m01, b, m12], 1),
            np.stack([m20, m12, c], 1),
            np.stack([m01, m12, m20], 1),
        ]
    )
    ua, ub, uc = corner_uv[:, 0], corner_uv[:, 1], corner_uv[:, 2]
    uab, ubc, uca = 0.5 * (ua + ub), 0.5 * (ub + uc), 0.5 * (uc + ua)
    new_uv = np.concatenate(
        [
            np.stack([ua, uab, uca], 1),
            np.stack([uab, ub, ubc], 1),
            np.stack([uca, ubc, uc], 1),
            np.stack([uab, ubc, uca], 1),
        ]
    )
    return new_v, new_t, new_uv


def face_normals(vertices: np.ndarray, tris: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit face normals (K, 3) and areas (K,)."""
    p = vertices[tris]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    length = np.linalg.norm(n, axis=1)
    return n / np.maximum(length, 1e-30)[:, None], 0.5 * length


def build_geometry(model, vertices: np.ndarray, g: np.random.Generator, levels: int = 1):
    """Scan topology, coverage and UV atlas from the true model-topology mesh.

    Parameters
    ----------
    vertices : (V, 3) float
        True expression vertices (model frame).
    g : Generator
        Per-scan draws (cut positions, atlas margin).
    levels : int
        Number of 1-to-4 splits.

    Returns
    -------
    ScanGeometry
    """
    vt, ut = skin_triangles(model)
    verts = np.asarray(vertices, dtype=np.float64)
    cuv = model.uvs[ut]
    for _ in range(levels):  # once or twice
        verts, vt, cuv = subdivide(verts, vt, cuv)

    lm = vertices[model.landmarks]
    face_scale = float(np.linalg.norm(lm[27] - lm[8]))  # nose bridge to chin
    skin_v = vertices[np.unique(skin_triangles(model)[0])]
    normals, _ = face_normals(verts, vt)
    cent = verts[vt].mean(axis=1)
    z_lo, z_hi = skin_v[:, 2].min(), skin_v[:, 2].max()
    keep = normals[:, 2] > g.uniform(-0.35, -0.1)  # the back-facing half is not seen
    keep &= cent[:, 2] > z_lo + g.uniform(0.3, 0.45) * (z_hi - z_lo)  # behind a plane
    chin = lm[8] + np.array([0.0, -0.12, -0.35]) * face_scale
    under = (np.linalg.norm(cent - chin, axis=1) < g.uniform(0.3, 0.4) * face_scale) & (
        normals[:, 1] < -0.2
    )
    keep &= ~under

    # own atlas: cylindrical projection about a vertical axis through the head
    cx = 0.5 * (skin_v[:, 0].min() + skin_v[:, 0].max())
    cz = 0.5 * (z_lo + z_hi)
    ang = np.arctan2(verts[:, 0] - cx, verts[:, 2] - cz)
    radius = float(np.median(np.hypot(skin_v[:, 0] - cx, skin_v[:, 2] - cz)))
    proj = np.stack([ang * radius, verts[:, 1]], axis=1)
    tang = ang[vt]
    keep &= (tang.max(1) - tang.min(1)) < 1.0  # never across the back seam
    q = proj[vt]
    cross = (q[:, 1, 0] - q[:, 0, 0]) * (q[:, 2, 1] - q[:, 0, 1]) - (q[:, 1, 1] - q[:, 0, 1]) * (
        q[:, 2, 0] - q[:, 0, 0]
    )
    sign = np.sign(np.median(cross[keep]))
    _, area3 = face_normals(verts, vt)
    keep &= cross * sign > 0.15 * area3  # drop folds: faces seen edge-on or flipped

    vt, cuv = vt[keep], cuv[keep]
    used, inverse = np.unique(vt, return_inverse=True)
    vt = inverse.reshape(-1, 3)
    verts, proj = verts[used], proj[used]
    if sign < 0:  # keep the atlas counter-clockwise like the mesh
        proj[:, 0] = -proj[:, 0]
    margin = g.uniform(0.02, 0.05)
    lo, hi = proj.min(0), proj.max(0)
    scale = (1 - 2 * margin) / float((hi - lo).max())
    uvs = (proj - lo) * scale + margin + 0.5 * ((1 - 2 * margin) - (hi - lo) * scale)
    # one model UV per vertex: that of its first corner
    _, first = np.unique(vt.reshape(-1), return_index=True)
    vmuv = cuv.reshape(-1, 2)[first]
    return ScanGeometry(verts, vt, uvs, cuv, vmuv)


def random_pose(g: np.random.Generator) -> dict:
    """A rigid pose with scale: ``scan = scale * R @ model + t``.

    Rotation uniform over SO(3) (large yaw, pitch and roll), scale a unit change (mm, m, inch) or
    uniform in [0.5, 2], translation tens of centimetres in the scan's units.

    Returns
    -------
    dict with ``R`` (3x3 list), ``t`` (3 list), ``scale`` (float)
    """
    R = Rotation.random(random_state=g).as_matrix()
    choice = int(g.integers(0, 4))
    scale = [10.0, 0.01, 1 / 2.54, float(g.uniform(0.5, 2.0))][choice]
    t = g.normal(0.0, 30.0, 3) * scale
    return {"R": R.tolist(), "t": t.tolist(), "scale": float(scale)}


def apply_pose(points: np.ndarray, pose: dict) -> np.ndarray:
    """Model frame to scan frame, ``(N, 3) -> (N, 3)``."""
    R = np.asarray(pose["R"], dtype=np.float64)
    return pose["scale"] * np.asarray(points) @ R.T + np.asarray(pose["t"])


def invert_pose(points: np.ndarray, pose: dict) -> np.ndarray:
    """Scan frame to model frame, ``(N, 3) -> (N, 3)``."""
    R = np.asarray(pose["R"], dtype=np.float64)
    return ((np.asarray(points) - np.asarray(pose["t"])) / pose["scale"]) @ R
