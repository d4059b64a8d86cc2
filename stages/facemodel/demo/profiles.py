"""Geometry of the demo head: layout constants, smooth helpers and the surface ``P(theta, v)``.

The head wall's cross-section profiles over the height, the radial "bone" features (looked up
at a vertex's deformed parameter) and "soft" features (looked up at its rest parameter), and
:func:`_surface`, which turns parameters into points.
"""

from __future__ import annotations

import numpy as np

# ----------------------------------------------------------------------------- layout constants
RHO = 9.0  #: face-plane scale (cm per radian): feature coordinate ``X = RHO * theta``
Y_T = 4.0  #: height where the vertical head wall turns into the cranial cap
R_CAP = 9.3  #: arc length per radian of cap latitude
H_CAP = 9.0  #: cap height above ``Y_T`` (crown at ``y = 13``)
ALPHA_MAX = 1.466  #: cap latitude of the top row (84 degrees; a small opening at the crown)
V_MIN = -21.0  #: bottom row (neck cut)
V_MAX = Y_T + R_CAP * ALPHA_MAX
V_EYE = 0.0  #: row of the eye slits
V_MOUTH = -6.6  #: row of the mouth slit (stomion)
V_HAIR = 8.5  #: hairline (row parameter; ``y`` about 8.2, 19 cm above the chin)
Y_BROW = 2.1  #: brow height at its peak
THETA_MAX = 2.0  #: azimuth of the back boundary (115 degrees; the back of the head is open)
X_EYE_IN, X_EYE_OUT = 1.64, 4.95  #: eye corners in feature coordinates
X_EYE = 0.5 * (X_EYE_IN + X_EYE_OUT)  #: eye centre
W_EYE = 0.5 * (X_EYE_OUT - X_EYE_IN)  #: eye half width
X_MOUTH = 2.16  #: mouth corner in feature coordinates
THETA_EYE_IN, THETA_EYE_OUT, THETA_MOUTH = X_EYE_IN / RHO, X_EYE_OUT / RHO, X_MOUTH / RHO
JAW_PIVOT = np.array([0.0, -1.8, 0.3])  #: temporomandibular axis (parallel to x)
JAW_ANGLE = 0.30  #: jawOpen rotation (radians)
MIRROR = np.array([-1.0, 1.0, 1.0])


# ----------------------------------------------------------------------------- small helpers
def _smoothstep(e0, e1, x):
    """C1 step from 0 at ``e0`` to 1 at ``e1`` (``e0 > e1`` allowed: a falling step)."""
    t = np.clip((np.asarray(x, dtype=np.float64) - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _gauss(x, s):
    return np.exp(-((np.asarray(x) / s) ** 2))


def _pair(X, c, s):
    """A smooth bilateral bump: Gaussians at ``+c`` and ``-c``."""
    return _gauss(X - c, s) + _gauss(X + c, s)


def _side(X, width=0.8):
    """Smooth partition of unity: ~1 on the subject's left (X > 0), ~0 on the right."""
    return 0.5 * (1.0 + np.tanh(X / width))


def _bump_x(X, lo, peak, hi):
    """C1 bump over X: 0 below ``lo``, 1 at ``peak``, 0 above ``hi``."""
    return _smoothstep(lo, peak, X) * (1.0 - _smoothstep(peak, hi, X))


# ----------------------------------------------------------------------------- the surface
def _pchip(x, y):
    """Monotone cubic interpolant (no overshoot; a repeated end value gives a zero slope)."""
    from scipy.interpolate import PchipInterpolator  # heavy: only when a model is built

    return PchipInterpolator(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))


class _Profiles:
    """Cross-section profiles of the head wall over the (jaw-warped) height ``y``."""

    def __init__(self):
        # front radius (the z of the midline before the nose / lips / brow features)
        self.front = _pchip(
            [
                -23,
                -21,
                -15,
                -13.0,
                -11.8,
                -11.0,
                -10.2,
                -8.8,
                -6.6,
                -4.6,
                -2.5,
                -0.5,
                1.0,
                2.5,
                4,
                5,
            ],
            [4.5, 4.5, 4.4, 4.7, 7.0, 8.6, 9.5, 9.5, 9.9, 10.0, 9.75, 9.45, 9.45, 9.7, 9.65, 9.65],
        )
        # half width (x at theta = 90 degrees)
        self.side = _pchip(
            [-23, -21, -15, -12, -9, -6, -3, 0, 2, 4, 5],
            [5.3, 5.3, 5.2, 5.3, 5.6, 6.3, 6.9, 7.25, 7.45, 7.5, 7.5],
        )
        # superellipse exponent of the front half (2: ellipse, larger: flatter face)
        self.power = _pchip(
            [-23, -21, -12, -9, -5, -1, 2, 4, 5], [2.0, 2.0, 1.95, 1.95, 2.15, 2.3, 2.45, 2.5, 2.5]
        )
        # back radius (z at theta = 180 degrees)
        self.back = _pchip(
            [-23, -21, -14, -8, -4, 0, 4, 5], [7.0, 7.0, 7.0, 7.6, 8.8, 9.8, 10.1, 10.1]
        )
        # nose: protrusion and half width along the height
        self.nose_h = _pchip(
            [-5.4, -4.9, -4.6, -4.0, -3.4, -2.9, -2.0, -0.5, 0.6, 1.6, 2.2],
            [0.0, 0.05, 0.3, 1.25, 2.25, 2.5, 2.05, 1.15, 0.35, 0.02, 0.0],
        )
        self.nose_w = _pchip(
            [-5.4, -4.6, -4.0, -3.4, -2.9, -2.0, -0.5, 0.6, 1.6, 2.2],
            [1.0, 1.0, 1.05, 1.0, 0.9, 0.75, 0.65, 0.7, 0.9, 1.0],
        )

    def radius(self, theta, y):
        """Base radius of the head wall, (...,) for (...,) azimuth and height."""
        # the jaw line rises toward the ear: look the lower profiles up lower down at the sides
        yl = y - 2.6 * np.sin(theta) ** 2 * _smoothstep(-5.0, -9.5, y)
        a = self.side(yl)
        front = np.cos(theta) >= 0
        b = np.where(front, self.front(yl), self.back(yl))
        n = np.where(front, self.power(yl), 2.0)
        s = np.abs(np.sin(theta)) / a
        c = np.abs(np.cos(theta)) / b
        return (s**n + c**n) ** (-1.0 / n)

    def nose(self, X, Y):
        """Radial protrusion of the nose (tip, bridge, columella), (...,) for (...,) X, Y."""
        Yc = np.clip(Y, -5.4, 2.2)
        h = self.nose_h(Yc)
        w = self.nose_w(Yc)
        return h * np.exp(-((np.abs(X) / w) ** 2.4))


def _bone(prof, X, Y):
    """Radial features fixed to the skull (skin slides over them), (...,)."""
    r = prof.nose(X, Y)
    r = r + 0.8 * _pair(X, 1.2, 0.5) * _gauss(Y + 3.9, 0.5)  # nose wings
    r = r - 0.75 * _pair(X, X_EYE, 1.9) * _gauss(Y - 0.15, 1.35)  # eye sockets
    r = r + 0.6 * _pair(X, X_EYE, 1.2) * _gauss(Y - 0.05, 0.8)  # eyeballs under the lids
    arch = Y - (Y_BROW - 0.15 - 0.35 * ((np.abs(X) - 3.0) / 2.4) ** 2)
    r = r + 0.32 * _pair(X, 2.9, 2.0) * _gauss(arch, 0.7)  # brow ridges over the eyes
    r = r + 0.2 * _gauss(X, 1.3) * _gauss(Y - 1.9, 0.8)  # glabella
    r = r + 0.5 * _pair(X, 4.6, 1.6) * _gauss(Y + 1.7, 1.2)  # cheekbones
    r = r + 0.45 * _gauss(X, 1.7) * _gauss(Y + 9.7, 1.0)  # chin
    r = r - 0.3 * _pair(X, 6.6, 1.0) * _gauss(Y - 2.5, 1.8)  # temples
    return r


def _soft(X, Y):
    """Radial features carried by the skin (lips, cheek fat), (...,)."""
    d = Y - V_MOUTH
    lat = np.clip(1.0 - (X / (X_MOUTH + 0.35)) ** 2, 0.0, None) ** 2
    lat_in = np.clip(1.0 - (X / (X_MOUTH + 0.1)) ** 2, 0.0, None) ** 2
    r = 0.58 * lat * _gauss(d - 0.42, 0.38)  # upper lip
    r = r + 0.52 * lat * _gauss(d + 0.5, 0.42)  # lower lip
    r = r - 0.25 * lat_in * _gauss(d, 0.12)  # lips roll into the mouth
    r = r - 0.3 * _gauss(X, 1.8) * _gauss(d + 1.85, 0.5)  # mentolabial sulcus
    r = r + 0.3 * _pair(X, 3.8, 1.5) * _gauss(Y + 4.3, 1.5)  # cheek fat
    return r


def _surface(prof, theta, v, theta_rest, v_rest, dr=0.0):
    """Points of the head surface.

    Parameters
    ----------
    prof : _Profiles
    theta, v : (...,) float
        Deformed parameters (where the skin is now; bone features are looked up here).
    theta_rest, v_rest : (...,) float
        Rest parameters (soft features are looked up here).
    dr : float or (...,) float
        Extra radial offset in cm.

    Returns
    -------
    (..., 3) float64
    """
    yb = np.minimum(v, Y_T)
    alpha = np.maximum(v - Y_T, 0.0) / R_CAP
    y = np.where(v > Y_T, Y_T + H_CAP * np.sin(alpha), v)
    r = prof.radius(theta, yb) + _bone(prof, RHO * theta, v)
    r = r + _soft(RHO * theta_rest, v_rest) + dr
    rc = r * np.cos(alpha)
    return np.stack([rc * np.sin(theta), y, rc * np.cos(theta)], axis=-1)
