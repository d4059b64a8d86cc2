"""Snakemake adapter: the identity-agnostic coarse mask (stages.clean.run_coarse_mask)."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

from stages.clean import run_coarse_mask  # noqa: E402
from stages.logs import stage_run  # noqa: E402

sm = snakemake  # noqa: F821
with stage_run(sm.log[0], job=sm) as progress:
    run_coarse_mask(
        sm.input.model,
        list(sm.output),
        sm.params.size,
        feather_px=sm.params.feather_px,
        user_mask=sm.params.user_mask,
        regions=tuple(sm.params.regions),
        progress=progress,
    )
