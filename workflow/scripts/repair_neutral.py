"""Snakemake adapter: an identity's clean neutral from its baked neutral (stages.clean.repair)."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

from stages.clean import NeutralRepairFiles, run_repair_neutral  # noqa: E402
from stages.logs import stage_run  # noqa: E402

sm = snakemake  # noqa: F821
with stage_run(sm.log[0], job=sm) as progress:
    files = NeutralRepairFiles(
        list(sm.input.albedo),
        list(sm.input.displacement),
        list(sm.input.edit),
        list(sm.input.coverage),
        list(sm.output.albedo),
        list(sm.output.displacement),
        sm.output.report,
        preview_png=sm.output.preview,
        override_albedo=list(sm.input.override_albedo) or None,
        override_displacement=list(sm.input.override_displacement) or None,
    )
    run_repair_neutral(
        files,
        auto_mask=sm.params.auto_mask,
        model=sm.input.model,
        progress=progress,
    )
