"""Triangle and vertex normals shared by the stages (registration, simulation)."""

from __future__ import annotations

import numpy as np

__all__ = ["face_normals", "vertex_normals"]


def face_normals(vertices: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Unit normals of triangles.

    Parameters
    ----------
    vertices : (N, 3) float
    tris : (K, 3) int

    Returns
    -------
    (K, 3) float64, zero for degenerate triangles.
    """
    p = vertices[tris]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def vertex_normals(vertices: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals.

    Parameters
    ----------
    vertices : (N, 3) float
    tris : (K, 3) int

    Returns
    -------
    (N, 3) float64, zero for vertices on no (non-degenerate) triangle.
    """
    p = vertices[tris]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])  # 2 * area * unit normal
    idx = tris.reshape(-1)
    acc = np.stack(
        [np.bincount(idx, np.repeat(n[:, j], 3), minlength=len(vertices)) for j in range(3)], 1
    )
    length = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.divide(acc, length, out=np.zeros_like(acc), where=length > 0)
