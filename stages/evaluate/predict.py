"""Landmarks and eyelids predicted from images: the face-landmark network, then the eye model.

Above both networks (:mod:`stages.evaluate.model`, :mod:`stages.evaluate.eyes`): the face
network predicts the 68 landmarks and every lid in a crop of the face box; with an eye model
(``LandmarkCNN.eye``) the lids are replaced by its predictions in crops around the predicted
eyes. torch is imported by the networks: import this module only where torch is installed
(the ``eval`` extra).
"""

from __future__ import annotations

import numpy as np

from stages.evaluate.eyes import predict_eyelids
from stages.evaluate.model import (
    LandmarkCNN,
    n_points,
    read_crops,
    run_batches,
    split_points,
    to_pixels,
)
from stages.evaluate.samples import LandmarkSet

__all__ = ["predict"]


def predict(model: LandmarkCNN, data: LandmarkSet, batch_size: int = 64) -> dict:
    """Predicted pixels for every image: ``landmarks`` (N, 68, 2) and ``eyelids``.

    With an eye model the lids are its predictions in crops around the predicted eyes.
    """
    crops, frames = read_crops(data, model.arch)
    norm = run_batches(model, crops, n_points(model.arch), batch_size)
    lm, lids = split_points(to_pixels(norm.astype(np.float64), frames), model.arch)
    if model.eye is not None:
        lids = predict_eyelids(model.eye, data, model.arch, lm, batch_size)
    return {"landmarks": lm, "eyelids": lids}
