"""The compiled (numba) closest-point search of :class:`~stages.register.geometry.SurfaceQuery`.

Imported only where the compiled search is picked (``CLOSEST_POINT_KERNEL``), so the numba
import stays out of everything else. The functions run one query point after the other down the
flat node arrays of :func:`~stages.register.geometry._hierarchy`; their sums are written in
coordinate order so that they match the vectorised numpy search bit for bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["extents", "search"]

_jit = njit(nogil=True, cache=True, error_model="numpy")


@_jit
def extents(c, C, N, size, R, T, ball):
    """How far the corners of each node reach from its centre, written into ``R, T, ball``.

    Node ``j`` holds the triangles ``c[j * size : (j + 1) * size]`` (of (K, 3, 3) corners);
    ``R`` is the largest distance of one of their corners from the axis through ``C[j]``
    along ``N[j]``, ``T`` along that axis and ``ball`` from ``C[j]``.
    """
    for j in range(C.shape[0]):
        r2 = t = b2 = 0.0
        for k in range(j * size, min((j + 1) * size, c.shape[0])):
            for v in range(3):
                h = d2 = 0.0
                for i in range(3):
                    h += (c[k, v, i] - C[j, i]) * N[j, i]
                lat2 = 0.0
                for i in range(3):
                    d = c[k, v, i] - C[j, i]
                    lat2 += (d - h * N[j, i]) * (d - h * N[j, i])
                    d2 += d * d
                r2, t, b2 = max(r2, lat2), max(t, abs(h)), max(b2, d2)
        R[j], T[j], ball[j] = np.sqrt(r2), t, np.sqrt(b2)


@_jit
def _node_bound(p, nodes, c):
    """Lower bound of the distance from ``p`` to anything inside node ``c``'s cylinder and ball."""
    C, N, R, T, ball = nodes[0], nodes[1], nodes[2], nodes[3], nodes[4]
    h = lat2 = dd2 = 0.0
    for k in range(3):
        h += (p[k] - C[c, k]) * N[c, k]
    for k in range(3):
        d = p[k] - C[c, k]
        lat2 += (d - h * N[c, k]) * (d - h * N[c, k])
        dd2 += d * d
    hh, ll = max(abs(h) - T[c], 0.0), max(np.sqrt(lat2) - R[c], 0.0)
    return max(np.sqrt(hh * hh + ll * ll), np.sqrt(dd2) - ball[c])


@_jit
def _push_children(p, node, best, nodes, work, top):
    """Push the children of ``node`` nearer than ``sqrt(best)`` onto the stack, nearest on top.

    ``nodes`` is the hierarchy's tuple (see :func:`search`), ``work`` the scratch arrays
    ``(stack, bounds, cand, cand_lb)``. Returns the new top of the stack.
    """
    first, count = nodes[5], nodes[6]
    stack, bounds, cand, cand_lb = work
    m = 0
    for c in range(first[node], first[node] + count[node]):
        lbc = _node_bound(p, nodes, c)
        if not lbc > np.sqrt(best):
            j = m  # sorted, the farthest first
            while j > 0 and cand_lb[j - 1] < lbc:
                cand[j], cand_lb[j] = cand[j - 1], cand_lb[j - 1]
                j -= 1
            cand[j], cand_lb[j] = c, lbc
            m += 1
    for j in range(m):  # the nearest on top
        stack[top], bounds[top] = cand[j], cand_lb[j]
        top += 1
    return top


@_jit
def _barycentric(p, a, b, c):
    """Barycentric coordinates of the point of triangle ``(a, b, c)`` closest to ``p``.

    The regions and sums of :func:`~stages.register.geometry.closest_points_on_triangles`, in
    the same order; a degenerate triangle gives its first corner.
    """
    d1 = d2 = d3 = d4 = d5 = d6 = 0.0
    for k in range(3):
        ab, ac = b[k] - a[k], c[k] - a[k]
        d1 += ab * (p[k] - a[k])
        d2 += ac * (p[k] - a[k])
        d3 += ab * (p[k] - b[k])
        d4 += ac * (p[k] - b[k])
        d5 += ab * (p[k] - c[k])
        d6 += ac * (p[k] - c[k])
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    if d1 <= 0 and d2 <= 0:
        l0, l1, l2 = 1.0, 0.0, 0.0
    elif d3 >= 0 and d4 <= d3:
        l0, l1, l2 = 0.0, 1.0, 0.0
    elif d6 >= 0 and d5 <= d6:
        l0, l1, l2 = 0.0, 0.0, 1.0
    elif vc <= 0 and d1 >= 0 and d3 <= 0:
        v = d1 / (d1 - d3)
        l0, l1, l2 = 1 - v, v, 0.0
    elif vb <= 0 and d2 >= 0 and d6 <= 0:
        w = d2 / (d2 - d6)
        l0, l1, l2 = 1 - w, 0.0, w
    elif va <= 0 and (d4 - d3) >= 0 and (d5 - d6) >= 0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        l0, l1, l2 = 0.0, 1 - w, w
    else:
        v, w = vb / (va + vb + vc), vc / (va + vb + vc)
        l0, l1, l2 = 1 - v - w, v, w
    if not (np.isfinite(l0) and np.isfinite(l1) and np.isfinite(l2)):
        l0, l1, l2 = 1.0, 0.0, 0.0  # a degenerate triangle: its first corner
    return l0, l1, l2


@_jit
def search(q, V, tris, nodes, guess, out, out_tri):
    """Closest points of ``q`` (m, 3) down a hierarchy, one query after the other.

    ``nodes`` is the tuple ``(C, N, R, T, ball, first, count, tri, leaf)`` of the flat node
    arrays of :func:`~stages.register.geometry._hierarchy`.

    Best first: from the leaf of the first guess ``guess`` (a triangle per query) and the
    root, the children of a node nearer than the best distance so far are visited nearest
    first; a leaf is projected as :func:`_barycentric` does. ``out`` (m, 7) gets point,
    barycentric coordinates and squared distance, ``out_tri`` the triangle, the lowest index
    among equally near ones.
    """
    count, tri, leaf = nodes[6], nodes[7], nodes[8]
    stack = np.empty(1024, dtype=np.int64)
    bounds = np.empty(1024)
    work = (stack, bounds, np.empty(64, dtype=np.int64), np.empty(64))
    for i in range(q.shape[0]):
        p = q[i]
        best, best_t = np.inf, -1
        stack[0], bounds[0] = 0, 0.0  # the root, below the first guess
        stack[1], bounds[1] = leaf[guess[i]], 0.0
        top = 2
        while top > 0:
            top -= 1
            node, lb = stack[top], bounds[top]
            if lb > np.sqrt(best):
                continue
            if count[node] > 0:
                top = _push_children(p, node, best, nodes, work, top)
                continue
            t = tri[node]
            a, b, c = V[tris[t, 0]], V[tris[t, 1]], V[tris[t, 2]]
            l0, l1, l2 = _barycentric(p, a, b, c)
            x0 = l0 * a[0] + l1 * b[0] + l2 * c[0]
            x1 = l0 * a[1] + l1 * b[1] + l2 * c[1]
            x2 = l0 * a[2] + l1 * b[2] + l2 * c[2]
            dist2 = ((x0 - p[0]) * (x0 - p[0]) + (x1 - p[1]) * (x1 - p[1])) + (x2 - p[2]) * (
                x2 - p[2]
            )
            if dist2 < best or (dist2 == best and t < best_t):
                best, best_t = dist2, t
                out[i, 0], out[i, 1], out[i, 2] = x0, x1, x2
                out[i, 3], out[i, 4], out[i, 5], out[i, 6] = l0, l1, l2, dist2
        out_tri[i] = best_t
