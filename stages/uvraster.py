"""Vectorised barycentric rasterisation of mesh attributes into UV (UDIM) textures.

Conventions
-----------
A texture is ``size`` x ``size`` texels for one UDIM tile. Tile ``t`` covers
``u in [tu, tu + 1)``, ``v in [tv, tv + 1)`` with ``tu = (t - 1001) % 10`` and
``tv = (t - 1001) // 10``. Texel ``(row r, col c)`` has its centre at::

    u = tu + (c + 0.5) / size
    v = tv + 1 - (r + 0.5) / size        # row 0 is the top of the image, v points up

A texel belongs to a triangle when its centre lies inside the triangle, with a tiny tolerance
(:data:`BARY_EPS`, in barycentric units) so that centres exactly on a shared edge are never
lost to rounding: a watertight triangulation leaves no cracks. Where triangles overlap
(including that tolerance band), the **highest triangle index wins**; this is guaranteed, not an
accident of evaluation order.

Everything is vectorised. Per triangle the candidate rows come from its bounding box; per
(triangle, row) the exact column span is solved from the three barycentric inequalities, so
candidates are almost exactly the covered texels; each candidate is then tested once more
directly. Triangles are processed in chunks so no temporary array holds much more than
``chunk_texels`` entries, which bounds memory for 4096 px textures.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "BARY_EPS",
    "tile_origin",
    "texel_centres",
    "barycentric_lookup",
    "rasterize",
    "pad_islands",
    "tension_preview",
]

#: Inside-test tolerance in barycentric units (a texel centre with every barycentric
#: coordinate ``>= -BARY_EPS`` is inside). ``1e-7`` of a triangle's altitude is far below a
#: texel yet far above the rounding error of the test.
BARY_EPS = 1e-7

# Triangles whose |2 * area| is below this fraction of their squared bounding-box extent are
# degenerate (collinear corners): their barycentrics are numerically meaningless, so skip them.
_DEGENERATE_REL = 1e-10

_DEFAULT_CHUNK = 4_000_000
# Working chunk actually used is min(chunk_texels, _WORK_CAP): measured ~1.5x faster at 4096 px
# than 4M-entry passes (cache-friendly temporaries), and it lowers peak memory further.
_WORK_CAP = 1 << 18


def tile_origin(tile: int) -> tuple[int, int]:
    """Lower-left UV corner ``(tu, tv)`` of a UDIM tile.

    Parameters
    ----------
    tile : int
        UDIM number, 1001..1999 (1001 is ``[0, 1)^2``, 1002 is ``u in [1, 2)``, 1011 is
        ``v in [1, 2)``).

    Returns
    -------
    (int, int)
        ``tu = (tile - 1001) % 10``, ``tv = (tile - 1001) // 10``.
    """
    t = int(tile)
    if t != tile or not 1001 <= t <= 1999:
        raise ValueError(f"UDIM tile must be an integer in 1001..1999, got {tile!r}")
    return (t - 1001) % 10, (t - 1001) // 10


def texel_centres(size: int, tile: int = 1001) -> tuple[np.ndarray, np.ndarray]:
    """UV coordinates of every texel centre of a tile.

    Parameters
    ----------
    size : int
        Texture resolution (texels per side).
    tile : int
        UDIM tile.

    Returns
    -------
    u, v : numpy.ndarray
        ``(size, size)`` float64 each: ``u[r, c] = tu + (c + 0.5) / size``,
        ``v[r, c] = tv + 1 - (r + 0.5) / size``.
    """
    size = _check_size(size)
    tu, tv = tile_origin(tile)
    k = (np.arange(size) + 0.5) / size
    u = np.broadcast_to(tu + k[None, :], (size, size)).copy()
    v = np.broadcast_to(tv + 1.0 - k[:, None], (size, size)).copy()
    return u, v


def _check_size(size) -> int:
    s = int(size)
    if s != size or s < 1:
        raise ValueError(f"texture size must be a positive integer, got {size!r}")
    return s


def _check_mesh(uvs, uv_tris) -> tuple[np.ndarray, np.ndarray]:
    uvs = np.asarray(uvs, dtype=np.float64)
    if uvs.ndim != 2 or uvs.shape[1] != 2:
        raise ValueError(f"uvs must have shape (T, 2), got {uvs.shape}")
    if not np.isfinite(uvs).all():
        raise ValueError("uvs hold NaN or infinite coordinates")
    tris = np.asarray(uv_tris)
    if tris.size == 0:
        tris = tris.reshape(0, 3)
    if tris.ndim != 2 or tris.shape[1] != 3:
        raise ValueError(f"uv_tris must have shape (M, 3), got {tris.shape}")
    if not np.issubdtype(tris.dtype, np.integer):
        raise ValueError(f"uv_tris must hold integer indices, got dtype {tris.dtype}")
    tris = tris.astype(np.int64)
    if tris.size and (tris.min() < 0 or tris.max() >= len(uvs)):
        raise ValueError(
            f"uv_tris index out of range [0, {len(uvs)}): min {tris.min()}, max {tris.max()}"
        )
    return uvs, tris


def _chunks(counts: np.ndarray, limit: int):
    """Split consecutive items into runs whose summed ``counts`` stay within ``limit``.

    A single item larger than ``limit`` forms a run by itself. Yields ``(start, stop)``.
    """
    n = len(counts)
    if n == 0:
        return
    cum = np.cumsum(counts, dtype=np.int64)
    start = 0
    while start < n:
        base = cum[start] - counts[start]
        stop = int(np.searchsorted(cum, base + limit, side="right"))
        stop = max(stop, start + 1)
        yield start, stop
        start = stop


def _triangle_setup(uvs, tris, size, tile):
    """Per-triangle pixel-space geometry for the triangles that can touch the tile.

    Returns the triangle ids kept, their vertex-0 pixel coordinates, the affine barycentric
    coefficients of ``l1`` and ``l2`` (``l_k = a_k (x - x0) + b_k (y - y0)``), and their
    inclusive candidate row ranges.
    """
    tu, tv = tile_origin(tile)
    # Pixel coordinates: x = column coordinate, y = row coordinate (texel centres at k + 0.5).
    px = (uvs[:, 0] - tu) * size
    py = (tv + 1.0 - uvs[:, 1]) * size
    x = px[tris]  # (M, 3)
    y = py[tris]
    x0, y0 = x[:, 0], y[:, 0]
    e1x, e1y = x[:, 1] - x0, y[:, 1] - y0
    e2x, e2y = x[:, 2] - x0, y[:, 2] - y0
    det = e1x * e2y - e2x * e1y

    xmin, xmax = x.min(axis=1), x.max(axis=1)
    ymin, ymax = y.min(axis=1), y.max(axis=1)
    ext = np.maximum(xmax - xmin, ymax - ymin)
    margin = 2.0 * BARY_EPS * 2.0 * ext + 1e-9
    # Candidate texels have centres k + 0.5 within the (slightly widened) bounding box.
    c_lo = np.ceil(np.clip(xmin - margin - 0.5, -1.0, size))
    c_hi = np.floor(np.clip(xmax + margin - 0.5, -1.0, size))
    r_lo = np.ceil(np.clip(ymin - margin - 0.5, -1.0, size))
    r_hi = np.floor(np.clip(ymax + margin - 0.5, -1.0, size))
    r_lo = np.maximum(r_lo, 0).astype(np.int64)
    r_hi = np.minimum(r_hi, size - 1).astype(np.int64)
    c_lo = np.maximum(c_lo, 0)
    c_hi = np.minimum(c_hi, size - 1)

    keep = (
        (np.abs(det) > _DEGENERATE_REL * ext * ext)
        & (r_hi >= r_lo)
        & (c_hi >= c_lo)
        & np.isfinite(det)
    )
    ids = np.flatnonzero(keep)
    inv = 1.0 / det[ids]
    # l1 = ((x - x0) e2y - e2x (y - y0)) / det ; l2 = (e1x (y - y0) - (x - x0) e1y) / det
    a1, b1 = e2y[ids] * inv, -e2x[ids] * inv
    a2, b2 = -e1y[ids] * inv, e1x[ids] * inv
    return ids, x0[ids], y0[ids], a1, b1, a2, b2, r_lo[ids], r_hi[ids]


def _row_spans(setup, nrows, g0, g1, size):
    """Level 1 of :func:`_lookup_flat`: the column span of each (triangle, row) item.

    ``setup`` is :func:`_triangle_setup`'s tuple, ``[g0, g1)`` the kept triangles of this
    group. Returns ``(item_t, row, c0, ncols, ia1, ia2, id1, id2)`` for the items whose span
    holds a texel centre (None when none does); along a row the barycentrics are
    ``l = a x + d``.
    """
    ids, x0, y0, a1, b1, a2, b2, r_lo, r_hi = setup
    eps = BARY_EPS
    cnt = nrows[g0:g1]
    n_items = int(cnt.sum())
    item_t = np.repeat(np.arange(g0, g1), cnt)  # index into the kept-triangle arrays
    first = np.cumsum(cnt) - cnt
    row = np.repeat(r_lo[g0:g1] - first, cnt) + np.arange(n_items)
    # Along this row the barycentrics are affine in x: l = a x + d.
    dy = row + 0.5 - y0[item_t]
    ia1, ia2 = a1[item_t], a2[item_t]
    ix0 = x0[item_t]
    id1 = b1[item_t] * dy - ia1 * ix0
    id2 = b2[item_t] * dy - ia2 * ix0
    ia0 = -(ia1 + ia2)
    id0 = 1.0 - id1 - id2
    # Solve a x + d >= -eps for each of the three coordinates -> column interval.
    lo = np.full(n_items, -np.inf)
    hi = np.full(n_items, np.inf)
    for a, d in ((ia0, id0), (ia1, id1), (ia2, id2)):
        with np.errstate(divide="ignore", invalid="ignore"):
            bound = (-eps - d) / a
        pos, neg = a > 0, a < 0
        lo = np.where(pos, np.maximum(lo, bound), lo)
        hi = np.where(neg, np.minimum(hi, bound), hi)
        # a == 0: the coordinate is constant along the row; it either always passes or
        # never does.
        flat_fail = (a == 0) & (d < -eps)
        hi = np.where(flat_fail, -np.inf, hi)
    # Widen a hair so the span is conservative; the direct test below decides.
    slack = 1e-6
    c0 = np.ceil(np.clip(lo - slack - 0.5, -1.0, size)).astype(np.int64)
    c1 = np.floor(np.clip(hi + slack - 0.5, -1.0, size)).astype(np.int64)
    c0 = np.maximum(c0, 0)
    c1 = np.minimum(c1, size - 1)
    ncols = np.maximum(c1 - c0 + 1, 0)
    has = ncols > 0
    if not has.any():
        return None
    return (item_t[has], row[has], c0[has], ncols[has], ia1[has], ia2[has], id1[has], id2[has])


def _scatter_run(spans, s0, s1, ids, size, out):
    """Level 2 of :func:`_lookup_flat`: test the texels of items ``[s0, s1)`` and write them.

    ``spans`` is :func:`_row_spans`' tuple, ``out`` the ``(tri_flat, bary_flat)`` pair; the
    highest triangle index wins a texel, whatever the order of evaluation.
    """
    item_t, row, c0, ncols, ia1, ia2, id1, id2 = spans
    tri_flat, bary_flat = out
    eps = BARY_EPS
    k = ncols[s0:s1]
    n = int(k.sum())
    first = np.cumsum(k) - k
    local = np.arange(n) - np.repeat(first, k)  # column offset within the item's span
    col = np.repeat(c0[s0:s1], k) + local
    del local
    xc = col + 0.5
    l1 = np.repeat(ia1[s0:s1], k) * xc
    l1 += np.repeat(id1[s0:s1], k)
    l2 = np.repeat(ia2[s0:s1], k) * xc
    l2 += np.repeat(id2[s0:s1], k)
    del xc
    l0 = 1.0 - l1
    l0 -= l2
    inside = l0 >= -eps
    inside &= l1 >= -eps
    inside &= l2 >= -eps
    sel = np.flatnonzero(inside)
    del inside
    lin = np.repeat(row[s0:s1] * size, k)[sel] + col[sel]
    tri = np.repeat(ids[item_t[s0:s1]].astype(np.int32), k)[sel]
    np.maximum.at(tri_flat, lin, tri)
    win = tri_flat[lin] == tri
    if not win.all():
        sel, lin = sel[win], lin[win]
    bary_flat[lin, 0] = l0[sel]
    bary_flat[lin, 1] = l1[sel]
    bary_flat[lin, 2] = l2[sel]


def _lookup_flat(uvs, tris, size, tile, chunk_texels):
    """Core pass: flat ``(size*size,)`` triangle ids and ``(size*size, 3)`` barycentrics."""
    if int(chunk_texels) < 1:
        raise ValueError(f"chunk_texels must be >= 1, got {chunk_texels!r}")
    # Passes much larger than the CPU caches are slower, not faster: cap the working size.
    limit = min(int(chunk_texels), _WORK_CAP)
    tri_flat = np.full(size * size, -1, dtype=np.int32)
    bary_flat = np.zeros((size * size, 3), dtype=np.float32)
    if len(tris) == 0:
        return tri_flat, bary_flat
    if len(tris) > np.iinfo(np.int32).max:
        raise ValueError("too many triangles for int32 triangle ids")

    setup = _triangle_setup(uvs, tris, size, tile)
    r_lo, r_hi = setup[7], setup[8]
    nrows = r_hi - r_lo + 1
    # Level 1: groups of triangles with a bounded number of (triangle, row) items (each item
    # carries ~a dozen float64 temporaries, hence the smaller bound).
    for g0, g1 in _chunks(nrows, max(1, limit // 8)):
        spans = _row_spans(setup, nrows, g0, g1, size)
        if spans is None:
            continue
        # Level 2: runs of items with at most ``limit`` candidate texels.
        for s0, s1 in _chunks(spans[3], limit):
            _scatter_run(spans, s0, s1, setup[0], size, (tri_flat, bary_flat))
    return tri_flat, bary_flat


def barycentric_lookup(
    uvs, uv_tris, size: int, tile: int = 1001, chunk_texels: int = _DEFAULT_CHUNK
) -> tuple[np.ndarray, np.ndarray]:
    """Find, for every texel of a tile, the triangle covering its centre and its barycentrics.

    Parameters
    ----------
    uvs : array_like
        ``(T, 2)`` UV coordinates.
    uv_tris : array_like
        ``(M, 3)`` integer indices into ``uvs``.
    size : int
        Texture resolution (texels per side).
    tile : int
        UDIM tile to rasterise; triangles that do not reach it are ignored, triangles that
        straddle tiles contribute their part.
    chunk_texels : int
        Upper bound on the number of candidate texels (and of triangle rows) processed at
        once (the pass size used is ``min(chunk_texels, 2**18)``), so temporaries stay at
        a few hundred bytes times this whatever the texture size. Results do not depend on
        it.

    Returns
    -------
    tri_index : numpy.ndarray
        ``(size, size)`` int32, the covering triangle (highest index where several do), -1
        where none does.
    bary : numpy.ndarray
        ``(size, size, 3)`` float32 barycentric coordinates ``(l0, l1, l2)`` of the texel
        centre with respect to corners ``uv_tris[tri_index]`` (summing to 1; each
        ``>= -BARY_EPS``), zero where uncovered.
    """
    size = _check_size(size)
    tile_origin(tile)
    uvs, tris = _check_mesh(uvs, uv_tris)
    tri_flat, bary_flat = _lookup_flat(uvs, tris, size, tile, chunk_texels)
    return tri_flat.reshape(size, size), bary_flat.reshape(size, size, 3)


def rasterize(
    uvs,
    uv_tris,
    values,
    size: int,
    tile: int = 1001,
    chunk_texels: int = _DEFAULT_CHUNK,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rasterise per-vertex or per-corner values into a UV texture.

    Parameters
    ----------
    uvs : array_like
        ``(T, 2)`` UV coordinates.
    uv_tris : array_like
        ``(M, 3)`` integer indices into ``uvs``.
    values : array_like
        ``(T,)`` or ``(T, C)``: one value per UV vertex, interpolated barycentrically; or
        ``(M, 3, C)``: one value per triangle corner (may be discontinuous across seams).
    size : int
        Texture resolution (texels per side).
    tile : int
        UDIM tile to rasterise.
    chunk_texels : int
        Bound on temporary array sizes (see :func:`barycentric_lookup`).

    Returns
    -------
    image : numpy.ndarray
        ``(size, size, C)`` float32 (C = 1 for 1-D ``values``), zero where uncovered.
    coverage : numpy.ndarray
        ``(size, size)`` bool, texels whose centre lies in some triangle.
    tri_index : numpy.ndarray
        ``(size, size)`` int32 covering triangle, -1 outside.
    """
    size = _check_size(size)
    tile_origin(tile)
    uvs, tris = _check_mesh(uvs, uv_tris)
    vals = np.asarray(values)
    if vals.ndim == 1:
        vals = vals[:, None]
    if vals.ndim == 2:
        if vals.shape[0] != len(uvs):
            raise ValueError(
                f"per-vertex values must have shape (T, C) with T = {len(uvs)}, got {vals.shape}"
            )
        per_corner = False
    elif vals.ndim == 3:
        if vals.shape[:2] != (len(tris), 3):
            raise ValueError(
                f"per-corner values must have shape (M, 3, C) with M = {len(tris)}, "
                f"got {vals.shape}"
            )
        per_corner = True
    else:
        raise ValueError(f"values must be (T,), (T, C) or (M, 3, C), got shape {vals.shape}")
    vals = vals.astype(np.float64)
    nch = vals.shape[-1]

    tri_flat, bary_flat = _lookup_flat(uvs, tris, size, tile, chunk_texels)
    # (M, 3, C) value at each triangle corner, so each texel needs a single gather.
    corner_vals = vals if per_corner else vals[tris]
    image = np.zeros((size * size, nch), dtype=np.float32)
    step = max(1, min(int(chunk_texels), _WORK_CAP) // (3 * nch))
    for s in range(0, size * size, step):
        idx = s + np.flatnonzero(tri_flat[s : s + step] >= 0)
        cv = np.take(corner_vals, tri_flat[idx], axis=0)  # (n, 3, C)
        b = np.take(bary_flat, idx, axis=0).astype(np.float64)  # (n, 3)
        image[idx] = np.einsum("nk,nkc->nc", b, cv)
    tri_index = tri_flat.reshape(size, size)
    return image.reshape(size, size, nch), tri_index >= 0, tri_index


_NEIGHBOURS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))


def _pad_inputs(image, coverage, iterations):
    """:func:`pad_islands`' inputs checked: ``(H, W, C)`` image, ``(H, W)`` bool coverage and
    whether the image was 2-D."""
    img = np.asarray(image)
    squeeze = img.ndim == 2
    if squeeze:
        img = img[:, :, None]
    if img.ndim != 3:
        raise ValueError(f"image must be (H, W) or (H, W, C), got shape {np.shape(image)}")
    cov = np.asarray(coverage, dtype=bool)
    h, w, nch = img.shape
    if nch == 0:
        raise ValueError(f"image has no channels, shape {img.shape}")
    if cov.shape != (h, w):
        raise ValueError(f"coverage shape {cov.shape} does not match image shape {img.shape}")
    if iterations is not None and (int(iterations) != iterations or iterations < 0):
        raise ValueError(f"iterations must be a non-negative integer or None, got {iterations!r}")
    return img, cov, squeeze


def _fill_ring(frontier, state, work, offsets):
    """Fill the texels of ``frontier`` with the mean of their covered neighbours, in place.

    ``state`` and ``work`` are :func:`pad_islands`' flat padded arrays, ``offsets`` the flat
    neighbour offsets. Returns the next ring (sorted), already queued in ``state``.
    """
    nch = work.shape[1]
    # Row gathers/scatters through np.take and a one-item-per-texel void view: ~3x faster than
    # 2-D fancy indexing.
    work_rows = work.view(np.dtype((np.void, 4 * nch))).reshape(-1)
    total = np.zeros((len(frontier), nch), dtype=np.float32)
    count = np.zeros(len(frontier), dtype=np.int32)
    ring = []
    for off in offsets:
        lin = frontier + off
        st = np.take(state, lin)
        total += np.take(work, lin, axis=0)
        count += st == 1
        new = lin[st == 0]  # unique within one offset; queued at once, so never twice
        state[new] = 3
        ring.append(new)
    total /= count[:, None]
    work_rows[frontier] = total.view(work_rows.dtype).reshape(-1)
    state[frontier] = 1
    return np.sort(np.concatenate(ring), kind="stable")  # merges the 8 sorted runs


def pad_islands(image, coverage, iterations: int | None = 8) -> np.ndarray:
    """Dilate UV islands outward so filtering across seams does not bleed in black.

    Each iteration fills every uncovered texel that has at least one covered 8-neighbour
    with the mean of its covered 8-neighbours, then counts it as covered: the islands grow by
    one ring per iteration. Work is proportional to the texels filled (only the frontier is
    visited), so ``iterations=None`` is cheap even on large sparse textures.

    Parameters
    ----------
    image : array_like
        ``(H, W)`` or ``(H, W, C)`` texture.
    coverage : array_like
        ``(H, W)`` bool, texels holding valid data.
    iterations : int or None
        Number of rings to grow; ``None`` grows until every texel reachable from a covered
        one is filled.

    Returns
    -------
    numpy.ndarray
        New float32 array of the same shape as ``image``; covered texels keep their values,
        texels out of reach keep theirs too.
    """
    img, cov, squeeze = _pad_inputs(image, coverage, iterations)
    h, w, nch = img.shape
    # Work on a copy with a one-texel border so neighbour offsets need no bounds checks.
    # state: 0 uncovered, 1 covered, 2 border (never filled), 3 queued (current/next ring).
    pw = w + 2
    state = np.full((h + 2, pw), 2, dtype=np.int8)
    state[1:-1, 1:-1] = cov
    state = state.reshape(-1)
    # Uncovered texels hold 0 in ``work``, so summing all 8 neighbours sums the covered ones.
    work = np.zeros((h + 2, pw, nch), dtype=np.float32)
    np.copyto(work[1:-1, 1:-1], img, where=cov[:, :, None], casting="unsafe")
    work = work.reshape(-1, nch)
    offsets = [dr * pw + dc for dr, dc in _NEIGHBOURS]

    # Initial frontier: uncovered texels with a covered 8-neighbour.
    grown = np.zeros((h + 2, pw), dtype=bool)
    for dr, dc in _NEIGHBOURS:
        grown[1 + dr : 1 + dr + h, 1 + dc : 1 + dc + w] |= cov
    frontier = np.flatnonzero(grown.reshape(-1) & (state == 0))
    del grown
    state[frontier] = 3

    done = 0
    while len(frontier) and (iterations is None or done < iterations):
        frontier = _fill_ring(frontier, state, work, offsets)
        done += 1

    filled = (state.reshape(h + 2, pw)[1:-1, 1:-1] == 1) & ~cov
    out = img.astype(np.float32, copy=True)
    out[filled] = work.reshape(h + 2, pw, nch)[1:-1, 1:-1][filled]
    return out[:, :, 0] if squeeze else out


def tension_preview(compression, expansion) -> np.ndarray:
    """Colour a tension map: compression in red, expansion in green, black at zero.

    Parameters
    ----------
    compression, expansion : array_like
        ``(H, W)`` or ``(H, W, 1)`` maps in ``[0, 1]`` (clipped).

    Returns
    -------
    numpy.ndarray
        ``(H, W, 3)`` float32 RGB: ``R = compression``, ``G = expansion``, ``B = 0``.
    """
    comp = np.asarray(compression, dtype=np.float32)
    expa = np.asarray(expansion, dtype=np.float32)
    if comp.ndim == 3 and comp.shape[2] == 1:
        comp = comp[:, :, 0]
    if expa.ndim == 3 and expa.shape[2] == 1:
        expa = expa[:, :, 0]
    if comp.ndim != 2 or comp.shape != expa.shape:
        raise ValueError(
            f"compression and expansion must be matching (H, W) maps, got shapes "
            f"{np.shape(compression)} and {np.shape(expansion)}"
        )
    rgb = np.zeros(comp.shape + (3,), dtype=np.float32)
    rgb[:, :, 0] = np.clip(np.nan_to_num(comp), 0.0, 1.0)
    rgb[:, :, 1] = np.clip(np.nan_to_num(expa), 0.0, 1.0)
    return rgb
