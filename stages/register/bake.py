"""Bake a scan's albedo and displacement into the model's UV layout.

For every texel of a skin tile: its surface point and normal on the registered mesh, the
closest point on the scan surface, that point's scan-atlas UV, bilinear samples of the scan's
textures there. The displacement is re-expressed relative to the registered surface:
``baked = scan_displacement + n . (closest - surface_point)``.
"""

from __future__ import annotations

import numpy as np

from stages.uvraster import barycentric_lookup, pad_islands

from .geometry import SurfaceQuery

__all__ = ["bake_tile", "sample_bilinear"]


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


def bake_tile(
    vertices: np.ndarray,
    vnormals: np.ndarray,
    vertex_tris: np.ndarray,
    model_uvs: np.ndarray,
    uv_tris: np.ndarray,
    tile: int,
    size: int,
    surface: SurfaceQuery,
    scan_uvs: np.ndarray,
    scan_uv_tris: np.ndarray,
    albedo: np.ndarray,
    displacement: np.ndarray,
    max_distance: float,
    *,
    edit: np.ndarray | None = None,
    pad: int = 8,
    chunk: int = 262144,
) -> dict:
    """Bake one UDIM tile.

    Parameters
    ----------
    vertices, vnormals : (V, 3) registered mesh and its unit vertex normals, in the scan's frame
        scaled to model units is NOT required: pass both in the same frame as ``surface``.
    vertex_tris, uv_tris : (M, 3) model skin triangles (vertex and UV indices)
    model_uvs : (T, 2)
    tile, size : UDIM tile and texels per side
    surface : SurfaceQuery of the scan (same frame as ``vertices``)
    scan_uvs : (T', 2), scan_uv_tris : (K, 3) scan atlas, row-aligned with ``surface.tris``
    albedo : (H, W, 3), displacement : (H', W')
    max_distance : float
        Texels whose closest scan point is farther (same units as ``vertices``) are uncovered.
    edit : (H'', W'') float, optional
        The scan's edit layer (artist's repair marks), baked at the same correspondences.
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
    tri_index, bary = barycentric_lookup(model_uvs, uv_tris, size, tile)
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
        t = vertex_tris[flat_tri[ids]]
        b = flat_bary[ids]
        p = np.einsum("mk,mkj->mj", b, vertices[t])
        n = np.einsum("mk,mkj->mj", b, vnormals[t])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        q = surface.query(p)
        signed = np.einsum("mj,mj->m", q["point"] - p, n)
        ok = (
            ~q["on_boundary"]
            & (q["distance"] <= max_distance)
            & (np.einsum("mj,mj->m", q["normal"], n) > 0.8)
        )
        uv = np.einsum("mk,mkj->mj", q["bary"], scan_uvs[scan_uv_tris[q["tri"]]])
        alb[ids] = sample_bilinear(albedo, uv)
        disp[ids] = sample_bilinear(displacement, uv) + signed.astype(np.float32)
        if edit is not None:
            marks[ids] = sample_bilinear(edit, uv)
        cov[ids] = ok
        dist[ids] = signed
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
