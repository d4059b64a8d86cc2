"""Snakemake adapter: an identity's fine mask from its neutral scan (stages.clean.run_fine_mask)."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

from stages.clean import FineMaskFiles, run_fine_mask  # noqa: E402
from stages.logs import stage_run  # noqa: E402

sm = snakemake  # noqa: F821
with stage_run(sm.log[0], job=sm) as progress:
    files = FineMaskFiles(
        sm.params.clean_albedo,
        sm.params.clean_displacement,
        list(sm.input.raw_albedo),
        list(sm.input.raw_displacement),
        list(sm.input.coarse),
        list(sm.output.masks),
        preview_png=sm.output.preview,
        coverage=list(sm.input.coverage),
    )
    run_fine_mask(files, sm.params.clean, progress=progress)
