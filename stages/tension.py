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
The add-on by the paper's first author (github.com/chiragraman/mesh-tension) computes the same
raw t (its ``compute_tension``, from the float32 coordinates Blender stores) but weights it
differently. :func:`weights_addon` reproduces its ``propagate_tension``, the merge and the
final weighting of ``set_tension_groups_and_map``; ``tests/test_addon_parity.py`` runs the
add-on's own code under bpy on the ICT-FaceKit mesh as the oracle (weights agree to float32
rounding). The add-on:

* lets only vertices with ``|t| > 1e-3`` (as Python floats) enter propagation, kept
  unclipped in two sets by sign (compressed ``t > 0``, stretched ``t < 0``); all others count
  as 0;
* propagates each set by its own iterations: ``n > 0`` grows the magnitude (maximum for
  compression, minimum of the negative stretch values), ``n < 0`` shrinks it. Per iteration,
  every vertex in the set takes the extreme of its value and those of its neighbours *in the
  set*, and neighbours outside join the set with the extreme of 0 and those values. So the
  first erosion iteration lowers values only from within the set, the zeros enter it only
  from the second one, and ``-n`` iterations shrink the support by ``n - 1`` rings instead of
  ``n``;
* adds the two sets (``T = stretch + compression``, a vertex in both gets the sum), and only
  then applies strength and bias: ``compression = clip(s T - b, 0, 1)``,
  ``expansion = clip(b - s T, 0, 1)``. The bias is thus subtracted from compression and added
  to expansion (an untensioned vertex gets expansion 0.5 at bias 0.5; in the paper's
  ``t' = s t + b`` a positive bias favours compression instead), and no value is clipped
  before the merge (on the ICT mesh, stretch goes below -1 at the inner mouth corners and on
  a closing eyelid).

The add-on's compute_tension takes about 0.2 s per frame on the 26,719-vertex ICT mesh and
writing the vertex groups and colours another 0.25 s; propagation adds seconds (1.6 to 12 s
for 2 iterations of stretch on single ICT expressions), as each neighbour's membership test
scans the vertex-mask array. See ``tests/bench/bench_tension.py`` for this module's figures.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
import scipy.sparse as sp

from stages import tension_jit
from stages.mesh import vertex_adjacency
from stages.schema import defaults, from_mapping

#: Bytes of vertex coordinates per chunk of frames. Small chunks keep the gathers and their
#: temporaries in cache: measured fastest around 16 ICT frames (5 MiB) per chunk.
_CHUNK_BYTES = 5 * 2**20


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


def _check_rest(rest, edges):
    rest = np.asarray(rest, dtype=np.float64)
    if rest.ndim != 2 or rest.shape[1] != 3:
        raise ValueError(f"rest must be (V, 3), got {rest.shape}")
    edges = _check_edges(edges, rest.shape[0])
    if not np.isfinite(rest).all():
        raise ValueError(f"rest mesh has {int((~np.isfinite(rest)).any(1).sum())} NaN/inf vertices")
    return rest, edges


class TensionOperator:
    """Precomputed sparse operators for the tension of many frames against one rest mesh.

    Calls on large batches run the compiled kernel of :mod:`stages.tension_jit` where numba is
    installed (:func:`~stages.tension_jit.use_for`): one fused loop over the edges per frame,
    frames in parallel. :meth:`vertex_major` is the
    pure-numpy reference, in a vertex-major ``(V, F)`` layout: edge vectors of a chunk of
    frames are gathers of whole rows of the ``(V, 3 f)`` coordinates, and the per-vertex mean
    of length ratios is one sparse product with the degree-normalised incidence matrix. Both
    stream contiguous rows of small, cache-sized chunks.

    Parameters
    ----------
    rest : (V, 3) float
    edges : (E, 2) int
    dtype : float32 or float64
    """

    def __init__(self, rest, edges, dtype=np.float64):
        rest, edges = _check_rest(rest, edges)
        self.n_vertices = V = rest.shape[0]
        self.edges = edges
        self.dtype = np.dtype(dtype)
        rest_len = edge_lengths(rest, edges)
        zero = np.flatnonzero(rest_len <= 1e-12)
        if zero.size:
            a, b = edges[zero[0]]
            raise ValueError(
                f"rest mesh has {zero.size} zero-length edges (first: vertices {a}-{b}); "
                "tension is undefined there: merge duplicate vertices first"
            )
        inc = incidence(edges, V)
        self.degree = np.asarray(inc.sum(axis=1)).ravel()
        inv_k = np.where(self.degree > 0, 1.0 / np.maximum(self.degree, 1), 0.0)
        # mean of |e| / |ebar| over incident edges = (diag(1/K) Inc diag(1/|ebar|)) @ |e|
        self.mean_ratio = (
            (sp.diags(inv_k) @ inc @ sp.diags(1.0 / rest_len)).tocsr().astype(self.dtype)
        )
        index = np.int32 if V < 2**31 else np.int64
        self._jit_args = (
            np.ascontiguousarray(edges[:, 0], dtype=index),
            np.ascontiguousarray(edges[:, 1], dtype=index),
            (1.0 / rest_len).astype(self.dtype),
            inv_k.astype(self.dtype),
        )

    def _check_frames(self, deformed) -> np.ndarray:
        deformed = np.asarray(deformed)
        V = self.n_vertices
        if deformed.ndim != 3 or deformed.shape[1:] != (V, 3):
            raise ValueError(
                f"deformed must be (..., {V}, 3) to match the rest mesh's {V} vertices, "
                f"got {deformed.shape}"
            )
        if not np.isfinite(deformed).all():
            raise ValueError("deformed mesh has NaN or infinite coordinates")
        return deformed

    def frame_major(self, deformed) -> np.ndarray:
        """Tension of frames ``(F, V, 3)`` as a C-contiguous ``(F, V)`` array (compiled kernel)."""
        deformed = np.ascontiguousarray(self._check_frames(deformed), dtype=self.dtype)
        return tension_jit.tension_frames(deformed, *self._jit_args)

    def vertex_major(self, deformed) -> np.ndarray:
        """Tension of frames ``(F, V, 3)`` as a vertex-major ``(V, F)`` array (numpy reference)."""
        deformed = self._check_frames(deformed)
        V = self.n_vertices
        F = deformed.shape[0]
        out = np.empty((V, F), dtype=self.dtype)
        E = len(self.edges)
        e0, e1 = self.edges[:, 0], self.edges[:, 1]
        step = max(1, _CHUNK_BYTES // max(1, V * 3 * self.dtype.itemsize))
        for start in range(0, F, step):  # chunks of frames bound the temporaries
            chunk = deformed[start : start + step]
            f = chunk.shape[0]
            x = np.ascontiguousarray(chunk.transpose(1, 2, 0), dtype=self.dtype).reshape(V, 3 * f)
            d = x[e1]  # row gathers of whole (3 f) coordinate rows
            d -= x[e0]
            d = d.reshape(E, 3, f)
            lengths = np.sqrt(np.einsum("ecf,ecf->ef", d, d))
            out[:, start : start + f] = self.mean_ratio @ lengths
        np.subtract(1.0, out, out=out)
        out[self.degree == 0] = 0.0
        return out

    def __call__(self, deformed) -> np.ndarray:
        """Tension of ``(..., V, 3)`` frames, ``(..., V)`` (see :func:`tension`)."""
        deformed = np.asarray(deformed)
        batch = deformed.shape[:-2]
        if deformed.ndim < 2:
            raise ValueError(f"deformed must be (..., {self.n_vertices}, 3), got {deformed.shape}")
        flat = deformed.reshape(-1, *deformed.shape[-2:])
        if tension_jit.use_for(flat.shape[0] * self.n_vertices):
            return self.frame_major(flat).reshape(*batch, self.n_vertices)
        return self.vertex_major(flat).T.reshape(*batch, self.n_vertices)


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
        float32 when ``deformed`` is float32, else float64. For batches it may be a transposed
        view of a vertex-major array (values are the same).

    Raises
    ------
    ValueError
        Wrong shapes, vertex counts that do not match, NaN or infinite coordinates, or rest
        edges of zero length (the ratio is undefined there).
    """
    deformed = np.asarray(deformed)
    rest, edges = _check_rest(rest, edges)
    V = rest.shape[0]
    if deformed.ndim < 2 or deformed.shape[-2:] != (V, 3):
        raise ValueError(
            f"deformed must be (..., {V}, 3) to match the rest mesh's {V} vertices, "
            f"got {deformed.shape}"
        )
    dtype = np.float32 if deformed.dtype == np.float32 else np.float64
    return TensionOperator(rest, edges, dtype)(deformed)


#: Defaults of the ``tension`` config section (the schema is their one source).
_DEFAULTS = defaults("tension")


@dataclass(frozen=True)
class TensionParams:
    """Weighting of raw tension (the paper's strength, bias and propagation iterations).

    Attributes
    ----------
    strength : float
        s in ``t' = s * t + b``.
    bias : float
        b in ``t' = s * t + b``: positive favours compression, negative expansion
        (:func:`weights_addon` subtracts it from ``s * t`` instead, as the add-on does).
    expansion_iterations : int
        > 0 dilates expansion that many rings, < 0 erodes it, 0 leaves it.
    compression_iterations : int
        The same for compression.
    """

    strength: float = _DEFAULTS["strength"]
    bias: float = _DEFAULTS["bias"]
    expansion_iterations: int = _DEFAULTS["expansion_iterations"]
    compression_iterations: int = _DEFAULTS["compression_iterations"]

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
    def from_dict(cls, values: dict | None) -> TensionParams:
        """Build from a config mapping; unknown keys are an error naming them."""
        return from_mapping(cls, values, "tension")

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class VertexGraph:
    """Vertex neighbourhoods for morphological propagation (dilation / erosion) of weights.

    Neighbours are stored by *slot*: slot ``w`` holds every vertex's ``w``-th neighbour (a
    vertex with fewer neighbours is its own neighbour there, or is left out of a sparse
    slot), so one propagation ring is ``max valence`` vectorised gathers of whole rows of a
    vertex-major ``(V, F)`` array; the Python loop runs over slots, never over vertices.

    Parameters
    ----------
    edges : (E, 2) int
    n_vertices : int
    """

    def __init__(self, edges, n_vertices: int):
        edges = _check_edges(edges, n_vertices)
        indptr, indices = vertex_adjacency(edges, n_vertices)
        degree = np.diff(indptr)
        self.n_vertices = n_vertices
        self.slots = []
        for w in range(int(degree.max()) if n_vertices and degree.size else 0):
            has = degree > w
            neighbour = indices[indptr[:-1][has] + w]
            if has.mean() > 0.5:  # dense slot: pad with the vertex itself
                full = np.arange(n_vertices)
                full[has] = neighbour
                self.slots.append((None, full))
            else:  # sparse slot: only the vertices that have a w-th neighbour
                self.slots.append((np.flatnonzero(has), neighbour))

    def _rings(self, vm: np.ndarray, iterations: int, ufunc) -> np.ndarray:
        """``iterations`` rings of ``ufunc`` (maximum/minimum) on a vertex-major array."""
        for _ in range(int(iterations)):  # rings of propagation
            out = vm.copy()
            for targets, neighbour in self.slots:  # neighbour slots (max valence), not vertices
                if targets is None:
                    ufunc(out, vm[neighbour], out=out)
                else:
                    out[targets] = ufunc(out[targets], vm[neighbour])
            vm = out
        return vm

    def propagate_vertex_major(self, vm: np.ndarray, iterations: int) -> np.ndarray:
        """Dilate (positive) or erode (negative) a vertex-major ``(V, F)`` array."""
        if iterations >= 0:
            return self._rings(vm, iterations, np.maximum)
        return self._rings(vm, -iterations, np.minimum)

    def _frame_major(self, values, iterations, ufunc):
        values = np.asarray(values)
        if values.shape[-1] != self.n_vertices:
            raise ValueError(
                f"values have {values.shape[-1]} vertices, the graph has {self.n_vertices}"
            )
        vm = np.ascontiguousarray(values.reshape(-1, self.n_vertices).T)
        return self._rings(vm, iterations, ufunc).T.reshape(values.shape)

    def dilate(self, values: np.ndarray, iterations: int = 1) -> np.ndarray:
        """Neighbourhood maximum, ``iterations`` times, batched over leading axes."""
        return self._frame_major(values, iterations, np.maximum)

    def erode(self, values: np.ndarray, iterations: int = 1) -> np.ndarray:
        """Neighbourhood minimum, ``iterations`` times, batched over leading axes."""
        return self._frame_major(values, iterations, np.minimum)

    def propagate(self, values: np.ndarray, iterations: int) -> np.ndarray:
        """Dilate for positive ``iterations``, erode for negative ones."""
        if iterations >= 0:
            return self.dilate(values, iterations)
        return self.erode(values, -iterations)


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


def _vertex_major_blocks(t: np.ndarray):
    """Yield ``(columns, contiguous (V, f) block)`` of frame-major ``(..., V)`` tension."""
    V = t.shape[-1]
    vm = t.reshape(-1, V).T  # a view; contiguous when t came from tension()
    step = max(1, _CHUNK_BYTES // max(1, V * vm.itemsize))
    for start in range(0, vm.shape[1], step):  # chunks of frames bound the temporaries
        cols = slice(start, start + step)
        yield cols, np.ascontiguousarray(vm[:, cols])


def _split(t, edges, params, graph, combine):
    """Shared driver of :func:`weights` and :func:`weights_addon` (vertex-major blocks)."""
    params = params or TensionParams()
    t = _check_t(t)
    V = t.shape[-1]
    n_frames = t.size // V if V else 0
    needs_graph = params.compression_iterations or params.expansion_iterations
    graph = _graph(edges, V, graph) if needs_graph else graph
    dtype = t.dtype if t.dtype in (np.float32, np.float64) else np.float64
    compression = np.empty((V, n_frames), dtype=dtype)
    expansion = np.empty((V, n_frames), dtype=dtype)
    for cols, block in _vertex_major_blocks(t.astype(dtype, copy=False)):
        compression[:, cols], expansion[:, cols] = combine(block, params, graph)
    return compression.T.reshape(t.shape), expansion.T.reshape(t.shape)


def _unit_clip(x, out=None):
    """``clip(x, 0, 1)`` (np.clip is several times slower than maximum/minimum here)."""
    out = np.maximum(x, 0.0, out=out)
    return np.minimum(out, 1.0, out=out)


def _paper_block(t, params, graph):
    tw = t * params.strength
    tw += params.bias
    if not (params.compression_iterations or params.expansion_iterations):
        # without propagation at most one of the two is non-zero, so net = tw clipped
        expansion = _unit_clip(np.negative(tw))
        return _unit_clip(tw, out=tw), expansion
    compression = _unit_clip(tw)
    expansion = _unit_clip(np.negative(tw))
    if params.compression_iterations:
        compression = graph.propagate_vertex_major(compression, params.compression_iterations)
    if params.expansion_iterations:
        expansion = graph.propagate_vertex_major(expansion, params.expansion_iterations)
    net = compression - expansion
    return _unit_clip(net), _unit_clip(np.negative(net, out=net), out=net)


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
    if not (params.compression_iterations or params.expansion_iterations) and (
        tension_jit.use_for(np.size(t))
    ):  # no propagation: one elementwise pass of the compiled kernel, frame-major
        t = _check_t(t)
        dtype = t.dtype if t.dtype in (np.float32, np.float64) else np.float64
        flat = np.ascontiguousarray(t.reshape(-1, t.shape[-1]), dtype=dtype)
        compression, expansion = tension_jit.split(flat, params.strength, params.bias)
        return compression.reshape(t.shape), expansion.reshape(t.shape)
    return _split(t, edges, params, graph, _paper_block)


#: The add-on's cut (``TENSION_PROPAGATION_THRESHOLD``): only ``|t| > 1e-3`` takes part.
ADDON_THRESHOLD = 1e-3


def _addon_propagate(graph, values, present, iterations, ufunc):
    """The add-on's ``propagate_tension`` of one sign's values on a vertex-major block.

    The add-on keeps a dict of the vertices taking part (``present``). Each iteration, every
    vertex in the dict takes ``ufunc`` of its value and those of its neighbours in the dict;
    a neighbour not yet in it joins with ``ufunc`` of 0 and those values. Absent vertices are
    carried as the identity of ``ufunc`` (-inf for maximum, +inf for minimum), so one
    iteration is one closed-neighbourhood ring of :class:`VertexGraph`.
    """
    if iterations == 0:
        return np.where(present, values, 0).astype(values.dtype, copy=False)
    absent = -np.inf if ufunc is np.maximum else np.inf
    y = np.where(present, values, absent).astype(values.dtype, copy=False)
    for _ in range(iterations):  # propagation iterations
        ring = graph._rings(y, 1, ufunc)
        joined = np.isinf(y)
        joined &= np.isfinite(ring)  # newcomers: absent, with a neighbour in the dict
        ufunc(ring, 0.0, out=ring, where=joined)
        y = ring
    y[np.isinf(y)] = 0.0
    return y


def _addon_cut(dtype) -> np.floating:
    """The threshold in ``dtype``: ``|t| > cut`` exactly when ``float(|t|) > 1e-3``."""
    cut = np.dtype(dtype).type(ADDON_THRESHOLD)
    if float(cut) > ADDON_THRESHOLD:  # float32(1e-3) lies above 1e-3: take the one below
        cut = np.nextafter(cut, cut.dtype.type(0))
    return cut


def _addon_block(t, params, graph):
    # the add-on compares Python floats (float64); the cut in t's dtype gives the same answer
    present = np.abs(t) > _addon_cut(t.dtype)
    n_x, n_c = params.expansion_iterations, params.compression_iterations
    if n_x or n_c:
        # stretch holds negative values: positive iterations take the minimum (more stretch)
        merged = _addon_propagate(
            graph, t, present & (t < 0), abs(n_x), np.minimum if n_x > 0 else np.maximum
        )
        merged += _addon_propagate(  # vertices in both sets get the sum
            graph, t, present & (t > 0), abs(n_c), np.maximum if n_c > 0 else np.minimum
        )
    else:
        merged = np.where(present, t, 0).astype(t.dtype, copy=False)
    merged *= params.strength
    compression = _unit_clip(merged - params.bias)
    expansion = _unit_clip(np.subtract(params.bias, merged, out=merged), out=merged)
    return compression, expansion


def weights_addon(t, edges, params: TensionParams | None = None, graph: VertexGraph | None = None):
    """The official Blender add-on's weighting, for comparison (see the module docstring).

    Same signature and outputs as :func:`weights`.
    """
    return _split(t, edges, params, graph, _addon_block)


def tension_weights(rest, deformed, edges, params: TensionParams | None = None, graph=None):
    """Raw tension and weights of a batch of frames in one pass (the fast path for renders).

    Parameters
    ----------
    rest : (V, 3) float
    deformed : (F, V, 3) float
    edges : (E, 2) int
    params : TensionParams
    graph : VertexGraph, optional

    Returns
    -------
    t, compression, expansion : (F, V) float (transposed views of vertex-major arrays)
    """
    deformed = np.asarray(deformed)
    dtype = np.float32 if deformed.dtype == np.float32 else np.float64
    t = TensionOperator(rest, edges, dtype)(deformed)
    compression, expansion = weights(t, edges, params, graph)
    return t, compression, expansion
