"""Face models: the procedural demo model and the ICT-FaceKit loader, saved as one ``.npz``.

``build(model_config)`` returns a :class:`FaceModel`; ``run(output, model_config)`` writes it;
every later stage calls :func:`load` on ``results/model/face_model.npz``.
"""

from __future__ import annotations

import numpy as np

from stages.errors import InputError
from stages.facemodel.demo import build_demo_model
from stages.facemodel.ict import load_ict
from stages.facemodel.model import (
    EYELID_NAMES,
    REGION_NAMES,
    FaceModel,
    eye_aperture,
    load,
    resample_polyline,
)

__all__ = [
    "EYELID_NAMES",
    "REGION_NAMES",
    "FaceModel",
    "build",
    "eye_aperture",
    "load",
    "resample_polyline",
    "run",
    "subset_expressions",
]


def subset_expressions(model: FaceModel, names) -> FaceModel:
    """The same model restricted to the expression shapes ``names`` (in that order)."""
    names = list(names or [])
    if not names:
        return model
    idx = [model.expression_index(n) for n in names]
    model.expression_basis = model.expression_basis[np.asarray(idx)]
    model.expression_names = names
    return model


def build(model_config: dict, progress=print) -> FaceModel:
    """Build the configured face model (``model`` section of the config)."""
    source = model_config.get("source", "demo")
    expressions = model_config.get("expressions") or None
    if source == "demo":
        model = build_demo_model(resolution=int(model_config.get("resolution", 1)))
        progress(f"demo: {model.n_vertices} vertices, {len(model.expression_names)} expressions")
        return subset_expressions(model, expressions)
    if source == "ict":
        return load_ict(model_config["path"], expressions=expressions, progress=progress)
    raise InputError(f"unknown model.source {source!r} (expected demo or ict)")


def run(output, model_config: dict, progress=print) -> FaceModel:
    """Build the model and write it to ``output`` atomically."""
    model = build(model_config, progress=progress)
    model.save(output)
    progress(f"wrote {output}")
    return model
