"""The iBUG-68 landmark convention: point groups, the left/right mirror order, point names.

``landmarks.json`` lists 68 points in the iBUG 300-W order (0-based here): jaw 0-16, brows
17-26, nose 27-35, eyes 36-47, lips 48-67, "right" being the subject's right. What is wrong
with landmarks that do not fit a face (:func:`stages.register.landmark_order.diagnose_order`)
is registration's business.
"""

from __future__ import annotations

import numpy as np

#: iBUG-68 groups: name and 0-based point range (``right`` is the subject's right).
IBUG_GROUPS = (
    ("jaw", 0, 17),
    ("right_brow", 17, 22),
    ("left_brow", 22, 27),
    ("nose_bridge", 27, 31),
    ("nose_base", 31, 36),
    ("right_eye", 36, 42),
    ("left_eye", 42, 48),
    ("outer_lip", 48, 60),
    ("inner_lip", 60, 68),
)

#: ``points[IBUG_MIRROR]`` is the left/right mirror order of iBUG-68 points.
IBUG_MIRROR = np.r_[
    16:-1:-1,  # jaw
    26:21:-1, 21:16:-1,  # brows
    27:31, 35:30:-1,  # nose bridge (on the midline), nose base
    [45, 44, 43, 42, 47, 46], [39, 38, 37, 36, 41, 40],  # eyes
    [54, 53, 52, 51, 50, 49, 48], [59, 58, 57, 56, 55],  # outer lip
    [64, 63, 62, 61, 60], [67, 66, 65],  # inner lip
]  # fmt: skip


def point_name(i: int) -> str:
    """``'right_eye 1'``-style name of iBUG-68 point ``i`` (0-based; 1-based within its group)."""
    for group, a, b in IBUG_GROUPS:
        if a <= i < b:
            return f"{group} {i - a + 1}"
    raise ValueError(f"iBUG-68 has points 0-67, not {i}")
