"""Texture cleanup: identity-agnostic coarse mask, MOG2 fine mask, masked blend.

The paper's two-stage masking (section "Data and Preprocessing"): expression textures are
kept only inside the coarse (hockey-mask + neck) region, and inside it every texel that the
identity's artist cleaned on the neutral scan (the fine mask: MOG2 with the clean neutral as
background and the raw neutral as foreground) is replaced by the clean neutral.

Public API
----------
- :class:`CleanParams` (``from_dict``, ``as_dict``).
- Arrays: :func:`coarse_mask`, :func:`fine_mask`, :func:`clean_textures`, :func:`keep_weight`.
- The clean neutral from the baked neutral and the artist's edit layer: :func:`repair_tile`,
  :func:`run_repair_neutral` (:mod:`stages.clean.repair`).
- Files (Snakemake rules): :func:`run_coarse_mask`, :func:`run_fine_mask`,
  :func:`run_clean_textures`; :func:`tile_paths`, :func:`read_mask`.
"""

from __future__ import annotations

from stages.lazy import lazy_exports

_EXPORTS = {
    "CleanFiles": ".run",
    "CleanMasks": ".core",
    "CleanParams": ".params",
    "FineMaskFiles": ".run",
    "NeutralRepairFiles": ".repair",
    "clean_textures": ".core",
    "coarse_mask": ".core",
    "feather_centred": ".core",
    "feather_outward": ".core",
    "fine_mask": ".core",
    "keep_weight": ".core",
    "read_mask": ".run",
    "repair_tile": ".repair",
    "run_repair_neutral": ".repair",
    "run_clean_textures": ".run",
    "run_coarse_mask": ".run",
    "run_fine_mask": ".run",
    "tile_paths": ".run",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
