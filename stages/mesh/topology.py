"""Mesh connectivity: edges, vertex adjacency (lists and sparse), boundary edges and loops,
and the uniform graph Laplacian: the one topology module of the package."""

from __future__ import annotations

import numpy as np

from .polygons import Polygons


def _half_edges(faces) -> tuple[np.ndarray, np.ndarray]:
    """Directed corner-to-next-corner edges of every face, shape (N,) each, in face order."""
    polys = Polygons.coerce(faces)
    return polys.indices, polys.indices[polys.next_corners()]


def _undirected_keys(a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    lo = np.minimum(a, b)
    hi = np.maximum(a, b)
    return lo * n + hi


def edges(faces) -> np.ndarray:
    """Unique undirected edges of polygon faces.

    Parameters
    ----------
    faces : Polygons or (F, k) int array

    Returns
    -------
    (E, 2) int64
        Every row sorted (``i < j``), rows sorted lexicographically. Consecutive corners of a
        face (including the last and the first) form an edge; repeated corners are ignored.
    """
    a, b = _half_edges(faces)
    keep = a != b
    a, b = a[keep], b[keep]
    if a.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    n = int(max(a.max(), b.max())) + 1
    keys = np.unique(_undirected_keys(a, b, n))
    return np.stack([keys // n, keys % n], axis=1)


def vertex_adjacency(edges: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Symmetric vertex adjacency in CSR form.

    Parameters
    ----------
    edges : (E, 2) int
        Undirected edges (duplicates and either orientation are accepted).
    n_vertices : int
        V; vertices without edges get empty rows.

    Returns
    -------
    indptr : (V + 1,) int64
    indices : (2E,) int64
        Neighbours of vertex ``v`` are ``indices[indptr[v]:indptr[v + 1]]``, ascending.
    """
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    e = e[e[:, 0] != e[:, 1]]
    if e.size and (e.min() < 0 or e.max() >= n_vertices):
        raise ValueError(f"edges refer to vertices outside 0..{n_vertices - 1}")
    src = np.concatenate([e[:, 0], e[:, 1]])
    dst = np.concatenate([e[:, 1], e[:, 0]])
    keys = np.unique(src * max(n_vertices, 1) + dst)
    src = keys // max(n_vertices, 1)
    indices = keys % max(n_vertices, 1)
    indptr = np.zeros(n_vertices + 1, dtype=np.int64)
    np.cumsum(np.bincount(src, minlength=n_vertices), out=indptr[1:])
    return indptr, indices.astype(np.int64)


def boundary_edges(faces) -> np.ndarray:
    """Edges used by exactly one face, oriented as in that face.

    Parameters
    ----------
    faces : Polygons or (F, k) int array

    Returns
    -------
    (B, 2) int64
        ``(a, b)`` where ``b`` follows ``a`` in the face, in face order.
    """
    a, b = _half_edges(faces)
    keep = a != b
    a, b = a[keep], b[keep]
    if a.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    n = int(max(a.max(), b.max())) + 1
    _, inverse, counts = np.unique(
        _undirected_keys(a, b, n), return_inverse=True, return_counts=True
    )
    once = counts[inverse.reshape(-1)] == 1
    return np.stack([a[once], b[once]], axis=1)


def boundary_loops(faces) -> list[np.ndarray]:
    """Closed chains of boundary edges (mesh border, holes such as eye or mouth openings).

    Parameters
    ----------
    faces : Polygons or (F, k) int array

    Returns
    -------
    list of (n,) int64
        Vertex chains following the face orientation, the first vertex not repeated. Each loop
        starts at its smallest vertex index and the loops are ordered by that vertex. Where
        boundaries touch at a vertex the walk takes the first unused boundary edge there; a
        chain that cannot be closed (non-manifold input) is returned open.
    """
    be = boundary_edges(faces)
    if be.shape[0] == 0:
        return []
    order = np.lexsort((be[:, 1], be[:, 0]))
    be = be[order]
    n = int(be.max()) + 1
    starts = np.searchsorted(be[:, 0], np.arange(n + 1)).tolist()
    src = be[:, 0].tolist()
    dst = be[:, 1].tolist()
    used = [False] * len(src)
    nxt_free = starts[:-1]  # next unused outgoing edge of every vertex (edges sorted by source)
    loops = []
    # a walk over boundary edges only (a few hundred on a face mesh), not over the mesh
    for h0 in range(len(src)):
        if used[h0]:
            continue
        chain = []
        h = h0
        while True:
            used[h] = True
            chain.append(src[h])
            v = dst[h]
            if v == src[h0]:
                break
            h = -1
            while nxt_free[v] < starts[v + 1]:
                cand = nxt_free[v]
                nxt_free[v] += 1
                if not used[cand]:
                    h = cand
                    break
            if h < 0:
                break
        loops.append(np.asarray(chain, dtype=np.int64))
    return loops


def _triangle_edge_keys(tris: np.ndarray, n: int) -> np.ndarray:
    """(3K,) undirected edge keys of the triangle edges (01, 12, 20), triangle-major per edge."""
    tris = np.asarray(tris)
    return _undirected_keys(tris[:, [0, 1, 2]].T.reshape(-1), tris[:, [1, 2, 0]].T.reshape(-1), n)


def edge_face_counts(tris: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Unique undirected edges of triangles and the number of triangles using each.

    Returns
    -------
    edges : (E, 2) int64
    counts : (E,) int64
    """
    keys, counts = np.unique(_triangle_edge_keys(tris, n_vertices), return_counts=True)
    return np.stack([keys // n_vertices, keys % n_vertices], 1), counts


def boundary_vertex_mask(tris: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertices on boundary edges and, per triangle, which of its edges are boundary edges.

    Parameters
    ----------
    tris : (K, 3) int
    n_vertices : int

    Returns
    -------
    vertex_mask : (N,) bool
    tri_edge_boundary : (K, 3) bool
        Column 0 is edge (v0, v1), 1 is (v1, v2), 2 is (v2, v0).
    """
    keys = _triangle_edge_keys(tris, n_vertices)
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    once = counts[inverse.reshape(-1)] == 1  # (3K,) edge-major
    K = len(tris)
    tri_edge = once.reshape(3, K).T
    mask = np.zeros(n_vertices, dtype=bool)
    a = tris[:, [0, 1, 2]][tri_edge]
    b = tris[:, [1, 2, 0]][tri_edge]
    mask[a] = True
    mask[b] = True
    return mask, tri_edge


def adjacency_matrix(edges: np.ndarray, n_vertices: int):
    """Symmetric vertex adjacency as a sparse matrix of ones (duplicate edges count once).

    Parameters
    ----------
    edges : (E, 2) int
    n_vertices : int

    Returns
    -------
    (V, V) scipy.sparse.csr_matrix, float64
    """
    import scipy.sparse as sp  # only where a sparse operator is built

    e = np.asarray(edges, dtype=np.int64)
    rows = np.concatenate([e[:, 0], e[:, 1]])
    cols = np.concatenate([e[:, 1], e[:, 0]])
    A = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_vertices, n_vertices))
    A.data[:] = 1.0  # duplicate edges count once
    return A


def uniform_laplacian(edges: np.ndarray, n_vertices: int):
    """Uniform graph Laplacian ``L = I - D^-1 A`` (rows of isolated vertices are zero).

    Parameters
    ----------
    edges : (E, 2) int
    n_vertices : int

    Returns
    -------
    (V, V) scipy.sparse.csr_matrix
    """
    import scipy.sparse as sp  # only where a sparse operator is built

    A = adjacency_matrix(edges, n_vertices)
    deg = np.asarray(A.sum(axis=1)).ravel()
    inv = np.where(deg > 0, 1.0 / np.maximum(deg, 1), 0.0)
    eye = sp.diags((deg > 0).astype(np.float64))
    return (eye - sp.diags(inv) @ A).tocsr()
