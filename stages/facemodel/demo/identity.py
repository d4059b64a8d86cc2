"""Identity modes of the demo model: smooth, orthogonalised deltas of the base parameters.

The skin gets the modes directly; the mouth interior gets them at the parameters in front of
it, and each eyeball follows its socket rigidly (:func:`_rigid_follow`).
"""

from __future__ import annotations

import numpy as np

from stages.facemodel.demo.profiles import RHO, V_MOUTH, X_EYE, _bump_x, _gauss, _pair, _smoothstep


def _identity_modes(lay, base, points=None):
    """Smooth identity deltas of the base (unopened) parameters.

    Parameters
    ----------
    base : (V, 3) float64
        The surface at the base parameters (slits closed), used for directions and scales.
    points : tuple of four (n,) float arrays, optional
        ``(X, v, theta, x)`` of further points off the grid (feature coordinate, base row
        parameter, azimuth, x of the surface there): they get the same modes, moving as the
        skin at those parameters would.

    Returns
    -------
    names : list of str
    modes : (I, V, 3) float64
    point_modes : (I, n, 3) float64
        Only with ``points``.
    """
    raw = _identity_fields(RHO * lay.theta0, lay.v0, lay.theta0, base[:, 0])
    names = [f"id{i:02d}" for i in range(len(raw))]
    if points is None:
        return names, _orthogonalize(raw)
    modes, point_modes = _orthogonalize(raw, _identity_fields(*points))
    return names, modes, point_modes


def _identity_fields(X, Y, th, x):
    """The identity modes before orthogonalisation.

    Parameters
    ----------
    X, Y, th, x : (n,) float
        Feature coordinate, base row parameter, azimuth, and x of the base surface.

    Returns
    -------
    (I, n, 3) float64
    """
    V = len(X)
    radial = np.stack([np.sin(th), np.zeros(V), np.cos(th)], axis=-1)
    ex, ey, ez = np.eye(3)
    neck_w = 1.0 - _smoothstep(-10.5, -13.5, Y)  # 1 on the head, 0 down the neck
    return np.stack(
        [
            # head width
            0.42 * (x / 7.5)[:, None] * ex,
            # face length: the chin and lower face move down
            -0.55 * _smoothstep(1.0, -10.5, Y)[:, None] * ey,
            # jaw width
            0.45
            * (x / 6.0 * _smoothstep(-3.0, -8.5, Y) * (1.0 - _smoothstep(-11.0, -16.0, Y)))[:, None]
            * ex,
            # nose projection and length
            (0.5 * ez - 0.15 * ey) * (_gauss(X, 1.3) * _bump_x(Y, -5.2, -2.9, 1.5))[:, None],
            # nose width
            0.3 * (X * _gauss(X, 2.0) * _gauss(Y + 3.6, 1.2))[:, None] * ex,
            # brow ridge
            0.35 * (_gauss(Y - 1.9, 0.9) * np.exp(-((X / 5.0) ** 4)))[:, None] * radial,
            # cheek fullness
            0.5 * (_pair(X, 3.9, 1.7) * _gauss(Y + 3.8, 1.7))[:, None] * radial,
            # eye spacing
            0.3 * (np.tanh(X / 1.0) * _pair(X, X_EYE, 1.8) * _gauss(Y, 1.6))[:, None] * ex,
            # chin projection and height
            (0.45 * ez - 0.25 * ey) * (_gauss(X, 2.0) * _gauss(Y + 10.0, 1.4))[:, None],
            # forehead slope
            -0.6 * (_bump_x(Y, 2.5, 9.5, 15.5) * np.clip(np.cos(th), 0.0, None) ** 2)[:, None] * ez,
            # midface depth
            0.5 * (_gauss(X, 4.0) * _gauss(Y + 4.0, 4.0) * neck_w)[:, None] * ez,
            # lip fullness
            0.35 * (_gauss(X, 1.9) * _gauss(Y - V_MOUTH, 0.9))[:, None] * radial,
        ]
    )


def _orthogonalize(modes, *others):
    """Symmetric (Loewdin) orthogonalisation of (I, V, 3) modes, keeping each mode's norm.

    Of all orthogonal sets this one changes the modes least, so every mode keeps its meaning.
    Each of ``others`` (I, n, 3) is mapped by the same linear combination of modes, and
    returned after the orthogonalised modes.
    """
    flat = modes.reshape(len(modes), -1)
    norms = np.linalg.norm(flat, axis=1)
    w, U = np.linalg.eigh(flat @ flat.T)
    ortho = (U / np.sqrt(w)) @ U.T @ flat  # S^(-1/2) B: orthonormal rows
    out = (ortho * norms[:, None]).reshape(modes.shape)
    if not others:
        return out
    mapped = [
        (((U / np.sqrt(w)) @ U.T @ o.reshape(len(o), -1)) * norms[:, None]).reshape(o.shape)
        for o in others
    ]
    return (out, *mapped)


def _rigid_follow(anchor, anchor_deltas, points):
    """Deltas of points that move rigidly (to first order) with a set of anchor points.

    Per mode, the translation ``t`` and small rotation ``w`` (about the anchors' centroid ``c``)
    that best explain the anchors' deltas, ``delta_i ~ t + w x (a_i - c)`` in the least-squares
    sense, applied to the points.

    Parameters
    ----------
    anchor : (N, 3) float
    anchor_deltas : (I, N, 3) float
    points : (M, 3) float

    Returns
    -------
    (I, M, 3) float64
    """
    c = anchor.mean(axis=0)
    r = anchor - c
    zero = np.zeros(len(r))
    # w x r = -[r]_x w, with [r]_x w = r x w
    cross = np.stack(
        [
            np.stack([zero, -r[:, 2], r[:, 1]], -1),
            np.stack([r[:, 2], zero, -r[:, 0]], -1),
            np.stack([-r[:, 1], r[:, 0], zero], -1),
        ],
        axis=1,
    )
    design = np.concatenate([np.broadcast_to(np.eye(3), cross.shape), -cross], axis=2)
    rhs = np.asarray(anchor_deltas, np.float64).reshape(len(anchor_deltas), -1).T
    sol = np.linalg.lstsq(design.reshape(-1, 6), rhs, rcond=None)[0]  # (6, I)
    t, w = sol[:3].T, sol[3:].T
    return t[:, None, :] + np.cross(w[:, None, :], (points - c)[None])
