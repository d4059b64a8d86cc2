"""Expression shapes of the demo model: parameter-domain displacement fields as 3D deltas.

:class:`_Expr` evaluates every ``_L`` and central shape; the jaw shapes blend a rigid rotation
about the jaw axis (:func:`_jaw_weight`, :func:`_jaw_rotation`).
"""

from __future__ import annotations

import numpy as np

from stages.facemodel.demo.grid import _eye_profiles, _upper
from stages.facemodel.demo.profiles import (
    JAW_ANGLE,
    JAW_PIVOT,
    RHO,
    V_EYE,
    V_HAIR,
    V_MOUTH,
    W_EYE,
    X_EYE,
    X_EYE_IN,
    X_EYE_OUT,
    X_MOUTH,
    Y_BROW,
    _bump_x,
    _gauss,
    _side,
    _smoothstep,
    _surface,
)

#: expression shapes, in the order of the basis (``_R`` ones are mirrors of ``_L`` ones)
SIDED_SHAPES = (
    "browDown",
    "browInnerUp",
    "browOuterUp",
    "cheekPuff",
    "cheekSquint",
    "eyeBlink",
    "eyeSquint",
    "eyeWide",
    "mouthFrown",
    "mouthLowerDown",
    "mouthSmile",
    "mouthStretch",
    "mouthUpperUp",
    "noseSneer",
)
CENTRAL_SHAPES = ("jawForward", "jawOpen", "mouthPucker")
#: every expression shape of the demo model, in basis order (known without building the model)
EXPRESSION_NAMES = tuple(
    sorted([f"{n}_{s}" for n in SIDED_SHAPES for s in ("L", "R")] + list(CENTRAL_SHAPES))
)


def _jaw_weight(X, th, v, lower):
    """Share of the jaw rotation, (...,): 1 on the chin and jaw, 0 above the mouth.

    Parameters
    ----------
    X, th, v : (...,) float
        Feature coordinate, azimuth and rest row parameter.
    lower : (...,) float
        1 on the lower side of the mouth slit, 0 on the upper side (0 or 1 on the skin; the
        mouth interior ramps across the slit).

    Returns
    -------
    (...,) float64
    """
    y_line = V_MOUTH + (JAW_PIVOT[1] - V_MOUTH) * _smoothstep(0.3, 1.45, np.abs(th))
    d = v - y_line
    w = 1.0 - _smoothstep(-4.5, 2.0, d)  # smooth transition over the cheeks
    # along the mouth the weight jumps across the slit: the upper lip stays, the lower lip
    # follows the jaw (a little less than the chin, so the chin skin stretches)
    s = np.clip(np.abs(X) / X_MOUTH, 0.0, 1.0)
    c = np.sqrt(1.0 - s * s) * _gauss(d, 2.5)
    target = lower * (0.82 + 0.18 * _smoothstep(-0.3, -2.8, d))
    w = w + (target - w) * c
    # fade out behind the jaw (toward the ear) and down the neck below the jaw line
    w = w * (1.0 - _smoothstep(1.0, 1.7, np.abs(th)))
    jaw_line = -11.0 + 2.6 * np.sin(np.clip(np.abs(th), 0.0, 0.5 * np.pi)) ** 2
    return w * _smoothstep(jaw_line - 5.5, jaw_line - 0.5, v)


def _jaw_rotation(points, phi):
    """Deltas of points rotated about the jaw axis (parallel to x through :data:`JAW_PIVOT`).

    Parameters
    ----------
    points : (n, 3) float
    phi : (n,) float
        Rotation angle of every point (radians; positive opens the mouth).

    Returns
    -------
    (n, 3) float64
    """
    rel = points - JAW_PIVOT
    c, s = np.cos(phi), np.sin(phi)
    y = rel[:, 1] * c - rel[:, 2] * s
    z = rel[:, 1] * s + rel[:, 2] * c
    return np.stack([rel[:, 0], y, z], axis=-1) + JAW_PIVOT - points


class _Expr:
    """Evaluates expression shapes as 3D deltas of the template."""

    def __init__(self, lay, prof, v_rest, template):
        self.lay, self.prof = lay, prof
        self.th, self.v = lay.theta0, v_rest  # rest parameters
        self.X, self.side = RHO * lay.theta0, lay.side
        self.template = template
        self.d_eye = lay.v0 - V_EYE
        self.up_eye = _upper(self.d_eye, self.side)
        self.d_mouth = lay.v0 - V_MOUTH
        self.up_mouth = _upper(self.d_mouth, self.side)

    def field(self, dX=0.0, dv=0.0, dr=0.0):
        """3D delta of a parameter displacement (dX in feature cm, dv in row cm, dr radial)."""
        V = len(self.th)
        dX, dv, dr = (np.broadcast_to(np.asarray(a, dtype=np.float64), (V,)) for a in (dX, dv, dr))
        p = _surface(self.prof, self.th + dX / RHO, self.v + dv, self.th, self.v, dr)
        return p - self.template

    # -- shared fields
    @staticmethod
    def lid_weight(X):
        """1 at the middle of the left eye, 0 at and beyond its corners, (...,)."""
        s = (X - X_EYE) / W_EYE
        return np.clip(1.0 - s * s, 0.0, None)

    def jaw_weight(self):
        """Share of the jaw rotation per vertex, (V,): 1 on the chin and jaw, 0 above the mouth."""
        return _jaw_weight(self.X, self.th, self.v, (~self.up_mouth).astype(np.float64))

    def rotate_jaw(self, angle):
        """Deltas of a blended rotation about the jaw axis, (V, 3)."""
        return _jaw_rotation(self.template, angle * self.jaw_weight())

    # -- left-side shapes (X > 0); the right ones are mirrored
    def browInnerUp(self):
        """Inner brow up; the scalp stays, so the forehead compresses vertically."""
        X, v = self.X, self.v
        lat = _side(X, 0.8) * _gauss(X - 1.3, 2.3)
        return self.field(dv=1.1 * lat * self._brow_ramp(v))

    def browOuterUp(self):
        """Outer brow up; the lateral forehead compresses vertically."""
        X, v = self.X, self.v
        lat = _side(X, 0.8) * _gauss(X - 4.1, 1.5)
        return self.field(dv=0.8 * lat * self._brow_ramp(v))

    @staticmethod
    def _brow_ramp(v):
        """0 at the upper lid margin, 1 at the brow, 0 at the hairline."""
        rise = _smoothstep(V_EYE + 0.35, Y_BROW, v)
        t = np.clip((v - Y_BROW) / (V_HAIR - Y_BROW), 0.0, 1.0)
        return np.where(v < Y_BROW, rise, (1.0 - t) ** 1.6)

    def browDown(self):
        """Brow down and toward the midline: the glabella compresses horizontally."""
        X, v = self.X, self.v
        vert = np.where(
            v < Y_BROW,
            _smoothstep(V_EYE + 0.45, Y_BROW, v),
            1.0 - _smoothstep(Y_BROW, Y_BROW + 4.5, v),
        )
        lat = _side(X, 0.8) * _gauss(X - 2.3, 2.2)
        medial = _bump_x(X, 0.0, 1.6, 5.5)
        return self.field(dX=-0.38 * medial * vert, dv=-0.5 * lat * vert)

    def eyeBlink(self):
        """Lids closed by the orbicularis oculi, compressing the skin around the eye.

        The upper lid stretches down over the eye onto the lower lid. The skin around the eye
        is drawn toward the lid line: the lower lid skin compresses vertically as the skin
        under it rises more than the lid margin, the skin lateral to the outer corner
        compresses vertically (crow's feet), and the brow descends over a compressed band
        between the lid crease and the brow. The slack comes from the forehead and the cheek,
        which stretch slightly.
        """
        X, d = self.X, self.d_eye
        hu, hl = _eye_profiles(X)
        left = X > 0
        hu, hl = np.where(left, hu, 0.0), np.where(left, hl, 0.0)
        # the lids meet at the base parameter of the slit plus a small rise of the lower lid
        # (20 % of its opening), fading over the cheek; the upper lid's drop ends at the crease
        rise = 0.2 * hl
        dv = np.where(
            self.up_eye,
            -(hu + hl - rise) * (1.0 - _smoothstep(0.0, 1.1, d)),
            rise * (1.0 - _smoothstep(0.0, 5.5, -d)),
        )
        window = _smoothstep(X_EYE_IN - 1.0, X_EYE_IN + 0.3, X) * (
            1.0 - _smoothstep(X_EYE_OUT + 1.8, X_EYE_OUT + 4.5, X)
        )
        return self.field(dv=dv + window * self._orbicularis(0.12, 0.14))

    def _orbicularis(self, upper, lower):
        """Vertical contraction toward the lid line (``d = 0``), (V,) row deltas.

        The skin within 1.9 cm above and 1.2 cm below the lid line is drawn toward it with a
        uniform vertical strain (``-upper`` above, ``-lower`` below); beyond, the pull fades out
        toward the hairline and the lower cheek (which stretch a little). Continuous across the
        slits (it uses the base parameter), so it never opens a closed eye.
        """
        d = self.d_eye

        def pull(u, plateau, end):
            return u * (1.0 - _smoothstep(plateau, end, u))

        return np.where(d > 0, -upper * pull(d, 1.9, 8.5), lower * pull(-d, 1.2, 5.5))

    def eyeWide(self):
        """Upper lid up, lower lid slightly down."""
        X, d = self.X, self.d_eye
        w = np.where(X > 0, self.lid_weight(X), 0.0)
        dv = np.where(self.up_eye, 0.22 * w * _gauss(d, 1.2), -0.05 * w * _gauss(d, 1.0))
        return self.field(dv=dv)

    def eyeSquint(self):
        """Lower lid up; skin under the eye and beside the outer corner drawn toward the lid line.

        Beside the outer corner the compression is mostly vertical (crow's feet).
        """
        X, d, v = self.X, self.d_eye, self.v
        w = np.where(X > 0, self.lid_weight(X), 0.0)
        dv = np.where(self.up_eye, -0.08 * w * _gauss(d, 1.0), 0.16 * w * _gauss(d, 1.0))
        # skin under the eye rises toward the lower lid
        under = np.where(v < -0.3, _bump_x(-v, 0.3, 1.2, 4.0), 0.0)
        dv = dv + 0.14 * _gauss(X - X_EYE, 1.8) * _side(X) * under
        # the lateral orbicularis: skin beside the outer corner contracts toward the lid line
        # and is pulled slightly toward the corner
        window = _smoothstep(X_EYE, X_EYE_OUT, X) * (
            1.0 - _smoothstep(X_EYE_OUT + 1.8, X_EYE_OUT + 4.5, X)
        )
        dv = dv + window * self._orbicularis(0.1, 0.08)
        lateral = _bump_x(X - X_EYE_OUT, 0.0, 1.4, 4.5) * _gauss(v - 0.15, 1.4)
        return self.field(dX=-0.15 * lateral, dv=dv)

    def cheekSquint(self):
        """Cheek up toward the eye: compression under the eye and at the outer corner."""
        X, v = self.X, self.v
        lat = _gauss(X - 3.8, 1.8) * _side(X)
        vert = np.where(
            v > -2.3, 1.0 - _smoothstep(-2.3, -0.3, v), 1.0 - _smoothstep(-2.3, -6.5, v)
        )
        dr = 0.15 * _gauss(X - 3.8, 1.5) * _gauss(v + 2.6, 1.3) * _side(X)
        return self.field(dv=0.45 * lat * vert, dr=dr)

    def noseSneer(self):
        """Skin of the nose sides up: compression on the sides of the bridge."""
        X, v = self.X, self.v
        lat = _gauss(X - 0.9, 0.9) * _side(X, 0.5)
        vert = np.where(v > -2.4, _smoothstep(1.2, -2.4, v), 1.0 - _smoothstep(-2.4, -6.0, v))
        return self.field(dv=0.42 * lat * vert, dr=-0.05 * lat * vert)

    def _corner(self, sx=1.6, sy=1.4):
        """Gaussian weight around the left mouth corner, (V,)."""
        return _gauss(self.X - X_MOUTH, sx) * _gauss(self.v - V_MOUTH, sy) * _side(self.X)

    def mouthSmile(self):
        """Mouth corner up and out, cheek up and bulging: the nasolabial fold compresses."""
        X, v = self.X, self.v
        g = self._corner()
        cheek = _side(X) * _gauss(X - 3.3, 1.5) * _gauss(v + 3.3, 1.5)
        bulge = _side(X) * _gauss(X - 3.4, 1.3) * _gauss(v + 3.0, 1.2)
        return self.field(dX=0.5 * g, dv=0.6 * g + 0.3 * cheek, dr=-0.2 * g + 0.3 * bulge)

    def mouthFrown(self):
        """Mouth corner down."""
        g = self._corner(1.5, 1.3)
        return self.field(dX=0.1 * g, dv=-0.45 * g, dr=-0.05 * g)

    def mouthStretch(self):
        """Mouth corner out and slightly down."""
        g = self._corner(1.6, 1.5)
        return self.field(dX=0.45 * g, dv=-0.2 * g, dr=-0.1 * g)

    def _lip_lateral(self, center):
        """Weight along the left half of the mouth, 0 at and beyond the corner, (V,)."""
        X = self.X
        fade = 1.0 - _smoothstep(0.55, 1.0, np.abs(X) / X_MOUTH)  # 0 at and beyond the corners
        return _gauss(X - center, 1.0) * _side(X, 0.5) * fade

    def mouthUpperUp(self):
        """Upper lip up (one side)."""
        d = self.d_mouth
        lat = self._lip_lateral(1.0)
        field = np.where(self.up_mouth, 0.35 * _gauss(d, 1.2), 0.0)
        return self.field(dv=lat * field, dr=0.05 * lat * field)

    def mouthLowerDown(self):
        """Lower lip down (one side)."""
        d = self.d_mouth
        lat = self._lip_lateral(1.0)
        field = np.where(~self.up_mouth, -0.4 * _gauss(d, 1.3), 0.0)
        return self.field(dv=lat * field, dr=0.05 * lat * field)

    def cheekPuff(self):
        """Cheek bulges out."""
        X, v = self.X, self.v
        bulge = _side(X, 0.6) * _gauss(X - 3.4, 1.6) * _gauss(v + 5.0, 1.6)
        return self.field(dr=0.6 * bulge)

    # -- central shapes
    def jawOpen(self):
        """Lower face rotates about the jaw axis; the lips part and the chin skin stretches."""
        return self.rotate_jaw(JAW_ANGLE)

    def jawForward(self):
        """Jaw region moves forward."""
        w = self.jaw_weight()
        return 0.5 * w[:, None] * np.array([0.0, 0.0, 1.0])

    def mouthPucker(self):
        """Lips contract toward the mouth centre and push forward."""
        X, v = self.X, self.v
        dm = v - V_MOUTH
        rho = np.hypot(X / 1.0, dm / 0.6)
        k = 0.25 * (1.0 - _smoothstep(2.0, 4.5, rho))  # contraction toward the mouth centre
        forward = 0.6 * _gauss(X, 2.2) * _gauss(dm, 1.3)
        return self.field(dX=-k * X, dv=-k * dm, dr=forward)
