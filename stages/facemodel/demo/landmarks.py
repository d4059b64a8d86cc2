"""Landmarks, region masks and UVs of the demo skin, from its grid and rest parameters."""

from __future__ import annotations

import numpy as np

from stages.facemodel.demo.profiles import RHO, V_HAIR, V_MOUTH, X_EYE, X_MOUTH, Y_BROW


def _nearest(theta, v, candidates, targets):
    """Candidate vertices nearest to target points in feature coordinates.

    Parameters
    ----------
    theta, v : (V,) float
        Azimuth and rest row parameter of every vertex.
    candidates : (C,) int
    targets : (n, 2) float
        Target ``(X, v)`` points (``X = RHO * theta``).

    Returns
    -------
    (n,) int64
    """
    targets = np.asarray(targets, dtype=np.float64)
    dx = RHO * theta[candidates][None, :] - targets[:, :1]
    dv = v[candidates][None, :] - targets[:, 1:]
    return candidates[np.argmin(dx * dx + dv * dv, axis=1)]


def _landmarks(lay, v_rest, template):
    """iBUG 68 landmark vertices, (68,) int64 (the right side mirrors the left)."""
    th = lay.theta0
    skin = np.flatnonzero(lay.side == 0)  # off the slits: the lid / lip points are set below
    lm = np.full(68, -1, dtype=np.int64)
    # jaw line 8 (chin) .. 16 (left ear), mirrored to 0..7
    phi = np.linspace(0.0, 0.5 * np.pi, 9)
    jaw = np.stack([RHO * 1.3 * np.sin(phi), -1.2 - 9.6 * np.cos(phi) ** 1.6], axis=1)
    lm[8:17] = _nearest(th, v_rest, skin, jaw)
    # left brow 22 (inner) .. 26 (outer), on the arch of the brow region
    bx = np.array([1.25, 2.3, 3.35, 4.4, 5.4])
    brow = np.stack([bx, Y_BROW - 0.45 * ((bx - 3.2) / 2.2) ** 2], axis=1)
    lm[22:27] = _nearest(th, v_rest, skin, brow)
    # nose bridge 27..29, nostril base 33..35 (33 under the tip, 35 at the left wing)
    lm[27:30] = _nearest(th, v_rest, skin, [[0.0, 0.45], [0.0, -0.7], [0.0, -1.9]])
    lm[33:36] = _nearest(th, v_rest, skin, [[0.0, -4.55], [0.65, -4.35], [1.3, -4.05]])
    center = np.flatnonzero((lay.col == lay.nc // 2) & (v_rest > -4.0) & (v_rest < -2.0))
    lm[30] = center[np.argmax(template[center, 2])]  # nose tip: the most forward point
    # left eye 42..47 on the lid chains (inner corner, upper 1/3, 2/3, outer, lower 2/3, 1/3)
    up, lo = lay.eyelids["upper_L"], lay.eyelids["lower_L"]
    n = len(up) - 1
    a, b = int(round(n / 3)), int(round(2 * n / 3))
    lm[42:48] = [up[0], up[a], up[b], up[-1], lo[b], lo[a]]
    # outer lip: 51 top centre, 52 / 53 upper left, 54 left corner (just outside the slit end),
    # 55 / 56 lower left, 57 bottom centre
    corner = lay.lips_upper[-1]
    lm[54] = np.flatnonzero((lay.row == lay.mouth_row) & (lay.col == lay.col[corner] + 1))[0]
    upper_lip = [[0.0, 0.82], [0.62, 0.9], [1.4, 0.6]]
    lower_lip = [[1.4, -0.75], [0.7, -1.0], [0.0, -1.05]]
    lm[51:54] = _nearest(th, v_rest - V_MOUTH, skin, upper_lip)
    lm[55:58] = _nearest(th, v_rest - V_MOUTH, skin, lower_lip)
    # inner lip: 64 left corner, 63 / 62 upper, 65 / 66 lower (62, 66 centre)
    up, lo = lay.lips_upper, lay.lips_lower
    n = len(up) - 1
    mid, q = n // 2, int(round(3 * n / 4))
    lm[62], lm[63], lm[64] = up[mid], up[q], up[-1]
    lm[65], lm[66] = lo[q], lo[mid]
    # the right side: mirror images of the left
    pairs = {k: 16 - k for k in range(9, 17)}
    pairs.update({22 + k: 21 - k for k in range(5)})
    pairs.update({35: 31, 34: 32})
    pairs.update({42: 39, 43: 38, 44: 37, 45: 36, 46: 41, 47: 40})
    pairs.update({52: 50, 53: 49, 54: 48, 55: 59, 56: 58})
    pairs.update({63: 61, 64: 60, 65: 67})
    left, right = np.array(list(pairs.items())).T
    lm[right] = lay.mirror[lm[left]]
    assert (lm >= 0).all()
    return lm


def _regions(lay, v_rest):
    """Vertex masks (V,) bool for :data:`stages.facemodel.model.REGION_NAMES`."""
    th, X, Y = lay.theta0, RHO * lay.theta0, v_rest
    jaw_line = -11.0 + 2.6 * np.sin(np.clip(np.abs(th), 0.0, 0.5 * np.pi)) ** 2
    neck = Y < jaw_line
    face = ~neck & (np.abs(th) < 1.45) & (Y < V_HAIR)
    hockey = face & ((np.abs(X) / 6.3) ** 3 + (np.abs(Y + 1.3) / 9.0) ** 3 < 1.0)
    eyes = ((np.abs(X) - X_EYE) / 2.4) ** 2 + ((Y - 0.05) / 1.5) ** 2 < 1.0
    brow_y = Y_BROW - 0.45 * ((np.abs(X) - 3.2) / 2.2) ** 2
    brows = (np.abs(Y - brow_y) < 0.45) & (np.abs(X) > 1.0) & (np.abs(X) < 5.7)
    d = Y - V_MOUTH
    lat = np.clip(1.0 - (X / (X_MOUTH + 0.25)) ** 2, 0.0, None)
    lips = (d < 0.9 * np.sqrt(lat) + 0.02) & (d > -1.05 * np.sqrt(lat) - 0.02) & (lat > 0)
    return {
        "face": face,
        "hockey": hockey,
        "neck": neck,
        "eyes": eyes & face,
        "lips": lips & face,
        "brows": brows & face,
        "skin": np.ones(lay.n_vertices, dtype=bool),
    }


def _uvs(lay, v_rest):
    """Cylindrical UVs in tile 1001: u from the column, v from the (opened) row, (V, 2)."""
    u = np.interp(lay.theta0, lay.theta, np.linspace(0.0, 1.0, lay.nc))
    w = np.interp(v_rest, lay.rows, np.linspace(0.0, 1.0, lay.nr))
    return 0.01 + 0.98 * np.stack([u, w], axis=-1)
