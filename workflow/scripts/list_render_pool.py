"""Snakemake adapter: list the render texture pool once (stages.pool.write_pool)."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

from stages.logs import stage_run  # noqa: E402
from stages.pool import write_pool  # noqa: E402

sm = snakemake  # noqa: F821
with stage_run(sm.log[0], job=sm) as progress:
    write_pool(
        sm.output[0],
        list(sm.params.identities),
        sm.params.clean_root,
        list(sm.params.tiles),
        reports=dict(sm.params.reports),
        progress=progress,
    )
