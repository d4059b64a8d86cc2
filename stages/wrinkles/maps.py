"""Per-expression tension maps in UV space (the paper's wrinkle-map figure, middle row).

For every registered expression mesh of one identity, the raw tension against the registered
neutral (:func:`stages.tension.tension`), split into compression and expansion weights in
``[0, 1]`` (:func:`stages.tension.weights`) and rasterised barycentrically over the model's skin
UV tiles (:class:`UVSampler`: the lookup of :func:`stages.uvraster.barycentric_lookup` once
per tile, then one gather-and-sum per expression; padded across seams).
"""

from __future__ import annotations

import os

import cv2
import numpy as np

from stages.errors import InputError
from stages.facemodel.surface import skin_triangles
from stages.tension import TensionParams, tension, weights
from stages.uvraster import barycentric_lookup

__all__ = [
    "UVSampler",
    "iter_tension_maps",
    "tension_maps",
    "vertex_weights",
    "load_registered",
    "gate_flag",
]


def load_registered(path, n_vertices: int) -> np.ndarray:
    """Vertices of a registered mesh ``results/registered/{identity}/{scan}.npz``.

    Parameters
    ----------
    path : path
        ``.npz`` with key ``vertices`` (V, 3) in model topology.
    n_vertices : int
        The model's V.

    Returns
    -------
    (V, 3) float64

    Raises
    ------
    InputError
        Missing or unreadable file, no ``vertices`` key, wrong shape, NaN/inf.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise InputError("file does not exist", path)
    try:
        with np.load(path) as data:
            if "vertices" not in data:
                raise InputError(f"no 'vertices' array (has: {sorted(data.files)})", path)
            v = np.asarray(data["vertices"], dtype=np.float64)
    except InputError:
        raise
    except Exception as exc:  # zipfile / pickle / OS errors: one message naming the file
        raise InputError(f"not a readable .npz file ({exc})", path) from exc
    if v.shape != (n_vertices, 3):
        raise InputError(
            f"vertices have shape {v.shape}, the face model needs ({n_vertices}, 3)", path
        )
    if not np.isfinite(v).all():
        raise InputError(f"{int((~np.isfinite(v)).any(1).sum())} vertices are NaN/inf", path)
    return v


def gate_flag(path) -> list:
    """The quality-gate checks a registration failed (``[]`` when it passed).

    A registration written under ``registration.on_fail: warn`` despite a failed gate carries
    ``gate_passed`` false and the failed checks' names in its npz; one without the keys passed.
    """
    try:
        with np.load(os.fspath(path)) as data:
            if "gate_passed" not in data or bool(data["gate_passed"]):
                return []
            return [str(c) for c in data["gate_failed"]] if "gate_failed" in data else ["gate"]
    except Exception as exc:  # zipfile / OS errors: one message naming the file
        raise InputError(f"not a readable .npz file ({exc})", path) from exc


def vertex_weights(model, neutral_vertices, expr_vertices, params: TensionParams):
    """Compression and expansion weights of several expressions, in one batched call.

    Parameters
    ----------
    model : FaceModel
    neutral_vertices : (V, 3) float
    expr_vertices : dict of str -> (V, 3) float
    params : TensionParams

    Returns
    -------
    names : list of str
    compression, expansion : (X, V) float64 in [0, 1]
    """
    names = list(expr_vertices)
    if not names:
        raise ValueError("no expressions given")
    deformed = np.stack([np.asarray(expr_vertices[n], dtype=np.float64) for n in names])
    t = tension(neutral_vertices, deformed, model.edges)  # (X, V), one batched call
    compression, expansion = weights(t, model.edges, params)
    return names, np.asarray(compression), np.asarray(expansion)


class UVSampler:
    """Barycentric interpolation of per-vertex values into one UV tile, geometry precomputed.

    The texel -> (triangle, barycentrics) lookup (:func:`stages.uvraster.barycentric_lookup`
    over the model's skin triangles) and the island padding are computed once; each field is
    then three gathers and a weighted sum per covered texel. Padding: texels within ``pad``
    rings (8-neighbour, as :func:`stages.uvraster.pad_islands`) of an island take the value of
    the nearest covered texel (chessboard distance; pad_islands averages the covered neighbours
    ring by ring instead, which costs a full pass per field).

    Parameters
    ----------
    model : FaceModel
    size : int
    tile : int
    pad : int
    """

    def __init__(self, model, size: int, tile: int, pad: int = 4):
        vtris, uvtris = skin_triangles(model)
        tri, bary = barycentric_lookup(model.uvs, uvtris, size, tile)
        self.size = S = int(size)
        flat = tri.reshape(-1)
        cov = flat >= 0
        safe = np.maximum(flat, 0)
        # per texel, flat and contiguous: corner vertex k and its barycentric (0 outside), so a
        # field is three 1-D takes from a small per-vertex table, no scatter
        self.corners = [np.take(vtris[:, k].astype(np.int32), safe) for k in range(3)]
        self.weights = [np.ascontiguousarray(bary[..., k].reshape(-1)) for k in range(3)]
        del tri, bary, flat, safe
        self.coverage = cov.reshape(S, S)
        self.pad_dst = self.pad_src = np.zeros(0, np.int64)
        if pad > 0 and cov.any():
            dist, labels = cv2.distanceTransformWithLabels(
                (~self.coverage).astype(np.uint8), cv2.DIST_C, 3, labelType=cv2.DIST_LABEL_PIXEL
            )
            lut = np.zeros(int(labels.max()) + 1, np.int64)
            lut[labels[self.coverage]] = np.flatnonzero(cov)
            self.pad_dst = np.flatnonzero((dist > 0) & (dist <= pad))
            self.pad_src = lut[labels.reshape(-1)[self.pad_dst]]

    def __call__(self, values, chunk: int = 1 << 18) -> np.ndarray:
        """Interpolate ``(V,)`` or ``(V, C)`` per-vertex values: ``(size, size, C)`` float32.

        Zero outside the islands and their padding.
        """
        values = np.asarray(values, dtype=np.float32)
        if values.ndim == 1:
            values = values[:, None]
        C = values.shape[1]
        n = self.size * self.size
        out = np.empty((C, n), np.float32)
        cols = [np.ascontiguousarray(values[:, c]) for c in range(C)]
        tmp = np.empty(chunk, np.float32)
        (v0, v1, v2), (b0, b1, b2) = self.corners, self.weights
        for s in range(0, n, chunk):  # cache-sized chunks of texels
            e = min(n, s + chunk)
            t = tmp[: e - s]
            for c, col in enumerate(cols):  # channels
                o = out[c, s:e]
                np.take(col, v0[s:e], out=o)
                o *= b0[s:e]
                np.take(col, v1[s:e], out=t)
                t *= b1[s:e]
                o += t
                np.take(col, v2[s:e], out=t)
                t *= b2[s:e]
                o += t
        out[:, self.pad_dst] = out[:, self.pad_src]
        return np.ascontiguousarray(out.T).reshape(self.size, self.size, C)


def iter_tension_maps(
    model,
    neutral_vertices,
    expr_vertices: dict,
    params: TensionParams,
    size: int,
    pad: int = 4,
):
    """Yield ``(expression, tile, (size, size, 2) float32 map)`` one at a time.

    Tension and weights of all expressions come from one batched call; per tile the UV lookup
    is computed once and reused for every expression. Memory: one tile's lookup and one map.
    """
    names, comp, expa = vertex_weights(model, neutral_vertices, expr_vertices, params)
    values = np.stack([comp, expa], axis=-1).astype(np.float32)  # (X, V, 2)
    for tile in model.skin_tiles:  # a handful of UDIM tiles
        sampler = UVSampler(model, size, tile, pad)
        for j, name in enumerate(names):  # one vectorised interpolation per expression
            image = sampler(values[j])
            np.clip(image, 0.0, 1.0, out=image)
            yield name, tile, image
        del sampler


def tension_maps(
    model,
    neutral_vertices,
    expr_vertices: dict,
    params: TensionParams,
    size: int,
    pad: int = 4,
) -> dict:
    """Compression and expansion maps of every expression, per skin UV tile.

    Parameters
    ----------
    model : FaceModel
    neutral_vertices : (V, 3) float
        Registered neutral (the rest mesh).
    expr_vertices : dict of str -> (V, 3) float
        Registered expression meshes.
    params : TensionParams
    size : int
        Texels per tile edge.
    pad : int
        Rings of island padding across UV seams.

    Returns
    -------
    dict of expression -> dict of tile -> (size, size, 2) float32
        Channel 0 compression, channel 1 expansion, in [0, 1]; 0 outside the UV islands (and
        their padding). All maps are held: for many expressions at 4096 px use
        :func:`iter_tension_maps`.
    """
    out = {n: {} for n in expr_vertices}
    for name, tile, image in iter_tension_maps(
        model, neutral_vertices, expr_vertices, params, size, pad
    ):
        out[name][tile] = image
    return out
