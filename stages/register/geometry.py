"""Vectorised geometry for registration: closest points on triangle meshes.

Everything works on triangle soups given as ``vertices (N, 3)`` and ``tris (K, 3)``; no Python
loop runs over vertices, triangles or query points (only over a few search rounds and chunks);
the exact search of :class:`SurfaceQuery` has a compiled form (numba) where that is installed.
"""

from __future__ import annotations

import functools
import os

import numpy as np
from scipy.spatial import cKDTree

from stages.mesh.normals import face_normals, vertex_normals
from stages.mesh.topology import boundary_vertex_mask

__all__ = [
    "SurfaceQuery",
    "closest_points_on_triangles",
    "face_normals",
    "triangle_bounding_spheres",
    "vertex_normals",
]


def _dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Row-wise dot products of (M, 3) arrays, summed in coordinate order.

    A fixed order (einsum's depends on its vector code) makes these bit for bit the sums of
    the compiled search, so both find the same triangle where distances tie.
    """
    return (u[:, 0] * v[:, 0] + u[:, 1] * v[:, 1]) + u[:, 2] * v[:, 2]


def closest_points_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray):
    """Closest point on triangle ``(a, b, c)`` to ``p``, row by row (Ericson, vectorised).

    Parameters
    ----------
    p, a, b, c : (M, 3) float

    Returns
    -------
    closest : (M, 3) float64
    bary : (M, 3) float64
        Barycentric coordinates of ``closest`` with respect to ``(a, b, c)``.
    """
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = _dot(ab, ap)
    d2 = _dot(ac, ap)
    bp = p - b
    d3 = _dot(ab, bp)
    d4 = _dot(ac, bp)
    cp = p - c
    d5 = _dot(ab, cp)
    d6 = _dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2

    M = len(p)
    bary = np.empty((M, 3))
    done = np.zeros(M, dtype=bool)

    def assign(mask, l0, l1, l2):
        m = mask & ~done
        bary[m, 0] = l0[m] if np.ndim(l0) else l0
        bary[m, 1] = l1[m] if np.ndim(l1) else l1
        bary[m, 2] = l2[m] if np.ndim(l2) else l2
        done[m] = True

    with np.errstate(divide="ignore", invalid="ignore"):
        one, zero = 1.0, 0.0
        assign((d1 <= 0) & (d2 <= 0), one, zero, zero)  # vertex a
        assign((d3 >= 0) & (d4 <= d3), zero, one, zero)  # vertex b
        assign((d6 >= 0) & (d5 <= d6), zero, zero, one)  # vertex c
        v = d1 / (d1 - d3)
        assign((vc <= 0) & (d1 >= 0) & (d3 <= 0), 1 - v, v, zero)  # edge ab
        w = d2 / (d2 - d6)
        assign((vb <= 0) & (d2 >= 0) & (d6 <= 0), 1 - w, zero, w)  # edge ac
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        assign((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), zero, 1 - w, w)  # edge bc
        denom = va + vb + vc
        v = vb / denom
        w = vc / denom
        assign(np.ones(M, dtype=bool), 1 - v - w, v, w)  # interior
    bad = ~np.isfinite(bary).all(axis=1)  # degenerate triangles: fall back to vertex a
    if bad.any():
        bary[bad] = (1.0, 0.0, 0.0)
    closest = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
    return closest, bary


def triangle_bounding_spheres(a: np.ndarray, b: np.ndarray, c: np.ndarray):
    """A small ball around every triangle: every point of triangle ``i`` lies in ball ``i``.

    The centre is the circumcentre of an acute triangle and the midpoint of the longest edge
    otherwise (the smallest enclosing ball); the radius is the largest centre-to-corner
    distance, measured rather than derived, so the ball holds the triangle (the convex hull of
    its corners) whatever rounding did to the centre.

    Parameters
    ----------
    a, b, c : (K, 3) float

    Returns
    -------
    centres : (K, 3) float64
    radii : (K,) float64
    """
    a, b, c = (np.asarray(x, dtype=np.float64) for x in (a, b, c))
    ab, ac, bc = b - a, c - a, c - b
    n = np.cross(ab, ac)
    lab, lac, lbc = (ab * ab).sum(1), (ac * ac).sum(1), (bc * bc).sum(1)
    with np.errstate(divide="ignore", invalid="ignore"):
        offset = np.cross(n, ab) * lac[:, None] + np.cross(ac, n) * lab[:, None]
        circum = a + offset / (2.0 * (n * n).sum(1)[:, None])
    longest = np.argmax(np.stack([lab, lac, lbc], 1), axis=1)[:, None]
    mid = np.where(longest == 0, a + b, np.where(longest == 1, a + c, b + c)) / 2.0
    acute = (
        (np.einsum("ij,ij->i", ab, ac) > 0)
        & (np.einsum("ij,ij->i", ab, bc) < 0)
        & (np.einsum("ij,ij->i", ac, bc) > 0)
        & np.isfinite(circum).all(1)
    )
    centres = np.where(acute[:, None], circum, mid)
    radii = np.sqrt(np.max([((p - centres) ** 2).sum(1) for p in (a, b, c)], axis=0))
    return centres, radii


def _split_balls(corners: np.ndarray, centres: np.ndarray, radii: np.ndarray, n: int):
    """Balls around the ``n * n`` parts of an ``n``-fold split of every triangle.

    Every part is a copy of its triangle scaled by ``1 / n`` (turned half a turn for the
    parts that point the other way), so its ball is the triangle's ball mapped alike.

    Parameters
    ----------
    corners : (K, 3, 3) float
    centres, radii : (K, 3), (K,) the triangles' balls
    n : int

    Returns
    -------
    centres : (K, n * n, 3)
    radii : (K,)
    """
    a = corners[:, 0]
    ab, ac = corners[:, 1] - a, corners[:, 2] - a
    u, v = np.divmod(np.arange(n * n), n)
    up, down = u + v < n, u + v < n - 1
    i = np.concatenate([u[up], u[down] + 1]).astype(np.float64)[None, :, None]
    j = np.concatenate([v[up], v[down] + 1]).astype(np.float64)[None, :, None]
    sign = np.concatenate([np.ones(up.sum()), -np.ones(down.sum())])[None, :, None]
    rel = (centres - a)[:, None, :]
    parts = a[:, None, :] + (i * ab[:, None, :] + j * ac[:, None, :] + sign * rel) / n
    return parts, radii / n


def _morton(cells: np.ndarray) -> np.ndarray:
    """Interleave the bits of three 21-bit integer coordinates (K, 3) into Morton codes (K,)."""
    out = np.zeros(len(cells), dtype=np.uint64)
    for axis in range(3):  # three axes, each spread with the usual bit masks
        x = cells[:, axis].astype(np.uint64) & np.uint64(0x1FFFFF)
        for shift, mask in (
            (32, 0x1F00000000FFFF),
            (16, 0x1F0000FF0000FF),
            (8, 0x100F00F00F00F00F),
            (4, 0x10C30C30C30C30C3),
            (2, 0x1249249249249249),
        ):
            x = (x | (x << np.uint64(shift))) & np.uint64(mask)
        out |= x << np.uint64(axis)
    return out


def _cylinder_bound(q, C, N, R, T, ball):
    """Lower bound of the distance from ``q`` (p, 3) to anything in each volume, row by row.

    A volume is the intersection of a cylinder (centre ``C``, unit axis ``N``, radius ``R``,
    half height ``T``) and a ball (centre ``C``, radius ``ball``); ``N = 0`` leaves the ball.
    """
    d = q - C
    h = np.einsum("ij,ij->i", d, N)
    lateral = np.linalg.norm(d - h[:, None] * N, axis=1)
    cyl = np.hypot(np.maximum(np.abs(h) - T, 0.0), np.maximum(lateral - R, 0.0))
    return np.maximum(cyl, np.linalg.norm(d, axis=1) - ball)


def _unit_normals(corners: np.ndarray) -> np.ndarray:
    """Unit normals of triangles (K, 3, 3); zero for degenerate ones."""
    n = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(length > 0, n / np.where(length > 0, length, 1.0), 0.0)


#: Environment variable that picks the search: ``numba`` (default when installed) or ``numpy``.
KERNEL_ENV = "CLOSEST_POINT_KERNEL"


def _hierarchy(corners, centres, radii, unit_normals, pad, branching: int = 8) -> dict:
    """A bounding-volume hierarchy of flat cylinders over the triangles, as flat node arrays.

    Triangles are sorted along a Morton curve of their ball centres; a node of level ``l``
    holds ``branching ** l`` consecutive sorted triangles (one root on top, the triangles as
    leaves). Every node is bounded by the cylinder around its mean normal and the ball around
    its mean centre that hold all its corners (:func:`~stages.register.kernels.extents`); a leaf by its triangle's
    disk (ball centre, unit normal, ball radius). Nodes are numbered from the root down, level
    by level; a node's children are ``first .. first + count - 1`` (none for a leaf, whose
    triangle is ``tri``).
    """
    K, B = len(corners), int(branching)
    lo = centres.min(axis=0)
    extent = float((centres.max(axis=0) - lo).max())
    cells = np.floor((centres - lo) / max(extent / (2**21 - 1), 1e-300)).astype(np.int64)
    order = np.argsort(_morton(np.clip(cells, 0, 2**21 - 1)), kind="stable")
    c, cs = np.ascontiguousarray(corners[order]), centres[order]
    area = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
    extents = _kernel()[1]  # built for the compiled search only
    levels, size = [], B
    while size < B * K:  # a handful of levels
        starts = np.arange(0, K, size)
        count = np.diff(np.append(starts, K))
        C = np.add.reduceat(cs, starts) / count[:, None]
        N = np.add.reduceat(area, starts)
        n = np.linalg.norm(N, axis=1, keepdims=True)
        N = np.where(n > 0, N / np.where(n > 0, n, 1.0), 0.0)
        R, T, ball = np.empty(len(C)), np.empty(len(C)), np.empty(len(C))
        extents(c, C, N, size, R, T, ball)
        levels.insert(0, (C, N, pad(R), pad(T), pad(ball)))
        size *= B
    r = radii[order]
    levels.append((cs, unit_normals[order], r, pad(np.zeros(K)), r))
    sizes = [len(lv[0]) for lv in levels]
    offsets = np.cumsum([0] + sizes)
    first, count = [], []
    for lv, n in enumerate(sizes):  # children: the next level, ``branching`` at a time
        if lv + 1 < len(sizes):
            j = np.arange(n)
            first.append(offsets[lv + 1] + j * B)
            count.append(np.minimum(B, sizes[lv + 1] - j * B))
        else:
            first.append(np.zeros(n, dtype=np.int64))
            count.append(np.zeros(n, dtype=np.int64))
    out = {key: np.concatenate([lv[i] for lv in levels]) for i, key in enumerate("CNRTb")}
    out["first"] = np.concatenate(first).astype(np.int64)
    out["count"] = np.concatenate(count).astype(np.int64)
    out["tri"] = np.concatenate([np.full(offsets[-2], -1), order]).astype(np.int64)
    out["leaf"] = np.empty(K, dtype=np.int64)
    out["leaf"][order] = offsets[-2] + np.arange(K)  # the leaf of every triangle
    return out


@functools.cache
def _kernel():
    """:func:`~stages.register.kernels.search` and :func:`~stages.register.kernels.extents`, or None where numba is missing or
    ``CLOSEST_POINT_KERNEL=numpy``."""
    choice = os.environ.get(KERNEL_ENV, "numba").strip().lower()
    if choice not in ("numba", "numpy"):
        raise ValueError(f"{KERNEL_ENV} must be 'numba' or 'numpy', got {choice!r}")
    if choice == "numpy":
        return None
    try:
        from . import kernels  # heavy: numba, only where the compiled search is used
    except ImportError:
        return None
    return kernels.search, kernels.extents


class _Balls:
    """Bounding balls of at most a common radius over the triangles of a mesh, in a k-d tree.

    ``rho`` is the median triangle radius. A triangle of radius ``r <= 4 rho`` is split
    ``ceil(r / rho)``-fold, one ball per part (:func:`_split_balls`); the rare larger ones
    are left to ``huge``, a tree of their own balls (None when there are none).
    """

    def __init__(self, corners, centres, radii, pad):
        rho = float(np.median(radii))
        if not rho > 0:
            rho = float(radii.max()) if radii.max() > 0 else 1.0
        fold = np.maximum(np.ceil(radii / rho), 1).astype(np.int64)
        owner, cs, rs = [np.flatnonzero(fold == 1)], [centres[fold == 1]], [radii[fold == 1]]
        for n in range(2, 5):  # at most 16 parts a triangle, each fold vectorised
            ids = np.flatnonzero(fold == n)
            c, r = _split_balls(corners[ids], centres[ids], radii[ids], n)
            owner.append(np.repeat(ids, n * n))
            cs.append(c.reshape(-1, 3))
            rs.append(np.repeat(r, n * n))
        self.owner = np.concatenate(owner)
        self.radii = pad(np.concatenate(rs))
        self.tree = cKDTree(np.concatenate(cs))
        self.R = float(self.radii.max()) if len(self.radii) else 0.0
        big = np.flatnonzero(fold > 4)
        self.huge = None
        if len(big):
            self.huge = (big, cKDTree(centres[big]), float(pad(radii[big]).max()))


class _Patches:
    """Small compact patches of a mesh's triangles, each bounded by a flat cylinder and a ball.

    Triangles are sorted along a Morton curve of their ball centres and cut into runs of at
    most ``size``, with a cut wherever the curve jumps. Each patch gets the cylinder around
    its mean normal and the ball around its mean centre that hold all its corners, padded for
    rounding. Patches are grouped in levels by ball radius (a few huge or stretched patches
    apart from the bulk), each level with a k-d tree over its centres.
    """

    def __init__(self, corners, centres, radii, pad, size: int = 8):
        K = len(corners)
        lo = centres.min(axis=0)
        extent = float((centres.max(axis=0) - lo).max())
        cells = np.floor((centres - lo) / max(extent / (2**21 - 1), 1e-300)).astype(np.int64)
        self.order = np.argsort(_morton(np.clip(cells, 0, 2**21 - 1)), kind="stable")
        cs, c = centres[self.order], corners[self.order]
        gap = np.r_[np.inf, np.linalg.norm(np.diff(cs, axis=0), axis=1)]
        cut = gap > 4.0 * float(np.median(radii))
        index = np.arange(K)
        run = np.maximum.accumulate(np.where(cut, index, 0))
        self.start = np.flatnonzero(cut | ((index - run) % size == 0))
        self.count = np.diff(np.append(self.start, K))
        self.size = size
        owner = np.repeat(np.arange(len(self.start)), self.count)
        self.C = np.add.reduceat(cs, self.start) / self.count[:, None]
        N = np.add.reduceat(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]), self.start)
        length = np.linalg.norm(N, axis=1, keepdims=True)
        self.N = np.where(length > 0, N / np.where(length > 0, length, 1.0), 0.0)
        d = c - self.C[owner][:, None, :]  # (K, 3 corners, 3)
        h = np.einsum("kij,kj->ki", d, self.N[owner])
        lateral = np.linalg.norm(d - h[..., None] * self.N[owner][:, None, :], axis=2)
        self.R = pad(np.maximum.reduceat(lateral.max(axis=1), self.start))
        self.T = pad(np.maximum.reduceat(np.abs(h).max(axis=1), self.start))
        self.ball = pad(np.maximum.reduceat(np.linalg.norm(d, axis=2).max(axis=1), self.start))
        med = float(np.median(self.ball))
        with np.errstate(divide="ignore", invalid="ignore"):
            level = np.ceil(np.log2(self.ball / (2.0 * med)))
        level = np.maximum(np.nan_to_num(level, nan=0.0, neginf=0.0, posinf=0.0), 0)
        self.levels = []
        for j in np.unique(level):  # the bulk and a few levels of huge patches
            ids = np.flatnonzero(level == j)
            self.levels.append((ids, cKDTree(self.C[ids]), float(self.ball[ids].max())))
        self.levels.sort(key=lambda lv: -len(lv[0]))

    def bound(self, q, patches):
        """Lower bound of the distance from ``q`` (p, 3) to the patches (p,)."""
        g = patches
        return _cylinder_bound(q, self.C[g], self.N[g], self.R[g], self.T[g], self.ball[g])

    def triangles(self, rows, patches):
        """Expand ``(row, patch)`` pairs to ``(row, triangle)`` pairs."""
        count = self.count[patches]
        offset = np.cumsum(count) - count
        pos = np.repeat(self.start[patches] - offset, count) + np.arange(int(count.sum()))
        return np.repeat(rows, count), self.order[pos]


class SurfaceQuery:
    """Exact closest points on a triangle mesh for batches of query points.

    SciPy has k-d trees but no bounding-volume hierarchy over triangles, so the exact search is
    built here, in two forms that give the same answers, bit for bit (both project as
    :func:`closest_points_on_triangles` does, with the same sums in the same order):

    * compiled (numba; the default where it is installed, ``CLOSEST_POINT_KERNEL=numpy`` in
      the environment turns it off): a hierarchy of flat bounding cylinders over the
      triangles (:func:`_hierarchy`), searched best first from the triangle with the nearest
      bounding-ball centre (:func:`~stages.register.kernels.search`);
    * vectorised numpy, on :class:`scipy.spatial.cKDTree` s. Every triangle, split where it is
      large, is covered by balls of at most a common radius ``R`` (:class:`_Balls`), and
      grouped with its neighbours into small patches bounded by flat cylinders
      (:class:`_Patches`).

      1. Near pass: the ``k`` balls with the nearest centres, then the ``2 k`` and the ``4 k``
         nearest: their triangles are projected unless their ball or plane is farther than
         the best distance ``d*`` so far. A triangle with no ball among the ``k`` nearest,
         the ``k``-th at ``D_k``, is at least ``D_k - R`` away, so a query is settled once
         ``d* < D_k - R`` (the few triangles too large to split are checked the same way on
         a tree of their own).
      2. Far pass, for the queries left (far from the surface, where many balls would be
         needed, or near large triangles): the same over the patches, their number doubling
         until settled, the most promising patch of a query first; patches and then
         triangles whose cylinder or ball is farther than ``d*`` are skipped.

    The result is the exact closest point; among equally close triangles the lowest index
    wins.

    Parameters
    ----------
    vertices : (N, 3) float
    tris : (K, 3) int
    k : int
        Candidate balls per query in the first round of the numpy search (the compiled search
        starts from the one nearest triangle).
    """

    def __init__(self, vertices: np.ndarray, tris: np.ndarray, k: int = 8):
        self.vertices = np.ascontiguousarray(vertices, dtype=np.float64)
        self.tris = np.ascontiguousarray(tris, dtype=np.int64)
        corners = self.vertices[self.tris]
        centres, radii = triangle_bounding_spheres(corners[:, 0], corners[:, 1], corners[:, 2])
        self._slack = 4e-12 * (float(np.abs(corners).max()) if corners.size else 0.0)

        def pad(r):  # a margin for rounding keeps every bound a bound
            return r * (1.0 + 1e-9) + self._slack

        self.centres, self.radii = centres, pad(radii)
        self.unit_normals = _unit_normals(corners)
        self.k = int(max(1, min(k, len(self.tris))))
        self._compiled = _kernel()
        if self._compiled is not None:
            self.hierarchy = _hierarchy(corners, centres, self.radii, self.unit_normals, pad)
            self.tree = cKDTree(centres)
        else:
            self.balls = _Balls(corners, centres, radii, pad)
            self.patches = _Patches(corners, centres, radii, pad)
            self.k = int(max(1, min(k, len(self.balls.owner))))
        self.vnormals = vertex_normals(self.vertices, self.tris)
        self.fnormals = face_normals(self.vertices, self.tris)
        self.boundary_vertices, self.tri_edge_boundary = boundary_vertex_mask(
            self.tris, len(self.vertices)
        )

    def flip_normals(self) -> None:
        """Turn the vertex and face normals around (a scan wound inwards)."""
        self.vnormals = -self.vnormals
        self.fnormals = -self.fnormals

    def query(self, points: np.ndarray, chunk: int = 131072, workers: int = -1) -> dict:
        """Closest surface point of every query point.

        Parameters
        ----------
        points : (M, 3) float
        chunk : int
            Query points per chunk; a search step holds at most about ``chunk * k``
            candidate pairs.
        workers : int
            Threads for the k-d tree queries.

        Returns
        -------
        dict with ``point`` (M, 3), ``distance`` (M,), ``tri`` (M,) int64, ``bary`` (M, 3),
        ``normal`` (M, 3) interpolated unit vertex normal, ``on_boundary`` (M,) bool (the
        closest point lies on a boundary edge or boundary corner of the mesh).
        """
        points = np.asarray(points, dtype=np.float64)
        if not np.isfinite(points).all():
            raise ValueError("query points must be finite")
        M = len(points)
        out = {
            "point": np.empty((M, 3)),
            "distance": np.empty(M),
            "tri": np.empty(M, dtype=np.int64),
            "bary": np.empty((M, 3)),
        }
        for s in range(0, M, chunk):  # chunks of query points bound the temporaries
            q = points[s : s + chunk]
            if self._compiled is not None:
                best = self._closest_compiled(q, workers)
            else:
                best = self._closest(q, max(1, chunk * self.k), workers)
            out["point"][s : s + len(q)] = best["point"]
            out["distance"][s : s + len(q)] = np.sqrt(best["d2"])
            out["tri"][s : s + len(q)] = best["tri"]
            out["bary"][s : s + len(q)] = best["bary"]
        tri, bary = out["tri"], out["bary"]
        n = np.einsum("mk,mkj->mj", bary, self.vnormals[self.tris[tri]])
        length = np.linalg.norm(n, axis=1, keepdims=True)
        out["normal"] = np.where(length > 1e-12, n / np.maximum(length, 1e-12), self.fnormals[tri])
        # on a boundary edge: the coordinate opposite that edge is (nearly) zero
        eps = 1e-6
        opposite = np.stack([bary[:, 2], bary[:, 0], bary[:, 1]], 1) <= eps  # edges 01, 12, 20
        out["on_boundary"] = (opposite & self.tri_edge_boundary[tri]).any(axis=1)
        return out

    def _closest_compiled(self, q: np.ndarray, workers: int) -> dict:
        """Exact closest points of ``q`` (m, 3) with the compiled search of the hierarchy."""
        h = self.hierarchy
        guess = self.tree.query(q, k=1, workers=workers)[1].astype(np.int64)
        res, tri = np.empty((len(q), 7)), np.empty(len(q), dtype=np.int64)
        nodes = tuple(h[key] for key in ("C", "N", "R", "T", "b", "first", "count", "tri", "leaf"))
        self._compiled[0](np.ascontiguousarray(q), self.vertices, self.tris, nodes, guess, res, tri)
        return {"d2": res[:, 6], "tri": tri, "point": res[:, :3], "bary": res[:, 3:6]}

    def _closest(self, q: np.ndarray, pairs: int, workers: int) -> dict:
        """Exact closest points of ``q`` (m, 3): the near pass, then the far pass."""
        m = len(q)
        best = {
            "d2": np.full(m, np.inf),
            "tri": np.full(m, -1, dtype=np.int64),
            "point": np.zeros((m, 3)),
            "bary": np.zeros((m, 3)),
        }
        todo, k, n = np.arange(m), self.k, len(self.balls.owner)
        seen = np.full(m, -1.0)  # balls nearer than this were dealt with in a past round
        far = np.zeros(0, dtype=np.int64)
        for _ in range(3):  # the near pass: k, 2 k, then 4 k balls
            step = max(1, pairs // k)
            settled = [
                self._ball_round(q, todo[s : s + step], k, best, seen, workers)
                for s in range(0, len(todo), step)
            ]
            todo = todo[~np.concatenate(settled)] if settled else todo
            k = min(2 * k, n)
            # far from the surface, many more balls would be needed: leave those to patches
            hopeless = np.sqrt(best["d2"][todo]) > 2.0 * self.balls.R
            far, todo = np.concatenate([far, todo[hopeless]]), todo[~hopeless]
        todo = np.concatenate([far, todo])
        if self.balls.huge is not None:  # the triangles too large to split
            done = np.setdiff1d(np.arange(m), todo)
            ids, tree, R = self.balls.huge
            dist, near = tree.query(q[done], k=1, workers=workers)
            t = ids[near]
            lb = _cylinder_bound(
                q[done],
                self.centres[t],
                self.unit_normals[t],
                self.radii[t],
                self._slack,
                self.radii[t],
            )
            near_enough = lb <= np.sqrt(best["d2"][done])
            if near_enough.any():
                self._take(q, done[near_enough], t[near_enough], best)
            ok = (np.sqrt(best["d2"][done]) < dist - R) | (len(ids) == 1)
            todo = np.union1d(todo, done[~ok])
        for j, level in enumerate(self.patches.levels):  # the far pass
            n = len(level[0])
            kp, rows = min(16 if j == 0 else 1, n), todo
            seen = np.full(m, -1.0)
            while len(rows):  # rounds: every round settles queries or doubles kp
                step = max(1, pairs // (kp * self.patches.size))
                settled = [
                    self._patch_round(q, rows[s : s + step], level, kp, best, seen, workers)
                    for s in range(0, len(rows), step)
                ]
                rows = rows[~np.concatenate(settled)]
                kp = min(2 * kp, n)
        return best

    def _ball_round(self, q, rows, k, best, seen, workers) -> np.ndarray:
        """Project ``q[rows]`` onto the triangles of the ``k`` nearest balls.

        Balls nearer than ``seen`` (the reach of the previous round) are skipped. Updates
        ``best`` and ``seen``; returns the rows (bool, like ``rows``) that no triangle with a
        ball beyond the ``k`` nearest can bring nearer.
        """
        balls, b = self.balls, len(rows)
        dist, near = balls.tree.query(q[rows], k=k, workers=workers)
        dist, near = dist.reshape(b, k), near.reshape(b, k)
        d = np.sqrt(best["d2"][rows])
        fresh = (dist >= seen[rows][:, None]) & (dist - balls.radii[near] <= d[:, None])
        ri, ci = np.nonzero(fresh & np.isfinite(d)[:, None])
        if len(ri):  # the plane of the triangle too, once a best distance is known
            s, t = near[ri, ci], balls.owner[near[ri, ci]]
            lb = _cylinder_bound(
                q[rows[ri]],
                balls.tree.data[s],
                self.unit_normals[t],
                balls.radii[s],
                self._slack,
                balls.radii[s],
            )
            fresh[ri, ci] = lb <= d[ri]
        cand = np.where(fresh, balls.owner[near], -1)
        cand.sort(axis=1)  # each triangle once per row, lowest index first
        keep = cand >= 0
        keep[:, 1:] &= cand[:, 1:] != cand[:, :-1]
        ri, ci = np.nonzero(keep)
        t = self.tris[cand[ri, ci]]
        qq = q[rows[ri]]
        cp, bary = closest_points_on_triangles(
            qq, self.vertices[t[:, 0]], self.vertices[t[:, 1]], self.vertices[t[:, 2]]
        )
        d2 = np.full((b, k), np.inf)
        d2[ri, ci] = _dot(cp - qq, cp - qq)
        pos = np.zeros((b, k), dtype=np.int64)
        pos[ri, ci] = np.arange(len(ri))
        col = np.argmin(d2, axis=1)  # the nearest, the lowest index among equals
        dmin, tn = d2[np.arange(b), col], cand[np.arange(b), col]
        db, tb = best["d2"][rows], best["tri"][rows]
        better = np.isfinite(dmin) & ((dmin < db) | ((dmin == db) & (tn < tb)))
        up, flat = rows[better], pos[better, col[better]]
        best["d2"][up] = dmin[better]
        best["tri"][up] = tn[better]
        best["point"][up] = cp[flat]
        best["bary"][up] = bary[flat]
        seen[rows] = dist[:, -1]
        if k >= len(balls.owner):
            return np.ones(b, dtype=bool)
        return np.sqrt(best["d2"][rows]) < dist[:, -1] - balls.R

    def _patch_round(self, q, rows, level, kp, best, seen, workers) -> np.ndarray:
        """Search the ``kp`` patches of one level with the nearest centres for ``q[rows]``.

        Patches nearer than ``seen`` (the reach of the previous round) are skipped. Updates
        ``best`` and ``seen``; returns the rows (bool, like ``rows``) that no triangle of a
        patch of the level beyond the ``kp`` nearest can bring nearer.
        """
        ids, tree, R = level
        b = len(rows)
        dist, near = tree.query(q[rows], k=kp, workers=workers)
        dist, near = dist.reshape(b, kp), ids[near.reshape(b, kp)]
        d = np.sqrt(best["d2"][rows])[:, None]
        ri, ci = np.nonzero((dist >= seen[rows][:, None]) & (dist - self.patches.ball[near] <= d))
        r, g = rows[ri], near[ri, ci]
        lb = self.patches.bound(q[r], g)
        ok = lb <= np.sqrt(best["d2"][r])
        r, g, lb = r[ok], g[ok], lb[ok]
        # best first: the most promising patch of each row, then the others against its result
        first = np.zeros(len(r), dtype=bool)
        if len(r):
            order = np.lexsort((lb, r))
            first[order[np.r_[True, r[order[1:]] != r[order[:-1]]]]] = True
        for part in (first, ~first):  # two steps
            keep = part & (lb <= np.sqrt(best["d2"][r]))
            self._search_patches(q, r[keep], g[keep], best)
        seen[rows] = dist[:, -1]
        if kp >= len(ids):
            return np.ones(b, dtype=bool)
        return np.sqrt(best["d2"][rows]) < dist[:, -1] - R

    def _search_patches(self, q, rows, patches, best) -> None:
        """Project ``q[rows]`` onto the triangles of ``patches`` (pairs) that may be nearer."""
        r, t = self.patches.triangles(rows, patches)
        lb = _cylinder_bound(
            q[r], self.centres[t], self.unit_normals[t], self.radii[t], self._slack, self.radii[t]
        )
        ok = lb <= np.sqrt(best["d2"][r])
        if ok.any():
            self._take(q, r[ok], t[ok], best)

    def _take(self, q, rows, tris, best) -> None:
        """Project ``q[rows]`` onto ``tris`` (pairs); keep per row the nearest, if nearer.

        Among equally near triangles the lowest index wins, so the result does not depend
        on the order in which the candidates come.
        """
        t = self.tris[tris]
        qq = q[rows]
        cp, bary = closest_points_on_triangles(
            qq, self.vertices[t[:, 0]], self.vertices[t[:, 1]], self.vertices[t[:, 2]]
        )
        d2 = _dot(cp - qq, cp - qq)
        order = np.lexsort((tris, d2, rows))  # by row, then distance, then triangle
        first = order[np.r_[True, rows[order[1:]] != rows[order[:-1]]]]
        r, dn, tn = rows[first], d2[first], tris[first]
        db, tb = best["d2"][r], best["tri"][r]
        better = (dn < db) | ((dn == db) & (tn < tb))
        up, pick = r[better], first[better]
        best["d2"][up] = dn[better]
        best["tri"][up] = tn[better]
        best["point"][up] = cp[pick]
        best["bary"][up] = bary[pick]
