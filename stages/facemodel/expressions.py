"""The posed-expression catalogue: named blends of ICT/ARKit-named expression shapes.

Every shape named here is present in both the ICT-FaceKit model and the procedural demo model,
so any posed expression applies to either.
"""

from __future__ import annotations

import numpy as np

#: Posed expressions as blends of ICT/ARKit-named shapes present in the ICT and demo models.
DEFAULT_POSED_EXPRESSIONS: dict[str, dict[str, float]] = {
    "surprise": {
        "browInnerUp_L": 1.0,
        "browInnerUp_R": 1.0,
        "browOuterUp_L": 1.0,
        "browOuterUp_R": 1.0,
        "eyeWide_L": 0.6,
        "eyeWide_R": 0.6,
        "jawOpen": 0.25,
    },
    "smile": {
        "mouthSmile_L": 1.0,
        "mouthSmile_R": 1.0,
        "cheekSquint_L": 0.7,
        "cheekSquint_R": 0.7,
        "eyeSquint_L": 0.3,
        "eyeSquint_R": 0.3,
    },
    "frown": {
        "browDown_L": 1.0,
        "browDown_R": 1.0,
        "mouthFrown_L": 0.7,
        "mouthFrown_R": 0.7,
    },
    "squint": {
        "eyeSquint_L": 1.0,
        "eyeSquint_R": 1.0,
        "cheekSquint_L": 0.8,
        "cheekSquint_R": 0.8,
        "browDown_L": 0.3,
        "browDown_R": 0.3,
    },
    "blink": {"eyeBlink_L": 1.0, "eyeBlink_R": 1.0},
    "wink_L": {"eyeBlink_L": 1.0, "eyeSquint_L": 0.5, "cheekSquint_L": 0.5, "mouthSmile_L": 0.3},
    "wink_R": {"eyeBlink_R": 1.0, "eyeSquint_R": 0.5, "cheekSquint_R": 0.5, "mouthSmile_R": 0.3},
    "disgust": {
        "noseSneer_L": 1.0,
        "noseSneer_R": 1.0,
        "browDown_L": 0.5,
        "browDown_R": 0.5,
        "mouthFrown_L": 0.4,
        "mouthFrown_R": 0.4,
    },
    "pucker": {"mouthPucker": 1.0},
    "mouth_open": {"jawOpen": 1.0},
}

#: Expressions no scan of the default library holds: mixtures of shapes that the posed
#: expressions use only apart, each with strong compression where wrinkles form (the brow
#: raise's forehead folds with a smile's crow's feet and nasolabial folds, a frown's glabella
#: with half-closed lids, a squint with a sneer's nose folds, one side against the other). They
#: test the method's claim: wrinkles for a new mix of expressions, from the tension of the mesh.
NOVEL_EXPRESSIONS: dict[str, dict[str, float]] = {
    "brow_raise_smile": {
        "browInnerUp_L": 1.0,
        "browInnerUp_R": 1.0,
        "browOuterUp_L": 1.0,
        "browOuterUp_R": 1.0,
        "mouthSmile_L": 1.0,
        "mouthSmile_R": 1.0,
        "cheekSquint_L": 0.5,
        "cheekSquint_R": 0.5,
    },
    "half_blink_frown": {
        "eyeBlink_L": 0.5,
        "eyeBlink_R": 0.5,
        "browDown_L": 1.0,
        "browDown_R": 1.0,
        "mouthFrown_L": 0.5,
        "mouthFrown_R": 0.5,
    },
    "squint_sneer": {
        "eyeSquint_L": 1.0,
        "eyeSquint_R": 1.0,
        "noseSneer_L": 1.0,
        "noseSneer_R": 1.0,
    },
    "frown_smile": {
        "browDown_L": 1.0,
        "browDown_R": 1.0,
        "mouthSmile_L": 1.0,
        "mouthSmile_R": 1.0,
    },
    "surprise_squint": {
        "browInnerUp_L": 1.0,
        "browInnerUp_R": 1.0,
        "eyeSquint_L": 0.8,
        "eyeSquint_R": 0.8,
        "cheekSquint_L": 0.6,
        "cheekSquint_R": 0.6,
    },
    "brow_raise_L_wink_R": {
        "browOuterUp_L": 1.0,
        "browInnerUp_L": 0.6,
        "eyeBlink_R": 1.0,
        "cheekSquint_R": 0.6,
    },
    "sneer_L_smile_R": {
        "noseSneer_L": 1.0,
        "mouthSmile_R": 1.0,
        "cheekSquint_R": 0.8,
        "eyeSquint_R": 0.4,
    },
    "pucker_frown": {
        "mouthPucker": 1.0,
        "browDown_L": 0.8,
        "browDown_R": 0.8,
    },
}


def novel_expressions(seed: int, identity_index: int) -> dict[str, dict[str, float]]:
    """:data:`NOVEL_EXPRESSIONS` with every weight scaled by a seeded factor in [0.75, 1].

    The factors are drawn from ``(seed, identity_index)`` alone, so one identity's novel
    expressions are the same at every run and differ a little from another identity's.
    """
    g = np.random.default_rng([int(seed), int(identity_index), 0x0E0])
    out = {}
    for name, weights in NOVEL_EXPRESSIONS.items():
        scale = g.uniform(0.75, 1.0, size=len(weights))
        out[name] = {
            k: round(float(w * s), 4) for (k, w), s in zip(weights.items(), scale, strict=True)
        }
    return out
