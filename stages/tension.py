"""Mesh tension (the paper's Sec. 3.1), vectorised and batched over frames.

For vertex i with K incident edges, rest lengths ``|ebar_k|`` and deformed lengths ``|e_k|``::

    t_i = 1 - (1/K) * sum_k |e_k| / |ebar_k|

Positive t is compression (edges got shorter), negative t is expansion. :func:`weights` turns
raw tension into the two blend weights used for wrinkles, following the paper's text:

1. weighted tension ``t' = s * t + b`` (strength s, bias b);
2. split into compression ``clip(t', 0, 1)`` and expansion ``clip(-t', 0, 1)``;
3. each propagated independently over the vertex graph: ``n > 0`` iterations of morphological
   dilation (neighbourhood max), ``n < 0`` iterations of erosion (neighbourhood min);
4. vertices that end with both get their values added: ``net = compression - expansion``, and
   the result is split again into ``(max(net, 0), max(-net, 0))``.

Differences from the official Blender add-on
--------------------------------------------
The add-on by the paper's first author (github.com/chiragraman/mesh-tension), measured on the
ICT-FaceKit mesh in bpy 5.0.1, computes the same raw t (to float32 precision) but differs in
the weighting. :func:`weights_addon` reproduces these differences for users who compare:

* values with ``|t| <= 1e-3`` are set to zero before anything else;
* the bias is subtracted from compression and added to expansion: ``compression = t - b``,
  ``expansion = b - t`` (an untensioned vertex gets expansion 0.5 at bias 0.5; in the paper's
  ``t' = s t + b`` a positive bias favours compression instead);
* the strength multiplies the weights after propagation, not the tension before it (so a
  strength above 1 can push propagated values above the clipped 1 of step 2 before the final
  clip, and the dilation picks the maximum of unscaled values);
* its erosion lets zeros in one iteration late: ``-n`` iterations shrink the support by
  ``n - 1`` rings instead of ``n``.

The add-on takes 550-660 ms per frame on the 26,719-vertex ICT mesh (14 s with 2 propagation
iterations) as measured for DESIGN.md; see ``tests/bench/bench_tension.py`` for this module.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
import scipy.sparse as sp

from stages.errors import InputError
from stages.mesh import vertex_adjacency

#: Bytes of temporary edge vectors per chunk of frames (bounds memory of large batches).
_CHUNK_BYTES = 64 * 2**20


def _check_edges(edges, n_vertices: int) -> np.ndarray:
    edges = np.asarray(edges)
    if edges.ndim != 2 or edges.shape[1] != 2 or not np.issubdtype(edges.dtype, np.integer):
        raise ValueError(f"edges must be an (E, 2) integer array, got {edges.shape} {edges.dtype}")
    if edges.size and (edges.min() < 0 or edges.max() >= n_vertices):
        raise ValueError(
            f"edges refer to vertex {int(edges.max())} (or a negative index) but the mesh has "
            f"{n_vertices} vertices"
        )
    return edges.astype(np.int64, copy=False)


def incidence(edges: np.ndarray, n_vertices: int) -> sp.csr_matrix:
    """(V, E) sparse vertex-edge incidence matrix with ones at both endpoints of every edge."""
    edges = _check_edges(edges, n_vertices)
    E = len(edges)
    rows = edges.T.reshape(-1)
    cols = np.tile(np.arange(E), 2)
    return sp.csr_matrix((np.ones(2 * E), (rows, cols)), shape=(n_vertices, E))


def edge_lengths(vertices: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Lengths of edges, batched: (..., V, 3) vertices -> (..., E)."""
    d = vertices[..., edges[:, 1], :] - vertices[..., edges[:, 0], :]
    return np.sqrt(np.einsum("...i,...i->...", d, d))


def tension(rest, deformed, edges) -> np.ndarray:
    """Raw signed mesh tension of deformed meshes against a rest mesh.

    Parameters
    ----------
    rest : (V, 3) float
        Undeformed vertex positions.
    deformed : (..., V, 3) float
        Deformed positions; leading axes are a batch of frames.
    edges : (E, 2) int
        Unique undirected edges (:func:`stages.mesh.edges`).

    Returns
    -------
    (..., V) float
        ``1 - mean(|e| / |ebar|)`` over each vertex's incident edges; 0 for isolated vertices.
        float32 when ``deformed`` is float32, else float64.

    Raises
    ------
    ValueError
        Wrong shapes, vertex counts that do not match, NaN or infinite coordinates, or rest
        edges of zero length (the ratio is undefined there).
    """
    rest = np.asarray(rest, dtype=np.float64)
    deformed = np.asarray(deformed)
    if rest.ndim != 2 or rest.shape[1] != 3:
        raise ValueError(f"rest must be (V, 3), got {rest.shape}")
    V = rest.shape[0]
    if deformed.ndim < 2 or deformed.shape[-2:] != (V, 3):
        raise ValueError(
            f"deformed must be (..., {V}, 3) to match the rest mesh's {V} vertices, "
            f"got {deformed.shape}"
        )
    edges = _check_edges(edges, V)
    if not np.isfinite(rest).all():
        raise ValueError(f"rest mesh has {int((~np.isfinite(rest)).any(1).sum())} NaN/inf vertices")
    if not np.isfinite(deformed).all():
        raise ValueError("deformed mesh has NaN or infinite coordinates")
    dtype = np.float32 if deformed.dtype == np.float32 else np.float64
    rest_len = edge_lengths(rest, edges)
    zero = np.flatnonzero(rest_len <= 1e-12)
    if zero.size:
        a, b = edges[zero[0]]
        raise ValueError(
            f"rest mesh has {zero.size} zero-length edges (first: vertices {a}-{b}); "
            "tension is undefined there: merge duplicate vertices first"
        )
    inc = incidence(edges, V).astype(dtype)
    degree = np.asarray(inc.sum(axis=1)).ravel()
    inv_k = np.where(degree > 0, 1.0 / np.maximum(degree, 1), 0.0).astype(dtype)
    inv_rest = (1.0 / rest_len).astype(dtype)

    batch = deformed.shape[:-2]
    frames = deformed.reshape(-1, V, 3).astype(dtype, copy=False)
    out = np.empty((frames.shape[0], V), dtype=dtype)
    per_frame = max(1, len(edges) * 3 * np.dtype(dtype).itemsize * 3)
    step = max(1, _CHUNK_BYTES // per_frame)
    for start in range(0, frames.shape[0], step):  # chunks of frames, not single frames
        ratio = edge_lengths(frames[start : start + step], edges) * inv_rest  # (f, E)
        sums = (inc @ ratio.T).T  # (f, V)
        out[start : start + step] = 1.0 - sums * inv_k
    out[:, degree == 0] = 0.0
    return out.reshape(*batch, V)


@dataclass(frozen=True)
class TensionParams:
    """Weighting of raw tension (the paper's strength, bias and propagation iterations).

    Attributes
    ----------
    strength : float
        s in ``t' = s * t + b``.
    bias : float
        b in ``t' = s * t + b``: positive favours compression, negative expansion.
    expansion_iterations : int
        > 0 dilates expansion that many rings, < 0 erodes it, 0 leaves it.
    compression_iterations : int
        The same for compression.
    """

    strength: float = 1.0
    bias: float = 0.0
    expansion_iterations: int = 0
    compression_iterations: int = 0

    def __post_init__(self):
        for name in ("strength", "bias"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"TensionParams.{name} must be a finite number, got {value!r}")
        for name in ("expansion_iterations", "compression_iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ValueError(f"TensionParams.{name} must be an integer, got {value!r}")

    @classmethod
    def from_dict(cls, values: dict | None) -> "TensionParams":
        """Build from a config mapping; unknown keys are an error naming them."""
        values = dict(values or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise InputError(f"unknown tension parameter(s) {unknown}; known: {sorted(known)}")
        return cls(**values)

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class VertexGraph:
    """Vertex neighbourhoods (each vertex with itself) for morphological propagation.

    Parameters
    ----------
    edges : (E, 2) int
    n_vertices : int
    """

    def __init__(self, edges, n_vertices: int):
        edges = _check_edges(edges, n_vertices)
        indptr, indices = vertex_adjacency(edges, n_vertices)
        counts = np.diff(indptr) + 1
        self.n_vertices = n_vertices
        self.starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        # closed neighbourhood: the vertex itself first, then its neighbours
        rows = np.repeat(np.arange(n_vertices), np.diff(indptr))
        order = np.argsort(np.concatenate([np.arange(n_vertices), rows]), kind="stable")
        self.neighbourhood = np.concatenate([np.arange(n_vertices), indices])[order]

    def dilate(self, values: np.ndarray, iterations: int = 1) -> np.ndarray:
        """Neighbourhood maximum, ``iterations`` times, batched over leading axes."""
        return self._apply(values, iterations, np.maximum)

    def erode(self, values: np.ndarray, iterations: int = 1) -> np.ndarray:
        """Neighbourhood minimum, ``iterations`` times, batched over leading axes."""
        return self._apply(values, iterations, np.minimum)

    def propagate(self, values: np.ndarray, iterations: int) -> np.ndarray:
        """Dilate for positive ``iterations``, erode for negative ones."""
        if iterations >= 0:
            return self.dilate(values, iterations)
        return self.erode(values, -iterations)

    def _apply(self, values, iterations, ufunc):
        values = np.asarray(values)
        if values.shape[-1] != self.n_vertices:
            raise ValueError(
                f"values have {values.shape[-1]} vertices, the graph has {self.n_vertices}"
            )
        if iterations == 0:
            return values
        batch = values.shape[:-1]
        flat = values.reshape(-1, self.n_vertices)
        out = np.empty_like(flat)
        per_frame = self.neighbourhood.size * flat.itemsize
        step = max(1, _CHUNK_BYTES // max(per_frame, 1))
        for start in range(0, flat.shape[0], step):  # chunks of frames bound the gather's memory
            chunk = flat[start : start + step]
            for _ in range(int(iterations)):  # rings of propagation, not vertices
                chunk = ufunc.reduceat(chunk[:, self.neighbourhood], self.starts, axis=-1)
            out[start : start + step] = chunk
        return out.reshape(*batch, self.n_vertices)


def _graph(edges, n_vertices, graph):
    if graph is None:
        return VertexGraph(edges, n_vertices)
    if graph.n_vertices != n_vertices:
        raise ValueError(f"graph has {graph.n_vertices} vertices, tension has {n_vertices}")
    return graph


def _check_t(t) -> np.ndarray:
    t = np.asarray(t)
    if t.ndim < 1:
        raise ValueError("tension must have a vertex axis")
    if not np.isfinite(t).all():
        raise ValueError("tension has NaN or infinite values")
    return t


def weights(t, edges, params: TensionParams | None = None, graph: VertexGraph | None = None):
    """Compression and expansion weights from raw tension, as the paper describes.

    Parameters
    ----------
    t : (..., V) float
        Raw tension (:func:`tension`).
    edges : (E, 2) int
        Edges of the mesh (for propagation).
    params : TensionParams
    graph : VertexGraph, optional
        Precomputed neighbourhoods (saves rebuilding them for many calls).

    Returns
    -------
    compression, expansion : (..., V) float, each in [0, 1]; at most one is non-zero per vertex.
    """
    params = params or TensionParams()
    t = _check_t(t)
    graph = _graph(edges, t.shape[-1], graph)
    tw = params.strength * t + params.bias
    compression = graph.propagate(np.clip(tw, 0.0, 1.0), params.compression_iterations)
    expansion = graph.propagate(np.clip(-tw, 0.0, 1.0), params.expansion_iterations)
    net = compression - expansion
    return np.clip(net, 0.0, 1.0), np.clip(-net, 0.0, 1.0)


def weights_addon(t, edges, params: TensionParams | None = None, graph: VertexGraph | None = None):
    """The official Blender add-on's weighting, for comparison (see the module docstring).

    Same signature and outputs as :func:`weights`.
    """
    params = params or TensionParams()
    t = _check_t(t)
    graph = _graph(edges, t.shape[-1], graph)
    t = np.where(np.abs(t) <= 1e-3, 0.0, t)

    def _propagate(x, n):
        return graph.propagate(x, n if n >= 0 else min(0, n + 1))

    compression = _propagate(np.clip(t - params.bias, 0.0, 1.0), params.compression_iterations)
    expansion = _propagate(np.clip(params.bias - t, 0.0, 1.0), params.expansion_iterations)
    net = params.strength * (compression - expansion)
    return np.clip(net, 0.0, 1.0), np.clip(-net, 0.0, 1.0)
