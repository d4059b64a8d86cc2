"""Snakemake adapter: list the graft candidates once (stages.pool.write_candidates)."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

from stages.logs import stage_run  # noqa: E402
from stages.pool import write_candidates  # noqa: E402

sm = snakemake  # noqa: F821
with stage_run(sm.log[0], job=sm) as progress:
    write_candidates(
        sm.output[0],
        list(sm.params.candidates),
        sm.params.clean_root,
        list(sm.params.tiles),
        reports=dict(sm.params.reports),
        progress=progress,
    )
