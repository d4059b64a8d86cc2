"""Per-expression tension maps in UV space (the paper's wrinkle-map figure, middle row).

For every registered expression mesh of one identity, the raw tension against the registered
neutral (:func:`stages.tension.tension`), split into compression and expansion weights in
``[0, 1]`` (:func:`stages.tension.weights`) and rasterised barycentrically over the model's skin
UV tiles (:func:`stages.atlas.rasterize_vertex_values`, padded across seams).
"""

from __future__ import annotations

import os

import numpy as np

from stages.atlas import rasterize_vertex_values
from stages.errors import InputError
from stages.tension import TensionParams, tension, weights

__all__ = ["tension_maps", "vertex_weights", "load_registered"]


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
        their padding).
    """
    names, comp, expa = vertex_weights(model, neutral_vertices, expr_vertices, params)
    X, V = comp.shape
    values = np.stack([comp, expa], axis=-1).transpose(1, 0, 2).reshape(V, 2 * X)
    tiles = rasterize_vertex_values(model, values, size, pad=pad)  # all channels at once
    out = {n: {} for n in names}
    for tile, (image, _) in tiles.items():  # a handful of UDIM tiles
        np.clip(image, 0.0, 1.0, out=image)
        for j, n in enumerate(names):  # views into the one raster, copied per expression
            out[n][tile] = np.ascontiguousarray(image[..., 2 * j : 2 * j + 2])
    return out
