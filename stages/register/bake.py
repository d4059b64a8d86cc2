"""Bake a scan's albedo and displacement into the model's UV layout.

For every texel of a skin tile: its surface point and normal on the registered mesh, the
closest point on the scan surface, that point's scan-atlas UV, bilinear samples of the scan's
textures there. The displacement is re-expressed relative to the registered surface:
``baked = scan_displacement + n . (closest - surface_point)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.uvraster import barycentric_lookup, pad_islands

from .geometry import SurfaceQuery

__all__ = ["BakeMesh", "BakeScan", "bake_tile", "sample_bilinear"]


def sample_bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear samples of a tile-1001 image at UV points (clamped at the border).

    Parameters
    ----------
    image : (H, W) or (H, W, C) float
        Row 0 is the top (``v = 1``).
    uv : (M, 2) float

    Returns
    -------
    (M,) or (M, C) float32
    """
    H, W = image.shape[:2]
    x = np.clip(uv[:, 0] * W - 0.5, 0.0, W - 1.0)
    y = np.clip((1.0 - uv[:, 1]) * H - 0.5, 0.0, H - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), W - 2) if W > 1 else np.zeros(len(x), int)
    y0 = np.minimum(np.floor(y).astype(np.int64), H - 2) if H > 1 else np.zeros(len(y), int)
    fx = (x - x0).astype(np.float32)
    fy = (y - y0).astype(np.float32)
    x1 = np.minimum(x0 + 1, W - 1)
    y1 = np.minimum(y0 + 1, H - 1)
    if image.ndim == 3:
        fx, fy = fx[:, None], fy[:, None]
    top = image[y0, x0] * (1 - fx) + image[y0, x1] * fx
    bottom = image[y1, x0] * (1 - fx) + image[y1, x1] * fx
    return (top * (1 - fy) + bottom * fy).astype(np.float32)


@dataclass(frozen=True)
class BakeMesh:
    """The registered mesh and the model's UV layout that a bake writes into.

    Attributes
    ----------
    vertices, vnormals : (V, 3)
        Registered mesh and its unit vertex normals, in the same frame as the scan's
        :class:`~stages.register.geometry.SurfaceQuery`.
    vertex_tris, uv_tris : (M, 3)
        Model skin triangles (vertex and UV indices).
    uvs : (T, 2)
        The model's UVs.
    """

    vertices: np.ndarray
    vnormals: np.ndarray
    vertex_tris: np.ndarray
    uvs: np.ndarray
    uv_tris: np.ndarray


@dataclass(frozen=True)
class BakeScan:
    """The scan that a bake reads from.

    Attributes
    ----------
    surface : SurfaceQuery
        The scan mesh (same frame as :attr:`BakeMesh.vertices`).
    uvs : (T', 2), uv_tris : (K, 3)
        The scan's atlas, row-aligned with ``surface.tris``.
    albedo : (H, W, 3)
    displacement : (H', W')
    edit : (H'', W'') float or None
        The scan's edit layer (artist's repair marks), baked at the same correspondences.
    """

    surface: SurfaceQuery
    uvs: np.ndarray
    uv_tris: np.ndarray
    albedo: np.ndarray
    displacement: np.ndarray
    edit: np.ndarray | None = None


def _bake_texels(mesh: BakeMesh, scan: BakeScan, tri, bary, max_distance: float) -> dict:
    """Bake the texels of model triangles ``tri`` (m,) at barycentric ``bary`` (m, 3).

    Returns the rows of those texels: ``albedo``, ``displacement``, ``edit`` (None without an
    edit layer), ``coverage`` and ``distance``.
    """
    t = mesh.vertex_tris[tri]
    p = np.einsum("mk,mkj->mj", bary, mesh.vertices[t])
    n = np.einsum("mk,mkj->mj", bary, mesh.vnormals[t])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    q = scan.surface.query(p)
    signed = np.einsum("mj,mj->m", q["point"] - p, n)
    ok = (
        ~q["on_boundary"]
        & (q["distance"] <= max_distance)
        & (np.einsum("mj,mj->m", q["normal"], n) > 0.8)
    )
    uv = np.einsum("mk,mkj->mj", q["bary"], scan.uvs[scan.uv_tris[q["tri"]]])
    edit = None if scan.edit is None else sample_bilinear(scan.edit, uv)
    return {
        "albedo": sample_bilinear(scan.albedo, uv),
        "displacement": sample_bilinear(scan.displacement, uv) + signed.astype(np.float32),
        "edit": edit,
        "coverage": ok,
        "distance": signed,
    }


def bake_tile(
    mesh: BakeMesh,
    scan: BakeScan,
    tile: int,
    size: int,
    max_distance: float,
    *,
    pad: int = 8,
    chunk: int = 262144,
) -> dict:
    """Bake one UDIM tile.

    Parameters
    ----------
    mesh : BakeMesh
        The registered mesh and the model's UVs.
    scan : BakeScan
        The scan surface, atlas, textures and edit layer.
    tile, size : UDIM tile and texels per side
    max_distance : float
        Texels whose closest scan point is farther (same units as ``mesh.vertices``) are
        uncovered.
    pad : int
        Island padding iterations (across UV seams).
    chunk : int
        Texels per vectorised pass (bounds memory at 4096 px).

    Returns
    -------
    dict with ``albedo`` (S, S, 3), ``displacement`` (S, S, 1) float32, ``coverage`` (S, S)
    bool, ``inside`` (S, S) bool (texels on the model's islands), ``distance`` (S, S) float32
    signed distance along the normal (NaN outside), ``edit`` (S, S) float32 in [0, 1] (zeros
    without an edit layer).
    """
    tri_index, bary = barycentric_lookup(mesh.uvs, mesh.uv_tris, size, tile)
    flat_tri = tri_index.reshape(-1)
    flat_bary = bary.reshape(-1, 3).astype(np.float64)
    inside_idx = np.flatnonzero(flat_tri >= 0)
    S2 = size * size
    alb = np.zeros((S2, 3), dtype=np.float32)
    disp = np.zeros(S2, dtype=np.float32)
    cov = np.zeros(S2, dtype=bool)
    dist = np.full(S2, np.nan, dtype=np.float32)
    marks = np.zeros(S2, dtype=np.float32)
    for s in range(0, len(inside_idx), chunk):  # chunks of texels bound memory
        ids = inside_idx[s : s + chunk]
        rows = _bake_texels(mesh, scan, flat_tri[ids], flat_bary[ids], max_distance)
        alb[ids] = rows["albedo"]
        disp[ids] = rows["displacement"]
        if rows["edit"] is not None:
            marks[ids] = rows["edit"]
        cov[ids] = rows["coverage"]
        dist[ids] = rows["distance"]
    inside = (flat_tri >= 0).reshape(size, size)
    coverage = cov.reshape(size, size)
    alb = alb.reshape(size, size, 3)
    disp = disp.reshape(size, size, 1)
    alb[~coverage] = 0.0
    disp[~coverage] = 0.0
    marks = marks.reshape(size, size)
    marks[~coverage] = 0.0
    if pad:
        alb = pad_islands(alb, coverage, iterations=pad)
        disp = pad_islands(disp, coverage, iterations=pad)
    return {
        "albedo": alb.astype(np.float32),
        "displacement": disp.astype(np.float32),
        "coverage": coverage,
        "inside": inside,
        "distance": dist.reshape(size, size),
        "edit": marks,
    }
