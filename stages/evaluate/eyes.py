"""The eye model: one eye's two lids regressed from a crop around that eye.

A face crop of 128 px shows an eye at about 20 px, too few for the lid crease that wrinkles
change. The eye model (``evaluate.model.eye_crop_size``, a :class:`PointRegressor` held as
``LandmarkCNN.eye``) reads each eye from the full image instead: a square on the centre of
the eye's six iBUG-68 points, the distance between its corners widened by ``eye_margin`` per
side, resampled to ``eye_crop_size`` pixels. The subject's left eye is mirrored so that one
network serves both eyes (inner corner on the same side), and the outputs are the eye's upper
and lower lid at ``eyelid_points`` each, inner to outer corner, in normalised crop coordinates.

Training crops sit on the true eye points; the landmark CNN's random similarity augmentation
(shift, scale, rotation) moves them about as far as the face model's errors do. At test time
the crops sit on the face model's predicted eye points and the eye model's lids replace the
face model's.
"""

from __future__ import annotations

import numpy as np

from stages.evaluate.model import (
    PointRegressor,
    crop_frames,
    run_batches,
    to_normalised,
    to_pixels,
)
from stages.evaluate.samples import LandmarkSet
from stages.facemodel.model import resample_polyline

__all__ = ["EYES", "eye_frames", "eye_crops", "eye_targets", "eye_to_pixels", "predict_eyelids"]

#: The subject's eyes: (iBUG-68 points of the eye, its two corners, its lids, mirrored).
EYES = (
    (range(36, 42), (36, 39), ("upper_R", "lower_R"), False),
    (range(42, 48), (42, 45), ("upper_L", "lower_L"), True),
)


def eye_frames(landmarks: np.ndarray, margin: float) -> list[np.ndarray]:
    """Per eye (:data:`EYES` order), (N, 3) crop frames ``ox, oy, side`` in image pixels."""
    lm = np.asarray(landmarks, dtype=np.float64)
    out = []
    for points, (a, b), _, _ in EYES:
        centre = lm[:, list(points)].mean(axis=1)
        side = np.linalg.norm(lm[:, a] - lm[:, b], axis=1) * (1.0 + 2.0 * margin)
        side = np.maximum(side, 1.0)
        out.append(np.concatenate([centre - side[:, None] / 2, side[:, None]], axis=1))
    return out


def eye_crops(data: LandmarkSet, arch: dict, landmarks: np.ndarray):
    """Eye crops of every image around ``landmarks``' eyes, the subject's left eye mirrored.

    Returns
    -------
    crops : (2N, C, S, S) float32
        The right eyes of all images, then their left eyes.
    frames : (2N, 3) float64
    """
    frames = eye_frames(landmarks, arch["eye_margin"])
    crops = crop_frames(data.images, frames, arch["eye_crop_size"], arch["grey"])
    for k, (*_, mirrored) in enumerate(EYES):
        if mirrored:
            crops[k] = np.ascontiguousarray(crops[k][..., ::-1])
    return np.concatenate(crops), np.concatenate(frames)


def _mirror_x(norm: np.ndarray, n_images: int) -> np.ndarray:
    """Negate x of the mirrored eyes' rows (normalised coordinates), a new array."""
    out = np.array(norm, dtype=np.float64)
    for k, (*_, mirrored) in enumerate(EYES):
        if mirrored:
            out[k * n_images : (k + 1) * n_images, :, 0] *= -1.0
    return out


def eye_targets(data: LandmarkSet, arch: dict, frames: np.ndarray) -> np.ndarray:
    """(2N, 2P, 2) normalised targets: each eye's upper then lower lid, resampled at P."""
    p = int(arch["eyelid_points"])
    pix = np.concatenate(
        [
            np.concatenate([resample_polyline(data.eyelids[lid], p) for lid in lids], axis=1)
            for _, _, lids, _ in EYES
        ]
    )
    return _mirror_x(to_normalised(pix, frames), len(data))


def eye_to_pixels(norm: np.ndarray, frames: np.ndarray, n_images: int) -> np.ndarray:
    """Inverse of the target mapping: (2N, K, 2) normalised eye points -> image pixels."""
    return to_pixels(_mirror_x(norm, n_images), frames)


def predict_eyelids(
    eye: PointRegressor, data: LandmarkSet, arch: dict, landmarks: np.ndarray, batch_size: int = 64
) -> dict:
    """``{lid: (N, P, 2)}`` pixels from the eye model in crops around ``landmarks``' eyes."""
    crops, frames = eye_crops(data, arch, landmarks)
    p = int(arch["eyelid_points"])
    pix = eye_to_pixels(run_batches(eye, crops, 2 * p, batch_size), frames, len(data))
    n = len(data)
    out = {}
    for k, (_, _, (upper, lower), _) in enumerate(EYES):
        rows = pix[k * n : (k + 1) * n]
        out[upper], out[lower] = rows[:, :p], rows[:, p:]
    return out
