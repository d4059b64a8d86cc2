"""Snakemake adapter: clean one expression scan's textures (stages.clean.run_clean_textures)."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

from stages.clean import CleanFiles, run_clean_textures  # noqa: E402
from stages.logs import stage_run  # noqa: E402

sm = snakemake  # noqa: F821
with stage_run(sm.log[0], job=sm) as progress:
    files = CleanFiles(
        list(sm.input.albedo),
        list(sm.input.displacement),
        list(sm.input.coverage),
        sm.params.clean_albedo,
        sm.params.clean_displacement,
        list(sm.input.coarse),
        list(sm.input.fine),
        list(sm.output.albedo),
        list(sm.output.displacement),
        preview_png=sm.output.preview,
    )
    run_clean_textures(files, sm.params.clean, progress=progress)
