"""Snakemake adapter: tension atlas of one expression (stages.atlas.run_expression)."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

from stages.atlas import run_expression  # noqa: E402
from stages.logs import stage_run  # noqa: E402

sm = snakemake  # noqa: F821
with stage_run(sm.log[0], job=sm) as progress:
    run_expression(
        sm.input.model,
        sm.wildcards.expression,
        tension_out=sm.output.tension,
        preview_out=sm.output.preview,
        stats_out=sm.output.stats,
        tension_params=sm.params.tension,
        preview_size=sm.params.preview_size,
        preview_gain=sm.params.preview_gain,
        progress=progress,
    )
