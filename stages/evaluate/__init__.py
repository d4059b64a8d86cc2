"""Evaluation of landmark models trained on the rendered data (numpy only)."""

from __future__ import annotations

from .metrics import (
    auc,
    bbox_diagonal,
    eye_aperture,
    eye_opening_error,
    eyelid_error,
    failure_rate,
    inter_ocular,
    nme,
    point_to_polyline,
)

__all__ = [
    "auc",
    "bbox_diagonal",
    "eye_aperture",
    "eye_opening_error",
    "eyelid_error",
    "failure_rate",
    "inter_ocular",
    "nme",
    "point_to_polyline",
]
