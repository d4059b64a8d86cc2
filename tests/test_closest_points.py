"""Exact closest points on triangle meshes (stages.register.geometry.SurfaceQuery).

Every answer is checked against brute force over all triangles, on coarse and fine meshes, with
query points near and far from the surface, for both searches (compiled and numpy); a
constructed coarse-scan case shows where the nearest-centroid heuristic (the ``k`` triangles
with the nearest centroids) goes wrong.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from stages.register import geometry
from stages.register.geometry import (
    SurfaceQuery,
    closest_points_on_triangles,
    triangle_bounding_spheres,
)
from stages.simulate.scan import subdivide


@pytest.fixture(params=["numba", "numpy"])
def search(request, monkeypatch):
    """Each test with the compiled search and with the numpy one."""
    monkeypatch.setenv(geometry.KERNEL_ENV, request.param)
    geometry._kernel.cache_clear()
    if request.param == "numba" and geometry._kernel() is None:
        pytest.skip("numba is not installed")
    yield request.param
    geometry._kernel.cache_clear()


def square_distances(x, y):
    """Row-wise squared distances, summed in coordinate order as SurfaceQuery sums them (so
    that ties, at corners and edges shared by triangles, are ties here too)."""
    d = x - y
    return (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) + d[:, 2] * d[:, 2]


def brute_force(vertices, tris, points, block=64):
    """Distance and triangle (lowest index among equals) of the closest point, over all tris."""
    a, b, c = (vertices[tris[:, i]] for i in range(3))
    K = len(tris)
    dist, tri = np.empty(len(points)), np.empty(len(points), dtype=np.int64)
    for s in range(0, len(points), block):  # blocks of query points bound the memory
        p = points[s : s + block]
        n = len(p)
        cp, _ = closest_points_on_triangles(
            np.repeat(p, K, axis=0), np.tile(a, (n, 1)), np.tile(b, (n, 1)), np.tile(c, (n, 1))
        )
        d2 = square_distances(cp, np.repeat(p, K, axis=0)).reshape(n, K)
        tri[s : s + n] = np.argmin(d2, axis=1)
        dist[s : s + n] = np.sqrt(d2[np.arange(n), tri[s : s + n]])
    return dist, tri


def nearest_centroid_heuristic(vertices, tris, points, k=8):
    """The closest point among the ``k`` triangles with the nearest centroids only."""
    _, cand = cKDTree(vertices[tris].mean(axis=1)).query(points, k=k)
    t = tris[cand.reshape(-1)]
    qq = np.repeat(points, k, axis=0)
    cp, _ = closest_points_on_triangles(qq, vertices[t[:, 0]], vertices[t[:, 1]], vertices[t[:, 2]])
    d2 = square_distances(cp, qq).reshape(len(points), k)
    best = np.argmin(d2, axis=1)
    return np.sqrt(d2[np.arange(len(points)), best]), cand[np.arange(len(points)), best]


def icosphere(levels: int):
    """Unit sphere: an icosahedron split ``levels`` times, vertices pushed onto the sphere."""
    g = (1 + 5**0.5) / 2
    v = np.array(
        [[-1, g, 0], [1, g, 0], [-1, -g, 0], [1, -g, 0], [0, -1, g], [0, 1, g]]
        + [[0, -1, -g], [0, 1, -g], [g, 0, -1], [g, 0, 1], [-g, 0, -1], [-g, 0, 1]],
        dtype=np.float64,
    )
    t = np.array(
        [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4]]
        + [[11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8]]
        + [[3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    )
    for _ in range(levels):
        v, t, _ = subdivide(v, t, np.zeros((len(t), 3, 2)))
    return v / np.linalg.norm(v, axis=1, keepdims=True), t


def bumpy_patch(rng, n: int):
    """An open height-field patch on ``[0, 1]^2`` with jittered, uneven triangles."""
    u, w = np.meshgrid(np.linspace(0, 1, n + 1) ** 1.5, np.linspace(0, 1, n + 1))
    xy = np.stack([u.ravel(), w.ravel()], 1)
    xy[:, :] += rng.uniform(-0.3, 0.3, xy.shape) / n * (0 < xy) * (xy < 1)
    z = 0.1 * np.sin(6 * xy[:, 0]) * np.cos(4 * xy[:, 1])
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    v00 = (i * (n + 1) + j).ravel()
    v01, v10, v11 = v00 + 1, v00 + n + 1, v00 + n + 2
    tris = np.concatenate([np.stack([v00, v10, v11], 1), np.stack([v00, v11, v01], 1)])
    return np.column_stack([xy, z]), tris


def query_points(rng, vertices, n: int, spread: float):
    """Points near the surface (jittered vertices) and far from it, inside and out."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    size = float(np.linalg.norm(hi - lo))
    near = vertices[rng.integers(0, len(vertices), n)] + rng.normal(0, 0.01 * size, (n, 3))
    far = rng.uniform(lo - spread * size, hi + spread * size, (n, 3))
    return np.concatenate([near, far])


def check_exact(vertices, tris, points, **kw):
    """SurfaceQuery against brute force; returns the largest relative distance error."""
    out = SurfaceQuery(vertices, tris, **kw).query(points)
    dist, tri = brute_force(vertices, tris, points)
    rel = np.abs(out["distance"] - dist) / np.maximum(dist, 1e-300)
    assert rel.max() <= 1e-9, rel.max()
    np.testing.assert_array_equal(out["tri"], tri)  # the same lowest index among equals
    corners = vertices[tris[out["tri"]]]
    np.testing.assert_allclose(np.einsum("mk,mkj->mj", out["bary"], corners), out["point"])
    np.testing.assert_allclose(np.linalg.norm(out["point"] - points, axis=1), out["distance"])
    np.testing.assert_allclose(np.linalg.norm(out["normal"], axis=1), 1.0)
    return float(rel.max())


@pytest.mark.parametrize("levels", [0, 1, 4])
def test_sphere_matches_brute_force(levels, search):
    rng = np.random.default_rng(levels)
    v, t = icosphere(levels)  # 20, 80 and 5120 triangles
    check_exact(v, t, query_points(rng, v, 300, spread=1.0))


def test_uneven_patch_matches_brute_force(search):
    rng = np.random.default_rng(7)
    v, t = bumpy_patch(rng, 40)  # 3200 triangles, sizes over a factor of ten, open boundary
    p = query_points(rng, v, 400, spread=0.5)
    check_exact(v, t, p)
    check_exact(v, t, p, k=1)


def test_mixed_sizes_match_brute_force(search):
    """Fine triangles beside huge and thin ones (the coarse parts of a scan)."""
    rng = np.random.default_rng(3)
    v, t = bumpy_patch(rng, 24)
    extra = np.array(
        [[-3.0, 0.5, 0.3], [4.0, 0.52, 0.3], [4.0, 0.5, 0.31], [0, 0, -2], [9, 0, -2], [0, 9, -2]]
    )
    tris = np.concatenate([t, len(v) + np.array([[0, 1, 2], [3, 4, 5]])])
    v = np.concatenate([v, extra])
    check_exact(v, tris, query_points(rng, v, 400, spread=0.3))


def test_the_nearest_centroid_heuristic_misses_a_long_thin_triangle(search):
    """A coarse-scan case: one long thin triangle crosses above a patch of small ones.

    Its centroid lies far off to the side, so the 8 triangles with the nearest centroids are
    all small ones of the patch below, which the heuristic returns; the thin triangle is
    nearer.
    """
    u, w = np.meshgrid(np.linspace(0, 1, 21), np.linspace(0, 1, 21))
    grid = np.column_stack([u.ravel(), w.ravel(), np.zeros(u.size)])
    i, j = np.meshgrid(np.arange(20), np.arange(20), indexing="ij")
    v00 = (i * 21 + j).ravel()
    small = np.concatenate(
        [np.stack([v00, v00 + 21, v00 + 22], 1), np.stack([v00, v00 + 22, v00 + 1], 1)]
    )
    thin = np.array([[-20.0, 0.5, 0.1], [40.0, 0.5, 0.1], [40.0, 0.55, 0.1]])
    vertices = np.concatenate([grid, thin])
    tris = np.concatenate([small, [[441, 442, 443]]])
    points = np.array([[0.5, 0.51, 0.3], [0.25, 0.51, 0.25], [0.7, 0.505, 0.35]])
    old, old_tri = nearest_centroid_heuristic(vertices, tris, points)
    new = SurfaceQuery(vertices, tris).query(points)
    exact, exact_tri = brute_force(vertices, tris, points)
    assert (old_tri != 800).all()  # the heuristic stays on the patch ...
    np.testing.assert_allclose(old, points[:, 2], rtol=1e-12)  # ... straight below
    np.testing.assert_array_equal(new["tri"], 800)  # the thin triangle above is nearer
    np.testing.assert_allclose(new["distance"], exact, rtol=1e-12)
    np.testing.assert_allclose(new["distance"], points[:, 2] - 0.1, rtol=1e-9)
    assert (old > 1.4 * new["distance"]).all()


def test_ties_chunks_and_duplicates_are_deterministic(search):
    rng = np.random.default_rng(11)
    v, t = icosphere(2)
    tris = np.concatenate([t, t[::-1]])  # every triangle twice: the lower index must win
    p = query_points(rng, v, 200, spread=0.5)
    sq = SurfaceQuery(v, tris)
    whole, pieces = sq.query(p), sq.query(p, chunk=37)
    for key in whole:
        np.testing.assert_array_equal(whole[key], pieces[key])
    assert (whole["tri"] < len(t)).all()
    dist, tri = brute_force(v, tris, p)
    np.testing.assert_array_equal(whole["tri"], tri)


def test_bounding_spheres_hold_their_triangles():
    rng = np.random.default_rng(5)
    a, b, c = (rng.normal(size=(500, 3)) for _ in range(3))
    b[:50] = a[:50] + 1e-3 * (b[:50] - a[:50])  # slivers
    c[50:60] = a[50:60]  # degenerate
    centres, radii = triangle_bounding_spheres(a, b, c)
    w = rng.dirichlet(np.ones(3), size=(500, 20))  # points of every triangle
    pts = w[..., :1] * a[:, None] + w[..., 1:2] * b[:, None] + w[..., 2:] * c[:, None]
    assert (np.linalg.norm(pts - centres[:, None], axis=2) <= radii[:, None] * (1 + 1e-12)).all()
    longest = np.max([np.linalg.norm(x - y, axis=1) for x, y in ((a, b), (b, c), (c, a))], 0)
    assert (radii <= longest / np.sqrt(3) + 1e-12).all()  # the smallest enclosing ball


def test_both_searches_agree_bit_for_bit(monkeypatch):
    rng = np.random.default_rng(13)
    v, t = bumpy_patch(rng, 30)
    p = query_points(rng, v, 500, spread=1.0)
    answers = []
    for choice in ("numba", "numpy"):
        monkeypatch.setenv(geometry.KERNEL_ENV, choice)
        geometry._kernel.cache_clear()
        if choice == "numba" and geometry._kernel() is None:
            pytest.skip("numba is not installed")
        answers.append(SurfaceQuery(v, t).query(p))
    geometry._kernel.cache_clear()
    for key in answers[0]:
        np.testing.assert_array_equal(answers[0][key], answers[1][key])


def test_the_search_is_picked_by_the_environment(monkeypatch):
    monkeypatch.setenv(geometry.KERNEL_ENV, "numpy")
    geometry._kernel.cache_clear()
    assert SurfaceQuery(*icosphere(0))._compiled is None
    monkeypatch.setenv(geometry.KERNEL_ENV, "fortran")
    geometry._kernel.cache_clear()
    with pytest.raises(ValueError, match="CLOSEST_POINT_KERNEL"):
        SurfaceQuery(*icosphere(0))
    geometry._kernel.cache_clear()
