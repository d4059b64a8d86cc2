"""Simple looks and segmentation classes of the non-skin materials (no bpy)."""

from __future__ import annotations

#: name fragment -> (base colour, roughness, segmentation class)
_EYE_COLOURS = {
    "sclera": ((0.75, 0.72, 0.68), 0.15, 3),
    "iris": ((0.12, 0.07, 0.04), 0.1, 3),
    "lacrimal": ((0.8, 0.55, 0.5), 0.05, 3),
    "teeth": ((0.8, 0.77, 0.68), 0.3, 5),
    "gums": ((0.45, 0.1, 0.1), 0.35, 5),
    "tongue": ((0.45, 0.1, 0.1), 0.35, 5),
    "mouth": ((0.3, 0.05, 0.05), 0.5, 5),
    "lash": ((0.02, 0.015, 0.01), 0.5, 7),
    "brow": ((0.05, 0.03, 0.02), 0.6, 2),
    "eye": ((0.7, 0.7, 0.7), 0.1, 3),
}


def other_material_style(name: str):
    """(base colour, roughness, segmentation class) of a non-skin material, by name."""
    low = name.lower()
    for key, style in _EYE_COLOURS.items():
        if key in low:
            return style
    return ((0.5, 0.5, 0.5), 0.5, 7)
