"""Registration: fit the face model to raw scans and bake their textures into the model's UVs.

Public API
----------
- :func:`register_scan` (in memory) and :func:`run_register` (files in, files out).
- :class:`RegistrationResult`, :class:`RegistrationOutputs`, :data:`DEFAULT_PARAMS`, :func:`read_registration`.
- The quality gate (:mod:`stages.register.gate`): :class:`RegistrationRejected`.
- Building blocks: :func:`load_scan`, :func:`umeyama`, :func:`coarse_alignment`,
  :class:`Similarity`, :class:`SurfaceQuery`.
"""

from __future__ import annotations

from stages.lazy import lazy_exports

_EXPORTS = {
    "DEFAULT_PARAMS": ".params",
    "RegistrationOutputs": ".run",
    "RegistrationRejected": ".gate",
    "RegistrationResult": ".run",
    "Scan": ".scan",
    "Similarity": ".rigid",
    "SurfaceQuery": ".geometry",
    "check_params": ".params",
    "coarse_alignment": ".rigid",
    "load_scan": ".scan",
    "preview_image": ".run",
    "read_landmarks": ".scan",
    "read_registration": ".run",
    "register_scan": ".run",
    "rotation_angle_deg": ".rigid",
    "run_register": ".run",
    "trimmed_icp": ".rigid",
    "umeyama": ".rigid",
    "write_outputs": ".run",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
