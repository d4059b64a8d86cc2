"""The demo head's quad grid: its sample axes, the eye and mouth slits, and the rest state.

:class:`_Layout` holds the grid, its doubled slit vertices, the left/right vertex map and the
quads; :func:`_rest_v` opens the slits into eyes and lips.
"""

from __future__ import annotations

import numpy as np

from stages.facemodel.demo.profiles import (
    RHO,
    THETA_EYE_IN,
    THETA_EYE_OUT,
    THETA_MAX,
    THETA_MOUTH,
    V_EYE,
    V_MAX,
    V_MIN,
    V_MOUTH,
    W_EYE,
    X_EYE,
    X_MOUTH,
    _gauss,
    _smoothstep,
)


def _axis(knots, spacing, n):
    """Monotone samples over ``knots[0]..knots[-1]`` with ``n`` intervals, containing every knot.

    The sample density follows ``1 / spacing(x)``; each interval between knots gets a share of
    the ``n`` intervals proportional to its integrated density (at least one).

    Returns
    -------
    (n + 1,) float64
    """
    knots = np.asarray(knots, dtype=np.float64)
    fine = [np.linspace(a, b, 1025) for a, b in zip(knots[:-1], knots[1:], strict=True)]
    cums = []
    for f in fine:
        dens = 1.0 / spacing(f)
        cums.append(np.concatenate([[0.0], np.cumsum(0.5 * (dens[1:] + dens[:-1]) * np.diff(f))]))
    total = np.array([c[-1] for c in cums])
    counts = np.maximum(1, np.round(n * total / total.sum()).astype(np.int64))
    counts[int(np.argmax(total))] += n - int(counts.sum())
    pieces = [
        np.interp(np.linspace(0.0, c[-1], k + 1)[:-1], c, f)
        for f, c, k in zip(fine, cums, counts, strict=True)
    ]
    return np.concatenate(pieces + [knots[-1:]])


def _column_spacing(theta):
    return 1.0 + 2.2 * _smoothstep(0.75, 1.8, np.abs(theta))


def _row_spacing(v):
    window = _smoothstep(-15.0, -11.5, v) * (1.0 - _smoothstep(9.0, 12.0, v))
    return 1.0 + 1.3 * (1.0 - window)


# ----------------------------------------------------------------------------- topology
def _index_of(values, x) -> int:
    """Index of the sample of ``values`` nearest to ``x`` (the knots of :func:`_axis`)."""
    return int(np.argmin(np.abs(values - x)))


class _Layout:
    """The grid, its slits, the left/right vertex map and the quads."""

    def __init__(self, resolution: int):
        half = _axis(
            [0.0, THETA_EYE_IN, THETA_MOUTH, THETA_EYE_OUT, THETA_MAX],
            _column_spacing,
            52 * resolution,
        )
        self.theta = np.concatenate([-half[:0:-1], half])
        self.rows = _axis([V_MIN, V_MOUTH, V_EYE, V_MAX], _row_spacing, 84 * resolution)
        nr, nc = len(self.rows), len(self.theta)
        self.nr, self.nc = nr, nc
        center = nc // 2
        self.eye_row, self.mouth_row = _index_of(self.rows, V_EYE), _index_of(self.rows, V_MOUTH)
        ci, co = _index_of(self.theta, THETA_EYE_IN), _index_of(self.theta, THETA_EYE_OUT)
        cm = _index_of(self.theta, THETA_MOUTH) - center
        self.eye_cols = {"L": (ci, co), "R": (nc - 1 - ci, nc - 1 - co)}  # (inner, outer)
        self.mouth_cols = (center - cm, center + cm)  # (right corner, left corner)

        def grid(r, c):
            return r * nc + c

        n_grid = nr * nc
        # doubled slit vertices: (row, columns); the right eye is listed as the mirror of the left
        eye_l = np.arange(ci + 1, co)
        mouth = np.arange(center - cm + 1, center + cm)
        slits = [(self.eye_row, eye_l), (self.eye_row, nc - 1 - eye_l), (self.mouth_row, mouth)]
        copy_cols = np.concatenate([c for _, c in slits])
        copy_rows = np.concatenate([np.full(len(c), r) for r, c in slits])
        n_copy = len(copy_cols)
        self.n_vertices = n_grid + n_copy
        originals = grid(copy_rows, copy_cols)
        copies = n_grid + np.arange(n_copy)
        lower = np.arange(n_grid)
        lower[originals] = copies

        rr, cc = np.meshgrid(np.arange(nr), np.arange(nc), indexing="ij")
        self.theta0 = np.concatenate([self.theta[cc.ravel()], self.theta[copy_cols]])
        self.v0 = np.concatenate([self.rows[rr.ravel()], self.rows[copy_rows]])
        self.row = np.concatenate([rr.ravel(), copy_rows])
        self.col = np.concatenate([cc.ravel(), copy_cols])
        #: slit side of each vertex: +1 upper copy (original), -1 lower copy, 0 off the slits
        self.side = np.zeros(self.n_vertices, dtype=np.int64)
        self.side[originals] = 1
        self.side[copies] = -1

        n_eye = len(eye_l)
        mirror = grid(rr, nc - 1 - cc).ravel()
        copy_mirror = np.concatenate(
            [
                n_grid + n_eye + np.arange(n_eye),
                n_grid + np.arange(n_eye),
                n_grid + 2 * n_eye + np.arange(len(mouth))[::-1],
            ]
        )
        self.mirror = np.concatenate([mirror, copy_mirror])

        r0, c0 = rr[:-1, :-1].ravel(), cc[:-1, :-1].ravel()
        quads = np.stack(
            [grid(r0, c0), grid(r0, c0 + 1), grid(r0 + 1, c0 + 1), grid(r0 + 1, c0)], axis=1
        )
        below = np.isin(r0 + 1, [self.eye_row, self.mouth_row])
        quads[below, 2:] = lower[quads[below, 2:]]  # quads under a slit use its lower copies
        self.quads = quads

        def chains(row_, c_in, c_out):
            step = 1 if c_out > c_in else -1
            cols = np.arange(c_in, c_out + step, step)
            up = grid(row_, cols)
            lo = up.copy()
            lo[1:-1] = lower[up[1:-1]]
            return up, lo

        self.eyelids = {}
        for s in ("L", "R"):
            up, lo = chains(self.eye_row, *self.eye_cols[s])
            self.eyelids[f"upper_{s}"], self.eyelids[f"lower_{s}"] = up, lo
        self.lips_upper, self.lips_lower = chains(self.mouth_row, *self.mouth_cols)


# ----------------------------------------------------------------------------- rest state
def _eye_profiles(X):
    """Opening heights of the upper and lower lid over X (both eyes), (...,) each."""
    s = (np.abs(X) - X_EYE) / W_EYE
    inside = np.clip(1.0 - s * s, 0.0, None)
    return 0.52 * inside * (1.0 - 0.12 * s), 0.36 * inside * (1.0 + 0.15 * s)


def _mouth_profiles(X):
    """Opening heights of the upper and lower lip over X (a thin gap at rest), (...,) each."""
    inside = np.clip(1.0 - (X / X_MOUTH) ** 2, 0.0, None)
    return 0.06 * inside, 0.05 * inside


def _upper(d, side):
    """1 where a vertex lies on the upper side of a slit row (above it, or an upper copy)."""
    return np.where(d == 0, side >= 0, d > 0)


def _rest_v(lay):
    """Rest row parameter: the slits opened into eyes and lips, and a slight eye tilt."""
    X, v, side = RHO * lay.theta0, lay.v0, lay.side
    d = v - V_EYE
    up = _upper(d, side)
    hu, hl = _eye_profiles(X)
    fall = _gauss(d, 1.1)
    out = v + np.where(up, hu, -hl) * fall
    xe = (np.abs(X) - X_EYE) / W_EYE
    out = out + 0.2 * xe * _gauss(np.abs(X) - X_EYE, 2.0) * _gauss(d, 1.8)  # canthal tilt
    dm = v - V_MOUTH
    mu, ml = _mouth_profiles(X)
    out = out + np.where(_upper(dm, side), mu, -ml) * _gauss(dm, 0.5)
    return out
