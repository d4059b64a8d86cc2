"""Snakemake adapter: gather per-expression atlas statistics into one CSV."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

from stages.atlas import summarize  # noqa: E402
from stages.logs import stage_run  # noqa: E402

with stage_run(snakemake.log[0], job=snakemake) as progress:  # noqa: F821
    summarize(snakemake.input.stats, snakemake.output[0], progress=progress)  # noqa: F821
