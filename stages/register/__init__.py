"""Registration: fit the face model to raw scans and bake their textures into the model's UVs.

Public API
----------
- :func:`register_scan` (in memory) and :func:`run_register` (files in, files out).
- :class:`RegistrationResult`, :data:`DEFAULT_PARAMS`, :func:`read_registration`.
- Building blocks: :func:`load_scan`, :func:`umeyama`, :func:`coarse_alignment`,
  :class:`Similarity`, :class:`SurfaceQuery`.
"""

from __future__ import annotations

from .geometry import SurfaceQuery
from .rigid import Similarity, coarse_alignment, rotation_angle_deg, trimmed_icp, umeyama
from .run import (
    DEFAULT_PARAMS,
    RegistrationResult,
    check_params,
    preview_image,
    read_registration,
    register_scan,
    run_register,
    write_outputs,
)
from .scan import Scan, load_scan, read_landmarks

__all__ = [
    "DEFAULT_PARAMS",
    "RegistrationResult",
    "Scan",
    "Similarity",
    "SurfaceQuery",
    "check_params",
    "coarse_alignment",
    "load_scan",
    "preview_image",
    "read_landmarks",
    "read_registration",
    "register_scan",
    "rotation_angle_deg",
    "run_register",
    "trimmed_icp",
    "umeyama",
    "write_outputs",
]
