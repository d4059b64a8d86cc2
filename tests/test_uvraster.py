"""Tests for stages.uvraster (vectorised barycentric rasterisation into UV textures)."""

from __future__ import annotations

import numpy as np
import pytest

from stages.uvraster import (
    barycentric_lookup,
    pad_islands,
    rasterize,
    tension_preview,
    texel_centres,
    tile_origin,
)

QUAD_UVS = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
QUAD_TRIS = np.array([[0, 1, 2], [0, 2, 3]])


def jittered_grid(nx, ny, jitter=0.35, seed=0, origin=(0.0, 0.0)):
    """Triangulated ``nx`` x ``ny`` quad grid over a unit tile, interior vertices jittered."""
    rng = np.random.default_rng(seed)
    u, v = np.meshgrid(np.linspace(0, 1, nx + 1), np.linspace(0, 1, ny + 1))
    inner = (u > 0) & (u < 1) & (v > 0) & (v < 1)
    u[inner] += rng.uniform(-jitter, jitter, inner.sum()) / nx
    v[inner] += rng.uniform(-jitter, jitter, inner.sum()) / ny
    uvs = np.stack([u.ravel() + origin[0], v.ravel() + origin[1]], axis=1)
    idx = np.arange((ny + 1) * (nx + 1)).reshape(ny + 1, nx + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    # alternate the split diagonal so both edge orientations occur
    flip = (np.add.outer(np.arange(ny), np.arange(nx)) % 2).astype(bool)
    t1 = np.where(flip[..., None], np.stack([a, b, d], -1), np.stack([a, b, c], -1))
    t2 = np.where(flip[..., None], np.stack([b, c, d], -1), np.stack([a, c, d], -1))
    tris = np.concatenate([t1.reshape(-1, 3), t2.reshape(-1, 3)])
    return uvs, tris


def test_tile_origin_and_texel_centres():
    assert tile_origin(1001) == (0, 0)
    assert tile_origin(1002) == (1, 0)
    assert tile_origin(1010) == (9, 0)
    assert tile_origin(1011) == (0, 1)
    assert tile_origin(1023) == (2, 2)
    with pytest.raises(ValueError):
        tile_origin(1000)
    u, v = texel_centres(4, 1012)
    np.testing.assert_allclose(u[0], 1 + (np.arange(4) + 0.5) / 4)
    np.testing.assert_allclose(v[:, 0], 2 - (np.arange(4) + 0.5) / 4)  # row 0 = top


@pytest.mark.parametrize("size", [1, 7, 64])
def test_full_quad_linear_function_is_exact(size):
    values = np.stack([QUAD_UVS[:, 0], 3.0 * QUAD_UVS[:, 1] - 2.0 * QUAD_UVS[:, 0]], axis=1)
    image, coverage, tri = rasterize(QUAD_UVS, QUAD_TRIS, values, size)
    assert image.shape == (size, size, 2) and image.dtype == np.float32
    assert coverage.all()
    assert set(np.unique(tri)) <= {0, 1}
    u, v = texel_centres(size)
    np.testing.assert_allclose(image[:, :, 0], u, atol=1e-5)
    np.testing.assert_allclose(image[:, :, 1], 3 * v - 2 * u, atol=1e-5)


def test_one_dimensional_values_give_one_channel():
    image, coverage, _ = rasterize(QUAD_UVS, QUAD_TRIS, QUAD_UVS[:, 0], 16)
    assert image.shape == (16, 16, 1)
    u, _ = texel_centres(16)
    np.testing.assert_allclose(image[:, :, 0], u, atol=1e-6)


def test_orientation_v_up_row0_top():
    # triangle in the upper-left corner of the tile (v near 1, u near 0)
    uvs = np.array([[0.0, 1.0], [0.25, 1.0], [0.0, 0.75]])
    _, coverage, _ = rasterize(uvs, [[0, 1, 2]], np.ones(3), 8)
    assert coverage[0, 0] and not coverage[-1, 0] and not coverage[0, -1]
    assert coverage[:2, :2].sum() == 3  # centres (0.5,0.5),(0.5,1.5),(1.5,0.5) of 2x2 corner


@pytest.mark.parametrize("size", [200, 333])
def test_half_tile_triangle_area(size):
    uvs = np.array([[0.03, 0.05], [0.97, 0.11], [0.41, 0.99]])
    area = 0.5 * abs(np.cross(uvs[1] - uvs[0], uvs[2] - uvs[0]))
    _, coverage, tri = rasterize(uvs, [[0, 1, 2]], np.zeros(3), size)
    expected = area * size * size
    assert abs(coverage.sum() - expected) / expected < 0.01
    assert np.array_equal(coverage, tri == 0)


def test_clockwise_and_counter_clockwise_triangles_both_rasterise():
    uvs = np.array([[0.1, 0.1], [0.9, 0.2], [0.5, 0.9]])
    _, ccw, _ = rasterize(uvs, [[0, 1, 2]], np.zeros(3), 64)
    _, cw, _ = rasterize(uvs, [[0, 2, 1]], np.zeros(3), 64)
    assert ccw.sum() > 1000
    assert np.array_equal(ccw, cw)


@pytest.mark.parametrize("size", [64, 257, 1024])
def test_no_cracks_in_jittered_triangulation(size):
    uvs, tris = jittered_grid(37, 23)
    image, coverage, tri = rasterize(uvs, tris, uvs, size)
    assert coverage.all()
    assert tri.min() >= 0
    u, v = texel_centres(size)
    # uv itself is linear on each triangle, so interpolation reproduces the texel centres
    np.testing.assert_allclose(image[:, :, 0], u, atol=1e-5)
    np.testing.assert_allclose(image[:, :, 1], v, atol=1e-5)


def test_no_cracks_when_vertices_sit_on_texel_centres():
    # grid vertices exactly on texel centres: many centres lie exactly on shared edges/vertices
    size = 32
    k = (np.arange(size) + 0.5) / size
    g = np.concatenate([[0.0], k, [1.0]])
    u, v = np.meshgrid(g, g)
    uvs = np.stack([u.ravel(), v.ravel()], 1)
    n = len(g)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    tris = np.concatenate(
        [np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]
    )
    _, coverage, _ = rasterize(uvs, tris, np.zeros(len(uvs)), size)
    assert coverage.all()


def test_udim_tile_selection():
    uvs, tris = jittered_grid(5, 4, origin=(1.0, 0.0))  # fills u in [1, 2]: tile 1002
    _, cov_1001, tri_1001 = rasterize(uvs, tris, uvs, 32, tile=1001)
    assert not cov_1001.any() and (tri_1001 == -1).all()
    img, cov_1002, _ = rasterize(uvs, tris, uvs, 32, tile=1002)
    assert cov_1002.all()
    u, v = texel_centres(32, 1002)
    np.testing.assert_allclose(img[:, :, 0], u, atol=1e-5)
    np.testing.assert_allclose(img[:, :, 1], v, atol=1e-5)
    _, cov_1012, _ = rasterize(uvs, tris, uvs, 32, tile=1012)
    assert not cov_1012.any()


def test_triangle_straddling_tiles_is_split():
    uvs = np.array([[0.5, 0.2], [1.5, 0.2], [1.0, 0.8]])
    _, c1, _ = rasterize(uvs, [[0, 1, 2]], np.zeros(3), 100, tile=1001)
    _, c2, _ = rasterize(uvs, [[0, 1, 2]], np.zeros(3), 100, tile=1002)
    assert c1.any() and c2.any()
    assert c1[:, :50].sum() == 0 and c2[:, 50:].sum() == 0
    assert np.array_equal(c1[:, 50:], c2[:, :50][:, ::-1])  # mirror-symmetric triangle
    assert abs(c1.sum() + c2.sum() - 0.3 * 100 * 100) / (0.3 * 100 * 100) < 0.02


def test_per_corner_values_discontinuous_seam():
    # two triangles share the diagonal; per-corner values differ across it
    values = np.zeros((2, 3, 2))
    values[0] = [[1.0, 10.0], [1.0, 20.0], [1.0, 30.0]]
    values[1] = [[2.0, 10.0], [2.0, 30.0], [2.0, 40.0]]
    image, coverage, tri = rasterize(QUAD_UVS, QUAD_TRIS, values, 40)
    assert coverage.all()
    np.testing.assert_allclose(image[:, :, 0], np.where(tri == 0, 1.0, 2.0))
    assert (tri == 0).sum() > 700 and (tri == 1).sum() > 700
    # second channel: on each triangle the corner values define an affine field f = 10 + a u + b v:
    # triangle 0, corners (0,0),(1,0),(1,1) -> 10,20,30: a = 10, b = 10;
    # triangle 1, corners (0,0),(1,1),(0,1) -> 10,30,40: a = -10, b = 30.
    u, v = texel_centres(40)
    f0 = 10 + 10 * u + 10 * v
    f1 = 10 - 10 * u + 30 * v
    np.testing.assert_allclose(image[:, :, 1], np.where(tri == 0, f0, f1), atol=1e-4)


def test_barycentric_lookup_matches_rasterize():
    uvs, tris = jittered_grid(9, 7, seed=3)
    tri, bary = barycentric_lookup(uvs, tris, 50)
    assert tri.dtype == np.int32 and bary.dtype == np.float32
    assert bary.shape == (50, 50, 3)
    np.testing.assert_allclose(bary.sum(axis=-1), 1.0, atol=1e-6)
    assert bary.min() >= -1e-6
    # reconstruct uv from corners and barycentrics
    corners = uvs[tris[tri]]  # (50, 50, 3, 2)
    rec = np.einsum("rck,rckd->rcd", bary, corners)
    u, v = texel_centres(50)
    np.testing.assert_allclose(rec[..., 0], u, atol=1e-5)
    np.testing.assert_allclose(rec[..., 1], v, atol=1e-5)
    vals = np.random.default_rng(0).random((len(uvs), 3))
    image, coverage, tri2 = rasterize(uvs, tris, vals, 50)
    assert np.array_equal(tri, tri2)
    np.testing.assert_allclose(image, np.einsum("rck,rckd->rcd", bary, vals[tris[tri]]), atol=1e-5)


def test_outside_texels_are_empty():
    uvs = np.array([[0.2, 0.2], [0.4, 0.2], [0.2, 0.4]])
    image, coverage, tri = rasterize(uvs, [[0, 1, 2]], np.full(3, 5.0), 32)
    _, bary = barycentric_lookup(uvs, [[0, 1, 2]], 32)
    assert coverage.any() and not coverage.all()
    assert (image[~coverage] == 0).all() and (tri[~coverage] == -1).all()
    assert (bary[~coverage] == 0).all()
    np.testing.assert_allclose(image[coverage], 5.0)


def test_overlap_highest_index_wins():
    uvs = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    big = [0, 1, 2]
    tris = np.array([big, [1, 3, 2], big, [1, 3, 2], big])  # 0, 2, 4 identical
    _, coverage, tri = rasterize(uvs, tris, np.zeros(4), 32, chunk_texels=50)
    assert coverage.all()
    assert set(np.unique(tri)) == {3, 4}
    for chunk in (10, 100, 10**7):
        assert np.array_equal(rasterize(uvs, tris, np.zeros(4), 32, chunk_texels=chunk)[2], tri)


@pytest.mark.parametrize("chunk", [1, 7, 100, 5000])
def test_chunking_is_identical(chunk):
    uvs, tris = jittered_grid(13, 11, seed=7)
    rng = np.random.default_rng(1)
    big = np.array([[0.05, 0.1], [0.9, 0.3], [0.3, 0.95]])  # overlapping large triangle
    uvs = np.concatenate([uvs, big])
    n = len(uvs)
    tris = np.concatenate([tris[: len(tris) // 2], [[n - 3, n - 2, n - 1]], tris[len(tris) // 2 :]])
    vals = rng.random((len(uvs), 2))
    ref = rasterize(uvs, tris, vals, 96, chunk_texels=10**9)
    got = rasterize(uvs, tris, vals, 96, chunk_texels=chunk)
    for a, b in zip(ref, got, strict=True):
        assert np.array_equal(a, b)
    corner_vals = rng.random((len(tris), 3, 1))
    ref = rasterize(uvs, tris, corner_vals, 96, chunk_texels=10**9)
    got = rasterize(uvs, tris, corner_vals, 96, chunk_texels=chunk)
    for a, b in zip(ref, got, strict=True):
        assert np.array_equal(a, b)


def test_degenerate_and_empty_inputs():
    uvs = np.array([[0.1, 0.1], [0.5, 0.5], [0.9, 0.9], [0.2, 0.8]])
    _, coverage, _ = rasterize(uvs, [[0, 1, 2]], np.zeros(4), 16)  # collinear
    assert not coverage.any()
    _, coverage, _ = rasterize(uvs, [[0, 0, 3]], np.zeros(4), 16)  # repeated vertex
    assert not coverage.any()
    image, coverage, tri = rasterize(uvs, np.zeros((0, 3), int), np.zeros((4, 3)), 8)
    assert image.shape == (8, 8, 3) and not coverage.any() and (tri == -1).all()


def test_invalid_inputs():
    with pytest.raises(ValueError, match="out of range"):
        rasterize(QUAD_UVS, [[0, 1, 4]], np.zeros(4), 8)
    with pytest.raises(ValueError, match="per-vertex"):
        rasterize(QUAD_UVS, QUAD_TRIS, np.zeros((3, 1)), 8)
    with pytest.raises(ValueError, match="per-corner"):
        rasterize(QUAD_UVS, QUAD_TRIS, np.zeros((3, 3, 1)), 8)
    with pytest.raises(ValueError, match="NaN"):
        rasterize(np.full((3, 2), np.nan), [[0, 1, 2]], np.zeros(3), 8)
    with pytest.raises(ValueError, match="size"):
        rasterize(QUAD_UVS, QUAD_TRIS, np.zeros(4), 0)
    with pytest.raises(ValueError, match="tile"):
        rasterize(QUAD_UVS, QUAD_TRIS, np.zeros(4), 8, tile=7)


def test_tiny_triangles_hit_at_most_their_texel():
    # triangles far smaller than a texel around texel centres are still found (or not) sanely
    size = 64
    u, v = texel_centres(size)
    centres = np.stack([u[10:20, 10:20].ravel(), v[10:20, 10:20].ravel()], 1)
    d = 1e-4 / size
    uvs = np.concatenate([centres + [-d, -d], centres + [d, -d], centres + [0, d]])
    m = len(centres)
    tris = np.stack([np.arange(m), np.arange(m) + m, np.arange(m) + 2 * m], 1)
    _, coverage, tri = rasterize(uvs, tris, np.zeros(len(uvs)), size)
    assert coverage.sum() == m
    assert coverage[10:20, 10:20].all()
    np.testing.assert_array_equal(tri[10:20, 10:20].ravel(), np.arange(m))


def test_pad_islands_one_ring_per_iteration():
    image = np.zeros((11, 11, 2), dtype=np.float32)
    coverage = np.zeros((11, 11), dtype=bool)
    image[5, 5] = [3.0, -1.0]
    coverage[5, 5] = True
    for it in range(0, 6):
        out = pad_islands(image, coverage, iterations=it)
        filled = np.zeros((11, 11), dtype=bool)
        filled[5 - it : 6 + it, 5 - it : 6 + it] = True
        np.testing.assert_array_equal(out[filled], np.broadcast_to([3.0, -1.0], (filled.sum(), 2)))
        np.testing.assert_array_equal(out[~filled], 0.0)
    assert image[5, 4, 0] == 0.0  # input untouched


def test_pad_islands_mean_of_covered_neighbours_and_keeps_covered():
    rng = np.random.default_rng(0)
    image = rng.random((6, 7)).astype(np.float32)
    coverage = np.zeros((6, 7), dtype=bool)
    coverage[2, 2] = coverage[2, 4] = coverage[3, 3] = True
    out = pad_islands(image, coverage, iterations=1)
    assert out.shape == image.shape
    np.testing.assert_array_equal(out[coverage], image[coverage])
    # (2, 3) touches all three covered texels
    np.testing.assert_allclose(out[2, 3], image[[2, 2, 3], [2, 4, 3]].mean(), rtol=1e-6)
    # (1, 1) touches only (2, 2)
    assert out[1, 1] == image[2, 2]
    # (0, 0) is two rings away: unchanged
    assert out[0, 0] == image[0, 0]


def test_pad_islands_until_done():
    image = np.zeros((40, 50, 3), dtype=np.float32)
    coverage = np.zeros((40, 50), dtype=bool)
    image[3, 4] = [1, 2, 3]
    coverage[3, 4] = True
    image[30:33, 40:45] = [4, 5, 6]
    coverage[30:33, 40:45] = True
    out = pad_islands(image, coverage, iterations=None)
    assert (out.sum(axis=-1) > 0).all()
    np.testing.assert_array_equal(out[0, 0], [1, 2, 3])
    np.testing.assert_array_equal(out[-1, -1], [4, 5, 6])
    np.testing.assert_array_equal(out[coverage], image[coverage])
    # no coverage at all: nothing reachable, returned unchanged
    np.testing.assert_array_equal(pad_islands(image, np.zeros_like(coverage), None), image)


def test_pad_islands_after_rasterize_fills_gutter():
    uvs = np.array([[0.2, 0.2], [0.8, 0.2], [0.5, 0.8]])
    image, coverage, _ = rasterize(uvs, [[0, 1, 2]], np.full((3, 1), 0.7), 64)
    padded = pad_islands(image, coverage, iterations=4)
    grown = padded[:, :, 0] > 0
    assert grown.sum() > coverage.sum()
    np.testing.assert_allclose(padded[grown], 0.7, rtol=1e-6)


def test_tension_preview_colours():
    comp = np.array([[0.0, 1.0], [0.5, 2.0]])
    expa = np.array([[0.0, 0.0], [0.25, -1.0]])
    rgb = tension_preview(comp, expa)
    assert rgb.shape == (2, 2, 3) and rgb.dtype == np.float32
    np.testing.assert_array_equal(rgb[0, 0], [0, 0, 0])
    np.testing.assert_array_equal(rgb[0, 1], [1, 0, 0])
    np.testing.assert_array_equal(rgb[1, 0], [0.5, 0.25, 0])
    np.testing.assert_array_equal(rgb[1, 1], [1, 0, 0])  # clipped
    assert tension_preview(comp[..., None], expa[..., None]).shape == (2, 2, 3)
    with pytest.raises(ValueError):
        tension_preview(comp, expa[:1])


def test_large_texture_rasterisation():
    """4096 px texture, ~20k triangles over the tile (timing measured, not asserted)."""
    uvs, tris = jittered_grid(140, 70, seed=11)
    assert 19_000 < len(tris) < 21_000
    image, coverage, tri = rasterize(uvs, tris, uvs, 4096)
    assert coverage.all()
    # spot-check exactness on a sparse sample of texels
    rows = np.arange(0, 4096, 97)
    u, v = texel_centres(4096)
    np.testing.assert_allclose(image[rows][:, rows, 0], u[rows][:, rows], atol=1e-5)
    np.testing.assert_allclose(image[rows][:, rows, 1], v[rows][:, rows], atol=1e-5)
