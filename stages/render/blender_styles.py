"""Simple looks and segmentation classes of the non-skin materials (no bpy)."""

from __future__ import annotations

#: name fragment -> (base colour (linear RGB), roughness, segmentation class); first match
#: wins, so the specific parts come before the generic ``eye`` and ``mouth``.
_STYLES = {
    "sclera": ((0.75, 0.72, 0.68), 0.15, 3),
    "iris": ((0.12, 0.07, 0.04), 0.1, 3),
    "pupil": ((0.008, 0.007, 0.006), 0.05, 3),
    "lacrimal": ((0.8, 0.55, 0.5), 0.05, 3),
    "teeth": ((0.8, 0.77, 0.68), 0.3, 5),
    "gums": ((0.45, 0.1, 0.1), 0.35, 5),
    "tongue": ((0.45, 0.1, 0.1), 0.35, 5),
    "mouth": ((0.3, 0.05, 0.05), 0.5, 5),
    "lash": ((0.02, 0.015, 0.01), 0.5, 7),
    "brow": ((0.05, 0.03, 0.02), 0.6, 2),
    "eye": ((0.7, 0.7, 0.7), 0.1, 3),
}

#: Name fragments of clear, wet films (tear meniscus, a separate cornea): rendered as a clear
#: glossy surface (:data:`CORNEA_IOR`) that leaves the segmentation to what lies behind.
CLEAR_PARTS = ("lacrimal", "tear", "cornea")

#: Angle (degrees from the eyeball's optical axis) of the limbus: a layered sclera is clear
#: cornea inside it (ICT-FaceKit's iris disc ends at 23 degrees).
LIMBUS_DEG = 23.0
#: Angle of the pupil's edge on an iris without a pupil material (ICT's pupil dip: 7 degrees).
PUPIL_DEG = 7.0
#: Width (degrees) of the soft edges at the limbus and the pupil.
EYE_EDGE_DEG = 1.0
#: Refractive index of the cornea (its Fresnel reflection).
CORNEA_IOR = 1.376
#: Roughness of the cornea's reflection.
CORNEA_ROUGHNESS = 0.03


def other_material_style(name: str):
    """(base colour, roughness, segmentation class) of a non-skin material, by name."""
    low = name.lower()
    for key, style in _STYLES.items():
        if key in low:
            return style
    return ((0.5, 0.5, 0.5), 0.5, 7)


def is_clear(name: str) -> bool:
    """True for a clear film material (:data:`CLEAR_PARTS`)."""
    low = name.lower()
    return any(key in low for key in CLEAR_PARTS)


def pupil_style():
    """(base colour, roughness, segmentation class) of a pupil."""
    return _STYLES["pupil"]
