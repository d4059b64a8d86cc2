"""The posed-expression catalogue: named blends of ICT/ARKit-named expression shapes.

Every shape named here is present in both the ICT-FaceKit model and the procedural demo model,
so any posed expression applies to either.
"""

from __future__ import annotations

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
