"""Simple looks and segmentation classes of the non-skin materials (no bpy)."""

from __future__ import annotations

#: name fragment -> (base colour (linear RGB), roughness, segmentation part); first match
#: wins, so the specific parts come before the generic ``eye`` and ``mouth``. A part is a
#: class name of :data:`~stages.render.config.SEGMENTATION_CLASSES` or a sided part of
#: :data:`~stages.render.config.SIDED_CLASSES` (``eye``, ``brow``: the side of each face picks
#: the class, :func:`stages.render.shard.face_classes`).
_STYLES = {
    "sclera": ((0.75, 0.72, 0.68), 0.15, "eye"),
    "iris": ((0.12, 0.07, 0.04), 0.1, "eye"),
    "pupil": ((0.008, 0.007, 0.006), 0.05, "eye"),
    "lacrimal": ((0.8, 0.55, 0.5), 0.05, "eye"),
    "teeth": ((0.8, 0.77, 0.68), 0.3, "mouth interior"),
    "gums": ((0.45, 0.1, 0.1), 0.35, "mouth interior"),
    "tongue": ((0.45, 0.1, 0.1), 0.35, "mouth interior"),
    "mouth": ((0.3, 0.05, 0.05), 0.5, "mouth interior"),
    "lash": ((0.02, 0.015, 0.01), 0.5, "hair/other"),
    "brow": ((0.05, 0.03, 0.02), 0.6, "brow"),
    "eye": ((0.7, 0.7, 0.7), 0.1, "eye"),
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
    """(base colour, roughness, segmentation part) of a non-skin material, by name."""
    low = name.lower()
    for key, style in _STYLES.items():
        if key in low:
            return style
    return ((0.5, 0.5, 0.5), 0.5, "hair/other")


def is_clear(name: str) -> bool:
    """True for a clear film material (:data:`CLEAR_PARTS`)."""
    low = name.lower()
    return any(key in low for key in CLEAR_PARTS)


def pupil_style():
    """(base colour, roughness, segmentation part) of a pupil."""
    return _STYLES["pupil"]
