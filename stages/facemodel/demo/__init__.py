"""A procedural demo face model, built deterministically by code (no external data).

The head is one quad grid over two parameters: an azimuth ``theta`` around the vertical axis
(``0`` looks toward +z, positive toward the subject's left, +x) and a height-like coordinate
``v`` in cm (equal to ``y`` up to the forehead, then the arc length over the cranial cap). A
point of the surface is

``P(theta, v) = (r cos(alpha) sin(theta), y(v), r cos(alpha) cos(theta))``

with a radius ``r`` made of a superellipse head / jaw / neck cross-section plus smooth radial
features: the "bone" features (nose, eye sockets, brow ridge, cheekbones, chin) are evaluated at
the *deformed* parameter of a vertex, so skin slides over them, and the "soft" features (lips,
cheek fat) at its *rest* parameter, so they travel with the skin.

Eye and mouth openings are clean slits: along one grid row the vertices between the two corners
are doubled; the quads above use the originals (upper lid / upper lip), the quads below the
copies. A discontinuous parameter field then opens each slit into an almond (eyes) or a thin lip
gap (mouth). Because the upper and lower copies of a slit share their base parameter, identity
modes (smooth fields of the base parameter) move them identically, and an eye blink that brings
the upper lid back to the parameter of the lower lid closes the eye exactly for every identity.

Expressions are smooth displacement fields in the parameter domain (plus a radial offset, and
a rigid-rotation blend for the jaw), converted to 3D deltas by evaluating the surface, so their
mesh tension is what a physical skin would show: the forehead compresses when the brows rise,
the glabella when they lower, the crow's feet area in a squint, the nasolabial fold in a smile,
the skin around the eye (lower lid, outer corner, below the brow) when the lids close.
``_R`` shapes are exact mirrors of the ``_L`` shapes through the grid's left/right vertex map.

Behind the openings lie closed non-skin meshes, after the skin vertices and in no region: two
eyeballs (materials ``M_EyeSclera``, ``M_EyeIris``, ``M_EyePupil``; UV tile 1002) whose fronts
follow the closed lids just behind them, so an open eye shows the eyeball and a closed lid hides
it, and the mouth interior (``M_MouthInterior``; tile 1003), whose lower part follows the jaw.

Conventions follow ICT-FaceKit: cm, y up, the face looks toward +z, +x is the subject's left.
"""

from __future__ import annotations

from stages.facemodel.demo.build import build_demo_model
from stages.facemodel.demo.shapes import CENTRAL_SHAPES, EXPRESSION_NAMES, SIDED_SHAPES

__all__ = ["CENTRAL_SHAPES", "EXPRESSION_NAMES", "SIDED_SHAPES", "build_demo_model"]
