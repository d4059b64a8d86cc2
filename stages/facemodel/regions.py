"""Landmark-driven vertex regions and eyelid chains shared by the face model builders.

Regions are defined from the 68 iBUG landmarks so they mean the same on every model: the
hockey mask is the front of the face inside the jaw line and a forehead band above the brows,
eyes/lips/brows are neighbourhoods of their landmarks, the neck is the skin below the chin.
"""

from __future__ import annotations

import numpy as np

RIGHT_EYE = np.arange(36, 42)  # subject's right: 36 outer corner, 39 inner corner
LEFT_EYE = np.arange(42, 48)  # subject's left: 42 inner corner, 45 outer corner
OUTER_LIPS = np.arange(48, 60)


def points_in_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Even-odd rule point-in-polygon test.

    Parameters
    ----------
    points : (N, 2) float
    polygon : (M, 2) float, closed implicitly

    Returns
    -------
    (N,) bool
    """
    x, y = points[:, 0:1], points[:, 1:2]
    a = polygon
    b = np.roll(polygon, -1, axis=0)
    crosses = (a[None, :, 1] > y) != (b[None, :, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = a[None, :, 0] + (y - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) / (
            b[None, :, 1] - a[None, :, 1]
        )
    return (crosses & (x < x_at)).sum(axis=1) % 2 == 1


def distance_to_polyline(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Distance of every point to an open polyline (any dimension).

    Parameters
    ----------
    points : (N, d) float
    polyline : (M, d) float with M >= 2

    Returns
    -------
    (N,) float
    """
    a = polyline[:-1][None]
    ab = (polyline[1:] - polyline[:-1])[None]
    ap = points[:, None] - a
    s = np.clip((ap * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-24), 0.0, 1.0)
    return np.linalg.norm(ap - s[..., None] * ab, axis=-1).min(axis=1)


def landmark_regions(
    vertices: np.ndarray, landmarks: np.ndarray, face: np.ndarray, skin: np.ndarray
):
    """Face regions from landmarks, for a face looking toward +z with y up.

    Parameters
    ----------
    vertices : (V, 3) float
    landmarks : (68,) int
    face : (V,) bool
        Vertices of the front face surface (candidates for hockey, eyes, lips, brows).
    skin : (V,) bool
        All skin vertices (candidates for the neck).

    Returns
    -------
    dict of str -> (V,) bool with ``face, hockey, neck, eyes, lips, brows, skin``.
    """
    lm = vertices[landmarks]
    xy = vertices[:, :2]
    scale = np.linalg.norm(lm[27] - lm[8])  # nose bridge to chin
    jaw = lm[0:17, :2]
    brows = lm[17:27, :2].copy()
    forehead = brows[::-1] + np.array([0.0, 0.55 * scale])
    hockey = face & points_in_polygon(xy, np.vstack([jaw, forehead]))

    eyes = np.zeros(len(vertices), bool)
    for idx in (RIGHT_EYE, LEFT_EYE):
        centre = lm[idx].mean(0)
        width = np.linalg.norm(lm[idx[0]] - lm[idx[3]])
        eyes |= np.linalg.norm(vertices - centre, axis=1) < 0.85 * width
    eyes &= face

    mouth_centre = lm[OUTER_LIPS].mean(0)
    lip_poly = mouth_centre[:2] + 1.15 * (lm[OUTER_LIPS, :2] - mouth_centre[:2])
    lips = face & points_in_polygon(xy, lip_poly)
    lips &= np.abs(vertices[:, 2] - mouth_centre[2]) < 0.5 * scale

    brow_width = 0.09 * scale
    brows_mask = face & (
        (distance_to_polyline(vertices, lm[17:22]) < brow_width)
        | (distance_to_polyline(vertices, lm[22:27]) < brow_width)
    )
    neck = skin & (vertices[:, 1] < lm[8, 1] - 0.05 * scale) & ~hockey
    return {
        "face": face.copy(),
        "hockey": hockey,
        "neck": neck,
        "eyes": eyes,
        "lips": lips,
        "brows": brows_mask,
        "skin": skin.copy(),
    }


#: Landmark sequences of each lid, inner corner to outer corner (iBUG numbering).
LID_LANDMARKS = {
    "upper_L": (42, 43, 44, 45),
    "lower_L": (42, 47, 46, 45),
    "upper_R": (39, 38, 37, 36),
    "lower_R": (39, 40, 41, 36),
}


def eyelid_chains(
    vertices: np.ndarray, edges: np.ndarray, landmarks: np.ndarray, allowed=None
) -> dict:
    """Eyelid vertex chains as shortest edge paths through the lid landmarks.

    Each lid runs from the inner to the outer eye corner through its two lid landmarks
    (:data:`LID_LANDMARKS`), following mesh edges (Dijkstra on edge lengths), so the chain is
    the lid margin as the landmarks define it.

    Parameters
    ----------
    vertices : (V, 3) float
    edges : (E, 2) int
    landmarks : (68,) int
    allowed : (V,) bool, optional
        Vertices the paths may use (e.g. the face surface).

    Returns
    -------
    dict with ``upper_L, lower_L, upper_R, lower_R`` -> (n,) int64
    """
    from scipy.sparse import csr_matrix  # heavy: only when eyelid chains are traced
    from scipy.sparse.csgraph import dijkstra  # heavy: only when eyelid chains are traced

    V = len(vertices)
    if allowed is not None:
        keep = allowed[edges[:, 0]] & allowed[edges[:, 1]]
        edges = edges[keep]
    length = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)
    graph = csr_matrix((length, (edges[:, 0], edges[:, 1])), shape=(V, V))
    sources = sorted({landmarks[i] for seq in LID_LANDMARKS.values() for i in seq[:-1]})
    _, pred = dijkstra(graph, directed=False, indices=sources, return_predecessors=True)
    row = {v: k for k, v in enumerate(sources)}

    def path(a, b):
        chain = [b]
        while chain[-1] != a:
            prev = pred[row[a], chain[-1]]
            if prev < 0:
                raise ValueError(f"no edge path between landmark vertices {a} and {b}")
            chain.append(prev)
        return chain[::-1]

    out = {}
    for name, seq in LID_LANDMARKS.items():
        ids = [int(landmarks[i]) for i in seq]
        chain = [ids[0]]
        for a, b in zip(ids[:-1], ids[1:], strict=True):
            chain += path(a, b)[1:]
        out[name] = np.asarray(chain, dtype=np.int64)
    return out
